"""`wfrecon loop`: the closed loop with every controller against gain, photons and wind."""

from __future__ import annotations

from ..reconstruction.registry import RECONSTRUCTORS
from ..studies.loop import CONTROLLERS
from .common import add_run_options, int_at_least, name_list, positive_int, run_report


def add_parser(sub) -> None:
    p = sub.add_parser(
        "loop",
        help="the closed loop with every reconstructor against gain, photons and wind (loop.png, summary.md)",
        description="An 8 m SCAO loop (20 x 20 Fried lenslets, Gaussian DM of 21 x 21 actuators, r0 0.15 m at "
        "500 nm, L0 25 m, one frozen-flow layer, 1 kHz, delay 2) with least squares, Fourier, Wiener, MAP and "
        "CuReD (each followed by the mirror fit) and the interaction-matrix TSVD: residual and H-band Strehl "
        "against the integrator gain (0.1-0.8), photons per lenslet (3-1000, diffractive sensor) and wind "
        "(5-40 m/s). Writes results.csv (one row per run, resumable), meta.json, timeseries.csv, psf.npz, "
        "loop.png, strehl_time.png, psf.png and summary.md (about 2 minutes on 2 cores at the defaults).",
    )
    p.add_argument("--seeds", type=positive_int, default=2, help="atmospheres per point (default 2)")
    p.add_argument("--steps", type=int_at_least(101), default=500, help="frames per run (default 500, 0.5 s)")
    p.add_argument(
        "--controllers",
        type=name_list(RECONSTRUCTORS),
        default=CONTROLLERS,
        help=f"comma-separated registry names, some of {','.join(RECONSTRUCTORS)} (default {','.join(CONTROLLERS)})",
    )
    p.add_argument(
        "--knobs",
        type=name_list(("gain", "photons", "wind")),
        default=("gain", "photons", "wind"),
        help="comma-separated scans, some of gain,photons,wind (default all)",
    )
    add_run_options(p, "results/loop", trials=False)


def run(args) -> None:
    from ..studies.loop import run_loop_study

    run_report(
        run_loop_study,
        args,
        extra_files="timeseries.csv, psf.npz, ",
        seeds=args.seeds,
        steps=args.steps,
        controllers=args.controllers,
        knobs=args.knobs,
    )
