//! The grounded normal equations of least squares, factorized once.
//!
//! The null space of A is known exactly from the geometry (`Geometry::null_space_groups`:
//! piston per connected piece, for Fried also waffle). Grounding one phase point per group
//! (dropping its column of A) leaves A_g with full column rank and the same range as A, so
//! the normal matrix M = A_gᵀA_g is symmetric positive definite and sparse (5 to 9 entries
//! per row). faer's sparse Cholesky with an AMD fill-reducing ordering factorizes it in
//! milliseconds. Its solution is *a* least-squares solution; removing each group's mean
//! (projecting onto the complement of the null space) makes it the minimum-norm one,
//! pinv(A) D s.
//!
//! Scale: everything here is built at unit pitch. With pitch h, A = A₁ / h, so
//! pinv(A) = h pinv(A₁): the callers multiply their results by h. The factorization then
//! never sees h (a pitch of 1e-300 or 1e200 would otherwise under- or overflow M).
//!
//! Weights and priors (`Terms`): minimising Σ_e w_e (Aφ - Ds)_e² + φᵀQφ at pitch h is, at unit
//! pitch, M = A₁ᵀWA₁ + h²Q with right-hand side A₁ᵀWDs and the solution scaled by h as above
//! (multiply the normal equations by h²). A ridge Q = (α/h²) I makes h²Q = αI (α is
//! dimensionless); the biharmonic prior Q = p LᵀL (L the 5-point Laplacian on the mask,
//! dimensionless; p = 1 / Var(Lφ) in 1/rad²) adds h² p LᵀL. With a prior the null space
//! changes: a ridge leaves none (nothing is grounded or removed), the Laplacian a piston per
//! connected piece of the mask (L1 = 0 on each; Aφ = 0 and Lφ = 0 only for those).

use crate::core::error::{Result, WfError, faer_error, human_bytes, probe, try_filled, try_reserve};
use crate::core::par::{Stop, detached};
use crate::geometry::null_space::NullSpace;
use crate::geometry::{Csr, Geometry};
use faer::Par;
use faer::Side;
use faer::dyn_stack::{MemBuffer, MemStack, StackReq};
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::linalg::{SupernodalThreshold, SymbolicSupernodalParams};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Conj, MatMut};

/// Bytes a sparse build keeps or passes through per phase point besides its factor
/// (operators, the normal matrix, the ordering, the per-frame layout): measured peak RSS
/// less the factor, 760 (Hudgin) to 980 (Fried) bytes per point for N = 128 to 1024.
const BUILD_BYTES_PER_POINT: u64 = 750;

/// A lower bound of the Cholesky factor's entries before ordering. Fill on a 2-D grid
/// grows as n log n: measured entries per point, N = 128, 256, 512, 1024 (log2 n = 14 to
/// 20): Hudgin and Southwell 25.6, 33.1, 42.3, 52.2; Fried 38.1, 46.7, 54.3, 62.9.
/// 4 log2(n) - 36 stays below all of them (20, 28, 36, 44).
fn factor_entries_lower_bound(n_phase: usize) -> u64 {
    let n = n_phase.max(2) as u64;
    let log2 = 63 - n.leading_zeros() as u64;
    n * (4 * log2).saturating_sub(36).max(1)
}

/// Bytes a sparse build may pass through per phase point at its peak besides the factor:
/// the measured 760-980 (see `BUILD_BYTES_PER_POINT`) with room to spare.
const BUILD_PEAK_BYTES_PER_POINT: u64 = 1000;

/// An upper estimate of a sparse build's peak, asked of the system before it starts: the
/// factor at 4 log2(n) - 16 entries per point (above every fill measured: 64 against
/// Fried's 62.9 at N = 1024, 40 against 38.1 at N = 128).
pub fn sparse_build_peak_bytes(g: &Geometry) -> u64 {
    let n = g.n_phase() as u64;
    let log2 = 63 - n.max(2).leading_zeros() as u64;
    8 * n * (4 * log2).saturating_sub(16).max(8) + BUILD_PEAK_BYTES_PER_POINT * n
}

/// What a sparse build will at least need, checked before anything is allocated: a huge N
/// is refused at once instead of after gigabytes of assembly.
pub fn sparse_build_bytes(g: &Geometry) -> u64 {
    let n = g.n_phase() as u64;
    8 * factor_entries_lower_bound(g.n_phase()) + BUILD_BYTES_PER_POINT * n
}

/// What is added to plain least squares.
#[derive(Clone, Debug, Default)]
pub struct Terms {
    /// A weight per equation (row of A): 1/variance of that equation's data, (m/rad)²;
    /// None for 1 (plain least squares, in the slopes' own scale).
    pub weights: Option<Vec<f64>>,
    pub prior: Prior,
}

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum Prior {
    #[default]
    None,
    /// Tikhonov: Q = (α/h²) I, α >= 0 dimensionless.
    Ridge(f64),
    /// Biharmonic: Q = p LᵀL, p = 1/Var(Lφ) in 1/rad².
    Laplacian(f64),
}

impl Terms {
    /// The weights of slope-noise standard deviations `sigma` (one per valid slope, the
    /// slopes' units) with `prior`, scale-free: the weights are those of σ / σ_min (the largest
    /// is 1, or Southwell's equation weights of them) and the prior is multiplied by σ_min²,
    /// which scales the whole system by σ_min² and leaves its solution as it was, while
    /// σ = 1e300 (whose 1/σ² underflows to 0) or 1e-300 (overflows) stay in range.
    pub fn from_noise(g: &Geometry, sigma: Option<&[f64]>, prior: Prior) -> Result<Terms> {
        let Some(sigma) = sigma else { return Ok(Terms { weights: None, prior }) };
        let smallest = sigma.iter().copied().fold(f64::INFINITY, f64::min);
        if sigma.is_empty() || !(smallest.is_finite() && smallest > 0.0) || sigma.iter().any(|s| !s.is_finite()) {
            return g.equation_weights(sigma).map(|weights| Terms { weights: Some(weights), prior });
        }
        let relative: Vec<f64> = sigma.iter().map(|s| s / smallest).collect();
        let weights = g.equation_weights(&relative)?;
        if weights.iter().any(|w| !(w.is_finite() && *w > 0.0)) {
            let largest = sigma.iter().copied().fold(0.0, f64::max);
            return Err(WfError::invalid(
                "noise",
                "standard deviations within a ratio of about 1e154 of each other (their weights are squares)",
                format!("{smallest:e} to {largest:e}"),
            ));
        }
        let scale = smallest * smallest;
        let scaled = |v: f64| {
            if v == 0.0 {
                Ok(0.0)
            } else {
                let out = v * scale;
                if out.is_finite() && out > 0.0 {
                    Ok(out)
                } else {
                    Err(WfError::invalid(
                        "noise",
                        "standard deviations the prior can be weighed against (the prior times σ² must be a float)",
                        format!("σ = {smallest:e} against a prior of {v:e}"),
                    ))
                }
            }
        };
        let prior = match prior {
            Prior::None => Prior::None,
            Prior::Ridge(alpha) => Prior::Ridge(scaled(alpha)?),
            Prior::Laplacian(p) => Prior::Laplacian(scaled(p)?),
        };
        Ok(Terms { weights: Some(weights), prior })
    }
}

/// The memory-limit error for `what`, with the alternative to suggest.
pub fn over_limit(what: String, needed: u64, limit: u64, alternative: &str) -> WfError {
    WfError::MemoryLimit { what, needed, limit, alternative: alternative.to_string() }
}

pub struct GroundedNormal {
    /// System unknown i is valid phase point (column of A) `order[i]`; the first `n_free`
    /// are the free points, the rest the grounded representatives (one per group).
    pub order: Vec<usize>,
    pub n_free: usize,
    /// The groups whose means the solution loses (the null space of M, one point of each
    /// grounded), and the same as labels.
    pub groups: Vec<Vec<usize>>,
    pub null_space: NullSpace,
    /// D at unit pitch, and A with each row times its weight (A₁ᵀW is `aw`ᵀ): the
    /// right-hand side is `aw`ᵀ D s.
    pub aw: Csr,
    pub d: Csr,
    pub symbolic: SymbolicCholesky<usize>,
    pub values: Vec<f64>,
    /// With a ridge (α > 0): the exact Tikhonov solution from the grounded solve.
    pub ridge: Option<std::sync::Arc<RidgeCorrection>>,
}

impl GroundedNormal {
    /// The normal equations of least squares with `terms` (weights, a prior; see the module
    /// notes). `per_frame`: lay the factor out for one-right-hand-side solves (the sparse
    /// method: always supernodal, fundamental supernodes); else for blocks (the dense build).
    /// `float32_copy`: the caller will keep a float32 copy of the factor too (4 more bytes
    /// per entry), counted in the memory check made before factorizing. `stop` is asked
    /// while the ordering and the factorization run (on a thread of their own: a call into
    /// faer cannot be stopped half-way, so Ctrl-C returns at once and the abandoned
    /// factorization finishes in the background, its memory freed when it does).
    pub fn with_terms(
        g: &Geometry,
        per_frame: bool,
        memory_limit: u64,
        terms: &Terms,
        float32_copy: bool,
        stop: Stop,
    ) -> Result<Self> {
        // The whole build (assembly, ordering, factorization) on a thread of its own: the
        // assembly alone takes seconds at N = 1800, and a call into faer cannot be stopped.
        let (g, terms) = (g.clone(), terms.clone());
        detached(stop, move || Self::assemble(&g, per_frame, memory_limit, &terms, float32_copy))
    }

    /// `with_terms`' work, on the calling thread.
    fn assemble(g: &Geometry, per_frame: bool, memory_limit: u64, terms: &Terms, float32_copy: bool) -> Result<Self> {
        let needed = sparse_build_bytes(g);
        if needed > memory_limit {
            return Err(over_limit(
                format!("the sparse Cholesky factorization for {} phase points (at least)", g.n_phase()),
                needed,
                memory_limit,
                "wfrecon.Fourier (no factorization)",
            ));
        }
        // The build's peak (factor, operators, ordering, layout) asked of the system first:
        // faer's own vectors and ours grow as they go, and a growth refused part-way would
        // abort the process.
        probe(sparse_build_peak_bytes(g), "the sparse least-squares build")?;
        let (a, d) = g.operators_at(1.0)?;
        let mut aw = a.clone();
        if let Some(w) = &terms.weights {
            if w.len() != a.nrows || w.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(WfError::invalid(
                    "weights",
                    format!("{} finite numbers > 0 (one per equation)", a.nrows),
                    format!(
                        "{} numbers, {} of them not finite and > 0",
                        w.len(),
                        w.iter().filter(|v| !(v.is_finite() && **v > 0.0)).count()
                    ),
                ));
            }
            aw.scale_rows(w);
        }
        let h = g.pitch();
        // A ridge keeps the grounding of plain least squares (its solution has no component
        // in A's null space, see `RidgeCorrection`); the Laplacian prior sees all but a
        // piston per piece.
        let (groups, prior) = match terms.prior {
            Prior::None => (g.null_space_groups()?, None),
            Prior::Ridge(alpha) => {
                (g.null_space_groups()?, (alpha != 0.0).then(|| ridge(g.n_phase(), alpha)).transpose()?)
            }
            Prior::Laplacian(p) => (g.pieces()?, Some(biharmonic(g, h * h * p)?)),
        };
        let n = g.n_phase();
        let mut grounded = try_filled(n, false, "the grounded points")?;
        for group in &groups {
            grounded[group[0]] = true;
        }
        let mut order: Vec<usize> = (0..n).filter(|&i| !grounded[i]).collect();
        let n_free = order.len();
        order.extend(groups.iter().map(|grp| grp[0]));
        let mut position = try_filled(n, usize::MAX, "the grounded points")?;
        for (i, &p) in order[..n_free].iter().enumerate() {
            position[p] = i;
        }
        // M = A₁ᵀWA₁ (+ h²Q), the lower triangle in system positions; room for every
        // product reserved first (fallibly: at N = 2048 this is a gigabyte).
        let row_len = |m: &Csr, k: usize| m.indptr[k + 1] - m.indptr[k];
        let products: usize = (0..a.nrows).map(|k| row_len(&aw, k) * row_len(&a, k)).sum::<usize>()
            + prior.as_ref().map_or(0, |q| q.indptr[q.nrows]);
        let mut triplets = Vec::new();
        try_reserve(&mut triplets, products, "the normal matrix's entries")?;
        let mut push = |i: usize, j: usize, v: f64| {
            let (pi, pj) = (position[i], position[j]);
            if pi != usize::MAX && pj != usize::MAX && pi >= pj {
                triplets.push(Triplet::new(pi, pj, v));
            }
        };
        for k in 0..a.nrows {
            for (i, wi) in aw.row(k) {
                for (j, aj) in a.row(k) {
                    push(i, j, wi * aj);
                }
            }
        }
        if let Some(q) = &prior {
            for i in 0..q.nrows {
                for (j, v) in q.row(i) {
                    push(i, j, v);
                }
            }
        }
        let normal = SparseColMat::<usize, f64>::try_new_from_triplets(n_free, n_free, &triplets)
            .map_err(|e| faer_error("assembling the normal matrix", &e))?;
        drop(triplets);
        let (symbolic, values) = factorize(normal, per_frame, memory_limit, n, float32_copy)?;
        let null_space = NullSpace::from_groups(&groups, n);
        let mut normal = GroundedNormal { order, n_free, groups, null_space, aw, d, symbolic, values, ridge: None };
        if let Prior::Ridge(alpha) = terms.prior
            && alpha != 0.0
        {
            normal.ridge = RidgeCorrection::new(&normal, &position, alpha, memory_limit)?.map(std::sync::Arc::new);
        }
        Ok(normal)
    }

    /// System position of each phase point (usize::MAX for the grounded ones).
    pub fn positions(&self) -> Vec<usize> {
        let mut position = vec![usize::MAX; self.order.len()];
        for (i, &p) in self.order[..self.n_free].iter().enumerate() {
            position[p] = i;
        }
        position
    }

    fn llt(&self) -> LltRef<'_, usize, f64> {
        LltRef::new(&self.symbolic, &self.values)
    }

    pub fn solve_scratch(&self, ncols: usize) -> StackReq {
        self.symbolic.solve_in_place_scratch::<f64>(ncols, Par::Seq)
    }

    /// `x` (n_free x k, column-major) := M⁻¹ x, sequentially.
    pub fn solve_in_place(&self, x: &mut [f64], k: usize, stack: &mut MemStack) {
        self.llt().solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(x, self.n_free, k),
            Par::Seq,
            stack,
        );
    }
}

/// Orders and factorizes `normal` (n_free x n_free, lower triangle) on a thread of its
/// own while this one asks `stop` (see `with_terms`).
pub(crate) fn factorize_interruptibly(
    normal: SparseColMat<usize, f64>,
    per_frame: bool,
    memory_limit: u64,
    n: usize,
    float32_copy: bool,
    stop: Stop,
) -> Result<(SymbolicCholesky<usize>, Vec<f64>)> {
    detached(stop, move || factorize(normal, per_frame, memory_limit, n, float32_copy))
}

/// Orders and factorizes `normal`; the factor's size is checked against `memory_limit`
/// between the two steps and the factor and workspace allocated fallibly.
fn factorize(
    normal: SparseColMat<usize, f64>,
    per_frame: bool,
    memory_limit: u64,
    n: usize,
    float32_copy: bool,
) -> Result<(SymbolicCholesky<usize>, Vec<f64>)> {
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
    .map_err(|e| faer_error("ordering the normal matrix", &e))?;
    // The exact factor size is known now: the same total checked again with it, then
    // the factor reserved fallibly (a refused allocation is a MemoryError, not an abort).
    let entries = symbolic.len_val();
    let needed = 8 * entries as u64 + BUILD_BYTES_PER_POINT * n as u64;
    if needed > memory_limit {
        return Err(over_limit(
            format!("the sparse Cholesky factor ({entries} entries) for {n} phase points"),
            needed,
            memory_limit,
            "wfrecon.Fourier (no factorization)",
        ));
    }
    if float32_copy && needed + 4 * entries as u64 > memory_limit {
        return Err(over_limit(
            format!("the float32 copy of the sparse factor beside the float64 one ({entries} entries each)"),
            needed + 4 * entries as u64,
            memory_limit,
            "dtype='float64' (no copy)",
        ));
    }
    let mut values = try_filled(entries, 0.0, "the sparse Cholesky factor")?;
    let par = Par::rayon(0);
    let scratch = symbolic.factorize_numeric_llt_scratch::<f64>(par, Default::default());
    let mut mem = MemBuffer::try_new(scratch).map_err(|_| WfError::OutOfMemory {
        what: format!("the factorization's workspace ({})", human_bytes(scratch.size_bytes() as u64)),
        bytes: scratch.size_bytes() as u64,
    })?;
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
        .map_err(|e| faer_error("Cholesky of the grounded normal matrix", &e))?;
    Ok((symbolic, values))
}

/// Tikhonov least squares on the grounded system, exactly.
///
/// min |Aφ - s|² + α|φ|² has its solution orthogonal to A's null space N (the groups'
/// indicators, AN = 0: Aᵀs ⊥ N and AᵀA + αI keeps N and its complement). Solving the
/// ungrounded AᵀA + αI instead puts an eigenvalue α on each unseen mode: for α near 1e-16
/// rounding there is amplified 1/α times (3 rad off at N = 8), and below rounding the
/// matrix is singular. Grounding keeps the system as well conditioned as plain least
/// squares: write φ = ψ + N c with ψ zero at the grounded points; minimising over c gives
/// c = -(NᵀN)⁻¹Nᵀψ and the cost |A_g ψ - s|² + α ψᵀ P ψ, P = I - N (NᵀN)⁻¹ Nᵀ, so
///
/// ```text
/// (M - α U G⁻¹ Uᵀ) ψ = A_gᵀ s,  M = A_gᵀA_g + α I,  U = N on the free points, G = NᵀN,
/// ```
///
/// and φ = P ψ (the projection every solve already makes). By Woodbury, with y = M⁻¹ A_gᵀ s
/// (the factor's solve) and Z = M⁻¹ U (k solves, made once):
///
/// ```text
/// ψ = y + Z K⁻¹ Uᵀ y,   K = G/α - Uᵀ Z   (k x k, positive definite),
/// ```
///
/// and Uᵀ y is each group's size times its mean (grounded points counted as 0), which the
/// projection computes anyway. So per frame: φ = P y + (P Z) K⁻¹ (|g| mean_g(y)), O(n k)
/// more. As α -> 0, K⁻¹ -> 0 and the result tends to the minimum-norm least squares.
pub struct RidgeCorrection {
    /// The groups with more than one point (one-point groups are grounded whole: 0).
    pub groups: Vec<usize>,
    /// P Z in phase order, row-major (n_phase x k).
    pub z: Vec<f64>,
    /// K⁻¹ (k x k, row-major).
    pub k_inverse: Vec<f64>,
}

impl RidgeCorrection {
    fn new(normal: &GroundedNormal, position: &[usize], alpha: f64, memory_limit: u64) -> Result<Option<Self>> {
        let groups: Vec<usize> = (0..normal.groups.len()).filter(|&j| normal.groups[j].len() > 1).collect();
        let (k, nf, n) = (groups.len(), normal.n_free, position.len());
        if k == 0 || nf == 0 {
            return Ok(None);
        }
        let bytes = 8 * (k as u64) * (n as u64 + nf as u64);
        if bytes > memory_limit {
            return Err(over_limit(
                format!("the ridge's correction for {k} separate pieces"),
                bytes,
                memory_limit,
                "regularization=0 or fewer pieces in the mask",
            ));
        }
        // Z = M⁻¹ U, column j the indicator of group j's free points.
        let mut zs = try_filled(nf * k, 0.0, "the ridge's correction")?;
        for (col, &j) in groups.iter().enumerate() {
            for &p in &normal.groups[j] {
                if position[p] != usize::MAX {
                    zs[col * nf + position[p]] = 1.0;
                }
            }
        }
        let mut mem = MemBuffer::try_new(normal.solve_scratch(k))
            .map_err(|_| WfError::OutOfMemory { what: "the ridge's correction".into(), bytes: 0 })?;
        normal.solve_in_place(&mut zs, k, MemStack::new(&mut mem));
        // K = G/α - Uᵀ Z.
        let mut kk = vec![0.0; k * k];
        for (row, &j) in groups.iter().enumerate() {
            for col in 0..k {
                let sum: f64 = normal.groups[j]
                    .iter()
                    .filter(|&&p| position[p] != usize::MAX)
                    .map(|&p| zs[col * nf + position[p]])
                    .sum();
                kk[row * k + col] = -sum;
            }
            kk[row * k + row] += normal.groups[j].len() as f64 / alpha;
        }
        let k_inverse = invert_spd(&kk, k)?;
        // P Z in phase order: each column less its mean over each group.
        let mut z = try_filled(n * k, 0.0, "the ridge's correction")?;
        for (p, &q) in position.iter().enumerate() {
            if q != usize::MAX {
                for col in 0..k {
                    z[p * k + col] = zs[col * nf + q];
                }
            }
        }
        for group in normal.groups.iter().filter(|grp| grp.len() > 1) {
            for col in 0..k {
                let mean = group.iter().map(|&p| z[p * k + col]).sum::<f64>() / group.len() as f64;
                group.iter().for_each(|&p| z[p * k + col] -= mean);
            }
        }
        Ok(Some(RidgeCorrection { groups, z, k_inverse }))
    }

    /// t = K⁻¹ Uᵀ y from the groups' means of y (`means`, all groups), into `t` (k long).
    pub fn coefficients(&self, normal_groups: &NullSpace, means: &[f64], t: &mut Vec<f64>) {
        let k = self.groups.len();
        t.clear();
        t.extend((0..k).map(|row| {
            (0..k)
                .map(|col| {
                    let j = self.groups[col];
                    self.k_inverse[row * k + col] * means[j] / normal_groups.weight(j)
                })
                .sum::<f64>()
        }));
    }

    /// Σ_j (P Z)[p, j] t_j: what the correction adds at phase point `p`.
    #[inline]
    pub fn at(&self, p: usize, t: &[f64]) -> f64 {
        let k = t.len();
        self.z[p * k..(p + 1) * k].iter().zip(t).map(|(z, t)| z * t).sum()
    }
}

/// The inverse of a small symmetric positive definite matrix (row-major), by Cholesky.
fn invert_spd(a: &[f64], k: usize) -> Result<Vec<f64>> {
    let m = faer::Mat::from_fn(k, k, |i, j| a[i * k + j]);
    let llt = m.llt(Side::Lower).map_err(|e| WfError::Numerical(format!("the ridge's correction matrix: {e:?}")))?;
    let inv = faer::linalg::solvers::DenseSolveCore::inverse(&llt);
    Ok((0..k * k).map(|i| inv[(i / k, i % k)]).collect())
}

/// α I on n points.
fn ridge(n: usize, alpha: f64) -> Result<Csr> {
    if !(alpha.is_finite() && alpha >= 0.0) {
        return Err(WfError::invalid("regularization", "a finite number >= 0 (dimensionless)", alpha.to_string()));
    }
    let mut q = Csr::identity_scaled(n, alpha, "the ridge prior")?;
    q.ncols = n;
    Ok(q)
}

/// `scale` LᵀL (the 13-point biharmonic stencil, zero-flux at the mask's edge).
fn biharmonic(g: &Geometry, scale: f64) -> Result<Csr> {
    if !(scale.is_finite() && scale > 0.0) {
        return Err(WfError::invalid(
            "laplacian",
            "a finite number > 0 (1/rad², the Laplacian's precision)",
            scale.to_string(),
        ));
    }
    let l = g.laplacian()?;
    Ok(l.gram(scale))
}
