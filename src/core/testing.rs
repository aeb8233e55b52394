//! Helpers for the unit tests: deterministic numbers, slopes of a phase through the
//! geometry's own operator, and the reference answers tests compare with.

use crate::core::names::Method;
use crate::core::reconstructor::{DEFAULT_MEMORY_LIMIT, Reconstructor};
use crate::geometry::Geometry;
use crate::lstsq::LeastSquares;
use ndarray::{Array2, Array3, Axis};

/// Deterministic pseudo-random numbers in [-0.5, 0.5) (no rand dependency).
pub fn lcg(seed: u64, len: usize) -> Vec<f64> {
    let mut x = seed.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
    (0..len)
        .map(|_| {
            x = x.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
            ((x >> 11) as f64 / (1u64 << 53) as f64) - 0.5
        })
        .collect()
}

/// A circular pupil of diameter n (points within n/2 of the centre), with a central
/// obstruction of `inner` times the diameter.
pub fn circle(n: usize, inner: f64) -> Vec<bool> {
    let c = (n as f64 - 1.0) / 2.0;
    (0..n * n)
        .map(|k| {
            let r = ((k / n) as f64 - c).hypot((k % n) as f64 - c);
            r <= n as f64 / 2.0 + 1e-9 && r >= inner * n as f64 / 2.0 - 1e-9
        })
        .collect()
}

/// Slope frames (1, ...) of the phase `p` (N x N) through A (zeros where not valid).
pub fn slopes_of(g: &Geometry, p: &Array2<f64>) -> (Array3<f64>, Array3<f64>) {
    let (a, _) = g.operators().unwrap();
    let phase: Vec<f64> = g.phase_points().iter().map(|&k| p.as_slice().unwrap()[k as usize]).collect();
    let mut s = vec![0.0; a.nrows];
    a.matvec(&phase, &mut s);
    frames(g, &s)
}

/// (1, ...) slope frames holding the stacked valid-slope vector `s` (zeros elsewhere).
pub fn frames(g: &Geometry, s: &[f64]) -> (Array3<f64>, Array3<f64>) {
    let ((xr, xc), (yr, yc)) = g.slope_shapes();
    let (mut sx, mut sy) = (Array3::zeros((1, xr, xc)), Array3::zeros((1, yr, yc)));
    g.split_frame(s, sx.index_axis_mut(Axis(0), 0), sy.index_axis_mut(Axis(0), 0));
    sx.mapv_inplace(|v| if v.is_nan() { 0.0 } else { v });
    sy.mapv_inplace(|v| if v.is_nan() { 0.0 } else { v });
    (sx, sy)
}

/// The dense least-squares answer for the slope frames.
pub fn least_squares(g: &Geometry, sx: &Array3<f64>, sy: &Array3<f64>) -> Array3<f64> {
    let lsq = LeastSquares::new(g, Method::Dense, DEFAULT_MEMORY_LIMIT).unwrap();
    let mut out = Array3::zeros((sx.shape()[0], g.n(), g.n()));
    lsq.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap();
    out
}

/// Largest |a - b| over points where both are finite, and the largest |b| there.
pub fn max_diff(a: &Array3<f64>, b: &Array3<f64>) -> (f64, f64) {
    let mut diff = 0.0f64;
    let mut scale = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x.is_nan(), y.is_nan(), "NaN outside the mask in one and not the other");
        if x.is_finite() {
            diff = diff.max((x - y).abs());
            scale = scale.max(y.abs());
        }
    }
    (diff, scale)
}
