//! Physics through the running app, against analytic answers and statistical bounds.

use crate::common::*;
use bevy::prelude::*;
use bevy_shotcrete::prelude::*;
use bevy_shotcrete::steps;

fn no_gravity_settings(dt: f64) -> SimulationSettings {
    SimulationSettings {
        dt_s: dt,
        bounds: Some(bevy_shotcrete::settings::Bounds { min: (-10.0, -10.0, -10.0), max: (10.0, 10.0, 10.0) }),
        ..Default::default()
    }
}

#[test]
fn gravity_flight_follows_the_parabola_with_the_exact_integrator() {
    let mut app =
        app(SimulationSettings { dt_s: 0.001, ..Default::default() }, bevy::math::DVec3::new(0.0, -9.81, 0.0));
    // 1000 particles/s at dt = 1 ms: one particle at the very end of the first step.
    let origin = Vec3::new(0.5, 1.0, -2.0);
    let aim = Transform::from_translation(origin).looking_at(origin + Vec3::new(1.0, 1.0, 0.3), Vec3::Y);
    let nozzle = spawn_at(&mut app, aim, pencil(20.0, 1000.0));
    steps(app.world_mut(), 1);
    app.world_mut().get_mut::<Nozzle>(nozzle).unwrap().enabled = false;
    steps(app.world_mut(), 700);
    let pool = app.world().resource::<ParticlePool>();
    assert_eq!(pool.airborne_len(), 1);
    let t = 0.7;
    // The spray axis as the emitter sees it: the global transform's rotation, taken to f64.
    let axis = GlobalTransform::from(aim).to_scale_rotation_translation().1.as_dquat() * bevy::math::DVec3::NEG_Z;
    let v0 = axis * 20.0;
    let g = bevy::math::DVec3::new(0.0, -9.81, 0.0);
    let expected = origin.as_dvec3() + v0 * t + g * (0.5 * t * t);
    let now = app.world().resource::<SimulationClock>().time_s;
    let (position, velocity) = pool.airborne_states(now, g).next().expect("one particle airborne");
    let err = (position - expected).length();
    assert!(err < 1e-6, "position off the parabola by {err} m");
    let verr = (velocity - (v0 + g * t)).length();
    assert!(verr < 1e-9, "velocity off by {verr} m/s (position {err} m)");
}

/// Fires `n` particles at `angle_deg` from the normal at a wall with no gravity and returns the wall's
/// tally (rebounded particles fly away for good).
fn fire_at_wall(angle_deg: f32, material: SurfaceMaterial, n: u64) -> (SurfaceTally, App) {
    // Without skipping, rebounded particles stay in the pool (they would be retired early as unreachable).
    let settings = SimulationSettings { skip_free_flight: false, ..no_gravity_settings(0.001) };
    let mut app = app(settings, bevy::math::DVec3::ZERO);
    let wall = spawn_at(
        &mut app,
        Transform::IDENTITY,
        SpraySurface { shape: SurfaceShape::Rectangle { size_m: (4.0, 4.0) }, material, cell_size_m: 0.1 },
    );
    let dir = Vec3::new(angle_deg.to_radians().sin(), 0.0, -angle_deg.to_radians().cos());
    let start = -dir * 1.0;
    let tip = Transform::from_translation(start).looking_to(dir, Vec3::Y);
    let nozzle = spawn_at(&mut app, tip, pencil(30.0, n as f64 * 10.0));
    steps(app.world_mut(), 100);
    app.world_mut().get_mut::<Nozzle>(nozzle).unwrap().enabled = false;
    steps(app.world_mut(), 200);
    let tally = app.world().get::<SurfaceTally>(wall).unwrap().clone();
    (tally, app)
}

#[test]
fn rebound_fraction_matches_the_table_within_a_99_percent_binomial_interval() {
    let curve = vec![(0.0, 0.1), (45.0, 0.3), (90.0, 0.7)];
    for (angle, expected) in [(0.0f32, 0.1), (30.0, 0.1 + 0.2 * 30.0 / 45.0), (60.0, 0.3 + 0.4 * 15.0 / 45.0)] {
        let (tally, _) = fire_at_wall(angle, material(curve.clone(), 0.5, 0.5), 20_000);
        assert_eq!(tally.impacts, 20_000, "every particle strikes the wall once");
        let fraction = tally.rebounds as f64 / tally.impacts as f64;
        let half_width = 2.576 * (expected * (1.0 - expected) / tally.impacts as f64).sqrt();
        assert!(
            (fraction - expected).abs() <= half_width,
            "at {angle} deg: rebound fraction {fraction:.4}, table {expected:.4} +- {half_width:.4}"
        );
        // Adhesion is the complement: 1 - p of the particles stay.
        assert_eq!(tally.deposited_particles + tally.rebounds, tally.impacts);
    }
}

#[test]
fn restitution_scales_the_normal_and_tangential_parts() {
    // Always rebound: every particle leaves with (e_t v_t, -e_n v_n).
    let (tally, app) = fire_at_wall(40.0, material(vec![(0.0, 1.0)], 0.3, 0.8), 200);
    assert_eq!(tally.rebounds, 200);
    let pool = app.world().resource::<ParticlePool>();
    assert!(pool.airborne_len() > 0);
    let dir = Vec3::new(40f32.to_radians().sin(), 0.0, -40f32.to_radians().cos());
    let tip = Transform::from_translation(-dir).looking_to(dir, Vec3::Y);
    let v_in =
        GlobalTransform::from(tip).to_scale_rotation_translation().1.as_dquat() * bevy::math::DVec3::NEG_Z * 30.0;
    let expected = bevy::math::DVec3::new(v_in.x * 0.8, v_in.y * 0.8, -v_in.z * 0.3);
    for (_, v, _) in pool.airborne_anchors() {
        assert!((v - expected).length() < 1e-9, "{v} vs {expected}");
    }
}

/// Fires 1000 particles at 40 m/s from 1.37 m at an 8 mm bar, every line through it (a 4 mm aperture);
/// returns how many the bar caught and how many escaped the scene.
fn fire_at_a_bar(dt: f64, test: CollisionTest) -> (u64, u64) {
    let mut settings = no_gravity_settings(dt);
    settings.collision_test = test;
    let mut app = app(settings, bevy::math::DVec3::ZERO);
    let bar = spawn_at(
        &mut app,
        Transform::IDENTITY,
        SpraySurface {
            shape: SurfaceShape::Cylinder { radius_m: 0.004, length_m: 1.0, arc_deg: (0.0, 360.0) },
            material: MaterialPreset::CatchPlane.material(),
            cell_size_m: 0.001,
        },
    );
    let tip = Transform::from_xyz(0.0, 0.0, 1.37).looking_at(Vec3::ZERO, Vec3::Y);
    let mut nozzle = pencil(40.0, 10_000.0);
    nozzle.aperture_diameter_m = 0.004;
    let nozzle = spawn_at(&mut app, tip, nozzle);
    let n = (0.1 / dt).round() as u64;
    steps(app.world_mut(), n);
    app.world_mut().get_mut::<Nozzle>(nozzle).unwrap().enabled = false;
    steps(app.world_mut(), 2 * n);
    let ledger = app.world().resource::<MassLedger>();
    assert_eq!(ledger.emitted_particles, 1000);
    (app.world().get::<SurfaceTally>(bar).unwrap().deposited_particles, ledger.escaped_particles)
}

#[test]
fn the_end_point_test_tunnels_through_a_bar_where_the_segment_test_does_not() {
    // At 10 ms a step covers 40 cm: only the particles whose end point happens to fall inside the bar
    // (8 mm of the 40 cm, about 2 %) are caught by the end-point test, while the segment test catches all.
    let (end_point, passed) = fire_at_a_bar(0.01, CollisionTest::EndPoint);
    assert!(end_point < 100, "the end-point test caught {end_point} of 1000 at 10 ms");
    assert_eq!(end_point + passed, 1000, "the others flew through and out of the scene");
    // Steps of 0.1 ms (4 mm, half the bar) leave an end point inside the bar for every particle.
    assert_eq!(fire_at_a_bar(1e-4, CollisionTest::EndPoint).0, 1000);
}

#[test]
fn no_tunnelling_through_an_8_mm_bar_at_10_ms_and_40_m_per_s() {
    // Every particle's line passes through the bar; the segment test catches them all at 40 cm per step.
    let (caught, escaped) = fire_at_a_bar(0.01, CollisionTest::Segment);
    assert_eq!(caught, 1000, "particles passed through the bar");
    assert_eq!(escaped, 0);
}

#[test]
fn no_tunnelling_through_a_thin_wall_however_long_the_step() {
    // Rebounding (restitution 1) between two walls 5 cm apart at 40 m/s with dt = 10 ms: each 40 cm
    // segment bounces several times within one step, and no particle may ever leave the gap.
    let mut app = app(no_gravity_settings(0.01), bevy::math::DVec3::ZERO);
    let bouncy = material(vec![(0.0, 1.0)], 1.0, 1.0);
    for z in [-0.025f32, 0.025] {
        spawn_at(
            &mut app,
            Transform::from_xyz(0.0, 0.0, z),
            SpraySurface {
                shape: SurfaceShape::Rectangle { size_m: (100.0, 100.0) },
                material: bouncy.clone(),
                cell_size_m: 1.0,
            },
        );
    }
    app.world_mut().resource_mut::<SimulationSettings>().max_impacts_per_step = 1000;
    let tip = Transform::from_xyz(0.0, 0.0, 0.0).looking_to(Vec3::new(0.05, 0.0, -1.0), Vec3::Y);
    spawn_at(&mut app, tip, pencil(40.0, 1000.0));
    for _ in 0..20 {
        steps(app.world_mut(), 1);
        let (pool, now) = (app.world().resource::<ParticlePool>(), app.world().resource::<SimulationClock>().time_s);
        for (p, _) in pool.airborne_states(now, bevy::math::DVec3::ZERO) {
            assert!(p.z.abs() < 0.025, "a particle escaped the gap: {p}");
        }
    }
    assert!(app.world().resource::<MassLedger>().rebound_events > 100);
}

#[test]
fn ledger_balances_every_step_from_heightfields_pool_and_escapes() {
    let scene = quick(scene("wall.ron"), 0.4, 0.2);
    let mut app = bevy_shotcrete::scene::headless_app(&scene);
    let mut surfaces = app.world_mut().query::<(&SpraySurface, &Heightfield)>();
    for _ in 0..400 {
        steps(app.world_mut(), 1);
        let world = app.world_mut();
        let on_surfaces: f64 = surfaces.iter(world).map(|(s, hf)| hf.volume() * s.material.density_kg_m3).sum();
        let airborne = world.resource::<ParticlePool>().total_mass();
        let ledger = world.resource::<MassLedger>();
        let emitted = ledger.emitted_mass_kg;
        let residual = emitted - (on_surfaces + airborne + ledger.escaped_mass_kg);
        assert!(residual.abs() <= 1e-9 * emitted.max(1e-12), "residual {residual} kg of {emitted} kg");
        assert!((ledger.deposited_mass_kg - on_surfaces).abs() <= 1e-9 * emitted.max(1e-12));
    }
    let ledger = app.world().resource::<MassLedger>();
    assert!(ledger.deposited_mass_kg > 0.0 && ledger.rebound_events > 0);
}

#[test]
fn a_full_pool_holds_emission_back_and_counts_it() {
    let mut app = app(SimulationSettings { pool_capacity: 50, ..Default::default() }, bevy::math::DVec3::ZERO);
    spawn_at(&mut app, Transform::IDENTITY, pencil(1.0, 10_000.0));
    steps(app.world_mut(), 10);
    let ledger = app.world().resource::<MassLedger>();
    assert_eq!(app.world().resource::<ParticlePool>().airborne_len(), 50);
    assert_eq!(ledger.emitted_particles, 50);
    assert_eq!(ledger.held_back_particles, 100 - 50);
    assert!((ledger.emitted_mass_kg - 50.0 * 1e-4).abs() < 1e-15);
}

#[test]
fn the_simulation_follows_virtual_time_when_driven_by_the_app() {
    use bevy::time::TimeUpdateStrategy;
    let mut app = App::new();
    app.add_plugins((MinimalPlugins, TransformPlugin, ShotcretePlugins))
        .insert_resource(TimeUpdateStrategy::ManualDuration(std::time::Duration::from_millis(16)));
    app.world_mut().spawn((pencil(10.0, 1000.0), Transform::IDENTITY));
    for _ in 0..11 {
        app.update();
    }
    // The first update advances time by zero; ten more cover 160 ms: 160 steps of 1 ms.
    let clock = app.world().resource::<SimulationClock>();
    assert_eq!(clock.steps, 160);
    assert_eq!(app.world().resource::<MassLedger>().emitted_particles, 160);
}

#[test]
fn the_same_seed_gives_bit_identical_heightfields() {
    let run = |seed: u64| {
        let mut scene = quick(scene("rebar.ron"), 0.3, 0.2);
        scene.simulation.seed = seed;
        let mut app = simulated(&scene);
        (heightfield_bits(app.world_mut()), app.world().resource::<MassLedger>().clone())
    };
    let (a, la) = run(7);
    let (b, lb) = run(7);
    let (c, _) = run(8);
    assert_eq!(la, lb);
    assert!(a == b, "same seed, different heightfields");
    assert!(a != c, "a different seed should change the result");
}

#[test]
fn rebar_casts_a_shadow_on_the_wall_behind_it() {
    // One horizontal bar 25 mm thick, 5 cm in front of a wall, sprayed perpendicular from 1 m with no
    // gravity: the wall cells right behind it get far less than those beside them.
    let mut app = app(no_gravity_settings(0.001), bevy::math::DVec3::ZERO);
    let wall = spawn_at(
        &mut app,
        Transform::IDENTITY,
        SpraySurface {
            shape: SurfaceShape::Rectangle { size_m: (1.0, 1.0) },
            material: MaterialPreset::CatchPlane.material(),
            cell_size_m: 0.01,
        },
    );
    spawn_at(
        &mut app,
        Transform::from_xyz(0.0, 0.0, 0.05).with_rotation(Quat::from_rotation_z(std::f32::consts::FRAC_PI_2)),
        SpraySurface {
            shape: SurfaceShape::Cylinder { radius_m: 0.0125, length_m: 1.0, arc_deg: (0.0, 360.0) },
            material: MaterialPreset::CatchPlane.material(),
            cell_size_m: 0.005,
        },
    );
    let mut nozzle = pencil(30.0, 100_000.0);
    nozzle.spread_deg = 20.0;
    spawn_at(&mut app, Transform::from_xyz(0.0, 0.0, 1.0).looking_at(Vec3::ZERO, Vec3::Y), nozzle);
    steps(app.world_mut(), 200);
    let hf = app.world().get::<Heightfield>(wall).unwrap();
    // Row j covers v in [j, j+1) cm; the bar's axis is at v = 50 cm. Its shadow from a point 1 m away is
    // 25 * 1.0 / 0.95 = 26 mm wide: rows 49 and 50 lie inside it; rows 44 and 56 are clear.
    let row = |j: usize| (45..55).map(|i| hf.thickness[j * hf.nu + i]).sum::<f64>();
    let (shadow, beside) = (row(49) + row(50), row(44) + row(56));
    assert!(beside > 0.0);
    assert!(shadow < 0.02 * beside, "shadow {shadow}, beside {beside}");
}

#[test]
fn skipping_provably_free_flight_changes_no_result() {
    // With skip_free_flight the collision tests of provably free steps are skipped and particles that can
    // never reach a surface again are retired early: nothing that lands may change. Bars (box and wall
    // bounds), a tunnel lining (from inside) and flight with drag (only the closing part of a velocity
    // counts) each take their own branch of the bound.
    let bars = quick(scene("rebar.ron"), 0.8, 0.2);
    let mut tunnel = quick(scene("tunnel.ron"), 0.4, 0.2);
    tunnel.simulation.bounds = None;
    let mut drag = bars.clone();
    drag.simulation.drag = Drag::Quadratic { coefficient_per_m: 0.023 };
    for (name, base) in [("rebar", bars), ("tunnel", tunnel), ("rebar with drag", drag)] {
        let run = |skip: bool| {
            let mut scene = base.clone();
            scene.simulation.skip_free_flight = skip;
            // Stepping with and without skipping; the forecast (which needs skipping) is compared with
            // stepping in tests/forecast.rs.
            scene.simulation.forecast = false;
            let mut app = simulated(&scene);
            let world = app.world_mut();
            let fields = heightfield_bits(world);
            let pool = world.resource::<ParticlePool>();
            let mut airborne: Vec<[u64; 3]> =
                pool.airborne_anchors().map(|(p, _, _)| p.to_array().map(f64::to_bits)).collect();
            airborne.sort();
            (fields, world.resource::<MassLedger>().clone(), airborne)
        };
        let (with, without) = (run(true), run(false));
        // The same particles land in the same cells. Early retirement rearranges the pool (retirement
        // moves the last particle into the freed slot), so a step's deposits may reach a cell in another
        // order: the sums then agree to rounding, not always to the bit.
        assert_eq!(with.0.len(), without.0.len());
        for ((name_a, thick_a, hits_a), (_, thick_b, hits_b)) in with.0.iter().zip(&without.0) {
            assert!(hits_a == hits_b, "{name}: hit counts on {name_a} differ");
            for (&x, &y) in thick_a.iter().zip(thick_b) {
                let (x, y) = (f64::from_bits(x), f64::from_bits(y));
                assert!((x - y).abs() <= 1e-12 * x.abs().max(y.abs()), "{name}: {name_a} thickness {x} vs {y}");
            }
        }
        let (a, b) = (&with.1, &without.1);
        assert_eq!(
            (a.emitted_particles, a.rebound_events, a.deposited_mass_kg),
            (b.emitted_particles, b.rebound_events, b.deposited_mass_kg),
            "{name}"
        );
        assert!(
            b.unreachable_particles == 0 && (name != "rebar" || a.unreachable_particles > 0),
            "{name}: {} and {} retired early",
            a.unreachable_particles,
            b.unreachable_particles
        );
        // Each early-retired particle is, without skipping, still airborne or retired later out of bounds;
        // every particle still airborne with skipping is airborne without it too, bit for bit.
        let later_out = b.out_of_bounds_particles - a.out_of_bounds_particles;
        assert_eq!(with.2.len() as u64 + a.unreachable_particles, without.2.len() as u64 + later_out, "{name}");
        assert!(with.2.iter().all(|p| without.2.binary_search(p).is_ok()), "{name}: an airborne particle differs");
        assert!(a.deposited_mass_kg > 0.0, "{name}: nothing landed");
    }
}

#[test]
fn parallel_and_sequential_runs_give_the_same_bits() {
    let run = |parallel: bool| {
        // Full rate: several thousand particles airborne, so both systems split into several chunks.
        let mut scene = quick(scene("rebar.ron"), 0.3, 1.0);
        scene.simulation.parallel = parallel;
        let mut app = simulated(&scene);
        let world = app.world_mut();
        let pool = world.resource::<ParticlePool>();
        assert!(pool.airborne_len() > 5000, "too few particles to split: {}", pool.airborne_len());
        let airborne: Vec<[u64; 3]> = pool.airborne_anchors().map(|(p, _, _)| p.to_array().map(f64::to_bits)).collect();
        (heightfield_bits(world), world.resource::<MassLedger>().clone(), airborne)
    };
    let (a, b) = (run(true), run(false));
    assert!(a.1 == b.1, "ledgers differ");
    assert!(a.2 == b.2, "airborne particles differ (same order expected)");
    assert!(a.0 == b.0, "heightfields differ");
}

#[test]
fn particles_coming_to_rest_on_a_rebounding_floor_neither_leak_nor_jitter() {
    // A floor that always rebounds (restitution 0.5 normal, 0.9 tangential): particles dropped onto it
    // bounce lower and lower until the impacts of one step run out and they adhere. None may ever pass
    // below the floor or climb above the height they fell from.
    let mut app =
        app(SimulationSettings { dt_s: 0.001, ..Default::default() }, bevy::math::DVec3::new(0.0, -9.81, 0.0));
    spawn_at(
        &mut app,
        Transform::from_rotation(Quat::from_rotation_x(-std::f32::consts::FRAC_PI_2)),
        SpraySurface {
            shape: SurfaceShape::Rectangle { size_m: (10.0, 10.0) },
            material: material(vec![(0.0, 1.0)], 0.5, 0.9),
            cell_size_m: 0.1,
        },
    );
    let tip = Transform::from_xyz(0.0, 0.1, 0.0).looking_to(Vec3::new(0.3, -1.0, 0.0), Vec3::X);
    let mut nozzle = pencil(0.5, 5000.0);
    nozzle.spread_deg = 60.0;
    let nozzle = spawn_at(&mut app, tip, nozzle);
    steps(app.world_mut(), 20);
    app.world_mut().get_mut::<Nozzle>(nozzle).unwrap().enabled = false;
    // The floor as the simulation sees it: its pose passes through an f32 quaternion, so it is level only
    // to about 1e-8 rad; "below" is measured against that plane.
    let frame = *app.world().resource::<bevy_shotcrete::SurfaceIndex>().surfaces[0].shape.frame();
    for _ in 0..3000 {
        steps(app.world_mut(), 1);
        let (pool, now) = (app.world().resource::<ParticlePool>(), app.world().resource::<SimulationClock>().time_s);
        for (p, _) in pool.airborne_states(now, bevy::math::DVec3::new(0.0, -9.81, 0.0)) {
            let height = (p - frame.origin).dot(frame.z);
            assert!(height > 0.0, "a particle leaked through the floor: {p}, {height} m");
            assert!(height < 0.12, "a particle gained height: {p}");
        }
    }
    let ledger = app.world().resource::<MassLedger>();
    assert_eq!(app.world().resource::<ParticlePool>().len(), 0, "all have come to rest");
    assert_eq!(ledger.escaped_particles, 0);
    // From 1.5 m/s each impact halves the normal speed: about five bounces before 0.05 m/s, the rest speed.
    assert!(ledger.rebound_events >= 3 * ledger.emitted_particles, "they bounced several times first");
}

#[test]
fn a_tunnel_two_kilometres_from_the_origin_gives_the_same_deposit() {
    let at = |offset: f64| {
        let mut scene = quick(scene("tunnel.ron"), 0.4, 0.3);
        let shift = |t: &mut (f64, f64, f64)| t.0 += offset;
        for s in &mut scene.surfaces {
            shift(&mut s.pose.translation);
        }
        for n in &mut scene.nozzles {
            shift(&mut n.pose.translation);
            if let Some(target) = &mut n.pose.look_at {
                shift(target);
            }
        }
        if let Some(b) = &mut scene.simulation.bounds {
            shift(&mut b.min);
            shift(&mut b.max);
        }
        let mut app = simulated(&scene);
        let world = app.world_mut();
        let mut q = world.query::<(&Name, &Heightfield)>();
        let lining = q.iter(world).find(|(n, _)| n.as_str() == "lining").unwrap().1.clone();
        (lining, world.resource::<MassLedger>().clone())
    };
    let (near, ledger_near) = at(0.0);
    let (far, ledger_far) = at(2000.0);
    assert_eq!(ledger_near.emitted_particles, ledger_far.emitted_particles);
    // Poses pass through f32 transforms (0.1 mm steps at 2 km): the deposit may differ only by that.
    let misplaced: f64 = near.thickness.iter().zip(&far.thickness).map(|(a, b)| (a - b).abs()).sum::<f64>();
    let total: f64 = near.thickness.iter().sum();
    assert!(misplaced / total < 0.02, "{:.4} of the lining deposit moved", misplaced / total);
    let rel = (ledger_near.deposited_mass_kg - ledger_far.deposited_mass_kg).abs() / ledger_near.deposited_mass_kg;
    assert!(rel < 0.01, "deposited mass differs by {rel}");
}

#[test]
fn a_surface_moved_into_the_path_of_skipping_particles_is_still_hit() {
    // Particles fly toward a far wall, provably free for many steps; a second wall is then moved into
    // their path. Their collision-free time was bounded against the old layout and must not carry over.
    let mut app = app(no_gravity_settings(0.001), bevy::math::DVec3::ZERO);
    let far = SpraySurface {
        shape: SurfaceShape::Rectangle { size_m: (4.0, 4.0) },
        material: MaterialPreset::CatchPlane.material(),
        cell_size_m: 0.1,
    };
    spawn_at(&mut app, Transform::from_xyz(0.0, 0.0, -5.0), far.clone());
    let near = spawn_at(&mut app, Transform::from_xyz(0.0, 0.0, -50.0), far);
    let nozzle = spawn_at(&mut app, Transform::IDENTITY, pencil(10.0, 1000.0));
    steps(app.world_mut(), 10);
    app.world_mut().get_mut::<Nozzle>(nozzle).unwrap().enabled = false;
    steps(app.world_mut(), 5);
    // The particles are between z = -0.15 and 0; move the second wall to z = -1 in front of them.
    let moved = Transform::from_xyz(0.0, 0.0, -1.0);
    app.world_mut().entity_mut(near).insert((moved, GlobalTransform::from(moved)));
    steps(app.world_mut(), 300);
    let tally = app.world().get::<SurfaceTally>(near).unwrap();
    assert_eq!(tally.deposited_particles, 10, "every particle struck the wall moved into its path");
}
