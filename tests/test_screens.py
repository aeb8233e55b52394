"""Screens: reproducibility, the paper's phase randomness, von Kármán statistics."""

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
