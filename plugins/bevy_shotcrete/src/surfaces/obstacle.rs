//! Obstacles: bodies that particles strike but that carry no heightfield (robot links, machines,
//! scaffolding). Material that adheres to an obstacle stays on it and is counted, not mapped.
//!
//! The simulation does not know how an obstacle is shaped: an [`ObstacleCaster`] answers "where does this
//! segment first hit an obstacle". The core runs with [`NoObstacles`]; `bevy_shotcrete_robot` supplies a
//! caster that ray-casts through Rapier's query pipeline. Whoever supplies one:
//! - inserts [`ObstacleBackend`], which stands the core's own collision system down, and runs
//!   `stages::collide::collide_particles_with` with its caster in `ShotcreteSystems::Collide` and in
//!   `StepwiseFlightSystems` (while no obstacle is listed, the flight plan may fly the particles instead);
//! - lists its obstacles in [`ObstacleSet`], with their materials (rebound curve and restitution; density is
//!   not used) and the boxes they stay inside ([`ObstacleSet::reach`], renewed as they move, and
//!   [`ObstacleSet::lifetime_reach`] for the whole run). Segments outside every box are never cast, and the
//!   free-flight bounds of the surface index take the boxes into account, so skipping provably
//!   collision-free steps stays exact. Changing the boxes makes every particle be tested again.
//!
//! Each obstacle keeps an [`ObstacleTally`]: impacts, rebounds, adhered and struck mass and the kinetic
//! energy of the impacts: for a robot's links, where rebound strikes the machine (`robot_exposure` in the
//! report).

use bevy::ecs::prelude::*;
use bevy::math::DVec3;

use crate::physics::geometry::Aabb;
use crate::physics::material::SurfaceMaterial;

/// How far off an obstacle a rebounding particle is put. Obstacles are often single-precision colliders
/// (Rapier's): 0.1 mm is well above their rounding anywhere within 1 km of the origin, so the next segment
/// does not start inside the body it just left.
pub const OBSTACLE_CONTACT_OFFSET: f64 = 1e-4;

/// Where a segment first hits an obstacle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObstacleHit {
    /// Fraction of the segment in `[0, 1]`.
    pub t: f64,
    pub point: DVec3,
    /// Unit normal of the struck face, against the segment's direction.
    pub normal: DVec3,
    /// Index into [`ObstacleSet::obstacles`].
    pub obstacle: u32,
}

/// Finds the first obstacle a straight segment hits. Called from many threads at once.
pub trait ObstacleCaster: Sync {
    /// The first hit of the segment `p0 -> p1` that enters an obstacle (a segment leaving a body it starts
    /// inside does not hit it).
    fn first_hit(&self, p0: DVec3, p1: DVec3) -> Option<ObstacleHit>;

    /// Whether the segment `p0 -> p1` can hit an obstacle at all (no cast where it cannot): by default,
    /// whether it overlaps one of the index's obstacle reach boxes.
    #[inline]
    fn may_hit(&self, index: &crate::surfaces::surface::SurfaceIndex, p0: DVec3, p1: DVec3) -> bool {
        index.may_hit_obstacle(p0, p1)
    }
}

/// The caster of a simulation without obstacles.
pub struct NoObstacles;

impl ObstacleCaster for NoObstacles {
    #[inline(always)]
    fn first_hit(&self, _: DVec3, _: DVec3) -> Option<ObstacleHit> {
        None
    }
}

/// Present when a plugin other than the core resolves collisions (with its own [`ObstacleCaster`]).
#[derive(Resource, Clone, Copy, Debug, Default)]
pub struct ObstacleBackend;

/// What has happened on one obstacle.
#[derive(Clone, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ObstacleTally {
    /// Particles that struck it (adhered or rebounded).
    pub impacts: u64,
    pub rebounds: u64,
    pub adhered_particles: u64,
    /// Mass that stuck to it.
    pub adhered_mass_kg: f64,
    /// Mass of every particle that struck it, rebounding or not.
    pub struck_mass_kg: f64,
    /// Kinetic energy of the impacts, `Σ m v² / 2` at the moment of impact.
    pub impact_energy_j: f64,
    /// The fastest impact.
    pub max_impact_speed_m_s: f64,
}

impl ObstacleTally {
    pub fn record(&mut self, mass_kg: f64, speed_m_s: f64, adhered: bool) {
        self.impacts += 1;
        self.struck_mass_kg += mass_kg;
        self.impact_energy_j += 0.5 * mass_kg * speed_m_s * speed_m_s;
        self.max_impact_speed_m_s = self.max_impact_speed_m_s.max(speed_m_s);
        if adhered {
            self.adhered_particles += 1;
            self.adhered_mass_kg += mass_kg;
        } else {
            self.rebounds += 1;
        }
    }
}

/// One obstacle.
#[derive(Clone, Debug, PartialEq)]
pub struct Obstacle {
    /// The entity that carries the collider.
    pub entity: Entity,
    /// The obstacle's name (a robot link's name, a scene obstacle's name).
    pub name: String,
    /// The robot it belongs to, if any.
    pub robot: Option<String>,
    pub material: SurfaceMaterial,
    pub tally: ObstacleTally,
}

/// Every obstacle of the simulation, and where they can be.
#[derive(Resource, Clone, Debug, Default)]
pub struct ObstacleSet {
    pub obstacles: Vec<Obstacle>,
    /// Boxes the obstacles stay inside until the supplier renews them (a moving robot's links over the
    /// next fraction of a second; a fixed obstacle's own box), in any number per obstacle. Renewing them
    /// sends every particle back to testing. Only segments that overlap one of them are cast, so an
    /// obstacle outside all of them is not struck.
    pub reach: Vec<Aabb>,
    /// A box all obstacles stay inside for the whole run (a robot's swept volume over its whole path), if
    /// known. Without it, particles are not retired early as unreachable when there are obstacles.
    pub lifetime_reach: Option<Aabb>,
    /// The obstacles' poses over time, when the supplier knows them ahead for every obstacle
    /// ([`crate::surfaces::planned_obstacles`]): the flight plan then holds with obstacles too, and both it and the
    /// step-by-step collision cast through it.
    pub planned: Option<std::sync::Arc<crate::surfaces::planned_obstacles::PlannedObstacles>>,
}

/// An obstacle hit recorded during collision, applied to the tallies in chunk order.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ObstacleImpact {
    pub obstacle: u32,
    pub mass_kg: f64,
    pub speed_m_s: f64,
    pub adhered: bool,
}
