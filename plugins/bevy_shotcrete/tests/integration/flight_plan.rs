//! The flight forecast against the step-by-step systems: the same physics, step for step.

use crate::common::*;
use bevy::prelude::*;
use bevy_shotcrete::flight_plan::FlightPlan;
use bevy_shotcrete::prelude::*;
use bevy_shotcrete::scene::{MaterialSpec, Scene};
use bevy_shotcrete::steps;

/// What one step leaves behind: every heightfield (thickness bits and hit counts), the ledger's counts,
/// and the airborne particles (position and velocity in nanometres and nm/s, sorted: particles shed by a
/// failing layer start from its cells' sums, which carry the summation order's rounding).
struct Snapshot {
    fields: Vec<(String, Vec<u64>, Vec<u32>)>,
    ledger: MassLedger,
    airborne: Vec<[i64; 6]>,
}

fn snapshot(world: &mut World) -> Snapshot {
    let fields = heightfield_bits(world);
    let pool = world.resource::<ParticlePool>();
    let nano = |x: f64| (x * 1e9).round() as i64;
    // Held by the forecast or in the pool's arrays: every airborne particle, as kept.
    let mut airborne: Vec<[i64; 6]> = pool
        .airborne_anchors()
        .map(|(p, v, _)| {
            let (p, v) = (p.to_array().map(nano), v.to_array().map(nano));
            [p[0], p[1], p[2], v[0], v[1], v[2]]
        })
        .collect();
    airborne.sort();
    Snapshot { fields, ledger: world.resource::<MassLedger>().clone(), airborne }
}

/// Runs `scene` with and without the forecast, comparing after every `every` steps; returns the
/// forecast's counters.
fn compare_with_step_by_step(name: &str, scene: &Scene, every: u64) -> (u64, u64) {
    compare_stopping_the_forecast(name, scene, every, None)
}

/// [`compare_with_step_by_step`], the forecast switched off after `stop_at` steps (if given): its held
/// particles go back into the pool and fly on step by step.
fn compare_stopping_the_forecast(name: &str, scene: &Scene, every: u64, stop_at: Option<u64>) -> (u64, u64) {
    let mut apps: Vec<App> = [true, false]
        .into_iter()
        .map(|forecast| {
            let mut s = scene.clone();
            s.simulation.forecast = forecast;
            bevy_shotcrete::scene::headless_app(&s)
        })
        .collect();
    let total = scene.simulation.step_count();
    let mut done = 0;
    while done < total {
        let n = every.min(total - done);
        if stop_at == Some(done) {
            let world = apps[0].world_mut();
            assert!(world.resource::<FlightPlan>().active, "{name}: flight_plan_holds before it is switched off");
            assert!(world.resource::<ParticlePool>().held_len() > 100, "{name}: particles held");
            world.resource_mut::<SimulationSettings>().forecast = false;
        }
        for app in &mut apps {
            steps(app.world_mut(), n);
        }
        done += n;
        let (a, b) = (snapshot(apps[0].world_mut()), snapshot(apps[1].world_mut()));
        let at = format!("{name}, step {done}");
        assert_eq!(a.fields.len(), b.fields.len());
        for ((surface, thick_a, hits_a), (_, thick_b, hits_b)) in a.fields.iter().zip(&b.fields) {
            assert!(hits_a == hits_b, "{at}: hit counts on {surface} differ");
            // The same deposits in the same steps; within a step they may be summed in another order.
            for (&x, &y) in thick_a.iter().zip(thick_b) {
                let (x, y) = (f64::from_bits(x), f64::from_bits(y));
                assert!((x - y).abs() <= 1e-12 * x.abs().max(y.abs()), "{at}: {surface} thickness {x} vs {y}");
            }
        }
        let (la, lb) = (&a.ledger, &b.ledger);
        let counts = |l: &MassLedger| {
            (
                l.emitted_particles,
                l.rebound_events,
                l.detachment_events,
                l.fallout_particles,
                l.out_of_bounds_particles,
                l.expired_particles,
                l.faults.clone(),
            )
        };
        assert_eq!(counts(la), counts(lb), "{at}: ledger counts differ");
        assert!((la.deposited_mass_kg - lb.deposited_mass_kg).abs() <= 1e-12 * lb.deposited_mass_kg.abs(), "{at}");
        // A particle that can never reach a surface again may be retired some steps earlier or later
        // with the forecast (its tests fall in other steps before it meets anything). Every other
        // particle is airborne in both.
        let only_a = a.airborne.iter().filter(|p| b.airborne.binary_search(p).is_err()).count() as i64;
        let only_b = b.airborne.iter().filter(|p| a.airborne.binary_search(p).is_err()).count() as i64;
        let (ua, ub) = (la.unreachable_particles as i64, lb.unreachable_particles as i64);
        assert_eq!(only_a - only_b, ub - ua, "{at}: airborne particles differ otherwise than by early retirement");
        assert!(only_a + only_b <= 10.max(b.airborne.len() as i64 / 20), "{at}: {only_a} + {only_b} differ");
    }
    let forecast = apps[0].world().resource::<FlightPlan>();
    assert!(apps[1].world().resource::<FlightPlan>().forecasts == 0, "{name}: the forecast ran though switched off");
    (forecast.forecasts, forecast.batches)
}

#[test]
fn the_forecast_gives_what_the_step_by_step_systems_give() {
    // The paper's set-up (wall, rebar mesh, ground), shortened: rebounds off bars and wall, flights to
    // the ground, a moving raster.
    let (forecasts, batches) = compare_with_step_by_step("paper", &quick(scene("paper.ron"), 0.4, 0.3), 5);
    assert!(forecasts >= 11_000, "{forecasts} of 12 000 particles forecast (the last few steps' wait)");
    // New particles wait for one another: batches of many steps' emission, not one per step.
    assert!(batches * 5 < 400, "{batches} batches in 400 steps");
    // A tunnel lining flown inside of, and a wall sprayed on one spot until it fails: particles shed by
    // cohesion failure are forecast as they fall (the cushion is off: it would stop the forecast).
    compare_with_step_by_step("tunnel", &quick(scene("tunnel.ron"), 0.3, 0.2), 7);
    let mut overspray = quick(scene("overspray.ron"), 0.6, 1.0);
    for spec in overspray.materials.values_mut() {
        if let MaterialSpec::Custom { cushion, .. } = spec {
            *cushion = None;
        }
    }
    let (forecasts, _) = compare_with_step_by_step("overspray", &overspray, 10);
    assert!(forecasts > 0);
}

#[test]
fn particles_held_by_a_forecast_that_stops_fly_on_step_by_step() {
    // Mid-spray, with particles between the nozzle and the wall, bars and ground: they go back into the
    // pool as they are and the step-by-step systems take them the rest of the way.
    let scene = quick(scene("paper.ron"), 0.4, 0.3);
    let (forecasts, _) = compare_stopping_the_forecast("paper, stopped", &scene, 5, Some(150));
    assert!(forecasts > 3000, "{forecasts} forecast before the stop");
}

#[test]
fn scenes_that_need_step_by_step_flight_do_not_forecast() {
    // The cushion makes rebound depend on the layer already deposited; drag and explicit Euler are not
    // the anchored parabola the forecast flies.
    let base = quick(scene("overspray.ron"), 0.05, 0.2);
    let mut drag = quick(scene("wall.ron"), 0.05, 0.2);
    drag.simulation.drag = Drag::Linear { rate_per_s: 0.1 };
    let mut euler = quick(scene("wall.ron"), 0.05, 0.2);
    euler.simulation.integrator = Integrator::ExplicitEuler;
    for (name, scene) in [("cushion", base), ("drag", drag), ("euler", euler)] {
        let app = simulated(&scene);
        assert_eq!(app.world().resource::<FlightPlan>().forecasts, 0, "{name}");
        assert!(app.world().resource::<MassLedger>().deposited_mass_kg > 0.0, "{name}");
    }
}

#[test]
fn a_flight_longer_than_the_forecast_reaches_is_forecast_again() {
    // At dt = 0.1 ms the forecast reaches 16 384 steps (1.6 s); these particles fly 2.5 s to the wall.
    let settings = SimulationSettings {
        dt_s: 1e-4,
        max_lifetime_s: 10.0,
        bounds: Some(bevy_shotcrete::settings::Bounds { min: (-5.0, -5.0, -30.0), max: (5.0, 5.0, 5.0) }),
        ..Default::default()
    };
    let mut app = app(settings, bevy::math::DVec3::ZERO);
    let wall = SpraySurface {
        shape: SurfaceShape::Rectangle { size_m: (2.0, 2.0) },
        material: MaterialPreset::CatchPlane.material(),
        cell_size_m: 0.1,
    };
    let wall = spawn_at(&mut app, Transform::from_xyz(0.0, 0.0, -25.0), wall);
    let nozzle = spawn_at(&mut app, Transform::IDENTITY, pencil(10.0, 1000.0));
    steps(app.world_mut(), 100);
    app.world_mut().get_mut::<Nozzle>(nozzle).unwrap().enabled = false;
    // The first particle left at t <= 1 ms and arrives 2.5 s later: not before step 25 000.
    steps(app.world_mut(), 24_990 - 100);
    assert_eq!(app.world().get::<SurfaceTally>(wall).unwrap().deposited_particles, 0);
    steps(app.world_mut(), 200);
    let tally = app.world().get::<SurfaceTally>(wall).unwrap();
    let emitted = app.world().resource::<MassLedger>().emitted_particles;
    assert!(emitted >= 9, "{emitted} emitted");
    assert_eq!(tally.deposited_particles, emitted, "every particle arrives, on time");
    let forecast = app.world().resource::<FlightPlan>();
    assert!(forecast.active && forecast.forecasts >= 2 * emitted, "forecast again: {}", forecast.forecasts);
}

#[test]
fn how_a_batch_is_cut_between_the_threads_changes_nothing() {
    // The paper's set-up at full rate: batches of thousands of particles, cut into chunks of one particle,
    // a few, the default and the whole batch that the helper and the stepping thread share as it
    // happens, and not shared at all (no parallel work).
    let run = |chunk: Option<usize>, parallel: bool| {
        let mut scene = quick(scene("paper.ron"), 0.3, 1.0);
        scene.simulation.parallel = parallel;
        let mut app = bevy_shotcrete::scene::headless_app(&scene);
        app.world_mut().resource_mut::<FlightPlan>().chunk_override = chunk;
        steps(app.world_mut(), scene.simulation.step_count());
        let world = app.world_mut();
        assert!(world.resource::<FlightPlan>().batches > 10, "forecast in batches");
        let pool = world.resource::<ParticlePool>();
        let airborne: Vec<[u64; 3]> = pool.airborne_anchors().map(|(p, _, _)| p.to_array().map(f64::to_bits)).collect();
        assert!(airborne.len() > 1000, "{} particles airborne at the end", airborne.len());
        (heightfield_bits(world), world.resource::<MassLedger>().clone(), airborne)
    };
    let reference = run(None, false);
    for chunk in [Some(1), Some(7), None, Some(usize::MAX)] {
        let split = run(chunk, true);
        assert!(split.1 == reference.1, "chunks of {chunk:?}: ledgers differ");
        assert!(split.2 == reference.2, "chunks of {chunk:?}: airborne particles differ");
        assert!(split.0 == reference.0, "chunks of {chunk:?}: heightfields differ");
    }
}
