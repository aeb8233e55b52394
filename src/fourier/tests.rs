use super::*;
use crate::core::reconstructor::Reconstructor;
use crate::core::testing::{circle, frames, lcg, least_squares, max_diff, slopes_of};
use crate::fourier::filters::transfer;
use ndarray::{Array2, Array3};
use std::f64::consts::PI;

/// Band-limited periodic phase on an n-torus: (amplitude, kx, ky, phase) modes.
const MODES: [(f64, f64, f64, f64); 3] = [(1.0, 1.0, 0.0, 0.3), (0.5, -1.0, 2.0, 1.9), (0.25, 3.0, 1.0, 1.0)];

fn periodic_phase(n: usize) -> Array2<f64> {
    Array2::from_shape_fn((n, n), |(r, c)| {
        let (y, x) = (2.0 * PI * r as f64 / n as f64, 2.0 * PI * c as f64 / n as f64);
        MODES.iter().map(|&(a, kx, ky, ph)| a * (kx * x + ky * y + ph).sin()).sum()
    })
}

fn reconstruct(f: &Fourier, sx: &Array3<f64>, sy: &Array3<f64>) -> Array3<f64> {
    let n = f.geometry().n();
    let mut out = Array3::zeros((sx.shape()[0], n, n));
    f.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap();
    out
}

/// `p` at the valid points with the unseen modes removed (piston; for Fried the two
/// checkerboard sublattices' means), NaN elsewhere: what an exact reconstructor returns.
fn expected(g: &Geometry, p: &Array2<f64>) -> Array3<f64> {
    let labels = g.null_space_labels().unwrap();
    let mut v: Vec<f64> = g.phase_points().iter().map(|&k| p.as_slice().unwrap()[k as usize]).collect();
    labels.remove(&mut v, &mut Vec::new());
    let mut out = Array3::from_elem((1, g.n(), g.n()), f64::NAN);
    g.scatter_phase(&v, &mut out.view_mut(), 0);
    out
}

fn assert_close(got: &Array3<f64>, want: &Array3<f64>, tol: f64, what: &str) {
    let (diff, scale) = max_diff(got, want);
    assert!(diff <= tol * scale.max(1.0), "{what}: max error {diff:.3e} (scale {scale:.3e})");
}

#[test]
fn periodic_is_exact_on_a_band_limited_periodic_phase_in_every_geometry() {
    let (n, h) = (16, 0.7);
    let p = periodic_phase(n);
    let at = |r: usize, c: usize| p[[r % n, c % n]];
    for kind in [Kind::Fried, Kind::Hudgin, Kind::Southwell] {
        let g = Geometry::new(kind, n, None, h).unwrap();
        // Full-torus slopes of each periodic model (eqs. 1-3 with wrap-around).
        let (sx, sy) = match kind {
            Kind::Hudgin => (
                Array3::from_shape_fn((1, n, n), |(_, r, c)| (at(r, c + 1) - at(r, c)) / h),
                Array3::from_shape_fn((1, n, n), |(_, r, c)| (at(r + 1, c) - at(r, c)) / h),
            ),
            Kind::Fried => (
                Array3::from_shape_fn((1, n, n), |(_, r, c)| {
                    (at(r, c + 1) + at(r + 1, c + 1) - at(r, c) - at(r + 1, c)) / (2.0 * h)
                }),
                Array3::from_shape_fn((1, n, n), |(_, r, c)| {
                    (at(r + 1, c) + at(r + 1, c + 1) - at(r, c) - at(r, c + 1)) / (2.0 * h)
                }),
            ),
            // Southwell: per mode, (s[c] + s[c+1]) / 2 = (p[c+1] - p[c]) / h gives
            // s = 2 tan(u/2) cos(...) a / h for p = a sin(...), u = 2π kx / n.
            Kind::Southwell => {
                let slope = |along_x: bool| {
                    Array3::from_shape_fn((1, n, n), |(_, r, c)| {
                        let (y, x) = (2.0 * PI * r as f64 / n as f64, 2.0 * PI * c as f64 / n as f64);
                        MODES
                            .iter()
                            .map(|&(a, kx, ky, ph)| {
                                let k = if along_x { kx } else { ky };
                                2.0 * (PI * k / n as f64).tan() * a * (kx * x + ky * y + ph).cos() / h
                            })
                            .sum()
                    })
                };
                (slope(true), slope(false))
            }
        };
        let f = Fourier::new(&g, Boundary::Periodic, None).unwrap();
        assert_close(&reconstruct(&f, &sx, &sy), &expected(&g, &p), 1e-10, kind.name());
    }
}

#[test]
fn extension_is_exact_on_the_square() {
    // Hudgin: any phase; Fried: polynomials (the boundary-row estimate; plain copies
    // were not); Southwell: where eq. 3 holds exactly (a quadratic's gradients).
    let n = 11;
    let h = 0.6;
    let rough = Array2::from_shape_fn((n, n), |(r, c)| ((r * 7 + c * 3) as f64 * 0.61).sin() + 0.02 * (r * c) as f64);
    let quartic = Array2::from_shape_fn((n, n), |(r, c)| {
        let (y, x) = (r as f64 * h, c as f64 * h);
        0.01 * x.powi(4) + 0.02 * y.powi(4) - 0.05 * x * y * y + x
    });
    for (kind, p) in [(Kind::Hudgin, &rough), (Kind::Fried, &quartic)] {
        let g = Geometry::new(kind, n, None, h).unwrap();
        let (sx, sy) = slopes_of(&g, p);
        let f = Fourier::new(&g, Boundary::Extension, None).unwrap();
        assert_close(&reconstruct(&f, &sx, &sy), &expected(&g, p), 1e-10, kind.name());
    }
    let g = Geometry::new(Kind::Southwell, n, None, h).unwrap();
    let q = |r: usize, c: usize| {
        let (y, x) = (r as f64 * h, c as f64 * h);
        (0.3 * x * x - 1.1 * x * y + 0.7 * y * y + 2.0 * x, 0.6 * x - 1.1 * y + 2.0, -1.1 * x + 1.4 * y)
    };
    let p = Array2::from_shape_fn((n, n), |(r, c)| q(r, c).0);
    let sx = Array3::from_shape_fn((1, n, n), |(_, r, c)| q(r, c).1);
    let sy = Array3::from_shape_fn((1, n, n), |(_, r, c)| q(r, c).2);
    let f = Fourier::new(&g, Boundary::Extension, None).unwrap();
    assert_close(&reconstruct(&f, &sx, &sy), &expected(&g, &p), 1e-10, "southwell");
}

#[test]
fn extension_is_exact_for_a_quadratic_on_a_circular_pupil() {
    for n in [6, 11, 16] {
        let mask = circle(n, 0.0);
        let p = Array2::from_shape_fn((n, n), |(r, c)| {
            let (y, x) = (r as f64 * 0.7, c as f64 * 0.7);
            0.3 * x * x - 1.1 * x * y + 0.7 * y * y + 2.0 * x - y
        });
        for kind in [Kind::Fried, Kind::Hudgin] {
            let g = Geometry::new(kind, n, Some(&mask), 0.7).unwrap();
            let (sx, sy) = slopes_of(&g, &p);
            let f = Fourier::new(&g, Boundary::Extension, None).unwrap();
            assert_close(&reconstruct(&f, &sx, &sy), &expected(&g, &p), 1e-10, kind.name());
        }
    }
}

#[test]
fn mirror_equals_least_squares_for_hudgin_and_southwell_and_is_close_for_fried() {
    // Any slopes for Hudgin and Southwell (the even extension is the least-squares
    // problem); Fried's seam cells are approximate: slopes of a smooth phase.
    for kind in [Kind::Hudgin, Kind::Southwell] {
        let g = Geometry::new(kind, 9, None, 1.3).unwrap();
        let (sx, sy) = frames(&g, &lcg(kind as u64, g.n_slopes()));
        let f = Fourier::new(&g, Boundary::Mirror, None).unwrap();
        assert_close(&reconstruct(&f, &sx, &sy), &least_squares(&g, &sx, &sy), 1e-9, kind.name());
    }
    let g = Geometry::new(Kind::Fried, 16, None, 1.0).unwrap();
    let p = Array2::from_shape_fn((16, 16), |(r, c)| {
        (0.21 * c as f64 + 0.1).sin() + (0.17 * r as f64 - 0.13 * c as f64).cos()
    });
    let (sx, sy) = slopes_of(&g, &p);
    let f = Fourier::new(&g, Boundary::Mirror, None).unwrap();
    assert_close(&reconstruct(&f, &sx, &sy), &least_squares(&g, &sx, &sy), 0.05, "fried");
}

#[test]
fn gerchberg_approaches_least_squares_on_a_pupil() {
    // Inconsistent (random) slopes on an annulus: the error to least squares falls as
    // the iterations grow, in every geometry.
    let n = 12;
    let mask = circle(n, 0.3);
    for kind in [Kind::Fried, Kind::Hudgin, Kind::Southwell] {
        let g = Geometry::new(kind, n, Some(&mask), 1.0).unwrap();
        let (sx, sy) = frames(&g, &lcg(7, g.n_slopes()));
        let lsq = least_squares(&g, &sx, &sy);
        let errors: Vec<f64> = [0, 10, 200]
            .iter()
            .map(|&it| {
                let f = Fourier::new(&g, Boundary::Gerchberg, Some(it)).unwrap();
                max_diff(&reconstruct(&f, &sx, &sy), &lsq).0
            })
            .collect();
        assert!(errors[2] < 0.5 * errors[1] && errors[1] < errors[0], "{kind:?}: {errors:?}");
    }
}

/// trace(R Rᵀ) / N² of a periodic filter on full-torus input, from unit slopes.
fn periodic_noise(f: &Fourier) -> f64 {
    let n = f.geometry().n();
    let m = 2 * n * n;
    let sx = Array3::from_shape_fn((m, n, n), |(q, r, c)| if q == r * n + c { 1.0 } else { 0.0 });
    let sy = Array3::from_shape_fn((m, n, n), |(q, r, c)| if q == n * n + r * n + c { 1.0 } else { 0.0 });
    reconstruct(f, &sx, &sy).iter().map(|v| v * v).sum::<f64>() / (n * n) as f64
}

#[test]
fn fried_filters_noise_propagation_matches_theory() {
    // A periodic filter F = h conj(G) / |G|² is circulant: unit white noise on all 2N²
    // torus slopes gives trace(R Rᵀ) = h² Σ_{|G|² > 0} 1 / |G|² (Parseval); waffle and
    // piston, where |G|² = 0, are removed. The modified-Hudgin |G|² is Hudgin's with the
    // zeroed row and column: it never comes near 0 at waffle, so it propagates less.
    let (n, h) = (8, 0.9);
    let g = Geometry::new(Kind::Fried, n, None, h).unwrap();
    let mut theory = [0.0; 2];
    for kx in 0..n {
        for ky in 0..n {
            for (t, model) in theory.iter_mut().zip([Model::Fried, Model::ModifiedHudgin]) {
                let (gx, gy) = transfer(model, kx, ky, n);
                let den = gx.norm_sqr() + gy.norm_sqr();
                if den > 1e-12 {
                    *t += h * h / den / (n * n) as f64;
                }
            }
        }
    }
    for (filter, want) in [(Filter::LeastSquares, theory[0]), (Filter::ModifiedHudgin, theory[1])] {
        let opts = Options { boundary: Boundary::Periodic, filter, ..Default::default() };
        let got = periodic_noise(&Fourier::build(&g, &opts).unwrap());
        assert!((got - want).abs() < 1e-12 * want, "{filter:?}: {got} vs {want}");
    }
    assert!(theory[1] < 0.7 * theory[0], "modified Hudgin {} vs least squares {}", theory[1], theory[0]);
}

#[test]
fn modified_hudgin_is_exact_for_a_phase_along_one_axis() {
    // p(x) only: v = 0, where the half-pitch shift e^{iv/2} is 1 and the Fried cell
    // average of two equal rows is the row's difference: the filter is exact.
    let (n, h) = (12, 0.5);
    let g = Geometry::new(Kind::Fried, n, None, h).unwrap();
    let opts = Options { boundary: Boundary::Periodic, filter: Filter::ModifiedHudgin, ..Default::default() };
    let f = Fourier::build(&g, &opts).unwrap();
    for along_x in [true, false] {
        let p = Array2::from_shape_fn((n, n), |(r, c)| {
            let t = 2.0 * PI * (if along_x { c } else { r }) as f64 / n as f64;
            t.sin() + 0.3 * (2.0 * t + 0.4).cos()
        });
        let at = |r: usize, c: usize| p[[r % n, c % n]];
        let sx = Array3::from_shape_fn((1, n, n), |(_, r, c)| {
            (at(r, c + 1) + at(r + 1, c + 1) - at(r, c) - at(r + 1, c)) / (2.0 * h)
        });
        let sy = Array3::from_shape_fn((1, n, n), |(_, r, c)| {
            (at(r + 1, c) + at(r + 1, c + 1) - at(r, c) - at(r, c + 1)) / (2.0 * h)
        });
        assert_close(&reconstruct(&f, &sx, &sy), &expected(&g, &p), 1e-10, "modified Hudgin");
    }
}

#[test]
fn iterations_zero_frames_and_stop() {
    let g = Geometry::new(Kind::Hudgin, 8, None, 1.0).unwrap();
    assert!(Fourier::new(&g, Boundary::Extension, Some(3)).is_err());
    assert!(Fourier::new(&g, Boundary::Gerchberg, Some(MAX_ITERATIONS + 1)).is_err());
    assert_eq!(Fourier::new(&g, Boundary::Gerchberg, None).unwrap().iterations(), DEFAULT_ITERATIONS);
    let f = Fourier::new(&g, Boundary::Gerchberg, Some(MAX_ITERATIONS)).unwrap();
    let (sx, sy) = (Array3::zeros((0, 8, 7)), Array3::zeros((0, 7, 8)));
    f.reconstruct(sx.view(), sy.view(), Array3::zeros((0, 8, 8)).view_mut()).unwrap();
    let (sx, sy) = frames(&g, &lcg(1, g.n_slopes()));
    let mut out = Array3::zeros((1, 8, 8));
    let stop = || true;
    assert_eq!(f.reconstruct_until(sx.view(), sy.view(), out.view_mut(), &stop), Err(WfError::Interrupted));
}
