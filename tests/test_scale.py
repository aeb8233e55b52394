"""The scale issue: the sparse lenslet-aware MAP on its fine lattice (its stencil against the
exact mean gradient, its solve against a dense numpy solve, q = 1 against the point model,
its residual against the dense lenslet MAP), and its bad input."""

import numpy as np
import pytest
import scipy.sparse

import wfrecon as wfr
from wfrecon import lattice, screens

R0, L0 = 0.15, 25.0


def bilinear_mean_gradients(fine: np.ndarray, q: int, corner: tuple[int, int], samples: int = 8):
    """The mean x- and y-gradient over the lenslet [a0, a0 + q] x [b0, b0 + q] (fine indices)
    of the cell-wise bilinear interpolant of `fine`, in phase per pitch: its derivative
    averaged over `samples`² midpoints per fine cell (exact: ∂x of a bilinear cell is linear
    in y, constant in x, and the midpoint rule integrates it exactly)."""
    a0, b0 = corner
    u = (np.arange(samples) + 0.5) / samples
    gx, gy = [], []
    for b in range(b0, b0 + q):
        for a in range(a0, a0 + q):
            f00, f01, f10, f11 = fine[b, a], fine[b, a + 1], fine[b + 1, a], fine[b + 1, a + 1]
            v = u[:, None]  # y within the cell (rows), x along columns
            w = u[None, :]
            dx = (1 - v) * (f01 - f00) + v * (f11 - f10)  # per fine spacing
            dy = (1 - w) * (f10 - f00) + w * (f11 - f01)
            gx.append(dx.mean() * q)  # per pitch
            gy.append(dy.mean() * q)
    return np.mean(gx), np.mean(gy)


@pytest.mark.parametrize("kind,q", [("fried", 1), ("fried", 2), ("fried", 3), ("southwell", 2), ("southwell", 4)])
def test_lattice_stencil_is_the_mean_gradient_of_the_bilinear_phase(kind, q):
    """B φ_f against the brute-force mean gradient of the bilinear interpolant, every valid
    lenslet of a masked geometry: equal to 1e-12."""
    g = wfr.Geometry(kind, 6, mask=wfr.circular_mask(6))
    lat = lattice.FineLattice(g, q)
    fine = np.random.default_rng(3).standard_normal(lat.shape)
    got = lat.b @ fine.ravel()[lat.points]
    xc, yc = wfr.atmosphere.lenslet_corners(g)
    origin = 0.0 if kind == "fried" else -0.5
    want = []
    for corners, axis in [(xc, 0), (yc, 1)]:
        for x0, y0 in corners:
            corner = (round(q * (x0 - origin)), round(q * (y0 - origin)))
            want.append(bilinear_mean_gradients(fine, q, corner)[axis])
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", ["fried", "southwell"])
def test_lattice_map_solves_its_normal_equations(kind):
    """The Rust engine's R against a dense numpy solve of the same normal equations (built
    from FineLattice's B and Laplacian), read at the phase points, piston removed: 1e-8."""
    g = wfr.Geometry(kind, 7, mask=wfr.circular_mask(7), pitch=0.2)
    sigma = 3.0
    lam = wfr.reconstructors.noise_ratio(g, R0, np.full(g.n_slopes, sigma))
    lat = lattice.FineLattice(g, 2)
    b, lap = lat.b.toarray(), lat.laplacian().toarray()
    v1 = wfr.atmosphere.laplacian_variance(1.0, 1.0, L0 / g.pitch)
    m = b.T @ np.diag(1 / lam) @ b + 4 * lap.T @ lap / v1  # q² LᵀL / V(h), q = 2
    rhs = b.T @ np.diag(1 / lam)
    x = np.linalg.lstsq(m, rhs, rcond=None)[0]  # singular only in the piston
    r = x[lat.read] * g.pitch
    r -= r.mean(axis=0)
    got = wfr.MAP(g, r0=R0, L0=L0, noise=sigma, aliasing=True, method="sparse").matrix()
    assert np.abs(got - r).max() < 1e-8 * np.abs(r).max()


def test_lattice_of_one_sample_per_pitch_is_the_point_model_on_fried():
    """q = 1 on Fried: B is Fried's slope operator and the prior the same biharmonic one, so
    the lattice MAP is the sparse point-model MAP (to 1e-8), with per-slope noise."""
    g = wfr.Geometry("fried", 8, mask=wfr.circular_mask(8), pitch=0.15)
    (xr, xc), (yr, yc) = g.slope_shapes
    rng = np.random.default_rng(2)
    noise = (rng.uniform(5, 20, (xr, xc)), rng.uniform(5, 20, (yr, yc)))
    a = wfr.MAP(g, r0=R0, L0=L0, noise=noise, aliasing=True, method="sparse", lattice=1).matrix()
    b = wfr.MAP(g, r0=R0, L0=L0, noise=noise, aliasing=False, method="sparse").matrix()
    assert np.abs(a - b).max() < 1e-8 * np.abs(b).max()


def pupil_residuals(kind, recs, noise_rad, trials=30):
    """RMS residual (rad) on the issue's pupil (N = 33, obstruction 0.14, pitch = r0 = 0.15
    m): ``test_optimal.residuals`` with the pupil's geometry (its mask scores)."""
    from test_optimal import residuals

    g = wfr.Geometry(kind, 33, mask=wfr.circular_mask(33, obstruction=0.14), pitch=0.15)
    return residuals(g, recs, 0.15, R0, noise_rad, trials=trials)


@pytest.mark.parametrize("kind", ["fried", "southwell"])
def test_sparse_lenslet_map_is_within_five_percent_of_the_dense_one(kind):
    """The issue's pupil at 0, 1 and 4 rad per pitch, 30 screens: the sparse lenslet-aware
    MAP (q = 2) within 5 % of the dense lenslet MAP (measured 1.3-2.6 %), and at zero noise
    it keeps the aliasing gain the point model loses (Fried: < 0.6 x least squares)."""
    from test_optimal import maps

    g = wfr.Geometry(kind, 33, mask=wfr.circular_mask(33, obstruction=0.14), pitch=0.15)
    for noise in [0.0, 1.0, 4.0]:
        v = pupil_residuals(kind, maps(g, noise, dense=(True, "dense"), sparse=(True, "sparse")), noise)
        assert v["sparse"] < 1.05 * v["dense"], (noise, v)
        if kind == "fried" and noise == 0.0:
            assert v["sparse"] < 0.6 * v["lsq"], v


def test_auto_takes_the_lattice_map_where_the_dense_one_does_not_fit():
    """method="auto" over the memory limit: the sparse lenslet-aware MAP (aliasing kept, no
    warning); for Hudgin the point model with a warning."""
    g = wfr.Geometry("fried", 16, pitch=0.15)
    m = wfr.MAP(g, r0=R0, noise=1.0, memory_limit=4 << 20)  # dense: 6 MB; the lattice's build: 2.5 MB
    assert (m.method, m.aliasing, m.lattice) == ("sparse", True, 2)
    assert "lattice=2" in repr(m)
    with pytest.warns(UserWarning, match="Hudgin has no lenslet squares"):
        h = wfr.MAP(wfr.Geometry("hudgin", 16), r0=R0, noise=1.0, memory_limit=4 << 20)
    assert (h.method, h.aliasing, h.lattice) == ("sparse", False, None)


@pytest.mark.parametrize(
    "kwargs,exc,pattern",
    [
        (dict(lattice=0), ValueError, r"lattice: expected an integer >= 1 .*got 0"),
        (dict(lattice=1.5), TypeError, r"lattice: expected an integer >= 1 .*got float"),
        (dict(lattice=True), TypeError, r"lattice: expected an integer"),
        (dict(memory_limit=1000), wfr.MemoryLimitError, r"lattice MAP's sparse factor and its assembly .* at least"),
    ],
)
def test_lattice_map_bad_input(kwargs, exc, pattern):
    g = wfr.Geometry("fried", 8)
    with pytest.raises(exc, match=pattern):
        wfr.MAP(g, r0=R0, noise=1.0, aliasing=True, method="sparse", **kwargs)


def test_lattice_map_refuses_what_it_cannot_model():
    with pytest.raises(ValueError, match=r"lattice: expected an even number for Southwell"):
        wfr.MAP(wfr.Geometry("southwell", 8), r0=R0, noise=1.0, method="sparse", lattice=3)
    with pytest.raises(ValueError, match=r"aliasing: expected False for a sparse Hudgin MAP"):
        wfr.MAP(wfr.Geometry("hudgin", 8), r0=R0, noise=1.0, method="sparse", aliasing=True)


def test_lattice_map_frames_stacks_and_nan():
    """A stack equals its frames one by one (blocks of 8, 4, 1 on the lattice's factor); a NaN
    slope is a ValueError naming it; a zero slope frame gives a zero phase."""
    g = wfr.Geometry("southwell", 10, mask=wfr.circular_mask(10), pitch=0.15)
    m = wfr.MAP(g, r0=R0, noise=2.0, aliasing=True, method="sparse")
    (xr, xc), (yr, yc) = g.slope_shapes
    rng = np.random.default_rng(4)
    sx, sy = rng.standard_normal((13, xr, xc)), rng.standard_normal((13, yr, yc))
    stack = m.reconstruct(sx, sy)
    for f in [0, 8, 12]:
        np.testing.assert_allclose(stack[f], m.reconstruct(sx[f], sy[f]), rtol=0, atol=1e-12, equal_nan=True)
    assert np.isnan(stack[:, ~g.mask]).all() and np.isfinite(stack[:, g.mask]).all()
    assert np.abs(np.nanmean(stack, axis=(1, 2))).max() < 1e-12  # piston removed
    bad = sx[0].copy()
    bad[np.nonzero(g.slope_masks()[0])[0][0], np.nonzero(g.slope_masks()[0])[1][0]] = np.nan
    with pytest.raises(ValueError, match=r"sx.*NaN|not finite"):
        m.reconstruct(bad, sy[0])
    zero = m.reconstruct(np.zeros((xr, xc)), np.zeros((yr, yc)))
    assert np.nanmax(np.abs(zero)) == 0.0
    assert isinstance(m._engine, wfr._core.LatticeMap) and m._engine.factor_nnz > 0
    assert scipy.sparse.issparse(lattice.FineLattice(g, 2).b)


def noisy_frames(g, count, r0, noise, seed):
    """`count` independent von Kármán slope frames of `g` (L0 = 25 m) with white noise of
    `noise` rad/m."""
    sensor = wfr.ShackHartmann(wfr.Geometry(g.kind, g.n, pitch=g.pitch), oversample=4)
    rng = np.random.default_rng(seed)
    xs, ys = [], []
    for _ in range(count):
        screen = screens.von_karman(sensor.lattice_size, pixel_scale=g.pitch / 4, r0=r0, L0=L0, rng=rng)
        sx, sy = sensor.slopes(screen)
        xs.append(sx + noise * rng.standard_normal(sx.shape))
        ys.append(sy + noise * rng.standard_normal(sy.shape))
    return np.array(xs), np.array(ys)


def test_tracker_window_is_estimate_turbulence_on_its_frames():
    """forgetting = 1: after 300 frames through a window of 200 (the ring wrapped), the
    estimate is estimate_turbulence's on the last 200 frames (the static part kept, as the
    tracker keeps it), to 1e-12; r0 within 10 % and the noise within 15 % of the truth
    (r0 = 0.1 m, 20 rad/m)."""
    g = wfr.Geometry("fried", 12, mask=wfr.circular_mask(12), pitch=0.15)
    sx, sy = noisy_frames(g, 300, 0.1, 20.0, seed=7)
    tracker = wfr.TurbulenceTracker(g, window=200, L0=25.0)
    for f in range(100):
        tracker.update(sx[f], sy[f])
    tracker.update(sx[100:], sy[100:])  # a stack, oldest first
    got = tracker.estimate()
    want = wfr.estimate_turbulence(sx[100:], sy[100:], g, L0=25.0, remove_static=False)
    assert got.r0 == pytest.approx(want.r0, rel=1e-12) and got.noise == pytest.approx(want.noise, rel=1e-12)
    assert tracker.frames == 300 and np.isnan(got.r0_error)
    assert abs(got.r0 / 0.1 - 1) < 0.10 and abs(got.noise / 20.0 - 1) < 0.15, got


def test_forgetting_follows_a_change_faster():
    """r0 jumps from 0.2 m to 0.08 m: 60 frames after, a forgetting factor of 0.95 (memory
    ~20 frames) reads r0 within 15 % of 0.08 m while the plain 200-frame window still mixes the two
    (above 0.1 m)."""
    g = wfr.Geometry("fried", 12, pitch=0.15)
    ax, ay = noisy_frames(g, 140, 0.2, 5.0, seed=8)
    bx, by = noisy_frames(g, 60, 0.08, 5.0, seed=9)
    window = wfr.TurbulenceTracker(g, window=200, L0=25.0)
    forgetting = wfr.TurbulenceTracker(g, window=200, forgetting=0.95, L0=25.0)
    for t in (window, forgetting):
        t.update(np.concatenate([ax, bx]), np.concatenate([ay, by]))
    assert abs(forgetting.estimate().r0 / 0.08 - 1) < 0.15, forgetting.estimate()
    assert window.estimate().r0 > 0.1, window.estimate()


@pytest.mark.parametrize(
    "kwargs,exc,pattern",
    [
        (dict(forgetting=0.0), ValueError, r"forgetting: expected a number in \(0, 1\], got 0.0"),
        (dict(forgetting=1.5), ValueError, r"forgetting: expected a number in \(0, 1\], got 1.5"),
        (dict(forgetting="1"), TypeError, r"forgetting: expected a number"),
        (dict(window=1), ValueError, r"window: expected an integer >= 2"),
        (dict(window=2.5), TypeError, r"window: expected an integer"),
        (dict(L0=-1.0), ValueError, r"L0"),
    ],
)
def test_tracker_bad_parameters(kwargs, exc, pattern):
    with pytest.raises(exc, match=pattern):
        wfr.TurbulenceTracker(wfr.Geometry("fried", 8), **kwargs)


def test_tracker_bad_frames():
    """Slopes of another geometry, NaN at a valid slope, no frame yet: clear errors; NaN
    outside the mask is ignored."""
    g = wfr.Geometry("fried", 8, mask=wfr.circular_mask(8))
    tracker = wfr.TurbulenceTracker(g, L0=25.0)
    with pytest.raises(ValueError, match=r"expected at least 1 frame .*got 0"):
        tracker.estimate()
    with pytest.raises(ValueError, match=r"sx: expected shape \(F, 7, 7\) or \(7, 7\), got \(8, 8\)"):
        tracker.update(np.zeros((8, 8)), np.zeros((8, 8)))  # Southwell's shapes
    sx, sy = np.ones((7, 7)), np.ones((7, 7))
    sx[g.slope_masks()[0]] = np.nan
    with pytest.raises(ValueError, match=r"sx: expected finite values at the valid slopes"):
        tracker.update(sx, sy)
    assert tracker.frames == 0
    sx = np.where(g.slope_masks()[0], 1.0, np.nan)
    tracker.update(sx, sy)
    assert tracker.frames == 1


def test_southwell_lattice_map_weights_the_noise_exactly():
    """Southwell N = 20, pitch = r0, 40 screens: the lattice MAP (noise exact on the raw
    slopes) within 4 % of the dense point MAP at 4 rad and 7 % at 8 (measured 2.3 and 5.7 %;
    the point-model sparse MAP, whose weights keep a diagonal, 3.7 and 10.9 %), and 20 % below
    least squares at 8 rad (measured 24 %)."""
    from test_optimal import residuals

    g = wfr.Geometry("southwell", 20, pitch=0.15)
    for noise, within in [(4.0, 0.04), (8.0, 0.07)]:
        sigma = noise / 0.15
        recs = {
            "lsq": wfr.LeastSquares(g),
            "dense": wfr.MAP(g, r0=R0, L0=L0, noise=sigma, aliasing=False, method="dense"),
            "lattice": wfr.MAP(g, r0=R0, L0=L0, noise=sigma, aliasing=True, method="sparse"),
            "point": wfr.MAP(g, r0=R0, L0=L0, noise=sigma, aliasing=False, method="sparse"),
        }
        v = residuals(g, recs, 0.15, R0, noise, trials=40)
        assert v["lattice"] < (1 + within) * v["dense"] and v["lattice"] < v["point"], (noise, v)
        if noise == 8.0:
            assert v["lattice"] < 0.8 * v["lsq"], v


@pytest.mark.parametrize(
    "boundary,dtype", [("periodic", "float64"), ("extension", "float32"), ("gerchberg", "float64")]
)
def test_a_large_fourier_frame_split_over_two_threads_is_the_same_frame(boundary, dtype):
    """N = 512 (P² at the split threshold): one frame runs its transforms, transposes and
    filter on two threads (each half of the rows), a stack one frame per thread; the same
    arithmetic, so the same phase bit for bit, whatever the boundary or precision."""
    g = wfr.Geometry("hudgin", 512, mask=None if boundary == "periodic" else wfr.circular_mask(512))
    f = wfr.Fourier(g, boundary=boundary, dtype=dtype, iterations=2 if boundary == "gerchberg" else None)
    assert f.grid**2 >= wfr._core.FOURIER_SPLIT_MIN  # the frame is split (else the test proves nothing)
    (xr, xc), (yr, yc) = g.slope_shapes
    rng = np.random.default_rng(9)
    sx, sy = rng.standard_normal((2, xr, xc)), rng.standard_normal((2, yr, yc))
    stack = f.reconstruct(sx, sy)
    for k in range(2):
        np.testing.assert_array_equal(f.reconstruct(sx[k], sy[k]), stack[k])
