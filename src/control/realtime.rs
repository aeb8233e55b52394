//! The real-time pipeline: one camera frame to the mirror's commands in one call, every buffer
//! made once.
//!
//! Per frame: the centre of gravity of every lenslet box (`sensor::centroid`, both cores for a
//! large frame), the valid lenslets' slopes (centroid minus the reference, times the pixel
//! scale), the reconstructor (any: a phase, or commands for an interaction-matrix one), the
//! mirror's fit at its actuators, and the integrator c <- leak c + gain delta, clipped to
//! +-`clip`. Nothing is allocated after the first frame; the commands change only when the whole
//! frame has gone through (a frame with a NaN pixel under a valid lenslet, or whose correction is
//! not finite, is an error and leaves them as they were). Each call's time is kept.
//!
//! The mirror's fit at the actuators. The actuators sit at the valid phase points, and the surface
//! there is A c, A_ij = f(a_i - a_j) the influence between two actuators (symmetric, and positive
//! definite for a coupling below about 0.5: diagonally dominant). The commands that give the
//! reconstructed phase at the actuators solve A c = phi: A is factorized once (faer's sparse
//! Cholesky, AMD order, the factor in float32), each frame is two triangular solves. It is
//! `DeformableMirror.fit(phase)` without a sensor (to 1e-6), exact at the actuators, where
//! `fit(phase, sensor)` is the least-squares fit over the whole pupil (a lattice of q x q samples
//! per pitch: too slow for a frame).

use crate::core::error::{Result, WfError, try_filled};
use crate::core::par::NEVER;
use crate::core::reconstructor::Reconstructor;
use crate::sensor::centroid::{BoxLayout, Centroider, Pixel, centroids};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Conj, MatMut, Par, Side};
use ndarray::{Array3, ArrayViewMut3};
use std::sync::Arc;
use std::time::Instant;

/// Frame times kept when none is said: ten minutes at 1 kHz (4.8 MB).
pub const DEFAULT_LATENCY_RECORD: usize = 600_000;

/// The mirror's influence between its actuators, factorized (module notes).
pub struct MirrorFit {
    n: usize,
    symbolic: SymbolicCholesky<usize>,
    /// The factor in float32: the solve reads it twice a frame and is bound by memory (float64
    /// took 360 us at 80 x 80, two thirds of the frame); the commands it gives are within 1e-6
    /// of the float64 solve's, far below any mirror's resolution.
    values: Vec<f32>,
    rhs: Vec<f32>,
    stack: MemBuffer,
}

impl MirrorFit {
    /// From the influence matrix between the `n` actuators as (row, col, value) triplets
    /// (both triangles or one; the lower one is read).
    pub fn new(n: usize, triplets: &[(usize, usize, f64)]) -> Result<MirrorFit> {
        let lower: Vec<Triplet<usize, usize, f32>> =
            triplets.iter().filter(|(r, c, _)| r >= c).map(|&(r, c, v)| Triplet::new(r, c, v as f32)).collect();
        if lower.iter().any(|t| t.row >= n || t.col >= n || !t.val.is_finite()) {
            return Err(WfError::invalid("influence", format!("finite entries between {n} actuators"), "others"));
        }
        let numerical = |what: &str, e: &dyn std::fmt::Debug| WfError::Numerical(format!("{what}: {e:?}"));
        let matrix = SparseColMat::<usize, f32>::try_new_from_triplets(n, n, &lower)
            .map_err(|e| numerical("the mirror's influence matrix", &e))?;
        let symbolic = factorize_symbolic_cholesky(
            matrix.symbolic(),
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| numerical("ordering the mirror's influence matrix", &e))?;
        let mut values = try_filled(symbolic.len_val(), 0.0f32, "the mirror fit's factor")?;
        let scratch = symbolic.factorize_numeric_llt_scratch::<f32>(Par::Seq, Default::default());
        let mut mem = MemBuffer::new(scratch);
        symbolic
            .factorize_numeric_llt(
                &mut values,
                matrix.as_ref(),
                Side::Lower,
                Default::default(),
                Par::Seq,
                MemStack::new(&mut mem),
                Default::default(),
            )
            .map_err(|_| {
                WfError::invalid(
                    "influence",
                    "a positive definite influence between the actuators (a coupling below about 0.5)",
                    "one that is not",
                )
            })?;
        let stack = MemBuffer::new(symbolic.solve_in_place_scratch::<f32>(1, Par::Seq));
        Ok(MirrorFit { n, symbolic, values, rhs: try_filled(n, 0.0f32, "the mirror fit's buffer")?, stack })
    }

    /// phi (the phase at the actuators) -> the commands that make it there, in place.
    pub fn solve(&mut self, phi: &mut [f64]) {
        for (r, &p) in self.rhs.iter_mut().zip(phi.iter()) {
            *r = p as f32;
        }
        LltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(&mut self.rhs, self.n, 1),
            Par::Seq,
            MemStack::new(&mut self.stack),
        );
        for (p, &r) in phi.iter_mut().zip(&self.rhs) {
            *p = r as f64;
        }
    }
}

/// What the pipeline's integrator does with each correction.
#[derive(Clone, Copy, Debug)]
pub struct Controller {
    pub gain: f64,
    pub leak: f64,
    /// Largest |command| (radians), inf for none.
    pub clip: f64,
}

/// The slopes of the valid lenslets: each one's box in the frame and its sx, sy entry.
pub struct Lenslets {
    /// Flat index of the box in the frame's (Ny, Nx) grid, per valid lenslet.
    pub boxes: Vec<u32>,
    /// Flat index in the geometry's sx (and sy) array, per valid lenslet.
    pub slopes: Vec<u32>,
    /// Reference centroids (x, y) per valid lenslet, pixels from the box centre.
    pub reference: Vec<[f64; 2]>,
    /// rad/m of slope per pixel of centroid.
    pub scale: f64,
}

/// The pipeline (module notes).
pub struct RealTime {
    layout: BoxLayout,
    centroider: Centroider,
    rec: Arc<dyn Reconstructor + Send + Sync>,
    /// The reconstructor gives commands (an interaction matrix's), not a phase to fit.
    commands_out: bool,
    lenslets: Lenslets,
    fit: Option<MirrorFit>,
    /// Flat index of each actuator (valid phase point) in the N x N grid.
    actuators: Vec<u32>,
    controller: Controller,
    cx: Vec<f64>,
    cy: Vec<f64>,
    sx: Array3<f64>,
    sy: Array3<f64>,
    phase: Array3<f64>,
    delta: Vec<f64>,
    commands: Vec<f64>,
    next: Vec<f64>,
    /// The last `record` frame times (a ring: `head` is the next to write).
    latency: Vec<f64>,
    head: usize,
    record: usize,
}

impl RealTime {
    /// The pipeline of frames of `height` x `width` pixels in `p` x `p` boxes.
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        height: usize,
        width: usize,
        p: usize,
        centroider: Centroider,
        rec: Arc<dyn Reconstructor + Send + Sync>,
        commands_out: bool,
        lenslets: Lenslets,
        fit: Option<MirrorFit>,
        controller: Controller,
        record: usize,
    ) -> Result<RealTime> {
        let layout = BoxLayout::new(1, height, width, p)?;
        let (ny, nx) = layout.lenslets();
        let g = rec.geometry();
        let n = g.n();
        let ((rx, cx_), (ry, cy_)) = g.slope_shapes();
        if (rx, cx_) != (ry, cy_) || lenslets.boxes.len() != lenslets.slopes.len() {
            return Err(WfError::invalid("geometry", "one x and one y slope per lenslet (Fried, Southwell)", "Hudgin"));
        }
        let bad_box = lenslets.boxes.iter().any(|&b| b as usize >= ny * nx);
        let bad_slope = lenslets.slopes.iter().any(|&s| s as usize >= rx * cx_);
        if bad_box || bad_slope || lenslets.reference.len() != lenslets.boxes.len() {
            return Err(WfError::invalid("lenslets", "boxes in the frame and slopes in the geometry", "others"));
        }
        let actuators: Vec<u32> = g.phase_points().to_vec();
        if let Some(f) = &fit
            && f.n != actuators.len()
        {
            return Err(WfError::invalid("fit", format!("{} actuators", actuators.len()), f.n.to_string()));
        }
        let c = controller;
        if !(c.gain.is_finite() && c.gain >= 0.0 && c.leak > 0.0 && c.leak <= 1.0 && c.clip > 0.0) {
            return Err(WfError::invalid("controller", "gain >= 0, leak in (0, 1], clip > 0", format!("{c:?}")));
        }
        let what = "the pipeline's buffers";
        let m = actuators.len();
        Ok(RealTime {
            layout,
            centroider,
            rec,
            commands_out,
            fit,
            controller,
            cx: try_filled(ny * nx, 0.0, what)?,
            cy: try_filled(ny * nx, 0.0, what)?,
            sx: Array3::from_shape_vec((1, rx, cx_), try_filled(rx * cx_, 0.0, what)?).expect("shape"),
            sy: Array3::from_shape_vec((1, ry, cy_), try_filled(ry * cy_, 0.0, what)?).expect("shape"),
            phase: Array3::from_shape_vec((1, n, n), try_filled(n * n, 0.0, what)?).expect("shape"),
            delta: try_filled(m, 0.0, what)?,
            commands: try_filled(m, 0.0, what)?,
            next: try_filled(m, 0.0, what)?,
            latency: {
                let mut v = Vec::new();
                crate::core::error::try_reserve(&mut v, record.max(1), "the latency record")?;
                v
            },
            head: 0,
            record: record.max(1),
            lenslets,
            actuators,
        })
    }

    /// Phase points per side, N.
    pub fn n(&self) -> usize {
        self.rec.geometry().n()
    }

    /// The commands at the actuators (valid phase points, C order), radians.
    pub fn commands(&self) -> &[f64] {
        &self.commands
    }

    /// Seconds per call, oldest first (the last `record` calls).
    pub fn latency(&self) -> Vec<f64> {
        let (old, new) = self.latency.split_at(self.head.min(self.latency.len()));
        if self.latency.len() < self.record { self.latency.clone() } else { new.iter().chain(old).copied().collect() }
    }

    /// Clears the commands (a flat mirror) and the latency record.
    pub fn reset(&mut self) {
        self.commands.fill(0.0);
        self.latency.clear();
        self.head = 0;
    }

    /// One frame (row-major, `height` x `width`) to the commands, written into `out` (N x N, NaN
    /// off the actuators). The commands are unchanged when it fails.
    pub fn step<T: Pixel>(&mut self, frame: &[T], out: &mut [f64]) -> Result<()> {
        let started = Instant::now();
        let n = self.n();
        assert_eq!(frame.len(), self.layout.height * self.layout.width, "frame");
        assert_eq!(out.len(), n * n, "out");
        centroids(frame, self.layout, &self.centroider, &mut self.cx, &mut self.cy, NEVER)?;
        let l = &self.lenslets;
        let (sx, sy) = (self.sx.as_slice_mut().expect("contiguous"), self.sy.as_slice_mut().expect("contiguous"));
        let mut bad = 0usize;
        for ((&b, &s), r) in l.boxes.iter().zip(&l.slopes).zip(&l.reference) {
            let (x, y) = ((self.cx[b as usize] - r[0]) * l.scale, (self.cy[b as usize] - r[1]) * l.scale);
            bad += usize::from(!(x.is_finite() && y.is_finite()));
            sx[s as usize] = x;
            sy[s as usize] = y;
        }
        if bad > 0 {
            return Err(WfError::NonFinite {
                what: "the frame's centroids (a NaN pixel, or a dark lenslet)".into(),
                count: bad,
            });
        }
        let phase: ArrayViewMut3<f64> = self.phase.view_mut();
        self.rec.reconstruct_until(self.sx.view(), self.sy.view(), phase, NEVER)?;
        let p = self.phase.as_slice().expect("contiguous");
        for (d, &a) in self.delta.iter_mut().zip(&self.actuators) {
            *d = p[a as usize];
        }
        if !self.commands_out
            && let Some(fit) = &mut self.fit
        {
            fit.solve(&mut self.delta);
        }
        let Controller { gain, leak, clip } = self.controller;
        let mut finite = true;
        for ((next, &c), &d) in self.next.iter_mut().zip(&self.commands).zip(&self.delta) {
            let v = (leak * c + gain * d).clamp(-clip, clip);
            finite &= v.is_finite();
            *next = v;
        }
        if !finite {
            return Err(WfError::NonFinite { what: "the correction (the reconstructor's output)".into(), count: 1 });
        }
        std::mem::swap(&mut self.commands, &mut self.next);
        out.fill(f64::NAN);
        for (&a, &c) in self.actuators.iter().zip(&self.commands) {
            out[a as usize] = c;
        }
        let seconds = started.elapsed().as_secs_f64();
        if self.latency.len() < self.record {
            self.latency.push(seconds); // within the capacity reserved at construction
        } else {
            self.latency[self.head] = seconds;
        }
        self.head = (self.head + 1) % self.record;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fit_solves_the_influence_at_the_actuators() {
        // A 1-D mirror of 12 actuators, coupling 0.35 to each neighbour and 0.015 two away.
        let n: usize = 12;
        let f = |d: usize| [1.0, 0.35, 0.015][d];
        let mut triplets = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let d = i.abs_diff(j);
                if d < 3 {
                    triplets.push((i, j, f(d)));
                }
            }
        }
        let mut fit = MirrorFit::new(n, &triplets).unwrap();
        let c: Vec<f64> = (0..n).map(|k| (k as f64 * 0.7).sin()).collect();
        let mut phi: Vec<f64> =
            (0..n).map(|i| (0..n).filter(|j| i.abs_diff(*j) < 3).map(|j| f(i.abs_diff(j)) * c[j]).sum()).collect();
        fit.solve(&mut phi);
        for (a, b) in phi.iter().zip(&c) {
            assert!((a - b).abs() < 1e-6, "{a} {b}");
        }
        let bad = [(0, 0, 1.0), (1, 0, 2.0), (1, 1, 1.0)]; // not positive definite
        assert!(MirrorFit::new(2, &bad).is_err());
    }
}
