"""`wfrecon adaptive`: a reconstructor that follows r0 against fixed and oracle ones."""

from __future__ import annotations

from .common import add_run_options, int_at_least, positive_int, run_report


def add_parser(sub) -> None:
    p = sub.add_parser(
        "adaptive",
        help="a reconstructor that follows r0 against fixed and oracle ones (adaptive.png, summary.md)",
        description="16 x 16 Fried lenslets (pitch 0.15 m, 1 rad of slope noise per pitch), one frozen-flow "
        "layer at 500 Hz whose r0 wanders over 0.08-0.20 m (a log-normal walk, 3 s correlation time); each "
        "frame reconstructed by sparse lenslet-aware MAPs fixed at the median r0, adaptive (TurbulenceTracker: "
        "500 frames, noise from consecutive frames; re-tuned every 100 frames when r0 or the noise moved 5 %) and "
        "an oracle told the true r0. Writes seed_K.npz (resumable), results.csv, meta.json, adaptive.png and "
        "summary.md (about 15 s on 2 cores at the defaults).",
    )
    p.add_argument("--seeds", type=positive_int, default=2, help="atmospheres (default 2)")
    p.add_argument("--steps", type=int_at_least(601), default=5000, help="frames per atmosphere (default 5000, 10 s)")
    add_run_options(p, "results/adaptive", trials=False)


def run(args) -> None:
    from ..studies.adaptive import run_adaptive_study

    run_report(run_adaptive_study, args, extra_files="seed_K.npz, ", seeds=args.seeds, steps=args.steps)
