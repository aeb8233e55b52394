//! The Fourier filters: each geometry's periodic model and the least-squares inverse of it.
//!
//! The slopes are laid on a P x P periodic grid (P = N, or 2N for `Mirror`), one complex
//! buffer holding `x-slopes + i y-slopes`, transformed once, filtered, and transformed back.
//! With u = 2π kx/P, v = 2π ky/P and the periodic model Ŝx = Gx Φ̂ / h, Ŝy = Gy Φ̂ / h,
//! the least-squares estimate is
//!
//! ```text
//! Φ̂ = h (conj(Gx) Ŝx + conj(Gy) Ŝy) / (|Gx|² + |Gy|²),   0 where the denominator is 0.
//! ```
//!
//! * Hudgin (eq. 2): Gx = e^{iu} - 1, Gy = e^{iv} - 1; |G|² = 4 sin²(u/2) + 4 sin²(v/2):
//!   the paper's eq. 7.
//! * Fried (eq. 1): a cell slope averages two edge differences, so
//!   Gx = (e^{iu} - 1)(1 + e^{iv}) / 2 and Gy = (e^{iv} - 1)(1 + e^{iu}) / 2, giving
//!   |Gx|² + |Gy|² = 4 [sin²(u/2) cos²(v/2) + sin²(v/2) cos²(u/2)], zero at (0, 0) and at the
//!   waffle frequency (P/2, P/2). This is the filter of Poyneer, Gavel & Brase, JOSA A 19,
//!   2100 (2002). The paper's printed eq. 8 pairs conj(e^{iu} - 1) with (e^{iv} + 1) instead
//!   of its conjugate and has 2 where 4 belongs, so it does not invert eq. 1 (a test shows it).
//! * Fried with `Filter::ModifiedHudgin` (Poyneer, Gavel & Brase 2002; FTR's `mod_hud`):
//!   a Fried x-slope is taken as the Hudgin difference half a pitch below the cell's top
//!   row, Gx = e^{iv/2} (e^{iu} - 1), Gy = e^{iu/2} (e^{iv} - 1), with u, v taken in
//!   [-π, π) and Gx zeroed on the row v = -π, Gy on the column u = -π (there e^{iv/2} has
//!   no Hermitian partner; zeroing keeps the phase real). |Gx|² + |Gy|² is Hudgin's: it
//!   vanishes only at (0, 0) and, through the zeroing, at waffle, so near-waffle noise is
//!   not amplified as the least-squares Fried filter's 1/|G| does. The price is a model
//!   error (the half-pitch shift is exact only for band-limited phase), measured in the
//!   tests and docs/guide.md.
//! * Southwell (eq. 3, `Periodic`): the averaged relation (Ŝx (1 + e^{iu}) / 2 = (e^{iu} - 1) Φ̂ / h)
//!   is a least-squares problem with a = e^{iu} - 1 and d = (1 + e^{iu}) / 2; its normal
//!   equations give Φ̂ = h (conj(ax) dx Ŝx + conj(ay) dy Ŝy) / (|ax|² + |ay|²), i.e.
//!   Φ̂ = -i h (sin u Ŝx + sin v Ŝy) / (4 sin²(u/2) + 4 sin²(v/2)).
//!   For the other boundaries Southwell slopes are first averaged into the edge differences
//!   of eq. 3's left side, (s[c] + s[c+1]) / 2, and solved as Hudgin: exactly the least-squares
//!   problem `LeastSquares` solves.

use crate::core::error::{Result, try_filled};
use crate::fourier::wiener::{self, SlopeLayout, Wiener};
use rustfft::num_complex::Complex64;
use std::f64::consts::PI;

/// Transfer functions on the torus: the geometry's forward model (the plan's extension,
/// Gerchberg's model slopes), or the model the filter inverts.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub(super) enum Model {
    Hudgin,
    Fried,
    /// Southwell's averaged relation solved directly (periodic boundary only).
    Southwell,
    /// Fried slopes as half-pitch-shifted Hudgin differences (filter only).
    ModifiedHudgin,
}

fn cis(t: f64) -> Complex64 {
    Complex64::new(t.cos(), t.sin())
}

/// The frequency 2π k / P in [-π, π) (numpy's fftfreq times 2π).
pub(super) fn centred(k: usize, p: usize) -> f64 {
    let k = if 2 * k >= p { k as f64 - p as f64 } else { k as f64 };
    2.0 * PI * k / p as f64
}

/// Gx, Gy of a torus model at grid frequency (kx, ky) on a P-torus.
pub(super) fn transfer(model: Model, kx: usize, ky: usize, p: usize) -> (Complex64, Complex64) {
    let (u, v) = (2.0 * PI * kx as f64 / p as f64, 2.0 * PI * ky as f64 / p as f64);
    let one = Complex64::new(1.0, 0.0);
    match model {
        Model::Hudgin | Model::Southwell => (cis(u) - one, cis(v) - one),
        Model::Fried => ((cis(u) - one) * (one + cis(v)) * 0.5, (cis(v) - one) * (one + cis(u)) * 0.5),
        Model::ModifiedHudgin => {
            let (u, v) = (centred(kx, p), centred(ky, p));
            let nyquist = |k: usize| p.is_multiple_of(2) && 2 * k == p;
            let zero = Complex64::new(0.0, 0.0);
            let gx = if nyquist(ky) { zero } else { cis(v / 2.0) * (cis(u) - one) };
            let gy = if nyquist(kx) { zero } else { cis(u / 2.0) * (cis(v) - one) };
            (gx, gy)
        }
    }
}

/// The spectrum's filters (Fa, Fb) = ((Fx - i Fy), (Fx + i Fy)) / (2 P²) on the P x P grid,
/// `[kx][ky]`: the least-squares inverse of `inverted`, or the Wiener filter (made exactly
/// Hermitian, as a real phase needs).
pub(super) fn spectrum_filters(
    inverted: Model,
    wiener: Option<&Wiener>,
    layout: SlopeLayout,
    p: usize,
    h: f64,
) -> Result<(Vec<Complex64>, Vec<Complex64>)> {
    let scale = 1.0 / (p * p) as f64;
    let zero = Complex64::default();
    let i = Complex64::new(0.0, 1.0);
    let mut f = try_filled(p * p, [zero; 2], "the Fourier filters")?;
    for kx in 0..p {
        for ky in 0..p {
            f[kx * p + ky] = match wiener {
                None => filters(inverted, kx, ky, p, h).into(),
                Some(w) => {
                    let (fx, fy) = (centred(kx, p) / (2.0 * PI * h), centred(ky, p) / (2.0 * PI * h));
                    let (gx, gy) = transfer(inverted, kx, ky, p);
                    wiener::filter(w, layout, fx, fy, h, [gx, gy])
                }
            };
        }
    }
    if wiener.is_some() {
        for kx in 0..p {
            for ky in 0..p {
                let (a, b) = (kx * p + ky, ((p - kx) % p) * p + (p - ky) % p);
                if a < b {
                    let sym = |u: Complex64, v: Complex64| (u + v.conj()) * 0.5;
                    let fa_ = [sym(f[a][0], f[b][0]), sym(f[a][1], f[b][1])];
                    f[b] = [fa_[0].conj(), fa_[1].conj()];
                    f[a] = fa_;
                } else if a == b {
                    f[a] = [Complex64::new(f[a][0].re, 0.0), Complex64::new(f[a][1].re, 0.0)];
                }
            }
        }
    }
    let mut fa = try_filled(p * p, zero, "the Fourier filters")?;
    let mut fb = try_filled(p * p, zero, "the Fourier filters")?;
    for (idx, [fx, fy]) in f.into_iter().enumerate() {
        fa[idx] = (fx - i * fy) * (0.5 * scale);
        fb[idx] = (fx + i * fy) * (0.5 * scale);
    }
    Ok((fa, fb))
}

/// Gerchberg's iteration filters: the least-squares filters (those of the spectrum, or the
/// least-squares inverse when the last pass is Wiener's) times the model slopes
/// (Gx + i Gy) / h, multiplied once here instead of over the spectrum every iteration.
pub(super) fn gerchberg_filters(
    model: Model,
    inverted: Model,
    wiener: bool,
    fa: &[Complex64],
    fb: &[Complex64],
    p: usize,
    h: f64,
) -> Result<(Vec<Complex64>, Vec<Complex64>)> {
    let (scale, zero, i) = (1.0 / (p * p) as f64, Complex64::default(), Complex64::new(0.0, 1.0));
    let (mut la, mut lb) =
        (try_filled(p * p, zero, "the Fourier filters")?, try_filled(p * p, zero, "the Fourier filters")?);
    for kx in 0..p {
        for ky in 0..p {
            let idx = kx * p + ky;
            let (a, b) = if wiener {
                let (fx, fy) = filters(inverted, kx, ky, p, h);
                ((fx - i * fy) * (0.5 * scale), (fx + i * fy) * (0.5 * scale))
            } else {
                (fa[idx], fb[idx])
            };
            let (gx, gy) = transfer(model, kx, ky, p);
            let model_slopes = (gx + i * gy) / h;
            (la[idx], lb[idx]) = (a * model_slopes, b * model_slopes);
        }
    }
    Ok((la, lb))
}

/// |G|² below this is a mode no slope sees (piston, Fried's waffle): its filter is 0. A seen
/// mode next to an unseen one has |G|² of about (2π/P)² (3.7e-8 at the largest P, 2 MAX_N);
/// an unseen one is 0 up to rounding.
const UNSEEN_DENOMINATOR: f64 = 1e-12;

/// The filters Fx, Fy with Φ̂ = Fx Ŝx + Fy Ŝy (pitch h, no 1/P²) of the model the filter
/// inverts.
pub(super) fn filters(model: Model, kx: usize, ky: usize, p: usize, h: f64) -> (Complex64, Complex64) {
    let (gx, gy) = transfer(model, kx, ky, p);
    let den = gx.norm_sqr() + gy.norm_sqr();
    if den < UNSEEN_DENOMINATOR {
        return (Complex64::new(0.0, 0.0), Complex64::new(0.0, 0.0));
    }
    match model {
        Model::Southwell => {
            let (u, v) = (2.0 * PI * kx as f64 / p as f64, 2.0 * PI * ky as f64 / p as f64);
            let one = Complex64::new(1.0, 0.0);
            let (dx, dy) = ((one + cis(u)) * 0.5, (one + cis(v)) * 0.5);
            (gx.conj() * dx * (h / den), gy.conj() * dy * (h / den))
        }
        _ => (gx.conj() * (h / den), gy.conj() * (h / den)),
    }
}
