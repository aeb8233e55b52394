"""The face every reconstructor shares: stacks (and empty ones), dtypes and memory orders, extreme
pitches, immutable objects, and the stacked slope vector."""

import numpy as np
import pytest

import wfrecon as wfr

KINDS = wfr.GEOMETRIES


def reconstructors(g):
    yield wfr.LeastSquares(g, method="dense")
    yield wfr.LeastSquares(g, method="sparse")
    for boundary in wfr.reconstructors.BOUNDARIES:
        if g.mask.all() or boundary in ("extension", "gerchberg"):
            yield wfr.Fourier(g, boundary=boundary)


@pytest.mark.parametrize("kind", KINDS)
def test_zero_frames_give_an_empty_stack(kind):
    g = wfr.Geometry(kind, 6)
    (xr, xc), (yr, yc) = g.slope_shapes
    for rec in reconstructors(g):
        out = rec.reconstruct(np.zeros((0, xr, xc)), np.zeros((0, yr, yc)))
        assert out.shape == (0, 6, 6), rec
        assert rec.reconstruct(np.zeros((0, xr, xc)), np.zeros((0, yr, yc)), out=np.empty((0, 6, 6))).shape == (0, 6, 6)
    assert g.stack_slopes(np.zeros((0, xr, xc)), np.zeros((0, yr, yc))).shape == (0, g.n_slopes)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("pitch", [1e-300, 1e200])
def test_extreme_pitches_scale_the_phase(kind, pitch, rng):
    """A slope times the pitch is a phase difference: the same phase differences at any
    pitch give the same phase (no overflow, no failed factorization)."""
    unit = wfr.Geometry(kind, 7)
    g = wfr.Geometry(kind, 7, pitch=pitch)
    (xr, xc), (yr, yc) = g.slope_shapes
    dx, dy = rng.normal(size=(xr, xc)), rng.normal(size=(yr, yc))
    for ref, rec in zip(reconstructors(unit), reconstructors(g), strict=True):
        want = ref.reconstruct(dx, dy)
        got = rec.reconstruct(dx / pitch, dy / pitch)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg=repr(rec))


def test_objects_are_immutable():
    g = wfr.Geometry("hudgin", 8, pitch=0.5)
    for name, value in [("kind", "fried"), ("n", 9), ("pitch", 1.0)]:
        with pytest.raises(AttributeError):
            setattr(g, name, value)
    sh = wfr.ShackHartmann(g, oversample=4, noise=0.1, rng=1)
    for name, value in [("oversample", 8), ("lattice_size", 3), ("noise", 0.0), ("geometry", g)]:
        with pytest.raises(AttributeError):
            setattr(sh, name, value)
    assert (sh.oversample, sh.lattice_size, sh.noise) == (4, 33, 0.1)


@pytest.mark.parametrize(
    "dtype,single",
    [
        ("float32", True),
        (np.float32, True),
        (np.dtype("f4"), True),
        ("f4", True),
        ("float64", False),
        (float, False),
        (np.float64, False),
        (None, False),
    ],
)
def test_dtype_is_understood_as_numpy_does(dtype, single):
    lsq = wfr.LeastSquares(wfr.Geometry("hudgin", 6), method="dense", dtype=dtype)
    assert lsq.dtype == ("float32" if single else "float64")


def test_dtype_errors():
    g = wfr.Geometry("hudgin", 6)
    with pytest.raises(ValueError, match=r"dtype: expected 'float64' or 'float32'.*got 'float16'"):
        wfr.LeastSquares(g, dtype=np.float16)
    with pytest.raises(ValueError, match=r"dtype: expected 'float64' or 'float32'.*'not a dtype'"):
        wfr.LeastSquares(g, dtype="not a dtype")


def test_stack_and_split_slopes_are_inverse_and_validate(rng):
    for kind in KINDS:
        g = wfr.Geometry(kind, 7, mask=wfr.circular_mask(7))
        v = rng.normal(size=(3, g.n_slopes))
        sx, sy = g.split_slopes(v)
        mx, my = g.slope_masks()
        assert np.isnan(sx[:, ~mx]).all() and np.isnan(sy[:, ~my]).all()
        np.testing.assert_array_equal(g.stack_slopes(sx, sy), v)
        np.testing.assert_array_equal(g.stack_slopes(sx[1], sy[1]), v[1])
        A, D = g.operators()
        assert A.shape[1] == g.n_phase and D.shape[1] == g.n_slopes
    with pytest.raises(ValueError, match=r"slopes: expected shape \(\d+,\) or \(frames, \d+\)"):
        g.split_slopes(np.zeros(5))
    with pytest.raises(ValueError, match=r"sx \(southwell, N=7\): expected shape \(7, 7\)"):
        g.stack_slopes(np.zeros((6, 6)), np.zeros((7, 7)))


@pytest.mark.parametrize(
    "make",
    [
        lambda g: wfr.LeastSquares(g, method="dense"),
        lambda g: wfr.LeastSquares(g, method="sparse"),
        lambda g: wfr.LeastSquares(g, method="sparse", dtype="float32"),
        lambda g: wfr.Linear(g, wfr.LeastSquares(g, method="dense").matrix()),
        lambda g: wfr.CuReD(g, domain=4),
        lambda g: wfr.Fourier(g),
    ],
)
def test_float32_slopes_give_the_phase_of_their_float64_values(make, rng):
    """float32 slope arrays go to the reconstructor as they are (each makes its own float64
    copy, or reads them directly): the phase of the same values given as float64, exactly."""
    g = wfr.Geometry("fried", 12, mask=wfr.circular_mask(12))
    rec = make(g)
    sx, sy = rng.normal(size=(2, 3, 11, 11)).astype(np.float32)
    want = rec.reconstruct(sx.astype(np.float64), sy.astype(np.float64))
    np.testing.assert_array_equal(rec.reconstruct(sx, sy), want)
    np.testing.assert_array_equal(rec.reconstruct(sx[:, ::-1][:, ::-1], np.asfortranarray(sy)), want)
    out = np.empty((12, 12))
    assert rec.reconstruct(sx[2], sy[2], out=out) is out  # one frame (its own path in some)
    np.testing.assert_array_equal(out, rec.reconstruct(sx[2].astype(np.float64), sy[2].astype(np.float64)))
