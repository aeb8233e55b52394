"""The loop's parts against brute force and theory: the mirror (influence, fits), the
interaction matrix (grouped pokes = one actuator at a time), command matrices (their algebra),
frozen flow (exact shifts, the structure function when moved by a fraction of a sample), and
the loop itself (timing identity from its telemetry, open loop, fitting error, bad input)."""

import math
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

import wfrecon as wfr
from wfrecon.atmosphere import FrozenFlow
from wfrecon.control.stability import stable_gain
from wfrecon.correction import command_matrix, interaction_matrix
from wfrecon.system import lattice_pupil


def one_at_a_time(sensor, dm):
    """The interaction matrix by brute force: every valid actuator alone, pushed and pulled."""
    g = dm.geometry
    columns = []
    for i, j in np.argwhere(g.mask):
        c = np.zeros((g.n, g.n))
        c[i, j] = 0.1
        plus = g.stack_slopes(*sensor.slopes(dm.surface(c, sensor)))
        minus = g.stack_slopes(*sensor.slopes(dm.surface(-c, sensor)))
        columns.append((plus - minus) / 0.2)
    return np.stack(columns, axis=1)


def test_gaussian_surface_is_the_2d_gaussian_of_each_actuator():
    """Separable products equal the sum of 2-D Gaussians exp(ln c ((x-xj)² + (y-yi)²)/h²),
    to the floor the profile is cut at."""
    g = wfr.Geometry("fried", 9, mask=wfr.circular_mask(9), pitch=0.5)
    sensor = wfr.ShackHartmann(g, oversample=4)
    dm = wfr.DeformableMirror(g, coupling=0.3)
    c = np.random.default_rng(0).normal(size=(9, 9))
    got = dm.surface(c, sensor)
    k = np.arange(sensor.lattice_size) / 4  # lattice sample positions, pitches
    want = np.zeros_like(got)
    for i, j in np.argwhere(g.mask):
        want += c[i, j] * np.exp(math.log(0.3) * ((k[None, :] - j - 0.5) ** 2 + (k[:, None] - i - 0.5) ** 2))
    assert np.abs(got - want).max() < 2 * wfr.correction.mirror.INFLUENCE_FLOOR * np.abs(c).sum()
    # The neighbour's surface per unit command is the coupling, exactly.
    one = np.zeros((9, 9))
    one[4, 4] = 1.0
    s = dm.surface(one, sensor)
    assert s[4 * 4 + 2, 4 * 4 + 2] == 1.0 and s[4 * 4 + 2, 5 * 4 + 2] == pytest.approx(0.3, abs=1e-15)
    assert dm.support == pytest.approx(math.sqrt(math.log(1e-5) / math.log(0.3)))


def test_linear_mirror_interpolates_and_fits_are_exact_where_they_should_be():
    g = wfr.Geometry("southwell", 7, mask=wfr.circular_mask(7), pitch=1.0)
    sensor = wfr.ShackHartmann(g, oversample=2)
    rng = np.random.default_rng(1)
    phase = np.where(g.mask, rng.normal(size=(7, 7)), np.nan)
    lin = wfr.DeformableMirror(g, influence="linear")
    s = lin.surface(phase, sensor)
    i = np.arange(7) * 2 + 1  # phase point samples
    np.testing.assert_allclose(s[i[:, None], i[None, :]][g.mask], phase[g.mask], atol=1e-14)
    np.testing.assert_array_equal(lin.fit(phase), np.where(g.mask, phase, np.nan))
    # Gaussian: the surface of fit(phase) equals the phase at the valid points.
    gauss = wfr.DeformableMirror(g, coupling=0.35)
    np.testing.assert_allclose(gauss.at_points(gauss.fit(phase))[g.mask], phase[g.mask], atol=1e-10)
    # fit_surface(piston=True) is the least-squares fit over the pupil (dense lstsq of the
    # influence matrix); the default leaves the piston free: its residual is that of the lstsq
    # with a piston column, and never above the other's.
    pupil = lattice_pupil(g, 2)
    screen = rng.normal(size=(15, 15)) + 5.0
    h = gauss.influence_matrix(sensor, pupil).toarray()
    want = np.linalg.lstsq(h, screen[pupil], rcond=None)[0]
    np.testing.assert_allclose(
        gauss.fit_surface(screen, sensor, pupil, piston=True)[g.mask], want, rtol=1e-6, atol=1e-6
    )  # the ridge (FIT_RIDGE) moves commands of ~5 rad by ~1e-7
    with_piston = np.hstack([h, np.ones((h.shape[0], 1))])
    best = screen[pupil] - with_piston @ np.linalg.lstsq(with_piston, screen[pupil], rcond=None)[0]
    free = screen[pupil] - h @ gauss.fit_surface(screen, sensor, pupil)[g.mask]
    np.testing.assert_allclose(np.std(free), np.std(best), rtol=1e-8)
    assert np.std(free) < np.std(screen[pupil] - h @ want)


@pytest.mark.parametrize(("kind", "influence"), [("fried", "gaussian"), ("southwell", "gaussian"), ("fried", "linear")])
def test_grouped_pokes_equal_one_actuator_at_a_time(kind, influence):
    g = wfr.Geometry(kind, 14, mask=wfr.circular_mask(14), pitch=0.3)
    sensor = wfr.ShackHartmann(g, oversample=4, noise=0.5, rng=0)  # its noise is left out
    dm = wfr.DeformableMirror(g, influence=influence)
    im = interaction_matrix(sensor, dm)
    assert sp.issparse(im) and im.shape == (g.n_slopes, g.n_phase)
    np.testing.assert_allclose(im.toarray(), one_at_a_time(wfr.ShackHartmann(g, oversample=4), dm), atol=1e-12)


def test_grouped_pokes_through_the_diffractive_sensor():
    g = wfr.Geometry("southwell", 10, pitch=0.2)
    sensor = wfr.ShackHartmann(g, oversample=4, optics="diffractive", lenslet_pixels=8, photons=100.0, rng=0)
    dm = wfr.DeformableMirror(g, coupling=0.3)
    im = interaction_matrix(sensor, dm)
    quiet = wfr.ShackHartmann(g, oversample=4, optics="diffractive", lenslet_pixels=8)
    np.testing.assert_allclose(im.toarray(), one_at_a_time(quiet, dm), atol=1e-9)
    # A spot moves with the tilt: the response is close to the geometric one (not equal).
    geometric = interaction_matrix(wfr.ShackHartmann(g, oversample=4), dm).toarray()
    assert np.linalg.norm(im.toarray() - geometric) < 0.2 * np.linalg.norm(geometric)


def test_slope_matrix_is_the_geometric_sensor():
    for kind in wfr.GEOMETRIES:
        g = wfr.Geometry(kind, 9, mask=wfr.circular_mask(9), pitch=0.3)
        s = wfr.ShackHartmann(g, oversample=6)
        screen = np.random.default_rng(2).normal(size=(s.lattice_size, s.lattice_size))
        np.testing.assert_allclose(
            s.slope_matrix() @ screen.ravel(), g.stack_slopes(*s.slopes(screen)), atol=1e-12, rtol=0
        )


def test_command_matrices_are_the_regularised_pseudo_inverses():
    g = wfr.Geometry("fried", 11, mask=wfr.circular_mask(11), pitch=0.4)
    sensor = wfr.ShackHartmann(g, oversample=4)
    im = interaction_matrix(sensor, wfr.DeformableMirror(g))
    a = im.toarray()
    u, s, vt = np.linalg.svd(a, full_matrices=False)
    rec = wfr.Linear.from_interaction_matrix(im, g, method="tsvd", cutoff=1e-2)
    assert rec.output == "commands" and "commands" in repr(rec)
    keep = s >= 1e-2 * s[0]
    assert 0 < (~keep).sum() < 5  # piston and waffle, the modes no slope sees
    np.testing.assert_allclose(rec.matrix(), vt[keep].T @ np.diag(1 / s[keep]) @ u[:, keep].T, atol=1e-10)
    m = rec.matrix()
    np.testing.assert_allclose(m @ a @ m, m, atol=1e-9)  # a generalised inverse
    alpha = 0.05
    tik = command_matrix(im, g, method="tikhonov", alpha=alpha)
    want = np.linalg.solve(a.T @ a + alpha * s[0] ** 2 * np.eye(a.shape[1]), a.T)
    np.testing.assert_allclose(tik, want, atol=1e-10)
    phase = wfr.Linear.from_interaction_matrix(im, g, method="tsvd")
    assert phase.reconstruct(*g.split_slopes(a[:, 5])).shape == (11, 11)


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda g, im: command_matrix(im[:-1], g), "measured with another sensor or mirror"),
        (lambda g, im: command_matrix(im, g, method="svd"), "method: expected one of"),
        (lambda g, im: command_matrix(im, g, cutoff=1.5), "cutoff: expected a number in"),
        (lambda g, im: command_matrix(im, g, alpha=0.1), "alpha: a Tikhonov weight"),
        (lambda g, im: command_matrix(im, g, method="tikhonov", alpha=-1.0), "alpha: expected a number > 0"),
        (lambda g, im: wfr.Linear(g, np.zeros((g.n_phase, g.n_slopes)), output="slopes"), "output: expected"),
    ],
)
def test_command_matrix_bad_input(call, match):
    g = wfr.Geometry("fried", 6, pitch=0.4)
    im = interaction_matrix(wfr.ShackHartmann(g, oversample=2), wfr.DeformableMirror(g)).toarray()
    with pytest.raises(ValueError, match=match):
        call(g, im)


def test_mirror_bad_input():
    g = wfr.Geometry("fried", 6, pitch=0.4)
    other = wfr.Geometry("fried", 6, mask=wfr.circular_mask(6), pitch=0.4)
    dm = wfr.DeformableMirror(g)
    with pytest.raises(ValueError, match="is not the mirror's"):
        interaction_matrix(wfr.ShackHartmann(other, oversample=2), dm)
    with pytest.raises(ValueError, match="coupling: expected a number in"):
        wfr.DeformableMirror(g, coupling=1.0)
    with pytest.raises(ValueError, match="the linear influence has none"):
        wfr.DeformableMirror(g, influence="linear", coupling=0.2)
    with pytest.raises(ValueError, match="influence: expected one of"):
        wfr.DeformableMirror(g, influence="piezo")
    with pytest.raises(ValueError, match=r"commands: expected shape \(6, 6\)"):
        dm.surface(np.zeros((5, 5)), wfr.ShackHartmann(g, oversample=2))
    with pytest.raises(ValueError, match="amplitude: expected a positive"):
        interaction_matrix(wfr.ShackHartmann(g, oversample=2), dm, amplitude=0.0)
    with pytest.raises(ValueError, match="phase: expected finite values inside the mask"):
        dm.fit(np.full((6, 6), np.nan))


def test_frozen_flow_moves_the_screen_by_whole_samples_exactly():
    g = wfr.Geometry("fried", 9, pitch=0.2)
    sensor = wfr.ShackHartmann(g, oversample=4)
    dx = 0.2 / 4
    for direction, shift in ((0.0, (0, 1)), (math.pi / 2, (1, 0)), (math.pi, (0, -1))):
        atm = FrozenFlow(sensor, r0=0.1, L0=10.0, layers=[(1.0, 2 * dx * 100.0, direction)], rate=100.0, rng=3, steps=5)
        a, b = atm.screen(0), atm.screen(3)  # 2 samples per step: 6 samples
        dy, dxs = 6 * shift[0], 6 * shift[1]
        s = a.shape[0]
        ys, xs = slice(max(dy, 0), s + min(dy, 0)), slice(max(dxs, 0), s + min(dxs, 0))
        ya, xa = slice(max(-dy, 0), s + min(-dy, 0)), slice(max(-dxs, 0), s + min(-dxs, 0))
        np.testing.assert_allclose(b[ys, xs], a[ya, xa], atol=1e-12)


def test_frozen_flow_keeps_the_structure_function_between_samples():
    """Many independent layers, one step of half a sample along both axes (the bilinear
    worst case): the screen on whole samples has von Kármán's structure function (within 3 %
    from 2 samples), and the one half-way is the bilinear average of it, whose structure
    function is derived here, D'(r) = -1/2 sum_ij w_i w_j D(|p_i - p_j|) over the four corners
    around each end (w = +-1/4): within 4 % at every lag. (D' is 7 % below D at 4 samples, 3 %
    at 8: the interpolation's cost, in the module notes.)"""
    g = wfr.Geometry("southwell", 8, pitch=0.2)
    sensor = wfr.ShackHartmann(g, oversample=4)
    dx, r0, L0 = 0.05, 0.1, 20.0
    half, whole = [], []
    for seed in range(300):
        layer = [(1.0, 0.5 * dx * math.sqrt(2) * 100, math.pi / 4)]
        atm = FrozenFlow(sensor, r0=r0, L0=L0, layers=layer, rate=100, rng=seed, steps=2)
        half.append(atm.screen(0))  # the run's start sits half a sample off the screen's grid
        whole.append(atm.screen(1))
    lags, d_half = wfr.screens.structure_function(np.stack(half), max_lag=16)
    _, d_whole = wfr.screens.structure_function(np.stack(whole), max_lag=16)
    theory = wfr.screens.von_karman_structure_function(lags * dx, r0, L0)
    corners = np.array([(0, 0), (0, 1), (1, 0), (1, 1)], float)
    weights = np.r_[np.full(4, 0.25), np.full(4, -0.25)]

    def bilinear(lag):
        points = np.concatenate([corners + [0, lag], corners])
        distance = np.linalg.norm(points[:, None] - points[None], axis=-1) * dx
        return -0.5 * np.sum(
            weights[:, None] * weights[None] * wfr.screens.von_karman_structure_function(distance, r0, L0)
        )

    averaged = np.array([bilinear(lag) for lag in lags])
    assert np.abs(d_whole[1:] / theory[1:] - 1).max() < 0.03, d_whole / theory
    assert np.abs(d_half / averaged - 1).max() < 0.04, d_half / averaged
    assert 0.92 < averaged[3] / theory[3] < 0.935 and 0.965 < averaged[7] / theory[7] < 0.975


def test_frozen_flow_bad_input():
    g = wfr.Geometry("fried", 9, pitch=0.2)
    sensor = wfr.ShackHartmann(g, oversample=4)
    atm = FrozenFlow(sensor, r0=0.1, layers=[(1.0, 5.0, 0.0)], steps=10)
    with pytest.raises(ValueError, match="covers 10 frames"):
        atm.screen(10)
    with pytest.raises(ValueError, match="must sum to 1"):
        FrozenFlow(sensor, r0=0.1, layers=[(0.5, 5.0, 0.0), (0.4, 5.0, 0.0)])
    with pytest.raises(ValueError, match="needs a screen of"):
        FrozenFlow(sensor, r0=0.1, layers=[(1.0, 1000.0, 0.0)], steps=100000)
    with pytest.raises(ValueError, match=r"layers\[0\]"):
        FrozenFlow(sensor, r0=0.1, layers=[(1.0, -5.0, 0.0)])


def small_loop(gain=0.5, delay=2, noise=0.0, steps=200, **kw):
    g = wfr.Geometry("fried", 13, mask=wfr.circular_mask(13), pitch=0.5)
    sensor = wfr.ShackHartmann(g, oversample=4, noise=noise, rng=5)
    dm = wfr.DeformableMirror(g)
    rec = wfr.Linear.from_interaction_matrix(interaction_matrix(sensor, dm), g)
    atm = FrozenFlow(
        sensor, r0=0.2, L0=25.0, layers=[(0.7, 10.0, 0.0), (0.3, 5.0, 1.0)], rate=500.0, rng=6, steps=steps
    )
    return g, sensor, dm, rec, atm, wfr.Loop(atm, sensor, rec, dm, gain=gain, delay=delay, **kw)


@pytest.mark.parametrize("delay", [0, 1, 2, 3])
def test_the_integrator_applies_each_correction_delay_frames_later(delay):
    """From the telemetry: c[k+1] = leak c[k] + gain M s[k+1-delay], the module's timing, to
    rounding; delay 0 differs from 1 only in the residual (after the update), checked too."""
    g, sensor, dm, rec, atm, loop = small_loop(delay=delay, steps=30, leak=0.99)
    r = loop.run(30, telemetry=True)
    m, s, c = rec.matrix(), r.slopes, r.commands
    for k in range(5, 29):
        # The telemetry's commands are those the sensor saw; with delay 0 the science sees
        # them updated within the frame, so they log like delay 1.
        applied = c[k + 1] - 0.99 * c[k]
        np.testing.assert_allclose(applied, 0.5 * m @ s[k + 1 - max(delay, 1)], atol=1e-9)
    if delay <= 1:
        # The residual: turbulence minus the surface of c[k] (delay 1) or of c[k + 1] (delay 0).
        k = 20
        commands = np.zeros((g.n, g.n))
        commands[g.mask] = c[k + 1 - delay]
        rho = atm.screen(k) - dm.surface(commands, sensor)
        assert r.residual[k] == pytest.approx(rho[loop.pupil].std(), rel=1e-9)


def test_open_loop_is_the_turbulence_and_closing_it_corrects():
    *_, atm, loop = small_loop()
    sensor, dm = loop.sensor, loop.dm
    open_ = wfr.Loop(atm, sensor, None, dm, mode="open").run(200)
    np.testing.assert_array_equal(open_.residual, open_.turbulence)  # the mirror off: the same rms
    closed = loop.run(200)
    np.testing.assert_allclose(closed.turbulence, open_.turbulence, rtol=1e-12)  # the kernel's sums
    assert closed.mean_residual_nm(50) < 0.3 * open_.mean_residual_nm(50)
    fitting = wfr.Loop(atm, sensor, None, dm, mode="fitting").run(200)
    assert fitting.mean_residual_nm(50) < closed.mean_residual_nm(50)  # the floor under the loop
    # Strehl: Maréchal per step from the residual; long exposure from the mean PSF.
    np.testing.assert_allclose(closed.strehl(1.65e-6), np.exp(-((closed.residual * 500e-9 / 1.65e-6) ** 2)))
    le = closed.long_exposure_strehl(1.65e-6, skip=50)
    assert 0 < le <= 1 and abs(le - closed.strehl(1.65e-6)[50:].mean()) < 0.1


def test_the_phase_path_reconstructs_then_fits():
    g, sensor, dm, rec, atm, loop = small_loop()
    tsvd = loop.run(200).mean_residual_nm(50)
    lsq = wfr.Loop(atm, sensor, wfr.LeastSquares(g), dm, gain=0.5, delay=2).run(200).mean_residual_nm(50)
    assert abs(lsq / tsvd - 1) < 0.1


def test_a_flat_wavefront_has_strehl_one():
    g = wfr.Geometry("fried", 9, pitch=0.5)
    sensor = wfr.ShackHartmann(g, oversample=4)
    atm = FrozenFlow(sensor, r0=1e6, layers=[(1.0, 1.0, 0.0)], steps=20)
    r = wfr.Loop(atm, sensor, None, wfr.DeformableMirror(g), mode="open").run(20)
    assert r.long_exposure_strehl(1e-6) == pytest.approx(1.0, abs=1e-6)
    psf = r.psf(1e-6)
    assert psf.shape == (2 * 33, 2 * 33) and psf.argmax() == np.ravel_multi_index((33, 33), psf.shape)


def fitting_coefficient(coupling: float, screens: int) -> float:
    """kappa in sigma² = kappa (d / r0)^(5/3) for the mirror's least-squares fit alone
    (Kolmogorov, 24 x 24 actuators at d = 0.25 m, r0 = 0.1 m, scored two pitches inside the
    actuators), over ``screens`` screens (``benches/loop_physics.py`` prints it per coupling)."""
    n, q, d, r0 = 25, 6, 0.25, 0.1
    g = wfr.Geometry("fried", n, pitch=d)
    sensor = wfr.ShackHartmann(g, oversample=q)
    size = sensor.lattice_size
    yy, xx = np.mgrid[:size, :size] - (size - 1) / 2
    pupil = yy**2 + xx**2 <= ((n - 5) * q / 2) ** 2
    dm = wfr.DeformableMirror(g, coupling=coupling)
    variances = []
    for seed in range(screens):
        atm = FrozenFlow(sensor, r0=r0, L0=np.inf, layers=[(1.0, 0.0, 0.0)], rng=seed, steps=1)
        variances.append(wfr.Loop(atm, sensor, None, dm, mode="fitting", pupil=pupil).run(1).residual[0] ** 2)
    return float(np.mean(variances) / (d / r0) ** (5 / 3))


def test_fitting_error_coefficient():
    """kappa for 15 % coupling within the published 0.23-0.35 for Gaussian influence functions
    (Hudgin 1977: 0.28)."""
    kappa = fitting_coefficient(0.15, 12)
    assert 0.23 <= kappa <= 0.35, kappa


def test_stable_gain_is_the_integrators_range():
    assert stable_gain(1.99, 1.0, 1) and not stable_gain(2.01, 1.0, 1)
    assert stable_gain(0.99, 1.0, 2) and not stable_gain(1.01, 1.0, 2)
    limit = 2 * math.sin(math.pi / (2 * (2 * 3 - 1)))  # delay 3: 0.618
    assert stable_gain(limit - 1e-3, 1.0, 3) and not stable_gain(limit + 1e-3, 1.0, 3)


def test_loop_bad_input_and_interruption(monkeypatch):
    g, sensor, dm, rec, atm, loop = small_loop(steps=50)
    with pytest.warns(RuntimeWarning, match="outside the integrator's stable range"):
        wfr.Loop(atm, sensor, rec, dm, gain=1.2, delay=2)
    with pytest.raises(ValueError, match="delay: expected an integer >= 0"):
        wfr.Loop(atm, sensor, rec, dm, delay=-1)
    with pytest.raises(ValueError, match="gain: expected"):
        wfr.Loop(atm, sensor, rec, dm, gain=-0.1)
    other = wfr.Geometry("fried", 13, pitch=0.5)
    with pytest.raises(ValueError, match="made for"):
        wfr.Loop(atm, sensor, wfr.LeastSquares(other), dm)
    with pytest.raises(ValueError, match="the atmosphere covers 50"):
        loop.run(51)
    calls = {"n": 0}
    screen = atm.screen

    def interrupted(step, out=None, source=None):
        calls["n"] += 1
        if calls["n"] > 7:
            raise KeyboardInterrupt
        return screen(step, out, source)

    monkeypatch.setattr(atm, "screen", interrupted)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = loop.run(50)
    assert r.interrupted and r.steps == 7 and any("interrupted after 7" in str(w.message) for w in caught)


def test_modal_transfer_functions_and_the_identity_weights():
    from wfrecon.control.modal import ModalGains, optical_gain, transfer_functions

    f = np.linspace(1, 499, 50)
    for delay in (1, 2, 3):
        rej, noise = transfer_functions(f, 0.4, delay, 0.99, 1000.0)
        np.testing.assert_allclose(rej + noise, 1.0, atol=1e-14)  # e = H_rej phi - H_n n, m = e + n
    g, sensor, dm, rec, atm, loop = small_loop()
    fourier = wfr.Fourier(g, boundary="extension")
    same = ModalGains(fourier, np.full((g.n, g.n), 0.5), loop_gain=0.5)
    sx, sy = sensor.slopes(atm.screen(3))
    np.testing.assert_allclose(same.reconstruct(sx, sy), fourier.reconstruct(sx, sy), atol=1e-12)
    assert optical_gain(wfr.ShackHartmann(g, oversample=4), frames=2) == pytest.approx(1.0, abs=1e-12)
    with pytest.raises(ValueError, match="gains: expected finite values >= 0"):
        ModalGains(fourier, np.full((3, 3), 0.5), loop_gain=0.5)


def test_modal_gains_follow_the_noise():
    """Telemetry of a noise-free loop gives high gains; the same loop with noise far above
    the turbulence's slopes gives low ones (the optimum moves towards 0 as noise dominates)."""
    from wfrecon.control.modal import optimize_modal_gains

    means = []
    for noise in (0.0, 20.0):
        g, sensor, dm, _, atm, _ = small_loop(noise=noise, steps=1100)
        fourier = wfr.Fourier(g, boundary="extension")
        r = wfr.Loop(atm, sensor, fourier, dm, gain=0.3, delay=2).run(1100, telemetry=True)
        gains = optimize_modal_gains(r.slopes, fourier, gain=0.3, delay=2, rate=500.0)
        assert gains.shape == (g.n, g.n) and np.all((gains >= 0) & (gains < 1))
        np.testing.assert_allclose(gains, np.roll(np.flip(gains), 1, axis=(0, 1)))  # k and -k: one gain
        means.append(gains.mean())
    assert means[1] < 0.5 * means[0], means


def test_interaction_matrix_files_round_trip(tmp_path):
    from wfrecon.io.files import FileProblem, read_interaction_matrix, write_interaction_matrix

    g = wfr.Geometry("fried", 9, mask=wfr.circular_mask(9), pitch=0.5)
    im = interaction_matrix(wfr.ShackHartmann(g, oversample=2), wfr.DeformableMirror(g))
    path = tmp_path / "im.fits"
    write_interaction_matrix(path, im, g)
    back, geometry = read_interaction_matrix(path)
    np.testing.assert_array_equal(back.toarray(), im.toarray())
    assert (geometry.kind, geometry.n, geometry.pitch) == ("fried", 9, 0.5)
    np.testing.assert_array_equal(geometry.mask, g.mask)
    with pytest.raises(ValueError, match="expected shape"):
        write_interaction_matrix(path, im[:, :-1], g)
    from astropy.io import fits

    fits.PrimaryHDU(np.zeros((3, 3))).writeto(tmp_path / "other.fits")
    with pytest.raises(FileProblem, match="not an interaction matrix file"):
        read_interaction_matrix(tmp_path / "other.fits")


def test_the_rust_residual_kernel_is_the_numpy_surface():
    """The loop's one-pass residual (banded profile, control/surface.rs) against the dense
    separable product and numpy's rms; the lattice interpolant likewise."""
    g = wfr.Geometry("fried", 17, mask=wfr.circular_mask(17), pitch=0.5)
    sensor = wfr.ShackHartmann(g, oversample=8)  # 137² samples: both threads share the rows
    dm = wfr.DeformableMirror(g, coupling=0.3)
    rng = np.random.default_rng(4)
    commands = np.where(g.mask, rng.normal(size=(17, 17)), 0.0)
    screen = rng.normal(size=(sensor.lattice_size,) * 2)
    pupil = lattice_pupil(g, 8)
    out = np.empty_like(screen)
    rms, screen_rms = dm.residual_into(commands, 8, screen, pupil.astype(float), out)
    want = screen - dm.surface(commands, sensor)
    np.testing.assert_allclose(out, want, atol=1e-12)
    assert rms == pytest.approx(want[pupil].std(), rel=1e-12) and screen_rms == pytest.approx(
        screen[pupil].std(), rel=1e-12
    )
    lin = dm._interpolant(8)
    np.testing.assert_allclose(dm._interpolate(commands, 8), lin @ commands @ lin.T, atol=1e-12)


# --- hardening: the control law, divergence, the stable range, the mirror's inputs ------------


def test_stable_gain_is_the_schur_cohn_test_and_fast_at_any_delay():
    """Schur-Cohn against numpy's roots on random polynomials, the integrator's exact limit
    2 sin(pi / (2 (2D - 1))) at D = 3000 (np.roots took minutes there), gain 0 counted stable
    (nothing moves), and the optical gain scales the integrator's limit."""
    from wfrecon.control.stability import schur_stable

    rng = np.random.default_rng(0)
    for _ in range(500):
        d = int(rng.integers(1, 9))
        p = np.concatenate([[1.0], rng.normal(size=d) * rng.choice([0.3, 1.0, 3.0])])
        assert schur_stable(p) == bool(np.all(np.abs(np.roots(p)) < 1))
    limit = 2 * math.sin(math.pi / (2 * (2 * 3000 - 1)))
    assert stable_gain(0.999 * limit, 1.0, 3000) and not stable_gain(1.001 * limit, 1.0, 3000)
    assert stable_gain(0.0, 1.0, 2) and stable_gain(0.4, 1.0, 2, optical_gain=2.4)
    assert not stable_gain(0.5, 1.0, 2, optical_gain=2.1)
    assert stable_gain(1.9, 1.0, 2, control="polc") and not stable_gain(2.1, 1.0, 2, control="polc")
    for bad in (dict(delay=-1), dict(leak=2.0), dict(leak=0.0), dict(gain=math.nan)):
        args = {"gain": 0.5, "leak": 1.0, "delay": 2, **bad}
        with pytest.raises(ValueError):
            stable_gain(args["gain"], args["leak"], args["delay"])


def test_the_stable_range_knows_the_loops_optical_gain():
    """Least squares then the mirror's fit has modes of optical gain 1.39 on this loop (the fit
    overshoots): at gain 0.8 with delay 2 it diverges, and the loop warns; the TSVD's modes are at
    1 and it does not; gain 0 (an open loop, nothing moves) is not a warning."""
    g, sensor, dm, rec, atm, loop = small_loop(steps=50)
    assert loop.optical_gain() == pytest.approx(1.0, abs=0.02)
    with pytest.warns(RuntimeWarning, match=r"optical gain 1\.[3-4]"):
        wfr.Loop(atm, sensor, wfr.LeastSquares(g), dm, gain=0.8, delay=2)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        wfr.Loop(atm, sensor, rec, dm, gain=0.8, delay=2)
        wfr.Loop(atm, sensor, rec, dm, gain=0.0, delay=2)


def test_a_diverging_loop_stops_and_says_when():
    """Gain 1.5 with delay 2 runs away: the run ends at the first step whose residual is over
    DIVERGENCE_FACTOR times the turbulence's (no crash thousands of steps later), warns, and
    returns the steps done; a NaN in the turbulence stops it the same way (it scored 0 before)."""
    g, sensor, dm, rec, atm, _ = small_loop(steps=400)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        r = wfr.Loop(atm, sensor, rec, dm, gain=1.5, delay=2).run(400)
    assert r.diverged is not None and r.steps == r.diverged + 1 < 400
    assert r.residual[-1] > wfr.loop.DIVERGENCE_FACTOR * r.turbulence[-1]
    assert np.all(r.residual[:-1] <= wfr.loop.DIVERGENCE_FACTOR * r.turbulence[:-1])
    assert any(f"diverged at step {r.diverged}" in str(w.message) for w in caught)
    screen = atm.screen

    def poisoned(step, out=None, source=None):
        s = screen(step, out, source)
        if step == 30:
            s[10, 10] = np.nan
        return s

    atm.screen = poisoned
    with pytest.warns(RuntimeWarning, match="diverged at step 30"):
        r = wfr.Loop(atm, sensor, rec, dm, gain=0.5, delay=2).run(100)
    assert r.diverged == 30 and np.isnan(r.residual[-1])


def test_summaries_refuse_a_skip_they_cannot_honour():
    *_, loop = small_loop(steps=40)
    r = loop.run(40)
    assert r.mean_residual_nm(39) == pytest.approx(r.residual_nm[39])
    for skip, kind in ((-1, ValueError), (40, ValueError), (1.5, TypeError), (True, TypeError)):
        with pytest.raises(kind, match="skip"):
            r.mean_residual_nm(skip)
        with pytest.raises(kind, match="skip"):
            r.long_exposure_strehl(1.65e-6, skip)
    huge = wfr.LoopResult(np.array([1e300, 2e300]), 500e-9, np.ones(2), r.kept, r.kept_steps, r.pupil_box, 2)
    assert math.isfinite(huge.mean_residual_nm()) and huge.mean_residual_nm() > 1e300


def test_commands_reconstructors_keep_their_output_when_wrapped():
    """Adaptive and ModalGains around a command matrix: the loop takes their output as commands
    (it read them as a phase and fitted the mirror to it: 1.4e42 nm), so the residual is the
    command matrix's own."""
    from wfrecon.control.modal import ModalGains

    g, sensor, dm, rec, atm, loop = small_loop(steps=150)
    plain = loop.run(150).mean_residual_nm(50)
    ones = ModalGains(rec, np.full((g.n, g.n), 0.5), loop_gain=0.5)
    adaptive = wfr.Adaptive(lambda r0, noise: rec, g, r0=0.2, noise=1.0, every=10_000)
    for wrapped in (ones, adaptive):
        assert wrapped.output == "commands"
        got = wfr.Loop(atm, sensor, wrapped, dm, gain=0.5, delay=2).run(150).mean_residual_nm(50)
        assert got == pytest.approx(plain, rel=1e-6)


def test_pseudo_open_loop_control_reconstructs_the_turbulence():
    """polc: the reconstructor sees s + IM c, which for the geometric sensor is the slopes of the
    turbulence itself (IM c is the slopes of the mirror's surface, exactly); the commands relax
    to the estimate, c[k+1] = (1 - g) c[k] + g M (s + IM c)[k+1-d] (from the telemetry). It
    corrects as well as the integrator here (within 10 %), and refuses a leak."""
    g, sensor, dm, rec, atm, loop = small_loop(steps=200)
    polc = wfr.Loop(atm, sensor, rec, dm, gain=0.5, delay=2, control="polc")
    r = polc.run(60, telemetry=True)
    m, im = rec.matrix(), polc.interaction
    for k in range(5, 58):
        estimate = m @ (r.slopes[k - 1] + im @ r.commands[k - 1])
        np.testing.assert_allclose(r.commands[k + 1], 0.5 * r.commands[k] + 0.5 * estimate, atol=1e-9)
    k = 20
    commands = np.zeros((g.n, g.n))
    commands[g.mask] = r.commands[k]
    open_slopes = g.stack_slopes(*sensor.slopes(atm.screen(k)))
    np.testing.assert_allclose(r.slopes[k] + im @ r.commands[k], open_slopes, atol=1e-9 * np.abs(open_slopes).max())
    ratio = polc.run(200).mean_residual_nm(50) / loop.run(200).mean_residual_nm(50)
    assert 0.9 < ratio < 1.1, ratio
    with pytest.raises(ValueError, match="no leak"):
        wfr.Loop(atm, sensor, rec, dm, leak=0.99, control="polc")


def test_modes_that_use_no_reconstructor_refuse_one():
    g, sensor, dm, rec, atm, _ = small_loop()
    for mode in ("open", "fitting"):
        with pytest.raises(ValueError, match=f"mode='{mode}' uses none"):
            wfr.Loop(atm, sensor, rec, dm, mode=mode)
    with pytest.raises(ValueError, match="control: expected one of"):
        wfr.Loop(atm, sensor, rec, dm, control="pid")


def test_the_fitting_floor_leaves_the_piston_free():
    """The fitting mode's residual is the piston-removed one; fitting the screen's piston too
    spends the actuators on it (28 % more fitting error for Hudgin and Southwell, whose
    actuators cannot make a piston at the pupil's edge); the loop never goes below its floor."""
    for kind in ("hudgin", "southwell"):
        g = wfr.Geometry(kind, 13, pitch=0.5)
        sensor = wfr.ShackHartmann(g, oversample=4)
        dm = wfr.DeformableMirror(g)
        atm = FrozenFlow(sensor, r0=0.2, L0=25.0, layers=[(1.0, 5.0, 0.0)], rate=500.0, rng=2, steps=120)
        pupil = lattice_pupil(g, 4)
        free = wfr.Loop(atm, sensor, None, dm, mode="fitting", pupil=pupil).run(120)
        with_piston = [
            np.std(
                (atm.screen(k) - dm.surface(dm.fit_surface(atm.screen(k), sensor, pupil, piston=True), sensor))[pupil]
            )
            for k in range(0, 120, 20)
        ]
        assert np.all(free.residual[::20] < np.array(with_piston)), kind
        closed = wfr.Loop(atm, sensor, wfr.LeastSquares(g), dm, gain=0.5, delay=2, pupil=pupil).run(120)
        assert closed.mean_residual_nm(40) > free.mean_residual_nm(40), kind


def test_mirror_inputs_are_checked():
    g = wfr.Geometry("fried", 9, mask=wfr.circular_mask(9), pitch=0.5)
    sensor = wfr.ShackHartmann(g, oversample=4)
    dm = wfr.DeformableMirror(g)
    c = np.where(g.mask, 0.1, np.nan)
    dm.surface(c, sensor)  # NaN outside the mask: ignored
    c[4, 4] = np.nan
    with pytest.raises(ValueError, match="commands: expected finite values at the"):
        dm.surface(c, sensor)
    screen = np.zeros((sensor.lattice_size,) * 2)
    pupil = lattice_pupil(g, 4)
    for bad, match in ((None, "got None"), (np.zeros_like(pupil), "empty mask"), (pupil[:-1], "lattice mask")):
        with pytest.raises(ValueError, match=match):
            dm.fit_surface(screen, sensor, bad)
    with pytest.raises(ValueError, match="finite values on the pupil"):
        dm.fit_surface(np.where(pupil, np.nan, 0.0), sensor, pupil)
    with pytest.raises(ValueError, match="pupil: expected a boolean"):
        small_loop()[5].__class__(*small_loop()[4:5], *small_loop()[1:2], None, small_loop()[2], mode="open",
                                  pupil=np.ones((3, 3), bool))  # fmt: skip


def test_costs_that_will_not_fit_are_refused_before_they_start():
    """A coupling near 1 makes every actuator see every other: the lattice fit's band is then the
    whole matrix (minutes, gigabytes); the SVD of an ELT-size interaction matrix likewise."""
    g = wfr.Geometry("fried", 81, pitch=0.1)
    sensor = wfr.ShackHartmann(g, oversample=2)
    dm = wfr.DeformableMirror(g, coupling=0.999)
    with pytest.raises(wfr.MemoryLimitError, match="smaller coupling"):
        dm.fit_surface(np.zeros((sensor.lattice_size,) * 2), sensor, lattice_pupil(g, 2))
    im = sp.csr_array((g.n_slopes, g.n_phase))
    with pytest.raises(wfr.MemoryLimitError, match="SVD of a 12800 x 6561"):
        wfr.Linear.from_interaction_matrix(im, g)


def test_modal_gains_refuse_degenerate_telemetry_and_are_scale_free():
    """All NaN, all zero, complex: a clear error (they gave gains of 0); telemetry times 1e-150
    gives the same gains (the PSDs of 1e-300 were rounding); a leak of 2 or a delay of -1 are
    refused."""
    from wfrecon.control.modal import ModalGains, optimize_modal_gains

    g, sensor, dm, _, atm, _ = small_loop(noise=2.0, steps=1100)
    fourier = wfr.Fourier(g, boundary="extension")
    r = wfr.Loop(atm, sensor, fourier, dm, gain=0.3, delay=2).run(1100, telemetry=True)
    gains = optimize_modal_gains(r.slopes, fourier, gain=0.3, delay=2, rate=500.0)
    tiny = optimize_modal_gains(r.slopes * 1e-150, fourier, gain=0.3, delay=2, rate=500.0)
    seen = np.ones(gains.shape, bool)
    seen[0, 0] = False  # piston: removed by the reconstructor, its PSD is rounding at any scale
    np.testing.assert_allclose(tiny[seen], gains[seen])
    for bad, kind, match in (
        (np.full_like(r.slopes, np.nan), ValueError, "finite telemetry"),
        (np.zeros_like(r.slopes), ValueError, "all zero"),
        (r.slopes * (1 + 1j), TypeError, "complex"),
    ):
        with pytest.raises(kind, match=match):
            optimize_modal_gains(bad, fourier, gain=0.3, delay=2, rate=500.0)
    for options, match in ((dict(leak=2.0), "leak"), (dict(delay=-1), "delay"), (dict(rate=0.0), "rate")):
        with pytest.raises(ValueError, match=match):
            optimize_modal_gains(r.slopes, fourier, gain=0.3, **{"delay": 2, "rate": 500.0, **options})
    with pytest.raises(ValueError, match="loop_gain"):
        ModalGains(fourier, gains, loop_gain=math.inf)
    with pytest.raises(TypeError, match="complex"):
        ModalGains(fourier, gains * (1 + 1j), loop_gain=0.3)
