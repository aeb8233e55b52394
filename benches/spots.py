"""Diffractive against geometric Shack-Hartmann slopes, and the README's frame figure.

    python benches/spots.py [--screens 10] [--figure docs/spots.png]

Prints, for Southwell and Fried lenslets, noiseless spots and von Kármán screens (L0 = 20 m),
the correlation and gain (least-squares slope of diffractive on geometric) of the slopes
against d/r0, the screen cells per lenslet q (oversample), the pixels per lenslet p and the
sampling (pixels per lambda/d): where the two sensors agree and where they part. Then draws
one frame of spots, its centroids and the phase reconstructed from it beside the truth.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

import wfrecon as wfr
from wfrecon.atmosphere.screens import von_karman

PITCH = 0.1  # metres
CASES = [  # (q, p, sampling)
    (8, 16, 2.0),
    (16, 16, 2.0),
    (16, 32, 2.0),
    (8, 8, 1.0),
    (8, 4, 0.5),
]


def compare(kind: str, d_over_r0: float, q: int, p: int, sampling: float, screens: int, n: int = 16):
    g = wfr.Geometry(kind, n, pitch=PITCH)
    geometric = wfr.ShackHartmann(g, oversample=q)
    diffractive = wfr.ShackHartmann(g, oversample=q, optics="diffractive", lenslet_pixels=p, sampling=sampling)
    s = geometric.lattice_size
    stack = np.stack(
        [von_karman(s, pixel_scale=PITCH / q, r0=PITCH / d_over_r0, L0=20.0, rng=k) for k in range(screens)]
    )
    a = np.concatenate([v.ravel() for v in geometric.slopes(stack)])
    b = np.concatenate([v.ravel() for v in diffractive.slopes(stack)])
    return float(np.corrcoef(a, b)[0, 1]), float(a @ b / (a @ a))


def table(screens: int) -> None:
    print(f"Diffractive vs geometric slopes, N = 16, {screens} screens each, noiseless; corr / gain\n")
    ratios = (0.25, 0.5, 1.0, 2.0, 4.0)
    print("| geometry | q | p | sampling | " + " | ".join(f"d/r0 = {r:g}" for r in ratios) + " |")
    print("|---|---|---|---|" + "---|" * len(ratios))
    for kind in ("southwell", "fried"):
        for q, p, sampling in CASES:
            cells = [compare(kind, r, q, p, sampling, screens) for r in ratios]
            print(
                f"| {kind} | {q} | {p} | {sampling:g} | " + " | ".join(f"{c:.3f} / {g:.3f}" for c, g in cells) + " |",
                flush=True,
            )


def figure(path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n, q, p = 16, 8, 8
    g = wfr.Geometry("southwell", n, mask=wfr.circular_mask(n), pitch=PITCH)
    sensor = wfr.ShackHartmann(
        g, oversample=q, optics="diffractive", lenslet_pixels=p, sampling=2.0, photons=500.0, read_noise=1.0, rng=3
    )
    screen = von_karman(sensor.lattice_size, pixel_scale=PITCH / q, r0=0.1, L0=20.0, rng=5)
    frame = sensor.images(screen)
    with warnings.catch_warnings():  # the dark corners outside the pupil
        warnings.simplefilter("ignore", RuntimeWarning)
        cx, cy = wfr.centroids(frame, p)
    scale = 2 * np.pi / (PITCH * sensor.sampling)
    phase = wfr.LeastSquares(g).reconstruct(cx * scale, cy * scale)
    truth = sensor.truth(screen)
    truth = np.where(g.mask, truth - truth[g.mask].mean(), np.nan)
    fig, axes = plt.subplots(1, 4, figsize=(17, 4.2))
    shown = axes[0].imshow(frame, origin="lower", cmap="gray", interpolation="nearest")
    axes[0].set_title(f"frame: {n}² lenslets of {p}² px, 500 photons")
    fig.colorbar(shown, ax=axes[0], label="photo-electrons")
    c = (np.arange(n) + 0.5) * p - 0.5
    valid = g.mask  # Southwell: lenslets = phase points
    axes[1].imshow(frame, origin="lower", cmap="gray", interpolation="nearest")
    yy, xx = np.meshgrid(c, c, indexing="ij")
    axes[1].quiver(
        xx[valid], yy[valid], cx[valid], cy[valid], color="tab:red", angles="xy", scale_units="xy", scale=0.25
    )
    axes[1].set_title("cog centroids of the pupil's lenslets (x4)")
    lim = np.nanmax(np.abs(truth))
    for ax, image, name in (
        (axes[2], phase, f"least squares: residual {np.nanstd(phase - truth):.2f} rad rms"),
        (axes[3], truth, f"truth: {np.nanstd(truth):.2f} rad rms"),
    ):
        shown = ax.imshow(image, origin="lower", cmap="RdBu_r", vmin=-lim, vmax=lim)
        ax.set_title(name)
        fig.colorbar(shown, ax=ax, label="phase (rad)")
    for ax in axes:
        ax.set_xlabel("x (column)")
        ax.set_ylabel("y (row)")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    print(f"wrote {path}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--screens", type=int, default=10)
    ap.add_argument("--figure", default="docs/spots.png")
    ap.add_argument("--no-table", action="store_true")
    args = ap.parse_args()
    if not args.no_table:
        table(args.screens)
    figure(args.figure)


if __name__ == "__main__":
    main()
