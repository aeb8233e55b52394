"""`wfrecon paper`: the paper's Monte Carlo study, Figs. 3-6 and a summary."""

from __future__ import annotations

from .common import add_run_options, run_report


def add_parser(sub) -> None:
    p = sub.add_parser(
        "paper",
        help="reproduce the paper's Figs. 3-6 (results.csv, fig3..6.png, summary.md)",
        description="Reproduce Roopashree, Vyas & Prasad's Monte Carlo study: least squares and Fourier "
        "(periodic and extension) in the three geometries against N = 2..30 at M = 12, and "
        "Fourier at N = 20 against M. Writes results.csv, meta.json, fig3.png..fig6.png and summary.md.",
    )
    add_run_options(p, "results/paper")


def run(args) -> None:
    from ..studies.paper import run_paper

    run_report(run_paper, args)
