//! The editor's panel logic, headless: edits are validated like scene files, invalid ones are refused with
//! the reason and leave the running scene alone, and saving writes RON that loads to the same scene.

use bevy_shotcrete::physics::geometry::SurfaceShape;
use bevy_shotcrete::scene::Scene;
use shotcrete::editor_state::{EditorState, Selection};

fn state(name: &str) -> EditorState {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenes").join(name);
    EditorState::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn a_negative_size_is_refused_with_the_field_and_the_scene_keeps_running() {
    let mut s = state("wall.ron");
    let before = s.scene.clone();
    let generation = s.generation;
    let SurfaceShape::Rectangle { size_m } = &mut s.draft.surfaces[0].shape else { panic!() };
    size_m.0 = -1.0;
    assert!(!s.settle());
    assert_eq!(s.scene, before, "the accepted scene is untouched");
    assert_eq!(s.generation, generation, "the world is not rebuilt");
    assert!(
        s.refused.iter().any(|e| e.field == "surfaces[0].shape.size_m.0" && e.message.contains("outside")),
        "{:?}",
        s.refused
    );
    // Narrower than the target on it (u up to 2.4 m) is refused too, naming the target's region.
    let SurfaceShape::Rectangle { size_m } = &mut s.draft.surfaces[0].shape else { panic!() };
    size_m.0 = 2.0;
    assert!(!s.settle());
    assert!(s.refused.iter().any(|e| e.field == "targets[0].region"), "{:?}", s.refused);
    // Correcting the value is accepted and rebuilds the world.
    let SurfaceShape::Rectangle { size_m } = &mut s.draft.surfaces[0].shape else { panic!() };
    size_m.0 = 2.8;
    assert!(s.settle());
    assert!(s.refused.is_empty());
    assert_eq!(s.generation, generation + 1);
    let SurfaceShape::Rectangle { size_m } = s.scene.surfaces[0].shape else { panic!() };
    assert_eq!(size_m.0, 2.8);
}

#[test]
fn a_spread_of_180_degrees_or_more_is_refused() {
    let mut s = state("wall.ron");
    for spread in [180.0, 250.0, f64::NAN] {
        s.draft.nozzles[0].nozzle.spread_deg = spread;
        assert!(!s.settle());
        let e = s.refused.iter().find(|e| e.field == "nozzles[0].nozzle.spread_deg").expect("refused");
        assert!(e.message.contains("180"), "{e}");
        assert_eq!(s.scene.nozzles[0].nozzle.spread_deg, 12.0);
    }
    s.revert();
    assert!(s.refused.is_empty() && s.draft == s.scene);
}

#[test]
fn adding_and_removing_items_goes_through_validation() {
    let mut s = state("wall.ron");
    s.add_surface();
    s.add_rebar_grid();
    s.add_obstacle();
    s.add_nozzle();
    assert!(s.settle(), "{:?}", s.refused);
    assert_eq!((s.scene.surfaces.len(), s.scene.obstacles.len(), s.scene.nozzles.len()), (3, 1, 2));
    assert_eq!(s.scene.rebar_grids.len(), 1);
    let bars = s.scene.rebar_grids[0].bars().len();
    assert!(bars >= 12, "{bars}");
    assert_eq!(s.scene.all_surfaces().len(), 3 + bars, "the grid's bars become surfaces");
    assert!(
        s.scene.surfaces.iter().any(|x| x.name == "surface1") && s.scene.nozzles.iter().any(|n| n.name == "nozzle1")
    );
    assert_eq!(s.selected, Selection::Nozzle(1));
    s.remove_selected();
    assert!(s.settle());
    assert_eq!(s.scene.nozzles.len(), 1);
    // A duplicate name is refused.
    s.draft.surfaces[2].name = "wall".into();
    assert!(!s.settle());
    assert!(s.refused.iter().any(|e| e.field == "surfaces[2].name"), "{:?}", s.refused);
}

#[test]
fn saving_writes_ron_that_loads_to_the_same_scene() {
    for name in ["wall.ron", "robot_wall.ron", "rebar.ron", "boom_tunnel.ron"] {
        let mut s = state(name);
        s.draft.simulation.seed = 77;
        s.draft.nozzles[0].nozzle.rate_per_s = 12_345.0;
        assert!(s.settle());
        // Saved next to the original, so relative URDF paths still resolve.
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("scenes")
            .join(format!(".edited-{}-{name}", std::process::id()));
        s.save(&path).unwrap();
        let loaded = Scene::load(&path);
        let _ = std::fs::remove_file(&path);
        let loaded = loaded.unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(loaded, s.scene, "{name}");
        assert_eq!(loaded.simulation.seed, 77);
    }
}
