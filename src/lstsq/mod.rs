//! Least squares and its relatives: the grounded normal equations factorized once
//! (`grounded`, with the ridge's exact correction), the dense reconstructor built from them
//! (`dense`), the per-frame sparse solve (`frame_solve`) and its supernodal kernels
//! (`supernodal`), the `LeastSquares` front (`least_squares`) and any reconstructor given
//! by its matrix (`linear`).

pub(crate) mod dense;
pub(crate) mod frame_solve;
pub(crate) mod grounded;
pub mod lattice_map;
mod least_squares;
pub mod linear;
pub(crate) mod supernodal;

pub use least_squares::*;
