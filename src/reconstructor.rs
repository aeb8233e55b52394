//! The face every reconstructor shows: built once from a geometry, then slope frames in and
//! phase frames out, as (F, rows, cols) stacks, asking a `Stop` between pieces of work.

use crate::error::{Result, try_reserve};
use crate::geometry::Geometry;
use crate::par::{NEVER, Stop};
use ndarray::{Array3, ArrayView3, ArrayViewMut3};

/// A float64 or float32 number read as float64: slopes given in either precision, the
/// sparse factor's entries (accumulation is in float64 either way).
pub trait Value: Copy + Send + Sync + 'static {
    fn f(self) -> f64;
}
impl Value for f64 {
    #[inline(always)]
    fn f(self) -> f64 {
        self
    }
}
impl Value for f32 {
    #[inline(always)]
    fn f(self) -> f64 {
        self as f64
    }
}

/// A stack of frames (F, rows, cols): slopes in, phases out.
pub type Frames<'a> = ArrayView3<'a, f64>;
pub type FramesMut<'a> = ArrayViewMut3<'a, f64>;

pub trait Reconstructor: Sync {
    fn geometry(&self) -> &Geometry;

    /// Reconstructs each frame of (F, ...) slope stacks into `out` (F, N, N): NaN outside
    /// the mask, the modes no slope sees removed. Asks `stop` between frames (or chunks,
    /// blocks and iterations) and returns `WfError::Interrupted` when it says so.
    fn reconstruct_until(
        &self,
        sx: ArrayView3<f64>,
        sy: ArrayView3<f64>,
        out: ArrayViewMut3<f64>,
        stop: Stop,
    ) -> Result<()>;

    /// `reconstruct_until` for float32 slope stacks. The default converts them to float64
    /// (allocated fallibly: a refused allocation is an error, not an abort); Fourier reads
    /// them as they are.
    fn reconstruct_f32_until(
        &self,
        sx: ArrayView3<f32>,
        sy: ArrayView3<f32>,
        out: ArrayViewMut3<f64>,
        stop: Stop,
    ) -> Result<()> {
        let widen = |a: ArrayView3<f32>| -> Result<Array3<f64>> {
            let mut data = Vec::new();
            try_reserve(&mut data, a.len(), "a float64 copy of the float32 slopes")?;
            data.extend(a.iter().map(|&v| v as f64));
            Ok(Array3::from_shape_vec(a.raw_dim(), data).expect("same shape"))
        };
        let (sx, sy) = (widen(sx)?, widen(sy)?);
        self.reconstruct_until(sx.view(), sy.view(), out, stop)
    }

    /// `reconstruct_until` without interruption.
    fn reconstruct(&self, sx: Frames, sy: Frames, out: FramesMut) -> Result<()> {
        self.reconstruct_until(sx, sy, out, NEVER)
    }
}
