"""`wfrecon loop`: the closed loop with every controller against gain, photons and wind; or, with
``--system FILE``, the loop of the system a file describes."""

from __future__ import annotations

from pathlib import Path

from ..reconstruction.registry import RECONSTRUCTORS
from ..studies.loop import CONTROLLERS
from .common import (
    UsageError,
    add_run_options,
    check_writable,
    int_at_least,
    name_list,
    positive_int,
    run_report,
    study_errors,
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "loop",
        help="the closed loop with every reconstructor against gain, photons and wind (loop.png, summary.md)",
        description="An 8 m SCAO loop (20 x 20 Fried lenslets, Gaussian DM of 21 x 21 actuators, r0 0.15 m at "
        "500 nm, L0 25 m, one frozen-flow layer, 1 kHz, delay 2) with least squares, Fourier, Wiener, MAP and "
        "CuReD (each followed by the mirror fit) and the interaction-matrix TSVD: residual and H-band Strehl "
        "against the integrator gain (0.1-0.8), photons per lenslet (3-1000, diffractive sensor) and wind "
        "(5-40 m/s). Writes results.csv (one row per run, resumable), meta.json, timeseries.csv, psf.npz, "
        "loop.png, strehl_time.png, psf.png and summary.md (about 2 minutes on 2 cores at the defaults). "
        "With --system FILE (TOML, or a P3/TIPTOP .ini: see wfrecon.io.system_file), the system the file "
        "describes runs its own controller instead, --seeds atmospheres of --steps frames (default the file's): "
        "results.csv, timeseries.csv, loop.png and summary.md. A TOML file with a [tomography] section is a "
        "tomographic system (wfrecon.io.tomography_file: guide stars, mirrors at altitudes; scored in its first "
        "science direction).",
    )
    p.add_argument(
        "--system",
        type=Path,
        default=None,
        metavar="FILE",
        help="run the system described in FILE (.toml or a P3/TIPTOP .ini) instead of the built-in scans",
    )
    p.add_argument("--seeds", type=positive_int, default=2, help="atmospheres per point (default 2)")
    p.add_argument(
        "--steps",
        type=int_at_least(101),
        default=None,
        help="frames per run (default 500, 0.5 s; --system: the file's)",
    )
    p.add_argument(
        "--controllers",
        type=name_list(RECONSTRUCTORS),
        default=None,
        help=f"comma-separated registry names, some of {','.join(RECONSTRUCTORS)} (default {','.join(CONTROLLERS)})",
    )
    p.add_argument(
        "--knobs",
        type=name_list(("gain", "photons", "wind")),
        default=None,
        help="comma-separated scans, some of gain,photons,wind (default all)",
    )
    add_run_options(p, "results/loop", trials=False)


def run(args) -> None:
    if args.system is not None:
        return run_system(args)
    from ..studies.loop import run_loop_study

    run_report(
        run_loop_study,
        args,
        extra_files="timeseries.csv, psf.npz, ",
        seeds=args.seeds,
        steps=500 if args.steps is None else args.steps,
        controllers=CONTROLLERS if args.controllers is None else args.controllers,
        knobs=("gain", "photons", "wind") if args.knobs is None else args.knobs,
    )


def run_system(args) -> None:
    """``--system FILE``: the file's loop (``wfrecon.studies.system_loop``)."""
    from ..studies.system_loop import run_system_study

    given = [f"--{name}" for name in ("controllers", "knobs", "dask") if getattr(args, name) is not None]
    if args.workers is not None:
        given.append("--workers")
    if given:
        raise UsageError(f"{given[0]}: the built-in scans' option; --system runs the file's own controller")
    if not args.system.is_file():
        raise UsageError(f"--system {args.system}: no such file (a .toml or a P3/TIPTOP .ini)")
    check_writable(args.out, folder=True)
    try:
        result = run_system_study(
            args.system, args.out, seeds=args.seeds, steps=args.steps, resume=args.resume, progress=not args.no_progress
        )
    except study_errors() as e:
        raise UsageError(str(e)) from None
    print(result["system"].describe())
    print(
        f"wrote results.csv, timeseries.csv, {', '.join(p.name for p in result['figures'])} and "
        f"{result['summary'].name} in {args.out} ({result['seconds']:.1f} s)"
    )
