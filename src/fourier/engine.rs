//! The float64/float32 execution of a Fourier reconstructor: the transforms (rustfft, and
//! realfft for the real-output inverse), the filters converted once into the transforms'
//! float type, the per-thread scratch, and the passes of one frame: forward transform and
//! filter (`phase_spectrum`), complex inverse (Gerchberg's model slopes), real inverse (the
//! phase). One large frame's passes split their rows over two threads.

use crate::core::error::{Result, try_collect};
use crate::core::par;
use crate::core::pool::Pool;
use crate::core::reconstructor::Value;
use realfft::{ComplexToReal, RealFftPlanner};
use rustfft::num_complex::{Complex, Complex64};
use rustfft::num_traits::Float;
use rustfft::{Fft, FftNum, FftPlanner};
use std::sync::Arc;

/// The float type of the transforms and filters: f64, or f32 (`dtype="float32"`: half the
/// bytes and twice the SIMD lanes per pass; phases out stay float64). Read back as float64
/// with `Value::f`; `of` rounds a float64 into it.
pub trait Real: FftNum + Float + Value {
    fn of(v: f64) -> Self;
    /// The largest slope magnitude (at unit pitch) a frame takes directly: the transforms
    /// grow values by at most P² (P <= 2 MAX_N = 2^15) and the filters by about P, so 2^60
    /// of headroom below the type's range. Larger finite slopes are `WfError::Overflow`,
    /// which the caller answers by reconstructing them scaled (`reconstructor::scaled`).
    const SAFE_SLOPE: f64;
}

impl Real for f64 {
    const SAFE_SLOPE: f64 = 8.98846567431158e288; // 2^(1024 - 64)
    #[inline(always)]
    fn of(v: f64) -> f64 {
        v
    }
}

impl Real for f32 {
    const SAFE_SLOPE: f64 = 2.9514790517935283e20; // 2^68 = 2^(128 - 60)
    #[inline(always)]
    fn of(v: f64) -> f32 {
        v as f32
    }
}

pub(super) fn complex_of<T: Real>(z: Complex64) -> Complex<T> {
    Complex::new(T::of(z.re), T::of(z.im))
}

pub(super) struct Scratch<T> {
    pub(super) buf: Vec<Complex<T>>,
    pub(super) tmp: Vec<Complex<T>>,
    pub(super) fft: Vec<Complex<T>>,
    /// The second thread's FFT and real-inverse scratch when one frame's work is split.
    pub(super) fft2: Vec<Complex<T>>,
    pub(super) c2r2: Vec<Complex<T>>,
    /// Split this call's frame over two threads (one large frame, a second core free).
    pub(super) two: bool,
    /// Half spectrum, P rows of P/2 + 1, for the real-output inverse along x.
    pub(super) half: Vec<Complex<T>>,
    /// The phase on the torus, P x P.
    pub(super) grid: Vec<T>,
    pub(super) c2r: Vec<Complex<T>>,
    /// C-order copies of strided input frames; Southwell edge averages.
    pub(super) sx: Vec<f64>,
    pub(super) sy: Vec<f64>,
    pub(super) ex: Vec<f64>,
    pub(super) ey: Vec<f64>,
    pub(super) means: Vec<f64>,
    /// The extension's loop sums, one per line of the torus.
    pub(super) line_sums: Vec<f64>,
}

/// The transforms, filters and scratch in one float type.
pub(super) struct Engine<T> {
    /// Side of the torus the transforms are planned for.
    p: usize,
    pub(super) fwd: Arc<dyn Fft<T>>,
    pub(super) inv: Arc<dyn Fft<T>>,
    /// Real-output inverse along x (half the work of a complex one).
    pub(super) inv_real: Arc<dyn ComplexToReal<T>>,
    /// Filters in the transposed spectrum layout (index kx * P + ky), 1/P² included:
    /// Φ̂(k) = Ẑ(k) fa(k) + conj(Ẑ(-k)) fb(k) with Ẑ the transform of sx + i sy.
    pub(super) fa: Vec<Complex<T>>,
    pub(super) fb: Vec<Complex<T>>,
    /// Gerchberg: the filters of its iterations, which give the spectrum of the estimate's
    /// model slopes, (Gx + i Gy) / h · Φ̂, in one pass: the least-squares filters times
    /// (Gx + i Gy) / h, multiplied once here instead of over the spectrum every iteration.
    /// Least-squares with a Wiener filter too (a Wiener filter does not invert the model, so
    /// its model slopes would not converge to the measured ones); `fa`, `fb` make the final
    /// pass.
    pub(super) iteration_filters: Option<FilterPair<T>>,
    /// Scratch for each thread that reconstructed at once (a pool: after warm-up a call
    /// allocates nothing).
    pub(super) scratch: Pool<Scratch<T>>,
}

/// The two filters (fa, fb) of one pass.
pub(super) type FilterPair<T> = (Vec<Complex<T>>, Vec<Complex<T>>);

pub(super) enum Precision {
    Double(Engine<f64>),
    Single(Engine<f32>),
}

impl<T: Real> Engine<T> {
    /// The engine of filters computed in float64 (converted once), planned for P.
    pub(super) fn new(
        p: usize,
        fa: &[Complex64],
        fb: &[Complex64],
        iteration: Option<&(Vec<Complex64>, Vec<Complex64>)>,
    ) -> Result<Engine<T>> {
        let what = "the Fourier filters";
        let convert = |v: &[Complex64]| try_collect(v.iter().map(|&z| complex_of::<T>(z)), what);
        let mut planner = FftPlanner::<T>::new();
        Ok(Engine {
            p,
            fwd: planner.plan_fft_forward(p),
            inv: planner.plan_fft_inverse(p),
            inv_real: RealFftPlanner::<T>::new().plan_fft_inverse(p),
            fa: convert(fa)?,
            fb: convert(fb)?,
            iteration_filters: match iteration {
                Some((a, b)) => Some((convert(a)?, convert(b)?)),
                None => None,
            },
            scratch: Pool::default(),
        })
    }
}

/// `fft` over the rows (P long) of `buf`, on two threads with `two` (each half of the rows
/// with its own scratch: rustfft's plans are shared, read-only).
pub fn rows_fft<T: FftNum>(
    fft: &dyn Fft<T>,
    buf: &mut [Complex<T>],
    p: usize,
    scratch: &mut [Complex<T>],
    spare: &mut [Complex<T>],
    two: bool,
) {
    let rows = buf.len() / p;
    if two && rows >= 2 {
        let (lo, hi) = buf.split_at_mut(rows / 2 * p);
        par::both(|| fft.process_with_scratch(lo, scratch), || fft.process_with_scratch(hi, spare));
    } else {
        fft.process_with_scratch(buf, scratch);
    }
}

/// `input` (rows x cols, row-major) transposed into `out` (cols x rows), the transpose
/// crate's; with `two`, each thread writes half of `out`'s rows, reading the columns it
/// needs in tiles (the crate transposes whole matrices only, not a range of output rows).
fn transpose_split<T: Copy + Send + Sync>(input: &[T], out: &mut [T], cols: usize, rows: usize, two: bool) {
    if !two {
        transpose::transpose(input, out, cols, rows);
        return;
    }
    const TILE: usize = 32;
    let part = |first: usize, out: &mut [T]| {
        let count = out.len() / rows;
        for c0 in (0..count).step_by(TILE) {
            for r0 in (0..rows).step_by(TILE) {
                for c in c0..(c0 + TILE).min(count) {
                    let column = first + c;
                    let dst = &mut out[c * rows..(c + 1) * rows];
                    for r in r0..(r0 + TILE).min(rows) {
                        dst[r] = input[r * cols + column];
                    }
                }
            }
        }
    };
    let mid = cols / 2;
    let (lo, hi) = out.split_at_mut(mid * rows);
    par::both(|| part(0, lo), || part(mid, hi));
}

impl<T: Real> Engine<T> {
    /// s.buf (torus slopes, row-major) -> s.tmp (phase spectrum, or with Gerchberg's
    /// iteration filters its model slopes' spectrum; transposed layout [kx][ky]), for the
    /// first `rows` values of kx.
    pub(super) fn phase_spectrum(&self, s: &mut Scratch<T>, rows: usize, fa: &[Complex<T>], fb: &[Complex<T>]) {
        let p = self.p;
        rows_fft(&*self.fwd, &mut s.buf, p, &mut s.fft, &mut s.fft2, s.two);
        transpose_split(&s.buf, &mut s.tmp, p, p, s.two);
        rows_fft(&*self.fwd, &mut s.tmp, p, &mut s.fft, &mut s.fft2, s.two);
        // Φ̂(k) = Ẑ(k) fa(k) + conj(Ẑ(-k)) fb(k); -k = ((p - kx) % p, (p - ky) % p).
        let spectrum = &s.tmp;
        let filter = |first: usize, out: &mut [Complex<T>]| {
            for (i, o) in out.chunks_exact_mut(p).enumerate() {
                let kx = first + i;
                let nkx = (p - kx) % p;
                let (z, zn) = (&spectrum[kx * p..(kx + 1) * p], &spectrum[nkx * p..(nkx + 1) * p]);
                let (fa, fb) = (&fa[kx * p..(kx + 1) * p], &fb[kx * p..(kx + 1) * p]);
                o[0] = z[0] * fa[0] + zn[0].conj() * fb[0];
                for ky in 1..p {
                    o[ky] = z[ky] * fa[ky] + zn[p - ky].conj() * fb[ky];
                }
            }
        };
        let out = &mut s.buf[..rows * p];
        if s.two {
            let (lo, hi) = out.split_at_mut(rows / 2 * p);
            par::both(|| filter(0, lo), || filter(rows / 2, hi));
        } else {
            filter(0, out);
        }
        std::mem::swap(&mut s.buf, &mut s.tmp);
    }

    /// s.tmp (spectrum, transposed layout) -> s.buf (complex field, row-major).
    pub(super) fn inverse_complex(&self, s: &mut Scratch<T>) {
        let p = self.p;
        rows_fft(&*self.inv, &mut s.tmp, p, &mut s.fft, &mut s.fft2, s.two);
        transpose_split(&s.tmp, &mut s.buf, p, p, s.two);
        rows_fft(&*self.inv, &mut s.buf, p, &mut s.fft, &mut s.fft2, s.two);
    }

    /// s.tmp (Hermitian spectrum, transposed layout, rows kx = 0..=P/2 used) -> s.grid
    /// (real phase, row-major): complex inverse along y on the half spectrum, then a
    /// real-output inverse along x.
    pub(super) fn inverse_real(&self, s: &mut Scratch<T>) {
        let p = self.p;
        let h = p / 2 + 1;
        rows_fft(&*self.inv, &mut s.tmp[..h * p], p, &mut s.fft, &mut s.fft2, s.two);
        transpose_split(&s.tmp[..h * p], &mut s.half, p, h, s.two);
        let inverse = |half: &mut [Complex<T>], grid: &mut [T], c2r: &mut [Complex<T>]| {
            for (row, out) in half.chunks_exact_mut(h).zip(grid.chunks_exact_mut(p)) {
                // Exactly real in theory at kx = 0 (and P/2 for even P); drop the rounding.
                row[0].im = T::zero();
                if p.is_multiple_of(2) {
                    row[h - 1].im = T::zero();
                }
                self.inv_real.process_with_scratch(row, out, c2r).expect("buffer sizes fixed at construction");
            }
        };
        if s.two {
            let mid = p / 2;
            let (half_lo, half_hi) = s.half.split_at_mut(mid * h);
            let (grid_lo, grid_hi) = s.grid.split_at_mut(mid * p);
            let (c2r, c2r2) = (&mut s.c2r, &mut s.c2r2);
            par::both(|| inverse(half_lo, grid_lo, c2r), || inverse(half_hi, grid_hi, c2r2));
        } else {
            inverse(&mut s.half, &mut s.grid, &mut s.c2r);
        }
    }
}
