"""The sparse lenslet-aware MAP against the dense one on the scale issue's pupil (N = 33,
obstruction 0.14, pitch = r0 = 0.15 m, L0 = 25 m, 30 von Kármán screens through the sensor,
white slope noise 0, 1, 4 rad per pitch): residual rms (rad), and relative to least squares.

    python benches/lattice_accuracy.py          (the docs' "which reconstructor when" rows)
"""

import sys
from pathlib import Path

import wfrecon as wfr

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from test_optimal import maps  # noqa: E402  (the tests' own set-up)
from test_scale import pupil_residuals  # noqa: E402


def main():
    print("| geometry | noise (rad/pitch) | least squares | dense lenslet MAP | sparse lattice MAP (q = 2) | "
          "sparse point MAP | lattice / dense |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for kind in ["fried", "southwell"]:
        g = wfr.Geometry(kind, 33, mask=wfr.circular_mask(33, obstruction=0.14), pitch=0.15)
        for noise in [0.0, 1.0, 4.0]:
            recs = maps(g, noise, dense=(True, "dense"), lattice=(True, "sparse"), point=(False, "sparse"))
            v = pupil_residuals(kind, recs, noise)
            cells = " | ".join(f"{v[k]:.3f} ({v[k] / v['lsq']:.2f})" for k in ["dense", "lattice", "point"])
            print(f"| {kind} | {noise:g} | {v['lsq']:.3f} | {cells} | {v['lattice'] / v['dense']:.3f} |", flush=True)


if __name__ == "__main__":
    main()
