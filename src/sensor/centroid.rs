//! Centroids of Shack-Hartmann spots: camera frames (F, H, W) cut into lenslet boxes of
//! p x p pixels, one centroid (cx, cy) per box, in pixels from the box's geometric centre.
//!
//! Pixel convention (the DESIGN's): rows are y (axis 0), columns x (axis 1); in a box of p
//! pixels pixel k's centre is at k and the box centre at (p - 1)/2, so a spot centred on the
//! box gives (0, 0) and one centred on pixel k gives k - (p - 1)/2.
//!
//! Methods (I is the box's pixel values, k the pixel coordinate):
//! - cog: Σ k I / Σ I.
//! - tcog: T = threshold x the box's peak; I' = max(I - T, 0); the CoG of I'. Subtracting T
//!   (rather than only zeroing pixels below it) removes the pull a uniform background
//!   gives the CoG towards the box centre once T is above the background.
//! - wcog: the CoG of w I with a Gaussian weight w of FWHM `fwhm` pixels centred on the
//!   current estimate (started at the cog), iterated until it moves less than
//!   `WCOG_TOLERANCE` (at most `WCOG_ITERATIONS` times). For a spot symmetric about its
//!   centre the centre is a fixed point, so the iteration is unbiased there; the weight cuts
//!   the noise of the faint wings.
//! - brightest: the CoG inside a `window` x `window` pixel window around the brightest pixel
//!   (the window kept inside the box).
//! - correlation: C(d) = Σ_k I(k) T(k - d) with the template T (zero outside its box) at
//!   integer shifts d, climbed from the cog's shift to the local maximum, then a sub-pixel
//!   fit through the peak and its two neighbours on each axis: a Gaussian (a parabola through
//!   ln C; exact for Gaussian correlation peaks) where the three values are positive, else a
//!   parabola through C. The result is the template's own cog plus the shift, so a template
//!   centred in its box gives positions from the box centre like the other methods, and
//!   templates cut from a reference frame give the reference's centroids back for it.
//!
//! A box with no flux (Σ I ≤ 0, or a non-finite pixel), or whose centroid falls outside the
//! box (possible only with negative pixels, e.g. dark-subtracted noise: a centre of gravity
//! of mixed signs can lie anywhere), gets NaN for both coordinates and is counted; the
//! caller reports the count and why.
//!
//! Why hand-written: no Rust crate centroids lenslet boxes, and numpy's reshape-and-sum
//! reads the frame several times; here cog and tcog stream each lenslet row of the frame
//! once (per-column running sums, vectorisable), and the per-box methods work on one box
//! held in cache.

use crate::core::error::{Result, WfError};
use crate::core::names::CentroidMethod;
use crate::core::par::{self, Stop};
use std::sync::atomic::{AtomicUsize, Ordering};

/// Centroiding splits the lenslet rows of a stack over the threads from this many pixels
/// (a 256 x 256 frame; a pass over it is ~20 µs, a worker's wake-up a few µs).
pub const CENTROID_PARALLEL_MIN: usize = 1 << 16;

/// Weighted CoG: at most this many re-centrings of the weight, stopping once the
/// estimate moves less than `WCOG_TOLERANCE` pixels.
pub const WCOG_ITERATIONS: usize = 50;
pub const WCOG_TOLERANCE: f64 = 1e-7;

/// A camera pixel type: frames come as float64, float32, uint16 or uint8. `Sum` is what the
/// streaming CoG adds them up in over one lenslet row (p frame rows): float32 for the narrow
/// types (exact for integers below 2²⁴, 1e-7 relative for float32; twice the SIMD lanes of
/// float64), float64 for float64 frames. The boxes' totals are then formed in float64.
pub trait Pixel: Copy + Send + Sync {
    type Sum: Sum;
    fn value(self) -> f64;
    fn sum_value(self) -> Self::Sum;
}

/// The streaming CoG's column accumulator (f32 or f64).
pub trait Sum:
    Copy + PartialOrd + std::ops::AddAssign + std::ops::Sub<Output = Self> + std::ops::Mul<Output = Self>
{
    const ZERO: Self;
    fn from_f64(v: f64) -> Self;
    fn to_f64(self) -> f64;
    fn is_nan(self) -> bool;
}

macro_rules! sum {
    ($t:ty) => {
        impl Sum for $t {
            const ZERO: $t = 0.0;
            #[inline(always)]
            fn from_f64(v: f64) -> $t {
                v as $t
            }
            #[inline(always)]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn is_nan(self) -> bool {
                <$t>::is_nan(self)
            }
        }
    };
}
sum!(f64);
sum!(f32);

macro_rules! pixel {
    ($t:ty, $sum:ty) => {
        impl Pixel for $t {
            type Sum = $sum;
            #[inline(always)]
            fn value(self) -> f64 {
                self as f64
            }
            #[inline(always)]
            fn sum_value(self) -> $sum {
                self as $sum
            }
        }
    };
}
pixel!(f64, f64);
pixel!(f32, f32);
pixel!(u16, f32);
pixel!(u8, f32);

/// A centroiding method with its parameters.
#[derive(Clone, Debug, PartialEq)]
pub enum Centroider {
    Cog,
    /// `threshold`: a fraction of each box's peak, 0 <= threshold < 1.
    Tcog {
        threshold: f64,
    },
    /// `fwhm`: the Gaussian weight's full width at half maximum, pixels.
    Wcog {
        fwhm: f64,
    },
    /// `window`: pixels per side of the window, 1 <= window <= p.
    Brightest {
        window: usize,
    },
    /// `templates`: one p x p template (row-major), or one per lenslet (Ny * Nx of them, in
    /// row-major lenslet order).
    Correlation {
        templates: Vec<f64>,
    },
}

impl Centroider {
    pub fn method(&self) -> CentroidMethod {
        match self {
            Centroider::Cog => CentroidMethod::Cog,
            Centroider::Tcog { .. } => CentroidMethod::Tcog,
            Centroider::Wcog { .. } => CentroidMethod::Wcog,
            Centroider::Brightest { .. } => CentroidMethod::Brightest,
            Centroider::Correlation { .. } => CentroidMethod::Correlation,
        }
    }
}

/// Frames (F, H, W), C order, cut into p x p lenslet boxes.
#[derive(Clone, Copy, Debug)]
pub struct BoxLayout {
    pub frames: usize,
    pub height: usize,
    pub width: usize,
    pub p: usize,
}

impl BoxLayout {
    /// Checks that H and W are multiples of p (p >= 1).
    pub fn new(frames: usize, height: usize, width: usize, p: usize) -> Result<BoxLayout> {
        if p == 0 {
            return Err(WfError::invalid("lenslet_pixels", "an integer >= 1", "0"));
        }
        if !height.is_multiple_of(p) || !width.is_multiple_of(p) || height == 0 || width == 0 {
            return Err(WfError::shape(
                "frames",
                format!("(..., rows, cols) with rows and cols multiples of lenslet_pixels = {p}"),
                format!("a frame of {height} x {width} pixels"),
            ));
        }
        Ok(BoxLayout { frames, height, width, p })
    }

    /// Lenslet rows and columns (Ny, Nx).
    pub fn lenslets(&self) -> (usize, usize) {
        (self.height / self.p, self.width / self.p)
    }
}

/// Centroids of every box of every frame into `cx`, `cy` (F * Ny * Nx each, row-major),
/// in pixels from the box centres. Returns the number of boxes with no flux (NaN).
pub fn centroids<T: Pixel>(
    data: &[T],
    layout: BoxLayout,
    method: &Centroider,
    cx: &mut [f64],
    cy: &mut [f64],
    stop: Stop,
) -> Result<usize> {
    let BoxLayout { frames, height, width, p } = layout;
    let (ny, nx) = layout.lenslets();
    assert_eq!(data.len(), frames * height * width, "frames");
    assert!(cx.len() == frames * ny * nx && cy.len() == cx.len(), "outputs");
    check_method(method, p, ny * nx)?;
    let empty = AtomicUsize::new(0);
    let threads = par::threads_for(data.len(), CENTROID_PARALLEL_MIN, frames * ny);
    let rows = cx.chunks_mut(nx).zip(cy.chunks_mut(nx)).enumerate();
    par::for_each(rows, threads, stop, |(i, (rx, ry))| {
        let (f, ly) = (i / ny, i % ny);
        let band = &data[(f * height + ly * p) * width..][..p * width];
        let n = match method {
            Centroider::Cog => band_cog(band, width, p, None, rx, ry),
            Centroider::Tcog { threshold } => band_cog(band, width, p, Some(*threshold), rx, ry),
            _ => band_boxes(band, width, p, ly * nx, method, rx, ry),
        };
        empty.fetch_add(n, Ordering::Relaxed);
        Ok(())
    })?;
    Ok(empty.into_inner())
}

fn check_method(method: &Centroider, p: usize, lenslets: usize) -> Result<()> {
    match method {
        Centroider::Cog => Ok(()),
        Centroider::Tcog { threshold } if !(threshold.is_finite() && (0.0..1.0).contains(threshold)) => {
            Err(WfError::invalid(
                "threshold",
                "a fraction of each lenslet's peak, 0 <= threshold < 1",
                threshold.to_string(),
            ))
        }
        Centroider::Wcog { fwhm } if !(fwhm.is_finite() && *fwhm > 0.0) => {
            Err(WfError::invalid("fwhm", "a finite width > 0 in pixels", fwhm.to_string()))
        }
        Centroider::Brightest { window } if *window == 0 || *window > p => {
            Err(WfError::invalid("window", format!("an integer from 1 to lenslet_pixels = {p}"), window.to_string()))
        }
        Centroider::Correlation { templates } => {
            let (one, all) = (p * p, p * p * lenslets);
            if templates.len() != one && templates.len() != all {
                return Err(WfError::shape(
                    "template",
                    format!("({p}, {p}) or one per lenslet ({lenslets} x {p} x {p} values)"),
                    format!("{} values", templates.len()),
                ));
            }
            if let Some(bad) = templates.iter().find(|v| !v.is_finite()) {
                return Err(WfError::invalid("template", "finite values", bad.to_string()));
            }
            Ok(())
        }
        _ => Ok(()),
    }
}

/// cog (threshold None) or tcog over one row of lenslets: `band` is p frame rows of
/// `width` pixels. Per-column sums Σ_r I and Σ_r r I, one streaming pass (two for tcog:
/// the peaks first); the boxes' sums from them. Compiled twice: for the baseline x86-64
/// (SSE2) and for AVX2, chosen at run time.
fn band_cog<T: Pixel>(
    band: &[T],
    width: usize,
    p: usize,
    threshold: Option<f64>,
    rx: &mut [f64],
    ry: &mut [f64],
) -> usize {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, the one feature this copy was compiled for.
        return unsafe { band_cog_avx2(band, width, p, threshold, rx, ry) };
    }
    band_cog_any(band, width, p, threshold, rx, ry)
}

// The AVX2 copy repeats the signature (a `target_feature` function must be its own item):
// declared boilerplate, the body is the one `band_cog_any`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn band_cog_avx2<T: Pixel>(
    band: &[T],
    width: usize,
    p: usize,
    threshold: Option<f64>,
    rx: &mut [f64],
    ry: &mut [f64],
) -> usize {
    band_cog_any(band, width, p, threshold, rx, ry)
}

#[inline(always)]
fn band_cog_any<T: Pixel>(
    band: &[T],
    width: usize,
    p: usize,
    threshold: Option<f64>,
    rx: &mut [f64],
    ry: &mut [f64],
) -> usize {
    let nx = width / p;
    let zero = T::Sum::ZERO;
    let mut level = vec![zero; width]; // what each column's pixels have subtracted (tcog)
    if let Some(t) = threshold {
        let mut peak = vec![f64::NEG_INFINITY; nx];
        for row in band.chunks_exact(width) {
            for (pk, seg) in peak.iter_mut().zip(row.chunks_exact(p)) {
                for &v in seg {
                    let v = v.value();
                    // NaN is not > anything: a NaN pixel is caught by the sums below.
                    if v > *pk {
                        *pk = v;
                    }
                }
            }
        }
        for (seg, pk) in level.chunks_exact_mut(p).zip(&peak) {
            seg.fill(T::Sum::from_f64(t * pk));
        }
    }
    let mut sum = vec![zero; width];
    let mut first = vec![zero; width]; // Σ_r r I per column
    for (r, row) in band.chunks_exact(width).enumerate() {
        let r = T::Sum::from_f64(r as f64);
        if threshold.is_some() {
            for ((s, m), (&v, &l)) in sum.iter_mut().zip(first.iter_mut()).zip(row.iter().zip(&level)) {
                let v = v.sum_value() - l;
                // NaN propagates (max would hide it).
                let v = if v > zero || v.is_nan() { v } else { zero };
                *s += v;
                *m += r * v;
            }
        } else {
            for ((s, m), &v) in sum.iter_mut().zip(first.iter_mut()).zip(row) {
                let v = v.sum_value();
                *s += v;
                *m += r * v;
            }
        }
    }
    let centre = (p as f64 - 1.0) / 2.0;
    let mut empty = 0;
    for (lx, (s_seg, m_seg)) in sum.chunks_exact(p).zip(first.chunks_exact(p)).enumerate() {
        let (mut total, mut mx, mut my) = (0.0, 0.0, 0.0);
        for (k, (&s, &m)) in s_seg.iter().zip(m_seg).enumerate() {
            total += s.to_f64();
            mx += k as f64 * s.to_f64();
            my += m.to_f64();
        }
        let (x, y) = (mx / total - centre, my / total - centre);
        if total > 0.0 && in_box(x, y, p) {
            rx[lx] = x;
            ry[lx] = y;
        } else {
            rx[lx] = f64::NAN;
            ry[lx] = f64::NAN;
            empty += 1;
        }
    }
    empty
}

/// Whether a centroid (x, y), from the box centre, lies in its p-pixel box (edges at ±p/2):
/// with only positive pixels it always does; negative ones (dark-subtracted noise) can put
/// a centre of gravity anywhere (+1 and -0.999 at opposite corners: -7000 px), which is no
/// measurement of the box's spot. NaN and infinities are outside.
#[inline]
fn in_box(x: f64, y: f64, p: usize) -> bool {
    let half = p as f64 / 2.0;
    x.abs() <= half && y.abs() <= half
}

/// The per-box methods over one row of lenslets (`first` is the row's first lenslet index,
/// for per-lenslet templates): each box copied into a p x p buffer, then measured.
fn band_boxes(
    band: &[impl Pixel],
    width: usize,
    p: usize,
    first: usize,
    method: &Centroider,
    rx: &mut [f64],
    ry: &mut [f64],
) -> usize {
    let nx = width / p;
    let mut image = vec![0.0; p * p];
    let mut scratch = Vec::new();
    let mut empty = 0;
    for lx in 0..nx {
        for r in 0..p {
            for (dst, &v) in image[r * p..][..p].iter_mut().zip(&band[r * width + lx * p..][..p]) {
                *dst = v.value();
            }
        }
        let c = match method {
            Centroider::Wcog { fwhm } => wcog(&image, p, *fwhm, &mut scratch),
            Centroider::Brightest { window } => brightest(&image, p, *window),
            Centroider::Correlation { templates } => {
                let t =
                    if templates.len() == p * p { &templates[..] } else { &templates[(first + lx) * p * p..][..p * p] };
                correlation(&image, t, p)
            }
            Centroider::Cog | Centroider::Tcog { .. } => unreachable!("streamed in band_cog"),
        };
        let centre = (p as f64 - 1.0) / 2.0;
        match c.map(|(x, y)| (x - centre, y - centre)) {
            Some((x, y)) if in_box(x, y, p) => {
                rx[lx] = x;
                ry[lx] = y;
            }
            _ => {
                rx[lx] = f64::NAN;
                ry[lx] = f64::NAN;
                empty += 1;
            }
        }
    }
    empty
}

/// CoG of the rows r0..r1 and columns c0..c1 of a p x p box, in box coordinates; None
/// without flux.
fn window_cog(image: &[f64], p: usize, (r0, r1): (usize, usize), (c0, c1): (usize, usize)) -> Option<(f64, f64)> {
    let (mut total, mut mx, mut my) = (0.0, 0.0, 0.0);
    for r in r0..r1 {
        for c in c0..c1 {
            let v = image[r * p + c];
            total += v;
            mx += c as f64 * v;
            my += r as f64 * v;
        }
    }
    (total > 0.0 && mx.is_finite() && my.is_finite()).then(|| (mx / total, my / total))
}

fn wcog(image: &[f64], p: usize, fwhm: f64, weights: &mut Vec<f64>) -> Option<(f64, f64)> {
    let (mut x, mut y) = window_cog(image, p, (0, p), (0, p))?;
    let inv_two_var = 4.0 * std::f64::consts::LN_2 / (fwhm * fwhm); // 1 / (2 σ²), σ = fwhm / √(8 ln 2)
    weights.resize(2 * p, 0.0);
    for _ in 0..WCOG_ITERATIONS {
        let (wx, wy) = weights.split_at_mut(p);
        for k in 0..p {
            wx[k] = (-(k as f64 - x).powi(2) * inv_two_var).exp();
            wy[k] = (-(k as f64 - y).powi(2) * inv_two_var).exp();
        }
        let (mut total, mut mx, mut my) = (0.0, 0.0, 0.0);
        for r in 0..p {
            let row: f64 = (0..p).map(|c| wx[c] * image[r * p + c]).sum();
            let row_x: f64 = (0..p).map(|c| c as f64 * wx[c] * image[r * p + c]).sum();
            total += wy[r] * row;
            mx += wy[r] * row_x;
            my += wy[r] * r as f64 * row;
        }
        if total.is_nan() || total <= 0.0 {
            return None;
        }
        let (nx, ny) = (mx / total, my / total);
        let moved = (nx - x).abs().max((ny - y).abs());
        (x, y) = (nx, ny);
        if moved < WCOG_TOLERANCE {
            break;
        }
    }
    Some((x, y))
}

fn brightest(image: &[f64], p: usize, window: usize) -> Option<(f64, f64)> {
    if image.iter().any(|v| !v.is_finite()) {
        return None;
    }
    let (mut best, mut at) = (f64::NEG_INFINITY, 0);
    for (i, &v) in image.iter().enumerate() {
        if v > best {
            (best, at) = (v, i);
        }
    }
    // The window centred on the brightest pixel (one pixel more after it for even widths),
    // moved back inside the box where it would stick out.
    let start = |k: usize| k.saturating_sub((window - 1) / 2).min(p - window);
    let (r0, c0) = (start(at / p), start(at % p));
    window_cog(image, p, (r0, r0 + window), (c0, c0 + window))
}

/// C(dx, dy) = Σ I(r, c) T(r - dy, c - dx) over the overlap of the box and the shifted template.
fn correlate(image: &[f64], template: &[f64], p: usize, dx: i64, dy: i64) -> f64 {
    let p = p as i64;
    let mut sum = 0.0;
    for r in dy.max(0)..(p + dy).min(p) {
        let (ir, tr) = ((r * p) as usize, ((r - dy) * p) as usize);
        for c in dx.max(0)..(p + dx).min(p) {
            sum += image[ir + c as usize] * template[tr + (c - dx) as usize];
        }
    }
    sum
}

/// The vertex offset (-1/2..1/2 for a peak) of the Gaussian (or parabola) through three
/// equally spaced values with the middle one largest.
fn peak_offset(minus: f64, centre: f64, plus: f64) -> f64 {
    let (a, b, c) = if minus > 0.0 && centre > 0.0 && plus > 0.0 {
        (minus.ln(), centre.ln(), plus.ln())
    } else {
        (minus, centre, plus)
    };
    let curvature = a - 2.0 * b + c;
    if curvature < 0.0 { 0.5 * (a - c) / curvature } else { 0.0 }
}

fn correlation(image: &[f64], template: &[f64], p: usize) -> Option<(f64, f64)> {
    let (ix, iy) = window_cog(image, p, (0, p), (0, p))?;
    let (tx, ty) = window_cog(template, p, (0, p), (0, p))?;
    let limit = p as i64 - 1;
    let clamp = |d: f64| (d.round() as i64).clamp(-limit, limit);
    let (mut dx, mut dy) = (clamp(ix - tx), clamp(iy - ty));
    let mut best = correlate(image, template, p, dx, dy);
    // Hill-climb to a local maximum over the 8 neighbours (each step raises C, so it ends).
    loop {
        let mut moved = false;
        for (ex, ey) in [(-1, -1), (0, -1), (1, -1), (-1, 0), (1, 0), (-1, 1), (0, 1), (1, 1)] {
            let (x, y) = (dx + ex, dy + ey);
            if x.abs() > limit || y.abs() > limit {
                continue;
            }
            let v = correlate(image, template, p, x, y);
            if v > best {
                (best, dx, dy, moved) = (v, x, y, true);
            }
        }
        if !moved {
            break;
        }
    }
    if !(best > 0.0 && best.is_finite()) {
        return None;
    }
    let at =
        |x: i64, y: i64| if x.abs() > limit || y.abs() > limit { 0.0 } else { correlate(image, template, p, x, y) };
    let sub_x = peak_offset(at(dx - 1, dy), best, at(dx + 1, dy));
    let sub_y = peak_offset(at(dx, dy - 1), best, at(dx, dy + 1));
    Some((tx + dx as f64 + sub_x, ty + dy as f64 + sub_y))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::par::NEVER;

    /// A p x p box with a pixel-integrated Gaussian of σ pixels centred at (x, y) (box coordinates).
    fn gaussian_box(p: usize, x: f64, y: f64, sigma: f64) -> Vec<f64> {
        let erf_cdf = |t: f64| 0.5 * (1.0 + erf(t / (sigma * std::f64::consts::SQRT_2)));
        let profile = |c: f64| -> Vec<f64> {
            (0..p).map(|k| erf_cdf(k as f64 + 0.5 - c) - erf_cdf(k as f64 - 0.5 - c)).collect()
        };
        let (px, py) = (profile(x), profile(y));
        (0..p * p).map(|i| py[i / p] * px[i % p]).collect()
    }

    // Abramowitz & Stegun 7.1.26 is too coarse for 1e-3 px; use the series / continued fraction.
    fn erf(x: f64) -> f64 {
        let t = x.abs();
        let v = if t < 3.0 {
            let mut term = t;
            let mut sum = t;
            for n in 1..200 {
                term *= -t * t / n as f64;
                sum += term / (2 * n + 1) as f64;
            }
            sum * 2.0 / std::f64::consts::PI.sqrt()
        } else {
            1.0 - (-t * t).exp() / (t * std::f64::consts::PI.sqrt()) * (1.0 - 0.5 / (t * t))
        };
        v.copysign(x)
    }

    #[test]
    fn every_method_finds_a_centred_and_a_shifted_spot() {
        let p = 12;
        let layout = BoxLayout::new(1, p, 2 * p, p).unwrap();
        let (sx, sy) = (0.37, -0.81);
        let mut frame = vec![0.0; p * 2 * p];
        let centre = (p as f64 - 1.0) / 2.0;
        for (lx, (x, y)) in [(0, (centre, centre)), (1, (centre + sx, centre + sy))] {
            let b = gaussian_box(p, x, y, 1.3);
            for r in 0..p {
                frame[r * 2 * p + lx * p..][..p].copy_from_slice(&b[r * p..][..p]);
            }
        }
        let template = gaussian_box(p, centre, centre, 1.3);
        for (method, tol) in [
            // The box cuts the Gaussian 3.6-4.3 σ from its centre: a 0.2e-3 px pull on the CoG.
            (Centroider::Cog, 1e-3),
            (Centroider::Tcog { threshold: 0.0 }, 1e-3),
            (Centroider::Wcog { fwhm: 3.0 }, 1e-5),
            (Centroider::Brightest { window: p }, 1e-3),
            (Centroider::Correlation { templates: template }, 0.05),
        ] {
            let (mut cx, mut cy) = (vec![0.0; 2], vec![0.0; 2]);
            let empty = centroids(&frame, layout, &method, &mut cx, &mut cy, NEVER).unwrap();
            assert_eq!(empty, 0);
            assert!(cx[0].abs() < 1e-9 && cy[0].abs() < 1e-9, "{method:?} {cx:?} {cy:?}");
            assert!((cx[1] - sx).abs() < tol && (cy[1] - sy).abs() < tol, "{method:?} {cx:?} {cy:?}");
        }
    }

    #[test]
    fn dark_boxes_are_nan_and_counted_and_sizes_checked() {
        let layout = BoxLayout::new(2, 4, 8, 4).unwrap();
        let frames = vec![0u16; 2 * 4 * 8];
        let (mut cx, mut cy) = (vec![0.0; 4], vec![0.0; 4]);
        for m in [Centroider::Cog, Centroider::Tcog { threshold: 0.5 }, Centroider::Brightest { window: 2 }] {
            assert_eq!(centroids(&frames, layout, &m, &mut cx, &mut cy, NEVER).unwrap(), 4);
            assert!(cx.iter().chain(&cy).all(|v| v.is_nan()));
        }
        assert!(BoxLayout::new(1, 5, 8, 4).is_err());
        let bad = centroids(&frames, layout, &Centroider::Tcog { threshold: 1.0 }, &mut cx, &mut cy, NEVER);
        assert!(bad.unwrap_err().to_string().contains("0 <= threshold < 1"));
    }
}
