//! The face every reconstructor shows: built once from a geometry, then slope frames in and
//! phase frames out, as (F, rows, cols) stacks, asking a `Stop` between pieces of work.

use crate::core::error::{Result, WfError, try_reserve};
use crate::core::par::{NEVER, Stop};
use crate::geometry::Geometry;
use ndarray::{Array3, ArrayView3, ArrayViewMut3};

/// Default ceiling on what a reconstructor may allocate (its matrix, factor or FFT
/// buffers): 2 GiB. Raised with `memory_limit=`.
pub const DEFAULT_MEMORY_LIMIT: u64 = 2 << 30;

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

/// `Reconstructor` for a type with a `geometry` field and a generic
/// `run(&self, sx, sy, out, stop)` that reads float64 and float32 slopes alike (no float64
/// copy of float32 slopes first): both entry points forward to it.
macro_rules! reconstructor_of_either_precision {
    ($t:ty) => {
        impl $crate::core::reconstructor::Reconstructor for $t {
            fn geometry(&self) -> &$crate::geometry::Geometry {
                &self.geometry
            }

            fn reconstruct_until(
                &self,
                sx: $crate::core::reconstructor::Frames,
                sy: $crate::core::reconstructor::Frames,
                out: $crate::core::reconstructor::FramesMut,
                stop: $crate::core::par::Stop,
            ) -> $crate::core::error::Result<()> {
                self.run(sx, sy, out, stop)
            }

            fn reconstruct_f32_until(
                &self,
                sx: ndarray::ArrayView3<f32>,
                sy: ndarray::ArrayView3<f32>,
                out: $crate::core::reconstructor::FramesMut,
                stop: $crate::core::par::Stop,
            ) -> $crate::core::error::Result<()> {
                self.run(sx, sy, out, stop)
            }
        }
    };
}
pub(crate) use reconstructor_of_either_precision;

/// `first(sx, sy, out, stop)` (a reconstructor's own call), and where it reports
/// `WfError::Overflow` (finite slopes too large for its sums: near 1e308 in float64, 1e20
/// into a float32 engine), the same reconstruction of the slopes scaled by a power of two
/// into [-1, 1], the phase scaled back. Every reconstructor is linear and a power of two
/// scales exactly, so this is the phase the unscaled sums would give without overflow; if
/// the phase itself does not fit float64, `Overflow` (a clear error, not inf or NaN).
pub fn scaled<S: Value>(
    rec: &(dyn Reconstructor + Send + Sync),
    sx: ArrayView3<S>,
    sy: ArrayView3<S>,
    mut out: FramesMut,
    stop: Stop,
    first: impl FnOnce(ArrayView3<S>, ArrayView3<S>, FramesMut, Stop) -> Result<()>,
) -> Result<()> {
    let what = match first(sx.view(), sy.view(), out.view_mut(), stop) {
        Err(WfError::Overflow(what)) => what,
        other => return other,
    };
    let largest = sx.iter().chain(sy.iter()).map(|v| v.f().abs()).filter(|v| v.is_finite()).fold(0.0, f64::max);
    if largest == 0.0 {
        return Err(WfError::Overflow(what));
    }
    // 2^e >= largest; applied as two halves so that neither factor leaves the range.
    let e = largest.log2().ceil() as i32;
    let (a, b) = (e / 2, e - e / 2);
    let (down_a, down_b) = (2f64.powi(-a), 2f64.powi(-b));
    let widen = |x: &ArrayView3<S>| -> Result<Array3<f64>> {
        let mut data = Vec::new();
        try_reserve(&mut data, x.len(), "the scaled copy of the slopes")?;
        data.extend(x.iter().map(|&v| v.f() * down_a * down_b));
        Ok(Array3::from_shape_vec(x.raw_dim(), data).expect("same shape"))
    };
    let (sxs, sys) = (widen(&sx)?, widen(&sy)?);
    rec.reconstruct_until(sxs.view(), sys.view(), out.view_mut(), stop).map_err(|err| match err {
        WfError::Overflow(_) => WfError::Overflow(what.clone()),
        other => other,
    })?;
    let (up_a, up_b) = (2f64.powi(a), 2f64.powi(b));
    let mut infinite = false;
    for v in out.iter_mut() {
        *v = *v * up_a * up_b;
        infinite |= v.is_infinite();
    }
    if infinite { Err(WfError::Overflow(format!("{what} (the phase itself)"))) } else { Ok(()) }
}
