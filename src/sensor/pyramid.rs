//! The modulated pyramid wavefront sensor: four pupil images formed by a glass pyramid at
//! the focal plane, the tip-tilt modulation summed incoherently over its points.
//!
//! Model. The pupil field u = a exp(i φ) is sampled on n x n cells of side δ (φ the mean of
//! the screen's four samples at each cell's corners, as the diffractive spots take it; a
//! the cell's amplitude), zero-padded to R x R. Its focal-plane field is the DFT; with the
//! ramp exp(iπ (R - 1)(x + y) / R) on the field, DFT bin j is the frequency
//! ξ_j = j - (R - 1)/2 (cycles per R cells, half-integers for even R), so the PSF of a flat
//! wavefront is centred between the four middle bins, on the pyramid's apex. One λ/D is R/n
//! bins (D = n δ).
//!
//! The pyramid. A thin glass pyramid of four faces adds the phase -β (|ξx| + |ξy|), β = 2π d/R:
//! each face a tilt that moves the light through it by d cells in the pupil plane, so the
//! quadrant ξx > 0 (ξy > 0) forms its pupil image d cells right of (below) the original one.
//! The four images are n x n cells at (±d, ±d) from the centre; they do not overlap for
//! 2 d >= n, and fit in the R x R plane when d <= (R - n)/2. Because |ξx| + |ξy| is a sum,
//! the mask is separable: M(ξ) = mx(ξx) my(ξy). The mask is taken periodic over the R bins
//! (ξ wrapped into [-R/2, R/2)), as the DFT's focal plane is.
//!
//! Modulation. Point k tilts the field so that its focal spot moves by s_k bins (a circle of
//! radius r λ/D = r R/n bins). A tilt moves the spectrum: F_k(ξ) = F(ξ - s_k), and the detector
//! intensity |IDFT[M(ξ) F(ξ - s_k)]|² equals |IDFT[M(ξ + s_k) F(ξ)]|² (substitute ξ -> ξ + s_k;
//! the factor exp(2πi s_k x/R) this leaves has modulus one). So the field is transformed
//! once and each point only shifts the (analytic) mask: one forward FFT per frame instead of
//! one per point. For whole-bin shifts this is exactly the one-FFT-per-point propagation (the
//! tests check it to 1e-10); for others the mask is sampled at ξ_j + s_k instead of the PSF at
//! ξ_j - s_k, two samplings of the same continuous optics.
//!
//! Work per frame. With the separable shifted masks, mx_k(ξx + s_kx) and my_k(ξy + s_ky):
//! the forward 2-D FFT (the n non-zero rows, then every column); per distinct x-shift (points
//! at θ and -θ share one: about K/2 + 1 of them) the spectrum times mx, inverse along x (R
//! rows); per point, times my, inverse along y for the 2n detector columns the images cover;
//! |E|² summed over the points on the 2n x 2n cells of the images. One FFT per point would be
//! 4 R row transforms each; this is about 1.5 R + 2n.
//!
//! Output. The four images, each binned into m x m pixels of `pixel` x `pixel` cells,
//! tiled as one 2m x 2m frame in the order of the quadrants: top-left (ξx < 0, ξy < 0),
//! top-right (ξx > 0), bottom-left (ξy > 0), bottom-right; the cells between and around them
//! are not read. Intensity: the flux of each cell of unit amplitude is `flux`, split evenly over
//! the points (Parseval: the whole plane's light is flux Σ a², less what falls outside the
//! images).

use crate::core::error::{Result, WfError, try_filled};
use crate::core::par::{self, Stop};
use crate::core::pool::Pool;
use crate::fourier::{Real, rows_fft};
use rustfft::num_complex::Complex;
use rustfft::num_traits::Zero;
use rustfft::{Fft, FftPlanner};
use std::f64::consts::PI;
use std::sync::Arc;

/// Largest transform side accepted: an R x R complex plane per buffer, three buffers per
/// thread (R = 8192 in float64: 3 GiB), and every frame 1.5 K R transforms of R points.
pub const MAX_PYRAMID_TRANSFORM: usize = 8192;

/// Two x-shifts closer than this (bins) share one x-pass: the points at θ and -θ, whose
/// cosines agree to rounding.
const SAME_SHIFT: f64 = 1e-9;

/// Where the light goes, in pupil cells (module notes).
#[derive(Clone, Copy, Debug)]
pub struct Layout {
    /// Pupil cells per side, n.
    pub cells: usize,
    /// Transform side, R.
    pub size: usize,
    /// Cells from the centre to each image's centre, d.
    pub offset: usize,
    /// Cells per detector pixel side.
    pub pixel: usize,
    /// Lattice samples per side of the screens.
    pub samples: usize,
    /// The lattice sample at the first cell's corner.
    pub origin: usize,
}

/// The optics of a modulated pyramid sensor (module notes).
pub struct Pyramid {
    layout: Layout,
    /// Modulation points (x, y) in bins.
    shifts: Vec<[f64; 2]>,
    flux: f64,
    engine: Precision,
}

enum Precision {
    Double(Engine<f64>),
    Single(Engine<f32>),
}

/// The transforms and tables of one float type.
struct Engine<T: Real> {
    fwd: Arc<dyn Fft<T>>,
    inv: Arc<dyn Fft<T>>,
    /// The cells' amplitudes (n x n).
    amplitude: Vec<T>,
    /// The centring ramp per padded index, exp(iπ (R - 1) j / R).
    ramp: Vec<Complex<T>>,
    /// x-masks of the distinct x-shifts (R each), and for each its points' y-masks.
    x_masks: Vec<Vec<Complex<T>>>,
    y_masks: Vec<Vec<Vec<Complex<T>>>>,
    /// Scratch of the calls in flight (after warm-up a frame allocates nothing).
    spectra: Pool<Spectrum<T>>,
    points: Pool<Points<T>>,
}

/// One frame's forward transform.
struct Spectrum<T> {
    /// The spectrum, rows ξy, columns ξx.
    spec: Vec<Complex<T>>,
    tmp: Vec<Complex<T>>,
    /// FFT scratch, one per thread of a split transform.
    fft: Vec<Complex<T>>,
    fft2: Vec<Complex<T>>,
}

/// One thread's buffers for a share of the points.
struct Points<T> {
    /// Spectrum times an x-mask, inverted along x: rows ξy, columns x; and transposed.
    rows: Vec<Complex<T>>,
    lines: Vec<Complex<T>>,
    /// The images' 2n columns, times a y-mask, inverted along y: rows x, columns y.
    cols: Vec<Complex<T>>,
    fft: Vec<Complex<T>>,
    /// Σ |E|² on the images' cells, rows x (2n), columns y (2n).
    sum: Vec<T>,
}

impl Pyramid {
    /// The optics of `layout` for cells of amplitude `amplitude` (n² values >= 0), the
    /// modulation points `shifts` (bins), `flux` per unit-amplitude cell, float32 transforms with
    /// `single`.
    pub fn new(layout: Layout, amplitude: &[f64], shifts: &[[f64; 2]], flux: f64, single: bool) -> Result<Pyramid> {
        let Layout { cells, size, offset, pixel, samples, origin } = layout;
        let n = cells;
        if n < 2 || pixel == 0 || !n.is_multiple_of(pixel) {
            return Err(WfError::invalid(
                "pyramid cells",
                "at least 2 cells per side, a whole number of pixels",
                format!("{n} cells, {pixel} per pixel"),
            ));
        }
        if size > MAX_PYRAMID_TRANSFORM || !(size - n).is_multiple_of(2) || 2 * offset < n || 2 * offset > size - n {
            return Err(WfError::invalid(
                "pyramid transform",
                format!(
                    "an even margin, images apart (2 offset >= cells) and inside the plane (2 offset <= size - cells), \
                     size at most {MAX_PYRAMID_TRANSFORM}"
                ),
                format!("size {size}, cells {n}, offset {offset}"),
            ));
        }
        if origin + n + 1 > samples {
            return Err(WfError::invalid(
                "pyramid cells",
                "inside the screen",
                format!("cells {origin}..{} of {samples} samples", origin + n),
            ));
        }
        if amplitude.len() != n * n || amplitude.iter().any(|a| !(a.is_finite() && *a >= 0.0)) {
            return Err(WfError::invalid(
                "amplitude",
                format!("{} finite values >= 0", n * n),
                format!("{} values", amplitude.len()),
            ));
        }
        if shifts.is_empty() || shifts.iter().flatten().any(|s| !s.is_finite()) || !(flux.is_finite() && flux >= 0.0) {
            return Err(WfError::invalid(
                "modulation",
                "at least one finite point and a finite flux >= 0",
                "none, or not finite",
            ));
        }
        let bytes = (6 * size * size + 4 * n * size) as u64 * if single { 8 } else { 16 };
        crate::core::error::probe(bytes, "the pyramid's transform buffers")?;
        let engine = if single {
            Precision::Single(Engine::new(size, offset, amplitude, shifts)?)
        } else {
            Precision::Double(Engine::new(size, offset, amplitude, shifts)?)
        };
        Ok(Pyramid { layout, shifts: shifts.to_vec(), flux, engine })
    }

    /// Pixels per image side, m.
    pub fn pixels(&self) -> usize {
        self.layout.cells / self.layout.pixel
    }

    pub fn points(&self) -> usize {
        self.shifts.len()
    }

    /// Lattice samples per screen side, S.
    pub fn samples(&self) -> usize {
        self.layout.samples
    }

    /// Frames of every screen (F, S, S) into `out` (F, 2m, 2m), row-major.
    pub fn frames(&self, screens: &[f64], out: &mut [f64], stop: Stop) -> Result<()> {
        match &self.engine {
            Precision::Double(e) => self.run(e, screens, out, stop),
            Precision::Single(e) => self.run(e, screens, out, stop),
        }
    }

    fn run<T: Real>(&self, e: &Engine<T>, screens: &[f64], out: &mut [f64], stop: Stop) -> Result<()> {
        let s2 = self.layout.samples * self.layout.samples;
        let frames = screens.len() / s2;
        let m = self.pixels();
        assert_eq!(screens.len(), frames * s2, "screens");
        assert_eq!(out.len(), frames * 4 * m * m, "out");
        let groups = e.x_masks.len();
        let two = rayon::current_num_threads() > 1;
        let spectrum = || self.spectrum(e);
        let points = || self.points_buffers(e);
        if frames == 1 && two && groups > 1 {
            // One frame: the forward transform here, the points shared by two threads.
            return e.spectra.try_with(spectrum, |s| {
                self.forward(e, screens, s, true);
                let split = self.balanced_split(e);
                e.points.try_with(points, |a| {
                    e.points.try_with(points, |b| {
                        let (mut ra, mut rb) = (Ok(()), Ok(()));
                        par::both(
                            || ra = self.modulate(e, &s.spec, 0..split, a, stop),
                            || rb = self.modulate(e, &s.spec, split..groups, b, stop),
                        );
                        ra?;
                        rb?;
                        for (x, y) in a.sum.iter_mut().zip(&b.sum) {
                            *x = *x + *y;
                        }
                        self.bin(&a.sum, out);
                        Ok(())
                    })
                })
            });
        }
        let threads = if two { frames.min(2) } else { 1 };
        let per = frames.div_ceil(threads).max(1);
        let runs = screens.chunks(per * s2).zip(out.chunks_mut(per * 4 * m * m));
        par::for_each(runs, threads, stop, |(screens, out)| {
            e.spectra.try_with(spectrum, |s| {
                e.points.try_with(points, |p| {
                    for (screen, frame) in screens.chunks(s2).zip(out.chunks_mut(4 * m * m)) {
                        par::check(stop)?;
                        self.forward(e, screen, s, false);
                        self.modulate(e, &s.spec, 0..groups, p, stop)?;
                        self.bin(&p.sum, frame);
                    }
                    Ok(())
                })
            })
        })
    }

    /// The x-groups split where the points before it are about half of them.
    fn balanced_split<T: Real>(&self, e: &Engine<T>) -> usize {
        // Work per group: one x-pass (R rows) and, per point, 2n column transforms.
        let (r, n2) = (self.layout.size as f64, 2.0 * self.layout.cells as f64);
        let cost: Vec<f64> = e.y_masks.iter().map(|ys| r + n2 * ys.len() as f64).collect();
        let total: f64 = cost.iter().sum();
        let mut acc = 0.0;
        for (i, c) in cost.iter().enumerate() {
            acc += c;
            if acc >= total / 2.0 {
                return (i + 1).min(cost.len() - 1).max(1);
            }
        }
        1
    }

    fn spectrum<T: Real>(&self, e: &Engine<T>) -> Result<Spectrum<T>> {
        let r2 = self.layout.size * self.layout.size;
        let what = "the pyramid's transform buffers";
        Ok(Spectrum {
            spec: try_filled(r2, Complex::zero(), what)?,
            tmp: try_filled(r2, Complex::zero(), what)?,
            fft: try_filled(e.fwd.get_inplace_scratch_len(), Complex::zero(), what)?,
            fft2: try_filled(e.fwd.get_inplace_scratch_len(), Complex::zero(), what)?,
        })
    }

    fn points_buffers<T: Real>(&self, e: &Engine<T>) -> Result<Points<T>> {
        let (r, n2) = (self.layout.size, 2 * self.layout.cells);
        let what = "the pyramid's transform buffers";
        Ok(Points {
            rows: try_filled(r * r, Complex::zero(), what)?,
            lines: try_filled(r * r, Complex::zero(), what)?,
            cols: try_filled(n2 * r, Complex::zero(), what)?,
            fft: try_filled(e.inv.get_inplace_scratch_len(), Complex::zero(), what)?,
            sum: try_filled(n2 * n2, T::zero(), what)?,
        })
    }

    /// The field of `screen`'s cells, transformed: `s.spec` rows ξy, columns ξx.
    fn forward<T: Real>(&self, e: &Engine<T>, screen: &[f64], s: &mut Spectrum<T>, two: bool) {
        let (n, r, ss, o0) = (self.layout.cells, self.layout.size, self.layout.samples, self.layout.origin);
        let pad = (r - n) / 2;
        s.spec.fill(Complex::zero());
        for y in 0..n {
            let (top, bottom) = (&screen[(o0 + y) * ss + o0..][..n + 1], &screen[(o0 + y + 1) * ss + o0..][..n + 1]);
            let row = &mut s.spec[(pad + y) * r + pad..][..n];
            let ry = e.ramp[pad + y];
            for x in 0..n {
                let phi = 0.25 * (top[x] + top[x + 1] + bottom[x] + bottom[x + 1]);
                let (sin, cos) = phi.sin_cos();
                let a = e.amplitude[y * n + x];
                row[x] = Complex::new(T::of(cos), T::of(sin)) * a * (ry * e.ramp[pad + x]);
            }
        }
        // Along x: only the n rows the field is in (the others are zero and stay zero).
        rows_fft(&*e.fwd, &mut s.spec[pad * r..(pad + n) * r], r, &mut s.fft, &mut s.fft2, two);
        transpose::transpose(&s.spec, &mut s.tmp, r, r);
        rows_fft(&*e.fwd, &mut s.tmp, r, &mut s.fft, &mut s.fft2, two);
        transpose::transpose(&s.tmp, &mut s.spec, r, r);
    }

    /// Σ over the points of the x-groups `groups` of |E|² on the images' cells into `p.sum`.
    fn modulate<T: Real>(
        &self,
        e: &Engine<T>,
        spec: &[Complex<T>],
        groups: std::ops::Range<usize>,
        p: &mut Points<T>,
        stop: Stop,
    ) -> Result<()> {
        let (n, r) = (self.layout.cells, self.layout.size);
        let pad = (r - n) / 2;
        let (first, second) = (pad - self.layout.offset, pad + self.layout.offset);
        let columns: Vec<usize> = (first..first + n).chain(second..second + n).collect();
        p.sum.fill(T::zero());
        for g in groups {
            par::check(stop)?;
            let mx = &e.x_masks[g];
            for (dst, src) in p.rows.chunks_exact_mut(r).zip(spec.chunks_exact(r)) {
                times(dst, src, mx);
            }
            e.inv.process_with_scratch(&mut p.rows, &mut p.fft);
            // Rows x, columns ξy: each column a contiguous line for the y-pass.
            transpose::transpose(&p.rows, &mut p.lines, r, r);
            for my in &e.y_masks[g] {
                // The images' columns times the y-mask.
                for (i, &c) in columns.iter().enumerate() {
                    times(&mut p.cols[i * r..][..r], &p.lines[c * r..][..r], my);
                }
                e.inv.process_with_scratch(&mut p.cols, &mut p.fft);
                for (i, sum) in p.sum.chunks_exact_mut(2 * n).enumerate() {
                    let col = &p.cols[i * r..][..r];
                    let (lo, hi) = sum.split_at_mut(n);
                    add_intensity(lo, &col[first..first + n]);
                    add_intensity(hi, &col[second..second + n]);
                }
            }
        }
        Ok(())
    }

    /// The images' cells (rows x, columns y) binned into the tiled 2m x 2m frame `out`.
    fn bin<T: Real>(&self, sum: &[T], out: &mut [f64]) {
        let (n2, px, m2) = (2 * self.layout.cells, self.layout.pixel, 2 * self.pixels());
        // |E|² of the unnormalised transforms carries (R²)²; the flux is split over the points.
        let scale = self.flux / ((self.layout.size * self.layout.size) as f64).powi(2) / self.shifts.len() as f64;
        out.fill(0.0);
        for (x, column) in sum.chunks_exact(n2).enumerate() {
            let px_x = x / px;
            for (y, v) in column.iter().enumerate() {
                out[(y / px) * m2 + px_x] += v.f();
            }
        }
        out.iter_mut().for_each(|v| *v *= scale);
    }
}

impl<T: Real> Engine<T> {
    fn new(r: usize, d: usize, amplitude: &[f64], shifts: &[[f64; 2]]) -> Result<Engine<T>> {
        let mut planner = FftPlanner::<T>::new();
        let what = "the pyramid's masks";
        let complex = |t: f64| Complex::new(T::of(t.cos()), T::of(t.sin()));
        let ramp = (0..r).map(|j| complex(PI * (r as f64 - 1.0) * j as f64 / r as f64)).collect();
        let beta = 2.0 * PI * d as f64 / r as f64;
        let rf = r as f64;
        // exp(-iβ |ξ_j + s|), ξ wrapped into [-R/2, R/2) (the DFT's focal plane is periodic).
        let mask = |s: f64| -> Vec<Complex<T>> {
            (0..r)
                .map(|j| {
                    let t = j as f64 - (rf - 1.0) / 2.0 + s;
                    let wrapped = t - rf * (t / rf + 0.5).floor();
                    complex(-beta * wrapped.abs())
                })
                .collect()
        };
        let mut x_shifts: Vec<f64> = Vec::new();
        let mut y_of: Vec<Vec<f64>> = Vec::new();
        for &[sx, sy] in shifts {
            match x_shifts.iter().position(|&x| (x - sx).abs() < SAME_SHIFT) {
                Some(i) => y_of[i].push(sy),
                None => {
                    x_shifts.push(sx);
                    y_of.push(vec![sy]);
                }
            }
        }
        let bytes = ((x_shifts.len() + shifts.len()) * r) as u64 * 2 * std::mem::size_of::<T>() as u64;
        crate::core::error::probe(bytes, what)?;
        Ok(Engine {
            fwd: planner.plan_fft_forward(r),
            inv: planner.plan_fft_inverse(r),
            amplitude: amplitude.iter().map(|&a| T::of(a)).collect(),
            ramp,
            x_masks: x_shifts.iter().map(|&s| mask(s)).collect(),
            y_masks: y_of.iter().map(|ys| ys.iter().map(|&s| mask(s)).collect()).collect(),
            spectra: Pool::default(),
            points: Pool::default(),
        })
    }
}

/// dst = src x mask, element by element: the masks' products, most of a frame's work outside
/// the transforms (compiled for AVX2 + FMA where the CPU has them).
fn times<T: Real>(dst: &mut [Complex<T>], src: &[Complex<T>], mask: &[Complex<T>]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: the CPU has AVX2 and FMA, the features this copy was compiled for.
        return unsafe { times_avx2(dst, src, mask) };
    }
    times_any(dst, src, mask)
}

// The AVX2 copies repeat their signatures (a `target_feature` function must be its own
// item): declared boilerplate, each body is its `_any` function.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn times_avx2<T: Real>(dst: &mut [Complex<T>], src: &[Complex<T>], mask: &[Complex<T>]) {
    times_any(dst, src, mask)
}

#[inline(always)]
fn times_any<T: Real>(dst: &mut [Complex<T>], src: &[Complex<T>], mask: &[Complex<T>]) {
    for ((d, s), m) in dst.iter_mut().zip(src).zip(mask) {
        *d = Complex::new(s.re * m.re - s.im * m.im, s.re * m.im + s.im * m.re);
    }
}

/// sum += |values|².
fn add_intensity<T: Real>(sum: &mut [T], values: &[Complex<T>]) {
    #[cfg(target_arch = "x86_64")]
    if std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma") {
        // SAFETY: as in `times`.
        return unsafe { add_intensity_avx2(sum, values) };
    }
    add_intensity_any(sum, values)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn add_intensity_avx2<T: Real>(sum: &mut [T], values: &[Complex<T>]) {
    add_intensity_any(sum, values)
}

#[inline(always)]
fn add_intensity_any<T: Real>(sum: &mut [T], values: &[Complex<T>]) {
    for (s, z) in sum.iter_mut().zip(values) {
        *s = *s + z.re * z.re + z.im * z.im;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::par::NEVER;

    fn optics(single: bool, shifts: &[[f64; 2]]) -> Pyramid {
        let n = 16;
        let layout = Layout { cells: n, size: 40, offset: 10, pixel: 2, samples: n + 3, origin: 1 };
        let amplitude: Vec<f64> = (0..n * n)
            .map(|k| {
                let (y, x) = ((k / n) as f64 - 7.5, (k % n) as f64 - 7.5);
                if x * x + y * y <= 64.0 { 1.0 } else { 0.0 }
            })
            .collect();
        Pyramid::new(layout, &amplitude, shifts, 1.0, single).unwrap()
    }

    fn circle(points: usize, radius: f64) -> Vec<[f64; 2]> {
        (0..points)
            .map(|k| {
                let t = 2.0 * PI * k as f64 / points as f64;
                [radius * t.cos(), radius * t.sin()]
            })
            .collect()
    }

    #[test]
    fn a_flat_wavefront_lights_four_equal_images_with_the_flux_that_reaches_them() {
        let p = optics(false, &circle(12, 3.3));
        let m = p.pixels();
        let mut out = vec![0.0; 4 * m * m];
        p.frames(&vec![0.0; 19 * 19], &mut out, NEVER).unwrap();
        let quad = |qy: usize, qx: usize| -> f64 {
            (0..m).flat_map(|y| (0..m).map(move |x| (y, x))).map(|(y, x)| out[(qy * m + y) * 2 * m + qx * m + x]).sum()
        };
        let (a, b, c, d) = (quad(0, 0), quad(0, 1), quad(1, 0), quad(1, 1));
        for v in [b, c, d] {
            assert!((v - a).abs() < 1e-9 * a, "{a} {v}");
        }
        // 208 open cells of unit flux: the images hold most of it (some falls between them).
        let total = a + b + c + d;
        assert!(total < 208.0 * (1.0 + 1e-12) && total > 0.85 * 208.0, "{total}");
    }

    #[test]
    fn a_tilt_moves_light_to_the_right_images_and_float32_follows_float64() {
        let shifts = circle(8, 2.0);
        let (p, q) = (optics(false, &shifts), optics(true, &shifts));
        let m = p.pixels();
        let screen: Vec<f64> = (0..19 * 19).map(|k| 0.2 * (k % 19) as f64).collect();
        let (mut a, mut b) = (vec![0.0; 4 * m * m], vec![0.0; 4 * m * m]);
        p.frames(&screen, &mut a, NEVER).unwrap();
        q.frames(&screen, &mut b, NEVER).unwrap();
        let side = |out: &[f64], right: bool| -> f64 {
            (0..2 * m)
                .flat_map(|y| (0..m).map(move |x| (y, x)))
                .map(|(y, x)| out[y * 2 * m + x + if right { m } else { 0 }])
                .sum()
        };
        assert!(side(&a, true) > 1.5 * side(&a, false));
        let peak = a.iter().cloned().fold(0.0, f64::max);
        assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-5 * peak));
    }

    #[test]
    fn layouts_that_do_not_fit_are_refused() {
        let amplitude = vec![1.0; 64];
        let good = Layout { cells: 8, size: 20, offset: 5, pixel: 2, samples: 11, origin: 1 };
        assert!(Pyramid::new(good, &amplitude, &[[0.0, 0.0]], 1.0, false).is_ok());
        for bad in [
            Layout { size: 21, ..good },
            Layout { offset: 3, ..good },
            Layout { offset: 7, ..good },
            Layout { pixel: 3, ..good },
            Layout { origin: 3, ..good },
        ] {
            assert!(Pyramid::new(bad, &amplitude, &[[0.0, 0.0]], 1.0, false).is_err());
        }
    }
}
