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
//! The crate's folders are the pipeline, from the ground up; a module uses only those above it in this
//! list, never one further down:
//! - [`physics`]: ballistics and integrators, geometry, material, heightfield, random streams (no systems);
//! - [`settings`]: [`SimulationSettings`], the serialisable choices of a run;
//! - [`particles`]: the [`ParticlePool`] and the [`MassLedger`];
//! - [`surfaces`]: the [`SpraySurface`] component, the [`SurfaceIndex`] and the queries over it (bounding
//!   volumes, free-flight bounds, bar layers, obstacles), and the contact kernel shared by the stages;
//! - [`schedule`]: [`ShotcreteSchedule`], its chained [`ShotcreteSystems`] sets, the clock and the drive;
//! - [`stages`]: one module per set in run order (prepare, emit, integrate, collide, deposit, detach,
//!   retire), each with its plugin;
//! - [`targets`]: spray targets on the surfaces, their thickness figures, the waste split and the timeline;
//! - [`flight_plan`]: whole flights planned ahead where particles cannot affect one another, standing in
//!   for the integrate and collide stages through [`schedule::StepwiseFlightSystems`];
//! - [`scene`]: scene files (format, validation, spawning); [`export`]: report and images;
//! - [`plugins`]: [`ShotcretePlugins`], the stages' plugins together.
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

pub mod export;
pub mod flight_plan;
pub mod parallel;
pub mod particles;
pub mod physics;
pub mod plugins;
#[cfg(feature = "render")]
pub mod render;
pub mod scene;
pub mod schedule;
pub mod settings;
pub mod stages;
pub mod surfaces;
pub mod targets;

pub use particles::{MassLedger, ParticlePool};
pub use physics::ballistics::{Drag, Gravity, Integrator};
pub use physics::geometry::SurfaceShape;
pub use physics::heightfield::{Heightfield, Splat};
pub use physics::material::{MaterialPreset, ReboundCurve, SurfaceMaterial};
pub use plugins::ShotcretePlugins;
pub use schedule::{ShotcreteSchedule, ShotcreteSystems, SimulationClock, SimulationDrive, step, steps};
pub use settings::{CollisionTest, SimulationSettings};
pub use stages::emit::{Nozzle, NozzleEmitter, NozzleMotion, NozzleVelocity};
pub use surfaces::contact::PendingDeposits;
pub use surfaces::obstacle::{ObstacleCaster, ObstacleSet};
pub use surfaces::{SpraySurface, SurfaceIndex, SurfaceTally};

/// The common imports.
pub mod prelude {
    pub use crate::ShotcretePlugins;
    pub use crate::particles::{MassLedger, ParticlePool};
    pub use crate::physics::ballistics::{Drag, Gravity, Integrator};
    pub use crate::physics::geometry::SurfaceShape;
    pub use crate::physics::heightfield::{Heightfield, Splat};
    pub use crate::physics::material::{
        Cohesion, Cushion, FailureCriterion, MaterialPreset, Rebound, ReboundCurve, Restitution, SurfaceMaterial,
    };
    pub use crate::schedule::{ShotcreteSchedule, ShotcreteSystems, SimulationClock, SimulationDrive};
    pub use crate::settings::{CollisionTest, SimulationSettings};
    pub use crate::stages::emit::{
        ConeDistribution, Flow, Nozzle, NozzleMotion, NozzleVelocity, SpeedProfile, SpeedRange,
    };
    pub use crate::surfaces::{SpraySurface, SurfaceTally};
}
