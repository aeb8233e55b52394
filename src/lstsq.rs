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
//! * `sparse`: no R; each frame is one sparse forward/back substitution, O(nnz(L)).

use crate::error::{Result, WfError};
use crate::geometry::{Csr, Geometry, NONE, NullSpace};
use crate::pool::Pool;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::linalg::matmul::matmul;
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::linalg::SupernodalThreshold;
use faer::sparse::{SparseColMat, Triplet};
use faer::{Accum, Conj, MatMut, MatRef, Par, Side};
use ndarray::{ArrayView3, ArrayViewMut3};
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
}

impl GroundedNormal {
    /// `simplicial`: a column-by-column factor, whose single right-hand-side solve is faster
    /// than the supernodal one's (the sparse method); the supernodal factor solves blocks of
    /// right-hand sides with dense kernels (the dense build).
    fn new(g: &Geometry, simplicial: bool) -> Result<Self> {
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
                supernodal_flop_ratio_threshold: if simplicial {
                    SupernodalThreshold::FORCE_SIMPLICIAL
                } else {
                    SupernodalThreshold::AUTO
                },
                ..Default::default()
            },
        )
        .map_err(|e| numerical("ordering the normal matrix", &e))?;
        let mut values = vec![0.0; symbolic.len_val()];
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
        Ok(GroundedNormal {
            order,
            n_free,
            null_space: g.null_space(),
            a,
            d,
            symbolic,
            values,
        })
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

    /// One frame: valid slopes `s` -> minimum-norm phase on the valid points `phase`.
    fn solve_frame(&self, s: &[f64], phase: &mut [f64], ws: &mut SolverScratch) {
        self.d.matvec(s, &mut ws.rows);
        self.a.rmatvec(&ws.rows, &mut ws.rhs);
        // rhs is indexed by phase point; the system wants system order.
        for (dst, &pnt) in phase.iter_mut().zip(&self.order[..self.n_free]) {
            *dst = ws.rhs[pnt];
        }
        self.solve_in_place(&mut phase[..self.n_free], 1, MemStack::new(&mut ws.stack));
        ws.rhs[..self.n_free].copy_from_slice(&phase[..self.n_free]);
        self.finish(&ws.rhs[..self.n_free], phase, &mut ws.means);
    }

    /// Phase on the valid points from the grounded solution `x` (system order): grounded
    /// points get 0, then each null-space group loses its mean (the minimum-norm solution).
    fn finish(&self, x: &[f64], phase: &mut [f64], means: &mut Vec<f64>) {
        for (&p, &v) in self.order[..self.n_free].iter().zip(x) {
            phase[p] = v;
        }
        for &p in &self.order[self.n_free..] {
            phase[p] = 0.0;
        }
        self.null_space.remove(phase, means);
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
    rows: Vec<f64>,
    rhs: Vec<f64>,
    means: Vec<f64>,
    stack: MemBuffer,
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
        // Measured here (Hudgin, one frame): supernodal 1.25 ms vs simplicial 2.07 ms at
        // N = 128, but 12.5 ms vs 7.3 ms at N = 256, where the factor leaves the caches.
        let simplicial = method == Method::Sparse && g.n_phase() > 1 << 15;
        let normal = GroundedNormal::new(g, simplicial)?;
        let mut r = if method == Method::Dense { dense_reconstructor(g, &normal)? } else { Vec::new() };
        let r32 = if single && method == Method::Dense { std::mem::take(&mut r).into_iter().map(|v| v as f32).collect() } else { Vec::new() };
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
    pub fn noise_propagation(&self) -> Result<f64> {
        let sum_sq = match self.method {
            Method::Dense if self.r32.is_empty() => self.r.iter().map(|v| v * v).sum::<f64>(),
            _ => self.matrix()?.iter().map(|v| v * v).sum::<f64>(),
        };
        Ok(sum_sq / self.geometry.n_phase() as f64)
    }

    fn with_solver_scratch<T>(&self, work: impl FnOnce(&mut SolverScratch) -> T) -> T {
        let make = || SolverScratch {
            rows: vec![0.0; self.normal.a.nrows],
            rhs: vec![0.0; self.geometry.n_phase()],
            means: Vec::new(),
            stack: MemBuffer::new(self.normal.solve_scratch(1)),
        };
        self.solver_scratch.with(make, work)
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
        let s = &mut scratch.slopes[..m * frames];
        for (f, col) in s.chunks_exact_mut(m).enumerate() {
            g.gather_slopes(&sx, &sy, f, col)?;
        }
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
                // Frames are independent solves: split them over the rayon threads when
                // each gets a few (a solve at N = 32 is ~50 µs).
                let threads = if frames * n >= 1 << 13 { rayon::current_num_threads().min(frames) } else { 1 };
                let per = frames.div_ceil(threads.max(1));
                s.par_chunks(m * per).zip(p.par_chunks_mut(n * per)).for_each(|(sc, pc)| {
                    self.with_solver_scratch(|ws| {
                        for (scol, pcol) in sc.chunks_exact(m).zip(pc.chunks_exact_mut(n)) {
                            self.normal.solve_frame(scol, pcol, ws);
                        }
                    })
                });
            }
        }
        for (f, col) in p.chunks_exact(n).enumerate() {
            g.scatter_phase(col, &mut out, f);
        }
        Ok(())
    }
}

fn check_dense_memory(g: &Geometry, limit: u64, alternative: &str) -> Result<()> {
    let needed = dense_build_bytes(g);
    if needed > limit {
        return Err(WfError::MemoryLimit {
            what: format!("a dense {} reconstructor with {} phase points and {} slopes", g.kind.name(), g.n_phase(), g.n_slopes()),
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
        .map(|col| col.into_iter().filter(|&(i, _)| position[i] != NONE).map(|(i, v)| (position[i] as u32, v)).collect())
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
}
