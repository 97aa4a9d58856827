//! Rebound and fall-out by the orientation of the sprayed face: the presets against ACI 506R's ranges.

use crate::common::*;
use bevy::prelude::*;
use bevy_shotcrete::prelude::*;
use bevy_shotcrete::scene::Scene;

/// Where the sprayed face is.
#[derive(Clone, Copy, Debug)]
enum Face {
    Floor,
    Wall,
    Overhead,
}

/// A 3 m x 3 m face sprayed perpendicular from `standoff` metres in a raster of four 0.8 m passes, 0.2 m apart, at
/// 1 m/s, with the bundled `preset`; the raster's 3.8 s and 1.2 s more for the rebounds to leave.
fn raster_on(face: Face, standoff: f64, preset: &str, rate_per_s: f64) -> Scene {
    // (surface translation, surface rotation, nozzle position, raster's v axis)
    let (surface, rotation, nozzle, v_axis) = match face {
        Face::Floor => ((0.0, 0.0, 0.0), (-90.0, 0.0, 0.0), (0.0, standoff, 0.0), (0.0, 0.0, 1.0)),
        Face::Wall => ((0.0, 1.5, 0.0), (0.0, 0.0, 0.0), (0.0, 1.5, standoff), (0.0, 1.0, 0.0)),
        Face::Overhead => ((0.0, 3.0, 0.0), (90.0, 0.0, 0.0), (0.0, 3.0 - standoff, 0.0), (0.0, 0.0, 1.0)),
    };
    let target = (surface.0, surface.1, surface.2);
    let ron = format!(
        "Scene(
            simulation: (dt_s: 0.001, duration_s: 5.0, seed: 11, max_lifetime_s: 3.0, detachment_interval_s: 0.01,
                bounds: Some((min: (-6.0, -1.0, -6.0), max: (6.0, 6.0, 6.0)))),
            materials: {{ \"lining\": Preset({preset}) }},
            surfaces: [(name: \"face\", shape: Rectangle(size_m: (3.0, 3.0)),
                pose: (translation: {surface:?}, rotation_deg: {rotation:?}), material: \"lining\", cell_size_m: 0.02)],
            nozzles: [(name: \"nozzle\", pose: (translation: {nozzle:?}, look_at: Some({target:?})),
                nozzle: (aperture_diameter_m: 0.05, spread_deg: 12.0, cone: Gaussian(sigma_deg: 3.0),
                    speed_m_s: (min: 27.0, max: 36.0), speed_profile: EdgeFalloff(edge_fraction: 0.65),
                    rate_per_s: {rate_per_s}, flow: VolumePerHour(m3_per_h: 8.0, density_kg_m3: 2300.0),
                    active_s: Some((0.0, 3.8))),
                motion: Raster(width_m: 0.8, height_m: 0.6, pass_spacing_m: 0.2, speed_m_s: 1.0,
                    u_axis: (1.0, 0.0, 0.0), v_axis: {v_axis:?}))],
        )"
    );
    Scene::parse(&ron, std::path::Path::new("orientation.ron")).unwrap_or_else(|e| panic!("{e}"))
}

/// The share of the emitted mass lost from the face, by mass: every rebound off it (a particle that
/// rebounds twice counts twice) and every failure's fall-out.
fn loss(scene: &Scene) -> (f64, f64, f64) {
    let mut app = simulated(scene);
    let world = app.world_mut();
    let emitted = world.resource::<MassLedger>().emitted_mass_kg;
    let tally = world.query::<&SurfaceTally>().iter(world).next().expect("the face").clone();
    let rebound = tally.rebound_mass_kg / emitted;
    let fallout = tally.detached_mass_kg / emitted;
    (rebound + fallout, rebound, fallout)
}

#[test]
fn the_presets_lose_what_aci_506r_gives_on_floors_walls_and_overhead() {
    // ACI 506R (mostly dry-mix practice): floors 5-15 %, walls 15-30 %, overhead 25-50 %.
    let ranges = [(Face::Floor, 0.05, 0.15), (Face::Wall, 0.15, 0.30), (Face::Overhead, 0.25, 0.50)];
    for standoff in [1.0, 1.5] {
        let mut dry = Vec::new();
        let mut wet = Vec::new();
        for (face, lo, hi) in ranges {
            let (d, dr, df) = loss(&raster_on(face, standoff, "DryMix", 20_000.0));
            let (w, wr, wf) = loss(&raster_on(face, standoff, "WetMix", 20_000.0));
            eprintln!(
                "{face:?} from {standoff} m: dry {d:.4} (rebound {dr:.4}, fall-out {df:.4}), wet {w:.4} (rebound {wr:.4}, fall-out {wf:.4})"
            );
            assert!(
                (lo..=hi).contains(&d),
                "dry-mix on the {face:?} from {standoff} m loses {d}, ACI 506R gives {lo}-{hi}"
            );
            dry.push(d);
            wet.push(w);
        }
        // Wet-mix loses less than dry-mix on each face, in the same order.
        for k in 0..3 {
            assert!(wet[k] < dry[k], "wet {wet:?} against dry {dry:?}");
        }
        assert!(dry[0] < dry[1] && dry[1] < dry[2], "{dry:?}");
        assert!(wet[0] < wet[1] && wet[1] < wet[2], "{wet:?}");
    }
}
