"""The loop's physics checks, measured: the mirror's fitting-error coefficient and the servo-lag
error's growth with the wind.

    python benches/loop_physics.py [--seeds 2]

1. Fitting: sigma² = kappa (d / r0)^(5/3) for the mirror's least-squares fit alone
   (``Loop(mode="fitting")``), Kolmogorov, 24 x 24 actuators at d = 0.25 m, r0 = 0.1 m, scored
   two pitches inside the actuators; per coupling.
2. Servo lag: the temporal error, the residual of the loop (gain g, delay 2) minus that of the
   lag-free loop (gain 1, delay 0: each frame corrected by its own measurement) on the same
   moving atmosphere, against the wind; its log-log slope (theory for an integrator far from the
   spatial cut-off: 5/3).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

import wfrecon as wfr
from wfrecon.studies import loop as ls

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from test_loop import fitting_coefficient  # noqa: E402  (the test's own measurement)


def kappa(coupling: float, seeds: int) -> float:
    return fitting_coefficient(coupling, 6 * seeds)


def servo(gain: float, winds, seeds: int, steps: int = 600) -> np.ndarray:
    g, sensor, dm, im = ls.system_parts(None)
    rec = wfr.Linear.from_interaction_matrix(im, g)
    pupil = ls.scoring_pupil(sensor)
    out = np.zeros(len(winds))
    for seed in range(seeds):
        for i, v in enumerate(winds):
            atm = wfr.FrozenFlow(sensor, r0=0.15, L0=25.0, layers=[(1.0, v, 0.3)], rate=1000.0, rng=seed, steps=steps)
            lag = wfr.Loop(atm, sensor, rec, dm, gain=gain, delay=2, pupil=pupil).run(steps, progress=False)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # gain 1 at delay 0 is the lag-free limit
                now = wfr.Loop(atm, sensor, rec, dm, gain=1.0, delay=0, pupil=pupil).run(steps, progress=False)
            out[i] += (np.mean(lag.residual[200:] ** 2) - np.mean(now.residual[200:] ** 2)) / seeds
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args(argv)
    print("| coupling | kappa |\n|---|---|")
    for coupling in (0.15, 0.25, 0.35):
        print(f"| {coupling} | {kappa(coupling, args.seeds):.3f} |", flush=True)
    print("\n| gain | winds (m/s) | servo-lag variance (rad²) | log-log slope |\n|---|---|---|---|")
    slow, fast = (2.5, 5.0, 10.0, 15.0, 25.0), (5.0, 10.0, 20.0, 35.0, 50.0)
    for gain, winds in ((0.5, slow), (0.2, slow), (0.03, fast)):
        variance = servo(gain, winds, args.seeds)
        slope = np.polyfit(np.log(winds), np.log(variance), 1)[0]
        cells = [", ".join(f"{w:g}" for w in winds), ", ".join(f"{v:.3g}" for v in variance), f"{slope:.2f}"]
        print(f"| {gain} | " + " | ".join(cells) + " |", flush=True)


if __name__ == "__main__":
    main()
