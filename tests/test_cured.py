"""CuReD: against its definition in numpy, exact where it must be, its accuracy and noise
against least squares, masks with a central obstruction, stacks, dtypes, bad input."""

import numpy as np
import pytest

import wfrecon as wfr
from wfrecon.atmosphere.screens import von_karman


def numpy_cured(sx, sy, h=1.0):
    """Plain CuReD (one domain) on the full square, written from the paper's steps: point
    differences from the averaged lenslet slopes, horizontal chains placed row by row from
    the row above, vertical chains column by column, their average after aligning means,
    then piston and waffle removed (the means of the two checkerboard sublattices)."""
    m = sx.shape[0]
    n = m + 1
    pad_x = np.vstack([sx[:1], sx, sx[-1:]])  # rows k-1 and k of lenslets beside point row k
    dx = 0.5 * h * (pad_x[:-1] + pad_x[1:])  # (n, m)
    pad_y = np.hstack([sy[:, :1], sy, sy[:, -1:]])
    dy = 0.5 * h * (pad_y[:, :-1] + pad_y[:, 1:])  # (m, n)
    hor = np.zeros((n, n))
    hor[:, 1:] = np.cumsum(dx, axis=1)
    for r in range(1, n):
        hor[r] += np.mean(hor[r - 1] + dy[r - 1] - hor[r])
    ver = np.zeros((n, n))
    ver[1:, :] = np.cumsum(dy, axis=0)
    for c in range(1, n):
        ver[:, c] += np.mean(ver[:, c - 1] + dx[:, c - 1] - ver[:, c])
    phase = 0.5 * (hor + ver + np.mean(hor - ver))
    checker = (np.add.outer(np.arange(n), np.arange(n)) % 2).astype(bool)
    for part in (checker, ~checker):
        phase[part] -= phase[part].mean()
    return phase


@pytest.mark.parametrize("n,h", [(5, 1.0), (12, 0.3), (33, 2.0), (130, 0.7)])
def test_one_domain_is_the_papers_cured(n, h):
    rng = np.random.default_rng(n)
    sx, sy = rng.normal(size=(2, n - 1, n - 1))
    g = wfr.Geometry("fried", n, pitch=h)
    np.testing.assert_allclose(wfr.CuReD(g, domain=n - 1).reconstruct(sx, sy), numpy_cured(sx, sy, h), atol=1e-12)


@pytest.mark.parametrize("domain", [1, 2, 5, 8, 16])
def test_a_plane_is_exact_for_every_domain(domain):
    g = wfr.Geometry("fried", 17, mask=wfr.circular_mask(17, obstruction=0.3), pitch=0.5)
    sx, sy = np.full((16, 16), 0.4), np.full((16, 16), -0.25)
    mx, my = g.slope_masks()
    sx[~mx], sy[~my] = np.nan, np.inf  # never read
    want = wfr.LeastSquares(g).reconstruct(sx, sy)
    np.testing.assert_allclose(wfr.CuReD(g, domain=domain).reconstruct(sx, sy), want, atol=1e-12)


@pytest.fixture(scope="module")
def turbulence():
    g = wfr.Geometry("fried", 64, pitch=0.1)
    sensor = wfr.ShackHartmann(g)
    screens = np.stack(
        [von_karman(sensor.lattice_size, pixel_scale=0.1 / 8, r0=0.1, L0=20.0, rng=k) for k in range(12)]
    )
    sx, sy = sensor.slopes(screens)
    return g, sx, sy, sensor.truth(screens)


def residual(truth, phase):
    return np.sqrt(np.mean([wfr.residual_rms(t, p) ** 2 for t, p in zip(truth, phase, strict=True)]))


def test_noiseless_von_karman_within_1_5_times_least_squares(turbulence):
    """N = 64, pitch = r0: the issue's bound is 1.5x least squares; CuReD is below it (its
    averaged differences miss less of the lenslet averaging than Fried's point model;
    measured 0.68x at domain 8)."""
    g, sx, sy, truth = turbulence
    lsq = residual(truth, wfr.LeastSquares(g).reconstruct(sx, sy))
    for domain in (4, 8, 63):
        cured = residual(truth, wfr.CuReD(g, domain=domain).reconstruct(sx, sy))
        assert cured < 1.5 * lsq
    assert residual(truth, wfr.CuReD(g).reconstruct(sx, sy)) < lsq


def test_noise_propagation_grows_with_the_domain_and_beats_least_squares_at_8():
    """Unit white slope noise, per-point phase variance (rad² at pitch 1) over 60 draws:
    the chains' random walk grows with the domain; at the default it is below least squares'
    (measured 0.55x at N = 64)."""
    g = wfr.Geometry("fried", 48)
    noise = np.random.default_rng(2).normal(size=(2, 60, 47, 47))
    variance = {}
    for name, rec in [("lsq", wfr.LeastSquares(g)), ("fourier", wfr.Fourier(g))] + [
        (d, wfr.CuReD(g, domain=d)) for d in (2, 8, 47)
    ]:
        variance[name] = np.mean(np.var(rec.reconstruct(*noise).reshape(60, -1), axis=1))
    assert variance[2] < variance[8] < variance[47]
    assert variance[8] < variance["lsq"]


def test_an_annular_pupil_and_its_unseen_modes():
    n = 40
    mask = wfr.circular_mask(n, obstruction=0.3)
    g = wfr.Geometry("fried", n, mask=mask)
    y, x = np.mgrid[0:n, 0:n] / n
    phase = np.sin(3 * x) * np.cos(2 * y) + x * y
    A, _ = g.operators()
    sx, sy = g.split_slopes(A @ phase[mask])
    got = wfr.CuReD(g).reconstruct(sx, sy)
    want = wfr.LeastSquares(g).reconstruct(sx, sy)
    assert np.isnan(got[~mask]).all() and np.isfinite(got[mask]).all()
    assert np.corrcoef(got[mask], want[mask])[0, 1] > 0.999
    # Unseen modes are removed as least squares removes them: no piston, no waffle.
    for null_mode in g.null_space().T:
        assert abs(null_mode @ got[mask]) < 1e-9


def test_stacks_dtypes_and_out():
    g = wfr.Geometry("fried", 20)
    rng = np.random.default_rng(4)
    sx, sy = rng.normal(size=(2, 5, 19, 19))
    c = wfr.CuReD(g, domain=6)
    stack = c.reconstruct(sx, sy)
    for k in range(5):
        np.testing.assert_array_equal(stack[k], c.reconstruct(sx[k], sy[k]))
    np.testing.assert_allclose(c.reconstruct(sx.astype(np.float32), sy.astype(np.float32)), stack, atol=1e-5)
    out = np.empty((20, 20))
    assert c.reconstruct(np.asfortranarray(sx[0]), sy[0], out=out) is out
    np.testing.assert_array_equal(out, stack[0])
    assert c.domain == 6 and wfr.CuReD(g).domain == 8 and wfr.CuReD(wfr.Geometry("fried", 5)).domain == 4
    assert isinstance(c, wfr.Reconstructor)


def test_a_large_frame_over_both_threads_is_its_frame_in_a_stack():
    """From N = 182 one frame's domain rows are shared by the threads (stacks split by
    frames): the same numbers either way, into a strided out as well."""
    g = wfr.Geometry("fried", 190)
    sx, sy = np.random.default_rng(9).normal(size=(2, 3, 189, 189))
    c = wfr.CuReD(g)
    stack = c.reconstruct(sx, sy)
    np.testing.assert_array_equal(c.reconstruct(sx[0], sy[0]), stack[0])
    wide = np.zeros((190, 380))
    out = wide[:, ::2]
    assert c.reconstruct(sx[1], sy[1], out=out) is out
    np.testing.assert_array_equal(out, stack[1])
    assert not wide[:, 1::2].any()
    # float32 slopes are read as they are: the phase of their float64 values, exactly.
    x32, y32 = sx[2].astype(np.float32), sy[2].astype(np.float32)
    want = c.reconstruct(x32.astype(np.float64), y32.astype(np.float64))
    np.testing.assert_array_equal(c.reconstruct(x32, y32), want)
    np.testing.assert_array_equal(c.reconstruct(np.asfortranarray(x32), y32), want)


@pytest.mark.parametrize(
    "make,error,needle",
    [
        (lambda: wfr.CuReD(wfr.Geometry("hudgin", 8)), ValueError, "expected a 'fried' geometry"),
        (lambda: wfr.CuReD(wfr.Geometry("fried", 8), domain=0), ValueError, "from 1 to N - 1 = 7"),
        (lambda: wfr.CuReD(wfr.Geometry("fried", 8), domain=8), ValueError, "from 1 to N - 1 = 7"),
        (lambda: wfr.CuReD(wfr.Geometry("fried", 8), domain=2.5), TypeError, "domain"),
        (lambda: wfr.CuReD("fried"), TypeError, "expected a wfrecon.Geometry"),
    ],
)
def test_bad_construction(make, error, needle):
    with pytest.raises(error) as e:
        make()
    assert needle in str(e.value)


def test_bad_slopes():
    c = wfr.CuReD(wfr.Geometry("fried", 8))
    sx = np.zeros((7, 7))
    sx[3, 3] = np.nan
    with pytest.raises(ValueError, match="sx.*finite"):
        c.reconstruct(sx, np.zeros((7, 7)))
    with pytest.raises(ValueError, match="expected shape"):
        c.reconstruct(np.zeros((6, 7)), np.zeros((7, 7)))
