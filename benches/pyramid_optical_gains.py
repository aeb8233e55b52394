"""The pyramid's optical gains, and the loop with and without their compensation.

    python benches/pyramid_optical_gains.py [--lenslets 20] [--steps 800] [--seeds 2]

An 8 m pupil, a pyramid of ``--lenslets`` lenslets (4 x 4 pupil samples each) sensing at 800 nm (I
band, where pyramids usually work), a Gaussian DM in the Fried geometry (coupling 0.35), one layer at
15 m/s, 1 kHz, an integrator of gain 0.5 and delay 2 on the truncated SVD of the interaction matrix
(cut-off 1e-2); r0 is given at 500 nm (the loop takes the turbulence as the sensor's 800 nm star
sees it). For each configuration (seeing, modulation,
wind): the plain loop (its residual screens kept), the optical gains measured about them
(``OpticalGains``: random modal probes), the loop with the compensated command matrix (each mode
divided by its optical gain, the boost bounded for stability), the gains re-measured about that
loop's residual and the loop run again; and the mirror's fit alone (the floor). Scores: the
residual's rms over the pupil in nm after the first 200 steps, over ``--seeds`` atmospheres.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import wfrecon as wfr

DIAMETER, OVERSAMPLE, GAIN, DELAY, CUTOFF, SKIP = 8.0, 4, 0.5, 2, 1e-2, 200
WAVELENGTH, WIND = 800e-9, 15.0
#: (r0 at 500 nm in m, modulation in lambda/D): good seeing, low modulation, bad seeing.
CONFIGURATIONS = ((0.15, 3.0), (0.15, 1.0), (0.10, 2.0), (0.08, 3.0))


def system(lenslets: int, modulation: float):
    q = OVERSAMPLE
    telescope = wfr.Telescope(DIAMETER, lattice_size=(lenslets + 1) * q + 1, pixel_scale=DIAMETER / lenslets / q)
    lit = wfr.lit_lenslets(telescope, lenslets, q, q // 2)
    g = wfr.Geometry("fried", lenslets + 1, mask=wfr.phase_mask("fried", lit), pitch=DIAMETER / lenslets)
    sensor = wfr.Pyramid(g, q, modulation=modulation, telescope=telescope, source=wfr.Source(wavelength=WAVELENGTH))
    dm = wfr.DeformableMirror(g, influence="gaussian", coupling=0.35)
    size = sensor.lattice_size
    yy, xx = np.mgrid[:size, :size]
    centre = (size - 1) / 2
    pupil = (yy - centre) ** 2 + (xx - centre) ** 2 <= (DIAMETER / 2 / telescope.pixel_scale) ** 2
    return sensor, dm, wfr.interaction_matrix(sensor, dm), pupil


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lenslets", type=int, default=20)
    ap.add_argument("--steps", type=int, default=800)
    ap.add_argument("--seeds", type=int, default=2)
    args = ap.parse_args(argv)
    steps = args.steps
    print(f"{args.lenslets} x {args.lenslets} pyramid on {DIAMETER:g} m sensing at {WAVELENGTH * 1e9:.0f} nm, {WIND:g} "
          f"m/s, gain {GAIN}, delay {DELAY}, TSVD cut-off {CUTOFF:g}, {args.seeds} x {steps} steps; residual rms after "
          f"{SKIP} steps (nm)\n")  # fmt: skip
    print("| r0 at 500 nm (m) | modulation (lambda/D) | plain | median OG | compensated | OG again | compensated "
          "again | fit alone |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    started = time.perf_counter()
    for r0, modulation in CONFIGURATIONS:
        sensor, dm, im, pupil = system(args.lenslets, modulation)
        size = sensor.lattice_size
        plain_rec = wfr.control.OpticalGains(sensor, dm, im, np.zeros((size, size)), cutoff=CUTOFF).reconstructor(
            GAIN, DELAY, compensate=False
        )
        scores: dict[str, list[float]] = {}
        for seed in range(args.seeds):
            atm = wfr.FrozenFlow(sensor, r0=r0, L0=25.0, layers=[(1.0, WIND, 0.0)], rate=1000.0, rng=seed, steps=steps)

            def run(rec, **kw):
                return wfr.Loop(atm, sensor, rec, dm, gain=GAIN, delay=DELAY, pupil=pupil).run(steps, **kw)  # noqa: B023

            def score(result) -> float:
                return float(np.mean(result.residual_nm[SKIP:] ** 2))

            plain = run(plain_rec, screens=True)
            og = wfr.control.OpticalGains(sensor, dm, im, plain.screens[SKIP // 10 :], cutoff=CUTOFF, rng=seed)
            compensated = run(og.reconstructor(GAIN, DELAY), screens=True)
            again = wfr.control.OpticalGains(sensor, dm, im, compensated.screens[SKIP // 10 :], cutoff=CUTOFF, rng=seed)
            second = run(again.reconstructor(GAIN, DELAY))
            floor = wfr.Loop(atm, sensor, None, dm, mode="fitting", pupil=pupil).run(steps)
            for name, value in (("plain", score(plain)), ("og", float(np.median(og.gains))),
                                ("compensated", score(compensated)), ("og2", float(np.median(again.gains))),
                                ("second", score(second)), ("floor", score(floor))):  # fmt: skip
                scores.setdefault(name, []).append(value)
        nm = {k: float(np.sqrt(np.mean(v))) for k, v in scores.items() if k not in ("og", "og2")}
        print(f"| {r0:g} | {modulation:g} | {nm['plain']:.1f} | {np.mean(scores['og']):.2f} | "
              f"{nm['compensated']:.1f} | {np.mean(scores['og2']):.2f} | {nm['second']:.1f} | "
              f"{nm['floor']:.1f} |")  # fmt: skip
    print(f"\n{time.perf_counter() - started:.0f} s")


if __name__ == "__main__":
    main()
