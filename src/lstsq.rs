//! Least-squares ("vector matrix multiply") reconstruction: the minimum-norm solution of
//! A phase = D slopes, phase = pinv(A) D s.
//!
//! Dense build: with Z an orthonormal basis of the null space of A (known exactly from the
//! geometry, see `Geometry::null_space_groups`), M = AᵀA + c ZZᵀ is symmetric positive
//! definite and M⁻¹Aᵀ = pinv(A) for any c > 0: Aᵀb lies in range(Aᵀ) = Z⊥, where M acts as
//! AᵀA. So R = M⁻¹ (AᵀD), from one faer Cholesky factorization of M and its inverse
//! (about n³ flops for n phase points), then a sparse product (AᵀD has a few entries per
//! column). c = 1/h² puts the null-space eigenvalues on the scale of AᵀA's.

use crate::error::{Result, WfError};
use crate::geometry::Geometry;
use faer::linalg::matmul::matmul;
use faer::{Accum, Mat, MatMut, MatRef, Par, Side};
use ndarray::{ArrayView3, ArrayViewMut3};
use rayon::prelude::*;
use std::str::FromStr;
use std::sync::Mutex;

/// Default ceiling on the memory a dense build may allocate: 2 GiB.
pub const DEFAULT_MEMORY_LIMIT: u64 = 2 << 30;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    Dense,
    Sparse,
    Auto,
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

/// Peak bytes of a dense build: the normal matrix and its Cholesky factor, then the factor
/// and the inverse, then the inverse and R (n x m).
pub fn dense_build_bytes(g: &Geometry) -> u64 {
    let n = g.n_phase() as u64;
    let m = g.n_slopes() as u64;
    8 * (2 * n * n).max(n * n + n * m)
}

/// Per-call scratch, kept so that a call with `out=` allocates nothing once warmed up.
#[derive(Default)]
struct Scratch {
    slopes: Vec<f64>,
    phase: Vec<f64>,
}

pub struct LeastSquares {
    geometry: Geometry,
    method: Method,
    /// The reconstructor R, n_phase x n_slopes, column-major.
    r: Vec<f64>,
    scratch: Mutex<Scratch>,
}

impl LeastSquares {
    pub fn new(g: &Geometry, method: Method, memory_limit: u64) -> Result<Self> {
        let needed = dense_build_bytes(g);
        let method = match method {
            Method::Auto | Method::Dense => Method::Dense,
            Method::Sparse => {
                return Err(WfError::invalid(
                    "method",
                    "'dense' or 'auto' (the sparse solver is not built yet)",
                    "'sparse'",
                ));
            }
        };
        if needed > memory_limit {
            return Err(WfError::MemoryLimit {
                what: format!(
                    "a dense {} reconstructor with {} phase points and {} slopes",
                    g.kind.name(),
                    g.n_phase(),
                    g.n_slopes()
                ),
                needed,
                limit: memory_limit,
                alternative: "wfrecon.Fourier".to_string(),
            });
        }
        let r = dense_reconstructor(g)?;
        Ok(LeastSquares {
            geometry: g.clone(),
            method,
            r,
            scratch: Mutex::new(Scratch::default()),
        })
    }

    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }
    pub fn method(&self) -> Method {
        self.method
    }

    /// R = pinv(A) D as a column-major view (n_phase x n_slopes).
    pub fn matrix(&self) -> MatRef<'_, f64> {
        MatRef::from_column_major_slice(&self.r, self.geometry.n_phase(), self.geometry.n_slopes())
    }

    /// Noise propagation: trace(R Rᵀ) / n_phase, the mean phase variance per point for
    /// unit-variance white slope noise.
    pub fn noise_propagation(&self) -> f64 {
        self.r.iter().map(|v| v * v).sum::<f64>() / self.geometry.n_phase() as f64
    }

    /// Reconstructs each frame of (F, ...) slope stacks into `out` (F, N, N).
    pub fn reconstruct(&self, sx: ArrayView3<f64>, sy: ArrayView3<f64>, mut out: ArrayViewMut3<f64>) -> Result<()> {
        let g = &self.geometry;
        let frames = g.check_slopes(&sx, &sy)?;
        g.check_out(&out, frames)?;
        let (n, m) = (g.n_phase(), g.n_slopes());
        let mut guard = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let scratch = &mut *guard;
        if scratch.slopes.len() < m * frames {
            scratch.slopes.resize(m * frames, 0.0);
        }
        if scratch.phase.len() < n * frames {
            scratch.phase.resize(n * frames, 0.0);
        }
        let s = &mut scratch.slopes[..m * frames];
        for (f, col) in s.chunks_exact_mut(m).enumerate() {
            g.gather_slopes(&sx, &sy, f, col);
        }
        let p = &mut scratch.phase[..n * frames];
        let par = if (n * m * frames) > 1 << 20 { Par::rayon(0) } else { Par::Seq };
        matmul(
            MatMut::from_column_major_slice_mut(p, n, frames),
            Accum::Replace,
            self.matrix(),
            MatRef::from_column_major_slice(s, m, frames),
            1.0,
            par,
        );
        for (f, col) in p.chunks_exact(n).enumerate() {
            g.scatter_phase(col, &mut out, f);
        }
        Ok(())
    }
}

/// R = (AᵀA + ZZᵀ/h²)⁻¹ AᵀD, column-major.
fn dense_reconstructor(g: &Geometry) -> Result<Vec<f64>> {
    let (a, d) = g.operators();
    let (n, m) = (g.n_phase(), g.n_slopes());
    let mut normal = Mat::<f64>::zeros(n, n);
    for k in 0..a.nrows {
        for (i, ai) in a.row(k) {
            for (j, aj) in a.row(k) {
                normal[(i, j)] += ai * aj;
            }
        }
    }
    let c = 1.0 / (g.pitch * g.pitch);
    for group in g.null_space_groups() {
        let w = c / group.len() as f64;
        for &i in &group {
            for &j in &group {
                normal[(i, j)] += w;
            }
        }
    }
    let llt = normal
        .llt(Side::Lower)
        .map_err(|e| WfError::Numerical(format!("Cholesky of the normal matrix failed: {e:?}")))?;
    drop(normal);
    let inverse = faer::linalg::solvers::DenseSolveCore::inverse(&llt);
    drop(llt);
    let b_cols = a.transpose_times(&d);
    let mut r = vec![0.0; n * m];
    r.par_chunks_mut(n).zip(b_cols.par_iter()).for_each(|(rcol, bcol)| {
        for &(i, b) in bcol {
            let icol = inverse.col_as_slice(i);
            for (dst, &v) in rcol.iter_mut().zip(icol) {
                *dst += b * v;
            }
        }
    });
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

    fn remove_null_space(g: &Geometry, p: &mut [f64]) {
        for group in g.null_space_groups() {
            let mean = group.iter().map(|&i| p[i]).sum::<f64>() / group.len() as f64;
            for &i in &group {
                p[i] -= mean;
            }
        }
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
            remove_null_space(&g, &mut truth);
            let ((xr, xc), (yr, yc)) = g.slope_shapes();
            let sx = Array3::from_shape_vec((1, xr, xc), slopes[..xr * xc].to_vec()).unwrap();
            let sy = Array3::from_shape_vec((1, yr, yc), slopes[xr * xc..].to_vec()).unwrap();
            let lsq = LeastSquares::new(&g, Method::Dense, DEFAULT_MEMORY_LIMIT).unwrap();
            let mut out = Array3::zeros((1, n, n));
            lsq.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap();
            let err = out.iter().zip(&truth).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt();
            let norm = truth.iter().map(|v| v * v).sum::<f64>().sqrt();
            assert!(err / norm < 1e-10, "{kind:?}: relative error {}", err / norm);
        }
    }

    #[test]
    fn memory_limit_refuses_before_building() {
        let g = Geometry::new(Kind::Hudgin, 40, None, 1.0).unwrap();
        let err = LeastSquares::new(&g, Method::Dense, 1000).err().unwrap();
        assert!(matches!(err, WfError::MemoryLimit { needed, .. } if needed == dense_build_bytes(&g)));
    }
}
