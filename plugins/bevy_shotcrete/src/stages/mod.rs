//! The pipeline: one module per [`ShotcreteSystems`] set, in the order a step runs them, each with the
//! plugin that adds its systems. A module may use what an earlier stage made, never a later one.
//!
//! 1. [`prepare`]: the pool and the surface index brought up to date with the settings and the scene;
//! 2. [`emit`]: nozzles put new particles into the pool;
//! 3. [`integrate`]: every particle's collision-free flight over the step;
//! 4. [`collide`]: flight segments against surfaces and obstacles; rebound or adhesion;
//! 5. [`deposit`]: adhered particles added to the heightfields;
//! 6. [`detach`]: layers grown too thick fall off (cohesion failure) as new particles;
//! 7. [`retire`]: particles that left the air leave the pool; the clock advances.
//!
//! Integrate and collide are also in [`StepwiseFlightSystems`]: the flight plan
//! (`crate::flight_plan`) stands in for them while it holds.

pub mod collide;
pub mod deposit;
pub mod detach;
pub mod emit;
pub mod integrate;
pub mod prepare;
pub mod retire;

use bevy::app::{App, Plugin};
use bevy::ecs::schedule::IntoScheduleConfigs;
use bevy::ecs::schedule::common_conditions::{not, resource_exists};

use crate::particles::{MassLedger, ParticlePool};
use crate::physics::ballistics::Gravity;
use crate::schedule::{ShotcreteSchedule, ShotcreteSystems, StepwiseFlightSystems, advance_clock};
use crate::surfaces::SpraySurface;
use crate::surfaces::SurfaceIndex;
use crate::surfaces::contact::PendingDeposits;
use crate::surfaces::obstacle::{ObstacleBackend, ObstacleSet};

/// [`prepare`]: the pool's capacity and step, the surface index and the heightfields' sizes.
pub struct PreparePlugin;

impl Plugin for PreparePlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<ParticlePool>()
            .init_resource::<Gravity>()
            .init_resource::<MassLedger>()
            .init_resource::<SurfaceIndex>()
            .init_resource::<ObstacleSet>()
            .add_systems(ShotcreteSchedule, prepare::prepare_pool.in_set(ShotcreteSystems::Prepare))
            .add_systems(ShotcreteSchedule, prepare::sync_surfaces.in_set(ShotcreteSystems::Prepare));
    }
}

/// [`emit`]: nozzles emitting particles.
pub struct EmitPlugin;

impl Plugin for EmitPlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(ShotcreteSchedule, emit::emit_particles.in_set(ShotcreteSystems::Emit));
    }
}

/// [`integrate`]: flight over the step, step by step.
pub struct IntegratePlugin;

impl Plugin for IntegratePlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(
            ShotcreteSchedule,
            integrate::integrate_particles.in_set(ShotcreteSystems::Integrate).in_set(StepwiseFlightSystems),
        );
    }
}

/// [`collide`]: the core's collision system, surfaces only. It stands down when an [`ObstacleBackend`]
/// is present (that backend then runs [`collide::collide_particles_with`] with its obstacles).
pub struct CollidePlugin;

impl Plugin for CollidePlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<PendingDeposits>().add_systems(
            ShotcreteSchedule,
            collide::collide_particles
                .in_set(ShotcreteSystems::Collide)
                .in_set(StepwiseFlightSystems)
                .run_if(not(resource_exists::<ObstacleBackend>)),
        );
    }
}

/// [`deposit`]: adhered particles into the heightfields.
pub struct DepositPlugin;

impl Plugin for DepositPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<PendingDeposits>()
            .add_systems(ShotcreteSchedule, deposit::deposit_particles.in_set(ShotcreteSystems::Deposit))
            .add_systems(
                ShotcreteSchedule,
                crate::surfaces::encasement::grow_coats
                    .after(deposit::deposit_particles)
                    .in_set(ShotcreteSystems::Deposit),
            );
    }
}

/// [`detach`]: cohesion failure, seed-fill detachment of over-thick layers, re-emitted as falling
/// particles. Every [`SpraySurface`] gets the scan's state ([`detach::SeedFill`]).
pub struct DetachPlugin;

impl Plugin for DetachPlugin {
    fn build(&self, app: &mut App) {
        app.register_required_components::<SpraySurface, detach::SeedFill>()
            .add_systems(ShotcreteSchedule, detach::detach_layers.in_set(ShotcreteSystems::Detach));
    }
}

/// [`retire`]: particles leaving the pool, before the clock advances.
pub struct RetirePlugin;

impl Plugin for RetirePlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<MassLedger>().add_systems(
            ShotcreteSchedule,
            retire::retire_particles.in_set(ShotcreteSystems::Retire).before(advance_clock),
        );
    }
}
