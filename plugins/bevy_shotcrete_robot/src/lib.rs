//! # bevy_shotcrete_robot
//!
//! Robots for [`bevy_shotcrete`]: a URDF arm or spraying boom carries the nozzle along a planned path,
//! its links are Rapier colliders that particles strike, and what strikes each link is tallied
//! (`robot_exposure` in the report: the figure that tells a robot designer where rebound hits the machine).
//!
//! - [`model`]: URDF (via `urdf-rs`) into a checked tree of links and joints with collision geometry
//!   (box, cylinder, capsule, sphere, STL, COLLADA or OBJ mesh); [`mesh`] reads the meshes.
//! - [`kinematics`]: forward kinematics, and damped-least-squares inverse kinematics for a nozzle position
//!   and spray axis with joint limits.
//! - [`path`]: joint waypoints, and Cartesian rasters over a wall or a tunnel band (stand-off, pass
//!   spacing or overlap, speed, the nozzleman's ellipses), solved into joint trajectories; unreachable
//!   targets are reported, never clamped silently.
//! - [`spawn`]: a scene's robots and obstacles as entities: links in a hierarchy under the robot's root
//!   (URDF Z-up turned to the world's Y-up there), a [`JointState`] on each moved link, colliders as
//!   children of their links, every collider marked [`SprayObstacle`].
//! - [`drive`]: moves robots along their trajectories each simulation step (the nozzle every step, the
//!   colliders every `collider_sync_s`) and has Rapier sync the moved colliders.
//! - [`cast`]: the obstacle caster that ray-casts each flight segment through Rapier's query pipeline,
//!   and the collision system that uses it.
//!
//! Add [`RobotPlugins`] after `ShotcretePlugins`. By default ([`RapierSetup::Own`]) they add Rapier's
//! plugin in a schedule of their own, [`RapierSyncSchedule`], run from inside the simulation step after
//! the links move, so headless batches that call `bevy_shotcrete::steps` directly see moved colliders.
//! An app that runs Rapier itself uses [`RapierSetup::App`]: the links' transforms are then written each
//! step and Rapier syncs them when the app runs it.
//!
//! Any entity with a Rapier `Collider` and a [`SprayObstacle`] is an obstacle; colliders without one are
//! not struck by particles.

pub mod cast;
pub mod drive;
pub mod kinematics;
pub mod mesh;
pub mod model;
pub mod path;
pub mod plan;
#[cfg(feature = "render")]
pub mod render;
pub mod spawn;
pub mod trajectory;

use std::path::{Path, PathBuf};

use bevy::app::{App, PluginGroup, PluginGroupBuilder};
use bevy::ecs::prelude::*;
use bevy::ecs::schedule::ScheduleLabel;

pub use drive::{JointState, Robot, RobotLink, SprayObstacle, ToolMount};
pub use model::RobotModel;
pub use spawn::{headless_app, spawn_rigs};

/// The common imports.
pub mod prelude {
    pub use crate::drive::SprayObstacle;
    pub use crate::drive::{JointState, Robot, RobotLink, ToolMount};
    pub use crate::{RapierSetup, RobotError, RobotPlugins};
}

/// Why a robot or obstacle could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum RobotError {
    #[error("{}: {message}", path.display())]
    Urdf { path: PathBuf, message: String },
    /// A scene's robot or obstacle refers to something its model does not have.
    #[error("{field}: {message}")]
    Scene { field: String, message: String },
}

impl RobotError {
    pub fn urdf(path: &Path, message: String) -> Self {
        RobotError::Urdf { path: path.to_owned(), message }
    }

    pub fn scene(field: impl Into<String>, message: impl Into<String>) -> Self {
        RobotError::Scene { field: field.into(), message: message.into() }
    }
}

/// The schedule Rapier's plugin runs in under [`RapierSetup::Own`].
#[derive(ScheduleLabel, Clone, Debug, PartialEq, Eq, Hash)]
pub struct RapierSyncSchedule;

/// Who runs Rapier.
#[derive(Resource, Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum RapierSetup {
    /// The robot plugins add Rapier in [`RapierSyncSchedule`] and run it whenever colliders move.
    #[default]
    Own,
    /// The app adds and runs Rapier itself (for example in `PostUpdate`); colliders are as of its last run.
    App,
}

/// The robot plugins: motion along paths, Rapier collision, exposure tallies.
#[derive(Default)]
pub struct RobotPlugins {
    pub rapier: RapierSetup,
}

impl PluginGroup for RobotPlugins {
    fn build(self) -> PluginGroupBuilder {
        PluginGroupBuilder::start::<Self>()
            .add(drive::RobotMotionPlugin { rapier: self.rapier })
            .add(cast::RapierCollisionPlugin)
    }
}

/// Records who runs Rapier (the first plugin to ask decides).
pub(crate) fn insert_setup(app: &mut App, setup: RapierSetup) {
    if !app.world().contains_resource::<RapierSetup>() {
        app.insert_resource(setup);
    }
}
