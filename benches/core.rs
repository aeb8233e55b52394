//! Criterion benchmarks of the Rust core, every geometry: operator assembly, dense
//! reconstructor build and per-frame product (N = 16..64), sparse factorization and
//! per-frame solve (N = 16..256), Fourier per frame (N = 16..256). `cargo bench`, or e.g.
//! `cargo bench -- sparse/hudgin` for one group.

use criterion::{BenchmarkId, Criterion, criterion_group, criterion_main};
use ndarray::Array3;
use std::hint::black_box;
use std::time::Duration;
use wfrecon::tuning::DEFAULT_MEMORY_LIMIT;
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
        }
    }
    group.finish();
}

criterion_group!(benches, assembly, build, reconstruct, sparse, fourier);
criterion_main!(benches);
