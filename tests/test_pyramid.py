"""The modulated pyramid: its optics against a brute-force numpy propagation, the modulation
theory, the sensor protocol, interaction matrices, the loop, and bad input."""

import math

import numpy as np
import pytest

import wfrecon as wfr
from wfrecon._core import PyramidOptics


def pupil_system(lenslets=8, q=4, kind="fried", diameter=None, h=0.5):
    """A circular telescope over ``lenslets`` lenslets and its geometry (lenslets at least half lit)."""
    n = lenslets + 1 if kind == "fried" else lenslets
    d = lenslets * h if diameter is None else diameter
    tel = wfr.Telescope(d, lattice_size=n * q + 1, pixel_scale=h / q)
    origin = q // 2 if kind == "fried" else 0
    lit = wfr.lit_lenslets(tel, lenslets, q, origin)
    mask = wfr.phase_mask("fried", lit) if kind == "fried" else lit
    return tel, wfr.Geometry(kind, n, mask=mask, pitch=h)


def brute_frames(sensor, screen, tilt=False):
    """The camera frame by numpy, one full 2-D transform pair per modulation point: the pupil
    cells' field exp(i mean of the corners), padded with the centring ramp, transformed, times the
    pyramid mask exp(-i beta (|xi_x + s_x| + |xi_y + s_y|)) (or, with ``tilt``, the field tilted
    by s and the unshifted mask), back, |.|², summed, the images cut out and binned."""
    q, L, R = sensor.oversample, sensor.lenslets, sensor.transform_size
    n = L * q
    o = q // 2 if sensor.geometry.kind == "fried" else 0
    s = screen
    phi = 0.25 * (s[o : o + n, o : o + n] + s[o : o + n, o + 1 : o + n + 1] + s[o + 1 : o + n + 1, o : o + n]
                  + s[o + 1 : o + n + 1, o + 1 : o + n + 1])  # fmt: skip
    amp = sensor.telescope.cell_pupil(o, n).astype(float)
    pad = (R - n) // 2
    d = (n + sensor.separation * q) // 2
    j = np.arange(R)
    ramp = np.exp(1j * np.pi * (R - 1) * j / R)
    xi = j - (R - 1) / 2
    beta = 2 * np.pi * d / R
    wrap = lambda t: t - R * np.floor(t / R + 0.5)  # noqa: E731
    radius = sensor.modulation * R / n
    theta = 2 * np.pi * np.arange(sensor.points) / sensor.points
    total = np.zeros((R, R))
    yy, xx = np.mgrid[:R, :R]
    for sx, sy in zip(radius * np.cos(theta), radius * np.sin(theta), strict=True):
        u = np.zeros((R, R), complex)
        u[pad : pad + n, pad : pad + n] = amp * np.exp(1j * phi)
        if tilt:
            u = u * np.exp(2j * np.pi * (sx * xx + sy * yy) / R)
            mask = np.exp(-1j * beta * (np.abs(xi)[None, :] + np.abs(xi)[:, None]))
        else:
            mask = np.exp(-1j * beta * (np.abs(wrap(xi + sx))[None, :] + np.abs(wrap(xi + sy))[:, None]))
        total += np.abs(np.fft.ifft2(np.fft.fft2(u * ramp[:, None] * ramp[None, :]) * mask)) ** 2
    flux = 1.0 if sensor.photons is None else sensor.photons
    total *= flux / (q * q) / sensor.points
    rows = np.r_[pad - d : pad - d + n, pad + d : pad + d + n]
    images = total[np.ix_(rows, rows)]
    c = q // sensor.binning
    side = 2 * n // c
    return images.reshape(side, c, side, c).sum(axis=(1, 3))


def brute_signals(sensor, frame):
    """Slopes maps of a frame by their definition (module notes), reference not removed."""
    L, b = sensor.lenslets, sensor.binning
    binned = frame.reshape(2 * L, b, 2 * L, b).sum(axis=(1, 3))
    i1, i2, i3, i4 = binned[:L, :L], binned[:L, L:], binned[L:, :L], binned[L:, L:]
    total = i1 + i2 + i3 + i4
    valid = sensor.geometry.slope_masks()[0]
    norm = total[valid].mean() if sensor.normalization == "mean" else total
    return np.stack([(i2 + i4 - i1 - i3) / norm, (i3 + i4 - i1 - i2) / norm])


@pytest.mark.parametrize("kind", ["fried", "southwell"])
@pytest.mark.parametrize("modulation", [0.0, 1.7, 3.0])
@pytest.mark.parametrize("normalization", ["mean", "local"])
def test_frames_and_slopes_equal_a_brute_force_numpy_propagation(kind, modulation, normalization, rng):
    tel, g = pupil_system(kind=kind)
    sensor = wfr.Pyramid(g, 4, modulation=modulation, normalization=normalization, telescope=tel, dtype="float64")
    screen = 0.2 * rng.standard_normal((sensor.lattice_size, sensor.lattice_size))
    frame = sensor.frame(screen)
    want = brute_frames(sensor, screen)
    assert np.max(np.abs(frame - want)) <= 1e-10 * np.max(want)
    flat = brute_signals(sensor, brute_frames(sensor, np.zeros_like(screen)))
    valid = g.slope_masks()[0]
    maps = (brute_signals(sensor, want) - flat) * sensor.slope_gain
    sx, sy = sensor.slopes(screen)
    np.testing.assert_allclose(sx[valid], maps[0][valid], rtol=0, atol=1e-10 * np.abs(maps).max())
    np.testing.assert_allclose(sy[valid], maps[1][valid], rtol=0, atol=1e-10 * np.abs(maps).max())
    assert np.all(np.isnan(sx[~valid]))


def test_shifting_the_mask_is_exactly_one_transform_per_tilted_point_for_whole_bin_shifts(rng):
    # One lambda/D is R / n bins: a radius of 3 n / R lambda/D moves 4 points by 3 whole bins.
    tel, g = pupil_system()
    n, R = 32, 80
    sensor = wfr.Pyramid(g, 4, modulation=3 * n / R, points=4, telescope=tel, dtype="float64")
    assert sensor.transform_size == R
    screen = 0.3 * rng.standard_normal((sensor.lattice_size, sensor.lattice_size))
    shifted, tilted = brute_frames(sensor, screen), brute_frames(sensor, screen, tilt=True)
    np.testing.assert_allclose(sensor.frame(screen), tilted, rtol=0, atol=1e-10 * tilted.max())
    np.testing.assert_allclose(shifted, tilted, rtol=0, atol=1e-12 * tilted.max())


def test_the_rust_optics_refuse_what_cannot_be_built():
    amp = np.ones((8, 8))
    good = dict(cells=8, size=20, offset=5, pixel=2, samples=11, origin=1, amplitude=amp,
                shifts=np.zeros((1, 2)), flux=1.0, single=False)  # fmt: skip
    PyramidOptics(**good)
    for change in ({"size": 21}, {"offset": 3}, {"offset": 7}, {"pixel": 3}, {"origin": 3},
                   {"amplitude": np.ones((7, 7))}, {"shifts": np.full((1, 2), np.nan)}, {"flux": -1.0},
                   {"shifts": np.zeros((0, 2))}):  # fmt: skip
        with pytest.raises(ValueError):
            PyramidOptics(**{**good, **change})


def test_light_is_conserved_and_a_flat_wavefront_lights_the_four_images_alike():
    tel, g = pupil_system(lenslets=10)
    sensor = wfr.Pyramid(g, 4, modulation=3.0, telescope=tel, dtype="float64", photons=None)
    frame = sensor.frame(np.zeros((sensor.lattice_size, sensor.lattice_size)))
    L = sensor.lenslets
    quads = [frame[:L, :L], frame[:L, L:], frame[L:, :L], frame[L:, L:]]
    for quad in quads[1:]:  # the pyramid's symmetry: mirror images of one another
        np.testing.assert_allclose(np.sort(quad.ravel()), np.sort(quads[0].ravel()), rtol=1e-9, atol=1e-12)
    lit_cells = tel.cell_pupil(2, L * 4).sum() / 16  # lenslets' worth of open cells, unit flux each
    assert 0.9 * lit_cells < frame.sum() <= lit_cells * (1 + 1e-12)  # some light falls between the images
    assert np.all(np.abs(sensor.signals(frame)[:, g.slope_masks()[0]]) < 1e-12)


@pytest.mark.parametrize("normalization", ["mean", "local"])
def test_a_tilt_follows_the_modulation_law(normalization):
    # Sx = (2/pi) arcsin(u), u = g D / (2 pi r): linear below the modulation radius, +-1 beyond,
    # within the diffraction's ripple (measured: 0.97-1.11 of the law at r = 3).
    tel, g = pupil_system(lenslets=16)
    r = 3.0
    sensor = wfr.Pyramid(g, 4, modulation=r, telescope=tel, normalization=normalization, dtype="float64")
    size, scale, d = sensor.lattice_size, tel.pixel_scale, sensor.lenslets * g.pitch
    assert math.isclose(sensor.slope_gain, math.pi**2 * r / d, rel_tol=1e-12)
    x = (np.arange(size) - (size - 1) / 2) * scale
    valid = g.slope_masks()[0]
    for u in (0.05, 0.3, 0.6, 0.9, 1.5):
        gradient = u * 2 * math.pi * r / d
        sx, sy = sensor.slopes(np.broadcast_to(gradient * x[None, :], (size, size)))
        law = sensor.slope_gain * (2 / math.pi) * math.asin(min(u, 1.0))
        assert 0.9 * law < np.mean(sx[valid]) < 1.15 * law, u
        assert abs(np.mean(sy[valid])) < 1e-9 * law
        # the same along y
        sx, sy = sensor.slopes(np.broadcast_to(gradient * x[:, None], (size, size)))
        assert 0.9 * law < np.mean(sy[valid]) < 1.15 * law


def test_without_modulation_the_slope_gain_is_measured_on_a_small_tilt():
    tel, g = pupil_system(lenslets=12)
    sensor = wfr.Pyramid(g, 4, modulation=0.0, telescope=tel, dtype="float64")
    assert sensor.points == 1
    size = sensor.lattice_size
    x = (np.arange(size) - (size - 1) / 2) * tel.pixel_scale
    gradient = wfr.sensing.pyramid.GAIN_TILT / (sensor.lenslets * 4 * tel.pixel_scale)
    sx, _ = sensor.slopes(np.broadcast_to(gradient * x[None, :], (size, size)))
    assert math.isclose(np.nanmean(sx), gradient, rel_tol=1e-9)


def test_float32_is_within_1e_6_of_float64_and_binning_sums_pixels(rng):
    tel, g = pupil_system()
    a = wfr.Pyramid(g, 4, telescope=tel, dtype="float64")
    b = wfr.Pyramid(g, 4, telescope=tel, dtype="float32")
    c = wfr.Pyramid(g, 4, telescope=tel, dtype="float64", binning=2)
    screen = 0.3 * rng.standard_normal((a.lattice_size, a.lattice_size))
    fa, fb, fc = a.frame(screen), b.frame(screen), c.frame(screen)
    assert np.max(np.abs(fa - fb)) < 1e-6 * fa.max()
    assert fc.shape == (4 * a.lenslets, 4 * a.lenslets)
    np.testing.assert_allclose(fc.reshape(2 * a.lenslets, 2, 2 * a.lenslets, 2).sum(axis=(1, 3)), fa, rtol=1e-12)
    np.testing.assert_allclose(np.stack(c.slopes(screen)), np.stack(a.slopes(screen)), rtol=1e-10, equal_nan=True)


def test_photon_and_read_noise_have_their_statistics():
    tel, g = pupil_system()
    sensor = wfr.Pyramid(g, 4, telescope=tel, photons=400.0, read_noise=3.0, rng=5)
    quiet = sensor.noiseless()
    screen = np.zeros((sensor.lattice_size, sensor.lattice_size))
    mean = quiet.frame(screen) * 400.0  # the noiseless sensor has unit flux per lenslet
    frames = sensor.frame(np.broadcast_to(screen, (400, *screen.shape)))
    lit = mean > 20
    np.testing.assert_allclose(frames.mean(axis=0)[lit], mean[lit], rtol=0.05)
    # variance = photons + read noise², within the scatter of 400 draws
    ratio = frames.var(axis=0)[lit] / (mean[lit] + 9.0)
    assert abs(np.mean(ratio) - 1) < 0.03
    a, b = sensor.measure(screen), sensor.measure(screen)
    assert not np.allclose(a, b)


def test_the_protocol_the_mirror_and_an_interaction_matrix_measured_one_poke_at_a_time(rng):
    tel, g = pupil_system(lenslets=6)
    sensor = wfr.Pyramid(g, 4, modulation=2.0, telescope=tel, dtype="float64")
    wfr.sensing.check_sensor(sensor)
    assert isinstance(sensor, wfr.sensing.Sensor) and not sensor.local and not sensor.linear
    assert sensor.measure(np.zeros((sensor.lattice_size,) * 2)).shape == (g.n_slopes,)
    assert sensor.truth(np.zeros((3, sensor.lattice_size, sensor.lattice_size))).shape == (3, g.n, g.n)
    dm = wfr.DeformableMirror(g, influence="gaussian", coupling=0.35)
    im = wfr.interaction_matrix(sensor, dm).toarray()
    a = sensor.calibration_amplitude
    for k in rng.choice(g.n_phase, 4, replace=False):  # one column by its definition
        c = np.zeros(g.phase_shape)
        c[g.mask] = np.eye(g.n_phase)[k] * a
        plus, minus = (g.stack_slopes(*sensor.slopes(dm.surface(v, sensor))) for v in (c, -c))
        np.testing.assert_allclose(im[:, k], (plus - minus) / (2 * a), rtol=0, atol=1e-9 * np.abs(im).max())
    # Non-local: a poke moves signals far from it (a Shack-Hartmann's would be zero there).
    assert np.count_nonzero(np.abs(im) > 1e-6 * np.abs(im).max()) > 0.5 * im.size
    with pytest.raises(ValueError, match="not linear"):
        sensor.slope_matrix()


def test_a_closed_loop_with_the_pyramid_corrects_the_turbulence():
    tel, g = pupil_system(lenslets=10, diameter=4.0)
    sensor = wfr.Pyramid(g, 4, modulation=3.0, telescope=tel)
    dm = wfr.DeformableMirror(g, influence="gaussian", coupling=0.35)
    atm = wfr.FrozenFlow(sensor, r0=0.15, L0=25.0, layers=[(1.0, 10.0, 0.0)], rate=1000.0, rng=3, steps=300)
    im = wfr.interaction_matrix(sensor, dm)
    rec = wfr.Linear.from_interaction_matrix(im, g, method="tsvd", cutoff=1e-3)
    closed = wfr.Loop(atm, sensor, rec, dm, gain=0.5, delay=2).run(300)
    phase = wfr.Loop(atm, sensor, wfr.LeastSquares(g), dm, gain=0.5, delay=2).run(300)
    floor = wfr.Loop(atm, sensor, None, dm, mode="fitting").run(300)
    turbulence = np.sqrt(np.mean(closed.turbulence[100:] ** 2))
    for result in (closed, phase):
        residual = np.sqrt(np.mean(result.residual[100:] ** 2))
        assert np.sqrt(np.mean(floor.residual[100:] ** 2)) < residual < 0.35 * turbulence


@pytest.mark.parametrize(
    "kw, error, needle",
    [
        ({"kind": "hudgin"}, ValueError, "hudgin"),
        ({"oversample": 3}, ValueError, "even"),
        ({"binning": 3}, ValueError, "divisor"),
        ({"modulation": -1.0}, ValueError, "modulation"),
        ({"modulation": 40.0}, ValueError, "below"),
        ({"photons": -1.0}, ValueError, "photons"),
        ({"read_noise": 2.0}, ValueError, "photons="),
        ({"normalization": "peak"}, ValueError, "normalization"),
        ({"dtype": "float16"}, ValueError, "dtype"),
        ({"points": 0}, ValueError, "points"),
        ({"source": "star"}, TypeError, "Source"),
    ],
)
def test_bad_pyramid_parameters_say_what_was_expected(kw, error, needle):
    kind = kw.pop("kind", "fried")
    g = wfr.Geometry(kind, 9, pitch=0.5)
    with pytest.raises(error, match=needle):
        wfr.Pyramid(g, kw.pop("oversample", 4), **kw)


def test_bad_screens_and_frames_and_a_foreign_telescope_are_refused():
    tel, g = pupil_system()
    sensor = wfr.Pyramid(g, 4, telescope=tel)
    size = sensor.lattice_size
    with pytest.raises(ValueError, match="shape"):
        sensor.slopes(np.zeros((size - 1, size - 1)))
    # A screen that is not finite measures NaN (the loop counts it and stops as diverged), no crash.
    assert np.all(np.isnan(sensor.measure(np.full((size, size), np.nan))))
    with pytest.raises(ValueError, match="one screen"):
        sensor.measure(np.zeros((2, size, size)))
    with pytest.raises(ValueError, match="frame"):
        sensor.signals(np.zeros((5, 5)))
    with pytest.raises(ValueError, match="lattice"):
        wfr.Pyramid(g, 4, telescope=wfr.Telescope(4.0, lattice_size=size + 2))
    with pytest.raises(AttributeError, match="immutable"):
        sensor.modulation = 2.0


def test_lit_lenslets_are_the_half_lit_ones():
    tel = wfr.Telescope(4.0, lattice_size=33, pixel_scale=0.125)
    lit = wfr.lit_lenslets(tel, 8, 4, 0)
    assert lit.shape == (8, 8) and lit[4, 4] and not lit[0, 0]
    assert np.array_equal(lit, lit[::-1]) and np.array_equal(lit, lit.T)
    with pytest.raises(ValueError, match="fraction"):
        wfr.lit_lenslets(tel, 8, 4, 0, fraction=0.0)


def optical_gain_system(lenslets=10, modulation=2.0, wavelength=500e-9):
    tel, g = pupil_system(lenslets=lenslets, h=0.4)
    sensor = wfr.Pyramid(g, 4, modulation=modulation, telescope=tel, source=wfr.Source(wavelength=wavelength))
    dm = wfr.DeformableMirror(g, influence="gaussian", coupling=0.35)
    return sensor, dm, wfr.interaction_matrix(sensor, dm)


def test_optical_gains_are_one_about_a_flat_wavefront_and_below_it_about_a_residual(rng):
    sensor, dm, im = optical_gain_system()
    size = sensor.lattice_size
    flat = wfr.control.OpticalGains(sensor, dm, im, np.zeros((2, size, size)), cutoff=1e-2)
    np.testing.assert_allclose(flat.raw, 1.0, rtol=1e-9)
    g = sensor.geometry
    tsvd = wfr.correction.command_matrix(im, g, cutoff=1e-2)
    np.testing.assert_allclose(flat.command_matrix(0.5, compensate=False), tsvd, rtol=0, atol=1e-9 * np.abs(tsvd).max())
    # About turbulence of ~1 rad rms the modulated pyramid responds less to most modes.
    screens = np.stack([wfr.screens.von_karman(size, pixel_scale=0.1, r0=0.3, L0=25.0, rng=k) for k in range(6)])
    og = wfr.control.OpticalGains(sensor, dm, im, screens, cutoff=1e-2, rng=1)
    assert np.median(og.gains) < 0.9
    # The compensated matrix divides each mode by its gain, bounded for stability at the loop's gain.
    from wfrecon.control.optical_gains import STABILITY_MARGIN
    from wfrecon.control.stability import max_stable_gain

    floor = 0.5 / (STABILITY_MARGIN * max_stable_gain(2, 1.0))
    m = og.command_matrix(0.5, 2)
    u, s, vt = np.linalg.svd(im.toarray(), full_matrices=False)
    keep = s >= 1e-2 * s[0]
    want = (vt[keep].T / (s[keep] * np.maximum(og.gains, floor))) @ u[:, keep].T
    np.testing.assert_allclose(m, want, rtol=0, atol=1e-9 * np.abs(want).max())
    with pytest.raises(ValueError, match="screens"):
        wfr.control.OpticalGains(sensor, dm, im, np.zeros((2, size - 1, size - 1)))
    with pytest.raises(ValueError, match="cutoff"):
        wfr.control.OpticalGains(sensor, dm, im, screens, cutoff=1.0)
    with pytest.raises(ValueError, match="loop_gain"):
        og.command_matrix(0.0)


def test_compensating_the_optical_gains_lowers_a_bad_seeing_loops_residual():
    # Sensing at 800 nm, r0 0.08 m at 500 nm, 15 m/s (benches/pyramid_optical_gains.py: 7 % lower
    # at 20 x 20 for every seed); here 10 x 10 lenslets on 4 m (5 % lower, 4-6 % over seeds).
    sensor, dm, im = optical_gain_system(modulation=3.0, wavelength=800e-9)
    atm = wfr.FrozenFlow(sensor, r0=0.08, L0=25.0, layers=[(1.0, 15.0, 0.0)], rate=1000.0, rng=4, steps=500)
    size = sensor.lattice_size
    plain_rec = wfr.control.OpticalGains(sensor, dm, im, np.zeros((size, size)), cutoff=1e-2).reconstructor(
        0.5, compensate=False
    )
    plain = wfr.Loop(atm, sensor, plain_rec, dm, gain=0.5, delay=2).run(500, screens=True)
    assert plain.screens.shape == (50, size, size)
    og = wfr.control.OpticalGains(sensor, dm, im, plain.screens[20:], cutoff=1e-2)
    compensated = wfr.Loop(atm, sensor, og.reconstructor(0.5), dm, gain=0.5, delay=2).run(500)
    a, b = (np.sqrt(np.mean(r.residual[200:] ** 2)) for r in (plain, compensated))
    assert np.median(og.gains) < 0.9
    assert b < 0.98 * a
