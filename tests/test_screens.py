"""Screens: reproducibility, the paper's phase randomness, von Kármán statistics."""

import math

import numpy as np
import pytest

import wfrecon as wfr
from wfrecon import screens


def test_phase_randomness_reproducible_and_interpolating():
    a = screens.phase_randomness(6, 61, rng=3)
    b = screens.phase_randomness(6, 61, rng=np.random.default_rng(3))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, screens.phase_randomness(6, 61, rng=4))
    # The spline passes through the M x M nodes, at the cell centres (i + 1/2)/M.
    nodes = np.random.default_rng(3).standard_normal((6, 6))
    s = screens.phase_randomness(6, 121, rng=3)  # sample k at k/120: centre (i+1/2)/6 is k = 10 + 20 i
    np.testing.assert_allclose(s[10::20, 10::20], nodes, atol=1e-12)


def test_phase_randomness_coherence_shrinks_with_m():
    """The correlation length goes as aperture / M: measure where the mean autocorrelation
    along x drops below 1/2 and check it halves when M doubles (within 25 %)."""

    def half_width(m):
        st = np.array([screens.phase_randomness(m, 257, rng=i) for i in range(40)])
        st = st - st.mean(axis=(1, 2), keepdims=True)
        lags = np.arange(1, 128)
        c = np.array([np.mean(st[:, :, lag:] * st[:, :, :-lag]) for lag in lags]) / np.mean(st**2)
        return lags[np.argmax(c < 0.5)]

    w8, w16 = half_width(8), half_width(16)
    assert 1.5 < w8 / w16 < 2.5, (w8, w16)


@pytest.mark.parametrize("L0", [np.inf, 10.0])
def test_von_karman_structure_function_matches_theory(L0):
    """Over 1000 screens of 64 x 64 (fixed seed) the structure function is within 5 % of
    2[B(0) - B(r)] from 2 px to 32 px (n/2). Measured with these settings: 0.97-1.02;
    unpadded screens without subharmonics reach only 0.2-0.8 at the largest lags."""
    n, dx, r0 = 64, 0.02, 0.1
    rng = np.random.default_rng(2026)
    st = np.array([screens.von_karman(n, pixel_scale=dx, r0=r0, L0=L0, rng=rng) for _ in range(1000)])
    lags, d = screens.structure_function(st)
    ratio = d / screens.von_karman_structure_function(lags * dx, r0, L0)
    assert np.all(np.abs(ratio[1:] - 1) < 0.05), np.round(ratio, 3)
    plain = np.array(
        [screens.von_karman(n, pixel_scale=dx, r0=r0, L0=L0, rng=rng, subharmonics=False, pad=1) for _ in range(200)]
    )
    _, d_plain = screens.structure_function(plain)
    assert d_plain[-1] / screens.von_karman_structure_function(32 * dx, r0, L0) < 0.9  # the known shortfall


def test_von_karman_theory_limits():
    r = np.array([0.01, 0.1, 0.5])
    np.testing.assert_allclose(screens.von_karman_structure_function(r, 0.1), 6.8839 * (r / 0.1) ** (5 / 3), rtol=1e-4)
    # The outer scale lowers D by ~ (r/L0)^(1/3): it tends to Kolmogorov as L0 grows,
    # and saturates at 2 B(0) at lags far beyond L0.
    kolmogorov = 6.8839 * (r / 0.1) ** (5 / 3)
    ratios = [screens.von_karman_structure_function(r, 0.1, L0=L0) / kolmogorov for L0 in (10.0, 1e3, 1e6)]
    assert np.all(ratios[0] < ratios[1]) and np.all(ratios[1] < ratios[2]) and np.all(ratios[2] <= 1)
    np.testing.assert_allclose(ratios[2], 1.0, rtol=0.02)
    far = screens.von_karman_structure_function(np.array([50.0, 100.0]), 0.1, L0=1.0)
    assert abs(far[1] / far[0] - 1) < 1e-3


def test_von_karman_reproducible_and_checked():
    a = screens.von_karman(32, pixel_scale=0.01, r0=0.1, rng=5)
    np.testing.assert_array_equal(a, screens.von_karman(32, pixel_scale=0.01, r0=0.1, rng=5))
    with pytest.raises(ValueError, match="r0"):
        screens.von_karman(32, pixel_scale=0.01, r0=-1)
    with pytest.raises(ValueError, match="pixel_scale"):
        screens.von_karman(32, pixel_scale=0.0, r0=0.1)
    with pytest.raises(TypeError, match="rng"):
        screens.von_karman(32, pixel_scale=0.01, r0=0.1, rng="seed")


@pytest.mark.parametrize("kind", wfr.GEOMETRIES)
@pytest.mark.parametrize("oversample", [2, 6])
def test_sensor_satisfies_the_geometry_equations_for_a_quadratic(kind, oversample):
    g = wfr.Geometry(kind, 7, pitch=0.3)
    sh = wfr.ShackHartmann(g, oversample=oversample)
    x = np.arange(sh.lattice_size) * g.pitch / oversample
    X, Y = np.meshgrid(x, x)
    screen = 0.7 * X**2 - 1.3 * X * Y + 0.4 * Y**2 + 2 * X - Y + 0.5
    sx, sy = sh.slopes(screen)
    assert (sx.shape, sy.shape) == g.slope_shapes
    truth = sh.truth(screen)
    np.testing.assert_allclose(truth[0, 0], screen[oversample // 2, oversample // 2])
    A, D = g.operators()
    mx, my = g.slope_masks()
    np.testing.assert_allclose(A @ truth.ravel(), D @ np.concatenate([sx[mx], sy[my]]), atol=1e-12)


def test_sensor_noise_and_stacks():
    g = wfr.Geometry("hudgin", 10)
    clean = wfr.ShackHartmann(g, oversample=4)
    noisy = wfr.ShackHartmann(g, oversample=4, noise=0.5, rng=1)
    screens_ = np.random.default_rng(0).normal(size=(3, clean.lattice_size, clean.lattice_size))
    sx, sy = clean.slopes(screens_)
    assert sx.shape == (3, 10, 9) and sy.shape == (3, 9, 10)
    np.testing.assert_allclose(sx[1], clean.slopes(screens_[1])[0])
    nx, _ = noisy.slopes(screens_)
    assert abs(np.std(nx - sx) - 0.5) < 0.05
    with pytest.raises(ValueError, match="screen: expected shape"):
        clean.slopes(np.zeros((10, 10)))
    with pytest.raises(ValueError, match="oversample"):
        wfr.ShackHartmann(g, oversample=3)


def test_metrics():
    rng = np.random.default_rng(0)
    t = rng.normal(size=(8, 8))
    assert wfr.correlation(t, 3 * t + 1) == pytest.approx(1.0)
    assert wfr.correlation(t, -t) == pytest.approx(-1.0)
    assert wfr.residual_rms(t, t + 5) == pytest.approx(0.0, abs=1e-12)
    e = t + 0.1 * rng.normal(size=t.shape)
    d = t - e
    assert wfr.residual_rms(t, e) == pytest.approx(np.std(d))
    assert wfr.strehl(t, e) == pytest.approx(np.exp(-np.var(d)))
    mask = wfr.circular_mask(8)
    e2 = np.where(mask, e, np.nan)
    assert wfr.correlation(t, e2) == pytest.approx(np.corrcoef(t[mask], e[mask])[0, 1])
    assert wfr.correlation(np.stack([t, t]), np.stack([e, -e])).shape == (2,)
    with pytest.raises(ValueError, match="estimate"):
        wfr.correlation(t, t[:4])


def test_screens_are_scale_free():
    """The screen depends on pitch, r0 and L0 only through their ratios: all three scaled by
    1e-100 or 1e100 give the same screen to rounding (they gave all zeros and NaN), and extreme
    outer scales or Fried parameters give screens, not OverflowError or ZeroDivisionError."""
    base = screens.von_karman(48, pixel_scale=0.01, r0=0.1, L0=25.0, rng=3)
    for scale in (1e-100, 1e100):
        other = screens.von_karman(48, pixel_scale=0.01 * scale, r0=0.1 * scale, L0=25.0 * scale, rng=3)
        np.testing.assert_allclose(other, base, rtol=0, atol=1e-12 * np.abs(base).max())
    assert np.isfinite(screens.von_karman(16, pixel_scale=0.01, r0=0.1, L0=1e300, rng=1)).all()
    tiny = screens.von_karman(16, pixel_scale=1e-300, r0=1e-300, L0=1.0, rng=1)
    assert np.isfinite(tiny).all() and tiny.std() > 0
    sensor = wfr.ShackHartmann(wfr.Geometry("fried", 5, pitch=0.1), oversample=2)
    for r0, L0 in ((0.1, 1e300), (1e-300, 25.0)):
        atm = wfr.FrozenFlow(sensor, r0=r0, L0=L0, steps=3)
        assert np.isfinite(atm.screen(2)).all()
    with pytest.raises(ValueError, match="beyond the float range"):
        screens.von_karman(16, pixel_scale=1e300, r0=1e-300, rng=1)
    psd = screens.von_karman_psd(np.array([1.0, 1e200]), 1e-100, 1e300)  # L0**2 raised OverflowError
    assert psd[0] == pytest.approx(0.023 * 1e-100 ** (-5 / 3), rel=1e-12) and psd[1] == 0.0


def test_seeing_walks_refuse_what_would_hang():
    """A NaN or zero rate made the walk's reflection loop forever or divide by zero."""
    walk = wfr.SeeingWalk(0.08, 0.2, rng=0)
    for rate, kind in ((math.nan, ValueError), (0.0, ValueError), (-1.0, ValueError), ("1", TypeError)):
        with pytest.raises(kind, match="rate"):
            walk.sample(10, rate)
    with pytest.raises(ValueError, match="steps"):
        walk.sample(-1, 100.0)
    r0 = wfr.SeeingWalk(0.08, 0.2, tau=1e-9, rng=0).sample(1000, 1e3)  # kicks of many ranges fold back
    assert r0.min() >= 0.08 and r0.max() <= 0.2
    with pytest.raises(TypeError, match="seeing: expected real numbers"):
        wfr.FrozenFlow(wfr.ShackHartmann(wfr.Geometry("fried", 5)), r0=0.1, steps=2, seeing=np.ones(2) * (1 + 1j))


def test_screen_rng_errors_say_what_a_seed_is():
    with pytest.raises(ValueError, match=r"rng: expected a seed >= 0.*got -1"):
        wfr.screens.phase_randomness(4, 9, rng=-1)
    with pytest.raises(TypeError, match=r"rng: expected None, an integer seed"):
        wfr.screens.von_karman(8, pixel_scale=0.1, r0=0.1, rng=True)


# The von Karman structure function against mpmath, for every outer scale.
def test_the_von_karman_structure_function_is_exact_at_every_outer_scale():
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 40

    def reference(r, r0, L0):
        r, r0, L0 = mp.mpf(r), mp.mpf(r0), mp.mpf(L0)
        nu = mp.mpf(5) / 6
        b = (
            2**-nu
            * mp.gamma(mp.mpf(11) / 6)
            / mp.pi ** (mp.mpf(8) / 3)
            * (mp.mpf(24) / 5 * mp.gamma(mp.mpf(6) / 5)) ** nu
        )
        x = 2 * mp.pi * r / L0
        return 2 * (L0 / r0) ** (mp.mpf(5) / 3) * b * (2 ** (nu - 1) * mp.gamma(nu) - x**nu * mp.besselk(nu, x))

    r = np.array([1e-7, 1e-3, 0.05, 0.3, 1.0, 3.0, 10.0, 100.0, 1e4])
    for L0 in (1e-3, 0.1, 1.0, 25.0, 1e3, 1e5, 1e8):
        got = wfr.atmosphere.structure_function(r, 0.1, L0)
        want = np.array([float(reference(v, 0.1, L0)) for v in r])
        np.testing.assert_allclose(got, want, rtol=1e-12)
        assert np.all(got <= wfr.atmosphere.structure_function(r, 0.1))  # never above Kolmogorov
    np.testing.assert_allclose(
        wfr.atmosphere.structure_function(r, 0.1, 1e300), wfr.atmosphere.structure_function(r, 0.1), rtol=1e-13
    )
    tiny = wfr.atmosphere.structure_function(r, 0.1, 1e-300)
    assert np.all(np.isfinite(tiny)) and np.all(tiny >= 0)
    # Consumers at large L0 run and approach Kolmogorov.
    g = wfr.Geometry("fried", 9, pitch=0.15)
    lsq = wfr.LeastSquares(g)
    assert wfr.expected_error(lsq, g, r0=0.15, L0=1e8) == pytest.approx(wfr.expected_error(lsq, g, r0=0.15), rel=1e-3)
    assert np.isfinite(wfr.MAP(g, r0=0.15, L0=1e4, noise=1.0).matrix()).all()
