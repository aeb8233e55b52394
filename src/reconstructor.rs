//! The face every reconstructor shows: built once from a geometry, then slope frames in and
//! phase frames out, as (F, rows, cols) stacks, asking a `Stop` between pieces of work.

use crate::error::Result;
use crate::geometry::Geometry;
use crate::par::{NEVER, Stop};
use ndarray::{ArrayView3, ArrayViewMut3};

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

    /// `reconstruct_until` without interruption.
    fn reconstruct(&self, sx: Frames, sy: Frames, out: FramesMut) -> Result<()> {
        self.reconstruct_until(sx, sy, out, NEVER)
    }
}
