//! Criterion benchmarks of the Rust core, every geometry: operator assembly, dense
//! reconstructor build and per-frame product (N = 16..64), sparse factorization and
//! per-frame solve, float64 and from the float32 factor (N = 16..256), Fourier per frame
//! (N = 16..256), centroiding and diffractive spot images (64² lenslets), CuReD (N =
//! 64..256). `cargo bench`, or e.g. `cargo bench -- sparse/hudgin` for one group.
//! `fourier-floor`: a periodic Hudgin frame beside the bare transforms it calls (the
//! floor of this design with rustfft's kernels), float64 and float32, N = 64..512.
//! `rtc`: the real-time pipeline's frame (16 x 16 px lenslets, uint16) to commands with CuReD
//! and the mirror's fit, 40 to 80 lenslets (benches/rtc.py measures latency and jitter).

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use ndarray::Array3;
use std::hint::black_box;
use std::time::Duration;
use wfrecon::core::par::NEVER;
use wfrecon::core::reconstructor::DEFAULT_MEMORY_LIMIT;
use wfrecon::cured::CuReD;
use wfrecon::cured::DEFAULT_CURED_DOMAIN;
use wfrecon::fourier::Options;
use wfrecon::sensor::centroid::{BoxLayout, Centroider};
use wfrecon::sensor::spots::SPOT_BINS_PER_PIXEL;
use wfrecon::sensor::spots::{LensletArray, SpotModel};
use wfrecon::{Boundary, Fourier, Geometry, Kind, LeastSquares, Method, Reconstructor};

const KINDS: [Kind; 3] = [Kind::Fried, Kind::Hudgin, Kind::Southwell];

fn slopes(g: &Geometry, frames: usize) -> (Array3<f64>, Array3<f64>) {
    let ((xr, xc), (yr, yc)) = g.slope_shapes();
    let sx = Array3::from_shape_fn((frames, xr, xc), |(f, r, c)| ((f * 7 + r * 3 + c) as f64 * 0.37).sin());
    let sy = Array3::from_shape_fn((frames, yr, yc), |(f, r, c)| ((f * 5 + r + c * 11) as f64 * 0.23).cos());
    (sx, sy)
}

fn assembly(c: &mut Criterion) {
    let mut group = c.benchmark_group("operators");
    for kind in KINDS {
        for n in [16, 32, 64] {
            let g = Geometry::new(kind, n, None, 1.0).unwrap();
            group.bench_with_input(BenchmarkId::new(kind.name(), n), &g, |b, g| b.iter(|| black_box(g.operators())));
        }
    }
    group.finish();
}

fn build(c: &mut Criterion) {
    let mut group = c.benchmark_group("build");
    group.sample_size(10).measurement_time(Duration::from_secs(8));
    for kind in KINDS {
        for n in [16, 32, 64] {
            let g = Geometry::new(kind, n, None, 1.0).unwrap();
            group.bench_with_input(BenchmarkId::new(kind.name(), n), &g, |b, g| {
                b.iter(|| black_box(LeastSquares::new(g, Method::Dense, DEFAULT_MEMORY_LIMIT).unwrap()))
            });
        }
    }
    group.finish();
}

fn reconstruct(c: &mut Criterion) {
    let mut group = c.benchmark_group("reconstruct");
    for kind in KINDS {
        for n in [16, 32, 64] {
            let g = Geometry::new(kind, n, None, 1.0).unwrap();
            let lsq = LeastSquares::new(&g, Method::Dense, DEFAULT_MEMORY_LIMIT).unwrap();
            let (sx, sy) = slopes(&g, 1);
            let mut out = Array3::zeros((1, n, n));
            group.bench_function(BenchmarkId::new(kind.name(), n), |b| {
                b.iter(|| lsq.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap())
            });
        }
    }
    group.finish();
}

fn fourier(c: &mut Criterion) {
    let mut group = c.benchmark_group("fourier");
    for kind in KINDS {
        for n in [16, 64, 128, 256] {
            for boundary in [Boundary::Periodic, Boundary::Extension] {
                let g = Geometry::new(kind, n, None, 1.0).unwrap();
                let f = Fourier::new(&g, boundary, None).unwrap();
                let (sx, sy) = slopes(&g, 1);
                let mut out = Array3::zeros((1, n, n));
                group.bench_function(BenchmarkId::new(format!("{}/{}", kind.name(), boundary.name()), n), |b| {
                    b.iter(|| f.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap())
                });
            }
        }
    }
    group.finish();
}

/// The transforms of one periodic frame and nothing else, as `Fourier::phase_spectrum` and
/// `inverse_real` call them: P forward rows, a transpose, P forward rows, P/2 + 1 inverse
/// rows, a transpose, P real-output inverse rows. Written out here (not called from the
/// crate) so that the floor stays the library kernels' and not this crate's code.
struct Transforms<T: rustfft::FftNum> {
    p: usize,
    fwd: std::sync::Arc<dyn rustfft::Fft<T>>,
    inv: std::sync::Arc<dyn rustfft::Fft<T>>,
    inv_real: std::sync::Arc<dyn realfft::ComplexToReal<T>>,
    buf: Vec<rustfft::num_complex::Complex<T>>,
    tmp: Vec<rustfft::num_complex::Complex<T>>,
    half: Vec<rustfft::num_complex::Complex<T>>,
    fft: Vec<rustfft::num_complex::Complex<T>>,
    c2r: Vec<rustfft::num_complex::Complex<T>>,
    grid: Vec<T>,
}

impl<T: rustfft::FftNum> Transforms<T> {
    fn new(p: usize) -> Self {
        let mut planner = rustfft::FftPlanner::<T>::new();
        let (fwd, inv) = (planner.plan_fft_forward(p), planner.plan_fft_inverse(p));
        let inv_real = realfft::RealFftPlanner::<T>::new().plan_fft_inverse(p);
        let zero = rustfft::num_complex::Complex::new(T::zero(), T::zero());
        let scratch = fwd.get_inplace_scratch_len().max(inv.get_inplace_scratch_len());
        let buf = (0..p * p)
            .map(|k| rustfft::num_complex::Complex::new(T::from_f64((k as f64).sin()).unwrap(), T::zero()))
            .collect();
        Transforms {
            p,
            buf,
            tmp: vec![zero; p * p],
            half: vec![zero; p * (p / 2 + 1)],
            fft: vec![zero; scratch],
            c2r: vec![zero; inv_real.get_scratch_len()],
            grid: vec![T::zero(); p * p],
            fwd,
            inv,
            inv_real,
        }
    }

    fn run(&mut self) {
        let (p, h) = (self.p, self.p / 2 + 1);
        self.fwd.process_with_scratch(&mut self.buf, &mut self.fft);
        transpose::transpose(&self.buf, &mut self.tmp, p, p);
        self.fwd.process_with_scratch(&mut self.tmp, &mut self.fft);
        self.inv.process_with_scratch(&mut self.tmp[..h * p], &mut self.fft);
        transpose::transpose(&self.tmp[..h * p], &mut self.half, p, h);
        for (row, out) in self.half.chunks_exact_mut(h).zip(self.grid.chunks_exact_mut(p)) {
            row[0].im = T::zero();
            row[h - 1].im = T::zero();
            self.inv_real.process_with_scratch(row, out, &mut self.c2r).unwrap();
        }
    }
}

fn fourier_floor(c: &mut Criterion) {
    let mut group = c.benchmark_group("fourier-floor");
    for n in [64, 256, 512] {
        let g = Geometry::new(Kind::Hudgin, n, None, 1.0).unwrap();
        let (sx, sy) = slopes(&g, 1);
        let mut out = Array3::zeros((1, n, n));
        for single in [false, true] {
            let dtype = if single { "f32" } else { "f64" };
            let options = Options { boundary: Boundary::Periodic, single, ..Default::default() };
            let f = Fourier::build(&g, &options).unwrap();
            group.bench_function(BenchmarkId::new(format!("frame-{dtype}"), n), |b| {
                b.iter(|| f.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap())
            });
            if single {
                let mut t = Transforms::<f32>::new(n);
                group.bench_function(BenchmarkId::new("transforms-f32", n), |b| b.iter(|| t.run()));
            } else {
                let mut t = Transforms::<f64>::new(n);
                group.bench_function(BenchmarkId::new("transforms-f64", n), |b| b.iter(|| t.run()));
            }
        }
    }
    group.finish();
}

fn sparse(c: &mut Criterion) {
    let mut group = c.benchmark_group("sparse");
    group.sample_size(20);
    for kind in KINDS {
        for n in [16, 64, 128, 256] {
            let g = Geometry::new(kind, n, None, 1.0).unwrap();
            group.bench_with_input(BenchmarkId::new(format!("{}/build", kind.name()), n), &g, |b, g| {
                b.iter(|| black_box(LeastSquares::new(g, Method::Sparse, DEFAULT_MEMORY_LIMIT).unwrap()))
            });
            let lsq = LeastSquares::new(&g, Method::Sparse, DEFAULT_MEMORY_LIMIT).unwrap();
            let (sx, sy) = slopes(&g, 1);
            let mut out = Array3::zeros((1, n, n));
            group.bench_function(BenchmarkId::new(format!("{}/frame", kind.name()), n), |b| {
                b.iter(|| lsq.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap())
            });
            // The float32 copy of the factor (dtype="float32").
            let options = wfrecon::lstsq::Options { method: Method::Sparse, single: true, ..Default::default() };
            let single = LeastSquares::build(&g, &options, NEVER).unwrap();
            group.bench_function(BenchmarkId::new(format!("{}/frame-f32", kind.name()), n), |b| {
                b.iter(|| single.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap())
            });
        }
    }
    group.finish();
}

/// Centroiding a 1024² frame of 16² px boxes (64² lenslets), float32 and uint16, each method.
fn centroids(c: &mut Criterion) {
    let (p, lenslets) = (16, 64);
    let side = p * lenslets;
    let layout = BoxLayout::new(1, side, side, p).unwrap();
    let frame: Vec<f32> = (0..side * side).map(|i| 1.0 + ((i * 7919) % 1000) as f32).collect();
    let frame16: Vec<u16> = frame.iter().map(|&v| v as u16).collect();
    let (mut cx, mut cy) = (vec![0.0; lenslets * lenslets], vec![0.0; lenslets * lenslets]);
    let mut group = c.benchmark_group("centroids");
    let template: Vec<f64> = (0..p * p).map(|i| if i % p == p / 2 || i / p == p / 2 { 1.0 } else { 0.1 }).collect();
    for (name, method) in [
        ("cog", Centroider::Cog),
        ("tcog", Centroider::Tcog { threshold: 0.2 }),
        ("wcog", Centroider::Wcog { fwhm: 4.0 }),
        ("brightest", Centroider::Brightest { window: 5 }),
        ("correlation", Centroider::Correlation { templates: template.clone() }),
    ] {
        group.bench_function(BenchmarkId::new(name, "f32"), |b| {
            b.iter(|| wfrecon::sensor::centroid::centroids(&frame, layout, &method, &mut cx, &mut cy, NEVER).unwrap())
        });
    }
    group.bench_function(BenchmarkId::new("cog", "u16"), |b| {
        b.iter(|| {
            wfrecon::sensor::centroid::centroids(&frame16, layout, &Centroider::Cog, &mut cx, &mut cy, NEVER).unwrap()
        })
    });
    group.finish();
}

/// Diffractive spot images: 64² Southwell lenslets, 8 screen cells each, Nyquist (K = 32).
fn spots(c: &mut Criterion) {
    let (n, q) = (64, 8);
    let s = n * q + 1;
    let screen: Vec<f64> =
        (0..s * s).map(|i| ((i % s) as f64 * 0.013).sin() + ((i / s) as f64 * 0.021).cos()).collect();
    let origins: Vec<usize> = (0..n).map(|i| i * q).collect();
    let lit = vec![true; n * n];
    let array = LensletArray { samples: s, row_origins: &origins, col_origins: &origins, lit: &lit };
    let mut group = c.benchmark_group("spots");
    group.sample_size(20);
    for p in [8, 16] {
        let model = SpotModel::new(q, p, SPOT_BINS_PER_PIXEL, q * 2 * SPOT_BINS_PER_PIXEL).unwrap();
        let mut out = vec![0.0f32; n * n * p * p];
        group.bench_function(BenchmarkId::new("southwell 64x64", p), |b| {
            b.iter(|| model.images(&screen, &array, 1.0, &mut out, NEVER).unwrap())
        });
    }
    group.finish();
}

/// CuReD per frame (Fried, domains of 8 lenslets), N = 64..256.
fn cured(c: &mut Criterion) {
    let mut group = c.benchmark_group("cured");
    for n in [64, 128, 256] {
        let g = Geometry::new(Kind::Fried, n, None, 1.0).unwrap();
        let rec = CuReD::new(&g, DEFAULT_CURED_DOMAIN).unwrap();
        let (sx, sy) = slopes(&g, 1);
        let mut out = Array3::zeros((1, n, n));
        group.bench_function(BenchmarkId::new("fried", n), |b| {
            b.iter(|| rec.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap())
        });
    }
    group.finish();
}

fn rtc(c: &mut Criterion) {
    use std::sync::Arc;
    use wfrecon::control::realtime::{Controller, Lenslets, MirrorFit, RealTime};
    let mut group = c.benchmark_group("rtc");
    let p = 16;
    for lenslets in [40, 64, 80] {
        let n = lenslets + 1;
        let g = Geometry::new(Kind::Fried, n, None, 0.1).unwrap();
        // A spot per box: a Gaussian of 2 px sigma, moved by a smooth pattern of up to 1 px.
        let side = lenslets * p;
        let frame: Vec<u16> = (0..side * side)
            .map(|k| {
                let (y, x) = (k / side, k % side);
                let (ly, lx) = (y / p, x / p);
                let dx = (ly as f64 * 0.3).sin() + 7.5;
                let dy = (lx as f64 * 0.2).cos() + 7.5;
                let (u, v) = ((x % p) as f64 - dx, (y % p) as f64 - dy);
                (4000.0 * (-(u * u + v * v) / 8.0).exp()) as u16
            })
            .collect();
        let all: Vec<u32> = (0..(lenslets * lenslets) as u32).collect();
        let lens =
            Lenslets { boxes: all.clone(), slopes: all, reference: vec![[0.0, 0.0]; lenslets * lenslets], scale: 1.0 };
        // The Gaussian mirror's influence between actuators (coupling 0.35), within 3 pitches.
        let f = |d: usize| if d > 3 { 0.0 } else { 0.35f64.powi((d * d) as i32) };
        let mut triplets = Vec::new();
        for a in 0..n * n {
            for b in 0..n * n {
                let (dy, dx) = ((a / n).abs_diff(b / n), (a % n).abs_diff(b % n));
                if dy <= 3 && dx <= 3 {
                    triplets.push((a, b, f(dy) * f(dx)));
                }
            }
        }
        let fit = MirrorFit::new(n * n, &triplets).unwrap();
        let rec: Arc<dyn Reconstructor + Send + Sync> = Arc::new(CuReD::new(&g, DEFAULT_CURED_DOMAIN).unwrap());
        let controller = Controller { gain: 0.5, leak: 1.0, clip: f64::INFINITY };
        let mut rt =
            RealTime::new(side, side, p, Centroider::Cog, rec, false, lens, Some(fit), controller, 1 << 16).unwrap();
        let mut out = vec![0.0; n * n];
        group.bench_function(BenchmarkId::new("cured+fit", lenslets), |b| {
            b.iter(|| rt.step(black_box(&frame[..]), &mut out).unwrap())
        });
    }
    group.finish();
}

criterion_group!(benches, assembly, build, reconstruct, sparse, fourier, fourier_floor, centroids, spots, cured, rtc);
criterion_main!(benches);
