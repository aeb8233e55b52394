//! What every part shares: the names users pass (`names`), the one error type (`error`), the
//! face every reconstructor shows and its memory ceiling (`reconstructor`), parallel loops
//! that can be interrupted and the stack split they share (`par`) and per-thread scratch
//! (`pool`); `testing` holds the unit tests' helpers. Each tuning constant sits beside the
//! algorithm it tunes (the measurements behind them are in docs/benchmarks.md).

pub mod error;
pub mod names;
pub mod par;
pub(crate) mod pool;
pub mod reconstructor;
#[cfg(test)]
pub(crate) mod testing;
