//! Particles against Rapier colliders: each flight segment that comes near an obstacle (inside one of the
//! obstacle reach boxes) is ray-cast through Rapier's query pipeline.
//!
//! The segment `p0 -> p1` is cast as a ray from `p0` along `p1 - p0` with a maximum time of impact of 1,
//! so the time of impact is the fraction of the segment. Only colliders listed in [`ColliderLookup`]
//! (those of [`SprayObstacle`](crate::SprayObstacle)s) are considered, sensors never. Rapier works in
//! single precision: hit points agree with the analytic surfaces to about 1e-6 of their distance from the
//! origin, and a rebound leaves the collider by
//! [`OBSTACLE_CONTACT_OFFSET`](bevy_shotcrete::surfaces::obstacle::OBSTACLE_CONTACT_OFFSET). A segment that starts
//! inside a collider does not hit that collider (its exit is ignored).

use bevy::ecs::prelude::*;
use bevy::math::DVec3;
use bevy_rapier3d::prelude::{QueryFilter, RapierContext, ReadRapierContext};
use bevy_shotcrete::stages::collide::{CollisionWorld, collide_particles_with};
use bevy_shotcrete::surfaces::obstacle::{ObstacleBackend, ObstacleCaster, ObstacleHit};
use bevy_shotcrete::{ShotcreteSchedule, ShotcreteSystems};

use crate::drive::ColliderLookup;

/// Casts segments through a Rapier context.
pub struct RapierCaster<'a> {
    pub context: &'a RapierContext<'a>,
    pub lookup: &'a ColliderLookup,
}

impl ObstacleCaster for RapierCaster<'_> {
    fn first_hit(&self, p0: DVec3, p1: DVec3) -> Option<ObstacleHit> {
        let d = p1 - p0;
        if d.length_squared() == 0.0 || self.lookup.by_collider.is_empty() {
            return None;
        }
        let lookup = &self.lookup.by_collider;
        let known = |e: Entity| lookup.contains_key(&e);
        let filter = QueryFilter::default().exclude_sensors().predicate(&known);
        let (entity, hit) = self.context.cast_ray_and_get_normal(p0.as_vec3(), d.as_vec3(), 1.0, false, filter)?;
        let normal = hit.normal.as_dvec3().try_normalize()?;
        // Leaving a collider the segment started inside: not an impact.
        if normal.dot(d) >= 0.0 {
            return None;
        }
        let t = (hit.time_of_impact as f64).clamp(0.0, 1.0);
        Some(ObstacleHit { t, point: p0 + d * t, normal, obstacle: *lookup.get(&entity)? })
    }
}

/// The collision system with Rapier obstacles: surfaces analytically, obstacles by ray casts.
pub fn collide_with_rapier(world: CollisionWorld, rapier: ReadRapierContext, lookup: Res<ColliderLookup>) {
    // Every obstacle planned: its colliders at their poses for this step, as the flight plan has them.
    if let Some(planned) = world.obstacles.planned.clone() {
        let t_mid = world.clock.time_s + 0.5 * world.settings.dt_s;
        collide_particles_with(world, &planned.at(t_mid));
        return;
    }
    match rapier.single() {
        Ok(context) => collide_particles_with(world, &RapierCaster { context: &context, lookup: &lookup }),
        // No Rapier context yet (before the app's first update): surfaces only.
        Err(_) => collide_particles_with(world, &bevy_shotcrete::surfaces::obstacle::NoObstacles),
    }
}

/// Replaces the core's collision system with [`collide_with_rapier`].
pub struct RapierCollisionPlugin;

impl bevy::app::Plugin for RapierCollisionPlugin {
    fn build(&self, app: &mut bevy::app::App) {
        app.insert_resource(ObstacleBackend).add_systems(
            ShotcreteSchedule,
            collide_with_rapier
                .in_set(ShotcreteSystems::Collide)
                .in_set(bevy_shotcrete::schedule::StepwiseFlightSystems),
        );
    }
}
