//! The `shotcrete` application's library part: what its commands share with the tests.
//!
//! [`editor_state`] is the editor's state without a window (panel edits, validation, saving), so it can
//! be tested headless. [`machine`] is `bench`'s reference workload (its tests run in this crate's test
//! binary, apart from the heap warm-up's, which threads ending beside it would disturb).

pub mod editor_state;
pub mod machine;
