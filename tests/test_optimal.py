"""Minimum-variance reconstruction: the turbulence covariances (quadrature against twice the
nodes and against Monte Carlo), MAP against its formula and against least squares on
noisy and aliased slopes, the Wiener filters against a numpy version, and the weighted and
regularised least squares they build on."""

import math

import numpy as np
import pytest
import scipy.special

import wfrecon as wfr
from wfrecon.atmosphere import screens, statistics

R0, L0 = 0.15, 25.0


def vk_covariance(r, r0, L0):
    """B(r) of von Kármán turbulence, rad² (the textbook form, independent of wfrecon's D)."""
    x = 2 * np.pi * np.maximum(r, 1e-300) / L0
    c = (
        (L0 / r0) ** (5 / 3)
        * 2 ** (-5 / 6)
        * math.gamma(11 / 6)
        / math.pi ** (8 / 3)
        * (24 / 5 * math.gamma(6 / 5)) ** (5 / 6)
    )
    return np.where(r > 0, c * x ** (5 / 6) * scipy.special.kv(5 / 6, x), c * 2 ** (-1 / 6) * math.gamma(5 / 6))


@pytest.mark.parametrize("kind", wfr.GEOMETRIES)
@pytest.mark.parametrize("L0", [L0, math.inf])
def test_slope_covariances_converge(kind, L0):
    """The quadrature against twice its nodes, near and far: < 1e-7 relative."""
    g = wfr.Geometry(kind, 8, mask=wfr.circular_mask(8), pitch=0.2)
    c = statistics.slope_covariance(g, R0, L0)
    p = statistics.phase_slope_covariance(g, R0, L0)
    saved = statistics.FAR_NODES
    try:
        statistics.FAR_NODES = 24
        c2 = statistics.slope_covariance(g, R0, L0, nodes=24)
        p2 = statistics.phase_slope_covariance(g, R0, L0, nodes=24)
    finally:
        statistics.FAR_NODES = saved
    assert np.abs(c - c2).max() < 1e-7 * np.abs(c).max()
    assert np.abs(p - p2).max() < 1e-7 * np.abs(p).max()
    np.testing.assert_array_equal(c, c.T)
    assert np.linalg.eigvalsh(c).min() > 0


@pytest.mark.parametrize("kind", wfr.GEOMETRIES)
def test_slope_covariance_matches_the_sensor_on_screens(kind):
    """3000 von Kármán screens through ShackHartmann: the sample covariance of the slopes
    against the theory; the diagonal's mean within 2 % (a sample variance from 3000 draws
    has a 2.6 % standard error each; the mean over 50 entries ~0.5 %; the FFT screens' own
    structure function is within 3 %)."""
    g = wfr.Geometry(kind, 6, pitch=0.2)
    sensor = wfr.ShackHartmann(g, oversample=8)
    rng = np.random.default_rng(1)
    slopes = []
    for _ in range(3000):
        screen = screens.von_karman(sensor.lattice_size, pixel_scale=0.2 / 8, r0=0.1, L0=20.0, rng=rng)
        slopes.append(g.stack_slopes(*sensor.slopes(screen)))
    empirical = np.cov(np.array(slopes).T)
    theory = statistics.slope_covariance(g, 0.1, 20.0)
    ratio = np.diag(empirical) / np.diag(theory)
    assert abs(ratio.mean() - 1) < 0.02, ratio.mean()
    # Off the diagonal: the largest deviation is a few sampling standard errors.
    assert np.abs(empirical - theory).max() < 0.12 * np.abs(theory).max()


def test_laplacian_variance_formula():
    """16 D(h) - 4 D(√2 h) - 2 D(2h); for Kolmogorov 6.88 (h/r0)^(5/3) (16 - 4·2^(5/6) - 2·2^(5/3))."""
    h = 0.3
    kolmogorov = 6.883877 * (h / R0) ** (5 / 3) * (16 - 4 * 2 ** (5 / 6) - 2 * 2 ** (5 / 3))
    assert statistics.laplacian_variance(h, R0) == pytest.approx(kolmogorov, rel=1e-6)
    assert statistics.laplacian_variance(h, R0, L0) < statistics.laplacian_variance(h, R0)


@pytest.mark.parametrize("kind", wfr.GEOMETRIES)
def test_point_map_is_its_formula(kind):
    """R = C Aᵀ (A C Aᵀ + D Cn Dᵀ)⁻¹ D, piston removed, with C from B(r) directly (not the
    structure function wfrecon uses): equal to 1e-8 on a pupil, scalar and per-slope noise."""
    g = wfr.Geometry(kind, 7, mask=wfr.circular_mask(7), pitch=0.15)
    a, d = (op.toarray() for op in g.operators())
    rows, cols = np.nonzero(g.mask)
    c = vk_covariance(0.15 * np.hypot(cols[:, None] - cols[None, :], rows[:, None] - rows[None, :]), R0, L0)
    (xr, xc), (yr, yc) = g.slope_shapes
    rng = np.random.default_rng(0)
    for noise in [4.0, (rng.uniform(1, 6, (xr, xc)), rng.uniform(1, 6, (yr, yc)))]:
        sigma = g.stack_slopes(*noise) if isinstance(noise, tuple) else noise
        cn = np.diag(np.broadcast_to(np.square(sigma), (g.n_slopes,)))
        r = c @ a.T @ np.linalg.solve(a @ c @ a.T + d @ cn @ d.T, d)
        r -= r.mean(axis=0)
        got = wfr.MAP(g, r0=R0, L0=L0, noise=noise, aliasing=False, method="dense").matrix()
        assert np.abs(got - r).max() < 1e-8 * np.abs(r).max()


def residuals(g, recs, pitch, r0, noise_rad, trials=60, seed=0):
    """RMS residual (rad, piston removed) of each reconstructor over von Kármán screens
    through the sensor, with white slope noise of `noise_rad` rad per pitch."""
    sensor = wfr.ShackHartmann(wfr.Geometry(g.kind, g.n, pitch=pitch), oversample=8)
    rng, noise_rng = np.random.default_rng(seed), np.random.default_rng(seed + 1)
    sigma = noise_rad / pitch
    out = {k: [] for k in recs}
    for _ in range(trials):
        screen = screens.von_karman(sensor.lattice_size, pixel_scale=pitch / 8, r0=r0, L0=L0, rng=rng)
        sx, sy = sensor.slopes(screen)
        sx = sx + sigma * noise_rng.standard_normal(sx.shape)
        sy = sy + sigma * noise_rng.standard_normal(sy.shape)
        truth = sensor.truth(screen)
        for k, r in recs.items():
            out[k].append(wfr.residual_rms(truth, r.reconstruct(sx, sy), mask=g.mask))
    return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in out.items()}


def maps(g, noise_rad, **kinds):
    """Least squares and the MAPs ``name=(aliasing, method)`` of ``g`` for r0 = R0, L0 and a
    white slope noise of ``noise_rad`` rad per pitch: the families the accuracy tests compare."""
    sigma = noise_rad / g.pitch
    out = {"lsq": wfr.LeastSquares(g)}
    for name, (aliasing, method) in kinds.items():
        out[name] = wfr.MAP(g, r0=R0, L0=L0, noise=sigma, aliasing=aliasing, method=method)
    return out


def test_map_beats_least_squares_under_noise():
    """Hudgin N = 20, pitch = r0 = 0.15 m, L0 = 25 m: 22 % and 37 % lower residual at 4 and
    8 rad of slope noise per pitch (measured 21.8 % and 37.4 % over 100 screens), no worse
    without noise."""
    g = wfr.Geometry("hudgin", 20, pitch=0.15)
    for noise, gain in [(0.0, -0.005), (4.0, 0.19), (8.0, 0.33)]:
        recs = {"lsq": wfr.LeastSquares(g), "map": wfr.MAP(g, r0=R0, L0=L0, noise=noise / 0.15, aliasing=False)}
        v = residuals(g, recs, 0.15, R0, noise)
        assert v["map"] < (1 - gain) * v["lsq"], (noise, v)


@pytest.mark.parametrize(
    "kind,n,lsq_rms,map_rms",
    [("fried", 13, 1.014, 0.598), ("southwell", 12, 1.054, 0.866), ("hudgin", 12, 0.441, 0.376)],
)
def test_lenslet_map_removes_aliasing(kind, n, lsq_rms, map_rms):
    """Pitch 1.67 r0, no noise: the MAP built on the lenslet-mean covariance (measured here
    over 100 screens: Fried 1.014 -> 0.598, Southwell 1.054 -> 0.866, Hudgin 0.441 ->
    0.376; the issue's targets 0.590, 0.885, 0.381) within 3 % of those numbers on 60
    screens of the same seed."""
    g = wfr.Geometry(kind, n, pitch=0.25)
    recs = {"lsq": wfr.LeastSquares(g), "map": wfr.MAP(g, r0=R0, L0=L0, noise=0.0, aliasing=True)}
    v = residuals(g, recs, 0.25, R0, 0.0)
    assert abs(v["map"] / map_rms - 1) < 0.03 and abs(v["lsq"] / lsq_rms - 1) < 0.03, v


@pytest.mark.parametrize("kind,within", [("hudgin", 0.10), ("fried", 0.10), ("southwell", 0.12)])
def test_sparse_map_is_close_to_the_dense_point_map(kind, within):
    """The biharmonic prior (Laplacian variance 16 D(h) - 4 D(√2h) - 2 D(2h)) against the
    exact point-model prior at 1, 4 and 8 rad of noise: Hudgin and Fried within 10 % (measured
    at most 5 %), Southwell within 12 % (8-11 % at 8 rad: its weights keep only the
    diagonal of (D Cn Dᵀ)⁻¹); Hudgin ≥ 10 % better than least squares at 4 rad."""
    g = wfr.Geometry(kind, 20, pitch=0.15)
    for noise in [1.0, 4.0, 8.0]:
        recs = maps(g, noise, dense=(False, "dense"), sparse=(False, "sparse"))
        v = residuals(g, recs, 0.15, R0, noise, trials=40)
        assert v["sparse"] < (1 + within) * v["dense"], (noise, v)
        if kind == "hudgin" and noise == 4.0:
            assert v["sparse"] < 0.9 * v["lsq"], v


def test_wiener_filters_match_numpy():
    """Periodic Hudgin on full-torus slopes: the point-model Wiener filter
    h conj(G) / (|G|² + h⁴σ²/W(f)) and the anti-aliasing one c Σ⁻¹ (alias sums) computed by
    numpy, against wfrecon's, to 1e-9."""
    n, h, sigma = 16, 0.2, 3.0
    g = wfr.Geometry("hudgin", n, pitch=h)
    rng = np.random.default_rng(3)
    sx, sy = rng.normal(size=(2, n, n))
    k = np.fft.fftfreq(n)
    fx, fy = np.meshgrid(k / h, k / h)
    u, v = 2 * np.pi * fx * h, 2 * np.pi * fy * h
    gx, gy = np.exp(1j * u) - 1, np.exp(1j * v) - 1

    def psd(ax, ay):
        f2 = ax**2 + ay**2 + 1 / L0**2
        return 0.023 * R0 ** (-5 / 3) * f2 ** (-11 / 6)

    reg = h**4 * sigma**2 / psd(fx, fy)
    den = np.abs(gx) ** 2 + np.abs(gy) ** 2 + reg
    spectrum = h * (np.conj(gx) * np.fft.fft2(sx) + np.conj(gy) * np.fft.fft2(sy)) / den
    spectrum[0, 0] = 0
    want = np.fft.ifft2(spectrum).real
    got = wfr.Fourier(g, boundary="periodic", r0=R0, L0=L0, noise=sigma).reconstruct(sx, sy)
    np.testing.assert_allclose(got, want - want.mean(), atol=1e-9 * np.abs(want).max())
    # Anti-aliasing: Σ = Σ_m W g gᴴ / h² + σ² I, c = Σ_m W gᴴ / h², lenslet responses g.
    c = np.zeros((2,) + fx.shape, complex)
    s = np.zeros((2, 2) + fx.shape, complex)
    for mx in range(-4, 5):
        for my in range(-4, 5):
            ax, ay = fx + mx / h, fy + my / h
            w = psd(ax, ay) / h**2
            sinc = np.sinc(ax * h) * np.sinc(ay * h)
            resp = [
                2j * np.pi * ax * sinc * np.exp(1j * np.pi * ax * h),
                2j * np.pi * ay * sinc * np.exp(1j * np.pi * ay * h),
            ]
            for a in range(2):
                c[a] += np.conj(resp[a]) * w
                for b in range(2):
                    s[a, b] += resp[a] * np.conj(resp[b]) * w
    s[0, 0] += sigma**2
    s[1, 1] += sigma**2
    det = s[0, 0] * s[1, 1] - s[0, 1] * s[1, 0]
    filt = [(c[0] * s[1, 1] - c[1] * s[1, 0]) / det, (c[1] * s[0, 0] - c[0] * s[0, 1]) / det]
    spectrum = filt[0] * np.fft.fft2(sx) + filt[1] * np.fft.fft2(sy)
    spectrum[0, 0] = 0
    # Nyquist lines: wfrecon symmetrises the filter there; compare away from them.
    spectrum[n // 2, :] = 0
    spectrum[:, n // 2] = 0
    want = np.fft.ifft2(spectrum).real
    f = wfr.Fourier(g, boundary="periodic", r0=R0, L0=L0, noise=sigma, aliasing=True)
    ft = np.fft.fft2(sx), np.fft.fft2(sy)
    # Feed slopes without Nyquist content so that both sides agree exactly.
    keep = np.ones((n, n))
    keep[n // 2, :] = keep[:, n // 2] = 0
    sx2, sy2 = np.fft.ifft2(ft[0] * keep).real, np.fft.ifft2(ft[1] * keep).real
    got = f.reconstruct(sx2, sy2)
    np.testing.assert_allclose(got, want - want.mean(), atol=1e-9 * np.abs(want).max())


def test_wiener_targets():
    """Hudgin N = 20, pitch = r0: mirror-boundary Wiener ≥ 10 % better than least squares at
    4 rad of noise (measured 20 %); Fried N = 32, pitch 1.67 r0, no noise: the anti-aliasing
    Wiener ≥ 15 % better (measured 45 % with extension, 44 % with mirror)."""
    g = wfr.Geometry("hudgin", 20, pitch=0.15)
    recs = {"lsq": wfr.LeastSquares(g), "wiener": wfr.Fourier(g, boundary="mirror", r0=R0, L0=L0, noise=4 / 0.15)}
    v = residuals(g, recs, 0.15, R0, 4.0, trials=40)
    assert v["wiener"] < 0.9 * v["lsq"], v
    g = wfr.Geometry("fried", 32, pitch=0.25)
    recs = {"lsq": wfr.LeastSquares(g)}
    for b in ["extension", "mirror"]:
        recs[b] = wfr.Fourier(g, boundary=b, r0=R0, L0=L0, noise=0.0, aliasing=True)
    v = residuals(g, recs, 0.25, R0, 0.0, trials=30)
    assert v["extension"] < 0.85 * v["lsq"] and v["mirror"] < 0.85 * v["lsq"], v


def test_regularised_least_squares_solves_its_normal_equations(rng):
    """(AᵀWA + α/h² I) φ = AᵀW D s and (AᵀWA + p LᵀL) φ = AᵀW D s (piston per piece
    removed), against numpy, dense and sparse; α → 0 gives least squares."""
    import scipy.sparse as sp

    g = wfr.Geometry("fried", 9, mask=wfr.circular_mask(9), pitch=0.3)
    a, d = g.operators()
    (xr, xc), (yr, yc) = g.slope_shapes
    sx, sy = rng.normal(size=(xr, xc)), rng.normal(size=(yr, yc))
    s = g.stack_slopes(sx, sy)
    sigma = (rng.uniform(0.5, 2, (xr, xc)), rng.uniform(0.5, 2, (yr, yc)))
    w = sp.diags(1 / g.stack_slopes(*sigma) ** 2)
    rhs = a.T @ (w @ (d @ s))
    for method in ["dense", "sparse"]:
        alpha = 0.3
        phi = wfr.LeastSquares(g, method=method, noise=sigma, regularization=alpha).reconstruct(sx, sy)[g.mask]
        m = (a.T @ w @ a + alpha / g.pitch**2 * sp.identity(g.n_phase)).toarray()
        np.testing.assert_allclose(phi, np.linalg.solve(m, rhs), atol=1e-10)
        p = 0.07
        lap = np.zeros((g.n_phase, g.n_phase))
        idx = -np.ones((9, 9), int)
        idx[g.mask] = np.arange(g.n_phase)
        for i, (r, c) in enumerate(zip(*np.nonzero(g.mask), strict=True)):
            for rr, cc in [(r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)]:
                if 0 <= rr < 9 and 0 <= cc < 9 and g.mask[rr, cc]:
                    lap[i, idx[rr, cc]] = 1
                    lap[i, i] -= 1
        m = (a.T @ w @ a).toarray() + p * lap.T @ lap
        want = np.linalg.lstsq(m, rhs, rcond=None)[0]
        want -= want.mean()
        phi = wfr.LeastSquares(g, method=method, noise=sigma, biharmonic=p).reconstruct(sx, sy)[g.mask]
        np.testing.assert_allclose(phi, want, atol=1e-9 * np.abs(want).max())
    # α = 0 is least squares exactly; α → 0 the minimum-norm solution (bias ~α, rounding ~eps/α).
    for method in ["dense", "sparse"]:
        zero = wfr.LeastSquares(g, method=method, regularization=0.0).reconstruct(sx, sy)
        np.testing.assert_array_equal(zero, wfr.LeastSquares(g, method=method).reconstruct(sx, sy))
    plain = wfr.LeastSquares(g).reconstruct(sx, sy)
    tiny = wfr.LeastSquares(g, regularization=1e-8).reconstruct(sx, sy)
    np.testing.assert_allclose(tiny, plain, atol=1e-6 * np.nanmax(np.abs(plain)), equal_nan=True)


@pytest.mark.parametrize(
    "call,exc,pattern",
    [
        (lambda g: wfr.MAP(g, r0=-1, noise=1.0), ValueError, r"r0: expected a Fried parameter in metres > 0"),
        (
            lambda g: wfr.MAP(g, r0=0.1, L0=0, noise=1.0),
            ValueError,
            r"L0: expected an outer scale in metres > 0 or inf",
        ),
        (lambda g: wfr.MAP(g, r0=0.1, noise=-1.0), ValueError, r"noise: expected finite standard deviations >= 0"),
        (lambda g: wfr.MAP(g, r0=0.1, noise=np.nan), ValueError, r"noise: expected finite"),
        (
            lambda g: wfr.MAP(g, r0=0.1, noise=(np.ones((5, 5)), np.ones((4, 5)))),
            ValueError,
            r"noise\[0\]: expected shape \(5, 4\)",
        ),
        (lambda g: wfr.MAP(g, r0=0.1, noise=None), TypeError, r"noise: expected"),
        (lambda g: wfr.MAP(g, r0=0.1, noise=1.0, method="qr"), ValueError, r"unknown MAP method 'qr'"),
        (
            lambda g: wfr.MAP(g, r0=0.1, noise=1.0, method="sparse", aliasing=True),
            ValueError,
            r"aliasing: expected False for a sparse Hudgin MAP",
        ),
        (
            lambda g: wfr.MAP(g, r0=0.1, noise=1.0, method="dense", memory_limit=10),
            wfr.MemoryLimitError,
            r"dense MAP .* would need",
        ),
        (lambda g: wfr.Fourier(g, r0=-0.1), ValueError, r"r0: expected a finite number > 0"),
        (lambda g: wfr.Fourier(g, noise=1.0), ValueError, r"r0: expected a Fried parameter"),
        (lambda g: wfr.Fourier(g, r0=0.1, noise=float("inf")), ValueError, r"noise: expected a finite"),
        (lambda g: wfr.Fourier(g, r0=0.1, aliasing="yes"), TypeError, r"aliasing: expected True or False"),
        (
            lambda g: wfr.LeastSquares(g, regularization=-1.0),
            ValueError,
            r"regularization: expected a finite number >= 0",
        ),
        (lambda g: wfr.LeastSquares(g, regularization=1.0, biharmonic=1.0), ValueError, r"one prior"),
        (lambda g: wfr.LeastSquares(g, noise=0.0), ValueError, r"noise: expected a standard deviation > 0"),
        (
            lambda g: wfr.LeastSquares(g, noise=(np.ones((5, 4)), np.zeros((4, 5)))),
            ValueError,
            r"noise: expected 40 finite standard deviations > 0",
        ),
        (lambda g: wfr.Linear(g, np.ones((3, 3))), ValueError, r"matrix: expected shape \(25, 40\)"),
        (lambda g: wfr.Linear(g, np.full((25, 40), np.nan)), ValueError, r"matrix: expected finite values"),
    ],
)
def test_bad_optimal_input(call, exc, pattern):
    with pytest.raises(exc, match=pattern):
        call(wfr.Geometry("hudgin", 5, pitch=0.1))


def test_linear_reconstructs_with_its_matrix(rng):
    g = wfr.Geometry("southwell", 6, mask=wfr.circular_mask(6))
    r = rng.normal(size=(g.n_phase, g.n_slopes))
    lin = wfr.Linear(g, r)
    sx, sy = rng.normal(size=(2, 3, 6, 6))
    out = lin.reconstruct(sx, sy)
    for f in range(3):
        np.testing.assert_allclose(out[f][g.mask], r @ g.stack_slopes(sx[f], sy[f]), rtol=1e-12)
        assert np.isnan(out[f][~g.mask]).all()
    np.testing.assert_array_equal(lin.matrix(), r)
    assert isinstance(lin, wfr.Reconstructor) and wfr.Linear(g, r, dtype="float32").dtype == "float32"


def test_expected_error_noise_term_is_exact(rng):
    """The noise part of expected_error is σ² trace(P R Rᵀ P) / n (an identity, to 1e-10),
    and 20000 frames of pure noise through the reconstructor give it within 1 % (the
    per-frame variance has a spread of ~1/3 of its mean: standard error 0.25 %)."""
    g = wfr.Geometry("hudgin", 12, pitch=0.15)
    lsq = wfr.LeastSquares(g)
    r = lsq.matrix()
    p = np.eye(g.n_phase) - 1 / g.n_phase
    want = np.trace(p @ r @ r.T @ p) / g.n_phase
    sigma = 3.0
    got = wfr.expected_error(lsq, g, r0=R0, L0=L0, noise=sigma) - wfr.expected_error(lsq, g, r0=R0, L0=L0)
    assert got == pytest.approx(sigma**2 * want, rel=1e-10)
    (xr, xc), (yr, yc) = g.slope_shapes
    sx, sy = rng.standard_normal((20000, xr, xc)), rng.standard_normal((20000, yr, yc))
    assert lsq.reconstruct(sx, sy).reshape(20000, -1).var(axis=1).mean() == pytest.approx(want, rel=0.01)


@pytest.mark.parametrize("kind,mask", [("hudgin", False), ("fried", True), ("southwell", False)])
def test_expected_error_matches_monte_carlo(kind, mask):
    """Zero noise, pitch 1.67 r0 (aliasing dominates): the mean residual_rms² over 200 screens
    through ShackHartmann (16 samples per pitch: at 8 the screens' missing sub-sample
    structure leaves 5-10 % less residual than continuous turbulence) within 5 % of theory for
    least squares, MAP and Fourier (a matrix, matrix() and unit responses); measured
    0.976-1.018 with standard errors of 1-2.6 %."""
    n = 12 if kind != "southwell" else 10
    g = wfr.Geometry(kind, n, mask=wfr.circular_mask(n) if mask else None, pitch=0.25)
    recs = {"lsq": wfr.LeastSquares(g), "map": wfr.MAP(g, r0=R0, L0=L0, noise=0.0), "fourier": wfr.Fourier(g)}
    sensor = wfr.ShackHartmann(g, oversample=16)
    rng = np.random.default_rng(0)
    var = {k: [] for k in recs}
    for _ in range(200):
        screen = screens.von_karman(sensor.lattice_size, pixel_scale=0.25 / 16, r0=R0, L0=L0, rng=rng)
        sx, sy = sensor.slopes(screen)
        truth = sensor.truth(screen)
        for k, r in recs.items():
            var[k].append(wfr.residual_rms(truth, r.reconstruct(sx, sy), mask=g.mask) ** 2)
    for k, r in recs.items():
        theory = wfr.expected_error(r.matrix() if k == "lsq" else r, g, r0=R0, L0=L0)
        assert np.mean(var[k]) == pytest.approx(theory, rel=0.05), k
    per_point = wfr.expected_error(recs["map"], g, r0=R0, L0=L0, per_point=True)
    assert np.nanmean(per_point) == pytest.approx(wfr.expected_error(recs["map"], g, r0=R0, L0=L0), rel=1e-12)
    assert np.isnan(per_point[~g.mask]).all()


def test_reconstructor_matrix_from_unit_responses(rng):
    """A Fourier reconstructor's matrix from its unit responses reproduces reconstruct."""
    g = wfr.Geometry("fried", 8, mask=wfr.circular_mask(8))
    f = wfr.Fourier(g, boundary="gerchberg")
    r = wfr.metrics.reconstructor_matrix(f, g)
    s = rng.normal(size=g.n_slopes)
    np.testing.assert_allclose(r @ s, f.reconstruct(*g.split_slopes(s))[g.mask], atol=1e-10)


@pytest.mark.parametrize("call,exc,pattern", [
    (lambda g: wfr.expected_error(np.ones((3, 3)), g, r0=0.1), ValueError, r"expected a matrix of shape \(25, 40\)"),
    (lambda g: wfr.expected_error(wfr.LeastSquares(wfr.Geometry("hudgin", 6)), g, r0=0.1), ValueError, r"expected one built for"),
    (lambda g: wfr.expected_error("lsq", g, r0=0.1), TypeError, r"expected a matrix .* or a wfrecon reconstructor"),
    (lambda g: wfr.expected_error(np.zeros((25, 40)), g, r0=0.0), ValueError, r"r0: expected"),
    (lambda g: wfr.expected_error(np.zeros((25, 40)), g, r0=0.1, noise=-1), ValueError, r"noise: expected"),
])  # fmt: skip
def test_bad_expected_error_input(call, exc, pattern):
    with pytest.raises(exc, match=pattern):
        call(wfr.Geometry("hudgin", 5, pitch=0.1))


def gaussian_slopes(g, frames, rng, r0=R0, L0=L0, noise_fraction=1 / 3):
    """Frames of slopes drawn from the exact lenslet-mean covariance (no screens: the
    estimator's own errors), plus white noise `noise_fraction` of the turbulent slope rms."""
    c = statistics.slope_covariance(g, r0, L0)
    sigma = noise_fraction * np.sqrt(np.mean(np.diag(c)))
    s = rng.standard_normal((frames, g.n_slopes)) @ np.linalg.cholesky(c).T
    s += sigma * rng.standard_normal(s.shape)
    sx, sy = g.split_slopes(s)
    return sx, sy, sigma


@pytest.mark.parametrize("fit_L0", [True, False])
def test_estimate_turbulence_meets_its_targets(fit_L0):
    """200 frames, Fried N = 24, pitch = r0 / 1.5, noise a third of the turbulent slope rms:
    r0 within 10 % and noise within 15 % (the issue's targets; measured over 5 seeds: r0
    within 2 %, noise within 7 %), each within 4 jackknife standard errors of the truth."""
    g = wfr.Geometry("fried", 24, pitch=R0 / 1.5)
    sx, sy, sigma = gaussian_slopes(g, 200, np.random.default_rng(11))
    e = wfr.estimate_turbulence(sx, sy, g, L0=None if fit_L0 else L0)
    assert abs(e.r0 / R0 - 1) < 0.10 and abs(e.r0 - R0) < 4 * e.r0_error, e
    assert abs(e.noise / sigma - 1) < 0.15 and abs(e.noise - sigma) < 4 * e.noise_error, e
    assert e.L0_fitted == fit_L0 and (fit_L0 or (e.L0, e.L0_error) == (L0, 0.0))
    assert e.frames == 200 and set(e.kinds) == {"xx", "yy"} and e.lags.min() >= 1
    # The fitted curve a Dt + 2σ² lies above the noise floor and grows with separation.
    assert e.fitted.min() > 2 * e.noise**2 and e.fitted[e.lags > 6].mean() > 1.5 * e.fitted[e.lags < 2].mean()
    assert np.sqrt(np.mean((e.measured / e.fitted - 1) ** 2)) < 0.05


def test_estimate_turbulence_on_sensor_slopes():
    """Southwell on a circular pupil, slopes of von Kármán screens through ShackHartmann (16
    samples per pitch), 200 frames: r0 within 10 %, noise within 15 %, L0 given."""
    g = wfr.Geometry("southwell", 24, mask=wfr.circular_mask(24), pitch=0.1)
    sensor = wfr.ShackHartmann(g, oversample=16)
    rng = np.random.default_rng(5)
    frames = np.stack(
        [screens.von_karman(sensor.lattice_size, pixel_scale=0.1 / 16, r0=R0, L0=L0, rng=rng) for _ in range(200)]
    )
    sx, sy = sensor.slopes(frames)
    mx, my = g.slope_masks()
    sigma = np.sqrt(np.mean(np.concatenate([sx[:, mx].ravel(), sy[:, my].ravel()]) ** 2)) / 3
    sx = sx + sigma * rng.standard_normal(sx.shape)
    sy = sy + sigma * rng.standard_normal(sy.shape)
    e = wfr.estimate_turbulence(sx, sy, g, L0=L0)
    assert abs(e.r0 / R0 - 1) < 0.10 and abs(e.noise / sigma - 1) < 0.15, e


def test_estimate_turbulence_identities(rng):
    """Exact: a static offset per slope changes nothing (temporal means are removed); slopes
    times k give r0 times k^(-6/5) and noise times k (D ∝ r0^(-5/3)), L0 fitted or not; a
    single frame is fitted with NaN uncertainties."""
    g = wfr.Geometry("hudgin", 10, mask=wfr.circular_mask(10), pitch=0.1)
    sx, sy, _ = gaussian_slopes(g, 40, rng)
    base = wfr.estimate_turbulence(sx, sy, g)
    ox, oy = rng.normal(size=sx.shape[1:]) * 50, rng.normal(size=sy.shape[1:]) * 50
    shifted = wfr.estimate_turbulence(sx + ox, sy + oy, g)
    assert (shifted.r0, shifted.noise, shifted.L0) == pytest.approx((base.r0, base.noise, base.L0), rel=1e-9)
    k = 3.0
    scaled = wfr.estimate_turbulence(k * sx, k * sy, g)
    assert scaled.r0 == pytest.approx(base.r0 * k ** (-6 / 5), rel=1e-9)
    assert scaled.noise == pytest.approx(base.noise * k, rel=1e-9) and scaled.L0 == base.L0
    one = wfr.estimate_turbulence(sx[0], sy[0], g, L0=L0)
    assert one.frames == 1 and np.isnan(one.r0_error) and np.isfinite(one.r0) and one.r0 > 0


@pytest.mark.parametrize("call,exc,pattern", [
    (lambda g, sx, sy: wfr.estimate_turbulence(sx[:, :3], sy, g), ValueError, r"sx: expected shape \(F, 5, 4\)"),
    (lambda g, sx, sy: wfr.estimate_turbulence(sx, sy[:3], g), ValueError, r"same number of frames"),
    (lambda g, sx, sy: wfr.estimate_turbulence(np.where(sx > 1, np.nan, sx), sy, g), ValueError, r"sx: expected finite values"),
    (lambda g, sx, sy: wfr.estimate_turbulence(sx.astype(complex), sy, g), TypeError, r"sx: expected a real array"),
    (lambda g, sx, sy: wfr.estimate_turbulence(0 * sx, 0 * sy, g), ValueError, r"expected slopes that vary"),
    (lambda g, sx, sy: wfr.estimate_turbulence(sx, sy, "hudgin"), TypeError, r"geometry: expected a wfrecon.Geometry"),
    (lambda g, sx, sy: wfr.estimate_turbulence(sx, sy, g, L0=-1), ValueError, r"L0: expected an outer scale in metres > 0 or inf"),
])  # fmt: skip
def test_bad_estimate_input(call, exc, pattern):
    g = wfr.Geometry("hudgin", 5, pitch=0.1)
    rng = np.random.default_rng(0)
    with pytest.raises(exc, match=pattern):
        call(g, rng.normal(size=(6, 5, 4)), rng.normal(size=(6, 4, 5)))


@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_map_has_every_reconstructors_face(method, rng):
    """A Reconstructor (its reconstruct runs in Rust): stacks, out=, NaN outside the mask,
    float32 input, the matrix it applies; geometry read-only."""
    g = wfr.Geometry("southwell", 10, mask=wfr.circular_mask(10), pitch=0.15)
    m = wfr.MAP(g, r0=R0, L0=L0, noise=20.0, aliasing=False, method=method)
    assert isinstance(m, wfr.Reconstructor) and m.geometry is g and m.method == method
    sx, sy = rng.normal(size=(2, 4, 10, 10)) * 20
    out = np.empty((4, 10, 10))
    assert m.reconstruct(sx, sy, out=out) is out
    assert np.isnan(out[:, ~g.mask]).all() and np.isfinite(out[:, g.mask]).all()
    r = m.matrix()
    for f in range(4):
        np.testing.assert_allclose(out[f][g.mask], r @ g.stack_slopes(sx[f], sy[f]), atol=1e-9 * np.nanmax(np.abs(out)))
    np.testing.assert_allclose(m.reconstruct(sx.astype(np.float32), sy.astype(np.float32)), out, rtol=1e-5, atol=1e-4)
    with pytest.raises(AttributeError):
        m.geometry = wfr.Geometry("southwell", 10)


@pytest.mark.parametrize(
    ("name", "options", "needle"),
    [
        ("lsq", dict(r0=0.1), "r0: reconstructor 'lsq' does not use it"),
        ("lsq", dict(noise=1.0), "noise: reconstructor 'lsq' does not use it"),
        ("lsq", dict(boundary="mirror"), "boundary: reconstructor 'lsq'"),
        ("cured", dict(L0=25.0), "L0: reconstructor 'cured'"),
        ("fourier", dict(iterations=5), "iterations: apply to boundary='gerchberg'"),
        ("fourier", dict(r0=0.1), "r0: reconstructor 'fourier'"),
        ("map", dict(r0=0.1, boundary="mirror"), "boundary: reconstructor 'map'"),
        ("map-sparse", dict(r0=0.1, aliasing=True), "aliasing: reconstructor 'map-sparse'"),
    ],
)
def test_the_registry_refuses_what_it_would_ignore(name, options, needle):
    g = wfr.Geometry("fried", 6, pitch=0.15)
    with pytest.raises(ValueError, match=needle):
        wfr.reconstructors.build_reconstructor(name, g, **options)


def test_arguments_a_reconstructor_would_ignore_are_refused():
    """MAP's fine lattice belongs to the sparse lenslet model; the pipeline's boundary to Fourier."""
    g = wfr.Geometry("fried", 6, pitch=0.15)
    for options in (dict(method="dense"), dict(aliasing=False, method="sparse")):
        with pytest.raises(ValueError, match="lattice: the fine lattice"):
            wfr.MAP(g, r0=0.1, noise=1.0, lattice=2, **options)
    wfr.MAP(g, r0=0.1, noise=1.0, lattice=3, method="sparse")
    sx, sy = (np.zeros(s) for s in g.slope_shapes)
    slopes = wfr.pipeline.Slopes(sx, sy, g, "rad")
    with pytest.raises(ValueError, match="boundary: applies to method 'fourier'"):
        wfr.pipeline.reconstruct(slopes, "lsq", boundary="mirror")
    with pytest.raises(TypeError, match="memory_limit: expected an integer"):
        wfr.MAP(g, r0=0.1, noise=1.0, memory_limit="x")


def test_weighted_least_squares_is_scale_free_in_the_noise():
    """Weights are relative: a noise of 1e300 or 1e-300 (whose squares are not floats) gives the
    solution of a noise of 1 (it was refused naming "weights", which the user never passed); with
    a prior the system is scaled as a whole, and a prior the noise swamps beyond the floats is
    said."""
    g = wfr.Geometry("southwell", 9, mask=wfr.circular_mask(9), pitch=0.2)
    rng = np.random.default_rng(5)
    sx, sy = (rng.normal(size=s) for s in g.slope_shapes)
    nx, ny = (rng.uniform(0.5, 2.0, size=s) for s in g.slope_shapes)
    base = wfr.LeastSquares(g, method="sparse", noise=(nx, ny)).reconstruct(sx, sy)
    for scale in (1e300, 1e-300):
        got = wfr.LeastSquares(g, method="sparse", noise=(nx * scale, ny * scale)).reconstruct(sx, sy)
        np.testing.assert_allclose(got[g.mask], base[g.mask], rtol=1e-9, atol=1e-12)
    prior = wfr.LeastSquares(g, method="sparse", noise=(nx, ny), biharmonic=3.0).reconstruct(sx, sy)
    scaled = wfr.LeastSquares(g, method="sparse", noise=(nx * 1e100, ny * 1e100), biharmonic=3e-200)
    np.testing.assert_allclose(scaled.reconstruct(sx, sy)[g.mask], prior[g.mask], rtol=1e-9, atol=1e-12)
    with pytest.raises(ValueError, match="noise: expected standard deviations the prior can be weighed against"):
        wfr.LeastSquares(g, method="sparse", noise=1e300, biharmonic=1.0)


def exact_slopes(g, rng):
    a, _ = g.operators()
    truth = rng.normal(size=g.n_phase)
    return g.split_slopes(a @ truth), a


def _turbulent_slopes(frames, seed, noise=20.0):
    g = wfr.Geometry("fried", 9, pitch=0.15)
    sensor = wfr.ShackHartmann(g, noise=noise, rng=seed)
    screens = np.stack(
        [wfr.screens.von_karman(sensor.lattice_size, pixel_scale=0.15 / 8, r0=0.15, L0=25.0, rng=seed * 1000 + i)
         for i in range(frames)]
    )  # fmt: skip
    return g, *sensor.slopes(screens)


# Few frames: the estimate, and no error bar a jackknife cannot honestly give.
def test_few_frames_give_an_estimate_without_dishonest_error_bars():
    for frames in (2, 5, wfr.atmosphere.MIN_ERROR_FRAMES - 1):
        g, sx, sy = _turbulent_slopes(frames, 3)
        est = wfr.estimate_turbulence(sx, sy, g, L0=25.0)
        assert np.isfinite(est.r0) and math.isnan(est.r0_error) and math.isnan(est.noise_error)
    g, sx, sy = _turbulent_slopes(wfr.atmosphere.MIN_ERROR_FRAMES, 3)
    est = wfr.estimate_turbulence(sx, sy, g, L0=25.0)
    assert np.isfinite(est.r0_error) and est.r0_error > 0


# Degenerate geometries: a clear error naming the geometry, or the right answer.
def test_degenerate_geometries_get_a_clear_error_or_an_answer():
    with pytest.raises(ValueError, match=r"Geometry\(\"fried\", 2"):
        wfr.estimate_turbulence(np.ones((3, 1, 1)), np.ones((3, 1, 1)), wfr.Geometry("fried", 2))
    row = np.zeros((8, 8), bool)
    row[3] = True
    g = wfr.Geometry("hudgin", 8, mask=row)  # x-slopes only
    c = wfr.atmosphere.slope_covariance(g, 0.1)
    assert c.shape == (7, 7) and np.all(np.linalg.eigvalsh(c) > 0)
    m = wfr.MAP(g, r0=0.1, noise=1.0)
    assert (
        0 < wfr.expected_error(m, g, r0=0.1, noise=1.0) < wfr.expected_error(wfr.LeastSquares(g), g, r0=0.1, noise=1.0)
    )


# Extreme scales: scale-free algorithms, or a clear error where the result overflows.
def test_extreme_scales_give_the_scaled_answer_or_a_clear_error(rng):
    g, sx, sy = _turbulent_slopes(30, 4)
    base = wfr.estimate_turbulence(sx, sy, g, L0=25.0)
    for k in (1e160, 1e-160):
        est = wfr.estimate_turbulence(sx * k, sy * k, g, L0=25.0)
        assert est.r0 * k ** (6 / 5) == pytest.approx(base.r0, rel=1e-9)  # D ∝ r0^(-5/3)
        assert est.noise / k == pytest.approx(base.noise, rel=1e-9)
    # MAP at absurd scales: built, finite, and the limits it tends to.
    assert np.isfinite(wfr.MAP(g, r0=1e-300, noise=1.0).matrix()).all()
    assert np.abs(wfr.MAP(g, r0=0.15, noise=1e200).matrix()).max() == 0.0  # noise drowns all: R = 0
    assert np.abs(wfr.MAP(g, r0=0.15, noise=1e200, aliasing=False).matrix()).max() == 0.0
    tiny = wfr.Geometry("fried", 9, pitch=1e-200)
    np.testing.assert_allclose(
        wfr.MAP(tiny, r0=0.15 * 1e-200 / 0.15, noise=1.0 * 1e200).matrix() / 1e-200,
        wfr.MAP(wfr.Geometry("fried", 9), r0=1.0, noise=1.0).matrix(),
        rtol=1e-9, atol=1e-12,
    )  # fmt: skip
    # Reconstructors on slopes near 1e307: 1e307 times the phase of the unit slopes.
    for kind in ("hudgin", "fried"):
        h = wfr.Geometry(kind, 16)
        (ux, uy), _ = exact_slopes(h, rng)
        recs = [wfr.LeastSquares(h, method="dense"), wfr.LeastSquares(h, method="sparse"), wfr.Fourier(h),
                wfr.Fourier(h, dtype="float32"), wfr.Fourier(h, boundary="gerchberg")]  # fmt: skip
        if kind == "fried":
            recs.append(wfr.CuReD(h))
        for rec in recs:
            unit = rec.reconstruct(ux, uy)
            big = rec.reconstruct(ux * 1e307, uy * 1e307)
            single = getattr(rec, "dtype", "float64") == "float32"  # its own rounding of other values
            np.testing.assert_allclose(big / 1e307, unit, rtol=0, atol=(1e-5 if single else 1e-12) * np.abs(unit).max())
    h = wfr.Geometry("hudgin", 16)
    (ux, uy), _ = exact_slopes(h, rng)
    r = wfr.LeastSquares(h).matrix()
    with pytest.raises(ValueError, match="overflows float64"):
        wfr.Linear(h, r * 1e307 / np.abs(r).max()).reconstruct(ux * 1e10, uy * 1e10)


# The turbulence helpers validate their arguments.
def test_the_turbulence_helpers_validate():
    t = wfr.turbulence
    g = wfr.Geometry("fried", 4)
    for call, exc in [
        (lambda: t.structure_function(1.0, 0.1, -5.0), ValueError),
        (lambda: t.structure_function(1.0, 0.0), ValueError),
        (lambda: t.structure_function(-1.0, 0.1), ValueError),
        (lambda: t.structure_function(1j, 0.1), TypeError),
        (lambda: t.laplacian_variance(0.0, 0.1), ValueError),
        (lambda: t.slope_covariance(g, 0.1, nodes=0), ValueError),
        (lambda: t.slope_covariance("fried", 0.1), TypeError),
        (lambda: t.point_structure("fried", 0.1), TypeError),
    ]:
        with pytest.raises(exc):
            call()
