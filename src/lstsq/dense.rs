//! The dense least-squares reconstructor R = pinv(A) D: built from the grounded sparse
//! factorization (never a dense factorization), then one matrix product per frame.

use crate::core::error::{Result, WfError, try_filled};
use crate::core::par::{self, Stop};
use crate::core::pool::Pool;
use crate::core::reconstructor::{Frames, FramesMut};
use crate::geometry::Geometry;
use crate::lstsq::grounded::{GroundedNormal, over_limit};
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};

/// Right-hand sides solved together while building a dense R (faer's blocked solve).
pub const BUILD_BATCH: usize = 128;

/// Dense per-frame product R @ s: two threads once n_phase * n_slopes * frames exceeds
/// this (memory-bound; below it the second thread's wake-up costs more than it saves).
pub const DENSE_PARALLEL_MIN: usize = 1 << 20;

/// The same for the float32 R (half the bytes per entry).
pub const DENSE32_PARALLEL_MIN: usize = 1 << 18;

/// The dense method multiplies a stack in chunks of this many frames: one matrix product
/// each (plenty for the product's blocking), bounded scratch, a Ctrl-C check between.
pub const DENSE_CHUNK_FRAMES: usize = 64;

/// Bytes of the dense reconstructor R (n_phase x n_slopes float64) plus the build's
/// per-thread batches; the sparse factorization is small beside it.
pub fn dense_build_bytes(g: &Geometry) -> u64 {
    let n = g.n_phase() as u64;
    let m = g.n_slopes() as u64;
    let threads = rayon::current_num_threads() as u64;
    8 * (n * m + threads * 2 * n * BUILD_BATCH as u64)
}

/// `MemoryLimit` unless a dense R fits in `limit`; `alternative` is what to suggest.
pub fn check_dense_memory(g: &Geometry, limit: u64, alternative: &str) -> Result<()> {
    let needed = dense_build_bytes(g);
    if needed > limit {
        let what = format!(
            "a dense {} reconstructor with {} phase points and {} slopes",
            g.kind().name(),
            g.n_phase(),
            g.n_slopes()
        );
        return Err(over_limit(what, needed, limit, alternative));
    }
    Ok(())
}

/// R = pinv(A) D at the geometry's pitch, row-major, built row by row. With
/// Y = E M_g⁻¹ B_g (E embeds the free points, grounded rows zero) and M_g symmetric, the
/// row of a free point at system position q is (M_g⁻¹ e_q)ᵀ B_g: one solve per phase point
/// (n of them, fewer than the m slopes) and a sparse product. Rows are independent, so
/// batches run in parallel. Then R = P Y with P the null-space projector: each group's
/// mean row is subtracted. `normal` is at unit pitch, so every entry is scaled by h.
pub fn build(g: &Geometry, normal: &GroundedNormal, stop: Stop) -> Result<Vec<f64>> {
    let (n, m) = (g.n_phase(), g.n_slopes());
    let nf = normal.n_free;
    let h = g.pitch();
    let position = normal.positions();
    // B_g = A_gᵀ W D column by column, as (system position, value) pairs.
    let b_cols: Vec<Vec<(u32, f64)>> = normal
        .aw
        .transpose_times(&normal.d)
        .into_iter()
        .map(|col| {
            col.into_iter().filter(|&(i, _)| position[i] != usize::MAX).map(|(i, v)| (position[i] as u32, v)).collect()
        })
        .collect();
    let mut r = try_filled(n * m, 0.0, "the dense reconstructor R")?;
    let scratch: Pool<(Vec<f64>, MemBuffer)> = Pool::default();
    let batches = r.chunks_mut(m * BUILD_BATCH).enumerate();
    let threads = rayon::current_num_threads().min(n.div_ceil(BUILD_BATCH));
    par::for_each(batches, threads, stop, |(block, rows)| {
        let make = || (vec![0.0; nf * BUILD_BATCH], MemBuffer::new(normal.solve_scratch(BUILD_BATCH)));
        scratch.with(make, |(x, mem)| {
            let first = block * BUILD_BATCH;
            let free: Vec<(usize, usize)> = (first..first + rows.len() / m)
                .filter(|&p| position[p] != usize::MAX)
                .map(|p| (p - first, position[p]))
                .collect();
            let k = free.len();
            let x = &mut x[..nf * k];
            x.fill(0.0);
            for (col, &(_, q)) in free.iter().enumerate() {
                x[col * nf + q] = 1.0;
            }
            normal.solve_in_place(x, k, MemStack::new(mem));
            for (xcol, &(local, _)) in x.chunks_exact(nf).zip(&free) {
                for (dst, bcol) in rows[local * m..(local + 1) * m].iter_mut().zip(&b_cols) {
                    *dst = h * bcol.iter().map(|&(q, v)| v * xcol[q as usize]).sum::<f64>();
                }
            }
        });
        Ok(())
    })?;
    // A ridge's exact correction (see `RidgeCorrection`): R += (P Z) K⁻¹ Uᵀ R, Uᵀ R the
    // groups' row sums; the projection below leaves P Z as it is.
    if let Some(ridge) = &normal.ridge {
        let k = ridge.groups.len();
        let mut sums = vec![0.0; k * m];
        for (col, &j) in ridge.groups.iter().enumerate() {
            for &p in &normal.groups[j] {
                for (acc, v) in sums[col * m..(col + 1) * m].iter_mut().zip(&r[p * m..(p + 1) * m]) {
                    *acc += v;
                }
            }
        }
        let mut t = vec![0.0; k * m];
        for row in 0..k {
            for col in 0..k {
                let c = ridge.k_inverse[row * k + col];
                for (acc, v) in t[row * m..(row + 1) * m].iter_mut().zip(&sums[col * m..(col + 1) * m]) {
                    *acc += c * v;
                }
            }
        }
        for p in 0..n {
            for col in 0..k {
                let z = ridge.z[p * k + col];
                if z != 0.0 {
                    for (v, tv) in r[p * m..(p + 1) * m].iter_mut().zip(&t[col * m..(col + 1) * m]) {
                        *v += z * tv;
                    }
                }
            }
        }
    }
    // Projection: subtract each group's mean row (groups of one are grounded rows, zero).
    for group in normal.groups.iter().filter(|grp| grp.len() > 1) {
        let w = 1.0 / group.len() as f64;
        let mut mean = vec![0.0; m];
        for &p in group {
            for (acc, v) in mean.iter_mut().zip(&r[p * m..(p + 1) * m]) {
                *acc += v;
            }
        }
        mean.iter_mut().for_each(|v| *v *= w);
        for &p in group {
            for (v, mu) in r[p * m..(p + 1) * m].iter_mut().zip(&mean) {
                *v -= mu;
            }
        }
    }
    Ok(r)
}

/// R, n_phase x n_slopes, row-major (a row-major matrix-vector product is a run of
/// contiguous dot products: 1.4x faster than column-major at small N), in float64 or, for
/// half the memory traffic per frame, float32.
pub enum DenseMatrix {
    F64(Vec<f64>),
    F32(Vec<f32>),
}

/// Scratch of one product call (pooled: no allocation once warm).
#[derive(Default)]
pub struct ProductScratch {
    s32: Vec<f32>,
    p32: Vec<f32>,
}

impl DenseMatrix {
    pub fn to_f64(&self) -> Vec<f64> {
        match self {
            DenseMatrix::F64(r) => r.clone(),
            DenseMatrix::F32(r) => r.iter().map(|&v| v as f64).collect(),
        }
    }

    pub fn sum_of_squares(&self) -> f64 {
        match self {
            DenseMatrix::F64(r) => r.iter().map(|v| v * v).sum(),
            DenseMatrix::F32(r) => r.iter().map(|&v| (v as f64) * (v as f64)).sum(),
        }
    }

    /// p (n x k, column-major) = R s for s (m x k, column-major). Memory-bound: two
    /// threads once R (times the frames) is a few MB.
    pub fn apply(&self, n: usize, m: usize, s: &[f64], p: &mut [f64], k: usize, ws: &mut ProductScratch) {
        match self {
            DenseMatrix::F64(r) => {
                let par = if n * m * k > DENSE_PARALLEL_MIN { Par::rayon(0) } else { Par::Seq };
                matmul(
                    MatMut::from_column_major_slice_mut(p, n, k),
                    Accum::Replace,
                    MatRef::from_column_major_slice(r, m, n).transpose(),
                    MatRef::from_column_major_slice(s, m, k),
                    1.0,
                    par,
                );
            }
            DenseMatrix::F32(r) => {
                ws.s32.clear();
                ws.s32.extend(s.iter().map(|&v| v as f32));
                ws.p32.resize(n * k, 0.0);
                let par = if n * m * k >= DENSE32_PARALLEL_MIN { Par::rayon(0) } else { Par::Seq };
                matmul(
                    MatMut::from_column_major_slice_mut(&mut ws.p32[..], n, k),
                    Accum::Replace,
                    MatRef::from_column_major_slice(r, m, n).transpose(),
                    MatRef::from_column_major_slice(&ws.s32[..], m, k),
                    1.0f32,
                    par,
                );
                for (dst, &v) in p.iter_mut().zip(ws.p32.iter()) {
                    *dst = v as f64;
                }
            }
        }
    }
}

/// A chunk of frames' stacked slopes and phases, and the float32 product's buffers.
#[derive(Default)]
struct DenseScratch {
    slopes: Vec<f64>,
    phase: Vec<f64>,
    product: ProductScratch,
}

/// Reconstruction by a dense matrix: chunks of frames gathered (valid slopes, checked
/// finite), multiplied at once, scattered (NaN outside the mask).
pub struct DenseReconstruction {
    matrix: DenseMatrix,
    /// One per thread calling at once.
    scratch: Pool<DenseScratch>,
}

impl DenseReconstruction {
    pub fn new(matrix: DenseMatrix) -> Self {
        DenseReconstruction { matrix, scratch: Pool::default() }
    }

    pub fn matrix(&self) -> &DenseMatrix {
        &self.matrix
    }

    /// A matrix given by its rows (n_phase rows of n_slopes, row-major), checked against
    /// the geometry and for finite entries; `single` keeps it in float32.
    pub fn from_rows(g: &Geometry, rows: &[f64], single: bool) -> Result<Self> {
        let (n, m) = (g.n_phase(), g.n_slopes());
        if rows.len() != n * m {
            return Err(WfError::shape(
                "matrix",
                format!("({n}, {m}) (the geometry's n_phase, n_slopes)"),
                format!("{} entries", rows.len()),
            ));
        }
        let bad = rows.iter().filter(|v| !v.is_finite()).count();
        if bad > 0 {
            return Err(WfError::NonFinite { what: "matrix".into(), count: bad });
        }
        let matrix = if single {
            DenseMatrix::F32(crate::core::error::try_collect(
                rows.iter().map(|&v| v as f32),
                "the reconstructor matrix",
            )?)
        } else {
            DenseMatrix::F64(crate::core::error::try_collect(rows.iter().copied(), "the reconstructor matrix")?)
        };
        Ok(DenseReconstruction::new(matrix))
    }

    pub fn reconstruct(&self, g: &Geometry, sx: &Frames, sy: &Frames, out: &mut FramesMut, stop: Stop) -> Result<()> {
        let (n, m) = (g.n_phase(), g.n_slopes());
        let frames = sx.shape()[0];
        self.scratch.with(DenseScratch::default, |ws| {
            for first in (0..frames).step_by(DENSE_CHUNK_FRAMES) {
                par::check(stop)?;
                let k = DENSE_CHUNK_FRAMES.min(frames - first);
                ws.slopes.resize(m * k, 0.0);
                ws.phase.resize(n * k, 0.0);
                for (f, col) in (first..).zip(ws.slopes.chunks_exact_mut(m)) {
                    g.gather_slopes(sx, sy, f, col)?;
                }
                self.matrix.apply(n, m, &ws.slopes[..m * k], &mut ws.phase[..n * k], k, &mut ws.product);
                // The slopes were checked finite: a non-finite phase is an overflow of the
                // product (huge slopes or matrix), answered by `reconstructor::scaled`.
                if ws.phase[..n * k].iter().fold(false, |bad, v| bad | !v.is_finite()) {
                    return Err(WfError::Overflow("the matrix times these slopes".into()));
                }
                for (f, col) in (first..).zip(ws.phase.chunks_exact(n)) {
                    g.scatter_phase(col, out, f);
                }
            }
            Ok(())
        })
    }
}
