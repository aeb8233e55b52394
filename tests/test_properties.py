"""Property-based tests (hypothesis): the invariants that make a reconstructor right, over
random N, masks (several pieces, single points), pitches, dtypes, memory orders and
strides; and bad input of every kind raising ValueError or TypeError, never a crash."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

import wfrecon as wfr

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def geometries(draw, masked=True):
    """A geometry with at least one valid slope: full square, a random blob mask (often in
    several pieces, with lone points), or a circle with an obstruction."""
    kind = draw(st.sampled_from(wfr.GEOMETRIES))
    n = draw(st.integers(2, 13))
    pitch = draw(st.sampled_from([1.0, 0.37, 2.5, 1e-3, 1e4]))
    style = draw(st.sampled_from(["full", "blobs", "annulus"] if masked else ["full"]))
    mask = None
    if style == "blobs":
        seed = draw(st.integers(0, 2**32 - 1))
        density = draw(st.floats(0.3, 0.95))
        mask = np.random.default_rng(seed).random((n, n)) < density
    elif style == "annulus":
        mask = wfr.circular_mask(n, obstruction=draw(st.floats(0.0, 0.6)))
    try:
        return wfr.Geometry(kind, n, mask=mask, pitch=pitch)
    except ValueError:
        assume(False)  # a mask that leaves no slope: covered by the bad-input tests


def random_slopes(g, seed, frames=None):
    rng = np.random.default_rng(seed)
    (xr, xc), (yr, yc) = g.slope_shapes
    lead = () if frames is None else (frames,)
    return rng.normal(size=lead + (xr, xc)), rng.normal(size=lead + (yr, yc))


@SETTINGS
@given(geometries(), st.integers(0, 2**32 - 1), st.sampled_from(["dense", "sparse"]))
def test_least_squares_solves_the_normal_equations_with_no_unseen_mode(g, seed, method):
    sx, sy = random_slopes(g, seed)
    phase = wfr.LeastSquares(g, method=method).reconstruct(sx, sy)
    assert np.isnan(phase[~g.mask]).all() and np.isfinite(phase[g.mask]).all()
    A, D = g.operators()
    p, s = phase[g.mask], g.stack_slopes(sx, sy)
    rhs = A.T @ (D @ s)
    scale = max(np.linalg.norm(rhs), 1e-300)
    assert np.linalg.norm(A.T @ (A @ p - D @ s)) <= 1e-9 * scale * (1 + np.linalg.norm(A.T @ A @ p) / scale)
    z = g.null_space()
    assert np.abs(z.T @ p).max(initial=0.0) <= 1e-10 * max(np.abs(p).max(), 1e-300) * np.sqrt(g.n_phase)


@SETTINGS
@given(geometries(), st.integers(0, 2**32 - 1), st.sampled_from(["dense", "sparse"]))
def test_a_phase_in_the_range_of_a_comes_back(g, seed, method):
    assume(g.kind != "southwell")  # D is not the identity: not every A phase is D of some slopes
    rng = np.random.default_rng(seed)
    A, _ = g.operators()
    truth = rng.normal(size=g.n_phase)
    z = g.null_space()
    expected = truth - z @ (z.T @ truth)
    sx, sy = g.split_slopes(A @ truth)
    got = wfr.LeastSquares(g, method=method).reconstruct(sx, sy)[g.mask]
    np.testing.assert_allclose(got, expected, atol=1e-9 * np.abs(expected).max())


@SETTINGS
@given(geometries(masked=False), st.integers(0, 2**32 - 1))
def test_fourier_mirror_is_least_squares_for_hudgin_and_southwell(g, seed):
    assume(g.kind != "fried")
    sx, sy = random_slopes(g, seed)
    lsq = wfr.LeastSquares(g).reconstruct(sx, sy)
    mirror = wfr.Fourier(g, boundary="mirror").reconstruct(sx, sy)
    np.testing.assert_allclose(mirror, lsq, atol=1e-9 * np.abs(lsq).max())


def every_reconstructor(g):
    yield wfr.LeastSquares(g, method="dense")
    yield wfr.LeastSquares(g, method="sparse")
    yield wfr.Fourier(g, boundary="extension")
    yield wfr.Fourier(g, boundary="gerchberg", iterations=2)
    if g.kind == "fried":
        yield wfr.Fourier(g, boundary="extension", filter="modified-hudgin")
    if g.mask.all():
        yield wfr.Fourier(g, boundary="periodic")
        yield wfr.Fourier(g, boundary="mirror")


@SETTINGS
@given(geometries(), st.integers(0, 2**32 - 1), st.integers(1, 11))
def test_stacks_equal_frame_by_frame(g, seed, frames):
    sx, sy = random_slopes(g, seed, frames)
    for rec in every_reconstructor(g):
        stack = rec.reconstruct(sx, sy)
        for f in range(frames):
            np.testing.assert_allclose(
                stack[f],
                rec.reconstruct(sx[f], sy[f]),
                rtol=0,
                atol=1e-12 * np.nanmax(np.abs(stack) + 1),
                equal_nan=True,
                err_msg=repr(rec),
            )


@SETTINGS
@given(geometries(), st.integers(0, 2**32 - 1), st.sampled_from(["C", "F", "strided", "reversed", "float32", "list"]))
def test_any_dtype_layout_or_strides_give_the_same_phase(g, seed, layout):
    sx, sy = random_slopes(g, seed)
    sx, sy = sx.astype(np.float32).astype(float), sy.astype(np.float32).astype(float)  # exact in float32

    def relayout(a):
        if layout == "F":
            return np.asfortranarray(a)
        if layout == "strided":
            big = np.zeros((2 * a.shape[0], 3 * a.shape[1]))
            big[::2, ::3] = a
            return big[::2, ::3]
        if layout == "reversed":
            return a[::-1, ::-1].copy()[::-1, ::-1]
        if layout == "float32":
            return a.astype(np.float32)
        if layout == "list":
            return a.tolist()
        return a

    for rec in every_reconstructor(g):
        np.testing.assert_array_equal(
            rec.reconstruct(relayout(sx), relayout(sy)), rec.reconstruct(sx, sy), err_msg=repr(rec)
        )


anything = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**30), 10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.integers(-3, 3), max_size=4),
    st.complex_numbers(allow_nan=True),
    st.builds(object),
    st.just(np.zeros((3, 3), dtype=complex)),
    st.just(np.array(["a"])),
)


@settings(max_examples=300, deadline=None)
@given(
    kind=st.one_of(st.sampled_from(wfr.GEOMETRIES), anything),
    n=st.one_of(st.integers(-3, 40), anything),
    mask=st.one_of(st.none(), anything, st.integers(0, 2**32 - 1)),
    pitch=st.one_of(st.none(), anything),
)
def test_bad_geometry_arguments_raise_value_or_type_errors(kind, n, mask, pitch):
    if isinstance(mask, int) and not isinstance(mask, bool) and mask >= 0 and type(n) is int and 0 < n < 40:
        mask = np.random.default_rng(mask).random((n, n)) < 0.5  # a random mask of the right shape
    good_kind = isinstance(kind, str) and kind in wfr.GEOMETRIES
    good_n = type(n) is int and 2 <= n < 40
    good_pitch = pitch is None or (type(pitch) in (int, float) and math.isfinite(pitch) and pitch > 0)
    valid = good_kind and good_n and mask is None and good_pitch
    # Refused for certain: a kind, N or pitch of the wrong kind or out of range, or a mask that
    # is not an (N, N) boolean array. (A random mask may or may not leave a slope.)
    shaped_mask = isinstance(mask, np.ndarray) and mask.dtype == bool and good_n and mask.shape == (n, n)
    invalid = not (good_kind and good_n and good_pitch) or not (mask is None or shaped_mask)
    outcome(True if valid else (False if invalid else None), lambda: wfr.Geometry(kind, n, mask=mask, pitch=pitch))


def outcome(expected: bool | None, call):
    """A call that must succeed when ``expected`` is True (a fuzzer that only catches errors
    would pass if every call were refused), must raise ValueError or TypeError when it is False
    (invalid input accepted fails the test), and may do either when None (inputs whose validity
    the test does not model); any other exception fails it in every case."""
    if expected is True:
        call()
        return
    try:
        call()
    except (ValueError, TypeError):
        return
    if expected is False:
        pytest.fail("invalid arguments were accepted")


def _clearly_not_a_byte_count(v) -> bool:
    return (
        v is not None
        and not (isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= 0)
        and not (isinstance(v, float) and np.isfinite(v) and v >= 0 and v == int(v))
    )


@settings(max_examples=300, deadline=None)
@given(
    method=st.one_of(st.sampled_from(wfr.reconstructors.METHODS), anything),
    memory_limit=st.one_of(st.none(), anything),
    dtype=st.one_of(st.none(), anything),
    boundary=st.one_of(st.sampled_from(wfr.reconstructors.BOUNDARIES), anything),
    iterations=st.one_of(st.none(), anything),
    filter=st.one_of(st.none(), anything),
)
def test_bad_reconstructor_arguments_raise_value_or_type_errors(
    method, memory_limit, dtype, boundary, iterations, filter
):
    g = wfr.Geometry("fried", 5)
    # None is each option's default (the Rust layer's "not given").
    good_method = method is None or (isinstance(method, str) and method in wfr.reconstructors.METHODS)
    bad_dtype = dtype is not None and not isinstance(dtype, (str, type, np.dtype))
    lsq_valid = good_method and memory_limit is None and dtype is None
    lsq_invalid = not good_method or _clearly_not_a_byte_count(memory_limit) or bad_dtype
    outcome(
        True if lsq_valid else (False if lsq_invalid else None),
        lambda: wfr.LeastSquares(g, method=method, memory_limit=memory_limit, dtype=dtype),
    )
    good_boundary = boundary is None or (isinstance(boundary, str) and boundary in wfr.reconstructors.BOUNDARIES)
    fourier_valid = good_boundary and memory_limit is None and iterations is None and filter is None
    fourier_invalid = (
        not good_boundary
        or _clearly_not_a_byte_count(memory_limit)
        or (iterations is not None and boundary != "gerchberg")
        or (iterations is not None and not isinstance(iterations, (int, np.integer)))
        or (filter is not None and not (isinstance(filter, str) and filter in wfr.reconstructors.FILTERS))
    )
    outcome(
        True if fourier_valid else (False if fourier_invalid else None),
        lambda: wfr.Fourier(g, boundary=boundary, iterations=iterations, filter=filter, memory_limit=memory_limit),
    )


slope_like = st.one_of(
    anything,
    st.tuples(
        st.integers(0, 3),
        st.integers(0, 6),
        st.integers(0, 6),
        st.sampled_from(["f8", "f4", "i2", "c16", "b1", "U1", "O"]),
    ),
)


def materialise(spec):
    if isinstance(spec, tuple) and len(spec) == 4 and isinstance(spec[3], str):
        frames, r, c, dtype = spec
        shape = (r, c) if frames == 0 else (frames, r, c)
        a = np.random.default_rng(r * 7 + c).normal(size=shape)
        return a.astype(object) if dtype == "O" else a.astype(dtype)
    return spec


@settings(max_examples=300, deadline=None)
@given(sx=slope_like, sy=slope_like, out=st.one_of(st.none(), anything, slope_like), nan=st.booleans())
def test_bad_slopes_raise_value_or_type_errors(sx, sy, out, nan):
    g = wfr.Geometry("hudgin", 6, mask=wfr.circular_mask(6))  # sx (6, 5), sy (5, 6)
    sx, sy, out = materialise(sx), materialise(sy), materialise(out)
    if nan and isinstance(sx, np.ndarray) and sx.dtype.kind == "f" and sx.size:
        sx = sx.copy()
        sx.flat[sx.size // 2] = np.nan
    mx, my = g.slope_masks()
    valid = (
        out is None
        and all(isinstance(a, np.ndarray) and a.dtype.kind == "f" for a in (sx, sy))
        and (sx.shape, sy.shape) == g.slope_shapes
        and np.isfinite(sx[mx]).all()
        and np.isfinite(sy[my]).all()
    )

    def plainly_wrong(a, shape) -> bool:  # not a real array of the slopes' shape (or a stack of it)
        return (
            not isinstance(a, np.ndarray) or a.dtype.kind not in "fiu" or a.ndim not in (2, 3) or a.shape[-2:] != shape
        )

    (xs, ys) = g.slope_shapes
    malformed = plainly_wrong(sx, xs) or plainly_wrong(sy, ys) or sx.shape[:-2] != sy.shape[:-2]
    # A NaN at a valid slope is refused by the reconstructors; stack_slopes carries it along.
    invalid = malformed or (sx.dtype.kind == "f" and not np.isfinite(sx[..., mx]).all())
    for rec in [wfr.LeastSquares(g, method="dense"), wfr.LeastSquares(g, method="sparse"), wfr.Fourier(g)]:
        outcome(True if valid else (False if invalid else None), lambda rec=rec: rec.reconstruct(sx, sy, out=out))
    outcome(True if valid else (False if malformed else None), lambda: g.stack_slopes(sx, sy))
    try:
        g.split_slopes(sx)
    except (ValueError, TypeError):
        pass
