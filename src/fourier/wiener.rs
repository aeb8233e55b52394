//! Wiener (minimum-variance) Fourier filters: the estimate of the phase at the grid points
//! from slopes, per spatial frequency, for von Kármán turbulence and white slope noise.
//!
//! Spectra on the P x P torus of pitch h, frequency f (cycles/m, taken in [-1/2h, 1/2h)):
//! the sampled phase has the discrete spectrum Σ_m W(f + m/h) / h² (W the von Kármán PSD
//! 0.023 r0^(-5/3) (|f|² + 1/L0²)^(-11/6), rad² m²; m the aliases), white noise of standard
//! deviation σ per slope has σ². A slope's response to the phase e^{2πi f·x} is g(f) e^{2πi f·x}
//! at the slope's torus point. With the data vector s = (sx, sy) at one frequency, the Wiener
//! estimate is Φ̂ = c Σ⁻¹ ŝ with
//!
//! ```text
//! c = Σ_m W_m g_mᴴ / h²                  (phase-slope cross-spectrum, 1 x 2)
//! Σ = Σ_m W_m g_m g_mᴴ / h² + σ² diag(|d_x|², |d_y|²)   (slope spectrum, 2 x 2)
//! ```
//!
//! * `aliasing = false` (the periodic point model): one term, g = G / h with G the model's
//!   transfer function (fourier.rs), and W at f itself: Φ̂ = h conj(G) ŝ / (|G|² + h⁴σ²/W(f))
//!   for d = 1, the least-squares filter regularised by noise over signal.
//! * `aliasing = true` (Correia & Teixeira, JOSA A 31, 2763 (2014)): the lenslets' own
//!   response, the mean gradient over an h x h square centred at the lenslet,
//!   g_x(f) = 2πi f_x sinc(f_x h) sinc(f_y h) e^{2πi f·δ h} (δ the lenslet centre from the
//!   slope's torus point: Fried (½, ½); Hudgin x (½, 0), y (0, ½); Southwell (0, 0)), summed
//!   over the aliases |m_x|, |m_y| <= `ALIASES`: the high frequencies a lenslet folds into the
//!   measured band are modelled, not mistaken for low ones.
//!
//! Southwell slopes laid as edge averages (E = (s[c] + s[c+1]) / 2, every boundary but
//! periodic) respond with d(f) g(f), d_x = (1 + e^{2πi f_x h}) / 2, and carry the noise
//! σ²|d|²; on the periodic Southwell torus the raw slopes are used, and the point model's
//! G = a / d is handled as the edge form times d (no division by d, which vanishes at
//! Nyquist). With σ = 0 and the point model the filter is the least-squares one.
//! The filters are made Hermitian (F(-f) = conj F(f)) by averaging F(f) with conj F(-f),
//! which changes only the Nyquist lines, where the alias window is not symmetric.

use crate::core::names::Kind;
use rustfft::num_complex::Complex64;
use std::f64::consts::PI;

/// Aliases summed on each side of the measured band (the terms fall as |f|^(-11/3)).
pub const ALIASES: i32 = 4;

/// What the Wiener filter knows: the turbulence, the noise, and the sensor model.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Wiener {
    /// Fried parameter and outer scale (metres; L0 = inf for Kolmogorov).
    pub r0: f64,
    pub l0: f64,
    /// Slope-noise standard deviation, rad per metre.
    pub noise: f64,
    /// Model the lenslets' averaging and aliasing (true) or the periodic point model.
    pub aliasing: bool,
}

/// How the slopes sit on the torus.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SlopeLayout {
    /// The geometry's own slopes (Fried cells, Hudgin edges, Southwell points).
    Raw(Kind),
    /// Southwell slopes averaged onto the edges between points.
    SouthwellEdges,
}

fn cis(t: f64) -> Complex64 {
    Complex64::new(t.cos(), t.sin())
}

fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-12 { 1.0 } else { (PI * x).sin() / (PI * x) }
}

/// Von Kármán phase PSD (rad² m²) at frequency (fx, fy), cycles/m.
pub fn von_karman_psd(fx: f64, fy: f64, r0: f64, l0: f64) -> f64 {
    let f2 = fx * fx + fy * fy + if l0.is_finite() { 1.0 / (l0 * l0) } else { 0.0 };
    if f2 == 0.0 { f64::INFINITY } else { 0.023 * r0.powf(-5.0 / 3.0) * f2.powf(-11.0 / 6.0) }
}

/// The lenslets' mean-gradient response (rad/m per rad of phase) at (fx, fy).
fn lenslet_response(layout: SlopeLayout, fx: f64, fy: f64, h: f64) -> [Complex64; 2] {
    let i2pi = Complex64::new(0.0, 2.0 * PI);
    let s = sinc(fx * h) * sinc(fy * h);
    let shift = |dx: f64, dy: f64| cis(2.0 * PI * (fx * dx + fy * dy) * h);
    let (sx_centre, sy_centre) = match layout {
        SlopeLayout::Raw(Kind::Fried) => ((0.5, 0.5), (0.5, 0.5)),
        SlopeLayout::Raw(Kind::Hudgin) => ((0.5, 0.0), (0.0, 0.5)),
        SlopeLayout::Raw(Kind::Southwell) | SlopeLayout::SouthwellEdges => ((0.0, 0.0), (0.0, 0.0)),
    };
    let mut g = [i2pi * fx * s * shift(sx_centre.0, sx_centre.1), i2pi * fy * s * shift(sy_centre.0, sy_centre.1)];
    if layout == SlopeLayout::SouthwellEdges {
        let d = averaging(fx, fy, h);
        g = [g[0] * d[0], g[1] * d[1]];
    }
    g
}

/// The edge averages' response, (1 + e^{2πi f h}) / 2 along each axis.
fn averaging(fx: f64, fy: f64, h: f64) -> [Complex64; 2] {
    let one = Complex64::new(1.0, 0.0);
    [(one + cis(2.0 * PI * fx * h)) * 0.5, (one + cis(2.0 * PI * fy * h)) * 0.5]
}

/// F = (Fx, Fy) with Φ̂ = Fx ŝx + Fy ŝy at frequency (fx, fy) (cycles/m, centred). `model`:
/// the point model's transfer (Gx, Gy) there (used when `aliasing` is false; for the raw
/// Southwell layout the edge form `a`, whose data are d ŝ).
pub fn filter(w: &Wiener, layout: SlopeLayout, fx: f64, fy: f64, h: f64, model: [Complex64; 2]) -> [Complex64; 2] {
    let zero = Complex64::new(0.0, 0.0);
    if fx == 0.0 && fy == 0.0 {
        return [zero, zero]; // piston: removed anyway
    }
    let raw_southwell = layout == SlopeLayout::Raw(Kind::Southwell);
    let d = if layout == SlopeLayout::SouthwellEdges || (raw_southwell && !w.aliasing) {
        averaging(fx, fy, h)
    } else {
        [Complex64::new(1.0, 0.0); 2]
    };
    let sigma2 = w.noise * w.noise;
    let noise = [sigma2 * d[0].norm_sqr(), sigma2 * d[1].norm_sqr()];
    let f = if !w.aliasing {
        // One term: Woodbury, F_c = (conj g_c / n_c) / (Σ_c |g_c|² / n_c + h² / W).
        let g = [model[0] / h, model[1] / h];
        let psd = von_karman_psd(fx, fy, w.r0, w.l0);
        if sigma2 == 0.0 {
            let den = g[0].norm_sqr() + g[1].norm_sqr();
            if den < 1e-300 {
                return [zero, zero];
            }
            [g[0].conj() / den, g[1].conj() / den]
        } else {
            let n = [noise[0].max(1e-300 * sigma2), noise[1].max(1e-300 * sigma2)];
            let den = g[0].norm_sqr() / n[0] + g[1].norm_sqr() / n[1] + h * h / psd;
            [g[0].conj() / (n[0] * den), g[1].conj() / (n[1] * den)]
        }
    } else {
        let (mut c, mut s, mut scale) = ([zero; 2], [[zero; 2]; 2], 0.0);
        for mx in -ALIASES..=ALIASES {
            for my in -ALIASES..=ALIASES {
                let (ax, ay) = (fx + mx as f64 / h, fy + my as f64 / h);
                let psd = von_karman_psd(ax, ay, w.r0, w.l0) / (h * h);
                let g = lenslet_response(layout, ax, ay, h);
                let raw = (2.0 * PI) * (2.0 * PI) * (ax * ax + ay * ay) * (sinc(ax * h) * sinc(ay * h)).powi(2);
                scale += psd * raw;
                for a in 0..2 {
                    c[a] += g[a].conj() * psd;
                    for b in 0..2 {
                        s[a][b] += g[a] * g[b].conj() * psd;
                    }
                }
            }
        }
        // A component the data do not see (d = 0 on an edge average's Nyquist line, no
        // noise) leaves Σ singular: a jitter of 1e-12 of the lenslets' own signal there (not
        // of Σ, which d may have zeroed) keeps it out of the estimate.
        let jitter = 1e-12 * scale;
        s[0][0] += noise[0] + jitter;
        s[1][1] += noise[1] + jitter;
        let det = s[0][0] * s[1][1] - s[0][1] * s[1][0];
        if det.norm() < 1e-300 {
            return [zero, zero];
        }
        // F = c Σ⁻¹ (a row vector times the inverse of the 2 x 2).
        [(c[0] * s[1][1] - c[1] * s[1][0]) / det, (c[1] * s[0][0] - c[0] * s[0][1]) / det]
    };
    if raw_southwell && !w.aliasing { [f[0] * d[0], f[1] * d[1]] } else { f }
}
