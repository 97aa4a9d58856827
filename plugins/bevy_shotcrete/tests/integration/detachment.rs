//! Cohesion failure through the running app: fall-out, the ledger, orientation, and the cushion.

use crate::common::*;
use bevy::prelude::*;
use bevy_shotcrete::prelude::*;
use bevy_shotcrete::scene::{MaterialSpec, Scene};
use bevy_shotcrete::steps;

fn wet_mix_with(cohesion: Option<Cohesion>, cushion: Option<Cushion>) -> MaterialSpec {
    let m = MaterialPreset::WetMix.material();
    MaterialSpec::Custom {
        density_kg_m3: m.density_kg_m3,
        rebound: m.rebound,
        restitution: m.restitution,
        cohesion,
        cushion,
        orientation: None,
    }
}

#[test]
fn the_ledger_closes_with_fallout_and_every_layer_matches_its_tally() {
    let mut scene = quick(scene("overspray.ron"), 1.5, 0.5);
    scene.nozzles[0].nozzle.active_s = None;
    let mut app = bevy_shotcrete::scene::headless_app(&scene);
    let mut surfaces = app.world_mut().query::<(&SpraySurface, &Heightfield, &SurfaceTally)>();
    for _ in 0..1500 {
        steps(app.world_mut(), 1);
        let world = app.world_mut();
        let mut on_surfaces = 0.0;
        for (s, hf, tally) in surfaces.iter(world) {
            let layer = hf.volume() * s.material.density_kg_m3;
            // Detached mass = removed volume x density: each layer holds exactly its tally.
            assert!(
                (layer - tally.deposited_mass_kg).abs() <= 1e-9 * tally.deposited_mass_kg.max(1e-9),
                "layer {layer} kg, tally {} kg, detached {}",
                tally.deposited_mass_kg,
                tally.detached_mass_kg
            );
            on_surfaces += layer;
        }
        let airborne = world.resource::<ParticlePool>().total_mass();
        let ledger = world.resource::<MassLedger>();
        let residual = ledger.emitted_mass_kg - (on_surfaces + airborne + ledger.escaped_mass_kg);
        assert!(residual.abs() <= 1e-9 * ledger.emitted_mass_kg.max(1e-9), "residual {residual}");
    }
    let world = app.world_mut();
    let ledger = world.resource::<MassLedger>().clone();
    assert!(ledger.detachment_events > 0 && ledger.fallout_mass_kg > 0.0, "the held nozzle makes the layer fail");
    let detached: f64 = surfaces.iter(world).map(|(_, _, t)| t.detached_mass_kg).sum();
    assert!((detached - ledger.fallout_mass_kg).abs() <= 1e-12 * detached);
}

#[test]
fn fallout_lands_on_the_ground() {
    // A wall that never rebounds: everything on the ground came down by cohesion failure.
    let mut scene = scene("overspray.ron");
    scene.simulation.duration_s = 2.5;
    let mut wall = MaterialPreset::WetMix.material();
    scene.materials.insert(
        "sticky".into(),
        MaterialSpec::Custom {
            density_kg_m3: wall.density_kg_m3,
            rebound: Rebound::AlwaysAdhere,
            restitution: wall.restitution,
            cohesion: wall.cohesion.take(),
            cushion: None,
            orientation: None,
        },
    );
    scene.surfaces[0].material = "sticky".into();
    scene.nozzles[0].nozzle.rate_per_s = 20_000.0;
    let mut app = bevy_shotcrete::scene::headless_app(&scene);
    steps(app.world_mut(), scene.simulation.step_count());
    let world = app.world_mut();
    let ledger = world.resource::<MassLedger>().clone();
    assert_eq!(world.resource::<ParticlePool>().len(), 0, "everything has landed");
    let mut q = world.query::<(&Name, &SurfaceTally)>();
    let ground = q.iter(world).find(|(n, _)| n.as_str() == "ground").unwrap().1.clone();
    assert!(ledger.fallout_mass_kg > 1.0);
    assert!(
        (ground.deposited_mass_kg - ledger.fallout_mass_kg).abs() <= 1e-9 * ledger.fallout_mass_kg,
        "ground {} kg, fall-out {} kg",
        ground.deposited_mass_kg,
        ledger.fallout_mass_kg
    );
}

/// The step of the first cohesion failure on the tunnel lining when a fixed nozzle on the axis sprays
/// toward `target`.
fn first_failure_in_tunnel(target: (f64, f64, f64)) -> u64 {
    let mut scene: Scene = scene("tunnel.ron");
    let n = &mut scene.nozzles[0];
    n.pose.translation = (0.0, 0.0, 0.0);
    n.pose.look_at = Some(target);
    n.motion = NozzleMotion::Fixed;
    let mut app = bevy_shotcrete::scene::headless_app(&scene);
    for step in 0..3000 {
        steps(app.world_mut(), 1);
        if app.world().resource::<MassLedger>().detachment_events > 0 {
            return step;
        }
    }
    panic!("no failure within 3 s spraying toward {target:?}");
}

#[test]
fn the_tunnel_crown_fails_before_the_wall_for_the_same_spraying() {
    let crown = first_failure_in_tunnel((0.0, 3.0, 0.0));
    let wall = first_failure_in_tunnel((3.0, 0.0, 0.0));
    assert!(crown < wall, "crown failed at step {crown}, wall at step {wall}");
}

#[test]
fn rebound_falls_as_the_cushion_builds() {
    // Wet-mix with its cushion (1.5 x rebound on bare substrate, easing to the table over 10 mm) and no
    // failure, sprayed on one spot: compare the rebound fraction of the first impacts (the spray reaches
    // the wall after about 40 ms; by 70 ms the layer is under 2 mm) with that after 1 s.
    let mut scene = scene("overspray.ron");
    scene.materials.insert(
        "wet_mix".into(),
        wet_mix_with(None, Some(Cushion { thickness_m: 0.01, substrate_factor: 1.5, layer_factor: 1.0 })),
    );
    scene.nozzles[0].nozzle.active_s = None;
    let mut app = bevy_shotcrete::scene::headless_app(&scene);
    let wall =
        app.world_mut().query::<(&Name, Entity)>().iter(app.world()).find(|(n, _)| n.as_str() == "wall").unwrap().1;
    let tally = |app: &App| app.world().get::<SurfaceTally>(wall).unwrap().clone();
    steps(app.world_mut(), 70);
    let early = tally(&app);
    steps(app.world_mut(), 1000);
    let before = tally(&app);
    steps(app.world_mut(), 200);
    let after = tally(&app);
    let early_fraction = early.rebounds as f64 / early.impacts as f64;
    let (impacts, rebounds) = (after.impacts - before.impacts, after.rebounds - before.rebounds);
    let late_fraction = rebounds as f64 / impacts as f64;
    let sigma = |p: f64, n: u64| (p * (1.0 - p) / n as f64).sqrt();
    let margin = 2.576 * (sigma(early_fraction, early.impacts) + sigma(late_fraction, impacts));
    assert!(early_fraction - late_fraction > margin, "early {early_fraction:.4}, late {late_fraction:.4}");
    // On a thick layer the factor is 1: about two thirds of the bare-substrate rebound.
    assert!((late_fraction / early_fraction - 1.0 / 1.5).abs() < 0.15, "{late_fraction} / {early_fraction}");
}

#[test]
fn no_cushion_and_infinite_h_max_reproduce_the_core_model_bit_for_bit() {
    let run = |material: MaterialSpec| {
        let mut scene = quick(scene("overspray.ron"), 0.5, 0.3);
        scene.materials.insert("wet_mix".into(), material);
        let mut app = simulated(&scene);
        let mut ledger = app.world().resource::<MassLedger>().clone();
        // Without declared targets a surface with a cohesion model counts as target and one without does
        // not: the waste split differs by design, the physics must not.
        (ledger.on_target_mass_kg, ledger.rebound_waste_kg, ledger.fallout_waste_kg) = (0.0, 0.0, 0.0);
        (heightfield_bits(app.world_mut()), ledger)
    };
    let infinite = Cohesion {
        h_max_wall_m: f64::INFINITY,
        h_max_overhead_m: f64::INFINITY,
        hardening_per_s: 0.0,
        criterion: FailureCriterion::NeighbourDifference,
    };
    let core = run(wet_mix_with(None, None));
    let off = run(wet_mix_with(Some(infinite), None));
    assert!(core.0 == off.0, "heightfields differ");
    assert_eq!(core.1, off.1);
    assert_eq!(core.1.detachment_events, 0);
}

#[test]
fn the_setting_accelerator_holds_a_layer_that_has_aged() {
    // A layer sprayed for 0.4 s and left 0.6 s: turned overhead (h_max 2 mm), it falls without the
    // accelerator. With 50/s every cell has aged at least 0.6 s since its last deposit, so its h_max is
    // at least 2 mm (1 + 50 * 0.6) = 62 mm, thicker than anything there: it holds.
    for (hardening_per_s, falls) in [(0.0, true), (50.0, false)] {
        let mut app = a_layer_a_wall_holds_hardening(Some((0.0, 0.4)), 1000, hardening_per_s);
        turn_the_wall_into_a_ceiling(&mut app);
        steps(app.world_mut(), 30);
        let events = app.world().resource::<MassLedger>().detachment_events;
        assert_eq!(events > 0, falls, "{events} failures with hardening {hardening_per_s}/s");
    }
}

/// `overspray.ron` with h_max 1 m on a wall and 2 mm overhead, its nozzle held on the wall while `active_s`
/// says, after `n` steps: a layer of several millimetres that a wall holds. Gravity turned to point out of
/// the wall's face (+z, toward the nozzle) then makes the wall a ceiling.
fn a_layer_a_wall_holds(active_s: Option<(f64, f64)>, n: u64) -> App {
    a_layer_a_wall_holds_hardening(active_s, n, 0.0)
}

/// [`a_layer_a_wall_holds`] with a setting accelerator.
fn a_layer_a_wall_holds_hardening(active_s: Option<(f64, f64)>, n: u64, hardening_per_s: f64) -> App {
    let mut scene = scene("overspray.ron");
    let c = Cohesion {
        h_max_wall_m: 1.0,
        h_max_overhead_m: 0.002,
        hardening_per_s,
        criterion: FailureCriterion::NeighbourDifference,
    };
    scene.materials.insert("wet_mix".into(), wet_mix_with(Some(c), None));
    scene.nozzles[0].nozzle.active_s = active_s;
    let mut app = bevy_shotcrete::scene::headless_app(&scene);
    steps(app.world_mut(), n);
    let world = app.world_mut();
    let thickest =
        world.query::<&Heightfield>().iter(world).flat_map(|h| h.thickness.iter().copied()).fold(0.0, f64::max);
    assert!(thickest > 0.004, "a layer of {thickest} m: too thin to tell overhead from wall");
    assert_eq!(world.resource::<MassLedger>().detachment_events, 0, "a wall holds it");
    app
}

fn turn_the_wall_into_a_ceiling(app: &mut App) {
    app.world_mut().resource_mut::<Gravity>().0 = bevy::math::DVec3::new(0.0, 0.0, 9.81);
}

#[test]
fn a_wall_turned_into_a_ceiling_by_gravity_lets_its_layer_fall() {
    // The layer, still being sprayed, must fail at once (h_max worked out for the new gravity, not kept
    // from before).
    let mut app = a_layer_a_wall_holds(None, 400);
    turn_the_wall_into_a_ceiling(&mut app);
    steps(app.world_mut(), 30);
    assert!(app.world().resource::<MassLedger>().detachment_events > 0, "overhead, the layer falls");
}

#[test]
fn a_criterion_that_shrinks_is_checked_over_the_whole_layer_not_only_where_it_changed() {
    // The spraying stops and everything lands before gravity turns: from then on nothing is deposited
    // and nothing is cut, so no cell is marked for the scans. Only a scan of the whole layer, as a
    // criterion that shrank calls for, finds that it now fails.
    let mut app = a_layer_a_wall_holds(Some((0.0, 0.4)), 1000);
    assert_eq!(app.world().resource::<ParticlePool>().len(), 0, "everything has landed");
    turn_the_wall_into_a_ceiling(&mut app);
    steps(app.world_mut(), 30);
    assert!(app.world().resource::<MassLedger>().detachment_events > 0, "overhead, the layer falls");
}

/// The share of the emitted mass on the wall of `overspray.ron` after its nozzle has been held on the wall
/// for the whole 2 s, with the wall's cells `cell_m` wide and the given criterion.
fn share_a_held_nozzle_leaves(cell_m: f64, cohesion: Cohesion) -> f64 {
    let mut scene = scene("overspray.ron");
    scene.materials.insert("wet_mix".into(), wet_mix_with(Some(cohesion), None));
    scene.nozzles[0].nozzle.active_s = None;
    scene.surfaces[0].cell_size_m = cell_m;
    let mut app = simulated(&scene);
    let world = app.world_mut();
    let emitted = world.resource::<MassLedger>().emitted_mass_kg;
    let wall = world
        .query::<(&Name, &SurfaceTally)>()
        .iter(world)
        .find(|(name, _)| name.as_str() == "wall")
        .map(|(_, t)| t.deposited_mass_kg)
        .expect("the wall");
    wall / emitted
}

#[test]
fn a_layer_limit_leaves_the_same_share_on_the_wall_at_any_cell_size() {
    let limit = Cohesion {
        h_max_wall_m: 0.05,
        h_max_overhead_m: 0.02,
        hardening_per_s: 0.0,
        criterion: FailureCriterion::LayerLimit { patch_m: 0.03 },
    };
    let paper = Cohesion { h_max_wall_m: 0.015, h_max_overhead_m: 0.006, ..limit };
    let paper = Cohesion { criterion: FailureCriterion::NeighbourDifference, ..paper };
    let shares: Vec<f64> = [0.01, 0.02, 0.04].iter().map(|&c| share_a_held_nozzle_leaves(c, limit)).collect();
    let papers: Vec<f64> = [0.01, 0.02, 0.04].iter().map(|&c| share_a_held_nozzle_leaves(c, paper)).collect();
    eprintln!("layer limit {shares:?}, neighbour difference {papers:?}");
    let spread = shares.iter().fold(0.0f64, |a, &b| a.max(b)) - shares.iter().fold(1.0f64, |a, &b| a.min(b));
    assert!(spread <= 0.03, "shares {shares:?} differ by {spread}");
    // The layer did fail: far less than the unlimited share stays.
    assert!(shares.iter().all(|&s| s < 0.6), "{shares:?}");
}
