//! Criterion benchmarks of the Rust core, every geometry: operator assembly, dense
//! reconstructor build and per-frame product (N = 16..64), sparse factorization and
//! per-frame solve, float64 and from the float32 factor (N = 16..256), Fourier per frame
//! (N = 16..256), centroiding and diffractive spot images (64² lenslets), CuReD (N =
//! 64..256). `cargo bench`, or e.g. `cargo bench -- sparse/hudgin` for one group.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use ndarray::Array3;
use std::hint::black_box;
use std::time::Duration;
use wfrecon::centroid::{Centroider, Layout};
use wfrecon::cured::CuReD;
use wfrecon::par::NEVER;
use wfrecon::spots::{LensletArray, SpotModel};
use wfrecon::tuning::{DEFAULT_CURED_DOMAIN, DEFAULT_MEMORY_LIMIT, SPOT_BINS_PER_PIXEL};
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
    let layout = Layout::new(1, side, side, p).unwrap();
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
            b.iter(|| wfrecon::centroid::centroids(&frame, layout, &method, &mut cx, &mut cy, NEVER).unwrap())
        });
    }
    group.bench_function(BenchmarkId::new("cog", "u16"), |b| {
        b.iter(|| wfrecon::centroid::centroids(&frame16, layout, &Centroider::Cog, &mut cx, &mut cy, NEVER).unwrap())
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

criterion_group!(benches, assembly, build, reconstruct, sparse, fourier, centroids, spots, cured);
criterion_main!(benches);
