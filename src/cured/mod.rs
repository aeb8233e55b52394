//! CuReD, the cumulative reconstructor with domain decomposition: chains of point
//! differences integrated per domain and the domains' pistons by least squares (`chains`,
//! any mask), and the unmasked square's fast path, four domains per SIMD lane (`square`).

mod chains;

pub use chains::CuReD;
