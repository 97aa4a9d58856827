//! # bevy_shotcrete
//!
//! A shotcrete (sprayed concrete) process simulation as Bevy plugins, after *Toward shotcrete process
//! simulation to support robotic operation*: particles leave a [`Nozzle`] in a spray cone, fly under gravity
//! and optional drag, strike [`SpraySurface`]s (finite planes and cylinders), rebound or adhere by the
//! impact angle, and build up a [`Heightfield`] on each surface. A [`MassLedger`] accounts for every
//! kilogram.
//!
//! Add [`ShotcretePlugins`] to an app that has `DefaultPlugins`, or `MinimalPlugins` with
//! `TransformPlugin`; spawn surfaces and nozzles, and the simulation follows the app's virtual time in its
//! own single-threaded [`ShotcreteSchedule`]; or set [`SimulationDrive::Manual`] and call [`step`]. A scene
//! file ([`scene`]) describes a whole set-up; [`export`] writes the results.
//!
//! Units are SI throughout; the world is Y-up.
//!
//! ```no_run
//! use bevy::prelude::*;
//! use bevy_shotcrete::prelude::*;
//!
//! App::new()
//!     .add_plugins((MinimalPlugins, TransformPlugin, ShotcretePlugins))
//!     .add_systems(Startup, |mut commands: Commands| {
//!         commands.spawn((
//!             SpraySurface {
//!                 shape: SurfaceShape::Rectangle { size_m: (3.0, 2.5) },
//!                 material: MaterialPreset::WetMix.material(),
//!                 cell_size_m: 0.02,
//!             },
//!             Transform::from_xyz(0.0, 1.25, 0.0),
//!         ));
//!         // The spray axis is the nozzle's local -Z: look at the wall.
//!         commands.spawn((Nozzle::default(), Transform::from_xyz(0.0, 1.25, 1.5).looking_at(Vec3::new(0.0, 1.25, 0.0), Vec3::Y)));
//!     })
//!     .run();
//! ```

pub mod bar_layer;
pub mod broad_phase;
pub mod collision;
pub mod detachment;
pub mod emission;
pub mod export;
pub mod forecast;
pub mod geometry;
pub mod heightfield;
pub mod integrator;
pub mod ledger;
pub mod material;
pub mod obstacle;
pub mod parallel;
pub mod particles;
#[cfg(feature = "render")]
pub mod render;
pub mod rig;
pub mod rng;
pub mod scene;
pub mod schedule;
pub mod surface;

use bevy::app::{App, Plugin, PluginGroup, PluginGroupBuilder};
use bevy::ecs::schedule::IntoScheduleConfigs;

pub use collision::{CollisionTest, PendingDeposits};
pub use emission::{Nozzle, NozzleEmitter, NozzleMotion};
pub use geometry::SurfaceShape;
pub use heightfield::{Heightfield, Splat};
pub use integrator::{Drag, Gravity, Integrator};
pub use ledger::MassLedger;
pub use material::{MaterialPreset, ReboundCurve, SurfaceMaterial};
pub use obstacle::{ObstacleCaster, ObstacleSet};
pub use particles::ParticlePool;
pub use schedule::{
    ShotcreteSchedule, ShotcreteSystems, SimulationClock, SimulationDrive, SimulationSettings, step, steps,
};
pub use surface::{SpraySurface, SurfaceIndex, SurfaceTally};

/// The common imports.
pub mod prelude {
    pub use crate::ShotcretePlugins;
    pub use crate::collision::CollisionTest;
    pub use crate::emission::{ConeDistribution, Flow, Nozzle, NozzleMotion, SpeedRange};
    pub use crate::geometry::SurfaceShape;
    pub use crate::heightfield::{Heightfield, Splat};
    pub use crate::integrator::{Drag, Gravity, Integrator};
    pub use crate::ledger::MassLedger;
    pub use crate::material::{Cohesion, Cushion, MaterialPreset, Rebound, ReboundCurve, Restitution, SurfaceMaterial};
    pub use crate::particles::ParticlePool;
    pub use crate::schedule::{
        ShotcreteSchedule, ShotcreteSystems, SimulationClock, SimulationDrive, SimulationSettings,
    };
    pub use crate::surface::{SpraySurface, SurfaceTally};
}

/// All of the simulation's plugins.
pub struct ShotcretePlugins;

impl PluginGroup for ShotcretePlugins {
    fn build(self) -> PluginGroupBuilder {
        PluginGroupBuilder::start::<Self>()
            .add(schedule::ShotcreteSchedulePlugin)
            .add(EmissionPlugin)
            .add(FlightPlugin)
            .add(CollisionPlugin)
            .add(ForecastPlugin)
            .add(DetachmentPlugin)
            .add(LedgerPlugin)
    }
}

/// Nozzles emitting particles ([`emission`]).
pub struct EmissionPlugin;

impl Plugin for EmissionPlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(ShotcreteSchedule, emission::emit_particles.in_set(ShotcreteSystems::Emit));
    }
}

/// The particle pool, gravity, drag and integration ([`particles`], [`integrator`]).
pub struct FlightPlugin;

impl Plugin for FlightPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<ParticlePool>()
            .init_resource::<Gravity>()
            .add_systems(ShotcreteSchedule, particles::prepare_pool.in_set(ShotcreteSystems::Prepare))
            .add_systems(
                ShotcreteSchedule,
                integrator::integrate_particles.in_set(ShotcreteSystems::Integrate).run_if(forecast::step_by_step),
            );
    }
}

/// Surfaces, collision, rebound and deposition into heightfields ([`surface`], [`collision`]).
pub struct CollisionPlugin;

impl Plugin for CollisionPlugin {
    fn build(&self, app: &mut App) {
        use bevy::ecs::schedule::common_conditions::{not, resource_exists};
        app.init_resource::<SurfaceIndex>()
            .init_resource::<PendingDeposits>()
            .init_resource::<obstacle::ObstacleSet>()
            .add_systems(ShotcreteSchedule, surface::sync_surfaces.in_set(ShotcreteSystems::Prepare))
            .add_systems(
                ShotcreteSchedule,
                collision::collide_particles
                    .in_set(ShotcreteSystems::Collide)
                    .run_if(not(resource_exists::<obstacle::ObstacleBackend>))
                    .run_if(forecast::step_by_step),
            )
            .add_systems(ShotcreteSchedule, collision::deposit_particles.in_set(ShotcreteSystems::Deposit));
    }
}

/// Flight forecasts: each particle's flight worked out ahead, in parallel batches, where the scene
/// allows ([`forecast`]). Without this plugin every scene runs step by step.
pub struct ForecastPlugin;

impl Plugin for ForecastPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<forecast::Forecast>()
            .add_systems(
                ShotcreteSchedule,
                forecast::decide_forecast
                    .in_set(ShotcreteSystems::Prepare)
                    .after(surface::sync_surfaces)
                    .after(particles::prepare_pool),
            )
            .add_systems(
                ShotcreteSchedule,
                forecast::plan_flights.in_set(ShotcreteSystems::Integrate).run_if(forecast::forecasting),
            )
            .add_systems(
                ShotcreteSchedule,
                forecast::apply_forecast.in_set(ShotcreteSystems::Collide).run_if(forecast::forecasting),
            );
    }
}

/// Cohesion failure: seed-fill detachment of over-thick layers, re-emitted as falling particles
/// ([`detachment`]).
pub struct DetachmentPlugin;

impl Plugin for DetachmentPlugin {
    fn build(&self, app: &mut App) {
        app.add_systems(ShotcreteSchedule, detachment::detach_layers.in_set(ShotcreteSystems::Detach));
    }
}

/// The mass ledger and retirement of particles ([`ledger`]).
pub struct LedgerPlugin;

impl Plugin for LedgerPlugin {
    fn build(&self, app: &mut App) {
        app.init_resource::<MassLedger>()
            .add_systems(ShotcreteSchedule, ledger::retire_particles.in_set(ShotcreteSystems::Retire));
    }
}
