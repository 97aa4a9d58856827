//! Scene files: the bundled ones load, and each class of bad input gets its own clear error.

use std::path::Path;

use bevy_shotcrete::scene::{Scene, SceneError};

fn bundled(name: &str) -> String {
    std::fs::read_to_string(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join("scenes").join(name)).unwrap()
}

fn errors_of(text: &str) -> Vec<String> {
    match Scene::parse(text, Path::new("test.ron")) {
        Err(SceneError::Invalid { errors, .. }) => errors.iter().map(|e| e.to_string()).collect(),
        Err(e) => panic!("expected a validation error, got: {e}"),
        Ok(_) => panic!("expected a validation error, the scene was accepted"),
    }
}

#[test]
fn every_bundled_scene_loads_and_round_trips() {
    for entry in std::fs::read_dir(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join("scenes")).unwrap() {
        let path = entry.unwrap().path();
        let scene = Scene::load(&path).unwrap_or_else(|e| panic!("{e}"));
        let again = Scene::parse(&scene.to_ron(), &path).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(scene, again, "{} changes on save and load", path.display());
    }
}

#[test]
fn syntax_errors_name_file_line_and_column() {
    let text = bundled("wall.ron").replacen("dt_s: 0.001,", "dt_s: 0.001,,", 1);
    let line = text.lines().position(|l| l.contains("dt_s: 0.001,,")).unwrap() + 1;
    match Scene::parse(&text, Path::new("scenes/broken.ron")) {
        Err(e @ SceneError::Syntax { .. }) => {
            let msg = e.to_string();
            assert!(msg.starts_with(&format!("scenes/broken.ron:{line}:")), "{msg}");
        }
        other => panic!("expected a syntax error, got {other:?}"),
    }
}

#[test]
fn unknown_fields_are_errors() {
    let text = bundled("wall.ron").replacen("spread_deg: 12.0,", "spread_deg: 12.0, sprad_deg: 3.0,", 1);
    let msg = Scene::parse(&text, Path::new("w.ron")).unwrap_err().to_string();
    assert!(msg.contains("sprad_deg"), "{msg}");
}

#[test]
fn out_of_range_values_name_the_field_and_the_range() {
    let wall = bundled("wall.ron");
    let cases = [
        ("rate_per_s: 100000.0", "rate_per_s: -5.0", "nozzles[0].nozzle.rate_per_s", "[0, 100000000]"),
        ("spread_deg: 12.0", "spread_deg: 180.0", "nozzles[0].nozzle.spread_deg", "[0, 180)"),
        ("cell_size_m: 0.02", "cell_size_m: 0.0", "surfaces[0].cell_size_m", "[0.00001, 1000]"),
        ("dt_s: 0.001", "dt_s: NaN", "simulation.dt_s", "NaN is outside"),
        ("cell_size_m: 0.02", "cell_size_m: 0.00001", "surfaces[0].cell_size_m", "at most 16777216"),
        ("pool_capacity: 400000", "pool_capacity: 1000000000000", "simulation.pool_capacity", "[1, 20000000]"),
        ("min: 27.0, max: 36.0", "min: 40.0, max: 36.0", "nozzles[0].nozzle.speed_m_s", "exceeds max"),
        ("edge_fraction: 0.65", "edge_fraction: 1.5", "nozzles[0].nozzle.speed_profile.edge_fraction", "[0.001, 1]"),
        ("material: \"wet_mix\"", "material: \"concrete\"", "surfaces[0].material", "not in materials"),
    ];
    for (from, to, field, range) in cases {
        assert!(wall.contains(from), "{from}");
        let errors = errors_of(&wall.replacen(from, to, 1));
        assert!(
            errors.iter().any(|e| e.starts_with(field) && e.contains(range)),
            "{to}: expected an error on {field} with {range}, got {errors:?}"
        );
    }
}

#[test]
fn a_declared_huge_grid_is_refused_before_memory_is_taken() {
    let text = bundled("wall.ron").replacen("Rectangle(size_m: (3.0, 2.5))", "Rectangle(size_m: (1e5, 1e5))", 1);
    let errors = errors_of(&text);
    assert!(errors.iter().any(|e| e.contains("cells")), "{errors:?}");
}

#[test]
fn rebar_grids_expand_into_bars_in_front_of_the_wall() {
    let scene = crate::common::scene("rebar.ron");
    let bars = scene.rebar_grids[0].bars();
    // 1.8 m at 0.15 m: 13 vertical and 13 horizontal bars.
    assert_eq!(bars.len(), 26);
    for b in &bars {
        assert!((b.pose.translation.2 - 0.05).abs() < 0.013, "{:?}", b.pose.translation);
    }
}

#[test]
fn a_rebar_grid_of_millions_of_bars_is_refused_without_being_built() {
    // 10 km at 1 mm spacing would be 2 * 10^7 bars (gigabytes before any check): the bar count is refused,
    // and the robot and obstacle checks, which look the bars up by name, do not expand the grid either.
    let text = bundled("rebar.ron").replacen(
        "rebar_grids: [",
        "obstacles: [(name: \"post\", shape: Box(size_m: (0.1, 0.1, 0.1)), material: \"wet_mix\")],\n    rebar_grids: [",
        1,
    );
    let text = text.replacen("size_m: (1.8, 1.8)", "size_m: (10000.0, 10000.0)", 1).replacen(
        "spacing_m: (0.15, 0.15)",
        "spacing_m: (0.001, 0.001)",
        1,
    );
    let errors = errors_of(&text);
    assert!(errors.iter().any(|e| e.contains("rebar_grids[0].spacing_m") && e.contains("at most 10000")), "{errors:?}");
}
