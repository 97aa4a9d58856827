//! Progress over simulated time: every `simulation.timeline_interval_s` the targets' coverage and mean
//! thickness and the waste split are recorded, so a planner sees when coverage saturates (written as
//! `timeline.csv` and drawn as `timeline.png` by [`crate::export`]).

use bevy::ecs::name::Name;
use bevy::ecs::prelude::*;

use super::metrics::{Coverage, coverage};
use super::{SprayTargets, WasteReport};
use crate::particles::{MassLedger, ParticlePool};
use crate::physics::heightfield::Heightfield;
use crate::schedule::SimulationClock;
use crate::settings::SimulationSettings;
use crate::surfaces::SurfaceIndex;

/// One row: the simulated time, the waste split and each target's coverage.
#[derive(Clone, Debug, PartialEq)]
pub struct TimelineRow {
    pub time_s: f64,
    pub emitted_kg: f64,
    pub waste: WasteReport,
    /// In the order of [`Timeline::targets`].
    pub targets: Vec<Coverage>,
}

/// The rows recorded so far.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct Timeline {
    /// The declared targets' names, in the order of the rows' figures.
    pub targets: Vec<String>,
    pub rows: Vec<TimelineRow>,
    /// When the next row is due, in seconds of simulated time.
    pub next_s: f64,
}

/// Every declared target with its region, its surface's heightfield and name, in the index's order.
pub fn declared_targets<'a>(
    world_targets: impl Iterator<Item = (Entity, &'a SprayTargets, &'a Heightfield, Option<&'a Name>)>,
    index: &SurfaceIndex,
) -> Vec<(&'a super::SprayTarget, crate::physics::geometry::UvRect, &'a Heightfield, String)> {
    let mut found: Vec<_> = world_targets.collect();
    found.sort_by_key(|(e, ..)| *e);
    let mut out = Vec::new();
    for (entity, targets, hf, name) in found {
        let Some(k) = index.surfaces.iter().position(|s| s.entity == entity) else { continue };
        let surface = name.map(|n| n.as_str().to_owned()).unwrap_or_else(|| format!("surface{k}"));
        for (t, rect) in targets.0.iter().zip(index.target_rects.get(k).into_iter().flatten()) {
            out.push((t, *rect, hf, surface.clone()));
        }
    }
    out
}

/// The row of the present state.
pub fn timeline_row(
    clock: &SimulationClock,
    ledger: &MassLedger,
    pool: &ParticlePool,
    targets: &[(&super::SprayTarget, crate::physics::geometry::UvRect, &Heightfield, String)],
) -> TimelineRow {
    TimelineRow {
        time_s: clock.time_s,
        emitted_kg: ledger.emitted_mass_kg,
        waste: WasteReport::measure(ledger, pool),
        targets: targets.iter().map(|(t, rect, hf, _)| coverage(hf, rect, t)).collect(),
    }
}

/// Records a row whenever the clock has passed the next due time (in
/// [`crate::ShotcreteSystems::Retire`], after the clock has moved on).
pub fn record_timeline(
    settings: Res<SimulationSettings>,
    clock: Res<SimulationClock>,
    ledger: Res<MassLedger>,
    pool: Res<ParticlePool>,
    index: Res<SurfaceIndex>,
    mut timeline: ResMut<Timeline>,
    surfaces: Query<(Entity, &SprayTargets, &Heightfield, Option<&Name>)>,
) {
    let interval = settings.timeline_interval_s;
    // Half a step of slack: a row is due at the step that reaches its time, not one late by rounding.
    if !(interval > 0.0) || clock.time_s + 0.5 * settings.dt_s < timeline.next_s {
        return;
    }
    let targets = declared_targets(surfaces.iter(), &index);
    let row = timeline_row(&clock, &ledger, &pool, &targets);
    timeline.targets = targets.iter().map(|(t, ..)| t.name.clone()).collect();
    timeline.rows.push(row);
    timeline.next_s += interval;
    while timeline.next_s <= clock.time_s {
        timeline.next_s += interval;
    }
}

/// Simulated time between samples of the nozzles' paths, in seconds (or every step, for longer steps).
pub const PATH_SAMPLE_INTERVAL_S: f64 = 0.02;

/// Each nozzle's path as sampled during the run: time, tip position and spray direction (world frame),
/// every [`PATH_SAMPLE_INTERVAL_S`], for the ParaView polylines and a controller replaying the path.
#[derive(Resource, Clone, Debug, Default, PartialEq)]
pub struct NozzlePaths {
    /// By nozzle entity (in entity order): its name and samples `(time_s, position, direction)`.
    pub paths: Vec<(Entity, String, Vec<(f64, bevy::math::DVec3, bevy::math::DVec3)>)>,
    pub next_s: f64,
}

/// Samples every nozzle's pose when a sample is due (in [`crate::ShotcreteSystems::Retire`]).
pub fn record_nozzle_paths(
    settings: Res<SimulationSettings>,
    clock: Res<SimulationClock>,
    mut paths: ResMut<NozzlePaths>,
    nozzles: Query<
        (
            Entity,
            Option<&Name>,
            &bevy::transform::components::GlobalTransform,
            Option<&crate::stages::emit::NozzleMotion>,
        ),
        With<crate::stages::emit::Nozzle>,
    >,
) {
    if clock.time_s + 0.5 * settings.dt_s < paths.next_s {
        return;
    }
    let t = clock.time_s;
    let mut found: Vec<_> = nozzles.iter().collect();
    found.sort_by_key(|(e, ..)| *e);
    for (k, (entity, name, global, motion)) in found.into_iter().enumerate() {
        let (_, rot, pos) = global.to_scale_rotation_translation();
        let (base_p, base_q) = (pos.as_dvec3(), rot.as_dquat());
        let (p, q) = motion.map_or((base_p, base_q), |m| m.pose_at(base_p, base_q, t));
        let sample = (t, p, (q * bevy::math::DVec3::NEG_Z).normalize());
        match paths.paths.iter_mut().find(|(e, ..)| *e == entity) {
            Some((_, _, samples)) => samples.push(sample),
            None => {
                let name = name.map(|n| n.as_str().to_owned()).unwrap_or_else(|| format!("nozzle{k}"));
                paths.paths.push((entity, name, vec![sample]));
            }
        }
    }
    paths.next_s = t + PATH_SAMPLE_INTERVAL_S.max(settings.dt_s) - 0.5 * settings.dt_s;
}
