//! Fourier reconstructors: the filters of each geometry's periodic model, the boundaries
//! (periodic, extension, mirror, Gerchberg) as plans of where slopes go on the torus, and
//! the float64/float32 engine (`engine`); the Wiener and anti-aliasing Wiener filters
//! (`wiener`).

mod engine;
pub mod wiener;

pub use engine::*;
