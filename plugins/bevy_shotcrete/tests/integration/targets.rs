//! Targets and the waste split: the mass balance of the split, each kind of waste against a scene that
//! makes it alone, fall-out, the timeline, and every output file read back by independent readers
//! (NumPy and VTK's own Python readers, `tests/python/check_outputs.py`).

use bevy::prelude::*;
use bevy_shotcrete::export::{RunReport, prepare_output_dir, write_results};
use bevy_shotcrete::prelude::*;
use bevy_shotcrete::scene::{MaterialSpec, Scene, TargetSpec};
use bevy_shotcrete::targets::{TargetRegion, WasteReport};

use crate::common::*;

fn waste(app: &App) -> WasteReport {
    let world = app.world();
    WasteReport::measure(world.resource::<MassLedger>(), world.resource::<ParticlePool>())
}

fn tally(app: &mut App, name: &str) -> SurfaceTally {
    let world = app.world_mut();
    let mut q = world.query::<(&Name, &SurfaceTally)>();
    q.iter(world).find(|(n, _)| n.as_str() == name).map(|(_, t)| t.clone()).unwrap()
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * a.abs().max(b.abs()).max(1e-12)
}

/// Two walls at right angles, 6 m apart, each sprayed by its own nozzle at the same rate, over a catch
/// plane, so that neither's rebound can reach the other; only wall `a` is a target. Both nozzles stop at 0.3 s, and by 1.5 s nothing is airborne.
fn two_walls() -> Scene {
    let text = r#"Scene(
        simulation: (dt_s: 0.001, duration_s: 1.5, seed: 7, bounds: Some((min: (-8.0, -1.0, -8.0), max: (8.0, 8.0, 8.0)))),
        materials: {
            "mix": Custom(density_kg_m3: 2300.0, rebound: Curve([(0.0, 0.2), (90.0, 0.9)]),
                          restitution: (normal: 0.3, tangential: 0.6)),
            "ground": Preset(CatchPlane),
        },
        surfaces: [
            (name: "a", shape: Rectangle(size_m: (3.0, 2.5)), pose: (translation: (0.0, 1.25, -2.0)),
             material: "mix", cell_size_m: 0.05),
            (name: "b", shape: Rectangle(size_m: (3.0, 2.5)),
             pose: (translation: (6.0, 1.25, 0.0), rotation_deg: (0.0, -90.0, 0.0)),
             material: "mix", cell_size_m: 0.05),
            (name: "ground", shape: Rectangle(size_m: (14.0, 14.0)), pose: (rotation_deg: (-90.0, 0.0, 0.0)),
             material: "ground", cell_size_m: 0.2),
        ],
        nozzles: [
            (name: "to_a", pose: (translation: (0.0, 1.25, -0.8), look_at: Some((0.0, 1.25, -2.0))),
             nozzle: (aperture_diameter_m: 0.05, spread_deg: 10.0, speed_m_s: (min: 25.0, max: 30.0),
                      rate_per_s: 20000.0, flow: VolumePerHour(m3_per_h: 6.0, density_kg_m3: 2300.0),
                      active_s: Some((0.0, 0.3)))),
            (name: "to_b", pose: (translation: (4.8, 1.25, 0.0), look_at: Some((6.0, 1.25, 0.0))),
             nozzle: (aperture_diameter_m: 0.05, spread_deg: 10.0, speed_m_s: (min: 25.0, max: 30.0),
                      rate_per_s: 20000.0, flow: VolumePerHour(m3_per_h: 6.0, density_kg_m3: 2300.0),
                      active_s: Some((0.0, 0.3)))),
        ],
        targets: [
            (name: "lining", surface: "a", design_thickness_m: 0.005, tolerance_m: (0.002, 0.005)),
        ],
    )"#;
    Scene::parse(text, std::path::Path::new("two_walls.ron")).unwrap_or_else(|e| panic!("{e}"))
}

#[test]
fn each_kind_of_waste_is_the_mass_that_made_it() {
    for forecast in [true, false] {
        let mut scene = two_walls();
        scene.simulation.forecast = forecast;
        let mut app = simulated(&scene);
        let w = waste(&app);
        let emitted = app.world().resource::<MassLedger>().emitted_mass_kg;
        let a = tally(&mut app, "a");
        let b = tally(&mut app, "b");
        assert_eq!(w.airborne_kg, 0.0, "forecast {forecast}: everything has come to rest");
        // What lies on the target is the target's deposit; what left it after striking it is rebound.
        assert!(close(w.on_target_kg, a.deposited_mass_kg, 1e-9), "{} vs {}", w.on_target_kg, a.deposited_mass_kg);
        assert!(close(w.rebound_kg, 0.5 * emitted - a.deposited_mass_kg, 1e-9), "forecast {forecast}: {w:?}");
        // Nozzle b's half never came near the target: overspray, all of it (on b, on the ground, gone).
        assert!(close(w.overspray_kg, 0.5 * emitted, 1e-9), "forecast {forecast}: {w:?}, emitted {emitted}");
        assert!(b.rebound_mass_kg > 0.0 && b.impact_mass_kg > b.rebound_mass_kg);
        assert_eq!((w.fallout_kg, w.on_machine_kg), (0.0, 0.0));
        let sum = w.on_target_kg + w.rebound_kg + w.overspray_kg + w.fallout_kg + w.on_machine_kg + w.airborne_kg;
        assert!(close(sum, emitted, 1e-12), "{sum} vs {emitted}");
        // Rebound by mass on each surface: the rebounds' mass over the impacts' mass.
        let share = a.rebound_mass_kg / a.impact_mass_kg;
        assert!(share > 0.1 && share < 0.5, "{share}");
    }
}

#[test]
fn forecast_and_step_by_step_split_the_waste_alike() {
    let run = |forecast: bool| {
        // Into the second pass, the first that sprays onto the target.
        let mut scene = quick(scene("wall.ron"), 2.5, 0.2);
        scene.simulation.forecast = forecast;
        let app = simulated(&scene);
        waste(&app)
    };
    let (planned, stepped) = (run(true), run(false));
    assert_eq!(planned, stepped);
    assert!(planned.rebound_kg > 0.0 && planned.overspray_kg > 0.0 && planned.on_target_kg > 0.0);
}

#[test]
fn without_declared_targets_shotcrete_surfaces_are_the_targets() {
    let mut s = quick(scene("wall.ron"), 1.0, 0.2);
    s.targets.clear();
    let mut app = simulated(&s);
    let w = waste(&app);
    let wall = tally(&mut app, "wall");
    // The wet-mix wall is the target, the catch plane is not: what lies on the wall is on target, and
    // the nozzle's cone hits nothing but the wall, so there is (to rounding) no overspray.
    assert!(close(w.on_target_kg, wall.deposited_mass_kg, 1e-9));
    assert!(w.overspray_kg.abs() < 1e-9 * w.on_target_kg, "{w:?}");
    assert!(w.rebound_kg > 0.0);
}

#[test]
fn mass_shed_from_a_target_is_fall_out() {
    // A nozzle held still on the wall builds a layer that fails; the wall is the (implicit) target.
    let mut s = quick(scene("wall.ron"), 3.0, 1.0);
    s.targets.clear();
    s.nozzles[0].motion = Default::default();
    let app = simulated(&s);
    let ledger = app.world().resource::<MassLedger>().clone();
    let w = waste(&app);
    assert!(ledger.fallout_mass_kg > 0.0, "no failure: no test");
    // Shed material falls off the wall to the ground: nearly all of it is fall-out, never more than shed.
    assert!(w.fallout_kg <= ledger.fallout_mass_kg * (1.0 + 1e-9), "{} > {}", w.fallout_kg, ledger.fallout_mass_kg);
    assert!(w.fallout_kg + w.airborne_kg >= 0.9 * ledger.fallout_mass_kg, "{w:?} of {}", ledger.fallout_mass_kg);
}

#[test]
fn the_timeline_records_every_interval_and_ends_at_the_report() {
    let mut s = quick(scene("wall.ron"), 1.0, 0.2);
    s.simulation.timeline_interval_s = 0.25;
    let mut app = simulated(&s);
    let timeline = app.world().resource::<bevy_shotcrete::targets::timeline::Timeline>().clone();
    let times: Vec<f64> = timeline.rows.iter().map(|r| r.time_s).collect();
    assert_eq!(times.len(), 5, "{times:?}");
    for (k, t) in times.iter().enumerate() {
        let due = if k == 0 { 0.001 } else { 0.25 * k as f64 };
        assert!((t - due).abs() < 1e-9, "{times:?}");
    }
    assert_eq!(timeline.targets, vec!["rastered".to_string()]);
    let last = timeline.rows.last().unwrap();
    let report = RunReport::from_world(app.world_mut(), "wall.ron", 1.0);
    assert!((last.targets[0].coverage - report.targets[0].coverage).abs() < 1e-12);
    assert_eq!(last.waste, report.waste);
    // Coverage and the mass on target only grow while nothing fails.
    for pair in timeline.rows.windows(2) {
        assert!(pair[1].waste.on_target_kg >= pair[0].waste.on_target_kg);
        assert!(pair[1].targets[0].mean_thickness_m >= pair[0].targets[0].mean_thickness_m);
    }
}

#[test]
fn targets_that_do_not_fit_their_surface_are_refused() {
    let mut s = scene("tunnel.ron");
    let bad = |s: &Scene| s.validate().unwrap_err().iter().map(|e| e.to_string()).collect::<Vec<_>>().join("\n");
    s.targets[0].region = TargetRegion::Arc { arc_deg: (-40.0, 100.0), axial_m: (0.0, 1.0) };
    let e = bad(&s);
    assert!(e.contains("targets[0].region") && e.contains("[-30, 210] degrees"), "{e}");
    s.targets[0].region = TargetRegion::Whole;
    s.targets[0].surface = "roof".into();
    let e = bad(&s);
    assert!(e.contains("targets[0].surface") && e.contains("\"lining\""), "{e}");
    s.targets[0].surface = "floor".into();
    s.targets[0].region = TargetRegion::Arc { arc_deg: (0.0, 10.0), axial_m: (0.0, 1.0) };
    assert!(bad(&s).contains("needs a cylinder"));
    s.targets[0].region = TargetRegion::Whole;
    s.targets.push(TargetSpec { tolerance_m: (0.1, 0.0), ..s.targets[0].clone() });
    let e = bad(&s);
    assert!(e.contains("targets[1].name") && e.contains("targets[1].tolerance_m.0"), "{e}");
}

/// Runs `scene` into a fresh folder and has `tests/python/check_outputs.py` read every file back.
fn check_with_python(scene: &Scene, scene_file: &str, name: &str) {
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let required = std::env::var("SHOTCRETE_PYTHON_TESTS").is_ok_and(|v| v == "required");
    let probe = std::process::Command::new(&python)
        .args(["-c", "import numpy, vtkmodules.vtkIOXML, vtkmodules.vtkIOImage"])
        .output();
    if !probe.as_ref().is_ok_and(|o| o.status.success()) {
        assert!(!required, "{python} with numpy and vtk is needed (pip install numpy vtk): {probe:?}");
        eprintln!("skipped: {python} with numpy and vtk not found (SHOTCRETE_PYTHON_TESTS=required makes this fail)");
        return;
    }
    let dir = std::env::temp_dir().join(format!("shotcrete-outputs-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    prepare_output_dir(&dir).unwrap();
    let mut app = simulated(scene);
    let mut report = RunReport::from_world(app.world_mut(), scene_file, 1.0);
    write_results(app.world_mut(), &mut report, &dir, None).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/check_outputs.py");
    let out = std::process::Command::new(&python).arg(script).arg(&dir).output().unwrap();
    let text = format!("{}{}", String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "check_outputs.py failed on {}:\n{text}", dir.display());
    assert!(text.contains("all checks passed"), "{text}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn numpy_and_vtk_read_back_a_wall_run() {
    let mut s = quick(scene("wall.ron"), 1.5, 0.3);
    s.simulation.timeline_interval_s = 0.5;
    check_with_python(&s, "wall.ron", "wall");
}

#[test]
fn numpy_and_vtk_read_back_a_tunnel_run() {
    let mut s = quick(scene("tunnel.ron"), 1.0, 0.3);
    // A design thickness the second of spray reaches somewhere, so that every band is populated.
    s.targets[0].design_thickness_m = 0.0004;
    s.targets[0].tolerance_m = (0.0002, 0.0004);
    s.materials.insert("spare".into(), MaterialSpec::Preset(MaterialPreset::WetMix));
    check_with_python(&s, "tunnel.ron", "tunnel");
}
