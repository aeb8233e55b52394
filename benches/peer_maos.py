"""wfrecon against MAOS on MAOS's own D = 5 m check cases, both with geometric sensors.

MAOS (github.com/lianqiw/maos, built from source with Debian's fftw, suitesparse and openblas:
autogen.sh, configure --enable-release, make) is run as its scripts/maos_check.sh runs it at D = 5
("NGS SCAO (inte)", "LGS LTAO (inte)", "LGS MCAO (inte)": ``sim.end=100 aper.d=5`` and the case's
config), with ``powfs.phystep=[-1]`` (geometric sensors, noise from ``powfs.nearecon``), for
``--seeds`` seeds. wfrecon builds the same physics from those config files:

* the aperture 5 m, no obstruction (MAOS disables the TMT amplitude map at this diameter);
* the turbulence: Mauna Kea 13N median (atm_mk13n50p.conf) at 30 degrees from the zenith (sim.zadeg):
  r0 = 0.186 cos(30)^(3/5) = 0.1706 m at 500 nm, altitudes / cos(30), L0 = 30 m, the winds' speeds
  as given and their directions random (atm.wdrand); 600 Hz, 100 steps;
* sensors: 10 x 10 Shack-Hartmann lenslets of 0.5 m (those at least 30 % inside the pupil: 88),
  geometric, 20 mas of noise per axis (powfs.nearecon); the laser stars at 90 km above sea level
  from a telescope at 4 km, so 86 km, / cos(30) along the line of sight; one on axis and five on a
  35" pentagon (powfs_shlgs.conf);
* mirrors: actuators every 0.5 m with a guard ring (dm.guard), coupling 0.223 (dm.iac; MAOS's
  cubic influence, a Gaussian of that coupling here), the upper one at 11.8 km offset by half a
  pitch (dm_dual.conf);
* the natural stars of the laser cases (wfs_lgs_ttf_tt.conf: a tip/tilt/focus star at (20, 0)" and
  tip/tilt stars at (-20, 20) and (-20, -20)", Z-tilt, 0.05 mas): ``TipTiltSensor``, the first with
  ``focus=True``; GLAO's two at (+-138, 0)" both tip/tilt/focus;
* reconstruction: minimum variance on the cases' reconstruction layers (one at the ground for SCAO,
  the seven layers for the laser cases as MAOS's log says, at half the pitch), the fit on the evaluation directions
  (on axis; MCAO: fov_sq34's nine with their weights), pseudo-open-loop control, gain 0.5
  (sim.ephi), delay 2;
* the score: MAOS's "Mean" (sqrt of the mean variance, piston removed, tip/tilt removed for the
  high-order column, the directions weighted by evl.wt, from the step its own rule finds converged).

Where the models differ (so the comparison is of the reconstruction and control, not of
everything): the laser stars lose tip/tilt and focus in both (MAOS's powfs.frs, wfrecon's
``laser_focus=False``) and the TTF star measures focus in both, but MAOS's is a 2 x 2 Shack-Hartmann
and wfrecon's the least-squares tip/tilt/focus of the pupil (``TipTiltSensor(focus=True)``) with
the tip/tilt's noise; MAOS's winds are scaled by cos(zenith) (its log says so) and so are wfrecon's here;
MAOS weights partial lenslets by their illuminated area, wfrecon's geometric lenslets are whole;
the influence functions differ in shape at equal coupling. The screens are each code's own: one
seed of 100 steps moves by ~10 %, so several seeds are averaged on each side.

Run: ``python benches/peer_maos.py --maos /path/to/maos/build/bin/maos [--seeds 3] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import tempfile
import time

import numpy as np

import wfrecon as wfr

D = 5.0
PITCH = 0.5
OVERSAMPLE = 8
ZENITH = math.radians(30.0)
R0 = 0.186 * math.cos(ZENITH) ** 0.6
L0 = 30.0
HEIGHTS = np.array([0, 500, 1000, 2000, 4000, 8000, 16000]) / math.cos(ZENITH)
WEIGHTS = [0.4557, 0.1295, 0.0442, 0.0506, 0.1167, 0.0926, 0.1107]
# MAOS scales the winds by cos(zenith) too (its log: 4.8 ... 10.5 m/s at 30 degrees).
SPEEDS = [v * math.cos(ZENITH) for v in (5.6, 5.77, 6.25, 7.57, 13.31, 19.06, 12.14)]
# The laser cases reconstruct on the seven layers themselves (MAOS's log: "Reconstruction: ... 7 layers").
TT_STARS = [(20.0, 0.0), (-20.0, 20.0), (-20.0, -20.0)]  # wfs_lgs_ttf_tt.conf: a TTF and two TT stars
TT_NEA = 0.05e-3 / 206264.806  # radians (powfs.nearecon 0.05 mas)
RATE, STEPS, GAIN, DELAY = 600.0, 100, 0.5, 2
NEA = 20e-3 / 206264.806  # radians (20 mas)
LASER_ALTITUDE = (90e3 - 4e3) / math.cos(ZENITH)
LGS_X = [0, 0, -33.287, -20.5725, 20.5725, 33.287]
LGS_Y = [0, 35, 10.8156, -28.3156, -28.3156, 10.8156]
FOV34 = (
    [(0, 0), (0.5, 0), (0, 0.5), (-0.5, 0), (0, -0.5), (0.5, 0.5), (-0.5, 0.5), (-0.5, -0.5), (0.5, -0.5)],
    [4 / 9, 1 / 9, 1 / 9, 1 / 9, 1 / 9, 1 / 36, 1 / 36, 1 / 36, 1 / 36],
)
COUPLING = 0.223
HIGH_DM = 11800.0

# glao.conf: four laser stars at (+-4.6, +-5.6) x 30", two natural TTF stars at (-+4.6 x 30, 0), the
# adaptive secondary conjugated 280 m below the telescope (dm.ht=[-280]), six evaluation directions
# weighted alike, the fit on axis (fit_oa.conf), the slopes of each kind averaged (recon.glao=1: one
# reconstruction layer at the mirror, as if one star on axis).
GLAO_LGS = [(138.0, 168.0), (-138.0, 168.0), (-138.0, -168.0), (138.0, -168.0)]
GLAO_TT = [(-138.0, 0.0), (138.0, 0.0)]
GLAO_SCIENCE = [(0.0, 0.0), (0.0, 124.5), (0.0, 249.0), (90.0, 0.0), (90.0, 124.5), (90.0, 249.0)]
GLAO_MIRROR = -280.0

CASES = {
    "NGS SCAO (inte)": "-cscao_ngs.conf recon.split=0",
    "LGS GLAO (inte)": "-cglao.conf recon.split=0 evl.psfmean=0",
    "LGS LTAO (inte)": "-cmcao_lgs.conf dm_single.conf fov_oa.conf recon.split=0",
    "LGS MCAO (inte)": "-cmcao_lgs.conf recon.split=0",
    # Split tomography (MAOS's "ad hoc split"): the high orders from the laser stars, tip/tilt (focus,
    # plate scale) from the natural stars (wfrecon: Loop(..., natural=)); maos_check.sh's LTAO split
    # case draws the natural stars ten times closer (powfs.astscale).
    "LGS GLAO (ahst)": "-cglao.conf recon.split=1 evl.psfmean=0",
    "LGS LTAO (ahst)": "-cmcao_lgs.conf dm_single.conf fov_oa.conf recon.split=1 powfs.astscale=[1 0.1 0.1]",
    "LGS MCAO (ahst)": "-cmcao_lgs.conf recon.split=1",
}


def run_maos(maos: str, case: str, seeds: int) -> dict:
    """MAOS's Mean (PR, TT, PTTR nm) over ``seeds`` seeds, geometric sensors, its seconds, and the
    median of the per-step times it prints (the step lines' last column; its OpenMP threads: all
    cores)."""
    seed_list = " ".join(map(str, range(1, seeds + 1)))
    args = f"sim.end={STEPS} {CASES[case]} aper.d={D:g} powfs.phystep=[-1] sim.seeds=[{seed_list}]"
    env = dict(os.environ, MAOS_LOG_LEVEL="0")
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        run = subprocess.run([maos, args], capture_output=True, text=True, cwd=folder, env=env, timeout=3600)
        seconds = time.perf_counter() - start
    found = re.findall(r"Mean: ([\d.]+) ([\d.]+) ([\d.]+)", run.stdout + run.stderr)
    if not found:
        raise RuntimeError(f"MAOS gave no Mean for {case}: {run.stderr[-500:]}")
    pr, tt, pttr = (float(v) for v in found[-1])
    steps = [float(t) for t in re.findall(r"^Step +\d+:.* nm +([\d.]+)s$", run.stdout + run.stderr, flags=re.M)]
    step_ms = float(np.median(steps) * 1e3) if steps else math.nan
    return {"pr_nm": pr, "tt_nm": tt, "ho_nm": pttr, "seconds": seconds, "step_ms": step_ms}


def converged_start(series: np.ndarray) -> int:
    """MAOS's rule (maos/sim.c): from the end backwards, at least 25 steps, stop where the step
    before is 1.2 x above the running mean."""
    total, start = 0.0, len(series) - 1
    for start in range(len(series) - 1, 1, -1):
        total += series[start]
        if len(series) - start > 25 and series[start - 1] * (len(series) - start) > total * 1.2:
            break
    return start


def pupil_telescope() -> tuple[wfr.Geometry, wfr.Telescope]:
    """The 10 x 10 lenslets at least 30 % inside the 5 m pupil, and that pupil on their lattice."""
    n = int(round(D / PITCH))
    # The Fried geometry's lattice: N = n + 1 points, (N q + 1) samples spanning n + 1 pitches.
    tel = wfr.Telescope(D, lattice_size=(n + 1) * OVERSAMPLE + 1, pixel_scale=PITCH / OVERSAMPLE)
    # The lit share sampled 16 x 16 per lenslet, not wfr.lit_lenslets on the 8-cell lattice: that gives
    # the edge lenslets 0.297 (< 0.3) and 80 valid, MAOS (32 samples per lenslet) 88, as here.
    fine = 16
    c = (np.arange(n * fine) + 0.5) / fine * PITCH - D / 2
    inside = (np.hypot(c[None, :], c[:, None]) <= D / 2).reshape(n, fine, n, fine).mean(axis=(1, 3))
    lit = inside >= 0.3
    g = wfr.Geometry("fried", n + 1, mask=wfr.phase_mask("fried", lit), pitch=PITCH)
    return g, tel


def run_wfrecon(case: str, seeds: int, method: str = "sparse", iterations: int | None = None) -> dict:
    g, tel = pupil_telescope()
    noise = 2 * math.pi / 500e-9 * NEA  # rad of phase at 500 nm per metre
    laser = case.startswith("LGS")
    glao = case.startswith("LGS GLAO")
    split = case.endswith("(ahst)")
    tt_stars = GLAO_TT if glao else TT_STARS
    if case.startswith("LGS LTAO (ahst)"):
        tt_stars = [(0.1 * x, 0.1 * y) for x, y in TT_STARS]
    if glao:  # one reconstruction layer at the ground: every laser star sees it alike (MAOS's recon.glao)
        stars = [wfr.Source(d, altitude=LASER_ALTITUDE) for d in GLAO_LGS]
        profile = [(1.0, 0.0)]
    elif laser:
        stars = [wfr.Source((x, y), altitude=LASER_ALTITUDE) for x, y in zip(LGS_X, LGS_Y, strict=True)]
        profile = list(zip(WEIGHTS, HEIGHTS, strict=True))
    else:
        stars = [wfr.Source()]
        profile = [(1.0, 0.0)]
    mirrors = [
        wfr.DeformableMirror(
            wfr.Geometry("fried", g.n + 2, pitch=PITCH), coupling=COUPLING, altitude=GLAO_MIRROR if glao else 0.0
        )
    ]
    if case.startswith("LGS MCAO"):
        reach = D / 2 + HIGH_DM * 17 * math.sqrt(2) / 206264.8
        n_high = 2 * math.ceil(reach / PITCH) + 2  # even: an actuator half a pitch from the axis
        mirrors.append(
            wfr.DeformableMirror(wfr.Geometry("fried", n_high, pitch=PITCH), coupling=COUPLING, altitude=HIGH_DM)
        )
        science = [wfr.Source((34 * x, 34 * y)) for x, y in FOV34[0]]
        weights = np.array(FOV34[1])
    elif glao:
        science = [wfr.Source(d) for d in GLAO_SCIENCE]
        weights = np.full(len(science), 1 / len(science))
    else:
        science, weights = [wfr.Source()], np.array([1.0])
    fit = [wfr.Source()] if glao else science
    field = max(35.0, 34 * math.sqrt(0.5), math.hypot(20, 20)) * 1.01 if laser else 1.0
    if glao:
        field = max(math.hypot(*d) for d in GLAO_SCIENCE + GLAO_LGS) * 1.01
    out = {"pr": [], "ho": [], "build": [], "step": []}
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        directions = rng.uniform(0, 2 * math.pi, len(HEIGHTS))
        layers = list(zip(WEIGHTS, SPEEDS, directions, HEIGHTS, strict=True))
        sensors = [wfr.ShackHartmann(g, oversample=OVERSAMPLE, source=s, noise=noise, rng=100 * seed + k, telescope=tel)
                   for k, s in enumerate(stars)]  # fmt: skip
        natural = []
        if laser:  # the natural stars: tip/tilt/focus (MAOS's TTF: the first, or GLAO's both) and tip/tilt
            tt_noise = 2 * math.pi / 500e-9 * TT_NEA
            natural = [wfr.TipTiltSensor(tel, wfr.Source(d), noise=tt_noise, rng=100 * seed + 50 + k,
                                         focus=glao or k == 0)
                       for k, d in enumerate(tt_stars)]  # fmt: skip
        if not split:
            sensors, natural = sensors + natural, []
        start = time.perf_counter()
        tomo = wfr.Tomography(sensors, mirrors, r0=R0, L0=L0, profile=profile, fit=fit,
                              fit_weights=None if glao else weights, telescope=tel, method=method,
                              iterations=iterations, laser_focus=not laser)  # fmt: skip
        out["build"].append(time.perf_counter() - start)
        atm = wfr.FrozenFlow(sensors[0], r0=R0, L0=L0, layers=layers, rate=RATE, rng=seed, steps=STEPS, field=field)
        loop = wfr.Loop(atm, sensors, tomo, mirrors, gain=GAIN, delay=DELAY, science=science, natural=natural)
        start = time.perf_counter()
        result = loop.run(STEPS)
        out["step"].append((time.perf_counter() - start) / STEPS)
        pr = (result.residual_nm**2) @ weights
        ho = (result.residual_ho_nm**2) @ weights
        first = converged_start(pr)
        out["pr"].append(pr[first:])
        out["ho"].append(ho[first:])
    return {
        "pr_nm": float(math.sqrt(np.mean(np.concatenate(out["pr"])))),
        "ho_nm": float(math.sqrt(np.mean(np.concatenate(out["ho"])))),
        "build_s": float(np.median(out["build"])),
        "step_ms": float(np.median(out["step"]) * 1e3),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--maos", default=os.environ.get("MAOS", "maos"), help="the maos executable")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--cases", default=",".join(CASES), help="comma-separated case names")
    parser.add_argument("--methods", default="sparse,cg", help="wfrecon's tomography solvers, comma-separated")
    parser.add_argument("--iterations", type=int, default=None, help="cg's iterations a frame (default the library's)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    report = {}
    header = f"{'case':18s} {'method':6s} {'MAOS PR':>8s} {'HO':>7s} {'wfrecon PR':>10s} {'HO':>7s} {'HO ratio':>8s}"
    print(header + "  times")
    for case in args.cases.split(","):
        peer = run_maos(args.maos, case, args.seeds)
        for method in args.methods.split(","):
            mine = run_wfrecon(case, args.seeds, method, args.iterations)
            ratio = mine["ho_nm"] / peer["ho_nm"]
            print(
                f"{case:18s} {method:6s} {peer['pr_nm']:8.1f} {peer['ho_nm']:7.1f} {mine['pr_nm']:10.1f} "
                f"{mine['ho_nm']:7.1f} {ratio:8.3f}  MAOS {peer['seconds']:.1f} s for {args.seeds} x {STEPS} steps, "
                f"step {peer['step_ms']:.1f} ms; wfrecon build {mine['build_s']:.1f} s, step {mine['step_ms']:.1f} ms",
                flush=True,
            )
            report[f"{case} {method}"] = {
                "wfrecon_nm": mine["pr_nm"],
                "wfrecon_ho_nm": mine["ho_nm"],
                "peer_nm": peer["pr_nm"],
                "peer_ho_nm": peer["ho_nm"],
                "seeds": args.seeds,
                "peer_seconds": peer["seconds"],
                "peer_step_ms": peer["step_ms"],
                "wfrecon_build_s": mine["build_s"],
                "wfrecon_step_ms": mine["step_ms"],
            }
    if args.json:
        print(json.dumps(report))


if __name__ == "__main__":
    main()
