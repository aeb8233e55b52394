//! Least-squares ("vector matrix multiply") reconstruction: the minimum-norm solution of
//! A phase = D slopes, phase = pinv(A) D s.
//!
//! Both methods factorize the grounded normal equations once (`grounded.rs`):
//!
//! * `dense`: R = pinv(A) D from that factorization (`dense.rs`), then one matrix product
//!   per frame (stacks in chunks of frames, one product each).
//! * `sparse`: no R; each frame is one sparse forward/back substitution, O(nnz(L)), with
//!   the kernels of `supernodal.rs` (`frame_solve.rs`: one large frame's solve split over
//!   two threads, stacks in blocks of frames sharing each pass over the factor).
//!
//! Single precision (`Options::single`): the dense R is kept in float32; the sparse method
//! keeps a float32 copy L̃ of its factor for the per-frame solves, which accumulate in
//! float64. L̃L̃ᵀ = M + E with |E| ≲ 2u|L||L|ᵀ (u = 2⁻²⁴), so the relative error is at most
//! of order κ(M)·u; on grids it is far smaller than that bound (κ ~ N²): measured 8e-7 at
//! N = 64 and 4.6e-6 at N = 256 (largest error over the largest value, random slopes), below
//! any reconstruction error, so no iterative refinement (it would double the per-frame cost).
//! On the cache-resident factors measured here the solve is bound by its index-driven
//! gathers and scatters more than by the bytes of L, so the copy gains 1.0-1.3x, not 2x.

use crate::core::error::{Result, WfError, try_reserve};
pub use crate::core::names::Method;
use crate::core::par::{NEVER, Stop};
use crate::core::reconstructor::{DEFAULT_MEMORY_LIMIT, Frames, FramesMut, Reconstructor};
use crate::geometry::Geometry;
use crate::lstsq::dense::{self, DenseMatrix, DenseReconstruction, check_dense_memory, dense_build_bytes};
use crate::lstsq::frame_solve::FrameSolve;
use crate::lstsq::grounded::GroundedNormal;
pub use crate::lstsq::grounded::{Prior, Terms};

/// How to build a `LeastSquares`.
#[derive(Clone, Debug)]
pub struct Options {
    pub method: Method,
    /// Bytes the build may allocate (its matrix or factor); refused before allocating.
    pub memory_limit: u64,
    /// Keep what each frame reads in float32 (half the memory traffic per frame; results
    /// within float32 accuracy of float64): the dense method's R, or the sparse method's
    /// copy of the factor for the per-frame solves (the float64 factor stays for R and the
    /// noise propagation).
    pub single: bool,
    /// Weights and a prior (weighted, Tikhonov or biharmonic-prior least squares).
    pub terms: Terms,
}

impl Default for Options {
    fn default() -> Self {
        Options { method: Method::Auto, memory_limit: DEFAULT_MEMORY_LIMIT, single: false, terms: Terms::default() }
    }
}

pub struct LeastSquares {
    geometry: Geometry,
    method: Method,
    normal: GroundedNormal,
    /// Dense method: R and its product.
    dense: Option<DenseReconstruction>,
    /// Sparse method: the per-frame solve (None when no point is free: the phase is 0).
    frames: Option<FrameSolve>,
    /// Sparse method in float32: the factor's entries rounded, read by the per-frame
    /// solves instead of `normal.values`.
    values32: Option<Vec<f32>>,
    memory_limit: u64,
}

/// The method `auto` resolves to.
fn resolve(g: &Geometry, options: &Options) -> Result<Method> {
    Ok(match options.method {
        Method::Auto if dense_build_bytes(g) <= options.memory_limit.min(DEFAULT_MEMORY_LIMIT) / 4 => Method::Dense,
        Method::Auto => Method::Sparse,
        other => other,
    })
}

/// Each entry of `values` rounded to float32 (its memory was checked before factorizing).
pub(crate) fn single_factor(values: &[f64]) -> Result<Vec<f32>> {
    let mut single = Vec::new();
    try_reserve(&mut single, values.len(), "the float32 copy of the sparse factor")?;
    single.extend(values.iter().map(|&v| v as f32));
    Ok(single)
}

/// `body` with `$v` bound to the factor entries the per-frame solves read.
macro_rules! with_solve_values {
    ($self:expr, $v:ident => $body:expr) => {
        match &$self.values32 {
            Some($v) => $body,
            None => {
                let $v = &$self.normal.values;
                $body
            }
        }
    };
}

impl LeastSquares {
    pub fn new(g: &Geometry, method: Method, memory_limit: u64) -> Result<Self> {
        Self::build(g, &Options { method, memory_limit, ..Default::default() }, NEVER)
    }

    /// Factorizes (and for the dense method builds R), asking `stop` between batches.
    pub fn build(g: &Geometry, options: &Options, stop: Stop) -> Result<Self> {
        let method = resolve(g, options)?;
        if method == Method::Dense {
            check_dense_memory(
                g,
                options.memory_limit,
                "method='sparse' (same solution, no matrix) or wfrecon.Fourier",
            )?;
        }
        let (sparse, single) = (method == Method::Sparse, options.single);
        let normal =
            GroundedNormal::with_terms(g, sparse, options.memory_limit, &options.terms, sparse && single, stop)?;
        let (dense, frames) = match method {
            Method::Dense => {
                let r = dense::build(g, &normal, stop)?;
                let r = if options.single {
                    DenseMatrix::F32(r.into_iter().map(|v| v as f32).collect())
                } else {
                    DenseMatrix::F64(r)
                };
                (Some(DenseReconstruction::new(r)), None)
            }
            _ => (None, FrameSolve::new(g, &normal)?),
        };
        let values32 = if sparse && single { Some(single_factor(&normal.values)?) } else { None };
        let memory_limit = options.memory_limit;
        Ok(LeastSquares { geometry: g.clone(), method, normal, dense, frames, values32, memory_limit })
    }

    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }
    /// The method in use ("auto" resolved).
    pub fn method(&self) -> Method {
        self.method
    }
    /// True for the float32 paths (dense R or sparse factor).
    pub fn single_precision(&self) -> bool {
        self.values32.is_some() || matches!(self.dense.as_ref().map(|d| d.matrix()), Some(DenseMatrix::F32(_)))
    }
    /// Entries of the sparse Cholesky factor.
    pub fn factor_nnz(&self) -> usize {
        self.normal.values.len()
    }
    /// Entries (work) of the two threads and of the sequential ancestors when one
    /// frame's sparse solve is split over two threads.
    pub fn split_work(&self) -> Option<[usize; 3]> {
        self.frames.as_ref().and_then(|f| f.split_work())
    }

    /// R = pinv(A) D (n_phase x n_slopes, row-major). The sparse method computes it on
    /// request (one solve per phase point), within the memory limit.
    pub fn matrix(&self, stop: Stop) -> Result<Vec<f64>> {
        match &self.dense {
            Some(r) => Ok(r.matrix().to_f64()),
            None => {
                check_dense_memory(&self.geometry, self.memory_limit, "the sparse reconstruct() without the matrix")?;
                dense::build(&self.geometry, &self.normal, stop)
            }
        }
    }

    /// Noise propagation: trace(R Rᵀ) / n_phase, the mean phase variance per point for
    /// unit-variance white slope noise (rad² per (rad/m)² of slope noise: it scales as h²).
    /// The sparse method streams it (no R, any size; n_phase solves, seconds at N = 128).
    pub fn noise_propagation(&self, stop: Stop) -> Result<f64> {
        let sum_sq = match (&self.dense, &self.frames) {
            (Some(r), _) => r.matrix().sum_of_squares(),
            // The streamed sum has no term for the ridge's correction: the matrix's, then.
            (None, Some(_)) if self.normal.ridge.is_some() => self.matrix(stop)?.iter().map(|v| v * v).sum(),
            (None, Some(f)) => f.sum_of_squares(&self.geometry, &self.normal, stop)?,
            (None, None) => 0.0,
        };
        Ok(sum_sq / self.geometry.n_phase() as f64)
    }

    /// The error for frames whose sparse solution came out non-finite: the bad slopes
    /// named (the check the dense path makes up front), or, if every slope is finite, an
    /// overflow (answered by a scaled reconstruction, `reconstructor::scaled`).
    fn non_finite_error(&self, sx: &Frames, sy: &Frames, frames: std::ops::Range<usize>) -> WfError {
        let mut s = vec![0.0; self.geometry.n_slopes()];
        for f in frames {
            if let Err(e) = self.geometry.gather_slopes(sx, sy, f, &mut s) {
                return e;
            }
        }
        WfError::Overflow("least squares: slopes this large".into())
    }
}

impl Reconstructor for LeastSquares {
    fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// Dense: chunks of frames, one product each. Sparse: one frame on the calling thread
    /// (its solve split in two when large); a stack in runs per thread and blocks.
    fn reconstruct_until(&self, sx: Frames, sy: Frames, mut out: FramesMut, stop: Stop) -> Result<()> {
        let g = &self.geometry;
        let frames = g.check_frames(&sx, &sy, &out)?;
        match (&self.dense, &self.frames) {
            _ if frames == 0 => Ok(()),
            (Some(r), _) => r.reconstruct(g, &sx, &sy, &mut out, stop),
            (None, None) => {
                // Nothing free to solve for (every point grounded): the phase is 0.
                g.check_slopes(&sx, &sy)?;
                let zeros = vec![0.0; g.n_phase()];
                (0..frames).for_each(|f| g.scatter_phase(&zeros, &mut out, f));
                Ok(())
            }
            (None, Some(fs)) => {
                let non_finite = |frames| self.non_finite_error(&sx, &sy, frames);
                with_solve_values!(self, v => fs.reconstruct(g, v, &sx, &sy, out, stop, &non_finite))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::names::Kind;
    use crate::core::testing::lcg;
    use ndarray::Array3;

    #[test]
    fn fried_and_hudgin_recover_a_phase_in_the_range_of_a() {
        for kind in [Kind::Fried, Kind::Hudgin] {
            let n = 9;
            let g = Geometry::new(kind, n, None, 0.7).unwrap();
            let (a, _) = g.operators().unwrap();
            let mut truth = lcg(3, n * n);
            let mut slopes = vec![0.0; a.nrows];
            a.matvec(&truth, &mut slopes);
            g.null_space_labels().unwrap().remove(&mut truth, &mut Vec::new());
            let ((xr, xc), (yr, yc)) = g.slope_shapes();
            let sx = Array3::from_shape_vec((1, xr, xc), slopes[..xr * xc].to_vec()).unwrap();
            let sy = Array3::from_shape_vec((1, yr, yc), slopes[xr * xc..].to_vec()).unwrap();
            for method in [Method::Dense, Method::Sparse] {
                let lsq = LeastSquares::new(&g, method, DEFAULT_MEMORY_LIMIT).unwrap();
                let mut out = Array3::zeros((1, n, n));
                lsq.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap();
                let err = out.iter().zip(&truth).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
                let norm = truth.iter().map(|v| v * v).sum::<f64>().sqrt();
                assert!(err / norm < 1e-10, "{kind:?} {method:?}: relative error {}", err / norm);
            }
        }
    }

    #[test]
    fn memory_limit_refuses_before_building() {
        let g = Geometry::new(Kind::Hudgin, 40, None, 1.0).unwrap();
        let err = LeastSquares::new(&g, Method::Dense, 1000).err().unwrap();
        assert!(matches!(err, WfError::MemoryLimit { needed, .. } if needed == dense_build_bytes(&g)));
    }

    #[test]
    fn sparse_memory_is_checked_before_assembly_and_again_with_the_factor() {
        let g = Geometry::new(Kind::Fried, 64, None, 1.0).unwrap();
        let bound = crate::lstsq::grounded::sparse_build_bytes(&g);
        let err = LeastSquares::new(&g, Method::Sparse, bound - 1).err().unwrap();
        assert!(matches!(&err, WfError::MemoryLimit { what, .. } if what.contains("(at least)")), "{err}");
        // The bound lets it through; the exact factor (larger than its lower bound) does not.
        let err = LeastSquares::new(&g, Method::Sparse, bound).err().unwrap();
        assert!(matches!(&err, WfError::MemoryLimit { what, .. } if what.contains("factor (")), "{err}");
        let lsq = LeastSquares::new(&g, Method::Sparse, DEFAULT_MEMORY_LIMIT).unwrap();
        assert!(8 * lsq.factor_nnz() as u64 + 750 * g.n_phase() as u64 > bound);
    }

    #[test]
    fn extreme_pitches_are_scaled_out_of_the_factorization() {
        // pinv(A) = h pinv(A₁): the result at pitch h is h times the unit-pitch one.
        for kind in [Kind::Fried, Kind::Hudgin, Kind::Southwell] {
            let (sx, sy, unit) = {
                let g = Geometry::new(kind, 7, None, 1.0).unwrap();
                let (sx, sy) = crate::core::testing::frames(&g, &lcg(5, g.n_slopes()));
                let out = crate::core::testing::least_squares(&g, &sx, &sy);
                (sx, sy, out)
            };
            for h in [1e-300, 1e200] {
                let g = Geometry::new(kind, 7, None, h).unwrap();
                for method in [Method::Dense, Method::Sparse] {
                    let lsq = LeastSquares::new(&g, method, DEFAULT_MEMORY_LIMIT).unwrap();
                    let mut out = Array3::zeros((1, 7, 7));
                    lsq.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap();
                    for (a, b) in out.iter().zip(&unit) {
                        assert!((a - h * b).abs() <= 1e-12 * (h * b).abs().max(h), "{kind:?} {method:?} h={h}");
                    }
                }
            }
        }
    }

    /// The sparse per-frame solve at a size where it splits over two threads (full grid,
    /// an annulus, two separate squares: a forest), run in a two-thread pool whatever
    /// the machine: the result satisfies the normal equations Aᵀ(A φ − D s) = 0 and has no
    /// null-space component, and a stack (blocks of frames over threads) gives the same.
    #[test]
    fn split_sparse_solve_satisfies_the_normal_equations() {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        pool.install(check_split_solves);
    }

    fn check_split_solves() {
        let n = 80;
        let (r0, r1) = (6.0, 40.0);
        let annulus: Vec<bool> = (0..n * n)
            .map(|k| {
                let (r, c) = ((k / n) as f64 - 39.5, (k % n) as f64 - 39.5);
                (r0..=r1).contains(&(r * r + c * c).sqrt())
            })
            .collect();
        let two_squares: Vec<bool> = (0..n * n).map(|k| (k % n) < 38 || (k % n) > 41).collect();
        for kind in [Kind::Fried, Kind::Hudgin, Kind::Southwell] {
            for mask in [None, Some(&annulus[..]), Some(&two_squares[..])] {
                let g = Geometry::new(kind, n, mask, 1.0).unwrap();
                let lsq = LeastSquares::new(&g, Method::Sparse, DEFAULT_MEMORY_LIMIT).unwrap();
                assert!(g.n_phase() >= 1 << 12, "too small to split: {}", g.n_phase());
                let work = lsq.split_work().expect("a split solve");
                assert!(work[0].min(work[1]) * 4 > work.iter().sum::<usize>(), "{kind:?}: unbalanced split {work:?}");
                let ((xr, xc), (yr, yc)) = g.slope_shapes();
                // Two threads, 13 + 12 frames: blocks of 8 and 4, and one frame alone.
                let frames = 25;
                let sx = Array3::from_shape_vec((frames, xr, xc), lcg(1, frames * xr * xc)).unwrap();
                let sy = Array3::from_shape_vec((frames, yr, yc), lcg(2, frames * yr * yc)).unwrap();
                let mut stack = Array3::zeros((frames, n, n));
                lsq.reconstruct(sx.view(), sy.view(), stack.view_mut()).unwrap();
                let (a, d) = g.operators().unwrap();
                let mut s = vec![0.0; g.n_slopes()];
                let mut phase = vec![0.0; g.n_phase()];
                for f in 0..frames {
                    let mut one = Array3::zeros((1, n, n));
                    let (sx1, sy1) = (sx.slice(ndarray::s![f..f + 1, .., ..]), sy.slice(ndarray::s![f..f + 1, .., ..]));
                    lsq.reconstruct(sx1, sy1, one.view_mut()).unwrap();
                    let diff = one
                        .iter()
                        .zip(stack.slice(ndarray::s![f, .., ..]))
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0, f64::max);
                    let scale = one.iter().map(|v| v.abs()).fold(0.0, f64::max);
                    assert!(
                        diff < 1e-12 * scale,
                        "{kind:?}: frame {f} alone differs from the stack by {diff} (max {scale})"
                    );
                    g.gather_slopes(&sx1, &sy1, 0, &mut s).unwrap();
                    for (v, &p) in phase.iter_mut().zip(g.phase_points()) {
                        *v = one[[0, p as usize / n, p as usize % n]];
                    }
                    let (mut ds, mut ap) = (vec![0.0; a.nrows], vec![0.0; a.nrows]);
                    d.matvec(&s, &mut ds);
                    a.matvec(&phase, &mut ap);
                    let (mut grad, mut rhs) = (vec![0.0; g.n_phase()], vec![0.0; g.n_phase()]);
                    let resid: Vec<f64> = ap.iter().zip(&ds).map(|(x, y)| x - y).collect();
                    a.rmatvec(&resid, &mut grad);
                    a.rmatvec(&ds, &mut rhs);
                    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
                    assert!(
                        norm(&grad) < 1e-10 * norm(&rhs),
                        "{kind:?}: |Aᵀ(Aφ − Ds)| / |AᵀDs| = {}",
                        norm(&grad) / norm(&rhs)
                    );
                    let mut means = Vec::new();
                    g.null_space_labels().unwrap().means(|i| phase[i], &mut means);
                    assert!(means.iter().all(|m| m.abs() < 1e-12), "{kind:?}: null-space means {means:?}");
                }
            }
        }
    }
}
