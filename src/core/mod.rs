//! What every part shares: the names users pass (`names`), limits and tuning constants in
//! one place (`tuning`), the one error type (`error`), the face every reconstructor shows
//! (`reconstructor`), parallel loops that can be interrupted (`par`) and per-thread scratch
//! (`pool`); `testing` holds the unit tests' helpers.

pub mod error;
pub mod names;
pub mod par;
pub(crate) mod pool;
pub mod reconstructor;
#[cfg(test)]
pub(crate) mod testing;
pub mod tuning;
