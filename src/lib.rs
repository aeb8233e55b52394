//! wfrecon: wavefront reconstruction from slope measurements.
//!
//! Pure Rust core, a folder per concept, each `mod.rs` a short map, in the order the data
//! flows: `core` (names, the error type, the Reconstructor trait, interruptible
//! parallel loops), `geometry` (grids, masks, operators, null space),
//! `lstsq` (grounded normal equations, dense and sparse least squares, Linear), `fourier`
//! (filters, plans and boundaries, the engine, Wiener), `cured` (the cumulative reconstructor) and
//! `sensor` (centroiding, diffractive spots), `control` (the loop's mirror kernels). The optional `python` feature adds the PyO3
//! binding module (`python`) that maturin builds into `wfrecon._core`.

pub mod control;
pub mod core;
pub mod cured;
pub mod fourier;
pub mod geometry;
pub mod lstsq;
pub mod sensor;

#[cfg(feature = "python")]
mod python;

pub use crate::core::error::{Result, WfError};
pub use crate::core::names::{Boundary, Filter, Kind, Method};
pub use crate::core::reconstructor::Reconstructor;
pub use fourier::Fourier;
pub use geometry::{Csr, Geometry};
pub use lstsq::LeastSquares;
