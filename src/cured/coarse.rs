//! The domains' pistons (step 3 of the module notes): each (domain, piece) a node, each
//! shared point an equation x_B - x_A = φ_A - φ_B, solved in least squares by the nodes'
//! graph Laplacian, grounded per connected component and factorized once (faer's sparse
//! Cholesky).

use crate::core::error::{Result, WfError};
use crate::geometry::null_space::UnionFind;
use faer::dyn_stack::{MemBuffer, MemStack};
use faer::sparse::linalg::cholesky::{
    CholeskySymbolicParams, LltRef, SymbolicCholesky, SymmetricOrdering, factorize_symbolic_cholesky,
};
use faer::sparse::{SparseColMat, Triplet};
use faer::{Conj, MatMut, Par, Side};

/// The grounded Laplacian of the nodes, factorized.
pub(super) struct Coarse {
    pub(super) position: Vec<usize>,
    pub(super) n_free: usize,
    pub(super) symbolic: SymbolicCholesky<usize>,
    pub(super) values: Vec<f64>,
}

impl Coarse {
    /// The nodes' Laplacian from the shared points, grounded per component; None when no
    /// node is free (one domain with one piece).
    pub(super) fn new(shared: &[(u32, u32, u32, u32)], nodes: usize) -> Result<Option<Coarse>> {
        let mut uf = UnionFind::new(nodes);
        let mut pairs = Vec::new();
        for &(_, a, _, b) in shared {
            let (a, b) = (a as usize, b as usize);
            uf.union(a, b);
            pairs.push((a, b));
        }
        let groups = uf.groups();
        let mut position = vec![0usize; nodes];
        for g in &groups {
            position[g[0]] = usize::MAX;
        }
        let mut n_free = 0;
        for p in position.iter_mut() {
            if *p != usize::MAX {
                *p = n_free;
                n_free += 1;
            }
        }
        if n_free == 0 {
            return Ok(None);
        }
        let mut triplets = Vec::new();
        for &(a, b) in &pairs {
            let (pa, pb) = (position[a], position[b]);
            for (p, q, v) in [(pa, pa, 1.0), (pb, pb, 1.0), (pa, pb, -1.0), (pb, pa, -1.0)] {
                if p != usize::MAX && q != usize::MAX && p >= q {
                    triplets.push(Triplet::new(p, q, v));
                }
            }
        }
        let numerical = |what: &str, e: &dyn std::fmt::Debug| WfError::Numerical(format!("{what}: {e:?}"));
        let laplacian = SparseColMat::<usize, f64>::try_new_from_triplets(n_free, n_free, &triplets)
            .map_err(|e| numerical("CuReD's domain Laplacian", &e))?;
        let symbolic = factorize_symbolic_cholesky(
            laplacian.symbolic(),
            Side::Lower,
            SymmetricOrdering::Amd,
            CholeskySymbolicParams::default(),
        )
        .map_err(|e| numerical("ordering CuReD's domain Laplacian", &e))?;
        let mut values = vec![0.0; symbolic.len_val()];
        let scratch = symbolic.factorize_numeric_llt_scratch::<f64>(Par::Seq, Default::default());
        let mut mem = MemBuffer::new(scratch);
        symbolic
            .factorize_numeric_llt(
                &mut values,
                laplacian.as_ref(),
                Side::Lower,
                Default::default(),
                Par::Seq,
                MemStack::new(&mut mem),
                Default::default(),
            )
            .map_err(|e| numerical("Cholesky of CuReD's domain Laplacian", &e))?;
        Ok(Some(Coarse { position, n_free, symbolic, values }))
    }

    pub(super) fn solve(&self, rhs: &mut [f64], stack: &mut MemBuffer) {
        LltRef::new(&self.symbolic, &self.values).solve_in_place_with_conj(
            Conj::No,
            MatMut::from_column_major_slice_mut(rhs, self.n_free, 1),
            Par::Seq,
            MemStack::new(stack),
        );
    }
}
