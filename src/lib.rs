//! The `shotcrete` application's library part: what its commands share with the tests.
//!
//! [`editor_state`] is the editor's state without a window (panel edits, validation, saving), so it can
//! be tested headless.

pub mod editor_state;
