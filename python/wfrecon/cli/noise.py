"""`wfrecon noise`: optimal reconstruction on noisy and aliased slopes."""

from __future__ import annotations

from .common import add_run_options, run_report


def add_parser(sub) -> None:
    p = sub.add_parser(
        "noise",
        help="optimal reconstruction on noisy and aliased slopes (noise.png, aliasing.png, mismatch.png, summary.md)",
        description="Least squares, Fourier, Wiener and MAP (lenslet and point models, dense and sparse) on von "
        "Karman screens (L0 = 25 m, N = 16, pitch 0.15 m): residual rms and Strehl against slope noise "
        "(0-8 rad per pitch) at pitch = r0, against pitch/r0 (0.5-2.5) without noise, and MAP/Wiener built "
        "for r0 = 0.15 m applied to screens of 0.5-2 times that r0, with and without estimate_turbulence "
        "supplying r0, L0 and the noise. Writes results.csv, mismatch.csv, estimates.csv, meta.json, "
        "noise.png, aliasing.png, mismatch.png, estimate.png and summary.md (about 15 s on 2 cores at the defaults).",
    )
    add_run_options(p, "results/noise")


def run(args) -> None:
    from ..studies.noise import run_noise

    run_report(run_noise, args, extra_files="mismatch.csv, estimates.csv, ")
