//! The prepare stage ([`ShotcreteSystems::Prepare`](crate::schedule::ShotcreteSystems::Prepare)): the
//! pool and the surfaces are brought up to date with their settings before anything flies. The pool takes
//! the capacity of the settings and opens the step; the [`SurfaceIndex`] is rebuilt whenever a surface is
//! added, removed, moved or edited, or the obstacles' reach boxes change, and heightfields are sized to
//! their surfaces. Either change drops every particle's collision-free time, bounded against the old scene.

use bevy::ecs::prelude::*;
use bevy::transform::components::GlobalTransform;

use crate::particles::{MassLedger, ParticlePool};
use crate::physics::ballistics::Gravity;
use crate::physics::geometry::Aabb;
use crate::physics::heightfield::{Heightfield, grid_size};
use crate::settings::SimulationSettings;
use crate::surfaces::encasement::{Coat, Encasement};
use crate::surfaces::obstacle::ObstacleSet;
use crate::surfaces::surface::next_revision;
use crate::surfaces::{SpraySurface, SurfaceIndex};
use bevy::math::DVec3;

/// Brings the pool's capacity up to date with the settings and opens the step. When the settings or
/// gravity change, every particle's collision-free time (bounded with the old ones) is dropped.
pub fn prepare_pool(settings: Res<SimulationSettings>, gravity: Res<Gravity>, mut pool: ResMut<ParticlePool>) {
    if pool.capacity() != settings.pool_capacity {
        pool.set_capacity(settings.pool_capacity);
    }
    if settings.is_changed() || gravity.is_changed() {
        pool.safe_until_s.fill(f64::NEG_INFINITY);
    }
    pool.begin_step();
}

/// Surfaces whose settings or pose changed since the index was last built.
type SurfaceChanged = (With<SpraySurface>, Or<(Changed<SpraySurface>, Changed<GlobalTransform>, Changed<Encasement>)>);

/// The obstacle reach boxes the index uses: those known (a box not known yet is inverted, to be grown
/// from the obstacle's collider later), none without obstacles.
fn known_reach(obstacles: &ObstacleSet) -> Vec<Aabb> {
    if obstacles.obstacles.is_empty() {
        return Vec::new();
    }
    obstacles.reach.iter().copied().filter(|b| b.min.cmple(b.max).all()).collect()
}

/// Rebuilds the index when surfaces or obstacle reach boxes change, and sizes heightfields to their
/// surfaces.
pub fn sync_surfaces(
    mut index: ResMut<SurfaceIndex>,
    mut pool: ResMut<ParticlePool>,
    mut ledger: ResMut<MassLedger>,
    mut removed: RemovedComponents<SpraySurface>,
    obstacles: Res<ObstacleSet>,
    changed: Query<(), SurfaceChanged>,
    mut surfaces: Query<(Entity, &SpraySurface, &GlobalTransform, &mut Heightfield, Option<&Encasement>)>,
) {
    let any_removed = removed.read().count() > 0;
    // The set also changes when its tallies do (every impact): only new reach boxes matter here.
    let lifetime_changed = obstacles.is_changed() && obstacles.lifetime_reach != index.obstacle_lifetime;
    let reach_changed = lifetime_changed || (obstacles.is_changed() && known_reach(&obstacles) != index.obstacle_reach);
    let surfaces_changed = any_removed
        || !changed.is_empty()
        || index.surfaces.len() + ledger.faults.surfaces_rejected as usize != surfaces.iter().len();
    if !surfaces_changed && !reach_changed {
        return;
    }
    // Every particle's collision-free time was bounded against the old surfaces and boxes: test them all
    // again. Obstacles moving within their lifetime box leave early retirement valid; surfaces that move
    // do not.
    if !index.surfaces.is_empty() || !index.obstacle_reach.is_empty() {
        pool.safe_until_s.fill(f64::NEG_INFINITY);
        if surfaces_changed && !index.surfaces.is_empty() {
            index.changed_since_start = true;
        }
    }
    index.obstacle_lifetime = obstacles.lifetime_reach;
    index.obstacles_unbounded = !obstacles.obstacles.is_empty() && obstacles.lifetime_reach.is_none();
    index.surfaces.clear();
    let mut rejected = 0;
    for (entity, surface, global, mut heightfield, encasement) in &mut surfaces {
        if !surface.is_usable() || !global.translation().is_finite() || !global.rotation().is_finite() {
            rejected += 1;
            continue;
        }
        let extent = surface.shape.extent();
        let (nu, nv) = grid_size(extent, surface.cell_size_m);
        if heightfield.nu != nu || heightfield.nv != nv || heightfield.thickness.len() != nu * nv {
            *heightfield = surface.empty_heightfield();
        }
        let mut entry = SurfaceIndex::entry(entity, surface, global);
        // An encased bar: its coat as its layer has grown it, and its box around the largest coat.
        if let Some(coat) = encasement.and_then(|e| Coat::new(e, &entry.shape, &heightfield)) {
            let pad = DVec3::splat(coat.max_growth_m);
            entry.aabb = Aabb { min: entry.aabb.min - pad, max: entry.aabb.max + pad };
            entry.coat = Some(coat);
        }
        index.surfaces.push(entry);
    }
    index.surfaces.sort_by_key(|s| s.entity);
    index.obstacle_reach = known_reach(&obstacles);
    index.obstacle_all =
        index.obstacle_reach.iter().copied().reduce(|a, b| Aabb { min: a.min.min(b.min), max: a.max.max(b.max) });
    index.refresh_broad_phase();
    index.revision = next_revision();
    if surfaces_changed || lifetime_changed {
        index.surfaces_revision = index.revision;
    }
    ledger.faults.surfaces_rejected = rejected;
}
