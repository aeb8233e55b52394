"""Camera frames: centroids (exact on known spots, against brute-force numpy), diffractive
Shack-Hartmann images (against the numpy model, the tilt law, the geometric sensor),
detector noise statistics, valid lenslets and their phase masks, Zernike fits."""

import time
import warnings
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.special import erf

import wfrecon as wfr
from wfrecon.atmosphere.screens import von_karman
from wfrecon.cli import main
from wfrecon.cli.bench import load_bench

# The numpy models the bench times wfrecon against (benches/compare.py, not installed).
_bench = load_bench(Path(__file__).resolve().parents[1] / "benches" / "compare.py")
numpy_cog, numpy_spot_images = _bench.numpy_cog, _bench.numpy_spot_images


def gaussian_box(p, x, y, sigma):
    """A p x p box with a pixel-integrated Gaussian of sigma pixels centred at (x, y) in box
    coordinates (pixel k's centre at k)."""
    k = np.arange(p)

    def cdf(t, c):
        return 0.5 * (1 + erf((t - c) / (sigma * np.sqrt(2))))

    return np.outer(cdf(k + 0.5, y) - cdf(k - 0.5, y), cdf(k + 0.5, x) - cdf(k - 0.5, x))


def spot_frame(p, shifts_x, shifts_y, sigma=1.5, background=0.0):
    """A frame of lenslet boxes, box [j, i] holding a spot shifted (shifts_x, shifts_y)[j, i]
    pixels from its centre."""
    rows, cols = shifts_x.shape
    c = (p - 1) / 2
    frame = np.full((rows * p, cols * p), background)
    for j in range(rows):
        for i in range(cols):
            frame[j * p : (j + 1) * p, i * p : (i + 1) * p] += gaussian_box(
                p, c + shifts_x[j, i], c + shifts_y[j, i], sigma
            )
    return frame


@pytest.fixture(scope="module")
def spots():
    rng = np.random.default_rng(3)
    tx, ty = rng.uniform(-1.2, 1.2, (2, 5, 6))
    return 16, tx, ty, spot_frame(16, tx, ty)


# --- centroids -------------------------------------------------------------------------


@pytest.mark.parametrize("dtype", ["float64", "float32", "uint16", "int32", ">f4"])
def test_cog_recovers_known_sub_pixel_shifts_to_1e_3_px(spots, dtype):
    p, tx, ty, frame = spots
    scaled = frame * (60000 if dtype in ("uint16", "int32") else 1)
    if dtype in ("uint16", "int32"):
        scaled = np.round(scaled)
    cx, cy = wfr.centroids(scaled.astype(dtype), p)
    assert cx.shape == tx.shape
    # The box cuts the spot ~4 sigma out (and uint16 rounds each pixel): well under 1e-3 px.
    assert np.abs(cx - tx).max() < 1e-3 and np.abs(cy - ty).max() < 1e-3


def test_x_is_columns_and_y_is_rows_from_the_box_centre():
    p = 8
    frame = np.zeros((p, 2 * p))
    frame[3, p + 6] = 1.0  # box 1: row 3, column 6
    with pytest.warns(RuntimeWarning, match="1 lenslet box"):
        cx, cy = wfr.centroids(frame, p, method="cog")
    assert cx[0, 1] == 6 - 3.5 and cy[0, 1] == 3 - 3.5
    assert np.isnan(cx[0, 0])  # the dark box


@pytest.mark.parametrize(
    "method,kw,tol",
    [
        ("wcog", {"fwhm": 4.0}, 1e-5),
        ("brightest", {"window": 16}, 1e-3),
        ("correlation", None, 0.05),
    ],
)
def test_the_other_methods_on_known_shifts(spots, method, kw, tol):
    p, tx, ty, frame = spots
    if kw is None:
        kw = {"template": gaussian_box(p, (p - 1) / 2, (p - 1) / 2, 1.5)}
    cx, cy = wfr.centroids(frame, p, method=method, **kw)
    assert np.abs(cx - tx).max() < tol and np.abs(cy - ty).max() < tol


def test_stacks_of_any_shape_give_the_frames_centroids(spots):
    p, tx, ty, frame = spots
    stack = np.stack([frame, np.roll(frame, 1, axis=1), 2 * frame]).reshape(3, 1, *frame.shape).astype(np.float32)
    cx, cy = wfr.centroids(stack, p)
    assert cx.shape == (3, 1, 5, 6)
    single = [wfr.centroids(f, p) for f in stack[:, 0]]
    for k in range(3):
        np.testing.assert_array_equal(cx[k, 0], single[k][0])
        np.testing.assert_array_equal(cy[k, 0], single[k][1])


def test_tcog_removes_the_pull_of_a_uniform_background():
    p = 12
    tx, ty = np.array([[0.6]]), np.array([[-0.3]])
    frame = spot_frame(p, tx, ty, sigma=1.2, background=0.002)  # peak 0.105: background at 2 %
    cx, cy = wfr.centroids(frame, p)
    assert abs(cx[0, 0] - 0.6) > 0.1  # the background drags the CoG ~25 % towards the centre
    cx, cy = wfr.centroids(frame, p, method="tcog", threshold=0.2)
    # The threshold cuts the spot's pixels unevenly at sub-pixel shifts: measured 0.010, 0.022 px.
    assert abs(cx[0, 0] - 0.6) < 0.03 and abs(cy[0, 0] + 0.3) < 0.03


def brute_force(box, method, **kw):
    """Each method's definition (src/sensor/centroid.rs) written plainly in numpy for one box."""
    p = box.shape[0]
    k = np.arange(p, dtype=float)
    centre = (p - 1) / 2

    def cog(b, r0=0, c0=0):
        t = b.sum()
        return (b.sum(axis=0) @ (k[c0 : c0 + b.shape[1]])) / t, (b.sum(axis=1) @ (k[r0 : r0 + b.shape[0]])) / t

    if method == "tcog":
        x, y = cog(np.maximum(box - kw["threshold"] * box.max(), 0))
    elif method == "wcog":
        x, y = cog(box)
        s2 = (kw["fwhm"] / np.sqrt(8 * np.log(2))) ** 2
        for _ in range(50):
            w = np.outer(np.exp(-((k - y) ** 2) / (2 * s2)), np.exp(-((k - x) ** 2) / (2 * s2)))
            nx, ny = cog(w * box)
            done = max(abs(nx - x), abs(ny - y)) < 1e-7
            x, y = nx, ny
            if done:
                break
    elif method == "brightest":
        w = kw["window"]
        r, c = np.unravel_index(np.argmax(box), box.shape)
        r0, c0 = (min(max(v - (w - 1) // 2, 0), p - w) for v in (r, c))
        x, y = cog(box[r0 : r0 + w, c0 : c0 + w], r0, c0)
    elif method == "correlation":
        t = kw["template"]
        shifts = range(-(p - 1), p)
        corr = np.zeros((2 * p - 1, 2 * p - 1))
        for dy in shifts:
            for dx in shifts:
                shifted = np.zeros_like(t)
                shifted[max(dy, 0) : p + min(dy, 0), max(dx, 0) : p + min(dx, 0)] = t[
                    max(-dy, 0) : p - max(dy, 0), max(-dx, 0) : p - max(dx, 0)
                ]
                corr[dy + p - 1, dx + p - 1] = (box * shifted).sum()
        iy, ix = np.unravel_index(np.argmax(corr), corr.shape)

        def fit(a, b, c):
            if min(a, b, c) > 0:
                a, b, c = np.log([a, b, c])
            return 0.5 * (a - c) / (a - 2 * b + c)

        tx, ty = cog(t)
        x = tx + ix - (p - 1) + fit(corr[iy, ix - 1], corr[iy, ix], corr[iy, ix + 1])
        y = ty + iy - (p - 1) + fit(corr[iy - 1, ix], corr[iy, ix], corr[iy + 1, ix])
    return x - centre, y - centre


@pytest.mark.parametrize(
    "method,kw",
    [("tcog", {"threshold": 0.3}), ("wcog", {"fwhm": 3.5}), ("brightest", {"window": 5}), ("correlation", {})],
)
def test_each_method_equals_its_definition_in_numpy(method, kw):
    p = 10
    rng = np.random.default_rng(5)
    tx, ty = rng.uniform(-1.5, 1.5, (2, 2, 3))
    frame = spot_frame(p, tx, ty, sigma=1.4) + 0.003 * rng.random((2 * p, 3 * p))
    if method == "correlation":
        kw = {"template": gaussian_box(p, 4.5, 4.5, 1.4)}
    cx, cy = wfr.centroids(frame, p, method=method, **kw)
    for j in range(2):
        for i in range(3):
            x, y = brute_force(frame[j * p : (j + 1) * p, i * p : (i + 1) * p], method, **kw)
            # The correlation's peak is found by climbing, the brute force by a full search:
            # the same peak here (one spot per box).
            assert abs(cx[j, i] - x) < 1e-9 and abs(cy[j, i] - y) < 1e-9, (method, j, i)


@settings(max_examples=40, deadline=None)
@given(
    p=st.integers(1, 9),
    rows=st.integers(1, 4),
    cols=st.integers(1, 4),
    dtype=st.sampled_from(["float64", "float32", "uint16", "uint8"]),
    seed=st.integers(0, 2**16),
)
def test_cog_equals_the_numpy_reshape_and_sum(p, rows, cols, dtype, seed):
    rng = np.random.default_rng(seed)
    frame = (rng.random((rows * p, cols * p)) * 200 + 1).astype(dtype)
    cx, cy = wfr.centroids(frame, p)
    nx, ny = numpy_cog(frame.astype(float), p)
    np.testing.assert_allclose(cx, nx, atol=1e-5 * p)  # float32 sums for the narrow types
    np.testing.assert_allclose(cy, ny, atol=1e-5 * p)


def test_empty_lenslets_are_nan_and_reported_never_a_crash():
    frame = np.zeros((16, 24), dtype=np.uint16)
    frame[2, 3] = 10
    frame[9, 20] = 5
    for method, kw in [("cog", {}), ("tcog", {"threshold": 0.1}), ("brightest", {"window": 3}), ("wcog", {"fwhm": 2})]:
        with pytest.warns(RuntimeWarning, match="4 lenslet box"):
            cx, cy = wfr.centroids(frame, 8, method=method, **kw)
        assert np.isnan(cx).sum() == 4 and np.isfinite(cx[0, 0]) and np.isfinite(cx[1, 2])
    with pytest.warns(RuntimeWarning, match="1 lenslet box"):
        f = np.ones((8, 16))
        f[0, 0] = np.nan
        cx, _ = wfr.centroids(f, 8)
    assert np.isnan(cx[0, 0]) and cx[0, 1] == 0


@pytest.mark.parametrize(
    "frames,p,kw,error,needle",
    [
        (np.ones((10, 16)), 4, {}, ValueError, "multiples of lenslet_pixels = 4, got a frame of 10 x 16"),
        (np.ones((8, 8), complex), 4, {}, TypeError, "complex128"),
        (np.ones((8, 8), bool), 4, {}, TypeError, "dtype bool"),
        (np.array([None] * 64).reshape(8, 8), 4, {}, TypeError, "dtype object"),
        (np.ones(8), 4, {}, ValueError, "got shape (8,)"),
        (np.ones((8, 8)), 0, {}, ValueError, "lenslet_pixels: expected an integer >= 1"),
        (np.ones((8, 8)), 4, {"method": "median"}, ValueError, "method: expected one of"),
        (np.ones((8, 8)), 4, {"method": "tcog"}, ValueError, "method 'tcog' needs it"),
        (np.ones((8, 8)), 4, {"method": "tcog", "threshold": 1.0}, ValueError, "0 <= threshold < 1"),
        (np.ones((8, 8)), 4, {"method": "wcog"}, ValueError, "method 'wcog' needs it"),
        (np.ones((8, 8)), 4, {"method": "wcog", "fwhm": -1}, ValueError, "fwhm"),
        (np.ones((8, 8)), 4, {"method": "brightest", "window": 5}, ValueError, "from 1 to lenslet_pixels = 4"),
        (np.ones((8, 8)), 4, {"method": "correlation"}, ValueError, "method 'correlation' needs it"),
        (np.ones((8, 8)), 4, {"method": "correlation", "template": np.ones((3, 3))}, ValueError, "template"),
    ],
)
def test_bad_centroid_input_says_what_was_expected(frames, p, kw, error, needle):
    with pytest.raises(error) as e:
        wfr.centroids(frames, p, **kw)
    assert needle in str(e.value)


# --- diffractive images ----------------------------------------------------------------


def diffractive(kind="southwell", n=8, q=8, p=16, sampling=2.0, pitch=0.1, mask=None, optics="diffractive", **kw):
    g = wfr.Geometry(kind, n, mask=mask, pitch=pitch)
    return wfr.ShackHartmann(g, oversample=q, optics=optics, lenslet_pixels=p, sampling=sampling, **kw)


@pytest.mark.parametrize("kind,p,sampling", [("southwell", 16, 2.0), ("fried", 8, 1.0), ("southwell", 12, 1.5)])
def test_images_equal_the_straightforward_numpy_model(kind, p, sampling):
    sensor = diffractive(kind, n=6, p=p, sampling=sampling, mask=wfr.circular_mask(6))
    screen = von_karman(sensor.lattice_size, pixel_scale=0.1 / 8, r0=0.1, rng=2)
    ours = sensor.images(screen)
    assert ours.dtype == np.float32 and ours.shape == (sensor._lit.shape[0] * p,) * 2
    np.testing.assert_allclose(ours, numpy_spot_images(screen, sensor), atol=1e-6 * ours.max())
    stack = sensor.images(np.stack([screen, -screen]))
    np.testing.assert_array_equal(stack[0], ours)


@pytest.mark.parametrize("kind", ["southwell", "fried"])
def test_a_tilt_gives_its_slope_back(kind):
    """A slope g moves the spot g d sampling / (2 pi) pixels; the sensor returns g."""
    sensor = diffractive(kind, n=5, q=16, p=16, sampling=2.0, pitch=0.2)
    s = sensor.lattice_size
    x = np.arange(s) * 0.2 / 16  # metres
    gx, gy = 3.0, -2.0  # rad/m: 0.095 and -0.064 pixels
    screen = gx * x[None, :] + gy * x[:, None]
    sx, sy = sensor.slopes(screen)
    # The 16-pixel box is the whole focal plane (16 = q x sampling): the truncated sinc²
    # wings pull by 0.3 % (measured).
    np.testing.assert_allclose(sx, gx, rtol=5e-3)
    np.testing.assert_allclose(sy, gy, rtol=5e-3)
    flat_x, flat_y = sensor.slopes(np.zeros((s, s)))
    assert np.abs(flat_x).max() < 1e-5 and np.abs(flat_y).max() < 1e-5


@pytest.mark.parametrize("kind", ["southwell", "fried"])
def test_diffractive_slopes_match_the_geometric_ones_in_weak_turbulence(kind):
    """Noiseless, Nyquist sampled, 16 screen cells per lenslet, d/r0 = 0.5: slope correlation
    >= 0.98 and gain within 5 % (measured 0.999 and 0.994 over 10 screens; the table in the
    README has where they part)."""
    n, q, pitch = 12, 16, 0.1
    g = wfr.Geometry(kind, n, pitch=pitch)
    geometric = wfr.ShackHartmann(g, oversample=q)
    sensor = wfr.ShackHartmann(g, oversample=q, optics="diffractive", lenslet_pixels=16, sampling=2.0)
    screens = np.stack(
        [von_karman(sensor.lattice_size, pixel_scale=pitch / q, r0=2 * pitch, L0=20.0, rng=k) for k in range(6)]
    )
    a = np.concatenate([v.ravel() for v in geometric.slopes(screens)])
    b = np.concatenate([v.ravel() for v in sensor.slopes(screens)])
    assert np.corrcoef(a, b)[0, 1] >= 0.98
    assert abs(a @ b / (a @ a) - 1) < 0.05


def test_photon_and_read_noise_have_their_statistics():
    sensor = diffractive(n=6, p=8, sampling=2.0, photons=400.0, read_noise=3.0, background=2.0, rng=7)
    clean = diffractive(n=6, p=8, sampling=2.0)
    screen = np.zeros((sensor.lattice_size,) * 2)
    frames = sensor.images(np.stack([screen] * 200))
    expected = clean.images(screen) * 400 + 2.0
    mean, var = frames.mean(axis=0), frames.var(axis=0)
    # Poisson(expected) + N(0, 3²): mean = expected, variance = expected + 9 per pixel.
    # Over 200 frames the mean's error is sqrt((e + 9)/200); pooled over all 2304 pixels:
    z = (mean - expected) / np.sqrt((expected + 9) / 200)
    assert abs(z.mean()) < 4 / np.sqrt(z.size) and 0.85 < z.std() < 1.15
    ratio = var.sum() / (expected + 9).sum()
    assert abs(ratio - 1) < 0.03  # 2304 pixels x 199 degrees of freedom


def test_photon_noise_makes_slope_noise_that_falls_as_one_over_root_photons():
    screen = np.zeros((diffractive(n=6, p=8).lattice_size,) * 2)
    rms = {}
    for photons in (100.0, 1600.0):
        sensor = diffractive(n=6, p=8, photons=photons, rng=11)
        sx, _ = sensor.slopes(np.stack([screen] * 50))
        rms[photons] = sx.std()
    assert 3.2 < rms[100.0] / rms[1600.0] < 4.8  # sqrt(16) = 4


@pytest.mark.parametrize(
    "kw,error,needle",
    [
        ({"kind": "hudgin"}, ValueError, "expected a 'fried' or 'southwell' geometry"),
        ({"p": 17}, ValueError, "at most oversample x sampling = 16"),
        ({"sampling": 1.3}, ValueError, "whole number"),
        ({"sampling": 0}, ValueError, "sampling"),
        ({"p": 1}, ValueError, "lenslet_pixels: expected an integer >= 2"),
        ({"read_noise": 2.0}, ValueError, "give photons="),
        ({"photons": -5.0}, ValueError, "photons"),
        ({"photons": 100.0, "read_noise": "a"}, TypeError, "read_noise"),
        ({"centroid": "tcog"}, ValueError, "method 'tcog' needs it"),
        ({"centroid": "mean"}, ValueError, "centroid: expected one of"),
        ({"optics": "wave"}, ValueError, "optics: expected one of"),
    ],
)
def test_bad_sensor_parameters(kw, error, needle):
    with pytest.raises(error) as e:
        diffractive(**kw)
    assert needle in str(e.value)


def test_geometric_sensors_refuse_detector_parameters_and_images():
    g = wfr.Geometry("southwell", 4)
    with pytest.raises(ValueError, match="need optics='diffractive'"):
        wfr.ShackHartmann(g, photons=100.0)
    with pytest.raises(ValueError, match="optics='geometric'"):
        wfr.ShackHartmann(g).images(np.zeros((33, 33)))


def test_a_correlation_sensor_uses_each_flat_spot_as_template():
    sensor = diffractive(n=5, centroid="correlation", mask=wfr.circular_mask(5))  # dark corners
    s = sensor.lattice_size
    x = np.arange(s) * 0.1 / 8
    with pytest.warns(RuntimeWarning, match="4 lenslet box"):
        sx, _ = sensor.slopes(6.0 * x[None, :] + 0 * x[:, None])
    lit = wfr.circular_mask(5)
    np.testing.assert_allclose(sx[lit], 6.0, rtol=0.05)
    assert np.isnan(sx[~lit]).all()


# --- valid lenslets and masks ----------------------------------------------------------


def test_valid_lenslets_and_the_phase_masks_they_imply():
    sensor = diffractive("southwell", n=10, p=8, mask=wfr.circular_mask(10))
    frame = sensor.images(np.zeros((sensor.lattice_size,) * 2))
    lit = wfr.valid_lenslets(frame, 8)
    np.testing.assert_array_equal(lit, wfr.circular_mask(10))
    np.testing.assert_array_equal(wfr.phase_mask("southwell", lit), lit)
    fried = wfr.phase_mask("fried", lit[:9, :9])
    g = wfr.Geometry("fried", 10, mask=fried)
    used = g.slope_masks()[0]
    assert not (used & ~lit[:9, :9]).any()  # no dark lenslet's slope is used
    assert (used == lit[:9, :9]).all()  # and for a convex pupil every lit one is


def test_a_notch_in_a_fried_pupil_drops_a_corner_not_a_dark_slope():
    lit = np.ones((4, 4), bool)
    lit[1, 2] = False  # a dark lenslet with four lit neighbours' corners around it
    mask = wfr.phase_mask("fried", lit)
    used = wfr.Geometry("fried", 5, mask=mask).slope_masks()[0]
    assert not used[1, 2] and not (used & ~lit).any()
    assert used.sum() >= 12  # dropping one corner loses at most 3 lit lenslets


# --- Zernike ---------------------------------------------------------------------------


def test_no_warning_from_a_lit_pupil():
    sensor = diffractive(n=6, p=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        sensor.slopes(np.zeros((sensor.lattice_size,) * 2))


# A spot transform beyond the limit is refused at construction (and by sweep), at once.
def test_a_runaway_spot_transform_is_refused_at_once(tmp_path, capsys):
    g = wfr.Geometry("southwell", 8)
    with pytest.raises(ValueError, match="at most 32768"):
        wfr.ShackHartmann(g, optics="diffractive", lenslet_pixels=8, sampling=1e6)
    start = time.perf_counter()
    code = main(["sweep", "--optics", "diffractive", "--geometry", "southwell", "--n", "8", "--sampling", "1e6",
                 "--trials", "1", "--out", str(tmp_path / "s"), "--no-progress"])  # fmt: skip
    assert code == 2 and time.perf_counter() - start < 10
    assert not (tmp_path / "s").exists()


# A centroid outside its box is NaN, with a warning; within the box as before.
def test_centroids_outside_their_box_are_nan_and_said():
    box = np.zeros((8, 8))
    box[0, 0], box[7, 7] = 1.0, -0.999
    for method, options in [("cog", {}), ("brightest", {"window": 8})]:
        with pytest.warns(RuntimeWarning, match="outside the box"):
            cx, cy = wfr.centroids(box, 8, method=method, **options)
        assert np.isnan(cx).all() and np.isnan(cy).all()
    noise = np.random.default_rng(1).normal(0.0, 1.0, (100, 8, 8)) + 0.05  # dark-subtracted noise boxes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cx, cy = wfr.centroids(noise, 8)
    finite = np.isfinite(cx)
    assert np.all(np.abs(cx[finite]) <= 4) and np.all(np.abs(cy[finite]) <= 4)
    spot = np.zeros((8, 8))
    spot[3:5, 4:6] = 1.0
    assert wfr.centroids(spot, 8) == (pytest.approx(1.0), pytest.approx(0.0))


# Detector extremes are refused, naming the parameter.
@pytest.mark.parametrize("option", [{"photons": 1e300}, {"photons": 100.0, "background": 1e20},
                                    {"photons": 100.0, "read_noise": 1e300}])  # fmt: skip
def test_detector_extremes_are_refused(option):
    name = "background" if "background" in option else "read_noise" if "read_noise" in option else "photons"
    with pytest.raises(ValueError, match=rf"{name}: expected .* at most"):
        wfr.ShackHartmann(wfr.Geometry("southwell", 4), optics="diffractive", lenslet_pixels=8, **option)
