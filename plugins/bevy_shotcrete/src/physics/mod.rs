//! The ground floor: the physics as plain types and functions, with no systems and no knowledge of the
//! schedule. Everything above builds on these.
//!
//! - [`ballistics`]: gravity, air drag, and the integrators that fly a particle between impacts;
//! - [`geometry`]: surface shapes, frames, and the exact segment tests against planes and cylinders;
//! - [`material`]: what happens at an impact (rebound curve, restitution, cohesion, cushion) and the presets;
//! - [`heightfield`]: the deposited layer on a surface, and how an adhered particle's volume is added;
//! - [`rng`]: the seeded random streams that make every result depend on the seed alone.

pub mod ballistics;
pub mod geometry;
pub mod heightfield;
pub mod material;
pub mod rng;
