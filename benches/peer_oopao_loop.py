"""wfrecon's closed loop against OOPAO's, on the same SCAO configuration.

    pip install oopao==1.0.0   (not a wfrecon dependency; a separate venv with wfrecon too)
    python benches/peer_oopao_loop.py [--steps 1000] [--seeds 3]

The configuration (issue 22): an 8 m circular pupil, a geometric Shack-Hartmann of 20 x 20
lenslets (OOPAO keeps those at least half lit: lightRatio 0.5), a Gaussian DM of 21 x 21
actuators in the Fried geometry (mechanical coupling 0.35), r0 = 0.15 m at 500 nm, L0 = 25 m,
one layer at 10 m/s, 1 kHz, an integrator of gain 0.5 with OOPAO's timing (the mirror seen at
step k + 1 includes the slopes measured at step k - 1: wfrecon's delay=2), and a truncated-SVD
command matrix of each simulator's own interaction matrix (singular values below 1e-2 of the
largest dropped). The score: the residual's rms over the pupil in nm of optical path, each
step's variance averaged after the first 100 steps, over ``--seeds`` independent atmospheres
(a single 1 s run of one layer varies by several per cent).

wfrecon runs three controllers on the same atmosphere: the interaction-matrix TSVD, least
squares then the mirror fit ("reconstruct, then fit"), and the mirror's fit alone (the fitting
floor). Where the models differ: OOPAO's lenslets see only the pupil (partly lit ones at the
edge measure the lit part's gradient; wfrecon's geometric lenslets are whole squares); OOPAO's
valid actuators are its own selection around the pupil, wfrecon's are the corners of the valid
lenslets; OOPAO's phase screen is an infinite screen on 160 pupil pixels, wfrecon's a von Kármán
screen on its sensor lattice (169 samples over 8.4 m) moved by bilinear interpolation.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import time

import numpy as np

import wfrecon as wfr

N_SUBAP = 20
DIAMETER = 8.0
OVERSAMPLE = 8
R0, L0, WIND, RATE, GAIN = 0.15, 25.0, 10.0, 1000.0, 0.5
CUTOFF = 1e-2
SKIP = 100


def quiet(fn, *args, **kwargs):
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args, **kwargs)


def tsvd(d: np.ndarray) -> np.ndarray:
    u, s, vt = np.linalg.svd(d, full_matrices=False)
    keep = s >= CUTOFF * s[0]
    return (vt[keep].T / s[keep]) @ u[:, keep].T


def oopao_loop(steps: int, seed: int):
    from OOPAO.Atmosphere import Atmosphere
    from OOPAO.calibration.InteractionMatrix import InteractionMatrix
    from OOPAO.DeformableMirror import DeformableMirror
    from OOPAO.ShackHartmann import ShackHartmann
    from OOPAO.Source import Source
    from OOPAO.Telescope import Telescope

    res = N_SUBAP * OVERSAMPLE
    tel = quiet(Telescope, resolution=res, diameter=DIAMETER, samplingTime=1 / RATE, centralObstruction=0.0)
    ngs = quiet(Source, optBand="V", magnitude=0)
    quiet(ngs.__mul__, tel)
    atm = quiet(Atmosphere, telescope=tel, r0=R0, L0=L0, windSpeed=[WIND], fractionalR0=[1.0],
                windDirection=[0], altitude=[0])  # fmt: skip
    quiet(atm.initializeAtmosphere, tel)
    wfs = quiet(ShackHartmann, nSubap=N_SUBAP, telescope=tel, lightRatio=0.5, is_geometric=True)
    quiet(lambda: ngs * tel * wfs)
    dm = quiet(DeformableMirror, telescope=tel, nSubap=N_SUBAP, mechCoupling=0.35)
    t0 = time.perf_counter()
    calib = quiet(InteractionMatrix, ngs=ngs, tel=tel, dm=dm, wfs=wfs, M2C=np.eye(dm.nValidAct), stroke=1e-8,
                  nMeasurements=50, noise="off", invert=False)  # fmt: skip
    im_seconds = time.perf_counter() - t0
    residual, step_seconds = run_oopao(atm, tel, ngs, wfs, dm, tsvd(calib.D), steps, seed)
    return residual, im_seconds, step_seconds, int(wfs.nValidSubaperture), int(dm.nValidAct), wfs


def run_oopao(atm, tel, ngs, wfs, dm, reconstructor, steps: int, seed: int):
    """OOPAO's integrator (its SCAO timing: the mirror seen at step k + 1 holds the signal of step
    k - 1) from a flat mirror on a new screen of ``seed``: the residual per step (nm) and the
    seconds per step. Shared by the pyramid bench."""
    quiet(atm.generateNewPhaseScreen, seed=seed)
    quiet(tel.__add__, atm)
    dm.coefs = 0
    quiet(lambda: ngs * tel * dm * wfs)
    pupil = tel.pupil > 0
    residual = np.empty(steps)
    signal = np.zeros(wfs.nSignal)
    t0 = time.perf_counter()
    for k in range(steps):
        atm.update()
        tel * dm * wfs  # noqa: B018 (OOPAO propagates by operators)
        residual[k] = np.std(tel.OPD[pupil]) * 1e9
        dm.coefs = dm.coefs - GAIN * reconstructor @ signal
        signal = wfs.signal.copy()
    return residual, (time.perf_counter() - t0) / steps


def wfrecon_loops(steps: int, seed: int, lenslets: np.ndarray):
    g = wfr.Geometry("fried", N_SUBAP + 1, mask=wfr.phase_mask("fried", lenslets), pitch=DIAMETER / N_SUBAP)
    sensor = wfr.ShackHartmann(g, oversample=OVERSAMPLE)
    dm = wfr.DeformableMirror(g, influence="gaussian", coupling=0.35)
    t0 = time.perf_counter()
    im = wfr.interaction_matrix(sensor, dm)
    im_seconds = time.perf_counter() - t0
    rec = wfr.Linear.from_interaction_matrix(im, g, method="tsvd", cutoff=CUTOFF)
    atm = wfr.FrozenFlow(sensor, r0=R0, L0=L0, layers=[(1.0, WIND, 0.0)], rate=RATE, rng=seed, steps=steps)
    size = sensor.lattice_size
    yy, xx = np.mgrid[:size, :size]
    centre = (N_SUBAP + 1) * OVERSAMPLE / 2  # the lenslet array's centre, samples
    radius = DIAMETER / 2 / (g.pitch / OVERSAMPLE)
    pupil = (yy - centre) ** 2 + (xx - centre) ** 2 <= radius**2
    out = {}
    t0 = time.perf_counter()
    out["interaction-matrix TSVD"] = wfr.Loop(atm, sensor, rec, dm, gain=GAIN, delay=2, pupil=pupil).run(steps)
    step_seconds = (time.perf_counter() - t0) / steps
    out["least squares, then the mirror fit"] = wfr.Loop(
        atm, sensor, wfr.LeastSquares(g), dm, gain=GAIN, delay=2, pupil=pupil
    ).run(steps)
    out["the mirror's fit alone (floor)"] = wfr.Loop(atm, sensor, None, dm, mode="fitting", pupil=pupil).run(steps)
    return out, im_seconds, step_seconds, g


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--seeds", type=int, default=3)
    args = ap.parse_args(argv)
    peer, ours = [], {}
    timings = []
    for seed in range(args.seeds):
        residual, peer_im, peer_step, n_sub, n_act, wfs = oopao_loop(args.steps, seed)
        peer.append(np.mean(residual[SKIP:] ** 2))
        lenslets = np.asarray(wfs.valid_subapertures, bool)
        runs, im_s, step_s, g = wfrecon_loops(args.steps, seed, lenslets)
        for name, r in runs.items():
            ours.setdefault(name, []).append(np.mean(r.residual_nm[SKIP:] ** 2))
        timings.append((peer_im, peer_step, im_s, step_s))
    t = np.median(np.array(timings), axis=0)
    print(f"OOPAO 1.0.0 vs wfrecon {wfr.__version__}: {N_SUBAP} x {N_SUBAP} lenslets ({n_sub} valid in OOPAO, "
          f"{g.n_slopes // 2} in wfrecon), DM {N_SUBAP + 1}² ({n_act} valid in OOPAO, {g.n_phase} in wfrecon), "
          f"r0 {R0} m, L0 {L0} m, {WIND} m/s, {RATE:g} Hz, gain {GAIN}, delay 2, {args.seeds} x {args.steps} "
          "steps\n")  # fmt: skip
    peer_nm = float(np.sqrt(np.mean(peer)))
    print("| loop | mean residual after 100 steps (nm) | / OOPAO |")
    print("|---|---|---|")
    print(f"| OOPAO, its interaction-matrix TSVD | {peer_nm:.1f} | 1 |")
    for name, values in ours.items():
        nm = float(np.sqrt(np.mean(values)))
        print(f"| wfrecon, {name} | {nm:.1f} | {nm / peer_nm:.3f} |")
    print("\nper seed (nm): OOPAO " + ", ".join(f"{np.sqrt(v):.1f}" for v in peer))
    for name, values in ours.items():
        print(f"  wfrecon {name}: " + ", ".join(f"{np.sqrt(v):.1f}" for v in values))
    print(f"\ninteraction matrix: OOPAO {t[0]:.2f} s, wfrecon {t[2] * 1e3:.1f} ms; one loop step (medians of "
          f"runs): OOPAO {t[1] * 1e3:.2f} ms, wfrecon {t[3] * 1e3:.3f} ms ({t[1] / t[3]:.1f}x)")  # fmt: skip


if __name__ == "__main__":
    main()
