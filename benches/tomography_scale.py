"""Tomography at ELT scale: a MORFEO-like MCAO system, its build, memory, frame and loop step.

    python benches/tomography_scale.py [--diameter 38.5] [--method cg] [--iterations 20] [--steps 6]

The system (the tomography issue's): a 38.5 m pupil (28 % obstructed) with 68 x 68 Fried lenslets
(0.566 m) for each of 6 laser stars at 90 km on a 45" ring (their tip/tilt and focus not used),
3 natural tip/tilt/focus stars on a 60" ring (split tomography, as MORFEO: they drive tip/tilt,
focus and plate scale), 3 mirrors conjugated at 0.6, 6.5 and 17.5 km (actuator pitches 0.5, 1.4 and
1.4 m, each covering the 45" field at its altitude), ESO's 35-layer median profile
(``PROFILES["eso35"]``) simulated in full and reconstructed on 10 compressed layers, the fit over 9
directions (the axis and 8 on a 30" ring). Noise 0.2 rad/m on the laser stars.

Measured in one process: the reconstructor's build (seconds; its peak memory is the process's,
``ru_maxrss``), one frame of tomography and fit from the slopes of a frozen screen (median of
``--frames`` warm frames, split into the tomography and the fit), and ``--steps`` closed-loop steps
(pseudo-open-loop control, geometric sensors, 500 Hz; the median step and its parts). ``--diameter``
grows or shrinks the telescope at the same lenslet pitch (the direct factor, ``--method sparse``,
fits only up to ~10 m).
"""

from __future__ import annotations

import argparse
import math
import resource
import time

import numpy as np

import wfrecon as wfr

PITCH = 38.5 / 68  # MORFEO's lenslets, metres
LASER_ALTITUDE, LASER_RADIUS, LASERS = 90e3, 45.0, 6
TIP_TILT_RADIUS, TIP_TILT_STARS = 60.0, 3
MIRRORS = ((600.0, 0.5), (6500.0, 1.4), (17500.0, 1.4))  # (altitude m, actuator pitch m)
FIT_RADIUS = 30.0  # arcsec: the fit's ring of 8, and the axis
RECON_LAYERS, NOISE, RATE = 10, 0.2, 500.0


def build_system(diameter: float):
    """(laser sensors, natural sensors, mirrors, fit directions, profile) of the MORFEO-like system."""
    n = int(round(diameter / PITCH))
    mask = wfr.circular_mask(n + 1, obstruction=0.28)
    g = wfr.Geometry("fried", n + 1, mask=mask, pitch=PITCH)
    sensors = [
        wfr.ShackHartmann(g, oversample=2, source=s, noise=NOISE, rng=k)
        for k, s in enumerate(wfr.asterism(LASERS, LASER_RADIUS, altitude=LASER_ALTITUDE))
    ]
    tel = sensors[0].telescope
    natural = [
        wfr.TipTiltSensor(tel, s, noise=0.01, rng=50 + k, focus=True)
        for k, s in enumerate(wfr.asterism(TIP_TILT_STARS, TIP_TILT_RADIUS))
    ]
    mirrors = []
    for altitude, pitch in MIRRORS:
        reach = diameter / 2 + altitude * LASER_RADIUS / 206264.8
        mirrors.append(
            wfr.DeformableMirror(
                wfr.Geometry("fried", 2 * math.ceil(reach / pitch) + 3, pitch=pitch), coupling=0.2, altitude=altitude
            )
        )
    fit = [wfr.Source()] + [
        wfr.Source((FIT_RADIUS * math.cos(a), FIT_RADIUS * math.sin(a)))
        for a in np.linspace(0, 2 * math.pi, 8, endpoint=False)
    ]
    return sensors, natural, mirrors, fit, wfr.PROFILES["eso35"]


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--diameter", type=float, default=38.5, help="metres (default 38.5)")
    ap.add_argument("--method", default="cg", choices=("cg", "sparse"))
    ap.add_argument("--iterations", type=int, default=None, help="cg iterations a frame (default the library's)")
    ap.add_argument("--frames", type=int, default=5, help="open-loop frames timed (median)")
    ap.add_argument("--steps", type=int, default=6, help="closed-loop steps timed (0: none)")
    args = ap.parse_args(argv)
    sensors, natural, mirrors, fit, profile = build_system(args.diameter)
    reconstruction = profile.compress(RECON_LAYERS)
    start = time.perf_counter()
    tomo = wfr.Tomography(sensors, mirrors, r0=profile.r0, L0=profile.L0, profile=reconstruction, fit=fit,
                          method=args.method, iterations=args.iterations, laser_focus=False)  # fmt: skip
    low_order = wfr.LowOrder(natural, tomo)
    build = time.perf_counter() - start
    rss_build = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6
    high = sensors[0].geometry
    solver = f" ({tomo.iterations[1]} a frame, {tomo.iterations[0]} the first)" if args.method == "cg" else ""
    print(f"{args.diameter:g} m, {high.n - 1} x {high.n - 1} lenslets ({int(high.mask.sum())} corners valid), "
          f"{len(sensors)} laser and {len(natural)} natural sensors, {len(tomo.altitudes)} layers, "
          f"{tomo.n_nodes} nodes, "
          f"{sum(m.n_actuators for m in mirrors)} actuators, method {tomo.method}{solver}")  # fmt: skip
    print(f"build {build:.1f} s, peak memory {rss_build:.2f} GB")

    field = max(TIP_TILT_RADIUS, LASER_RADIUS) * 1.02
    steps = max(args.steps + 1, args.frames + 1)
    atm = wfr.FrozenFlow(sensors[0], r0=profile.r0, L0=profile.L0, layers=profile.layers(), rate=RATE, rng=1,
                         steps=steps, field=field)  # fmt: skip
    tomography_s, fit_s = [], []
    for k in range(args.frames + 1):  # the first from zero, the rest warm
        slopes = [s.measure(atm.screen(k, source=s.source)) for s in sensors]
        measured = [s.measure(atm.screen(k, source=s.source)) for s in natural]
        t0 = time.perf_counter()
        x = tomo.estimate(slopes)
        t1 = time.perf_counter()
        commands = np.concatenate([c[m.geometry.mask] for m, c in zip(mirrors, tomo.commands(x), strict=True)])
        low_order.remove(commands)
        low_order.estimate(measured)
        t2 = time.perf_counter()
        if k:
            tomography_s.append(t1 - t0)
            fit_s.append(t2 - t1)
    total = np.median(np.add(tomography_s, fit_s)) * 1e3
    print(f"frame {total:.0f} ms (median of {args.frames}): tomography {np.median(tomography_s) * 1e3:.0f} ms, "
          f"fit and low order {np.median(fit_s) * 1e3:.0f} ms")  # fmt: skip
    if args.steps:
        loop = wfr.Loop(atm, sensors, tomo, mirrors, gain=0.5, delay=2, science=[wfr.Source()], natural=natural)
        # A run starts from zero (the first estimate takes the cold iterations): the steps after the
        # first are the difference of a run of ``steps`` and a run of one.
        start = time.perf_counter()
        loop.run(1, progress=False)
        one = time.perf_counter() - start
        start = time.perf_counter()
        result = loop.run(args.steps + 1, progress=False)
        per_step = (time.perf_counter() - start - one) / args.steps
        parts = ", ".join(f"{k} {v / (args.steps + 1) * 1e3:.0f} ms" for k, v in result.timing.items())
        print(f"closed-loop step {per_step * 1e3:.0f} ms (after the first, mean of {args.steps}; per step with the "
              f"first: {parts}); on-axis residual {result.residual_nm[-1, 0]:.0f} nm at the last step")  # fmt: skip
    print(f"peak memory {resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6:.2f} GB")


if __name__ == "__main__":
    main()
