//! Encasement: a bar's own layer grows its radius until the void behind it closes.

use crate::common::*;
use bevy::prelude::*;
use bevy_shotcrete::prelude::*;
use bevy_shotcrete::surfaces::encasement::Encasement;

/// A 12 mm horizontal bar whose axis lies 25 mm in front of a wall, sprayed perpendicular from 1 m (no
/// gravity) for `steps` steps: the gap left between the back of the bar's coat and the wall's layer behind
/// it, in metres, where the spray is densest (`None` when nothing is encased: the bar's own radius), and
/// the bar's deposited mass.
fn gap_behind_the_bar(encasement: Option<Encasement>, steps: u64) -> (f64, f64) {
    let (gap, mass, _) = spray_the_bar(encasement, steps, 0.0, true);
    (gap, mass)
}

/// [`gap_behind_the_bar`] with the nozzle `aim_x` metres along the bar (its ends at ±0.5 m) and free-flight
/// skipping as given; also every heightfield's thickness, cell by cell.
fn spray_the_bar(encasement: Option<Encasement>, steps: u64, aim_x: f32, skip: bool) -> (f64, f64, Vec<f64>) {
    let settings = SimulationSettings { dt_s: 0.001, seed: 3, skip_free_flight: skip, ..Default::default() };
    let mut app = app(settings, bevy::math::DVec3::ZERO);
    let wall = catch_plane(&mut app, Transform::IDENTITY, (1.0, 1.0), 0.005);
    let bar = spawn_at(
        &mut app,
        Transform::from_xyz(0.0, 0.0, 0.025).with_rotation(Quat::from_rotation_z(std::f32::consts::FRAC_PI_2)),
        SpraySurface {
            shape: SurfaceShape::Cylinder { radius_m: 0.006, length_m: 1.0, arc_deg: (0.0, 360.0) },
            material: MaterialPreset::CatchPlane.material(),
            cell_size_m: 0.005,
        },
    );
    if let Some(e) = encasement {
        app.world_mut().entity_mut(bar).insert(e);
    }
    let nozzle = Nozzle {
        spread_deg: 12.0,
        cone: ConeDistribution::Gaussian { sigma_deg: 3.0 },
        rate_per_s: 50_000.0,
        flow: Flow::VolumePerHour { m3_per_h: 10.0, density_kg_m3: 2300.0 },
        ..Default::default()
    };
    spawn_at(&mut app, Transform::from_xyz(aim_x, 0.0, 1.0).looking_at(Vec3::new(aim_x, 0.0, 0.0), Vec3::Y), nozzle);
    bevy_shotcrete::steps(app.world_mut(), steps);
    let world = app.world_mut();
    let hf = world.get::<Heightfield>(wall).unwrap();
    // The wall's layer right behind the bar's axis (v = 0.5 m), over the middle 4 cm across.
    let behind = (96..104).map(|i| hf.thickness[100 * hf.nu + i].max(hf.thickness[99 * hf.nu + i])).fold(0.0, f64::max);
    let index = world.resource::<bevy_shotcrete::SurfaceIndex>();
    let entry = index.surfaces.iter().find(|s| s.entity == bar).unwrap();
    // The bar runs along x: its middle section lies behind the nozzle.
    let growth = entry.coat.as_ref().map_or(0.0, |c| c.growth_m[c.growth_m.len() / 2]);
    let mass = world.get::<SurfaceTally>(bar).unwrap().deposited_mass_kg;
    eprintln!("coat {growth:.4} m, wall layer behind {behind:.4} m, bar {mass:.3} kg");
    let bits = world.query::<&Heightfield>().iter(world).flat_map(|h| h.thickness.clone()).collect();
    (0.025 - (0.006 + growth) - behind, mass, bits)
}

#[test]
fn a_bar_encased_by_its_layer_closes_the_void_behind_it() {
    let encased = Some(Encasement { section_m: 0.02, max_growth_m: 0.05 });
    // Bare, the bar keeps its radius and its shadow: the void behind stays most of the 19 mm it began
    // with (the wall behind gets only what passes the bar's edges from the nozzle's 5 cm aperture).
    let (bare_gap, bare_mass) = gap_behind_the_bar(None, 600);
    assert!(bare_gap > 0.012, "the void behind a bare bar: {bare_gap} m");
    // Encased, the gap shrinks as the coat grows, and closes.
    let (early, early_mass) = gap_behind_the_bar(encased, 150);
    let (late, late_mass) = gap_behind_the_bar(encased, 600);
    assert!(early > late && early < bare_gap, "gap {bare_gap} bare, {early} after 0.15 s, {late} after 0.6 s");
    assert!(late <= 0.0, "the coat has not met the wall's layer: {late} m left");
    // A coat catches more than the bare bar did: the bar's share grows with its radius.
    assert!(late_mass > 1.5 * bare_mass && early_mass < late_mass, "{bare_mass} kg bare, {late_mass} kg encased");
}

#[test]
fn skipping_free_flight_past_an_encased_bar_changes_nothing_at_its_end() {
    // Aimed at the bar's end, where a coated bar's surface may lie anywhere within its largest coat: the
    // skipped steps must be ones that could not reach it.
    let encased = Some(Encasement { section_m: 0.02, max_growth_m: 0.05 });
    let (_, skipped_mass, skipped) = spray_the_bar(encased, 400, 0.5, true);
    let (_, tested_mass, tested) = spray_the_bar(encased, 400, 0.5, false);
    assert!(skipped_mass > 0.0 && (skipped_mass - tested_mass).abs() <= 1e-12 * tested_mass);
    // The same deposits, summed in another order where particles were woken at other steps (as the
    // skipping test of the core has it: thickness to 1e-12 relative).
    assert_eq!(skipped.len(), tested.len());
    for (k, (a, b)) in skipped.iter().zip(&tested).enumerate() {
        assert!((a - b).abs() <= 1e-12 * a.abs().max(b.abs()), "cell {k}: {a} skipped, {b} tested");
    }
}
