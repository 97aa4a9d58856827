//! The particles in the air and the account of every kilogram.
//!
//! - [`pool`]: the [`ParticlePool`], every airborne particle in structure-of-arrays form;
//! - [`ledger`]: the [`MassLedger`] (emitted = deposited + on obstacles + airborne + escaped) and the
//!   numeric faults caught at the boundaries.

pub mod ledger;
pub mod pool;

pub use ledger::*;
pub use pool::*;
