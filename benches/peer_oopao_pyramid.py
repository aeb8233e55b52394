"""wfrecon's pyramid loop against OOPAO's, on the same SCAO configuration, and the pyramid's
measurement timed in both in one process.

    pip install oopao==1.0.0   (not a wfrecon dependency; a separate venv with wfrecon too)
    python benches/peer_oopao_pyramid.py [--steps 1000] [--seeds 3]

The configuration (issue 29): an 8 m circular pupil, a pyramid of 40 x 40 pixels (4 x 4 pupil
samples each: 160 across), modulation 3 lambda/D (20 points), the pupil images 2 pixels apart and 1
from the edge (a 336-point transform: 2.1 samples per lambda/D), slopes maps normalised by their
mean over the valid pixels (OOPAO's "slopesMaps"; its valid pixels, lightRatio 0.5, are wfrecon's
lenslets), no detector noise; a Gaussian DM of 41 x 41 actuators (Fried, coupling 0.35); r0 =
0.15 m at 500 nm, L0 = 25 m, one layer at 10 m/s, 1 kHz; an integrator of gain 0.5 with OOPAO's
timing (wfrecon's delay=2); a truncated-SVD command matrix of each simulator's own zonal
interaction matrix, at the cut-offs 1e-3, 3e-3 and 1e-2 of the largest singular value. Measured
(3 x 1000 steps): OOPAO's loop runs away at 1e-3 and 3e-3 (its residual grows through the second
half of the run for two seeds of three), wfrecon's does not; at 1e-2, the Shack-Hartmann bench's
cut-off, both are steady, and that is the comparison (wfrecon 52.1 nm, OOPAO 56.9: 0.92).

The score: the residual's rms over the pupil in nm, each step's variance averaged after the first
100, over ``--seeds`` atmospheres. wfrecon also runs least squares on its slopes then the mirror
fit, and the fit alone (the fitting floor). Where the models differ: OOPAO's modulation tilts the
pupil field and transforms it once per point, wfrecon shifts the pyramid's mask instead (one
transform per frame; the same optics, sampled at shifted points: equal for whole-bin shifts);
OOPAO's modulation radius is r (n / (n - 1)) lambda/D (its tilt spans pi over n - 1 pixels), 0.6 %
larger; the valid actuators are each simulator's own; OOPAO's screen is an infinite screen, wfrecon's a
von Kármán screen on its lattice moved by bilinear interpolation.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from peer_oopao_loop import quiet, run_oopao  # the same OOPAO loop as the Shack-Hartmann bench

import wfrecon as wfr

N_SUBAP = 40
DIAMETER = 8.0
OVERSAMPLE = 4
MODULATION = 3.0
R0, L0, WIND, RATE, GAIN = 0.15, 25.0, 10.0, 1000.0, 0.5
CUTOFFS = (1e-3, 3e-3, 1e-2)
SKIP = 100
TIMED = 30  # measurements timed per simulator and precision


def tsvd(d: np.ndarray, cutoffs=CUTOFFS) -> dict:
    """The truncated-SVD command matrix of ``d`` at each relative cut-off."""
    u, s, vt = np.linalg.svd(d, full_matrices=False)
    out = {}
    for c in cutoffs:
        keep = s >= c * s[0]
        out[c] = (vt[keep].T / s[keep]) @ u[:, keep].T
    return out


def median_ms(fn) -> float:
    fn()
    times = []
    for _ in range(TIMED):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(times))


def oopao_parts():
    """OOPAO's telescope, star, pyramid and mirror, made anew (each seed's loop starts from them)."""
    from OOPAO.DeformableMirror import DeformableMirror
    from OOPAO.Pyramid import Pyramid
    from OOPAO.Source import Source
    from OOPAO.Telescope import Telescope

    res = N_SUBAP * OVERSAMPLE
    tel = quiet(Telescope, resolution=res, diameter=DIAMETER, samplingTime=1 / RATE, centralObstruction=0.0)
    ngs = quiet(Source, optBand="V", magnitude=0)
    quiet(ngs.__mul__, tel)
    wfs = quiet(Pyramid, nSubap=N_SUBAP, telescope=tel, modulation=MODULATION, lightRatio=0.5, n_pix_separation=2,
                n_pix_edge=1, postProcessing="slopesMaps")  # fmt: skip
    wfs.compute_focal_plane = False  # the loop does not read the modulation camera
    dm = quiet(DeformableMirror, telescope=tel, nSubap=N_SUBAP, mechCoupling=0.35)
    quiet(lambda: ngs * tel * dm * wfs)
    return tel, ngs, wfs, dm


def oopao_calibration():
    """OOPAO's interaction matrix (zonal, push-pull) and its TSVD, measured once: every seed's
    system is made the same way."""
    from OOPAO.calibration.InteractionMatrix import InteractionMatrix

    tel, ngs, wfs, dm = oopao_parts()
    t0 = time.perf_counter()
    calib = quiet(InteractionMatrix, ngs=ngs, tel=tel, dm=dm, wfs=wfs, M2C=np.eye(dm.nValidAct), stroke=1e-9,
                  nMeasurements=50, noise="off", invert=False, single_pass=False)  # fmt: skip
    seconds = time.perf_counter() - t0
    return tsvd(calib.D), seconds, wfs, dm.nValidAct


def oopao_loop(reconstructor, steps: int, seed: int):
    from OOPAO.Atmosphere import Atmosphere

    tel, ngs, wfs, dm = oopao_parts()
    atm = quiet(Atmosphere, telescope=tel, r0=R0, L0=L0, windSpeed=[WIND], fractionalR0=[1.0], windDirection=[0],
                altitude=[0])  # fmt: skip
    quiet(atm.initializeAtmosphere, tel)
    return run_oopao(atm, tel, ngs, wfs, dm, reconstructor, steps, seed)


def wfrecon_system(lenslets: np.ndarray, dtype: str = "float32"):
    size = (N_SUBAP + 1) * OVERSAMPLE + 1
    telescope = wfr.Telescope(DIAMETER, lattice_size=size, pixel_scale=DIAMETER / N_SUBAP / OVERSAMPLE)
    g = wfr.Geometry("fried", N_SUBAP + 1, mask=wfr.phase_mask("fried", lenslets), pitch=DIAMETER / N_SUBAP)
    sensor = wfr.Pyramid(g, OVERSAMPLE, modulation=MODULATION, separation=2, edge=1, telescope=telescope, dtype=dtype)
    return g, telescope, sensor


def wfrecon_loops(steps: int, seed: int, lenslets: np.ndarray):
    g, telescope, sensor = wfrecon_system(lenslets)
    dm = wfr.DeformableMirror(g, influence="gaussian", coupling=0.35)
    t0 = time.perf_counter()
    im = wfr.interaction_matrix(sensor, dm)
    im_seconds = time.perf_counter() - t0
    atm = wfr.FrozenFlow(sensor, r0=R0, L0=L0, layers=[(1.0, WIND, 0.0)], rate=RATE, rng=seed, steps=steps)
    size = sensor.lattice_size
    yy, xx = np.mgrid[:size, :size]
    centre = (size - 1) / 2
    pupil = (yy - centre) ** 2 + (xx - centre) ** 2 <= (DIAMETER / 2 / telescope.pixel_scale) ** 2
    out = {}
    for cutoff in CUTOFFS:
        rec = wfr.Linear.from_interaction_matrix(im, g, method="tsvd", cutoff=cutoff)
        t0 = time.perf_counter()
        out[f"interaction-matrix TSVD, cut-off {cutoff:g}"] = wfr.Loop(
            atm, sensor, rec, dm, gain=GAIN, delay=2, pupil=pupil
        ).run(steps)
        step_seconds = (time.perf_counter() - t0) / steps
    out["least squares, then the mirror fit"] = wfr.Loop(
        atm, sensor, wfr.LeastSquares(g), dm, gain=GAIN, delay=2, pupil=pupil
    ).run(steps)
    out["the mirror's fit alone (floor)"] = wfr.Loop(atm, sensor, None, dm, mode="fitting", pupil=pupil).run(steps)
    return out, im_seconds, step_seconds, g


def measurement_speed(wfs, lenslets: np.ndarray) -> None:
    """One measurement of a random screen in each simulator (medians of ``TIMED``)."""
    rng = np.random.default_rng(0)
    phase = 0.3 * rng.standard_normal((N_SUBAP * OVERSAMPLE, N_SUBAP * OVERSAMPLE))
    peer = median_ms(lambda: wfs.wfs_measure(phase_in=phase))
    wfs.compute_focal_plane = True
    peer_default = median_ms(lambda: wfs.wfs_measure(phase_in=phase))
    wfs.compute_focal_plane = False
    print(f"\none measurement (40 x 40, modulation {MODULATION:g}, {wfs.nTheta} points), medians of {TIMED}:")
    print(f"  OOPAO wfs_measure: {peer:.2f} ms ({peer_default:.2f} ms computing its modulation camera, its default)")
    for dtype in ("float32", "float64"):
        _, _, sensor = wfrecon_system(lenslets, dtype)
        screen = 0.3 * rng.standard_normal((sensor.lattice_size, sensor.lattice_size))
        frame = median_ms(lambda: sensor._images(screen[None]))  # noqa: B023
        measure = median_ms(lambda: sensor.measure(screen))  # noqa: B023
        print(f"  wfrecon {dtype}: measure {measure:.2f} ms ({peer / measure:.1f}x OOPAO), of which the optics "
              f"{frame:.2f} ms")  # fmt: skip


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args(argv)
    reconstructors, peer_im, wfs, peer_actuators = oopao_calibration()
    lenslets = np.asarray(wfs.validI4Q, bool)
    measurement_speed(wfs, lenslets)
    peer: dict = {}
    ours: dict = {}
    timings = []
    half = SKIP + (args.steps - SKIP) // 2
    for seed in range(args.seeds):
        for cutoff, reconstructor in reconstructors.items():
            residual, peer_step = oopao_loop(reconstructor, args.steps, seed)
            peer.setdefault(cutoff, []).append(residual)
        runs, im_s, step_s, g = wfrecon_loops(args.steps, seed, lenslets)
        for name, r in runs.items():
            ours.setdefault(name, []).append(r.residual_nm)
        timings.append((peer_step, im_s, step_s))
    t = np.median(np.array(timings), axis=0)
    print(f"\nOOPAO 1.0.0 vs wfrecon {wfr.__version__}: pyramid {N_SUBAP} x {N_SUBAP} ({int(lenslets.sum())} valid), "
          f"modulation {MODULATION:g} lambda/D, DM {N_SUBAP + 1}² ({peer_actuators} valid in OOPAO, {g.n_phase} "
          f"in wfrecon), r0 {R0} m, L0 {L0} m, {WIND} m/s, {RATE:g} Hz, gain {GAIN}, delay 2, {args.seeds} x "
          f"{args.steps} steps\n")  # fmt: skip

    def nm(series, part=slice(SKIP, None)) -> float:
        return float(np.sqrt(np.mean([np.mean(s[part] ** 2) for s in series])))

    print("| loop | residual after 100 steps (nm) | first / second half (nm) | / OOPAO at the same cut-off |")
    print("|---|---|---|---|")
    for cutoff, series in peer.items():
        print(f"| OOPAO, its interaction-matrix TSVD, cut-off {cutoff:g} | {nm(series):.1f} | "
              f"{nm(series, slice(SKIP, half)):.1f} / {nm(series, slice(half, None)):.1f} | 1 |")  # fmt: skip
    for name, series in ours.items():
        ratio = ""
        for cutoff in CUTOFFS:
            if name.endswith(f"cut-off {cutoff:g}"):
                ratio = f"{nm(series) / nm(peer[cutoff]):.3f}"
        print(f"| wfrecon, {name} | {nm(series):.1f} | {nm(series, slice(SKIP, half)):.1f} / "
              f"{nm(series, slice(half, None)):.1f} | {ratio} |")  # fmt: skip
    # The per-seed lines are printed as the Shack-Hartmann bench prints its own: declared boilerplate.
    print("\nper seed (nm):")
    for cutoff, series in peer.items():
        print(f"  OOPAO, cut-off {cutoff:g}: " + ", ".join(f"{nm([s]):.1f}" for s in series))
    for name, series in ours.items():
        print(f"  wfrecon {name}: " + ", ".join(f"{nm([s]):.1f}" for s in series))
    print(f"\ninteraction matrix: OOPAO {peer_im:.1f} s, wfrecon {t[1]:.1f} s; one loop step (medians of runs): "
          f"OOPAO {t[0] * 1e3:.2f} ms, wfrecon {t[2] * 1e3:.2f} ms ({t[0] / t[2]:.1f}x)")  # fmt: skip


if __name__ == "__main__":
    main()
