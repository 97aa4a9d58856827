//! The `check` command: a scene loaded, validated and made ready as `run` would (robots and their meshes
//! loaded, their paths planned), then described instead of simulated.

use std::path::Path;

use std::mem::size_of;

use bevy::ecs::name::Name;
use bevy::math::DVec3;
use bevy_shotcrete::particles::{Fate, ParticleHistory, PlannedParticle};
use bevy_shotcrete::physics::heightfield::Heightfield;
use bevy_shotcrete::surfaces::SpraySurface;

use crate::Overrides;
use crate::runner::{RunError, build_app, load};

/// Bytes one airborne particle can take: a slot in each of the pool's arrays (position, velocity and their
/// end of step; mass, birth, collision-free time, anchor and step time; random state; fate; history (in the arrays and held); its entries in
/// the retiring, candidate and identity lists), and a flight plan's record of it.
const BYTES_PER_PARTICLE: f64 = (4 * size_of::<DVec3>()
    + 5 * size_of::<f64>()
    + size_of::<u64>()
    + size_of::<Fate>()
    + 2 * size_of::<ParticleHistory>()
    + 3 * size_of::<u32>()
    + size_of::<PlannedParticle>()) as f64;
/// Bytes one heightfield cell takes: thickness, hit count, deposit time and one bit of the scan marks.
const BYTES_PER_CELL: f64 = (size_of::<f64>() + size_of::<u32>() + size_of::<f32>()) as f64 + 1.0 / 8.0;

/// Loads and validates the scene, builds its world without stepping it, and prints a summary.
pub fn check(scene_path: &Path, overrides: &Overrides) -> Result<(), RunError> {
    let scene = load(scene_path, overrides)?;
    let mut app = build_app(&scene, scene_path, overrides.require_reach, true)?;
    let world = app.world_mut();
    let sim = &scene.simulation;
    let mut lines = vec![format!(
        "{}: valid; {:.3} s at dt {} s ({} steps), seed {}",
        scene_path.display(),
        sim.duration_s,
        sim.dt_s,
        sim.step_count(),
        sim.seed
    )];
    let mut q = world.query::<(Option<&Name>, &SpraySurface, &Heightfield)>();
    let mut surfaces: Vec<(String, usize, usize)> = q
        .iter(world)
        .map(|(name, _, hf)| (name.map(|n| n.as_str().to_owned()).unwrap_or_default(), hf.nu, hf.nv))
        .collect();
    surfaces.sort();
    let cells: usize = surfaces.iter().map(|(_, nu, nv)| nu * nv).sum();
    let bars: usize = scene.rebar_grids.iter().map(|g| g.bars().len()).sum();
    lines.push(format!(
        "surfaces: {} ({} from the scene, {bars} rebar bars in {} grids), {cells} heightfield cells",
        surfaces.len(),
        scene.surfaces.len(),
        scene.rebar_grids.len()
    ));
    for s in &scene.surfaces {
        if let Some((_, nu, nv)) = surfaces.iter().find(|(n, ..)| *n == s.name) {
            lines.push(format!("  {}: {nu} x {nv} cells of {} m", s.name, s.cell_size_m));
        }
    }
    let mut to_emit = 0.0;
    let mut airborne_bound = 0.0;
    lines.push(format!("nozzles: {}", scene.nozzles.len()));
    for n in &scene.nozzles {
        let rate = n.nozzle.rate_per_s;
        to_emit += rate * sim.duration_s;
        airborne_bound += rate * sim.max_lifetime_s.min(sim.duration_s);
        lines.push(format!(
            "  {}: {rate} particles/s of {:.3} g, {:.1}-{:.1} m/s",
            n.name,
            n.nozzle.particle_mass_kg() * 1e3,
            n.nozzle.speed_m_s.min,
            n.nozzle.speed_m_s.max
        ));
    }
    let reports = world.get_resource::<bevy_shotcrete::export::RobotReports>().map(|r| r.0.clone()).unwrap_or_default();
    for (r, planned) in scene.robots.iter().zip(&reports) {
        lines.push(format!(
            "robot {}: {}; path of {} waypoints over {:.2} s, {} out of reach (worst {:.4} m, {:.2} deg)",
            r.name,
            r.urdf,
            planned.waypoints,
            planned.path_duration_s,
            planned.unreachable.len(),
            planned.max_position_error_m,
            planned.max_angle_error_deg
        ));
        if !planned.excluded_collisions.is_empty() {
            lines.push(format!("  left out of collision: {}", planned.excluded_collisions.join(", ")));
        }
    }
    if !scene.obstacles.is_empty() {
        lines.push(format!("obstacles: {}", scene.obstacles.len()));
    }
    let all_surfaces = scene.all_surfaces();
    lines.push(match scene.targets.len() {
        0 => "targets: none declared (every shotcrete surface counts as target for the waste)".to_owned(),
        n => format!("targets: {n}"),
    });
    for t in &scene.targets {
        // Validated: the surface exists and the region fits it.
        let area = all_surfaces
            .iter()
            .find(|s| s.name == t.surface)
            .and_then(|s| t.region.uv_rect(&s.shape).ok())
            .map_or(0.0, |r| (r.max - r.min).x * (r.max - r.min).y);
        lines.push(format!(
            "  {} on {}: {area:.2} m2 at {:.1} mm ({:.1} to {:.1} mm accepted)",
            t.name,
            t.surface,
            t.design_thickness_m * 1e3,
            (t.design_thickness_m - t.tolerance_m.0) * 1e3,
            (t.design_thickness_m + t.tolerance_m.1) * 1e3
        ));
    }
    let airborne = airborne_bound.min(sim.pool_capacity as f64).min(to_emit);
    let memory_mb = (cells as f64 * BYTES_PER_CELL + airborne * BYTES_PER_PARTICLE) / 1e6;
    lines.push(format!("particles to emit: up to {to_emit:.0} (while every nozzle sprays)"));
    lines.push(format!(
        "estimated memory: {memory_mb:.0} MB at most ({:.0} MB of heightfields, {:.0} MB for up to {airborne:.0} airborne particles)",
        cells as f64 * BYTES_PER_CELL / 1e6,
        airborne * BYTES_PER_PARTICLE / 1e6
    ));
    for line in lines {
        println!("{line}");
    }
    Ok(())
}
