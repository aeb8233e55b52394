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

use crate::error::{Result, WfError, human_bytes, try_filled};
use crate::geometry::{Csr, Geometry};
use crate::null_space::NullSpace;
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
    /// A and D at unit pitch, and A with each row times its weight (A₁ᵀW is `aw`ᵀ): the
    /// right-hand side is `aw`ᵀ D s.
    pub a: Csr,
    pub aw: Csr,
    pub d: Csr,
    pub symbolic: SymbolicCholesky<usize>,
    pub values: Vec<f64>,
}

impl GroundedNormal {
    /// `per_frame`: lay the factor out for one-right-hand-side solves (the sparse method:
    /// always supernodal, fundamental supernodes); else for blocks (the dense build).
    pub fn new(g: &Geometry, per_frame: bool, memory_limit: u64) -> Result<Self> {
        Self::with_terms(g, per_frame, memory_limit, &Terms::default(), false)
    }

    /// `new` for weighted and regularised least squares (see the module notes).
    /// `float32_copy`: the caller will keep a float32 copy of the factor too (4 more bytes
    /// per entry), counted in the memory check made before factorizing.
    pub fn with_terms(
        g: &Geometry,
        per_frame: bool,
        memory_limit: u64,
        terms: &Terms,
        float32_copy: bool,
    ) -> Result<Self> {
        let needed = sparse_build_bytes(g);
        if needed > memory_limit {
            return Err(over_limit(
                format!("the sparse Cholesky factorization for {} phase points (at least)", g.n_phase()),
                needed,
                memory_limit,
                "wfrecon.Fourier (no factorization)",
            ));
        }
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
        let (groups, prior) = match terms.prior {
            Prior::None => (g.null_space_groups()?, None),
            // α = 0 is plain least squares (and its null space must be grounded).
            Prior::Ridge(0.0) => (g.null_space_groups()?, None),
            Prior::Ridge(alpha) => (Vec::new(), Some(ridge(g.n_phase(), alpha)?)),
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
        // M = A₁ᵀWA₁ (+ h²Q), the lower triangle in system positions.
        let mut triplets = Vec::new();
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
        let numerical = |what: &str, e: &dyn std::fmt::Debug| WfError::Numerical(format!("{what}: {e:?}"));
        let normal = SparseColMat::<usize, f64>::try_new_from_triplets(n_free, n_free, &triplets)
            .map_err(|e| numerical("assembling the normal matrix", &e))?;
        drop(triplets);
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
            .map_err(|e| numerical("Cholesky of the grounded normal matrix", &e))?;
        let null_space = NullSpace::from_groups(&groups, n);
        Ok(GroundedNormal { order, n_free, groups, null_space, a, aw, d, symbolic, values })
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
