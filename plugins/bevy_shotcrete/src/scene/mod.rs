//! Scene files: a whole simulation set-up as RON, loaded into typed structs, validated, and spawned.
//!
//! A scene names its materials, lists surfaces (and rebar grids that expand into bars), nozzles with an
//! optional scripted motion, and the simulation settings. Every struct rejects unknown fields. Loading
//! reports a syntax error with the file, line and column; [`Scene::validate`] reports every out-of-range
//! value with the field's path and the allowed range. See `scenes/*.ron` and `docs/scene-format.md`.
//!
//!
//! - [`format`]: the structs a scene file is read into;
//! - [`pose`]: placements (translation, rotation or a point to look at);
//! - [`robots`]: what a scene says about robots, their paths, and obstacles (the robot crate acts on it);
//! - [`load`]: reading, the limits, and validation with field paths;
//! - [`overrides`]: any field set by its path (`--set`), and the scene's fingerprint;
//! - [`spawn`]: a scene into a world.

pub mod format;
pub mod load;
pub mod overrides;
pub mod pose;
pub mod robots;
pub mod spawn;
pub mod toolpath;

pub use format::*;
pub use load::*;
pub use overrides::{Override, apply_overrides, scene_hash};
pub use pose::Pose;
pub use robots::*;
pub use spawn::*;
pub use toolpath::{ToolpathFrame, ToolpathSpec};
