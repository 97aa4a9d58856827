//! The same scene with some surfaces as the plugin's analytic shapes and as Rapier colliders.
//!
//! `cargo bench -p bevy_shotcrete_robot --bench rapier_vs_analytic` runs two bundled scenes twice each:
//! - `wall.ron` (the paper's workload), its wall first as an analytic rectangle, then as a Rapier box whose
//!   front face is the same plane;
//! - `rebar.ron`, its 24 bars first as analytic cylinders, then as Rapier cylinders.
//!
//! For each it prints the real-time factor (median of 3 runs) and the impacts on the converted shapes, which
//! must agree: the particles' random streams are the same and the hit points agree to single precision.
//! Rapier obstacles carry no heightfield, so what they receive is counted, not mapped.

use std::path::Path;
use std::time::Instant;

use bevy::math::DVec3;
use bevy_shotcrete::export::RunReport;
use bevy_shotcrete::physics::geometry::SurfaceShape;
use bevy_shotcrete::scene::robots::{ObstacleShape, ObstacleSpec};
use bevy_shotcrete::scene::{Pose, Scene};

fn load(name: &str) -> Scene {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes").join(name);
    Scene::load(&path).unwrap_or_else(|e| panic!("{e}"))
}

/// The scene with the surfaces `convert` picks turned into Rapier obstacles of the same geometry.
fn as_rapier(scene: &Scene, convert: impl Fn(&str) -> bool) -> Scene {
    let mut out = scene.clone();
    out.surfaces.clear();
    out.rebar_grids.clear();
    for s in scene.all_surfaces() {
        if !convert(&s.name) {
            out.surfaces.push(s);
            continue;
        }
        let (shape, pose) = match s.shape {
            SurfaceShape::Rectangle { size_m } => {
                // A 20 mm slab behind the plane: its front face is the rectangle.
                let back = s.pose.rotation() * DVec3::new(0.0, 0.0, -0.01);
                let t = DVec3::from(s.pose.translation) + back;
                (
                    ObstacleShape::Box { size_m: (size_m.0, size_m.1, 0.02) },
                    Pose { translation: (t.x, t.y, t.z), ..s.pose.clone() },
                )
            }
            SurfaceShape::Cylinder { radius_m, length_m, arc_deg } => {
                assert!(arc_deg.1 - arc_deg.0 >= 360.0, "only full cylinders have a Rapier twin");
                (ObstacleShape::Cylinder { radius_m, length_m }, s.pose.clone())
            }
        };
        out.obstacles.push(ObstacleSpec { name: s.name.clone(), shape, pose, material: s.material.clone() });
    }
    out
}

/// Median real-time factor of 3 runs, and the impacts on the named shapes (surfaces or obstacles).
fn measure(scene: &Scene, picked: &dyn Fn(&str) -> bool) -> (f64, u64) {
    let mut factors = Vec::new();
    let mut impacts = 0;
    for _ in 0..3 {
        let mut app = bevy_shotcrete_robot::headless_app(scene, Path::new(".")).unwrap();
        let t = Instant::now();
        bevy_shotcrete::steps(app.world_mut(), scene.simulation.step_count());
        let wall = t.elapsed().as_secs_f64();
        let report = RunReport::from_world(app.world_mut(), "bench", wall);
        factors.push(report.realtime_factor);
        impacts = report.surfaces.iter().filter(|s| picked(&s.name)).map(|s| s.impacts).sum::<u64>()
            + report.obstacles.iter().filter(|o| picked(&o.name)).map(|o| o.tally.impacts).sum::<u64>();
    }
    factors.sort_by(f64::total_cmp);
    (factors[1], impacts)
}

/// A bundled scene, how long to simulate it, and which of its surfaces become Rapier colliders.
type Case<'a> = (&'a str, f64, &'a dyn Fn(&str) -> bool);

fn main() {
    let cases: [Case; 2] =
        [("wall.ron", 4.0, &|n: &str| n == "wall"), ("rebar.ron", 2.0, &|n: &str| n.starts_with("mesh_"))];
    // `cargo bench ... -- rebar.ron` runs one case.
    let only: Vec<String> = std::env::args().skip(1).filter(|a| a.ends_with(".ron")).collect();
    for (name, duration, picked) in cases {
        if !only.is_empty() && !only.iter().any(|o| o == name) {
            continue;
        }
        let mut analytic = load(name);
        analytic.simulation.duration_s = duration;
        let rapier = as_rapier(&analytic, picked);
        let (fa, ia) = measure(&analytic, picked);
        let (fr, ir) = measure(&rapier, picked);
        println!(
            "{name} ({duration} s simulated): analytic {fa:.1}x real time, Rapier {fr:.1}x; impacts on the converted shapes {ia} vs {ir} ({:+.3} %)",
            100.0 * (ir as f64 - ia as f64) / ia as f64
        );
    }
}
