"""Optimised modal gains (Poyneer & Véran 2005, wfrecon.modal) against the best single gain.

    python benches/modal_gains.py [--photons 3,10,1000] [--steps 2000]

The loop of ``wfrecon loop`` (20 x 20 Fried lenslets, 8 m, Gaussian DM, r0 0.15 m, 10 m/s,
1 kHz, delay 2) with the diffractive sensor at each flux and the Fourier reconstructor
(extension boundary) followed by the mirror fit. Per flux: the sensor's optical gain
(``modal.optical_gain``), closed-loop telemetry at gain 0.3 on one atmosphere, the per-frequency
gains from it, then on another atmosphere the residual with those gains against a scan of single
gains (0.3-1.0); the score is the residual variance after 100 frames.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

import wfrecon as wfr
from wfrecon.control.modal import ModalGains, optical_gain, optimize_modal_gains
from wfrecon.studies import loop as ls

SINGLE = (0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0)
TELEMETRY_GAIN = 0.3


def run(system, reconstructor, gain: float, seed: int, telemetry: bool = False):
    """One closed-loop run of ``system`` = (sensor, dm, pupil, steps) on atmosphere ``seed``."""
    sensor, dm, pupil, steps = system
    atm = wfr.FrozenFlow(sensor, r0=ls.R0, L0=ls.L0, layers=[(1.0, 10.0, 0.0)], rate=1000.0, rng=seed, steps=steps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        loop = wfr.Loop(atm, sensor, reconstructor, dm, gain=gain, delay=2, pupil=pupil)
        return loop.run(steps, telemetry=telemetry, progress=False)


def variance(result) -> float:
    return float(np.mean(result.residual_nm[100:] ** 2))


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--photons", default="3,10,1000")
    ap.add_argument("--steps", type=int, default=2000)
    args = ap.parse_args(argv)
    print("| photons | optical gain | modal gains (nm) | best single gain | its residual (nm) | variance ratio |")
    print("|---|---|---|---|---|---|")
    for photons in (float(p) for p in args.photons.split(",")):
        g, sensor, dm, _ = ls.system_parts(photons)
        rec = wfr.Fourier(g, boundary="extension")
        pupil = ls.scoring_pupil(sensor)

        system = (sensor, dm, pupil, args.steps)

        gamma = optical_gain(sensor)
        telemetry = run(system, rec, TELEMETRY_GAIN, 100, telemetry=True)
        gains = optimize_modal_gains(telemetry.slopes, rec, gain=TELEMETRY_GAIN, delay=2, optical_gain=gamma)

        modal = variance(run(system, ModalGains(rec, gains, TELEMETRY_GAIN), TELEMETRY_GAIN, 7))
        scan = {gain: variance(run(system, rec, gain, 7)) for gain in SINGLE}
        best = min(scan, key=scan.get)
        print(f"| {photons:g} | {gamma:.3f} | {np.sqrt(modal):.1f} | {best:g} | {np.sqrt(scan[best]):.1f} | "
              f"{modal / scan[best]:.3f} |", flush=True)  # fmt: skip


if __name__ == "__main__":
    main()
