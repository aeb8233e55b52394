"""Least squares: exact identities against the operators and numpy's pinv."""

import numpy as np
import pytest

import wfrecon as wfr

KINDS = wfr.GEOMETRIES


def two_piece_mask(n):
    m = np.zeros((n, n), bool)
    k = max(2, n // 2 - 1)
    m[:k, :k] = True
    m[n // 2 + 1 :, 2:] = True
    return m


MASKS = {
    "full": lambda n: None,
    "circle": lambda n: wfr.circular_mask(n),
    "annulus": lambda n: wfr.circular_mask(n, obstruction=0.3),
    "two-pieces": two_piece_mask,
}


def project_out_null_space(g, phase):
    """Remove the null-space part using an SVD of the dense A (independent of wfrecon's Z)."""
    A, _ = g.operators()
    _, s, vt = np.linalg.svd(A.toarray())
    rank = int((s > 1e-9 * s.max()).sum())
    null = vt[rank:]
    v = phase[g.mask]
    return v - null.T @ (null @ v)


@pytest.mark.parametrize("kind", ["fried", "hudgin"])
@pytest.mark.parametrize("mask", ["full", "circle", "two-pieces"])
@pytest.mark.parametrize("n", [4, 7, 12])
@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_phase_in_range_of_A_comes_back(kind, mask, n, method, rng):
    g = wfr.Geometry(kind, n, mask=MASKS[mask](n), pitch=0.37)
    A, _ = g.operators()
    truth = rng.normal(size=(n, n))
    sx, sy = g.split_slopes(A @ truth[g.mask])
    est = wfr.LeastSquares(g, method=method).reconstruct(sx, sy)
    expected = project_out_null_space(g, truth)
    err = np.linalg.norm(est[g.mask] - expected) / np.linalg.norm(expected)
    assert err < 1e-10
    assert np.all(np.isnan(est[~g.mask]))


@pytest.mark.parametrize("n", [3, 8, 15])
def test_southwell_exact_for_quadratic_gradients(n):
    """For a quadratic phase the exact point gradients satisfy eq. 3 exactly (D s = A phase)."""
    h = 0.5
    y, x = np.mgrid[0:n, 0:n] * h
    a, b, c, d, e = 0.3, -1.1, 0.7, 2.0, -0.4
    phase = a * x**2 + b * x * y + c * y**2 + d * x + e * y
    sx = 2 * a * x + b * y + d
    sy = b * x + 2 * c * y + e
    g = wfr.Geometry("southwell", n, pitch=h)
    A, D = g.operators()
    np.testing.assert_allclose(A @ phase.ravel(), D @ np.concatenate([sx.ravel(), sy.ravel()]), atol=1e-12)
    est = wfr.LeastSquares(g).reconstruct(sx, sy)
    expected = phase - phase.mean()
    assert np.linalg.norm(est - expected) / np.linalg.norm(expected) < 1e-10


@pytest.mark.parametrize("kind", KINDS)
def test_piston_gives_zero_slopes(kind):
    g = wfr.Geometry(kind, 6, pitch=2.0)
    A, _ = g.operators()
    assert np.abs(A @ np.full(36, 3.7)).max() < 1e-14


@pytest.mark.parametrize("n", [4, 5, 8])
def test_null_spaces(n):
    """Fried: the null space is exactly {piston, checkerboard}; Hudgin, Southwell: piston."""
    checker = ((np.indices((n, n)).sum(0) % 2) * 2 - 1).ravel().astype(float)
    piston = np.ones(n * n)
    for kind in KINDS:
        A, _ = wfr.Geometry(kind, n).operators()
        s = np.linalg.svd(A.toarray(), compute_uv=False)
        rank = int((s > 1e-10 * s.max()).sum())
        expected_null = [piston, checker] if kind == "fried" else [piston]
        assert n * n - rank == len(expected_null), kind
        for v in expected_null:
            assert np.abs(A @ v).max() < 1e-13
        if kind != "fried":
            assert np.abs(A @ checker).max() > 0.1
        z = wfr.Geometry(kind, n).null_space()
        basis = np.linalg.qr(np.array(expected_null).T)[0]
        np.testing.assert_allclose(z @ z.T, basis @ basis.T, atol=1e-12)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("mask", list(MASKS))
@pytest.mark.parametrize("n", [3, 6, 10])
@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_equals_numpy_pinv(kind, mask, n, method, rng):
    m = MASKS[mask](n)
    try:
        g = wfr.Geometry(kind, n, mask=m, pitch=1.3)
    except ValueError:
        pytest.skip("mask leaves no slope at this size")
    A, D = g.operators()
    reference = np.linalg.pinv(A.toarray()) @ D.toarray()
    lsq = wfr.LeastSquares(g, method=method)
    assert lsq.method == method
    np.testing.assert_allclose(lsq.matrix(), reference, atol=1e-10 * np.abs(reference).max())
    s = rng.normal(size=g.n_slopes)  # inconsistent slopes: a genuine least-squares problem
    sx, sy = g.split_slopes(s)
    est = lsq.reconstruct(sx, sy)
    np.testing.assert_allclose(est[g.mask], reference @ s, atol=1e-10 * np.abs(reference @ s).max())
    stack = lsq.reconstruct(np.stack([sx, 2 * sx]), np.stack([sy, 2 * sy]))
    np.testing.assert_allclose(stack[1][g.mask], 2 * (reference @ s), atol=1e-9 * np.abs(reference @ s).max())


TWO_PIECES = np.ones((9, 9), bool)
TWO_PIECES[:, 4] = False  # two 9 x 4 pieces: a piston (and for Fried a waffle) each


@pytest.mark.parametrize("method", ["dense", "sparse"])
@pytest.mark.parametrize("mask", ["circle", "two pieces"])
@pytest.mark.parametrize("kind", KINDS)
def test_noise_propagation_matches_pinv(kind, mask, method):
    """trace(R Rᵀ)/n against numpy's pinv of the dense A; the sparse method streams it from
    solves (sum of row norms minus the null-space groups' mean rows), without R."""
    m = wfr.circular_mask(7) if mask == "circle" else TWO_PIECES
    g = wfr.Geometry(kind, m.shape[0], mask=m, pitch=0.5)
    A, D = g.operators()
    R = np.linalg.pinv(A.toarray()) @ D.toarray()
    expected = np.trace(R @ R.T) / g.n_phase
    assert abs(wfr.LeastSquares(g, method=method).noise_propagation() - expected) < 1e-11 * expected


@pytest.mark.parametrize("n", [4, 9, 16])
def test_hudgin_noise_propagation_analytic(n):
    """Full-square Hudgin: R Rᵀ = pinv(AᵀA), the Neumann Laplacian diagonalised by the DCT,
    eigenvalues (4 sin²(πk/2N) + 4 sin²(πl/2N)) / h²; so trace = h² Σ_{(k,l)≠0} 1/λ."""
    h = 0.8
    k = np.arange(n)
    lam = 4 * np.sin(np.pi * k / (2 * n)) ** 2
    lam2 = lam[:, None] + lam[None, :]
    expected = h**2 * np.sum(1.0 / lam2.ravel()[1:]) / n**2
    got = wfr.LeastSquares(wfr.Geometry("hudgin", n, pitch=h)).noise_propagation()
    assert abs(got - expected) < 1e-12 * expected


def test_sparse_noise_propagation_needs_no_matrix():
    """N = 72: R would take 400 MB; with an 8 MiB memory limit (the sparse build, factor
    and all, takes ~5 MiB) the sparse method still gives the analytic Hudgin value."""
    n, h = 72, 1.0
    lam = 4 * np.sin(np.pi * np.arange(n) / (2 * n)) ** 2
    expected = h**2 * np.sum(1.0 / (lam[:, None] + lam[None, :]).ravel()[1:]) / n**2
    lsq = wfr.LeastSquares(wfr.Geometry("hudgin", n, pitch=h), method="sparse", memory_limit=2**23)
    with pytest.raises(wfr.MemoryLimitError):
        lsq.matrix()
    assert abs(lsq.noise_propagation() - expected) < 1e-10 * expected


@pytest.mark.parametrize("kind", KINDS)
def test_dtypes_orders_and_views_give_the_same_result(kind, rng):
    g = wfr.Geometry(kind, 8)
    lsq = wfr.LeastSquares(g)
    (xr, xc), (yr, yc) = g.slope_shapes
    sx = rng.normal(size=(xr, xc))
    sy = rng.normal(size=(yr, yc))
    ref = lsq.reconstruct(sx, sy)
    assert ref.dtype == np.float64 and ref.flags.c_contiguous
    f32 = lsq.reconstruct(sx.astype(np.float32), sy.astype(np.float32))
    ref32 = lsq.reconstruct(sx.astype(np.float32).astype(np.float64), sy.astype(np.float32).astype(np.float64))
    np.testing.assert_array_equal(f32, ref32)
    np.testing.assert_array_equal(lsq.reconstruct(np.asfortranarray(sx), np.asfortranarray(sy)), ref)
    big_x = np.zeros((2 * xr, 3 * xc))
    big_x[::2, ::3] = sx
    reversed_y = sy[::-1, ::-1].copy()[::-1, ::-1]  # negative strides
    assert reversed_y.strides[0] < 0
    np.testing.assert_array_equal(lsq.reconstruct(big_x[::2, ::3], reversed_y), ref)
    np.testing.assert_array_equal(lsq.reconstruct(sx.tolist(), sy), ref)


@pytest.mark.parametrize("method", ["dense", "sparse"])
def test_frame_stacks_and_out(method, rng):
    g = wfr.Geometry("fried", 9, mask=wfr.circular_mask(9))
    lsq = wfr.LeastSquares(g, method=method)
    sx = rng.normal(size=(5, 8, 8))
    sy = rng.normal(size=(5, 8, 8))
    stack = lsq.reconstruct(sx, sy)
    assert stack.shape == (5, 9, 9)
    for f in range(5):
        np.testing.assert_allclose(stack[f], lsq.reconstruct(sx[f], sy[f]), rtol=0, atol=1e-13, equal_nan=True)
    out = np.empty((5, 9, 9))
    assert lsq.reconstruct(sx, sy, out=out) is out
    np.testing.assert_array_equal(out, stack)
    one = np.empty((9, 9))
    assert lsq.reconstruct(sx[0], sy[0], out=one) is one
    assert np.isnan(one[~g.mask]).all() and np.isfinite(one[g.mask]).all()
    # Slopes outside the mask are ignored, even when NaN.
    mx, my = g.slope_masks()
    sx_nan, sy_nan = sx[0].copy(), sy[0].copy()
    sx_nan[~mx] = np.nan
    sy_nan[~my] = np.inf
    np.testing.assert_array_equal(lsq.reconstruct(sx_nan, sy_nan), one)


def test_zero_frames():
    g = wfr.Geometry("hudgin", 4)
    out = wfr.LeastSquares(g).reconstruct(np.zeros((0, 4, 3)), np.zeros((0, 3, 4)))
    assert out.shape == (0, 4, 4)


def test_stacked_convention_matches_operators(rng):
    """The stacked slope vector is concatenate([sx[valid], sy[valid]]) in C order."""
    g = wfr.Geometry("hudgin", 6, mask=wfr.circular_mask(6))
    A, D = g.operators()
    p = rng.normal(size=(6, 6))
    sx, sy = g.split_slopes(A @ p[g.mask])
    # Hudgin sx[r, c] = p[r, c+1] - p[r, c] where both are valid
    mx, _ = g.slope_masks()
    np.testing.assert_allclose(sx[mx], (p[:, 1:] - p[:, :-1])[mx], atol=1e-14)
    np.testing.assert_allclose(g.stack_slopes(sx, sy), A @ p[g.mask], atol=1e-14)


def test_memory_limit_refuses_before_allocating():
    g = wfr.Geometry("hudgin", 200)
    with pytest.raises(wfr.MemoryLimitError, match=r"would need \d+ bytes.*Fourier"):
        wfr.LeastSquares(g, method="dense")
    assert issubclass(wfr.MemoryLimitError, ValueError)
    with pytest.raises(wfr.MemoryLimitError):
        wfr.LeastSquares(wfr.Geometry("hudgin", 10), method="dense", memory_limit=1000)
    wfr.LeastSquares(wfr.Geometry("hudgin", 10), memory_limit=10**8)


def test_sparse_equals_dense_at_larger_n(rng):
    g = wfr.Geometry("southwell", 40, mask=wfr.circular_mask(40, obstruction=0.2))
    dense, sparse = wfr.LeastSquares(g, method="dense"), wfr.LeastSquares(g, method="sparse")
    sx, sy = rng.normal(size=(2, 3, 40, 40))
    a, b = dense.reconstruct(sx, sy), sparse.reconstruct(sx, sy)
    np.testing.assert_allclose(b[:, g.mask], a[:, g.mask], atol=1e-8 * np.abs(a[:, g.mask]).max())


def test_auto_picks_dense_when_small_and_sparse_when_large():
    assert wfr.LeastSquares(wfr.Geometry("hudgin", 8)).method == "dense"
    assert wfr.LeastSquares(wfr.Geometry("hudgin", 128)).method == "sparse"


def test_float32_dense_path_within_float32_accuracy(rng):
    g = wfr.Geometry("southwell", 24, mask=wfr.circular_mask(24))
    ref = wfr.LeastSquares(g, method="dense")
    single = wfr.LeastSquares(g, method="dense", dtype="float32")
    assert (ref.dtype, single.dtype) == ("float64", "float32")
    sx, sy = rng.normal(size=(2, 5, 24, 24))
    a, b = ref.reconstruct(sx, sy), single.reconstruct(sx, sy)
    scale = np.abs(a[:, g.mask]).max()
    err = np.abs(a[:, g.mask] - b[:, g.mask]).max() / scale
    assert 1e-9 < err < 1e-5  # float32 rounding, not float64, and not worse
    np.testing.assert_allclose(single.matrix(), ref.matrix().astype(np.float32), rtol=0, atol=0)
    with pytest.raises(ValueError, match="dtype: expected 'float64' or 'float32'"):
        wfr.LeastSquares(g, dtype="float16")


def test_sparse_exact_at_large_n(rng):
    """The sparse method on 35 thousand phase points (a pupil wider than the grid, so its
    corners are cut): a phase in the range of A comes back to 1e-8."""
    n = 200
    g = wfr.Geometry("hudgin", n, mask=wfr.circular_mask(n, diameter=n + 20))
    assert g.n_phase > 1 << 15
    A, _ = g.operators()
    truth = rng.normal(size=g.n_phase)
    sx, sy = g.split_slopes(A @ truth)
    est = wfr.LeastSquares(g, method="sparse").reconstruct(sx, sy)
    expected = truth - truth.mean()
    assert np.linalg.norm(est[g.mask] - expected) / np.linalg.norm(expected) < 1e-8


def test_sparse_factor_over_the_memory_limit_is_refused():
    g = wfr.Geometry("hudgin", 64)
    with pytest.raises(wfr.MemoryLimitError, match=r"sparse Cholesky factorization for 4096 phase points"):
        wfr.LeastSquares(g, method="sparse", memory_limit=100_000)


@pytest.mark.parametrize("kind", ["fried", "hudgin", "southwell"])
def test_float32_sparse_factor_within_float32_accuracy(kind, rng):
    """dtype='float32' with the sparse method: the per-frame solves read a float32 copy
    of the factor (accumulating in float64). Large enough (8495 phase points) that one
    frame's solve is split over two threads; a stack of 13 runs blocks of 8, 4 and 1."""
    n = 104
    g = wfr.Geometry(kind, n, mask=wfr.circular_mask(n))
    ref = wfr.LeastSquares(g, method="sparse")
    single = wfr.LeastSquares(g, method="sparse", dtype="float32")
    assert (ref.dtype, single.dtype, single.method) == ("float64", "float32", "sparse")
    (xr, xc), (yr, yc) = g.slope_shapes
    sx, sy = rng.normal(size=(13, xr, xc)), rng.normal(size=(13, yr, yc))
    for a, b in [
        (ref.reconstruct(sx[0], sy[0]), single.reconstruct(sx[0], sy[0])),
        (ref.reconstruct(sx, sy), single.reconstruct(sx, sy)),
    ]:
        assert np.isnan(b[..., ~g.mask]).all()
        err = np.abs(a[..., g.mask] - b[..., g.mask]).max() / np.abs(a[..., g.mask]).max()
        assert 1e-9 < err < 1e-5, err  # float32 rounding of the factor, not float64, not worse
    # The float64 factor stays for what is computed once.
    assert single.noise_propagation() == ref.noise_propagation()
    bad = sx[0].copy()
    bad[n // 2, n // 2] = np.nan
    assert g.slope_masks()[0][n // 2, n // 2]
    with pytest.raises(ValueError, match="sx"):
        single.reconstruct(bad, sy[0])


def test_float32_sparse_copy_counts_against_the_memory_limit():
    g = wfr.Geometry("hudgin", 64)
    nnz = wfr.LeastSquares(g, method="sparse").factor_nnz
    limit = 10 * nnz + 750 * g.n_phase  # the float64 factor fits, not 1.5x of it
    assert wfr.LeastSquares(g, method="sparse", memory_limit=limit).dtype == "float64"
    with pytest.raises(wfr.MemoryLimitError, match=r"float32 copy of the sparse factor"):
        wfr.LeastSquares(g, method="sparse", memory_limit=limit, dtype="float32")


def exact_slopes(g, rng):
    a, _ = g.operators()
    truth = rng.normal(size=g.n_phase)
    return g.split_slopes(a @ truth), a


# The ridge tends to least squares as alpha -> 0, and equals the brute-force solve.
@pytest.mark.parametrize("method", ["dense", "sparse"])
@pytest.mark.parametrize("kind,mask", [("hudgin", None), ("fried", "annulus")])
def test_the_ridge_is_exact_and_tends_to_least_squares(method, kind, mask, rng):
    g = wfr.Geometry(kind, 10, mask=None if mask is None else wfr.circular_mask(10, obstruction=0.3))
    (sx, sy), a = exact_slopes(g, rng)
    dense_a = a.toarray()
    s = g.stack_slopes(sx, sy)
    lsq = np.linalg.pinv(dense_a) @ s
    for alpha in (1e-300, 1e-16):
        phase = wfr.LeastSquares(g, method=method, regularization=alpha).reconstruct(sx, sy)[g.mask]
        np.testing.assert_allclose(phase, lsq, atol=1e-10)
    for alpha in (1e-3, 0.1, 10.0):
        phase = wfr.LeastSquares(g, method=method, regularization=alpha).reconstruct(sx, sy)[g.mask]
        brute = np.linalg.solve(dense_a.T @ dense_a + alpha * np.eye(g.n_phase), dense_a.T @ s)
        np.testing.assert_allclose(phase, brute, atol=1e-10)
    r = wfr.LeastSquares(g, method=method, regularization=0.5)
    assert r.noise_propagation() == pytest.approx(np.sum(r.matrix() ** 2) / g.n_phase, rel=1e-10)
