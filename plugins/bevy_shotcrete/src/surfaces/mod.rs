//! Surfaces and the queries over them: what a particle can strike, and how to find out fast.
//!
//! - [`surface`]: the [`SpraySurface`] component, its [`SurfaceTally`], and the [`SurfaceIndex`] that the
//!   stages test particles against;
//! - [`broad_phase`]: the bounding-volume tree over cylinders and the free-flight bounds (how long a
//!   particle provably meets nothing);
//! - [`bar_layer`]: layers of parallel rebar, and the exact free-flight bound through a mesh of them;
//! - [`obstacle`]: bodies that are not spray surfaces (robot links, machines), reached through the
//!   [`ObstacleCaster`](obstacle::ObstacleCaster) trait;
//! - [`planned_obstacles`]: obstacles whose poses are known ahead (a robot along its planned path), for
//!   the flight plan;
//! - [`encasement`]: bars whose own layer grows their radius, section by section;
//! - [`contact`]: one flight segment against all of these, with rebound or adhesion ([`contact::resolve_step`]),
//!   shared by the collide stage and the flight plan.

pub mod bar_layer;
pub mod broad_phase;
pub mod contact;
pub mod encasement;
pub mod obstacle;
pub mod planned_obstacles;
pub mod surface;

pub use surface::{IndexedSurface, SpraySurface, SurfaceIndex, SurfaceTally};
