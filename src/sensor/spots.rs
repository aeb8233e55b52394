//! Diffractive Shack-Hartmann spots: each lenslet's image by Fraunhofer propagation of the
//! screen over the lenslet, binned onto detector pixels.
//!
//! Model. A lenslet of side d sees q x q screen cells of side δ = d/q; the field on cell
//! (r, c) is exp(i φ), φ the mean of the screen's four samples at the cell's corners (the
//! phase at the cell centre to second order). Its far field at angle θ is the DFT of the
//! field zero-padded to K x K: DFT bin j is the angle j λ/(K δ) = j (q/K) λ/d. With
//! `sampling` s detector pixels per λ/d and b DFT bins per pixel per axis,
//! K = q s b, and a pixel sums b x b bins (the detector integrates the spot over its
//! pixels; b = `SPOT_BINS_PER_PIXEL`).
//!
//! Tilt. A slope g (rad of phase per metre) is a phase step g δ per cell, which the DFT puts
//! exactly at bin g δ K/(2π) = g d s b/(2π): a shift of g d s/(2π) pixels. So a centroid
//! of c pixels (from the box centre) is the slope g = 2π c/(d s), whatever q is.
//!
//! Centring. Intensity does not depend on where the field sits in the padded array, so a
//! flat field's spot is at bin 0. The detector box of p pixels takes the p b bins
//! -p b/2 .. p b/2 - 1 (modulo K), whose centre is bin -1/2: a ramp exp(-iπ(r + c)/K) on
//! the field moves the spot there, so a flat wavefront gives a spot centred on the box
//! centre, (p - 1)/2 in pixel coordinates (see centroid.rs).
//!
//! Field of view. The box must fit in the K bins (p b <= K, i.e. p <= q s): beyond that
//! the DFT wraps around; a spot moving past the box edge is truncated, as on a camera.
//!
//! Normalisation. Parseval: the K x K bins of the unit-amplitude q x q field sum to K² q²;
//! dividing by that, each lenslet's light sums to 1 over the whole focal plane (less over
//! its box when the spot spills out), times `flux`.
//!
//! Speed. Only what the box needs is transformed: the q non-zero rows along x, then the p b
//! needed columns along y; everything else of the K x K transform is zero in or unused
//! out. Float32 FFTs (rustfft, AVX where the CPU has it): the result is a float32 image.

use crate::core::error::{Result, WfError};
use crate::core::par::{self, Stop};
use rustfft::num_complex::Complex32;
use rustfft::{Fft, FftPlanner};
use std::sync::Arc;

/// Diffractive spots: two threads from this many transform points (frames x lenslets x
/// K²): 64 lenslets of K = 32, ~0.1 ms of transforms.
pub const SPOTS_PARALLEL_MIN: usize = 1 << 16;

/// Largest spot transform K = oversample x sampling x bins accepted: each lit lenslet costs
/// q + p b transforms of K points (about 7 ms per lenslet at K = 2^15), so beyond this a
/// frame takes minutes and its buffers gigabytes (sampling = 1e6 asked K = 1.6e7: more
/// than 120 s and 6.5 GB before this limit).
pub const MAX_SPOT_TRANSFORM: usize = 1 << 15;

/// DFT bins per detector pixel per axis: each pixel sums b x b samples of the spot's
/// intensity (the detector integrates over its pixels instead of sampling at a point).
pub const SPOT_BINS_PER_PIXEL: usize = 2;

/// Detector pixels per lenslet and the transform that forms them.
pub struct SpotModel {
    /// Screen cells per lenslet side.
    pub q: usize,
    /// Detector pixels per lenslet side.
    pub p: usize,
    /// DFT bins per pixel per axis.
    pub bins: usize,
    /// Transform size K = q * sampling * bins.
    pub k: usize,
    fft: Arc<dyn Fft<f32>>,
}

/// Where the lenslets sit on the screen lattice and which are lit.
pub struct LensletArray<'a> {
    /// Samples per side of each (square) screen.
    pub samples: usize,
    /// First sample of each lenslet row (along y) and column (along x).
    pub row_origins: &'a [usize],
    pub col_origins: &'a [usize],
    /// Row-major (rows x cols): lit lenslets form spots, the others stay dark.
    pub lit: &'a [bool],
}

impl SpotModel {
    pub fn new(q: usize, p: usize, bins: usize, k: usize) -> Result<SpotModel> {
        if q == 0 || p == 0 || bins == 0 {
            return Err(WfError::invalid("spot model", "q, p, bins >= 1", format!("q={q}, p={p}, bins={bins}")));
        }
        if k > MAX_SPOT_TRANSFORM {
            return Err(WfError::invalid(
                "sampling",
                format!(
                    "oversample x sampling x {bins} (the spot transform's size) at most {MAX_SPOT_TRANSFORM} \
                     (pixels per lambda/d: 2 is Nyquist)"
                ),
                format!("{q} x {} x {bins} = {k}", k as f64 / (q * bins) as f64),
            ));
        }
        if k < q || p * bins > k {
            return Err(WfError::invalid(
                "lenslet_pixels",
                format!(
                    "at most oversample x sampling = {} pixels (the field of view the screen's samples give)",
                    k / bins
                ),
                p.to_string(),
            ));
        }
        let fft = FftPlanner::<f32>::new().plan_fft_forward(k);
        Ok(SpotModel { q, p, bins, k, fft })
    }

    /// Images of every lenslet for every screen (F, S, S) into `out` (F, rows p, cols p),
    /// each lit lenslet's light `flux` in all (see the module notes).
    pub fn images(
        &self,
        screens: &[f64],
        lenslets: &LensletArray,
        flux: f64,
        out: &mut [f32],
        stop: Stop,
    ) -> Result<()> {
        let s = lenslets.samples;
        let (ny, nx) = (lenslets.row_origins.len(), lenslets.col_origins.len());
        let frames = screens.len() / (s * s);
        let width = nx * self.p;
        assert_eq!(screens.len(), frames * s * s, "screens");
        assert_eq!(out.len(), frames * ny * self.p * width, "out");
        assert_eq!(lenslets.lit.len(), ny * nx, "lit");
        if let Some(&o) = lenslets.row_origins.iter().chain(lenslets.col_origins).max() {
            assert!(o + self.q < s, "a lenslet past the screen's edge");
        }
        let threads = par::threads_for(frames * ny * nx * self.k * self.k, SPOTS_PARALLEL_MIN, frames * ny);
        let bands = out.chunks_mut(self.p * width).enumerate();
        par::for_each(bands, threads, stop, |(i, band)| {
            let (f, ly) = (i / ny, i % ny);
            let screen = &screens[f * s * s..][..s * s];
            let mut work = Work::new(self);
            for (lx, &x0) in lenslets.col_origins.iter().enumerate() {
                let y0 = lenslets.row_origins[ly];
                if lenslets.lit[ly * nx + lx] {
                    self.spot(screen, s, y0, x0, flux, &mut work);
                } else {
                    work.pixels.fill(0.0);
                }
                for r in 0..self.p {
                    band[r * width + lx * self.p..][..self.p].copy_from_slice(&work.pixels[r * self.p..][..self.p]);
                }
            }
            Ok(())
        })
    }

    /// One lenslet's p x p pixels into `work.pixels`.
    fn spot(&self, screen: &[f64], s: usize, y0: usize, x0: usize, flux: f64, work: &mut Work) {
        let (q, k, p, b) = (self.q, self.k, self.p, self.bins);
        let ramp = -std::f64::consts::PI / k as f64;
        // Rows along x: q rows of K, the field in the first q entries.
        work.rows.fill(Complex32::new(0.0, 0.0));
        for r in 0..q {
            let (top, bottom) = (&screen[(y0 + r) * s + x0..][..q + 1], &screen[(y0 + r + 1) * s + x0..][..q + 1]);
            for c in 0..q {
                let phi = 0.25 * (top[c] + top[c + 1] + bottom[c] + bottom[c + 1]) + ramp * (r + c) as f64;
                let (sin, cos) = phi.sin_cos();
                work.rows[r * k + c] = Complex32::new(cos as f32, sin as f32);
            }
        }
        self.fft.process_with_scratch(&mut work.rows, &mut work.scratch);
        // The p b needed columns (bins -p b/2 .. p b/2 - 1), transposed into rows of K.
        let (needed, half) = (p * b, (p * b / 2) as isize);
        let bin = |j: usize| (j as isize - half).rem_euclid(k as isize) as usize;
        work.cols.fill(Complex32::new(0.0, 0.0));
        for j in 0..needed {
            let from = bin(j);
            for r in 0..q {
                work.cols[j * k + r] = work.rows[r * k + from];
            }
        }
        self.fft.process_with_scratch(&mut work.cols, &mut work.scratch);
        // Intensity of the needed rows of every needed column, summed b x b into pixels.
        let norm = (flux / ((k * k) as f64 * (q * q) as f64)) as f32;
        work.pixels.fill(0.0);
        for j in 0..needed {
            let col = &work.cols[j * k..][..k];
            let px = j / b;
            for i in 0..needed {
                work.pixels[(i / b) * p + px] += col[bin(i)].norm_sqr() * norm;
            }
        }
    }
}

/// One thread's buffers.
struct Work {
    rows: Vec<Complex32>,
    cols: Vec<Complex32>,
    scratch: Vec<Complex32>,
    pixels: Vec<f32>,
}

impl Work {
    fn new(m: &SpotModel) -> Work {
        let zero = Complex32::new(0.0, 0.0);
        Work {
            rows: vec![zero; m.q * m.k],
            cols: vec![zero; m.p * m.bins * m.k],
            scratch: vec![zero; m.fft.get_inplace_scratch_len()],
            pixels: vec![0.0; m.p * m.p],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::par::NEVER;
    use crate::sensor::centroid::{BoxLayout, Centroider, centroids};

    #[test]
    fn a_tilt_moves_the_spot_by_g_d_sampling_over_two_pi_pixels() {
        // One lenslet, q = 8 cells, 2 pixels per λ/d, 16 pixels: a tilt of 0.3 pixel.
        let (q, p, sampling, bins) = (8, 16, 2, 2);
        let model = SpotModel::new(q, p, bins, q * sampling * bins).unwrap();
        let s = q + 1;
        let shift = 0.3; // pixels
        let g = shift * 2.0 * std::f64::consts::PI / sampling as f64; // rad per lenslet side (d = 1)
        let screen: Vec<f64> = (0..s * s).map(|i| g * (i % s) as f64 / q as f64).collect();
        let lit = [true];
        let array = LensletArray { samples: s, row_origins: &[0], col_origins: &[0], lit: &lit };
        let mut image = vec![0.0f32; p * p];
        model.images(&screen, &array, 1.0, &mut image, NEVER).unwrap();
        let total: f32 = image.iter().sum();
        assert!(total > 0.9 && total <= 1.0 + 1e-5, "{total}");
        let frame: Vec<f64> = image.iter().map(|&v| v as f64).collect();
        let (mut cx, mut cy) = ([0.0], [0.0]);
        centroids(&frame, BoxLayout::new(1, p, p, p).unwrap(), &Centroider::Cog, &mut cx, &mut cy, NEVER).unwrap();
        // The box truncates the spot's wings a little asymmetrically; the shift is within 2 %.
        assert!((cx[0] - shift).abs() < 0.02 * shift && cy[0].abs() < 1e-5, "{cx:?} {cy:?}");
        let flat = vec![0.0; s * s];
        model.images(&flat, &array, 1.0, &mut image, NEVER).unwrap();
        let frame: Vec<f64> = image.iter().map(|&v| v as f64).collect();
        centroids(&frame, BoxLayout::new(1, p, p, p).unwrap(), &Centroider::Cog, &mut cx, &mut cy, NEVER).unwrap();
        assert!(cx[0].abs() < 1e-5 && cy[0].abs() < 1e-5, "{cx:?} {cy:?}");
    }
}
