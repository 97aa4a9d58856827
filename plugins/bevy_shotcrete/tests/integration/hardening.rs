//! Hardening: fuzzed scene loading, property-tested geometry, numeric guards, bounded memory.

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::common::*;
use bevy::math::{DQuat, DVec2, DVec3};
use bevy::prelude::*;
use bevy_shotcrete::physics::ballistics::Flight;
use bevy_shotcrete::physics::geometry::{Frame, PlacedShape, reflect};
use bevy_shotcrete::physics::rng::ParticleRng;
use bevy_shotcrete::prelude::*;
use bevy_shotcrete::scene::Scene;
use bevy_shotcrete::settings::ContactLimits;
use bevy_shotcrete::steps;
use bevy_shotcrete::surfaces::contact::resolve_step;
use bevy_shotcrete::surfaces::surface::SurfaceIndex;
use proptest::prelude::*;
use rand::{Rng, SeedableRng};

// ---------------------------------------------------------------------------------------------------
// Fuzzing the scene loader
// ---------------------------------------------------------------------------------------------------

fn corpus() -> Vec<(PathBuf, Vec<u8>)> {
    let root = Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."));
    let mut seeds = Vec::new();
    for dir in [root.join("scenes"), root.join("plugins/bevy_shotcrete/tests/fuzz_corpus")] {
        let mut entries: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().path()).collect();
        entries.sort();
        for p in entries {
            seeds.push((p.clone(), std::fs::read(&p).unwrap()));
        }
    }
    seeds
}

const TOKENS: &[&str] = &[
    "NaN",
    "inf",
    "-inf",
    "-1.0",
    "0",
    "0.0",
    "1e308",
    "-1e308",
    "1e-320",
    "999999999999999999999",
    "18446744073709551615",
    "1000000000000",
    "1e9",
    "(",
    ")",
    "[",
    "]",
    "{",
    "}",
    ",",
    ":",
    "\"",
    "Some(",
    "None",
    "Rectangle",
    "Cylinder",
    "Preset(WetMix)",
    "AlwaysAdhere",
    "Curve([])",
    "Curve([(90.0, 0.5), (0.0, 0.1)])",
    "//",
    "/*",
    "\u{0}",
    "é",
];

/// One mutation of `input`, driven by `rng`.
fn mutate(input: &[u8], rng: &mut impl Rng) -> Vec<u8> {
    let mut out = input.to_vec();
    for _ in 0..rng.random_range(1..=4) {
        let len = out.len().max(1);
        let at = rng.random_range(0..len).min(out.len());
        match rng.random_range(0..6) {
            0 if !out.is_empty() => {
                let i = at.min(out.len() - 1);
                out[i] ^= 1 << rng.random_range(0..8);
            }
            1 => {
                let end = (at + rng.random_range(0..64)).min(out.len());
                out.drain(at..end);
            }
            2 => {
                let end = (at + rng.random_range(0..64)).min(out.len());
                let piece: Vec<u8> = out[at..end].to_vec();
                let to = rng.random_range(0..=out.len());
                out.splice(to..to, piece);
            }
            3 | 4 => {
                let token = TOKENS[rng.random_range(0..TOKENS.len())].as_bytes();
                out.splice(at..at, token.iter().copied());
            }
            _ => {
                // Replace the number starting at or after `at` with an extreme one.
                if let Some(start) = out[at..].iter().position(|b| b.is_ascii_digit()).map(|p| p + at) {
                    let end = out[start..]
                        .iter()
                        .position(|b| !(b.is_ascii_digit() || *b == b'.' || *b == b'e' || *b == b'-'))
                        .map_or(out.len(), |p| p + start);
                    let token = TOKENS[rng.random_range(0..12)].as_bytes();
                    out.splice(start..end, token.iter().copied());
                }
            }
        }
    }
    out
}

/// Runs `iterations` mutated inputs through the loader: each must give a scene or an error, quickly, and
/// a scene that loads must build an app and step without trouble. Returns (valid, rejected) counts.
fn fuzz_scene_loader(iterations: u64, seed: u64) -> (u64, u64) {
    let seeds = corpus();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (mut valid, mut rejected, mut stepped) = (0, 0, 0);
    for k in 0..iterations {
        let (name, base) = &seeds[rng.random_range(0..seeds.len())];
        let input = mutate(base, &mut rng);
        let text = String::from_utf8_lossy(&input).into_owned();
        let start = Instant::now();
        let result = catch_unwind(AssertUnwindSafe(|| Scene::parse(&text, Path::new("fuzz.ron"))));
        let took = start.elapsed();
        let failure_dir = std::env::temp_dir().join("shotcrete-fuzz-failures");
        let keep = |why: &str| {
            std::fs::create_dir_all(&failure_dir).unwrap();
            let path = failure_dir.join(format!("case-{seed}-{k}.ron"));
            std::fs::write(&path, &input).unwrap();
            panic!("{why} on a mutation of {} (kept as {})", name.display(), path.display());
        };
        match result {
            Err(_) => keep("the loader panicked"),
            Ok(Ok(scene)) => {
                valid += 1;
                // Step a few of the scenes that load: nothing may panic or take memory beyond the limits.
                if stepped < 25 && scene.simulation.pool_capacity <= 2_000_000 {
                    stepped += 1;
                    let ok = catch_unwind(AssertUnwindSafe(|| {
                        let mut app = bevy_shotcrete::scene::headless_app(&scene);
                        steps(app.world_mut(), 3);
                    }));
                    if ok.is_err() {
                        keep("a loaded scene panicked when stepped");
                    }
                }
            }
            Ok(Err(_)) => rejected += 1,
        }
        if took > Duration::from_secs(2) {
            keep("the loader hung");
        }
    }
    (valid, rejected)
}

#[test]
fn fuzzed_scene_files_load_or_fail_cleanly() {
    // A short bounded run in the normal suite; set SHOTCRETE_FUZZ_ITERATIONS for a long one.
    let iterations = std::env::var("SHOTCRETE_FUZZ_ITERATIONS").ok().and_then(|v| v.parse().ok()).unwrap_or(3000);
    let seed = std::env::var("SHOTCRETE_FUZZ_SEED").ok().and_then(|v| v.parse().ok()).unwrap_or(1);
    let (valid, rejected) = fuzz_scene_loader(iterations, seed);
    eprintln!("fuzz: {iterations} inputs, {valid} valid scenes, {rejected} clean errors, 0 panics or hangs");
    assert_eq!(valid + rejected, iterations);
    assert!(valid > 0 && rejected > 0, "the mutations should produce both");
}

#[test]
fn huge_declared_grids_and_pools_are_refused_before_allocation() {
    let wall =
        std::fs::read_to_string(Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/../..")).join("scenes/wall.ron"))
            .unwrap();
    for (from, to) in [
        ("Rectangle(size_m: (3.0, 2.5))", "Rectangle(size_m: (1e9, 1e9))"),
        ("cell_size_m: 0.02", "cell_size_m: 1e-9"),
        ("pool_capacity: 400000", "pool_capacity: 1000000000000"),
    ] {
        // Validation refuses the scene, and nothing is allocated before a scene is valid: parsing builds
        // only the description, grids and pools come from spawning it.
        let err = Scene::parse(&wall.replacen(from, to, 1), Path::new("w.ron")).unwrap_err();
        assert!(matches!(err, bevy_shotcrete::scene::SceneError::Invalid { .. }), "{to}: {err}");
    }
}

// ---------------------------------------------------------------------------------------------------
// Property tests of the geometry
// ---------------------------------------------------------------------------------------------------

fn vec3(range: f64) -> impl Strategy<Value = DVec3> {
    (-range..range, -range..range, -range..range).prop_map(|(x, y, z)| DVec3::new(x, y, z))
}

fn frame() -> impl Strategy<Value = Frame> {
    (vec3(5.0), vec3(3.0))
        .prop_map(|(origin, angles)| Frame::new(origin, DQuat::from_euler(EulerRot::XYZ, angles.x, angles.y, angles.z)))
}

/// Local coordinates of `p` in `frame`.
fn local(frame: &Frame, p: DVec3) -> DVec3 {
    let r = p - frame.origin;
    DVec3::new(r.dot(frame.x), r.dot(frame.y), r.dot(frame.z))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

    #[test]
    fn rectangle_hits_lie_on_surface_and_segment_and_crossings_are_found(
        f in frame(), half in (0.1f64..3.0, 0.1f64..3.0), a in vec3(6.0), b in vec3(6.0)
    ) {
        let shape = PlacedShape::Rectangle { frame: f, half: DVec2::new(half.0, half.1) };
        let (la, lb) = (local(&f, a), local(&f, b));
        match shape.intersect(a, b) {
            Some(hit) => {
                prop_assert!(hit.t > 0.0 && hit.t <= 1.0);
                let on_segment = a + (b - a) * hit.t;
                prop_assert!((on_segment - hit.point).length() < 1e-9);
                let lp = local(&f, hit.point);
                prop_assert!(lp.z.abs() < 1e-9 && lp.x.abs() <= half.0 + 1e-9 && lp.y.abs() <= half.1 + 1e-9);
                prop_assert!(hit.normal.dot(a - hit.point) > 0.0, "normal faces the incoming side");
            }
            None => {
                // Endpoints strictly on opposite sides with the crossing inside the bounds must hit.
                if la.z * lb.z < 0.0 {
                    let t = la.z / (la.z - lb.z);
                    let c = la + (lb - la) * t;
                    prop_assert!(!(c.x.abs() < half.0 - 1e-9 && c.y.abs() < half.1 - 1e-9), "missed a crossing at {c}");
                }
            }
        }
    }

    #[test]
    fn cylinder_hits_lie_on_surface_are_earliest_and_crossings_are_found(
        f in frame(), radius in 0.05f64..3.0, length in 0.2f64..6.0, a in vec3(5.0), b in vec3(5.0)
    ) {
        let shape = PlacedShape::new(&SurfaceShape::Cylinder { radius_m: radius, length_m: length, arc_deg: (0.0, 360.0) }, f);
        let radial = |p: DVec3| { let l = local(&f, p); DVec2::new(l.x, l.z).length() };
        let axial = |p: DVec3| local(&f, p).y;
        match shape.intersect(a, b) {
            Some(hit) => {
                prop_assert!(hit.t > 0.0 && hit.t <= 1.0);
                prop_assert!((a + (b - a) * hit.t - hit.point).length() < 1e-8);
                prop_assert!((radial(hit.point) - radius).abs() < 1e-8 * (1.0 + radius));
                prop_assert!(axial(hit.point).abs() <= 0.5 * length + 1e-9);
                // Earliest: the segment crosses the wall nowhere before the hit (a sign change of the
                // distance to the wall between samples, within the tube's length).
                let at = |k: usize| a + (b - a) * (hit.t * k as f64 / 256.0);
                for k in 0..255 {
                    let (p, q) = (at(k), at(k + 1));
                    let crossed = (radial(p) < radius) != (radial(q) < radius)
                        && axial(p).abs() < 0.5 * length - 1e-6
                        && axial(q).abs() < 0.5 * length - 1e-6;
                    prop_assert!(!crossed || (q - hit.point).length() < 1e-6, "an earlier crossing near {p}");
                }
            }
            None => {
                // One end inside the finite tube and the other outside the infinite one: a crossing exists.
                let end_in = |p: DVec3| radial(p) < radius - 1e-9 && axial(p).abs() < 0.5 * length - 1e-9;
                let end_out = |p: DVec3| radial(p) > radius + 1e-9;
                let crossing_in_length = {
                    // Both ends within the length: the wall crossing is within it too.
                    axial(a).abs() < 0.5 * length && axial(b).abs() < 0.5 * length
                };
                prop_assert!(!((end_in(a) && end_out(b) || end_out(a) && end_in(b)) && crossing_in_length), "missed");
            }
        }
    }

    #[test]
    fn reflection_keeps_speed_times_restitution(v in vec3(50.0), n in vec3(1.0), e in 0.0f64..1.0) {
        prop_assume!(n.length() > 1e-3);
        let n = n.normalize();
        let r = reflect(v, n, e, e);
        prop_assert!((r.length() - e * v.length()).abs() < 1e-9 * (1.0 + v.length()));
        prop_assert!(r.dot(n) * v.dot(n) <= 1e-12, "the normal part turns around");
    }
}

/// A closed box of always-rebounding, perfectly elastic walls.
fn sealed_box(half: f64) -> SurfaceIndex {
    let bouncy = SurfaceMaterial {
        density_kg_m3: 2300.0,
        rebound: Rebound::Curve(ReboundCurve(vec![(0.0, 1.0)])),
        restitution: Restitution { normal: 1.0, tangential: 1.0 },
        cohesion: None,
        cushion: None,
        orientation: None,
    };
    let mut index = SurfaceIndex::default();
    let faces = [
        (DVec3::X, DQuat::from_rotation_y(std::f64::consts::FRAC_PI_2)),
        (-DVec3::X, DQuat::from_rotation_y(-std::f64::consts::FRAC_PI_2)),
        (DVec3::Y, DQuat::from_rotation_x(-std::f64::consts::FRAC_PI_2)),
        (-DVec3::Y, DQuat::from_rotation_x(std::f64::consts::FRAC_PI_2)),
        (DVec3::Z, DQuat::IDENTITY),
        (-DVec3::Z, DQuat::from_rotation_y(std::f64::consts::PI)),
    ];
    for (k, (n, q)) in faces.into_iter().enumerate() {
        let shape = SurfaceShape::Rectangle { size_m: (2.0 * half + 0.01, 2.0 * half + 0.01) };
        let frame = Frame::new(n * half, q);
        let placed = PlacedShape::new(&shape, frame);
        index.surfaces.push(bevy_shotcrete::surfaces::surface::IndexedSurface {
            entity: Entity::from_raw_u32(k as u32 + 1).unwrap(),
            aabb: placed.aabb(),
            shape: placed,
            material: bouncy.clone(),
            volume_per_kg: 1.0 / 2300.0,
            rebound_bins: bevy_shotcrete::physics::material::ReboundBins::of(&bouncy.rebound),
            coat: None,
        });
    }
    index.refresh_broad_phase();
    index
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 3000, ..ProptestConfig::default() })]

    #[test]
    fn no_particle_ends_a_step_behind_a_surface_it_could_not_pass(
        p in vec3(0.099), v in vec3(50.0), tau in 1e-5f64..0.01, seed in any::<u64>()
    ) {
        let index = sealed_box(0.1);
        let flight = Flight { integrator: Integrator::Analytic, gravity: DVec3::new(0.0, -9.81, 0.0), drag: Drag::None };
        let (end_p, end_v) = flight.advance(p, v, tau);
        let mut rng = ParticleRng(seed);
        let out = resolve_step(&flight, &index, (&bevy_shotcrete::surfaces::obstacle::NoObstacles, &bevy_shotcrete::ObstacleSet::default()), p, v, end_p, end_v, tau, &mut rng, ContactLimits { max_impacts: 10_000, rest_speed_m_s: 0.0, test: Default::default() }, |_, _| 0.0, |_, _| {});
        prop_assert!(out.adhered.is_none() || out.position.abs().max_element() <= 0.1 + 1e-9);
        prop_assert!(out.position.abs().max_element() < 0.1, "escaped to {}", out.position);
    }
}

// ---------------------------------------------------------------------------------------------------
// Numeric guards and bounded memory
// ---------------------------------------------------------------------------------------------------

#[test]
fn non_finite_settings_are_caught_and_never_reach_a_heightfield() {
    let mut app = app(SimulationSettings { dt_s: 0.001, ..Default::default() }, DVec3::new(0.0, -9.81, 0.0));
    let wall = spawn_at(
        &mut app,
        Transform::IDENTITY,
        SpraySurface {
            shape: SurfaceShape::Rectangle { size_m: (4.0, 4.0) },
            material: MaterialPreset::WetMix.material(),
            cell_size_m: 0.05,
        },
    );
    // A surface with a NaN size, a nozzle with a NaN speed, and one whose motion goes to NaN.
    spawn_at(
        &mut app,
        Transform::from_xyz(0.0, 0.0, -1.0),
        SpraySurface {
            shape: SurfaceShape::Rectangle { size_m: (f64::NAN, 1.0) },
            material: MaterialPreset::WetMix.material(),
            cell_size_m: 0.05,
        },
    );
    let aim = Transform::from_xyz(0.0, 0.0, 1.0).looking_at(Vec3::ZERO, Vec3::Y);
    let mut bad = pencil(20.0, 10_000.0);
    bad.speed_m_s.max = f64::NAN;
    spawn_at(&mut app, aim, bad);
    let moving = spawn_at(&mut app, aim, pencil(20.0, 10_000.0));
    app.world_mut().entity_mut(moving).insert(NozzleMotion::Linear { velocity_m_s: (f64::INFINITY, 0.0, 0.0) });
    let good = spawn_at(&mut app, aim, pencil(20.0, 10_000.0));
    steps(app.world_mut(), 200);
    // Then gravity itself goes bad: particles in flight turn non-finite and are retired.
    app.world_mut().resource_mut::<Gravity>().0 = DVec3::new(0.0, f64::NAN, 0.0);
    app.world_mut().get_mut::<Nozzle>(good).unwrap().enabled = false;
    steps(app.world_mut(), 100);
    let ledger = app.world().resource::<MassLedger>().clone();
    let f = &ledger.faults;
    assert!(f.nozzle_steps_skipped >= 300, "{f:?}");
    assert!(f.particles_rejected_at_emission > 0, "{f:?}");
    assert_eq!(f.surfaces_rejected, 1, "{f:?}");
    assert!(f.particles_non_finite > 0, "{f:?}");
    let hf = app.world().get::<Heightfield>(wall).unwrap();
    assert!(hf.thickness.iter().all(|t| t.is_finite()));
    assert!(hf.volume() > 0.0, "the good nozzle still sprayed");
    let report = bevy_shotcrete::export::RunReport::from_world(app.world_mut(), "test", 1.0);
    let json = serde_json::to_string(&report).unwrap();
    assert!(!json.contains("null"), "a non-finite figure reached the report: {json}");
    assert!(report.mass_balance_residual_kg.abs() < 1e-9 * report.emitted.mass_kg);
}

#[test]
fn memory_is_bounded_by_the_pool() {
    let capacity = 5_000;
    let mut scene = scene("wall.ron");
    scene.simulation.pool_capacity = capacity;
    scene.simulation.duration_s = 0.5;
    let mut app = bevy_shotcrete::scene::headless_app(&scene);
    steps(app.world_mut(), 500);
    let pool = app.world().resource::<ParticlePool>();
    assert!(pool.airborne_len() <= capacity);
    assert!(pool.airborne_len() > capacity / 2, "{} airborne", pool.airborne_len());
    assert!(pool.position.capacity() <= capacity, "the pool never grows past its capacity");
    // The forecast holds particles out of the arrays in a ring of records at most half full.
    assert!(pool.held_len() > 0, "the forecast held none");
    assert!(pool.held_records_capacity() <= 2 * capacity, "{} held records", pool.held_records_capacity());
    assert!(app.world().resource::<MassLedger>().held_back_particles > 0, "the small pool held emission back");
}
