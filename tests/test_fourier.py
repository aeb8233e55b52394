"""Fourier reconstructors: exactness where theory says so, boundaries, noise, errors."""

import numpy as np
import pytest

import wfrecon as wfr

KINDS = wfr.GEOMETRIES


def band_limited_periodic(n, rng, kmax=3):
    """A real periodic phase on the n-torus with frequencies |k| <= kmax (< n/2)."""
    y, x = np.mgrid[0:n, 0:n] * (2 * np.pi / n)
    p = np.zeros((n, n))
    for kx in range(-kmax, kmax + 1):
        for ky in range(-kmax, kmax + 1):
            a, ph = rng.normal(), rng.uniform(0, 2 * np.pi)
            p += a * np.cos(kx * x + ky * y + ph)
    return p


def periodic_slopes(kind, p, h):
    """Slopes of the periodic model on the full torus (wrap-around included)."""
    r = lambda a, s, ax: np.roll(a, -s, axis=ax)  # a[i + s]
    if kind == "hudgin":
        return (r(p, 1, 1) - p) / h, (r(p, 1, 0) - p) / h
    if kind == "fried":
        dx = r(p, 1, 1) - p
        dy = r(p, 1, 0) - p
        return (dx + r(dx, 1, 0)) / (2 * h), (dy + r(dy, 1, 1)) / (2 * h)
    # Southwell: (s[c] + s[c+1]) / 2 = (p[c+1] - p[c]) / h on the torus, solved in Fourier
    # space for a band-limited p (no Nyquist content, so 1 + e^{iu} != 0).
    n = p.shape[0]
    u = 2 * np.pi * np.fft.fftfreq(n)
    P = np.fft.fft2(p)
    gx = (np.exp(1j * u[None, :]) - 1) / ((1 + np.exp(1j * u[None, :])) / 2)
    gy = (np.exp(1j * u[:, None]) - 1) / ((1 + np.exp(1j * u[:, None])) / 2)
    return np.fft.ifft2(gx * P).real / h, np.fft.ifft2(gy * P).real / h


def remove_unseen(kind, p, mask=None):
    """Remove piston (and for Fried the two checkerboard sublattice means) over the mask."""
    mask = np.ones(p.shape, bool) if mask is None else mask
    q = p.copy()
    if kind == "fried":
        colour = np.indices(p.shape).sum(0) % 2
        for c in (0, 1):
            sel = mask & (colour == c)
            q[sel] -= q[sel].mean()
    else:
        q[mask] -= q[mask].mean()
    return q


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("n", [8, 15, 32])
def test_band_limited_periodic_phase_is_exact(kind, n, rng):
    h = 0.7
    p = band_limited_periodic(n, rng)
    sx, sy = periodic_slopes(kind, p, h)
    f = wfr.Fourier(wfr.Geometry(kind, n, pitch=h), boundary="periodic")
    est = f.reconstruct(sx, sy)
    expected = remove_unseen(kind, p)
    assert np.abs(est - expected).max() < 1e-10 * np.abs(expected).max()


def test_paper_printed_fried_filter_is_not_the_inverse(rng):
    """Eq. 8 exactly as printed fails on exact periodic Fried data; our filter does not."""
    n = 16
    p = band_limited_periodic(n, rng)
    sx, sy = periodic_slopes("fried", p, 1.0)
    k = np.fft.fftfreq(n) * n
    K, L = k[None, :], k[:, None]  # paper: k along x (first index i), l along y
    e = lambda t: np.exp(1j * 2 * np.pi * t / n)
    num = (np.conj(e(K)) - 1) * (e(L) + 1) * np.fft.fft2(sx) + (np.conj(e(L)) - 1) * (e(K) + 1) * np.fft.fft2(sy)
    den = 2 * (
        np.sin(np.pi * K / n) ** 2 * np.cos(np.pi * L / n) ** 2
        + np.sin(np.pi * L / n) ** 2 * np.cos(np.pi * K / n) ** 2
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        spec = np.where(den > 1e-12, num / den, 0)
    printed = np.fft.ifft2(spec).real
    expected = remove_unseen("fried", p)
    printed_err = np.abs(remove_unseen("fried", printed) - expected).max() / np.abs(expected).max()
    ours = wfr.Fourier(wfr.Geometry("fried", n), boundary="periodic").reconstruct(sx, sy)
    assert printed_err > 0.1
    assert np.abs(ours - expected).max() < 1e-10 * np.abs(expected).max()


def smooth_phase(n, rng, h=1.0, terms=6):
    """A smooth non-periodic phase and its exact gradients at the grid points."""
    y, x = np.mgrid[0:n, 0:n] * h
    p = np.zeros((n, n))
    gx = np.zeros((n, n))
    gy = np.zeros((n, n))
    for _ in range(terms):
        fx, fy = rng.normal(scale=1.2 / (n * h), size=2) * 2 * np.pi
        a, ph = rng.normal(), rng.uniform(0, 2 * np.pi)
        arg = fx * x + fy * y + ph
        p += a * np.sin(arg)
        gx += a * fx * np.cos(arg)
        gy += a * fy * np.cos(arg)
    return p, gx, gy


def slopes_of(g, p, gx, gy):
    if g.kind == "southwell":
        return gx, gy
    A, _ = g.operators()
    # Zeros (not split_slopes' NaN) where a slope is not valid: the noise scale below is
    # taken over the whole arrays.
    return tuple(np.nan_to_num(s) for s in g.split_slopes(A @ p[g.mask]))


def test_hudgin_extension_exact_for_any_phase(rng):
    n = 13
    p = rng.normal(size=(n, n))
    g = wfr.Geometry("hudgin", n)
    sx, sy = slopes_of(g, p, None, None)
    est = wfr.Fourier(g, boundary="extension").reconstruct(sx, sy)
    np.testing.assert_allclose(est, p - p.mean(), atol=1e-10)


def test_southwell_extension_exact_when_eq3_holds():
    n, h = 12, 0.5
    y, x = np.mgrid[0:n, 0:n] * h
    p = 0.3 * x**2 - 1.1 * x * y + 0.7 * y**2 + 2 * x
    sx, sy = 0.6 * x - 1.1 * y + 2, -1.1 * x + 1.4 * y
    est = wfr.Fourier(wfr.Geometry("southwell", n, pitch=h), boundary="extension").reconstruct(sx, sy)
    np.testing.assert_allclose(est, p - p.mean(), atol=1e-10)


@pytest.mark.parametrize("kind", ["hudgin", "southwell"])
@pytest.mark.parametrize("n", [5, 16, 23])
def test_mirror_equals_least_squares(kind, n, rng):
    g = wfr.Geometry(kind, n, pitch=1.7)
    (xr, xc), (yr, yc) = g.slope_shapes
    sx, sy = (
        rng.normal(size=(2, 3, xr, xc))
        if xr == yr and xc == yc
        else (rng.normal(size=(3, xr, xc)), rng.normal(size=(3, yr, yc)))
    )
    lsq = wfr.LeastSquares(g).reconstruct(sx, sy)
    mirror = wfr.Fourier(g, boundary="mirror").reconstruct(sx, sy)
    assert np.abs(mirror - lsq).max() < 1e-9 * np.abs(lsq).max()


def test_fried_mirror_is_close_to_least_squares(rng):
    n = 24
    g = wfr.Geometry("fried", n)
    p, gx, gy = smooth_phase(n, rng)
    sx, sy = slopes_of(g, p, gx, gy)
    lsq = wfr.LeastSquares(g).reconstruct(sx, sy)
    mirror = wfr.Fourier(g, boundary="mirror").reconstruct(sx, sy)
    assert np.corrcoef(lsq.ravel(), mirror.ravel())[0, 1] > 0.999


@pytest.mark.parametrize("n", [4, 9, 16, 31])
def test_periodic_hudgin_noise_propagation_analytic(n):
    """Unit white noise on the N(N-1) measured x- and y-slopes (wrap-around slopes zero).
    The periodic filter is a circulant R_x, R_y; column norms² are (h²/N²) Σ_k |dx|²/|d|⁴
    (Parseval), the same for every column, and Σ_k |dx|²/|d|⁴ = Σ_k |dy|²/|d|⁴ =
    ½ Σ_k 1/|d|² by symmetry. So trace(R Rᵀ)/N² = ((N-1)/N) (h²/N²) Σ_{k≠0} 1/|d_k|²,
    |d_k|² = 4 sin²(πk/N) + 4 sin²(πl/N)."""
    h = 0.6
    g = wfr.Geometry("hudgin", n, pitch=h)
    f = wfr.Fourier(g, boundary="periodic")
    (xr, xc), (yr, yc) = g.slope_shapes
    m = g.n_slopes
    eye = np.eye(m)
    sx = eye[:, : xr * xc].reshape(m, xr, xc)
    sy = eye[:, xr * xc :].reshape(m, yr, yc)
    columns = f.reconstruct(sx, sy)  # (m, N, N): R applied to each unit slope
    got = np.sum(columns**2) / n**2
    k = np.arange(n)
    d2 = 4 * np.sin(np.pi * k / n) ** 2
    d2 = d2[:, None] + d2[None, :]
    expected = (n - 1) / n * h**2 / n**2 * np.sum(1.0 / d2.ravel()[1:])
    assert abs(got - expected) < 1e-12 * expected


def correlation(a, b, mask):
    return np.corrcoef(a[mask], b[mask])[0, 1]


@pytest.mark.parametrize("kind", KINDS)
def test_extension_beats_periodic(kind):
    rng = np.random.default_rng(7)
    n = 16
    g = wfr.Geometry(kind, n)
    per, ext = wfr.Fourier(g, boundary="periodic"), wfr.Fourier(g, boundary="extension")
    scores = []
    for _ in range(20):
        p, gx, gy = smooth_phase(n, rng)
        sx, sy = slopes_of(g, p, gx, gy)
        scores.append(
            (correlation(p, per.reconstruct(sx, sy), g.mask), correlation(p, ext.reconstruct(sx, sy), g.mask))
        )
    scores = np.array(scores)
    assert scores[:, 1].mean() > scores[:, 0].mean() + 0.02, scores.mean(0)
    assert (scores[:, 1] > scores[:, 0]).mean() >= 0.8


def pupil_errors(kind, noise, trials=10, n=24, seed=11):
    """RMS error against the truth over a circular pupil: extension, gerchberg, least squares."""
    rng = np.random.default_rng(seed)
    g = wfr.Geometry(kind, n, mask=wfr.circular_mask(n))
    recs = [
        wfr.Fourier(g, boundary="extension"),
        wfr.Fourier(g, boundary="gerchberg", iterations=30),
        wfr.LeastSquares(g),
    ]
    errs = []
    for _ in range(trials):
        p, gx, gy = smooth_phase(n, rng)
        sx, sy = slopes_of(g, p, gx, gy)
        scale = noise * np.std(np.concatenate([sx.ravel(), sy.ravel()]))
        sx = sx + scale * rng.normal(size=sx.shape)
        sy = sy + scale * rng.normal(size=sy.shape)
        truth = remove_unseen(kind, p, g.mask)[g.mask]
        errs.append([np.sqrt(np.mean((r.reconstruct(sx, sy)[g.mask] - truth) ** 2)) for r in recs])
    return np.mean(errs, axis=0)


@pytest.mark.parametrize("kind", ["hudgin", "southwell"])
def test_gerchberg_beats_extension_on_a_circular_pupil(kind):
    """Gerchberg converges to the masked least-squares solution, the best linear unbiased
    estimate under white noise: with noisy slopes it beats extension (plain copies)."""
    ext, ger, lsq = pupil_errors(kind, noise=0.2)
    assert ger < 0.97 * ext, (ext, ger)
    assert abs(ger - lsq) < 0.02 * lsq, (ger, lsq)


def test_fried_extension_beats_least_squares_under_noise():
    """A finding, kept as a test: the Fried extension (boundary differences estimated from
    the curl-free relation) on a circular pupil with noisy slopes has a lower error than
    least squares and Gerchberg (measured 0.109 against 0.115 and 0.114): the Fried
    least-squares inverse amplifies near-waffle noise, the extended torus field less so.
    Gerchberg still converges to least squares."""
    ext, ger, lsq = pupil_errors("fried", noise=0.2)
    assert ext < 0.97 * lsq and ext < 0.97 * ger, (ext, ger, lsq)
    assert abs(ger - lsq) < 0.02 * lsq, (ger, lsq)


def test_gerchberg_removes_the_fried_boundary_error():
    """Noiseless Fried slopes in a pupil: extension leaves a boundary error, Gerchberg
    (30 iterations) removes most of it; least squares is exact."""
    ext, ger, lsq = pupil_errors("fried", noise=0.0)
    assert ger < 0.05 * ext and lsq < 1e-10, (ext, ger, lsq)


def test_hudgin_extension_is_exact_on_a_circular_pupil():
    """A finding, kept as a test: for noiseless Hudgin slopes the extension method's
    copies along columns/rows are curl-free, so it is exact on a circular pupil too."""
    ext, ger, lsq = pupil_errors("hudgin", noise=0.0, trials=3)
    assert ext < 1e-12 and lsq < 1e-12


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("boundary", ["extension", "gerchberg"])
def test_masked_output_and_stacks(kind, boundary, rng):
    n = 12
    g = wfr.Geometry(kind, n, mask=wfr.circular_mask(n, obstruction=0.25))
    f = wfr.Fourier(g, boundary=boundary, iterations=3 if boundary == "gerchberg" else None)
    (xr, xc), (yr, yc) = g.slope_shapes
    sx, sy = rng.normal(size=(4, xr, xc)), rng.normal(size=(4, yr, yc))
    stack = f.reconstruct(sx, sy)
    assert np.isnan(stack[:, ~g.mask]).all() and np.isfinite(stack[:, g.mask]).all()
    for i in range(4):
        np.testing.assert_array_equal(stack[i], f.reconstruct(sx[i], sy[i]))
    out = np.empty((4, n, n))
    assert f.reconstruct(sx, sy, out=out) is out
    np.testing.assert_array_equal(out, stack)
    # piston removed over the mask
    assert np.abs(np.nanmean(stack, axis=(1, 2))).max() < 1e-12


def test_float32_and_views_match(rng):
    g = wfr.Geometry("fried", 10)
    f = wfr.Fourier(g)
    sx, sy = rng.normal(size=(2, 9, 9))
    ref = f.reconstruct(sx.astype(np.float32).astype(float), sy.astype(np.float32).astype(float))
    np.testing.assert_array_equal(f.reconstruct(sx.astype(np.float32), sy.astype(np.float32)), ref)
    np.testing.assert_array_equal(f.reconstruct(np.asfortranarray(sx), sy[::-1][::-1]), f.reconstruct(sx, sy))


ERRORS = [
    (
        lambda: wfr.Fourier(wfr.Geometry("hudgin", 8), boundary="cosine"),
        ValueError,
        r"unknown Fourier boundary 'cosine'.*extension",
    ),
    (lambda: wfr.Fourier(wfr.Geometry("hudgin", 8), boundary=3), TypeError, r"boundary: expected"),
    (
        lambda: wfr.Fourier(wfr.Geometry("hudgin", 8, mask=wfr.circular_mask(8)), boundary="periodic"),
        ValueError,
        r"mask: expected no mask with boundary 'periodic'.*extension",
    ),
    (
        lambda: wfr.Fourier(wfr.Geometry("fried", 8, mask=wfr.circular_mask(8)), boundary="mirror"),
        ValueError,
        r"mask.*'mirror'",
    ),
    (
        lambda: wfr.Fourier(wfr.Geometry("fried", 8), boundary="gerchberg", iterations=-1),
        ValueError,
        r"iterations: expected an integer from 0 to 10000.*got -1",
    ),
    (
        lambda: wfr.Fourier(wfr.Geometry("fried", 8), boundary="gerchberg", iterations=2.5),
        TypeError,
        r"iterations.*float",
    ),
    (lambda: wfr.Fourier("fried"), TypeError, r"geometry: expected a wfrecon.Geometry"),
    (
        lambda: wfr.Fourier(wfr.Geometry("fried", 8)).reconstruct(np.zeros((8, 8)), np.zeros((7, 7))),
        ValueError,
        r"sx \(fried, N=8\): expected shape \(7, 7\)",
    ),
    (
        lambda: wfr.Fourier(wfr.Geometry("fried", 8)).reconstruct(np.full((7, 7), np.nan), np.zeros((7, 7))),
        ValueError,
        r"sx \(inside the mask\): expected finite values, got 49",
    ),
    (
        lambda: wfr.Fourier(wfr.Geometry("fried", 8), boundary="periodic").reconstruct(
            np.full((8, 8), np.inf), np.zeros((8, 8))
        ),
        ValueError,
        r"sx \(periodic, 8x8\): expected finite",
    ),
    (
        lambda: wfr.Fourier(wfr.Geometry("hudgin", 8)).reconstruct(np.zeros((8, 7), complex), np.zeros((7, 8))),
        TypeError,
        r"sx: expected a real float array.*complex",
    ),
    (
        lambda: wfr.Fourier(wfr.Geometry("hudgin", 8)).reconstruct(np.zeros((2, 8, 7)), np.zeros((3, 7, 8))),
        ValueError,
        r"same number of frames",
    ),
    (
        lambda: wfr.Fourier(wfr.Geometry("hudgin", 8)).reconstruct(
            np.zeros((8, 7)), np.zeros((7, 8)), out=np.zeros((8, 8), int)
        ),
        TypeError,
        r"out: expected a float64",
    ),
]


@pytest.mark.parametrize("call,exc,pattern", ERRORS)
def test_fourier_bad_input(call, exc, pattern):
    with pytest.raises(exc, match=pattern):
        call()


@pytest.mark.parametrize(
    "make",
    [
        lambda g: wfr.Fourier(g, boundary="extension"),
        lambda g: wfr.Fourier(g, boundary="gerchberg", iterations=2),
        lambda g: wfr.LeastSquares(g, method="sparse"),
        lambda g: wfr.LeastSquares(g, method="dense"),
    ],
)
def test_threaded_stacks_equal_single_frames(make, rng):
    """Large stacks are split over threads, each with its own scratch: same numbers."""
    g = wfr.Geometry("fried", 33, mask=wfr.circular_mask(33))
    rec = make(g)
    sx, sy = rng.normal(size=(2, 17, 32, 32))
    stack = rec.reconstruct(sx, sy)
    for i in (0, 8, 16):
        np.testing.assert_allclose(stack[i], rec.reconstruct(sx[i], sy[i]), rtol=0, atol=1e-12, equal_nan=True)
    bad = sx.copy()
    bad[12, 16, 16] = np.nan
    with pytest.raises(ValueError, match="expected finite values, got 1"):
        rec.reconstruct(bad, sy)


@pytest.mark.parametrize("kind", ["fried", "hudgin", "southwell"])
@pytest.mark.parametrize("boundary", ["periodic", "extension", "mirror", "gerchberg"])
def test_float32_transforms_agree_with_float64(kind, boundary):
    """dtype="float32" runs the transforms and filters in single precision (slopes in and
    phase out stay float64): within 1e-5 of the float64 result relative to its largest value
    (measured at most 3.5e-7, N = 24, every geometry and boundary)."""
    g = wfr.Geometry(kind, 24)
    (a, b), (c, d) = g.slope_shapes
    rng = np.random.default_rng(7)
    sx, sy = rng.normal(size=(3, a, b)), rng.normal(size=(3, c, d))
    double = wfr.Fourier(g, boundary=boundary).reconstruct(sx, sy)
    f = wfr.Fourier(g, boundary=boundary, dtype="float32")
    single = f.reconstruct(sx, sy)
    assert single.dtype == np.float64 and f.dtype == "float32" and "float32" in repr(f)
    assert np.abs(single - double).max() < 1e-5 * np.abs(double).max()
    assert np.abs(single - double).max() > 0  # it does run in single precision


@pytest.mark.parametrize("kind", ["fried", "hudgin", "southwell"])
@pytest.mark.parametrize("boundary", ["periodic", "extension", "mirror", "gerchberg"])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_float32_slopes_read_directly_equal_their_float64_values(kind, boundary, dtype):
    """float32 slopes go into the transforms without a float64 copy: the same phase, bit for
    bit, as their float64 values; contiguous and strided, single frames and stacks."""
    mask = None if boundary in ("periodic", "mirror") else wfr.circular_mask(20)
    g = wfr.Geometry(kind, 20, mask=mask)
    f = wfr.Fourier(g, boundary=boundary, dtype=dtype)
    (a, b), (c, d) = g.slope_shapes
    rng = np.random.default_rng(11)
    sx, sy = rng.normal(size=(3, a, b)).astype(np.float32), rng.normal(size=(3, c, d)).astype(np.float32)
    want = f.reconstruct(sx.astype(np.float64), sy.astype(np.float64))
    np.testing.assert_array_equal(f.reconstruct(sx, sy), want)
    np.testing.assert_array_equal(f.reconstruct(sx[1], sy[1]), want[1])
    strided = np.asfortranarray(sx[2]), sy[2].T.copy().T  # C-order data read through F-order views
    np.testing.assert_array_equal(f.reconstruct(*strided), want[2])
    bad = sx.copy()
    sx_mask = g.slope_masks()[0]
    bad[1][sx_mask] = np.nan
    with pytest.raises(ValueError, match=rf"sx.*got {sx_mask.sum()} NaN"):
        f.reconstruct(bad, sy)


def test_float32_full_periodic_slopes_read_directly():
    g = wfr.Geometry("hudgin", 16)
    f = wfr.Fourier(g, boundary="periodic")
    sx, sy = np.random.default_rng(2).normal(size=(2, 16, 16)).astype(np.float32)
    np.testing.assert_array_equal(f.reconstruct(sx, sy), f.reconstruct(sx.astype(float), sy.astype(float)))
    sx[3, 4] = np.inf
    with pytest.raises(ValueError, match=r"sx \(periodic, 16x16\).*got 1 NaN or infinite"):
        f.reconstruct(sx, sy)


def test_float32_wiener_and_bad_dtypes():
    g = wfr.Geometry("hudgin", 16, pitch=0.15)
    rng = np.random.default_rng(8)
    sx, sy = rng.normal(size=(16, 15)), rng.normal(size=(15, 16))
    kw = {"r0": 0.15, "L0": 25.0, "noise": 2.0}
    double = wfr.Fourier(g, **kw).reconstruct(sx, sy)
    single = wfr.Fourier(g, dtype=np.float32, **kw).reconstruct(sx, sy)
    assert np.abs(single - double).max() < 1e-5 * np.abs(double).max()
    assert wfr.Fourier(g).dtype == "float64"
    with pytest.raises(ValueError, match="'float64' or 'float32'"):
        wfr.Fourier(g, dtype="float16")


@pytest.mark.parametrize("kind", ["fried", "hudgin", "southwell"])
@pytest.mark.parametrize("boundary", ["periodic", "extension", "mirror", "gerchberg"])
@pytest.mark.parametrize("dtype", ["float64", "float32"])
def test_every_measured_slope_is_checked_and_no_other(kind, boundary, dtype):
    """One NaN or infinity at any valid slope is refused, whichever way the plan lays it (x and
    y side by side, x or y alone at the torus's last column and row, mirror images); one
    outside the mask is not read."""
    n = 7
    mask = None if boundary in ("periodic", "mirror") else wfr.circular_mask(n)
    g = wfr.Geometry(kind, n, mask=mask)
    f = wfr.Fourier(g, boundary=boundary, dtype=dtype, **({"iterations": 2} if boundary == "gerchberg" else {}))
    (a, b), (c, d) = g.slope_shapes
    rng = np.random.default_rng(5)
    sx, sy = rng.normal(size=(a, b)), rng.normal(size=(c, d))
    for name, valid in zip(("sx", "sy"), g.slope_masks(), strict=True):
        for index in np.ndindex(valid.shape):
            for bad_value in (np.nan, -np.inf):
                slopes = {"sx": sx.copy(), "sy": sy.copy()}
                slopes[name][index] = bad_value
                if valid[index]:
                    with pytest.raises(ValueError, match=rf"{name}.*got 1 NaN"):
                        f.reconstruct(slopes["sx"], slopes["sy"])
                else:
                    assert np.isfinite(f.reconstruct(slopes["sx"], slopes["sy"])[g.mask]).all()
