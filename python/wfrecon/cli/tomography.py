"""`wfrecon tomography`: one 8 m telescope in SCAO, GLAO, LTAO and MCAO over a field."""

from __future__ import annotations

from .common import UsageError, add_run_options, positive_int, run_report

MODES = ("SCAO", "GLAO", "LTAO", "MCAO")  # as wfrecon.studies.tomography.MODES (not imported: --help stays fast)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "tomography",
        help="SCAO, GLAO, LTAO and MCAO on one 8 m telescope over a field (strehl_maps.png, sweep.png, summary.md)",
        description="An 8 m telescope with 16 x 16 Fried lenslets (0.5 m, geometric, 0.2 rad/m of noise), the "
        "Mauna Kea 13N median profile (7 layers, r0 0.186 m, L0 30 m) reconstructed on 4 layers by sparse "
        'minimum-variance tomography (wfrecon.Tomography), 4 sodium laser stars at 90 km on a 30" ring (one '
        "natural star for SCAO), mirrors at 0 km (and 11 km for MCAO). Residual (tip/tilt removed, nm) and Strehl "
        'at 1.65 um (Marechal) on a 7 x 7 grid over +-30", over independent frozen atmospheres (no servo lag); '
        'sweeps over 3-6 stars and 15-45" rings. Writes results.csv (resumable), meta.json, strehl_maps.png, '
        "sweep.png and summary.md (under a minute on 2 cores at the defaults).",
    )
    p.add_argument("--trials", type=positive_int, default=8, help="independent atmospheres per case (default 8)")
    p.add_argument(
        "--modes", default=",".join(MODES), help=f"comma-separated modes, of {','.join(MODES)} (default all)"
    )
    p.add_argument("--no-sweep", action="store_true", help='only the 4-star, 30" case of each mode')
    add_run_options(p, "results/tomography", trials=False)


def run(args) -> None:
    from ..studies.tomography import run_tomography_study

    modes = tuple(m.strip().upper() for m in args.modes.split(",") if m.strip())
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        raise UsageError(f"--modes: expected some of {','.join(MODES)}, got {args.modes!r}")
    run_report(run_tomography_study, args, trials=args.trials, modes=modes, sweep=not args.no_sweep)
