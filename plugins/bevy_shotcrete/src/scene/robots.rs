//! Scene data for robots and obstacles: what a scene file says about them. `bevy_shotcrete_robot` loads
//! the URDFs, solves the paths and spawns the colliders; this module is only the format, with the range
//! checks that need no URDF (the robot crate checks links, joints and limits against the model).
//!
//! Frames: a robot's `base` is the world pose of its URDF root frame *after* the URDF's Z-up frame is
//! turned into the world's Y-up (URDF `(x, y, z)` becomes world `(x, z, -y)`): a robot with the default
//! base stands upright at the origin with its URDF +X along world +X. Tool offsets (`xyz`, `rpy`) are in
//! the URDF's own convention (metres; roll-pitch-yaw in radians about fixed X, Y, Z), and **the nozzle
//! sprays along the offset frame's +Z**, as a tool's approach axis does in ROS.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::pose::Pose;

/// A robot of the scene.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotSpec {
    /// Unique among robots and obstacles; names its entries in the report.
    pub name: String,
    /// The URDF file, relative to the scene file's folder (or absolute).
    pub urdf: String,
    /// World pose of the URDF root (see the module docs for the Z-up to Y-up turn).
    #[serde(default)]
    pub base: Pose,
    /// Material of every link's collision geometry (a key of the scene's `materials`): how particles
    /// rebound off the machine.
    pub material: String,
    /// Joint positions at the start, by joint name, in radians or metres; joints not named start at 0.
    /// Also the start of inverse kinematics for the first target of a Cartesian path.
    #[serde(default)]
    pub initial_joints: BTreeMap<String, f64>,
    /// The nozzle the robot carries.
    #[serde(default)]
    pub tool: Option<ToolSpec>,
    #[serde(default)]
    pub path: RobotPath,
    /// Links or collision elements that particles do not strike, by name pattern (`*` any run of
    /// characters, `?` one): a link's name leaves out all of its collision elements, `link/name` or
    /// `link/index` one of them (its `name` attribute, or its place in the link from 0). Self-collision
    /// helpers such as Franka's `*_sc` links are the usual case. Each pattern must match something.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub exclude_collision: Vec<String>,
    /// The intervals (from 0 s) through which the links' colliders stand at one pose, the path's at the
    /// interval's middle, in seconds. The nozzle itself follows the path every step.
    #[serde(default = "default_collider_sync")]
    pub collider_sync_s: f64,
}

fn default_collider_sync() -> f64 {
    0.005
}

/// A nozzle mounted on a link.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolSpec {
    /// A nozzle of the scene's `nozzles`: its `pose` is replaced by the tool's, and its `motion` must be
    /// `Fixed`.
    pub nozzle: String,
    /// The link that carries it (the tool frame).
    pub link: String,
    /// Offset of the nozzle tip in the link's frame, metres.
    #[serde(default)]
    pub xyz: (f64, f64, f64),
    /// Orientation of the offset frame, roll-pitch-yaw in radians; the spray axis is its +Z.
    #[serde(default)]
    pub rpy: (f64, f64, f64),
}

/// How a robot moves.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum RobotPath {
    /// Stays at its initial joint positions.
    #[default]
    Hold,
    /// Joint-space waypoints at given times, linearly interpolated; before the first the robot is at its
    /// initial joints, after the last it holds the last.
    Joints { waypoints: Vec<JointWaypoint> },
    /// A Cartesian raster over a surface, the nozzle kept on the surface normal at a stand-off, solved to
    /// joint targets by inverse kinematics.
    Raster(RasterPath),
    /// A nozzle path from a CSV file (world frame, or a surface's (u, v, stand-off)), every row solved by
    /// inverse kinematics; the robot needs a tool.
    Toolpath(super::toolpath::ToolpathSpec),
    /// A joint trajectory from a file: a `<robot>_trajectory.csv` (column `time_s`, then one column per
    /// joint by name) or `<robot>_trajectory.json` (ROS `trajectory_msgs/JointTrajectory`) as a run
    /// writes them. Joints not in the file keep their initial positions.
    Trajectory { file: String },
}

/// Joint positions at a time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointWaypoint {
    pub time_s: f64,
    /// By joint name, radians or metres; joints not named keep the previous waypoint's value.
    pub positions: BTreeMap<String, f64>,
}

/// Which side of a surface is sprayed: a rectangle's front is its +Z, a cylinder's front its outside.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub enum Side {
    #[default]
    Front,
    /// From behind the surface: the inside of a tunnel lining.
    Back,
}

/// Distance between neighbouring passes.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum PassSpacing {
    /// In metres.
    Distance(f64),
    /// As a fraction of the spray footprint's diameter that neighbouring passes share (0.5: each pass
    /// covers half of the previous one). The footprint is the nozzle's aperture plus the cone's spread at
    /// the stand-off.
    Overlap(f64),
}

/// The small loops nozzlemen spray in, laid over the path: an ellipse in the surface's plane, long axis
/// along the pass, advancing `advance_per_loop_m` along it per loop.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Ellipse {
    pub length_m: f64,
    pub height_m: f64,
    pub advance_per_loop_m: f64,
}

/// A raster over a region of a surface: passes along u, from `v_m.0` up to `v_m.1`, alternating
/// direction (serpentine), at a constant nozzle speed along the path.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RasterPath {
    /// A surface of the scene (a rectangle, or a cylinder such as a tunnel lining).
    pub surface: String,
    /// The region in the surface's heightfield coordinates, metres: u along a rectangle's width or a
    /// cylinder's arc, v along its height or axis.
    pub u_m: (f64, f64),
    pub v_m: (f64, f64),
    #[serde(default)]
    pub side: Side,
    /// Nozzle tip to surface, along the normal.
    pub standoff_m: f64,
    pub spacing: PassSpacing,
    /// Nozzle speed along the path (without the ellipse).
    pub speed_m_s: f64,
    /// When the path starts; before it the robot is at the path's first pose.
    #[serde(default)]
    pub start_s: f64,
    #[serde(default)]
    pub ellipse: Option<Ellipse>,
    /// Time between the path samples solved by inverse kinematics; joint positions are interpolated
    /// linearly between them.
    #[serde(default = "default_sample")]
    pub sample_s: f64,
}

fn default_sample() -> f64 {
    0.02
}

/// A scene obstacle: a Rapier collider that particles strike; material stuck to it is counted.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleSpec {
    pub name: String,
    pub shape: ObstacleShape,
    #[serde(default)]
    pub pose: Pose,
    /// A key of the scene's `materials`.
    pub material: String,
}

/// Shapes of scene obstacles, in their local frame.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub enum ObstacleShape {
    /// Full sizes along local X, Y, Z, centred.
    Box {
        size_m: (f64, f64, f64),
    },
    /// Axis along local Y, centred.
    Cylinder {
        radius_m: f64,
        length_m: f64,
    },
    Sphere {
        radius_m: f64,
    },
    /// A binary or ASCII STL file (relative to the scene file's folder), scaled.
    Mesh {
        file: String,
        #[serde(default = "unit_scale")]
        scale: (f64, f64, f64),
    },
}

fn unit_scale() -> (f64, f64, f64) {
    (1.0, 1.0, 1.0)
}
