//! A reconstructor given by its matrix: phase = R @ s on the stacked valid slopes, R made
//! elsewhere (the minimum-variance reconstructors build theirs from covariances in Python;
//! a user may bring a calibrated one). NaN outside the mask, stacks, Ctrl-C, as every
//! reconstructor.

use crate::core::error::Result;
use crate::core::par::Stop;
use crate::core::reconstructor::{Frames, FramesMut, Reconstructor};
use crate::geometry::Geometry;
use crate::lstsq::dense::DenseReconstruction;

pub struct Linear {
    geometry: Geometry,
    dense: DenseReconstruction,
}

impl Linear {
    /// `rows`: R row by row (n_phase rows of n_slopes); `single` keeps it in float32.
    pub fn new(g: &Geometry, rows: &[f64], single: bool) -> Result<Self> {
        Ok(Linear { geometry: g.clone(), dense: DenseReconstruction::from_rows(g, rows, single)? })
    }

    pub fn dense(&self) -> &DenseReconstruction {
        &self.dense
    }
}

impl Reconstructor for Linear {
    fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    fn reconstruct_until(&self, sx: Frames, sy: Frames, mut out: FramesMut, stop: Stop) -> Result<()> {
        let g = &self.geometry;
        g.check_frames(&sx, &sy, &out)?;
        self.dense.reconstruct(g, &sx, &sy, &mut out, stop)
    }
}
