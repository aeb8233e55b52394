"""Following the turbulence as it changes: the seeing walk's statistics, the flow it scales,
the temporal noise estimate, Adaptive frame by frame and in the closed loop (its tracker
sees exactly the open-loop slopes), and `wfrecon adaptive` end to end."""

import csv
import math
import subprocess
import sys

import numpy as np
import pytest
import scipy.stats

import wfrecon as wfr


def test_seeing_walk_is_a_reflected_log_normal_walk():
    """ln r0 stays in [ln low, ln high]; its stationary law is the normal about the median,
    σ = ln(high/low)/4, restricted to ±2σ (reflection keeps the OU's detailed balance), whose
    standard deviation is 0.8796 σ: within 4 % over 400 correlation times; the lag-τ
    correlation e^-1 within 0.08 (the reflection bends it a little)."""
    walk = wfr.SeeingWalk(0.08, 0.20, tau=0.05, rng=1)
    r0 = walk.sample(20000, rate=1000.0)
    assert r0.min() >= 0.08 and r0.max() <= 0.20
    x = np.log(r0)
    sigma = math.log(0.20 / 0.08) / 4
    a, b = -2.0, 2.0
    truncated = scipy.stats.truncnorm(a, b).std() * sigma
    assert truncated == pytest.approx(0.8796 * sigma, rel=1e-3)
    assert x.std() == pytest.approx(truncated, rel=0.04)
    assert np.median(r0) == pytest.approx(walk.median, rel=0.05)
    lag = 50
    c = np.corrcoef(x[:-lag], x[lag:])[0, 1]
    assert abs(c - math.exp(-1)) < 0.08, c


def test_frozen_flow_with_seeing_is_the_same_flow_scaled():
    """A FrozenFlow with a seeing series is the same screens times (r0 / r0_k)^(5/6), to 1e-12."""
    sensor = wfr.ShackHartmann(wfr.Geometry("fried", 9, pitch=0.15), oversample=4)
    series = np.linspace(0.08, 0.2, 20)
    plain = wfr.FrozenFlow(sensor, 0.12, 25.0, rate=500.0, rng=4, steps=20)
    varying = wfr.FrozenFlow(sensor, 0.12, 25.0, rate=500.0, rng=4, steps=20, seeing=series)
    for k in [0, 7, 19]:
        np.testing.assert_allclose(varying.screen(k), plain.screen(k) * (0.12 / series[k]) ** (5 / 6), rtol=1e-12)
        assert varying.r0_at(k) == series[k] and plain.r0_at(k) == 0.12
    with pytest.raises(ValueError, match=r"seeing: expected a SeeingWalk or at least 20 finite r0 values"):
        wfr.FrozenFlow(sensor, 0.12, 25.0, rate=500.0, rng=4, steps=20, seeing=series[:10])
    with pytest.raises(ValueError, match=r"high: expected a Fried parameter above low"):
        wfr.SeeingWalk(0.2, 0.1)


def test_temporal_noise_reads_the_noise_of_a_moving_flow():
    """Frozen flow at 500 Hz, 8 m/s (1.6 cm per frame, a tenth of a lenslet), 20 rad/m of noise:
    the noise read from consecutive frames within 3 % over 400 frames, r0 within 15 %; the
    spatial fit's noise on the same (correlated) frames is off by more."""
    g = wfr.Geometry("fried", 13, mask=wfr.circular_mask(13), pitch=0.15)
    sensor = wfr.ShackHartmann(wfr.Geometry("fried", 13, pitch=0.15), oversample=4, noise=20.0, rng=3)
    atm = wfr.FrozenFlow(sensor, 0.12, 25.0, [(1.0, 8.0, 0.4)], 500.0, rng=5, steps=400)
    temporal = wfr.TurbulenceTracker(g, window=400, L0=25.0, noise="temporal")
    spatial = wfr.TurbulenceTracker(g, window=400, L0=25.0)
    for k in range(400):
        sx, sy = sensor.slopes(atm.screen(k))
        temporal.update(sx, sy)
        spatial.update(sx, sy)
    t, s = temporal.estimate(), spatial.estimate()
    assert abs(t.noise / 20.0 - 1) < 0.03 and abs(t.r0 / 0.12 - 1) < 0.15, t
    assert abs(s.noise / 20.0 - 1) > abs(t.noise / 20.0 - 1), (s, t)
    with pytest.raises(ValueError, match=r"noise: expected one of 'spatial', 'temporal'"):
        wfr.TurbulenceTracker(g, noise="both")


def _map(g):
    return lambda r0, noise: wfr.MAP(g, r0=r0, L0=25.0, noise=noise, method="sparse")


def test_adaptive_rebuilds_when_the_estimate_moves():
    """Frames of r0 = 0.08 m given to an Adaptive built for 0.2 m: after the window it is
    rebuilt for r0 within 15 % of 0.08 m; its reconstruction is its current MAP's."""
    g = wfr.Geometry("fried", 11, pitch=0.15)
    sensor = wfr.ShackHartmann(wfr.Geometry("fried", 11, pitch=0.15), oversample=4, noise=10.0, rng=2)
    rng = np.random.default_rng(6)
    adaptive = wfr.Adaptive(_map(g), g, r0=0.2, noise=10.0, tracker=wfr.TurbulenceTracker(g, window=200, L0=25.0),
                            every=50)  # fmt: skip
    for _ in range(250):
        screen = wfr.screens.von_karman(sensor.lattice_size, pixel_scale=0.15 / 4, r0=0.08, L0=25.0, rng=rng)
        sx, sy = sensor.slopes(screen)
        phase = adaptive.reconstruct(sx, sy)
    assert len(adaptive.history) >= 2 and abs(adaptive.r0 / 0.08 - 1) < 0.15, adaptive.history
    np.testing.assert_array_equal(phase, adaptive.current.reconstruct(sx, sy))
    with pytest.raises(ValueError, match=r"every: expected an integer >= 1"):
        wfr.Adaptive(_map(g), g, r0=0.1, noise=1.0, every=0)
    with pytest.raises(ValueError, match=r"tracker: made for"):
        wfr.Adaptive(_map(g), g, r0=0.1, noise=1.0, tracker=wfr.TurbulenceTracker(wfr.Geometry("fried", 9)))


def test_closed_loop_tracker_sees_the_open_loop_slopes():
    """In wfrecon.Loop the Adaptive's tracker is fed s + IM c: for the geometric sensor and the
    push-pull interaction matrix this is the open-loop slopes of the turbulence (to 1e-9 of
    their scale), though the sensor sees only the residual; without interaction= the loop
    measures the matrix itself, to the same slopes."""
    g = wfr.Geometry("fried", 9, pitch=0.15)
    sensor = wfr.ShackHartmann(g, oversample=4)
    dm = wfr.DeformableMirror(g)
    im = wfr.interaction_matrix(sensor, dm)
    steps = 30
    atm = wfr.FrozenFlow(sensor, 0.12, 25.0, rate=500.0, rng=1, steps=steps)
    tracker = wfr.TurbulenceTracker(g, window=steps, L0=25.0)
    adaptive = wfr.Adaptive(_map(g), g, r0=0.12, noise=1.0, tracker=tracker, every=10_000, interaction=im)
    wfr.Loop(atm, sensor, adaptive, dm, gain=0.5, delay=1).run(steps, progress=False)
    for k in [0, 5, steps - 1]:
        sx, sy = sensor.slopes(atm.screen(k))
        scale = np.abs(sx).max()
        np.testing.assert_allclose(tracker._x[k], sx, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(tracker._y[k], sy, rtol=0, atol=1e-9 * scale)
    own = wfr.TurbulenceTracker(g, window=steps, L0=25.0)
    plain = wfr.Adaptive(_map(g), g, r0=0.12, noise=1.0, tracker=own, every=10_000)
    wfr.Loop(atm, sensor, plain, dm, gain=0.5, delay=1).run(steps, progress=False)
    np.testing.assert_allclose(own._x, tracker._x, rtol=0, atol=1e-12 * np.abs(tracker._x).max())


def test_adaptive_study_end_to_end(tmp_path):
    """`wfrecon adaptive` on disk: the files, the summary's numbers from results.csv, resume."""
    out = tmp_path / "adaptive"
    cmd = [sys.executable, "-m", "wfrecon.cli", "adaptive", "--steps", "700", "--seeds", "1", "--out", str(out),
           "--no-progress", "--workers", "1"]  # fmt: skip
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    for name in ["results.csv", "seed_0.npz", "adaptive.png", "summary.md", "meta.json"]:
        assert (out / name).exists(), name
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert [r["reconstructor"] for r in rows] == ["fixed", "adaptive", "oracle"]
    summary = (out / "summary.md").read_text()
    for r in rows:
        assert f"{float(r['residual_rad']):.4f}" in summary
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 2 and "--resume" in again.stderr
    resumed = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr


def _loop_geometry():
    from wfrecon.studies import loop as loop_study

    return loop_study.system_geometry()  # 20 x 20 Fried lenslets on the 8 m pupil


def test_the_tracker_is_right_on_frozen_flow():
    """The issue's scenario: 20 x 20 Fried lenslets (8 m), 8 rad/m of slope noise, one layer at
    10 m/s, 1 kHz, a window of 200 frames, L0 held at 25 m, the noise from consecutive frames;
    r0 0.15 and 0.08 m, six atmospheres each. The window's frames share their large scales (the
    flow moves 2 m in 200 frames), so the mean over them holds turbulence: removed (as before),
    r0 came out 40-60 % high; kept, the mean over atmospheres is within 10 % of the truth (an 8 m
    pupil's one realisation scatters each estimate by about 10 %: each within 30 %)."""
    g = _loop_geometry()
    for r0 in (0.15, 0.08):
        kept, removed = [], []
        for seed in range(6):
            sensor = wfr.ShackHartmann(g, oversample=8, noise=8.0, rng=100 + seed)
            atm = wfr.FrozenFlow(sensor, r0=r0, L0=25.0, layers=[(1.0, 10.0, 0.3)], rate=1000.0, rng=seed, steps=200)
            frames = [sensor.slopes(atm.screen(k)) for k in range(200)]
            sx, sy = np.stack([f[0] for f in frames]), np.stack([f[1] for f in frames])
            for out, static in ((kept, False), (removed, True)):
                tracker = wfr.TurbulenceTracker(g, window=200, L0=25.0, noise="temporal", remove_static=static)
                tracker.update(sx, sy)
                out.append(tracker.estimate().r0 / r0)
        assert abs(np.mean(kept) - 1) < 0.10 and max(abs(np.array(kept) - 1)) < 0.30, kept
        assert np.mean(removed) > 1.3, removed  # what the test guards against


def test_frames_that_never_change_are_refused():
    """30 copies of one frame hold no moving turbulence: estimate_turbulence gave r0 = 1.4e18 m
    with the static part removed; now a clear error, from the tracker too (an Adaptive keeps its
    reconstructor)."""
    g = wfr.Geometry("fried", 9, pitch=0.15)
    sensor = wfr.ShackHartmann(g, oversample=4)
    screen = wfr.screens.von_karman(sensor.lattice_size, pixel_scale=0.15 / 4, r0=0.1, rng=1)
    sx, sy = (np.repeat(a[None], 30, axis=0) for a in sensor.slopes(screen))
    with pytest.raises(ValueError, match="do not change"):
        wfr.estimate_turbulence(sx, sy, g)
    wfr.estimate_turbulence(sx, sy, g, remove_static=False)  # one frame's spatial fit, honestly
    tracker = wfr.TurbulenceTracker(g, window=30, noise="temporal")
    tracker.update(sx, sy)
    with pytest.raises(ValueError, match="do not change"):
        tracker.estimate()


@pytest.fixture(scope="module")
def r0_step():
    """The closed loop of `benches/adaptive_step.py`, shortened: r0 0.15 -> 0.08 m at frame 300,
    a fixed MAP (0.15 m), the adaptive one and the oracle (0.08 m), under the integrator and
    pseudo-open-loop control; the mean residual variance from frame 500 to 900 (nm²)."""
    from wfrecon.studies import loop as ls

    g = _loop_geometry()
    steps, at, settle, noise = 900, 300, 200, 8.0
    dm = wfr.DeformableMirror(g)
    seeing = np.where(np.arange(steps) < at, 0.15, 0.08)

    def build(r0, sigma):
        return wfr.MAP(g, r0=r0, L0=25.0, noise=sigma, method="dense")

    fixed, oracle = build(0.15, noise), build(0.08, noise)
    out = {}
    for control in ("integrator", "polc"):
        for name in ("fixed", "adaptive", "oracle"):
            sensor = wfr.ShackHartmann(g, 8, noise=noise, rng=7)
            atm = wfr.FrozenFlow(sensor, r0=0.15, L0=25.0, layers=[(1.0, 10.0, 0.3)], rate=1000.0, rng=3,
                                 steps=steps, seeing=seeing)  # fmt: skip
            rec = {"fixed": fixed, "oracle": oracle}.get(name) or wfr.Adaptive(
                build, g, r0=0.15, noise=noise, tracker=wfr.TurbulenceTracker(g, window=200, L0=25.0, noise="temporal")
            )
            r = wfr.Loop(atm, sensor, rec, dm, gain=0.5, delay=2, control=control, pupil=ls.scoring_pupil(sensor)).run(
                steps
            )
            out[(control, name)] = (float(np.mean(r.residual_nm[at + settle :] ** 2)), rec)
    return out


def test_tracking_r0_pays_under_pseudo_open_loop_control_only(r0_step):
    """The integrator's reconstructor sees the residual's slopes, whose statistics are not the
    turbulence's: the MAP built for the wrong r0 does as well as the right one (within 1 %), and
    so tracking pays nothing. Under polc it sees the turbulence's: the fixed MAP is worse than
    the oracle by more than 5 %, and the adaptive one, which finds r0 within 10 %, is within 3 %
    of the oracle."""
    integ = {k: r0_step[("integrator", k)][0] for k in ("fixed", "adaptive", "oracle")}
    polc = {k: r0_step[("polc", k)][0] for k in ("fixed", "adaptive", "oracle")}
    assert abs(integ["fixed"] / integ["oracle"] - 1) < 0.02, integ
    assert polc["fixed"] / polc["oracle"] > 1.05, polc
    assert abs(polc["adaptive"] / polc["oracle"] - 1) < 0.03, polc
    adaptive = r0_step[("polc", "adaptive")][1]
    assert abs(adaptive.r0 / 0.08 - 1) < 0.10, adaptive.history
