//! Flights planned past moving robots against the step-by-step casts: the same impacts on every link,
//! the same heightfields, the same bits on any number of threads.

use bevy::prelude::*;
use bevy_shotcrete::flight_plan::FlightPlan;
use bevy_shotcrete::particles::MassLedger;
use bevy_shotcrete::scene::Scene;
use bevy_shotcrete::surfaces::obstacle::{ObstacleSet, ObstacleTally};

use crate::common;

/// What a run has left behind after some steps.
struct Snapshot {
    fields: Vec<(String, Vec<u64>, Vec<u32>)>,
    ledger: MassLedger,
    tallies: Vec<(String, ObstacleTally)>,
}

fn snapshot(world: &mut World) -> Snapshot {
    let fields = common::heightfield_bits(world);
    let tallies = world.resource::<ObstacleSet>().obstacles.iter().map(|o| (o.name.clone(), o.tally.clone())).collect();
    Snapshot { fields, ledger: world.resource::<MassLedger>().clone(), tallies }
}

fn app(scene: &Scene, forecast: bool, parallel: bool) -> App {
    let mut s = scene.clone();
    s.simulation.forecast = forecast;
    let mut app = crate::app_for(&s).unwrap_or_else(|e| panic!("{e}"));
    app.world_mut().resource_mut::<bevy_shotcrete::SimulationSettings>().parallel = parallel;
    app
}

/// Sums over a step's particles may be added in another order: equal to a relative 1e-12.
fn close(x: f64, y: f64) -> bool {
    (x - y).abs() <= 1e-12 * x.abs().max(y.abs())
}

/// Runs `scene` with the flight plan and step by step, comparing every `every` steps; returns the impacts
/// on obstacles and the particles forecast.
fn compare(name: &str, scene: &Scene, every: u64) -> (u64, u64) {
    let mut apps = [app(scene, true, true), app(scene, false, true)];
    let total = scene.simulation.step_count();
    let mut done = 0;
    while done < total {
        let n = every.min(total - done);
        for app in &mut apps {
            bevy_shotcrete::steps(app.world_mut(), n);
        }
        done += n;
        let at = format!("{name}, step {done}");
        let (a, b) = (snapshot(apps[0].world_mut()), snapshot(apps[1].world_mut()));
        for ((surface, thick_a, hits_a), (_, thick_b, hits_b)) in a.fields.iter().zip(&b.fields) {
            assert!(hits_a == hits_b, "{at}: hit counts on {surface} differ");
            for (&x, &y) in thick_a.iter().zip(thick_b) {
                let (x, y) = (f64::from_bits(x), f64::from_bits(y));
                assert!(close(x, y), "{at}: {surface} thickness {x} vs {y}");
            }
        }
        let counts = |l: &MassLedger| {
            (
                l.emitted_particles,
                l.rebound_events,
                l.obstacle_particles,
                l.detachment_events,
                l.fallout_particles,
                l.out_of_bounds_particles,
                l.expired_particles,
                l.faults.clone(),
            )
        };
        assert_eq!(counts(&a.ledger), counts(&b.ledger), "{at}: ledger counts differ");
        assert!(close(a.ledger.deposited_mass_kg, b.ledger.deposited_mass_kg), "{at}: deposited mass");
        assert!(close(a.ledger.obstacle_mass_kg, b.ledger.obstacle_mass_kg), "{at}: mass on the machine");
        assert_eq!(a.tallies.len(), b.tallies.len());
        for ((link, ta), (_, tb)) in a.tallies.iter().zip(&b.tallies) {
            let counts = |t: &ObstacleTally| (t.impacts, t.rebounds, t.adhered_particles, t.max_impact_speed_m_s);
            assert_eq!(counts(ta), counts(tb), "{at}: impacts on {link}");
            assert!(close(ta.struck_mass_kg, tb.struck_mass_kg), "{at}: mass struck on {link}");
            assert!(close(ta.adhered_mass_kg, tb.adhered_mass_kg), "{at}: mass adhered on {link}");
            assert!(close(ta.impact_energy_j, tb.impact_energy_j), "{at}: impact energy on {link}");
        }
    }
    let world = apps[0].world();
    assert!(world.resource::<ObstacleSet>().planned.is_some(), "{name}: every obstacle planned");
    assert_eq!(apps[1].world().resource::<FlightPlan>().forecasts, 0, "{name}: the step-by-step run forecast");
    let impacts = world.resource::<ObstacleSet>().obstacles.iter().map(|o| o.tally.impacts).sum();
    (impacts, world.resource::<FlightPlan>().forecasts)
}

/// The arm's raster, a sixth of it, at a fifth of the rate: rebound from the wall strikes the arm.
fn arm_scene() -> Scene {
    common::quick(common::scene("robot_wall.ron"), 2.0, 0.2)
}

/// The boom's raster in the tunnel, its first passes at a quarter of the rate.
fn boom_scene() -> Scene {
    common::quick(common::scene("boom_tunnel.ron"), 4.0, 0.25)
}

#[test]
fn flights_planned_past_a_moving_arm_strike_what_the_step_by_step_casts_strike() {
    let (impacts, forecasts) = compare("robot_wall", &arm_scene(), 97);
    assert!(impacts > 100, "rebound strikes the arm and the pedestal: {impacts} impacts");
    assert!(forecasts >= 15_000, "flights planned: {forecasts}");
}

#[test]
fn flights_planned_past_a_moving_boom_strike_what_the_step_by_step_casts_strike() {
    let (impacts, forecasts) = compare("boom_tunnel", &boom_scene(), 151);
    assert!(impacts > 50, "rebound strikes the boom: {impacts} impacts");
    assert!(forecasts >= 80_000, "flights planned: {forecasts}");
}

#[test]
fn flights_planned_past_robots_are_the_same_bits_on_one_thread_and_on_many() {
    for (name, scene) in [("robot_wall", arm_scene()), ("boom_tunnel", boom_scene())] {
        for forecast in [true, false] {
            let mut apps = [app(&scene, forecast, true), app(&scene, forecast, false)];
            for app in &mut apps {
                bevy_shotcrete::steps(app.world_mut(), scene.simulation.step_count());
            }
            let (a, b) = (snapshot(apps[0].world_mut()), snapshot(apps[1].world_mut()));
            let at = format!("{name}, forecast {forecast}");
            assert!(a.fields == b.fields, "{at}: heightfields differ");
            assert_eq!(format!("{:?}", a.ledger), format!("{:?}", b.ledger), "{at}: ledgers differ");
            assert_eq!(a.tallies, b.tallies, "{at}: obstacle tallies differ");
        }
    }
}

#[test]
fn the_closed_form_cylinder_cast_finds_where_a_segment_first_enters() {
    use bevy::math::DVec3;
    use rand::{Rng, SeedableRng};
    let (h, r) = (0.4, 0.08);
    let inside = |p: DVec3| p.y.abs() <= h && p.x.hypot(p.z) <= r;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
    let (mut hits, mut from_inside) = (0, 0);
    // Rapier's own cylinder cast (GJK iterations) stops up to millimetres short of the caps and turns its
    // normal by up to 15 degrees near a rim: the answer is checked against the segment sampled finely.
    const SAMPLES: usize = 20_000;
    for _ in 0..4_000 {
        let o = DVec3::new(rng.random_range(-0.3..0.3), rng.random_range(-0.7..0.7), rng.random_range(-0.3..0.3));
        let d = DVec3::new(rng.random_range(-0.4..0.4), rng.random_range(-0.8..0.8), rng.random_range(-0.4..0.4));
        let ours = bevy_shotcrete_robot::plan::cylinder_entry(o, d, h, r);
        if inside(o) {
            from_inside += 1;
            assert!(ours.is_none(), "{o} {d}: a segment from inside enters at {ours:?}");
            continue;
        }
        let first = (0..=SAMPLES).map(|k| k as f64 / SAMPLES as f64).find(|&t| inside(o + d * t));
        match (ours, first) {
            (Some((t, n)), Some(sampled)) => {
                hits += 1;
                assert!(t <= sampled && sampled - t <= 1.0 / SAMPLES as f64 + 1e-12, "{o} {d}: {t} vs {sampled}");
                // On the wall or a cap, the normal square to it, against the segment.
                let p = o + d * t;
                let on_wall = (p.x.hypot(p.z) - r).abs() < 1e-12 && p.y.abs() <= h + 1e-12;
                let on_cap = (p.y.abs() - h).abs() < 1e-12 && p.x.hypot(p.z) <= r + 1e-12;
                let exact = if on_wall { DVec3::new(p.x / r, 0.0, p.z / r) } else { DVec3::Y * p.y.signum() };
                assert!(on_wall || on_cap, "{o} {d}: {p} is not on the cylinder");
                assert!((n - exact).length() < 1e-12 && n.dot(d) < 0.0, "{o} {d}: normal {n} at {p}");
            }
            (None, None) => {}
            // A graze shorter than a sample either way.
            (Some((t, _)), None) => {
                let p = o + d * t;
                assert!(inside(p + d * 1e-9) || !inside(o + d * (t + 1.0 / SAMPLES as f64)), "{o} {d}: {t}");
            }
            (None, Some(sampled)) => panic!("{o} {d}: inside at {sampled}, but no entry found"),
        }
    }
    assert!(hits > 300 && from_inside > 20, "{hits} hits, {from_inside} from inside");
}
