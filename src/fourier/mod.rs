//! Fourier reconstructors (rustfft): O(N² log N) per frame. By stage: the filters of each
//! geometry's periodic model (`filters`) and the Wiener ones (`wiener`); the boundaries
//! (periodic, extension, mirror, Gerchberg) as plans of where slopes go on the torus
//! (`plan`) and laying a frame by its plan (`lay`); the float64/float32 transforms and
//! scratch (`engine`); the reconstructor that builds them once and runs frames
//! (`reconstructor`).

mod engine;
mod filters;
mod lay;
mod plan;
mod reconstructor;
pub mod wiener;

pub use engine::{Real, rows_fft};
pub use reconstructor::*;
