//! wfrecon: wavefront reconstruction from slope measurements.
//!
//! Pure Rust core, one concept per file: the names users pass (`names`), limits and
//! tuning constants (`tuning`), geometries and their operators (`geometry`, `null_space`),
//! least squares (`grounded` factorization, `dense` reconstructor, `frame_solve` with its
//! `supernodal` kernels, the `lstsq` front, `linear` for a given matrix), Fourier
//! reconstructors (`fourier`, with the Wiener filters of `wiener`), the cumulative
//! reconstructor (`cured`), camera frames (`centroid`, and the diffractive `spots`),
//! parallel loops that can be interrupted (`par`, `pool`), the face every reconstructor
//! shows (`reconstructor`) and the one error type (`error`); `testing` holds the unit
//! tests' helpers. The
//! optional `python` feature adds the PyO3 binding module that maturin builds into
//! `wfrecon._core`.

pub mod centroid;
pub mod cured;
pub mod dense;
pub mod error;
pub mod fourier;
mod frame_solve;
pub mod geometry;
mod grounded;
pub mod linear;
pub mod lstsq;
pub mod names;
mod null_space;
pub mod par;
mod pool;
pub mod reconstructor;
pub mod spots;
mod supernodal;
#[cfg(test)]
mod testing;
pub mod tuning;
pub mod wiener;

#[cfg(feature = "python")]
mod python;

pub use error::{Result, WfError};
pub use fourier::Fourier;
pub use geometry::{Csr, Geometry};
pub use lstsq::LeastSquares;
pub use names::{Boundary, Filter, Kind, Method};
pub use reconstructor::Reconstructor;
