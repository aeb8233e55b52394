"""The adaptive MAP in the closed loop, after a step in r0: is tracking r0 worth anything?

    python benches/adaptive_step.py [--seeds 2] [--steps 1500]

The loop of ``wfrecon loop`` (8 m, 20 x 20 Fried lenslets, Gaussian mirror, 1 kHz, delay 2,
gain 0.5) with the geometric sensor and ``NOISE`` rad/m of white slope noise; r0 is 0.15 m for
the first ``STEP_AT`` frames and 0.08 m after (FrozenFlow(seeing=...), one 10 m/s layer). Three
dense lenslet MAPs, each followed by the mirror's fit:

* fixed: built for r0 = 0.15 m (right before the step, wrong after);
* adaptive: ``Adaptive`` with a ``TurbulenceTracker`` (window 200 frames, noise from consecutive
  frames) fed the pseudo-open-loop slopes, rebuilt when r0 or the noise moves by 5 %;
* oracle: built for r0 = 0.08 m (the truth after the step).

Each runs under the two control laws of ``wfrecon.Loop``: the integrator (the reconstructor
sees the residual's slopes, whose statistics are not the turbulence's) and pseudo-open-loop
control (it sees s + IM c, the turbulence's). Scored from ``SETTLE`` frames after the step (the
tracker's window refilled). Prints the residuals (nm) and their ratio to the oracle's.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

import wfrecon as wfr
from wfrecon.studies import loop as ls

NOISE = 8.0  # rad per metre of white slope noise (3.2 rad per pitch)
R0_BEFORE, R0_AFTER = 0.15, 0.08  # metres
STEP_AT, SETTLE = 500, 300  # frames


def run(seeds: int, steps: int) -> dict:
    g = ls.system_geometry()
    dm = wfr.DeformableMirror(g, influence="gaussian", coupling=0.35)
    seeing = np.where(np.arange(steps) < STEP_AT, R0_BEFORE, R0_AFTER)

    def build(r0, noise):
        return wfr.MAP(g, r0=r0, L0=ls.L0, noise=noise, aliasing=True, method="dense")

    fixed, oracle = build(R0_BEFORE, NOISE), build(R0_AFTER, NOISE)
    out: dict = {}
    for control in ("integrator", "polc"):
        for seed in range(seeds):
            sensor = wfr.ShackHartmann(g, ls.OVERSAMPLE, noise=NOISE, rng=1000 + seed)
            rng = np.random.default_rng(seed)
            atm = wfr.FrozenFlow(sensor, r0=R0_BEFORE, L0=ls.L0, layers=[(1.0, 10.0, 0.3)], rate=ls.RATE, rng=rng,
                                 steps=steps, seeing=seeing)  # fmt: skip
            tracker = wfr.TurbulenceTracker(g, window=200, L0=ls.L0, noise="temporal")
            adaptive = wfr.Adaptive(build, g, r0=R0_BEFORE, noise=NOISE, tracker=tracker)
            im = wfr.interaction_matrix(sensor, dm)
            for name, rec in (("fixed", fixed), ("adaptive", adaptive), ("oracle", oracle)):
                sensor = wfr.ShackHartmann(g, ls.OVERSAMPLE, noise=NOISE, rng=1000 + seed)  # the same noise draws
                loop = wfr.Loop(atm, sensor, rec, dm, gain=ls.BASE_GAIN, delay=ls.DELAY, control=control,
                                interaction=im, pupil=ls.scoring_pupil(sensor))  # fmt: skip
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    result = loop.run(steps, progress=False)
                scored = result.residual_nm[STEP_AT + SETTLE :]
                out.setdefault((control, name), []).append(float(np.mean(scored**2)))
                if name == "adaptive":
                    out.setdefault((control, "history"), []).append(list(adaptive.history))
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--steps", type=int, default=1500)
    args = parser.parse_args(argv)
    out = run(args.seeds, args.steps)
    print(f"r0 {R0_BEFORE} -> {R0_AFTER} m at frame {STEP_AT}; scored frames {STEP_AT + SETTLE}-{args.steps}, "
          f"{args.seeds} seeds; {NOISE} rad/m of slope noise")  # fmt: skip
    print(f"{'control':12s} {'fixed nm':>9s} {'adaptive':>9s} {'oracle':>9s}  adaptive/oracle  fixed/oracle")
    for control in ("integrator", "polc"):
        nm = {k: float(np.sqrt(np.mean(out[(control, k)]))) for k in ("fixed", "adaptive", "oracle")}
        print(f"{control:12s} {nm['fixed']:9.1f} {nm['adaptive']:9.1f} {nm['oracle']:9.1f}  "
              f"{nm['adaptive'] / nm['oracle']:15.4f}  {nm['fixed'] / nm['oracle']:12.4f}")  # fmt: skip
        last = [h[-1] for h in out[(control, "history")]]
        print(f"{'':12s} adaptive's last rebuild (frame, r0 m, noise rad/m): {last}")


if __name__ == "__main__":
    main()
