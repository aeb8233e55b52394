//! Least-squares ("vector matrix multiply") reconstruction: the minimum-norm solution of
//! A phase = D slopes, phase = pinv(A) D s.
//!
//! Both methods factorize one small sparse system once. The null space of A is known
//! exactly from the geometry (`Geometry::null_space_groups`: piston per connected piece,
//! for Fried also waffle). Grounding one phase point per group (dropping its column of A)
//! leaves A_g with full column rank and the same range as A, so the normal matrix
//! A_gᵀA_g is symmetric positive definite and sparse (5 to 9 entries per row). faer's sparse
//! Cholesky with an AMD fill-reducing ordering factorizes it in milliseconds. Its solution is
//! *a* least-squares solution; removing each group's mean (projecting onto the complement
//! of the null space) makes it the minimum-norm one, pinv(A) D s.
//!
//! * `dense`: R = pinv(A) D, column by column from multi-right-hand-side solves of the
//!   factorization (about 4 nnz(L) flops per column), then one matrix product per frame.
//! * `sparse`: no R; each frame is one sparse forward/back substitution, O(nnz(L)), with
//!   the kernels of `supernodal.rs` (one large frame's solve split over two threads).

use crate::error::{Result, WfError};
use crate::geometry::{Csr, Geometry, NONE, NullSpace};
use crate::pool::Pool;
use crate::supernodal::SupernodalFactor;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::matmul::matmul;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::linalg::{SupernodalThreshold, SymbolicSupernodalParams};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Accum, Conj, MatMut, MatRef, Par, Side};
use ndarray::{ArrayView2, ArrayView3, ArrayViewMut3, Axis, CowArray, Ix2};
use rayon::prelude::*;
use std::str::FromStr;
use std::sync::Mutex;

/// Default ceiling on the memory a dense build may allocate: 2 GiB.
pub const DEFAULT_MEMORY_LIMIT: u64 = 2 << 30;

/// Right-hand sides solved together while building a dense R.
const BUILD_BATCH: usize = 128;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    Dense,
    Sparse,
    Auto,
}

impl Method {
    pub fn name(self) -> &'static str {
        match self {
            Method::Dense => "dense",
            Method::Sparse => "sparse",
            Method::Auto => "auto",
        }
    }
}

impl FromStr for Method {
    type Err = WfError;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "dense" => Ok(Method::Dense),
            "sparse" => Ok(Method::Sparse),
            "auto" => Ok(Method::Auto),
            _ => Err(WfError::UnknownName {
                what: "least-squares method",
                expected: "'dense', 'sparse', 'auto'",
                got: s.to_string(),
            }),
        }
    }
}

/// Bytes of the dense reconstructor R (n_phase x n_slopes float64) plus the build's
/// per-thread batches; the sparse factorization is small beside it.
pub fn dense_build_bytes(g: &Geometry) -> u64 {
    let n = g.n_phase() as u64;
    let m = g.n_slopes() as u64;
    let threads = rayon::current_num_threads() as u64;
    8 * (n * m + threads * 2 * n * BUILD_BATCH as u64)
}

/// The grounded normal equations A_gᵀA_g x = A_gᵀ D s, factorized once.
struct GroundedNormal {
    /// System unknown i is valid phase point (column of A) `order[i]`; the first `n_free`
    /// are the free points, the rest the grounded representatives (one per group).
    order: Vec<usize>,
    n_free: usize,
    null_space: NullSpace,
    a: Csr,
    d: Csr,
    symbolic: SymbolicCholesky<usize>,
    values: Vec<f64>,
    /// Sparse method: the per-frame solve's layout of the factor, and A_gᵀ D with its rows
    /// in factor order (slopes -> right-hand side in one product, no permutation).
    frames: Option<FrameSolve>,
}

struct FrameSolve {
    factor: SupernodalFactor,
    /// A_gᵀ D, row k for factor column k, read straight from the slope frames.
    rhs: SlopeRows,
    /// Phase point i is factor column `column_of[i]`; grounded points point past the end,
    /// at a 0 kept there.
    column_of: Vec<u32>,
    /// The null-space groups in factor order (grounded points, which are 0, left out).
    null_space: NullSpace,
}

/// A sparse matrix by rows, every row padded to the same length with zero weights (the
/// rows of A_gᵀ D have 2 to 8 entries): no row pointers to read, 32-bit column indices.
struct PaddedRows {
    width: usize,
    indices: Vec<u32>,
    data: Vec<f64>,
}

impl PaddedRows {
    /// Padding repeats a column of the row, or else `valid` (a column the caller's data is
    /// finite at), with weight 0: so a NaN shows only where it is read for real.
    fn new(rows: &[&[(usize, f64)]], valid: usize) -> Self {
        let width = rows.iter().map(|r| r.len()).max().unwrap_or(0);
        let (mut indices, mut data) = (Vec::with_capacity(width * rows.len()), Vec::with_capacity(width * rows.len()));
        for row in rows {
            let pad = (row.first().map_or(valid, |e| e.0), 0.0);
            for k in 0..width {
                let (j, v) = row.get(k).copied().unwrap_or(pad);
                indices.push(j as u32);
                data.push(v);
            }
        }
        PaddedRows { width, indices, data }
    }

    /// y += selfᵀ @ x, x given by row index.
    fn add_transpose_times(&self, x: impl Fn(usize) -> f64, y: &mut [f64]) {
        if self.width == 0 {
            return;
        }
        for (i, (idx, val)) in self.indices.chunks_exact(self.width).zip(self.data.chunks_exact(self.width)).enumerate()
        {
            let xi = x(i);
            for (&j, &v) in idx.iter().zip(val) {
                y[j as usize] += v * xi;
            }
        }
    }

    /// y = (self @ x)[rows], or y += that with `add`.
    fn matvec_rows(&self, x: &[f64], rows: std::ops::Range<usize>, y: &mut [f64], add: bool) {
        if self.width == 0 {
            if !add {
                y.fill(0.0);
            }
            return;
        }
        let span = rows.start * self.width..rows.end * self.width;
        let entries = self.indices[span.clone()].chunks_exact(self.width).zip(self.data[span].chunks_exact(self.width));
        for (yi, (idx, val)) in y.iter_mut().zip(entries) {
            let v: f64 = idx.iter().zip(val).map(|(&j, v)| v * x[j as usize]).sum();
            *yi = if add { *yi + v } else { v };
        }
    }
}

/// A_gᵀ D split by the slope array each column comes from, with columns addressed by
/// flat position in the (contiguous) sx and sy frames: the per-frame right-hand side is
/// assembled from the caller's arrays without gathering the valid slopes first.
struct SlopeRows {
    x: PaddedRows,
    y: PaddedRows,
}

impl SlopeRows {
    fn new(g: &Geometry, rows: &[&[(usize, f64)]]) -> Self {
        let nx = g.sx_points().len();
        let part = |keep: &dyn Fn(usize) -> Option<usize>| -> Vec<Vec<(usize, f64)>> {
            rows.iter().map(|row| row.iter().filter_map(|&(j, v)| keep(j).map(|flat| (flat, v))).collect()).collect()
        };
        let x = part(&|j| (j < nx).then(|| g.sx_points()[j]));
        let y = part(&|j| (j >= nx).then(|| g.sy_points()[j - nx]));
        fn refs(p: &[Vec<(usize, f64)>]) -> Vec<&[(usize, f64)]> {
            p.iter().map(|r| &r[..]).collect()
        }
        let (vx, vy) = (g.sx_points().first().copied().unwrap_or(0), g.sy_points().first().copied().unwrap_or(0));
        SlopeRows { x: PaddedRows::new(&refs(&x), vx), y: PaddedRows::new(&refs(&y), vy) }
    }

    /// dst = (A_gᵀ D s)[rows] for the frames `sx`, `sy` (flat, row-major).
    fn rows(&self, sx: &[f64], sy: &[f64], rows: std::ops::Range<usize>, dst: &mut [f64]) {
        self.x.matvec_rows(sx, rows.clone(), dst, false);
        self.y.matvec_rows(sy, rows, dst, true);
    }
}

impl GroundedNormal {
    /// `per_frame`: set up the one-right-hand-side solve of the sparse method too.
    fn new(g: &Geometry, per_frame: bool, memory_limit: u64) -> Result<Self> {
        let (a, d) = g.operators();
        let groups = g.null_space_groups();
        let n = g.n_phase();
        let mut grounded = vec![false; n];
        for group in &groups {
            grounded[group[0]] = true;
        }
        let mut order: Vec<usize> = (0..n).filter(|&i| !grounded[i]).collect();
        let n_free = order.len();
        order.extend(groups.iter().map(|grp| grp[0]));
        let mut position = vec![NONE; n];
        for (i, &p) in order[..n_free].iter().enumerate() {
            position[p] = i;
        }
        let mut triplets = Vec::new();
        for k in 0..a.nrows {
            for (i, ai) in a.row(k) {
                for (j, aj) in a.row(k) {
                    let (pi, pj) = (position[i], position[j]);
                    if pi != NONE && pj != NONE && pi >= pj {
                        triplets.push(Triplet::new(pi, pj, ai * aj));
                    }
                }
            }
        }
        let numerical = |what: &str, e: &dyn std::fmt::Debug| WfError::Numerical(format!("{what}: {e:?}"));
        let normal = SparseColMat::<usize, f64>::try_new_from_triplets(n_free, n_free, &triplets)
            .map_err(|e| numerical("assembling the normal matrix", &e))?;
        let symbolic = factorize_symbolic_cholesky(
            normal.symbolic(),
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams {
                supernodal_flop_ratio_threshold: if per_frame {
                    SupernodalThreshold::FORCE_SUPERNODAL
                } else {
                    SupernodalThreshold::AUTO
                },
                // Relaxed supernodes (faer's default) pad the factor with zeros to make
                // bigger dense blocks, which pays for blocks of right-hand sides (the
                // dense build) but not for one: 15-20 % more entries to read per frame,
                // 5-20 % slower per-frame solves at N = 64..256 here.
                supernodal_params: SymbolicSupernodalParams {
                    relax: if per_frame { None } else { SymbolicSupernodalParams::default().relax },
                },
                ..Default::default()
            },
        )
        .map_err(|e| numerical("ordering the normal matrix", &e))?;
        // The factor is the one allocation that grows past the inputs (N log N-ish): checked
        // against the memory limit, and reserved fallibly, so that a huge N is an error,
        // not an abort.
        let needed = 8 * symbolic.len_val() as u64;
        if needed > memory_limit {
            return Err(WfError::MemoryLimit {
                what: format!("the sparse Cholesky factor ({} entries) for {} phase points", symbolic.len_val(), n),
                needed,
                limit: memory_limit,
                alternative: "wfrecon.Fourier (no factorization)".into(),
            });
        }
        let mut values = Vec::new();
        values.try_reserve_exact(symbolic.len_val()).map_err(|e| numerical("allocating the factor", &e))?;
        values.resize(symbolic.len_val(), 0.0);
        let par = Par::rayon(0);
        let mut mem = MemBuffer::try_new(symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default()))
            .map_err(|e| numerical("allocating the factorization", &e))?;
        symbolic
            .factorize_numeric_llt(
                &mut values,
                normal.as_ref(),
                Side::Lower,
                Default::default(),
                par,
                MemStack::new(&mut mem),
                Default::default(),
            )
            .map_err(|e| numerical("Cholesky of the grounded normal matrix", &e))?;
        let frames = if per_frame && n_free > 0 {
            let factor = SupernodalFactor::new(&symbolic, &values)
                .ok_or_else(|| WfError::Numerical("expected a supernodal factor".into()))?;
            // Factor column k is system unknown fwd[k] (faer: x_perm[k] = x[fwd[k]]).
            let fwd = symbolic.perm().map(|p| p.arrays().0.to_vec()).unwrap_or_else(|| (0..n_free).collect());
            let rows_by_point = d.transpose_times(&a);
            let points: Vec<usize> = fwd.iter().map(|&k| order[k]).collect();
            let rhs = SlopeRows::new(g, &points.iter().map(|&p| &rows_by_point[p][..]).collect::<Vec<_>>());
            let null_space = g.null_space().permuted(&points);
            let mut column_of = vec![n_free as u32; n];
            for (k, &p) in points.iter().enumerate() {
                column_of[p] = k as u32;
            }
            Some(FrameSolve { factor, rhs, column_of, null_space })
        } else {
            None
        };
        Ok(GroundedNormal { order, n_free, null_space: g.null_space(), a, d, symbolic, values, frames })
    }

    fn llt(&self) -> LltRef<'_, usize, f64> {
        LltRef::new(&self.symbolic, &self.values)
    }

    fn solve_scratch(&self, ncols: usize) -> StackReq {
        self.symbolic.solve_in_place_scratch::<f64>(ncols, Par::Seq)
    }

    /// `x` (n_free x k, column-major) := solution for right-hand sides `x`, sequentially.
    fn solve_in_place(&self, x: &mut [f64], k: usize, stack: &mut MemStack) {
        self.llt().solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(x, self.n_free, k),
            Par::Seq,
            stack,
        );
    }

    /// One frame: slope frames `sx`, `sy` (flat, row-major, all points) -> minimum-norm
    /// phase on the valid points `phase`. `two_threads`: split the solve over two cores
    /// (worth it for one large frame). False if the result is not finite (see `finish`).
    fn solve_frame(
        &self,
        sx: &[f64],
        sy: &[f64],
        phase: &mut [f64],
        ws: &mut SolverScratch,
        two_threads: bool,
    ) -> bool {
        let Some(FrameSolve { factor, rhs, column_of, null_space }) = &self.frames else {
            // Nothing free to solve for (every point grounded).
            phase.fill(0.0);
            return true;
        };
        let nf = self.n_free;
        let assemble = |rows: std::ops::Range<usize>, dst: &mut [f64]| rhs.rows(sx, sy, rows, dst);
        factor.solve(&self.values, assemble, &mut ws.x[..nf], &mut ws.spare, &mut ws.rows, two_threads);
        self.finish(&mut ws.x, phase, &mut ws.means, column_of, null_space, two_threads)
    }

    /// K frames at once (`frames[q]` = (sx, sy) flat), into `phases` (one frame after
    /// another): one pass over the factor for all of them.
    fn solve_frames_block<const K: usize>(
        &self,
        frames: &[(&[f64], &[f64]); K],
        phases: &mut [f64],
        ws: &mut SolverScratch,
    ) -> bool {
        let Some(FrameSolve { factor, rhs, column_of, null_space }) = &self.frames else {
            phases.fill(0.0);
            return true;
        };
        let nf = self.n_free;
        ws.block.resize(nf * K, 0.0);
        for (q, &(sx, sy)) in frames.iter().enumerate() {
            rhs.rows(sx, sy, 0..nf, &mut ws.x[..nf]);
            for (i, &v) in ws.x[..nf].iter().enumerate() {
                ws.block[i * K + q] = v;
            }
        }
        factor.solve_block::<K>(&self.values, &mut ws.block[..nf * K], &mut ws.rows[0]);
        for (q, phase) in phases.chunks_exact_mut(column_of.len()).enumerate() {
            for (i, v) in ws.x[..nf].iter_mut().enumerate() {
                *v = ws.block[i * K + q];
            }
            if !self.finish(&mut ws.x, phase, &mut ws.means, column_of, null_space, false) {
                return false;
            }
        }
        true
    }

    /// ‖R‖²_F without R (sparse method). Row q of Y = E M⁻¹ B is Y_q = Bᵀ M⁻¹ e_q (zero
    /// for grounded points) and R = P Y subtracts each group's mean row, so with
    /// S_g = Σ_{q in g} Y_q = Bᵀ M⁻¹ 1_g:  ‖R‖² = Σ_q ‖Y_q‖² − Σ_g ‖S_g‖² / |g|.
    /// One solve per free point (blocks of 8, over the threads) and one per group.
    fn streamed_sum_of_squares(&self, g: &Geometry) -> f64 {
        let Some(FrameSolve { factor, rhs, column_of, .. }) = &self.frames else { return 0.0 };
        const K: usize = 8;
        let nf = self.n_free;
        let ((xr, xc), (yr, yc)) = g.slope_shapes();
        let (nx, ny) = (xr * xc, yr * yc);
        // ‖Bᵀ x‖² for the K interleaved columns of `x`, through `y` (left zero).
        let norms = |x: &[f64], y: &mut [f64]| -> [f64; K] {
            std::array::from_fn(|q| {
                let column = |i: usize| x[i * K + q];
                let (yx, yy) = y.split_at_mut(nx);
                rhs.x.add_transpose_times(column, yx);
                rhs.y.add_transpose_times(column, yy);
                y.iter_mut().map(|v| std::mem::take(v).powi(2)).sum()
            })
        };
        let blocks = nf.div_ceil(K);
        let total: f64 = (0..blocks)
            .into_par_iter()
            .map_init(
                || (vec![0.0; nf * K], vec![0.0; nx + ny], Vec::new()),
                |(x, y, scratch), b| {
                    x.fill(0.0);
                    let cols = b * K..((b + 1) * K).min(nf);
                    for (q, k) in cols.clone().enumerate() {
                        x[k * K + q] = 1.0;
                    }
                    factor.solve_block::<K>(&self.values, x, scratch);
                    norms(x, y)[..cols.len()].iter().sum::<f64>()
                },
            )
            .sum();
        // Group sums, K groups per solve.
        let groups: Vec<Vec<usize>> = g.null_space_groups().into_iter().filter(|grp| grp.len() > 1).collect();
        let mut correction = 0.0;
        let (mut x, mut y, mut scratch) = (vec![0.0; nf * K], vec![0.0; nx + ny], Vec::new());
        for chunk in groups.chunks(K) {
            x.fill(0.0);
            for (q, grp) in chunk.iter().enumerate() {
                for &p in grp {
                    if let Some(&k) = column_of.get(p).filter(|&&k| (k as usize) < nf) {
                        x[k as usize * K + q] = 1.0;
                    }
                }
            }
            factor.solve_block::<K>(&self.values, &mut x, &mut scratch);
            let sq = norms(&x, &mut y);
            correction += chunk.iter().zip(sq).map(|(grp, s)| s / grp.len() as f64).sum::<f64>();
        }
        total - correction
    }

    /// The grounded solution `x` (factor order, n_free + 1 long) -> the minimum-norm phase:
    /// each null-space group loses its mean (grounded points are 0 and count). False if
    /// not finite, which is how a NaN or infinite valid slope shows (every slope reaches
    /// some group's mean).
    fn finish(
        &self,
        x: &mut [f64],
        phase: &mut [f64],
        means: &mut Vec<f64>,
        column_of: &[u32],
        null_space: &NullSpace,
        two_threads: bool,
    ) -> bool {
        let nf = self.n_free;
        null_space.means(|k| x[k], means);
        if !means.iter().all(|m| m.is_finite()) {
            return false;
        }
        x[nf] = 0.0;
        // Gathered in phase order (not scattered in factor order), so that two threads can
        // take a half each.
        let (x, means, labels) = (&x[..], &means[..], &self.null_space);
        let fill = |part: &mut [f64], first: usize| {
            for (i, (v, &k)) in part.iter_mut().zip(&column_of[first..]).enumerate() {
                *v = x[k as usize] - labels.mean_of(means, first + i);
            }
        };
        let half = phase.len() / 2;
        let (lo, hi) = phase.split_at_mut(half);
        if two_threads {
            crate::supernodal::both(|| fill(lo, 0), || fill(hi, half));
        } else {
            fill(lo, 0);
            fill(hi, half);
        }
        true
    }
}

/// Per-call scratch, kept so that a call with `out=` allocates nothing once warmed up.
#[derive(Default)]
struct Scratch {
    slopes: Vec<f64>,
    phase: Vec<f64>,
    slopes32: Vec<f32>,
    phase32: Vec<f32>,
}

/// Per-thread scratch of the sparse per-frame solve.
struct SolverScratch {
    /// The right-hand side, then the solution, in factor order (plus a 0 for the grounded
    /// points to read).
    x: Vec<f64>,
    /// The second thread's copy of x in a split solve.
    spare: Vec<f64>,
    /// Each thread's gathered rows of one supernode.
    rows: [Vec<f64>; 2],
    /// A block of right-hand sides, interleaved.
    block: Vec<f64>,
    means: Vec<f64>,
}

pub struct LeastSquares {
    geometry: Geometry,
    method: Method,
    normal: GroundedNormal,
    /// Dense method: R, n_phase x n_slopes, row-major (a row-major matrix-vector product is
    /// a run of contiguous dot products: 1.4x faster than column-major at small N).
    /// Empty for the sparse method.
    r: Vec<f64>,
    /// Dense float32 path: R in single precision instead (half the memory traffic per
    /// frame); `r` is then empty.
    r32: Vec<f32>,
    memory_limit: u64,
    scratch: Mutex<Scratch>,
    /// One per thread that solved at once.
    solver_scratch: Pool<SolverScratch>,
}

impl LeastSquares {
    pub fn new(g: &Geometry, method: Method, memory_limit: u64) -> Result<Self> {
        Self::with_precision(g, method, memory_limit, false)
    }

    /// `single`: keep the dense R in float32 for the per-frame product (results within
    /// float32 accuracy of float64). No effect on the sparse method.
    pub fn with_precision(g: &Geometry, method: Method, memory_limit: u64, single: bool) -> Result<Self> {
        let needed = dense_build_bytes(g);
        let method = match method {
            Method::Auto if needed <= memory_limit.min(DEFAULT_MEMORY_LIMIT) / 4 => Method::Dense,
            Method::Auto => Method::Sparse,
            other => other,
        };
        if method == Method::Dense {
            check_dense_memory(g, memory_limit, "method='sparse' (same solution, no matrix) or wfrecon.Fourier")?;
        }
        let normal = GroundedNormal::new(g, method == Method::Sparse, memory_limit)?;
        let mut r = if method == Method::Dense { dense_reconstructor(g, &normal)? } else { Vec::new() };
        let r32 = if single && method == Method::Dense {
            std::mem::take(&mut r).into_iter().map(|v| v as f32).collect()
        } else {
            Vec::new()
        };
        Ok(LeastSquares {
            geometry: g.clone(),
            method,
            normal,
            r,
            r32,
            memory_limit,
            scratch: Mutex::new(Scratch::default()),
            solver_scratch: Pool::default(),
        })
    }

    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }
    /// The method in use ("auto" resolved).
    pub fn method(&self) -> Method {
        self.method
    }
    /// True for the float32 dense path.
    pub fn single_precision(&self) -> bool {
        !self.r32.is_empty()
    }
    /// Entries of the sparse Cholesky factor.
    pub fn factor_nnz(&self) -> usize {
        self.normal.values.len()
    }
    /// Entries (work) of the two threads and of the sequential ancestors when one
    /// frame's sparse solve is split over two threads.
    pub fn split_work(&self) -> Option<[usize; 3]> {
        self.normal.frames.as_ref().and_then(|f| f.factor.split_work())
    }

    /// R = pinv(A) D (n_phase x n_slopes); dense method only.
    pub fn dense_matrix(&self) -> Option<MatRef<'_, f64>> {
        (self.method == Method::Dense && self.r32.is_empty()).then(|| {
            MatRef::from_column_major_slice(&self.r, self.geometry.n_slopes(), self.geometry.n_phase()).transpose()
        })
    }

    /// R, row-major, computed on request for the sparse method (n_phase solves), within
    /// the memory limit.
    pub fn matrix(&self) -> Result<Vec<f64>> {
        if self.method == Method::Sparse {
            check_dense_memory(&self.geometry, self.memory_limit, "the sparse reconstruct() without the matrix")?;
        }
        match self.method {
            Method::Dense if !self.r32.is_empty() => Ok(self.r32.iter().map(|&v| v as f64).collect()),
            Method::Dense => Ok(self.r.clone()),
            _ => dense_reconstructor(&self.geometry, &self.normal),
        }
    }

    /// Noise propagation: trace(R Rᵀ) / n_phase, the mean phase variance per point for
    /// unit-variance white slope noise.
    /// The sparse method streams it (no R, any size; n_phase solves, seconds at N = 128).
    pub fn noise_propagation(&self) -> Result<f64> {
        let sum_sq = match self.method {
            Method::Dense if self.r32.is_empty() => self.r.iter().map(|v| v * v).sum::<f64>(),
            Method::Dense => self.r32.iter().map(|&v| (v as f64) * (v as f64)).sum::<f64>(),
            _ => self.normal.streamed_sum_of_squares(&self.geometry),
        };
        Ok(sum_sq / self.geometry.n_phase() as f64)
    }

    fn with_solver_scratch<T>(&self, work: impl FnOnce(&mut SolverScratch) -> T) -> T {
        let make = || SolverScratch {
            x: vec![0.0; self.normal.n_free + 1],
            spare: vec![0.0; self.normal.n_free],
            rows: [Vec::new(), Vec::new()],
            block: Vec::new(),
            means: Vec::new(),
        };
        self.solver_scratch.with(make, work)
    }

    /// Frames f0..f0 + K of the stacks, solved as one block into `phases`.
    fn solve_stack_block<const K: usize>(
        &self,
        sx: &ArrayView3<f64>,
        sy: &ArrayView3<f64>,
        f0: usize,
        phases: &mut [f64],
        ws: &mut SolverScratch,
    ) -> Result<()> {
        let views: [_; K] = std::array::from_fn(|q| {
            (standard(sx.index_axis_move(Axis(0), f0 + q)), standard(sy.index_axis_move(Axis(0), f0 + q)))
        });
        let flat = std::array::from_fn(|q| {
            (views[q].0.as_slice().expect("standard"), views[q].1.as_slice().expect("standard"))
        });
        if self.normal.solve_frames_block::<K>(&flat, phases, ws) {
            return Ok(());
        }
        Err(self.non_finite_error(sx, sy, f0..f0 + K))
    }

    /// The error for frames whose sparse solution came out non-finite: the bad slopes
    /// named (the check the dense path makes up front), or, if every slope is finite, a
    /// numerical error.
    fn non_finite_error(&self, sx: &ArrayView3<f64>, sy: &ArrayView3<f64>, frames: std::ops::Range<usize>) -> WfError {
        let mut s = vec![0.0; self.geometry.n_slopes()];
        for f in frames {
            if let Err(e) = self.geometry.gather_slopes(sx, sy, f, &mut s) {
                return e;
            }
        }
        WfError::Numerical("the least-squares solution is not finite (slopes too large?)".into())
    }

    /// Reconstructs each frame of (F, ...) slope stacks into `out` (F, N, N).
    pub fn reconstruct(&self, sx: ArrayView3<f64>, sy: ArrayView3<f64>, mut out: ArrayViewMut3<f64>) -> Result<()> {
        let g = &self.geometry;
        let frames = g.check_slope_shapes(&sx, &sy)?;
        g.check_out(&out, frames)?;
        let (n, m) = (g.n_phase(), g.n_slopes());
        let mut guard = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let scratch = &mut *guard;
        grow(&mut scratch.slopes, m * frames);
        grow(&mut scratch.phase, n * frames);
        if self.method == Method::Dense {
            for (f, col) in scratch.slopes[..m * frames].chunks_exact_mut(m).enumerate() {
                g.gather_slopes(&sx, &sy, f, col)?;
            }
        }
        let s = &scratch.slopes[..m * frames];
        let p = &mut scratch.phase[..n * frames];
        match self.method {
            Method::Dense if !self.r32.is_empty() => {
                let (s32, p32) = (&mut scratch.slopes32, &mut scratch.phase32);
                s32.clear();
                s32.extend(s.iter().map(|&v| v as f32));
                p32.resize(n * frames, 0.0);
                let par = if (n * m * frames) >= 1 << 18 { Par::rayon(0) } else { Par::Seq };
                matmul(
                    MatMut::from_column_major_slice_mut(&mut p32[..], n, frames),
                    Accum::Replace,
                    MatRef::from_column_major_slice(&self.r32, m, n).transpose(),
                    MatRef::from_column_major_slice(&s32[..], m, frames),
                    1.0f32,
                    par,
                );
                for (dst, &v) in p.iter_mut().zip(p32.iter()) {
                    *dst = v as f64;
                }
            }
            Method::Dense => {
                // Memory-bound; two threads pay off once R is a few MB.
                let par = if (n * m * frames) > 1 << 20 { Par::rayon(0) } else { Par::Seq };
                matmul(
                    MatMut::from_column_major_slice_mut(p, n, frames),
                    Accum::Replace,
                    self.dense_matrix().expect("dense"),
                    MatRef::from_column_major_slice(s, m, frames),
                    1.0,
                    par,
                );
            }
            _ => {
                // One frame is solved on the calling thread, its solve split over two
                // threads when large; a stack is split into runs of frames, one run per
                // thread, when each gets a few (a solve at N = 32 is ~40 µs).
                let solve = |f: usize, pcol: &mut [f64], ws: &mut SolverScratch, two_threads: bool| -> Result<()> {
                    let (fx, fy) = (standard(sx.index_axis_move(Axis(0), f)), standard(sy.index_axis_move(Axis(0), f)));
                    let (fx, fy) = (fx.as_slice().expect("standard layout"), fy.as_slice().expect("standard layout"));
                    if self.normal.solve_frame(fx, fy, pcol, ws, two_threads) {
                        return Ok(());
                    }
                    Err(self.non_finite_error(&sx, &sy, f..f + 1))
                };
                if frames == 1 {
                    let two_threads = n >= 1 << 12 && rayon::current_num_threads() > 1;
                    self.with_solver_scratch(|ws| solve(0, p, ws, two_threads))?;
                } else {
                    // A run of frames per thread, solved in blocks of 8, then 4 (one pass
                    // over the factor per block), then one by one.
                    let threads = if frames * n >= 1 << 13 { rayon::current_num_threads().min(frames) } else { 1 };
                    let per = frames.div_ceil(threads);
                    p.par_chunks_mut(n * per).enumerate().try_for_each(|(chunk, pc)| {
                        self.with_solver_scratch(|ws| {
                            let (mut f, mut rest) = (chunk * per, pc);
                            while rest.len() >= 8 * n {
                                let (block, r) = rest.split_at_mut(8 * n);
                                self.solve_stack_block::<8>(&sx, &sy, f, block, ws)?;
                                (f, rest) = (f + 8, r);
                            }
                            if rest.len() >= 4 * n {
                                let (block, r) = rest.split_at_mut(4 * n);
                                self.solve_stack_block::<4>(&sx, &sy, f, block, ws)?;
                                (f, rest) = (f + 4, r);
                            }
                            for (i, pcol) in rest.chunks_exact_mut(n).enumerate() {
                                solve(f + i, pcol, ws, false)?;
                            }
                            Ok(())
                        })
                    })?;
                }
            }
        }
        for (f, col) in p.chunks_exact(n).enumerate() {
            g.scatter_phase(col, &mut out, f);
        }
        Ok(())
    }
}

/// A frame as a contiguous row-major array: borrowed when it is one (the usual case),
/// else copied once.
fn standard(frame: ArrayView2<'_, f64>) -> CowArray<'_, f64, Ix2> {
    if frame.is_standard_layout() {
        CowArray::from(frame)
    } else {
        CowArray::from(frame.as_standard_layout().into_owned())
    }
}

fn check_dense_memory(g: &Geometry, limit: u64, alternative: &str) -> Result<()> {
    let needed = dense_build_bytes(g);
    if needed > limit {
        return Err(WfError::MemoryLimit {
            what: format!(
                "a dense {} reconstructor with {} phase points and {} slopes",
                g.kind.name(),
                g.n_phase(),
                g.n_slopes()
            ),
            needed,
            limit,
            alternative: alternative.to_string(),
        });
    }
    Ok(())
}

fn grow(v: &mut Vec<f64>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}

/// R = pinv(A) D, row-major, built row by row. With Y = E M_g⁻¹ B_g (E embeds the free
/// points, grounded rows zero) and M_g symmetric, the row of a free point at system
/// position q is (M_g⁻¹ e_q)ᵀ B_g: one solve per phase point (n of them, fewer than the
/// m slopes) and a sparse product. Rows are independent, so batches run in parallel.
/// Then R = P Y with P the null-space projector: each group's mean row is subtracted.
fn dense_reconstructor(g: &Geometry, normal: &GroundedNormal) -> Result<Vec<f64>> {
    let (n, m) = (g.n_phase(), g.n_slopes());
    let nf = normal.n_free;
    let mut position = vec![NONE; n];
    for (i, &p) in normal.order[..nf].iter().enumerate() {
        position[p] = i;
    }
    // B_g = A_gᵀ D column by column, as (system position, value) pairs.
    let b_cols: Vec<Vec<(u32, f64)>> = normal
        .a
        .transpose_times(&normal.d)
        .into_iter()
        .map(|col| {
            col.into_iter().filter(|&(i, _)| position[i] != NONE).map(|(i, v)| (position[i] as u32, v)).collect()
        })
        .collect();
    let mut r = vec![0.0; n * m];
    r.par_chunks_mut(m * BUILD_BATCH).enumerate().for_each_init(
        || (vec![0.0; nf * BUILD_BATCH], MemBuffer::new(normal.solve_scratch(BUILD_BATCH))),
        |(x, mem), (block, rows)| {
            let first = block * BUILD_BATCH;
            let free: Vec<(usize, usize)> = (first..first + rows.len() / m)
                .filter(|&p| position[p] != NONE)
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
                    *dst = bcol.iter().map(|&(q, v)| v * xcol[q as usize]).sum();
                }
            }
        },
    );
    // Projection: subtract each group's mean row (groups of one are grounded rows, zero).
    for group in g.null_space_groups().into_iter().filter(|grp| grp.len() > 1) {
        let w = 1.0 / group.len() as f64;
        let mut mean = vec![0.0; m];
        for &p in &group {
            for (acc, v) in mean.iter_mut().zip(&r[p * m..(p + 1) * m]) {
                *acc += v;
            }
        }
        mean.iter_mut().for_each(|v| *v *= w);
        for &p in &group {
            for (v, mu) in r[p * m..(p + 1) * m].iter_mut().zip(&mean) {
                *v -= mu;
            }
        }
    }
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Kind;
    use ndarray::Array3;

    /// Deterministic pseudo-random numbers (no rand dependency).
    pub(crate) fn lcg(seed: u64, len: usize) -> Vec<f64> {
        let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        (0..len)
            .map(|_| {
                x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                ((x >> 11) as f64 / (1u64 << 53) as f64) - 0.5
            })
            .collect()
    }

    #[test]
    fn fried_and_hudgin_recover_a_phase_in_the_range_of_a() {
        for kind in [Kind::Fried, Kind::Hudgin] {
            let n = 9;
            let g = Geometry::new(kind, n, None, 0.7).unwrap();
            let (a, _) = g.operators();
            let mut truth = lcg(3, n * n);
            let mut slopes = vec![0.0; a.nrows];
            a.matvec(&truth, &mut slopes);
            g.null_space().remove(&mut truth, &mut Vec::new());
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
                let (a, d) = g.operators();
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
                        *v = one[[0, p / n, p % n]];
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
                    g.null_space().means(|i| phase[i], &mut means);
                    assert!(means.iter().all(|m| m.abs() < 1e-12), "{kind:?}: null-space means {means:?}");
                }
            }
        }
    }
}
