//! wfrecon: wavefront reconstruction from slope measurements.
//!
//! Pure Rust core (geometry, least squares, Fourier); the optional `python` feature adds
//! the PyO3 binding module that maturin builds into `wfrecon._core`.

pub mod error;
pub mod fourier;
pub mod geometry;
pub mod lstsq;
mod pool;
mod supernodal;

#[cfg(feature = "python")]
mod python;

pub use error::{Result, WfError};
pub use fourier::{Boundary, Fourier};
pub use geometry::{Csr, Geometry, Kind};
pub use lstsq::{LeastSquares, Method};
