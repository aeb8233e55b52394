//! A separable mirror surface over a banded profile, and its transpose.
//!
//! The mirror's phase on an S x S lattice is F C Fᵀ, F (S x N) the one-dimensional influence
//! profile of N actuator columns at S lattice samples, C (N x N) the commands. F is banded:
//! a sample sees only the actuators within the profile's support (7 of 65 for a Gaussian of
//! coupling 0.35 at N = 65), so the surface costs S w (N + S) multiply-adds with w the band's
//! width instead of the dense S N (N + S) (1.8 M against 17 M at S = 513): why this is written
//! by hand (BLAS has no banded-times-dense product; scipy's sparse-times-dense one is slower
//! than the dense BLAS product at these sizes).
//!
//! * `Band::from_dense` finds each row's band (the first and last nonzero) once.
//! * `residual`: rho = screen - F C Fᵀ, with Σ p, Σ p rho, Σ p rho², Σ p screen, Σ p screen²
//!   over pupil weights p accumulated in the same pass (the loop's two piston-removed rms).
//! * `project`: Fᵀ X F for a lattice screen X (the right-hand side of the mirror's
//!   least-squares fit on the lattice).
//!
//! Rows of the output are shared by two threads from `SURFACE_PARALLEL_MIN` samples.

use crate::core::error::{Result, WfError};
use crate::core::par::both;

/// The mirror's surface kernel (control/surface.rs) shares its output rows between two threads
/// from this many lattice samples (a 256 x 256 lattice; below it a pass is ~100 µs or less).
pub const SURFACE_PARALLEL_MIN: usize = 1 << 16;

/// F (rows x cols) as one band per row: row k's nonzeros lie in columns start[k] .. start[k] + width.
pub struct Band {
    rows: usize,
    cols: usize,
    width: usize,
    start: Vec<usize>,
    weights: Vec<f64>, // rows x width
}

impl Band {
    /// The band of a dense row-major matrix (rows x cols).
    pub fn from_dense(f: &[f64], rows: usize, cols: usize) -> Result<Band> {
        if f.len() != rows * cols || cols == 0 {
            return Err(WfError::shape("profile", format!("({rows}, {cols}) values"), format!("{}", f.len())));
        }
        if f.iter().any(|v| !v.is_finite()) {
            return Err(WfError::invalid("profile", "finite values", "NaN or infinite values"));
        }
        let spans: Vec<(usize, usize)> = (0..rows)
            .map(|k| {
                let row = &f[k * cols..(k + 1) * cols];
                let first = row.iter().position(|&v| v != 0.0).unwrap_or(0);
                let last = row.iter().rposition(|&v| v != 0.0).unwrap_or(0);
                (first, last.max(first))
            })
            .collect();
        let width = spans.iter().map(|(a, b)| b - a + 1).max().unwrap_or(1).min(cols);
        let mut start = Vec::with_capacity(rows);
        let mut weights = vec![0.0; rows * width];
        for (k, &(first, _)) in spans.iter().enumerate() {
            let s = first.min(cols - width); // keep the band inside the matrix
            start.push(s);
            weights[k * width..(k + 1) * width].copy_from_slice(&f[k * cols + s..k * cols + s + width]);
        }
        Ok(Band { rows, cols, width, start, weights })
    }

    /// Lattice samples (rows of F).
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Actuator columns (columns of F).
    pub fn cols(&self) -> usize {
        self.cols
    }
}

/// Pupil-weighted sums of a residual and of the screen it came from.
#[derive(Clone, Copy, Default, Debug, PartialEq)]
pub struct Sums {
    pub weight: f64,
    pub residual: f64,
    pub residual_squared: f64,
    pub screen: f64,
    pub screen_squared: f64,
}

impl Sums {
    fn add(self, o: Sums) -> Sums {
        Sums {
            weight: self.weight + o.weight,
            residual: self.residual + o.residual,
            residual_squared: self.residual_squared + o.residual_squared,
            screen: self.screen + o.screen,
            screen_squared: self.screen_squared + o.screen_squared,
        }
    }

    /// The piston-removed rms of the residual and of the screen over the pupil; NaN where a
    /// value was not finite (f64::max would take 0 for NaN: a NaN screen would score 0).
    pub fn rms(&self) -> (f64, f64) {
        let w = self.weight.max(f64::MIN_POSITIVE);
        let spread = |s: f64, s2: f64| {
            let variance = s2 / w - (s / w) * (s / w);
            if variance.is_nan() { f64::NAN } else { variance.max(0.0).sqrt() }
        };
        (spread(self.residual, self.residual_squared), spread(self.screen, self.screen_squared))
    }
}

/// rho = screen - F C Fᵀ (all S x S row-major; C is N x N), with the pupil-weighted sums.
pub fn residual(band: &Band, commands: &[f64], screen: &[f64], pupil: &[f64], out: &mut [f64]) -> Result<Sums> {
    let (s, n, w) = (band.rows, band.cols, band.width);
    if commands.len() != n * n || screen.len() != s * s || pupil.len() != s * s || out.len() != s * s {
        return Err(WfError::shape("commands, screen, pupil, out", format!("({n}, {n}) and ({s}, {s})"), "other"));
    }
    // T = C Fᵀ (N x S): T[i, k] = Σ_t F[k, start_k + t] C[i, start_k + t].
    let mut t = vec![0.0; n * s];
    for i in 0..n {
        let c = &commands[i * n..(i + 1) * n];
        let row = &mut t[i * s..(i + 1) * s];
        for (k, v) in row.iter_mut().enumerate() {
            let (a, f) = (band.start[k], &band.weights[k * w..(k + 1) * w]);
            *v = f.iter().zip(&c[a..a + w]).map(|(x, y)| x * y).sum();
        }
    }
    // rho[k', :] = screen[k', :] - Σ_t F[k', start + t] T[start + t, :], row by row.
    let rows = |first: usize, out: &mut [f64]| -> Sums {
        let mut sums = Sums::default();
        for (r, o) in out.chunks_exact_mut(s).enumerate() {
            let k = first + r;
            o.copy_from_slice(&screen[k * s..(k + 1) * s]);
            let (a, f) = (band.start[k], &band.weights[k * w..(k + 1) * w]);
            for (tt, &weight) in f.iter().enumerate() {
                if weight != 0.0 {
                    let src = &t[(a + tt) * s..(a + tt + 1) * s];
                    o.iter_mut().zip(src).for_each(|(x, y)| *x -= weight * y);
                }
            }
            let (p, sc) = (&pupil[k * s..(k + 1) * s], &screen[k * s..(k + 1) * s]);
            for ((&pw, &x), &y) in p.iter().zip(o.iter()).zip(sc) {
                sums.weight += pw;
                sums.residual += pw * x;
                sums.residual_squared += pw * x * x;
                sums.screen += pw * y;
                sums.screen_squared += pw * y * y;
            }
        }
        sums
    };
    if s * s < SURFACE_PARALLEL_MIN {
        return Ok(rows(0, out));
    }
    let half = s / 2;
    let (top, bottom) = out.split_at_mut(half * s);
    let (mut a, mut b) = (Sums::default(), Sums::default());
    both(|| a = rows(0, top), || b = rows(half, bottom));
    Ok(a.add(b))
}

/// Fᵀ X F (N x N) of a lattice screen X (S x S row-major).
pub fn project(band: &Band, screen: &[f64], out: &mut [f64]) -> Result<()> {
    let (s, n, w) = (band.rows, band.cols, band.width);
    if screen.len() != s * s || out.len() != n * n {
        return Err(WfError::shape("screen, out", format!("({s}, {s}) and ({n}, {n})"), "other"));
    }
    // U = X F (S x N): U[k, start_k' + t] += X[k, k'] F[k', start_k' + t].
    let mut u = vec![0.0; s * n];
    for k in 0..s {
        let x = &screen[k * s..(k + 1) * s];
        let row = &mut u[k * n..(k + 1) * n];
        for (kk, &v) in x.iter().enumerate() {
            if v != 0.0 {
                let (a, f) = (band.start[kk], &band.weights[kk * w..(kk + 1) * w]);
                row[a..a + w].iter_mut().zip(f).for_each(|(r, &fw)| *r += v * fw);
            }
        }
    }
    // out = Fᵀ U: out[start_k + t, :] += F[k, start_k + t] U[k, :].
    out.fill(0.0);
    for k in 0..s {
        let (a, f) = (band.start[k], &band.weights[k * w..(k + 1) * w]);
        let src = &u[k * n..(k + 1) * n];
        for (tt, &fw) in f.iter().enumerate() {
            if fw != 0.0 {
                out[(a + tt) * n..(a + tt + 1) * n].iter_mut().zip(src).for_each(|(o, &y)| *o += fw * y);
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dense(s: usize, n: usize) -> Vec<f64> {
        let mut f = vec![0.0; s * n];
        for k in 0..s {
            for j in 0..n {
                let u = k as f64 / 4.0 - (j as f64 + 0.5);
                let v = (0.35f64.ln() * u * u).exp();
                f[k * n + j] = if v >= 1e-5 { v } else { 0.0 };
            }
        }
        f
    }

    #[test]
    fn residual_and_projection_equal_the_dense_products() {
        let (s, n) = (4 * 9 + 1, 9);
        let f = dense(s, n);
        let band = Band::from_dense(&f, s, n).unwrap();
        let c: Vec<f64> = (0..n * n).map(|i| ((i * 37) % 11) as f64 - 5.0).collect();
        let screen: Vec<f64> = (0..s * s).map(|i| ((i * 13) % 7) as f64 * 0.1).collect();
        let pupil: Vec<f64> = (0..s * s).map(|i| ((i % s) > 3) as u8 as f64).collect();
        let mut out = vec![0.0; s * s];
        let sums = residual(&band, &c, &screen, &pupil, &mut out).unwrap();
        let (mut sw, mut sr) = (0.0, 0.0);
        for a in 0..s {
            for b in 0..s {
                let mut surface = 0.0;
                for i in 0..n {
                    for j in 0..n {
                        surface += f[a * n + i] * c[i * n + j] * f[b * n + j];
                    }
                }
                let want = screen[a * s + b] - surface;
                assert!((out[a * s + b] - want).abs() < 1e-12, "{a} {b}");
                sw += pupil[a * s + b];
                sr += pupil[a * s + b] * want;
            }
        }
        assert!((sums.weight - sw).abs() < 1e-9 && (sums.residual - sr).abs() < 1e-9);
        let mut nan_screen = screen.clone();
        nan_screen[s * (s / 2) + s / 2] = f64::NAN;
        let (rho, turbulence) = residual(&band, &c, &nan_screen, &pupil, &mut out).unwrap().rms();
        assert!(rho.is_nan() && turbulence.is_nan(), "a NaN screen scores NaN, not 0");
        // The projection's brute force: the same nested loops over the other contraction
        // (declared boilerplate of the two reference products).
        let mut p = vec![0.0; n * n];
        project(&band, &screen, &mut p).unwrap();
        for i in 0..n {
            for j in 0..n {
                let mut want = 0.0;
                for a in 0..s {
                    for b in 0..s {
                        want += f[a * n + i] * screen[a * s + b] * f[b * n + j];
                    }
                }
                assert!((p[i * n + j] - want).abs() < 1e-10);
            }
        }
    }
}
