//! The core crate's integration tests, in one test binary (one link instead of one per file): headless
//! apps with `MinimalPlugins` against analytic answers and statistical bounds, scene files, hardening
//! against bad input, and the reference documents against the code.

mod common;
mod detachment;
mod docs;
mod encasement;
mod flight_plan;
mod footprint;
mod hardening;
mod orientation;
mod physics;
mod scene_files;
mod targets;
