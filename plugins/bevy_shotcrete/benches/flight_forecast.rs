//! Cost of forecasting one particle's flight, on one thread, in the paper's scene.
//!
//! `cargo bench -p bevy_shotcrete --bench flight_forecast [-- SCENE]` loads `scenes/paper.ron` (or SCENE, a
//! path from this crate's folder or absolute), lets it build its surfaces, and forecasts 200 000 particles
//! leaving its first nozzle (positions on the aperture, directions in the spread cone, speeds in the range)
//! from the start of the clock, as the forecasting thread does with a batch. It prints the median time per
//! particle over 9 rounds, and a digest of every happening, which changes when the physics does (the same
//! digest before and after a change that is meant only to be quicker).

use std::hint::black_box;
use std::path::PathBuf;
use std::time::Instant;

use bevy::math::DVec3;
use bevy_shotcrete::flight_plan::{FlightEvent, Flyer, PlanContext, plan_flight};
use bevy_shotcrete::physics::ballistics::{Flight, Gravity};
use bevy_shotcrete::prelude::*;
use bevy_shotcrete::scene::Scene;
use bevy_shotcrete::surfaces::planned_obstacles::NearbyPieces;
use bevy_shotcrete::surfaces::surface::SurfaceIndex;
use rand::{Rng, SeedableRng};

const PARTICLES: usize = 200_000;

fn main() {
    let default = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../scenes/paper.ron");
    let path = std::env::args().skip(1).find(|a| !a.starts_with('-')).map(PathBuf::from).unwrap_or(default);
    let scene = match Scene::load(&path) {
        Ok(scene) => scene,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(2);
        }
    };
    let Some(nozzle) = scene.nozzles.first() else {
        eprintln!("{}: no nozzle to forecast from", path.display());
        std::process::exit(2);
    };
    let mut app = bevy_shotcrete::scene::headless_app(&scene);
    // One step builds the surface index.
    bevy_shotcrete::steps(app.world_mut(), 1);
    let world = app.world();
    let settings = world.resource::<SimulationSettings>().clone();
    let index = world.resource::<SurfaceIndex>();
    let gravity = world.resource::<Gravity>().0;
    let dt = settings.dt_s;
    let horizon = (settings.max_lifetime_s / dt).ceil() as usize + 2;
    let times: Vec<f64> = (0..=horizon).map(|k| k as f64 * dt).collect();
    let ctx = PlanContext::new(
        Flight { integrator: settings.integrator, gravity, drag: settings.drag },
        index,
        settings.contact_limits(),
        settings.bounds_box(),
        settings.max_lifetime_s,
        dt,
        &times,
    );
    let flyers = emitted(&nozzle.pose.transform(), &nozzle.nozzle);
    let mut digest = 0u64;
    let mut happenings = 0usize;
    let mut rounds: Vec<f64> = (0..9)
        .map(|round| {
            let start = Instant::now();
            let mut nearby = NearbyPieces::default();
            for f in &flyers {
                plan_flight(&ctx, *f, &mut nearby, |k, h| {
                    if round == 0 {
                        happenings += 1;
                        digest = digest.rotate_left(5) ^ (k as u64) ^ fold(&h);
                    }
                    black_box((k, h));
                });
            }
            start.elapsed().as_secs_f64() * 1e9 / flyers.len() as f64
        })
        .collect();
    rounds.sort_by(f64::total_cmp);
    println!(
        "{}: {PARTICLES} particles, {happenings} happenings, digest {digest:016x}",
        path.file_name().unwrap_or_default().display()
    );
    println!("forecast: {:.1} ns per particle (median of 9 rounds; best {:.1})", rounds[4], rounds[0]);
}

/// The bits of a happening, folded into one word.
fn fold(h: &FlightEvent) -> u64 {
    let f = |x: f64| x.to_bits();
    match *h {
        FlightEvent::Rebound { surface } => 1 ^ (surface as u64) << 8,
        FlightEvent::Moved { position, velocity, rng } => {
            2 ^ f(position.x) ^ f(position.y).rotate_left(7) ^ f(position.z).rotate_left(13) ^ f(velocity.x) ^ rng
        }
        FlightEvent::Adhered { surface, uv, front } => {
            3 ^ (surface as u64) << 8 ^ f(uv.x) ^ f(uv.y).rotate_left(9) ^ front as u64
        }
        FlightEvent::Retired { fate, non_finite } => 4 ^ (fate as u64) << 8 ^ non_finite as u64,
        FlightEvent::Continue { safe_until_s } => 5 ^ f(safe_until_s),
    }
}

/// Particles leaving `nozzle` at `pose` at the start of the clock: uniform over the aperture, in the spread
/// cone, speeds uniform in the range (a stand-in for the emission sampler, with its own seed).
fn emitted(pose: &bevy::prelude::Transform, nozzle: &Nozzle) -> Vec<Flyer> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let rotation = pose.rotation.as_dquat();
    let origin = pose.translation.as_dvec3();
    let (axis, side, up) = (rotation * DVec3::NEG_Z, rotation * DVec3::X, rotation * DVec3::Y);
    let half = nozzle.spread_deg.to_radians() / 2.0;
    (0..PARTICLES)
        .map(|_| {
            let r = nozzle.aperture_diameter_m / 2.0 * rng.random::<f64>().sqrt();
            let a = rng.random::<f64>() * std::f64::consts::TAU;
            let position = origin + r * (a.cos() * side + a.sin() * up);
            let tilt = half * rng.random::<f64>().sqrt();
            let turn = rng.random::<f64>() * std::f64::consts::TAU;
            let direction = tilt.cos() * axis + tilt.sin() * (turn.cos() * side + turn.sin() * up);
            let speed = rng.random_range(nozzle.speed_m_s.min..=nozzle.speed_m_s.max);
            Flyer {
                position,
                velocity: direction * speed,
                anchor_s: 0.0,
                rng: rng.random(),
                birth_s: 0.0,
                safe_until_s: 0.0,
                first_step_time_s: None,
                fresh: true,
                obstacles_clear_s: f64::NEG_INFINITY,
            }
        })
        .collect()
}
