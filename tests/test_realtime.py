"""The real-time pipeline: the same commands as the Python chain, the integrator, a frame that
cannot be processed leaving the commands alone, bad input, the latency record, and a loop it closes."""

import warnings

import numpy as np
import pytest

import wfrecon as wfr

P = 8  # pixels per lenslet


@pytest.fixture(scope="module")
def system():
    n = 13
    g = wfr.Geometry("fried", n, mask=wfr.phase_mask("fried", wfr.circular_mask(n - 1, diameter=n - 1)), pitch=0.4)
    sensor = wfr.ShackHartmann(g, 8, optics="diffractive", lenslet_pixels=P, sampling=2.0)
    dm = wfr.DeformableMirror(g, influence="gaussian", coupling=0.35)
    screen = wfr.screens.von_karman(sensor.lattice_size, pixel_scale=0.05, r0=0.3, L0=25.0, rng=1)
    return g, sensor, dm, screen


def python_chain(g, sensor, dm, rec, frame, reference):
    """The correction by the library's separate calls: centroids, slopes, reconstruction, fit."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # dark lenslets off the pupil
        cx, cy = wfr.centroids(frame, P)
    scale = 2 * np.pi / (g.pitch * sensor.sampling)
    sx, sy = (cx - reference[..., 0]) * scale, (cy - reference[..., 1]) * scale
    mask = g.slope_masks()[0]
    sx[~mask], sy[~mask] = 0.0, 0.0
    out = rec.reconstruct(sx, sy)
    return out if getattr(rec, "output", "phase") == "commands" else dm.fit(out)


def float64_frame_and_reference(sensor, screen):
    frame = sensor.images(screen).astype(np.float64)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # dark lenslets off the pupil
        rx, ry = wfr.centroids(sensor.noiseless().images(np.zeros_like(screen)).astype(np.float64), P)
    return frame, np.nan_to_num(np.stack([rx, ry], axis=-1))


@pytest.mark.parametrize("kind", ["cured", "lsq", "fourier", "im", "linear-mirror"])
def test_the_pipeline_is_the_python_chain_and_an_integrator(system, kind):
    g, sensor, dm, screen = system
    if kind == "im":
        rec = wfr.Linear.from_interaction_matrix(wfr.interaction_matrix(sensor, dm), g)
    elif kind == "linear-mirror":  # no fit: the commands are the phase at the actuators, exactly
        rec, dm = wfr.CuReD(g), wfr.DeformableMirror(g, influence="linear")
    else:
        rec = {"cured": wfr.CuReD, "lsq": wfr.LeastSquares, "fourier": wfr.Fourier}[kind](g)
    frame, reference = float64_frame_and_reference(sensor, screen)
    rt = wfr.RealTime(sensor, rec, dm, gain=0.4, leak=0.9, reference=reference)
    delta = python_chain(g, sensor, dm, rec, frame, reference)
    first = rt.step(frame)
    # The mirror's fit keeps its factor in float32 (src/control/realtime.rs): 1e-6 of the largest
    # command; the interaction matrix's commands need no fit and are exact.
    tol = (1e-12 if kind in ("im", "linear-mirror") else 1e-6) * np.nanmax(np.abs(delta))
    np.testing.assert_allclose(first[g.mask], 0.4 * delta[g.mask], rtol=0, atol=tol)
    assert np.all(np.isnan(first[~g.mask]))
    second = rt.step(frame)
    np.testing.assert_allclose(second[g.mask], 0.9 * first[g.mask] + 0.4 * delta[g.mask], rtol=0, atol=2 * tol)
    np.testing.assert_array_equal(rt.commands(), second[g.mask])


def test_clip_bounds_every_command_and_uint16_frames_are_read(system):
    g, sensor, dm, screen = system
    frame = sensor.images(screen)
    rt = wfr.RealTime(sensor, wfr.CuReD(g), dm, gain=0.5, clip=0.05)
    assert np.nanmax(np.abs(rt.step(frame))) <= 0.05
    counts = np.round(frame / frame.max() * 60000).astype(np.uint16)
    assert np.isfinite(rt.step(counts)[g.mask]).all()


def test_a_frame_that_cannot_be_processed_leaves_the_commands_as_they_were(system):
    g, sensor, dm, screen = system
    frame = sensor.images(screen)
    rt = wfr.RealTime(sensor, wfr.LeastSquares(g), dm, gain=0.5)
    rt.step(frame)
    before = rt.commands().copy()
    bad = frame.copy()
    lit = np.argwhere(g.slope_masks()[0])[0]
    bad[lit[0] * P + 3, lit[1] * P + 3] = np.nan  # a NaN pixel under a valid lenslet
    with pytest.raises(ValueError, match="centroids"):
        rt.step(bad)
    np.testing.assert_array_equal(rt.commands(), before)
    off = frame.copy()
    dark = np.argwhere(~g.slope_masks()[0])[0]
    off[dark[0] * P, dark[1] * P] = np.nan  # off the pupil: not read
    rt.step(off)


def test_bad_input_to_the_pipeline_says_what_was_expected(system):
    g, sensor, dm, screen = system
    frame = sensor.images(screen)
    rt = wfr.RealTime(sensor, wfr.CuReD(g), dm)
    with pytest.raises(ValueError, match=r"frame: expected .*\(96, 96\)"):
        rt.step(frame[:-1])
    with pytest.raises(TypeError, match="uint16"):
        rt.step(frame.astype(np.int32))
    with pytest.raises(ValueError, match="C-contiguous"):
        rt.step(np.asfortranarray(frame))
    with pytest.raises(ValueError, match="out"):
        rt.step(frame, out=np.empty((g.n, g.n))[:, ::-1])
    other = wfr.Geometry("fried", 13, pitch=0.4)
    with pytest.raises(ValueError, match="made for"):
        wfr.RealTime(sensor, wfr.CuReD(other), dm)
    with pytest.raises(ValueError, match="stable range"):
        wfr.RealTime(sensor, wfr.CuReD(g), dm, gain=1.5, delay=2)
    with pytest.raises(TypeError, match="diffractive"):
        wfr.RealTime(wfr.ShackHartmann(g, 8), wfr.CuReD(g), dm)
    wcog = wfr.ShackHartmann(g, 8, optics="diffractive", lenslet_pixels=P, centroid="wcog", fwhm=3.0)
    with pytest.raises(ValueError, match="centroider"):
        wfr.RealTime(wcog, wfr.CuReD(g), dm)
    with pytest.raises(TypeError, match="reconstructor"):
        wfr.RealTime(sensor, wfr.control.ModalGains(wfr.CuReD(g), np.ones((13, 13)), 0.5), dm)
    with pytest.raises(ValueError, match="reference"):
        wfr.RealTime(sensor, wfr.CuReD(g), dm, reference=np.zeros((3, 3, 2)))


def test_the_latency_record_is_a_ring_and_a_warm_up_leaves_it_empty(system):
    g, sensor, dm, screen = system
    frame = sensor.images(screen)
    rt = wfr.RealTime(sensor, wfr.CuReD(g), dm, record=5)
    rt.warm_up(frame, 3)
    assert rt.latency.size == 0 and not np.any(rt.commands())
    with pytest.raises(ValueError, match="no frame"):
        rt.latency_summary()
    for _ in range(8):
        rt.step(frame)
    t = rt.latency
    assert t.size == 5 and np.all(t > 0)
    s = rt.latency_summary()
    assert s["frames"] == 5 and s["median"] <= s["p99"] <= s["max"] and s["jitter"] == s["p99"] - s["median"]


def test_the_pipeline_closes_a_loop_on_camera_frames(system):
    g, sensor, dm, _ = system
    atm = wfr.FrozenFlow(sensor, r0=0.15, L0=25.0, layers=[(1.0, 10.0, 0.0)], rate=1000.0, rng=2, steps=200)
    rt = wfr.RealTime(sensor, wfr.LeastSquares(g), dm, gain=0.5, delay=1)
    commands = np.zeros(g.phase_shape)
    pupil = sensor.telescope.pupil
    residual, turbulence = [], []
    for k in range(200):
        phi = atm.screen(k)
        rho = phi - dm.surface(commands, sensor)
        residual.append(np.std(rho[pupil]))
        turbulence.append(np.std(phi[pupil]))
        commands = np.nan_to_num(rt.step(sensor.images(rho)))  # applied at the next frame (delay 1)
    assert np.mean(residual[100:]) < 0.3 * np.mean(turbulence[100:])
