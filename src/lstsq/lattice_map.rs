//! The sparse lenslet-aware MAP's engine: normal equations on a fine phase lattice, on
//! which lenslet-mean slopes are exact, factorized once by the sparse Cholesky of least
//! squares and solved per frame by its kernels (`frame_solve.rs`).
//!
//! The system is assembled in Python (`wfrecon/lattice.py`, where its derivation is):
//! M = Bᵀ Λ⁻¹ B + LᵀL / V₁ over the fine lattice's unknowns (one point per connected piece
//! grounded), the right-hand side Bᵀ Λ⁻¹ s, and which unknown lies under each valid phase
//! point. Here it is only factorized and solved: the solution read at the phase points, each
//! piece's mean removed, scaled by the pitch (everything else is at unit pitch).

use crate::core::error::{Result, WfError, faer_error, try_reserve};
use crate::core::par::Stop;
use crate::core::reconstructor::{Frames, FramesMut, Reconstructor};
use crate::geometry::Geometry;
use crate::geometry::null_space::NullSpace;
use crate::lstsq::frame_solve::{FrameSolve, System};
use crate::lstsq::grounded::factorize_interruptibly;
use crate::lstsq::least_squares::single_factor;
use faer::sparse::{SparseColMat, Triplet};

/// The assembled system, by system unknown (n of them).
pub struct LatticeSystem {
    pub n: usize,
    /// The lower triangle of M: (row, column, value), row >= column.
    pub normal: Vec<(usize, usize, f64)>,
    /// Row k of Bᵀ Λ⁻¹: (valid slope in stacked order, value).
    pub rhs: Vec<Vec<(usize, f64)>>,
    /// The unknown under each valid phase point (None: a grounded point, 0).
    pub read: Vec<Option<usize>>,
    /// The connected piece of each valid phase point (its mean comes off).
    pub pieces: Vec<usize>,
}

pub struct LatticeMap {
    geometry: Geometry,
    values: Vec<f64>,
    /// The factor rounded to float32 for the per-frame solves (`single`), which then read
    /// half the bytes (the solve is bound by reading the factor once it leaves the cache).
    values32: Option<Vec<f32>>,
    frames: FrameSolve,
}

impl LatticeMap {
    /// Checks `system` against `g`, factorizes it (within `memory_limit`, asking `stop`)
    /// and lays it out for the per-frame solves (from a float32 copy of the factor with
    /// `single`, accumulating in float64).
    pub fn new(g: &Geometry, system: LatticeSystem, memory_limit: u64, single: bool, stop: Stop) -> Result<Self> {
        let LatticeSystem { n, normal, rhs, read, pieces } = system;
        let bad = |what: &str, expected: String, got: String| Err(WfError::invalid(what, expected, got));
        if n == 0 {
            return bad("lattice", "at least one free unknown".into(), "none".into());
        }
        if rhs.len() != n || read.len() != g.n_phase() || pieces.len() != g.n_phase() {
            return bad(
                "lattice",
                format!("{n} right-hand-side rows and {} phase points", g.n_phase()),
                format!("{} rows, {} read points and {} piece labels", rhs.len(), read.len(), pieces.len()),
            );
        }
        let m = g.n_slopes();
        if normal.iter().any(|&(i, j, v)| i >= n || j > i || !v.is_finite())
            || rhs.iter().flatten().any(|&(j, v)| j >= m || !v.is_finite())
            || read.iter().flatten().any(|&k| k >= n)
        {
            return bad(
                "lattice",
                "a finite lower triangle within the unknowns and slopes".into(),
                "entries outside them".into(),
            );
        }
        let mut triplets = Vec::new();
        try_reserve(&mut triplets, normal.len(), "the lattice normal matrix")?;
        triplets.extend(normal.iter().map(|&(i, j, v)| Triplet::new(i, j, v)));
        drop(normal);
        let matrix = SparseColMat::<usize, f64>::try_new_from_triplets(n, n, &triplets)
            .map_err(|e| faer_error("assembling the lattice normal matrix", &e))?;
        drop(triplets);
        let (symbolic, values) = factorize_interruptibly(matrix, true, memory_limit, n, single, stop)?;
        let mut points = vec![None; n];
        for (p, k) in read.iter().enumerate() {
            if let Some(k) = k {
                points[*k] = Some(p);
            }
        }
        let mut groups = vec![Vec::new(); pieces.iter().max().map_or(0, |&l| l + 1)];
        for (p, &l) in pieces.iter().enumerate() {
            groups[l].push(p);
        }
        groups.retain(|grp| !grp.is_empty());
        let null_space = NullSpace::from_groups(&groups, g.n_phase());
        let rows: Vec<&[(usize, f64)]> = rhs.iter().map(|r| &r[..]).collect();
        let system = System { symbolic: &symbolic, values: &values, rows: &rows, points: &points };
        let frames = FrameSolve::from_system(g, system, &null_space, None)?;
        let values32 = if single { Some(single_factor(&values)?) } else { None };
        Ok(LatticeMap { geometry: g.clone(), values, values32, frames })
    }

    /// True when the per-frame solves read the float32 copy of the factor.
    pub fn single_precision(&self) -> bool {
        self.values32.is_some()
    }

    /// Entries of the Cholesky factor.
    pub fn factor_nnz(&self) -> usize {
        self.values.len()
    }
}

impl Reconstructor for LatticeMap {
    fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    fn reconstruct_until(&self, sx: Frames, sy: Frames, out: FramesMut, stop: Stop) -> Result<()> {
        let g = &self.geometry;
        if g.check_frames(&sx, &sy, &out)? == 0 {
            return Ok(());
        }
        let non_finite = |frames: std::ops::Range<usize>| {
            let mut s = vec![0.0; g.n_slopes()];
            for f in frames {
                if let Err(e) = g.gather_slopes(&sx, &sy, f, &mut s) {
                    return e;
                }
            }
            WfError::Overflow("the lattice MAP: slopes this large".into())
        };
        match &self.values32 {
            Some(v) => self.frames.reconstruct(g, v, &sx, &sy, out, stop, &non_finite),
            None => self.frames.reconstruct(g, &self.values, &sx, &sy, out, stop, &non_finite),
        }
    }
}
