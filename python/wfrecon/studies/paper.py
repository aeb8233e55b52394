"""`wfrecon paper`: the paper's Monte Carlo study (Figs. 3-6) and a summary beside its numbers.

* Fig. 3: least squares, three geometries, correlation against N = 2..30 at M = 12.
* Fig. 4: Fourier likewise, the paper's periodic boundary and our default (extension).
* Fig. 5: Fourier at N = 20 against M.
* Fig. 6: the best least squares against the best Fourier (the paper compared Southwell
  least squares with Hudgin Fourier); "best" is read from this run: the geometry with the
  highest mean correlation over N, for least squares and for extension Fourier.

Every number the summary states is computed from results.csv (tests check them).
"""

from __future__ import annotations

import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from .sweep import GEOMETRIES, Sweep, read_results, run_study

PAPER_M = 12
PAPER_N_RANGE = tuple(range(2, 31))
FIG5_N = 20
FIG5_M = tuple(range(2, 31, 2))
BOUNDARIES = ("periodic", "extension")
PAPER_METHODS = ("lsq", "fourier")

# What the paper's text quotes (its conclusions), for the summary.
PAPER_QUOTES = [
    ("lsq", "southwell", "", "~85 %"),
    ("lsq", "fried", "", "~75 %"),
    ("lsq", "hudgin", "", "~75 %"),
    ("fourier", "hudgin", "periodic", "~78 %"),
    ("fourier", "southwell", "periodic", "~79 %"),
]


def sweeps(trials: int) -> list[Sweep]:
    return [
        Sweep(methods=PAPER_METHODS, boundaries=BOUNDARIES, n=PAPER_N_RANGE, m=(PAPER_M,), trials=trials),
        Sweep(methods=("fourier",), boundaries=BOUNDARIES, n=(FIG5_N,), m=FIG5_M, trials=trials),
    ]


def aggregate(rows: list[dict]) -> dict:
    """(method, geometry, boundary, n, m) -> (mean, std, count) of the correlation."""
    groups = defaultdict(list)
    for r in rows:
        groups[(r["method"], r["geometry"], r["boundary"], int(r["n"]), int(r["m"]))].append(float(r["correlation"]))
    return {k: (float(np.nanmean(v)), float(np.nanstd(v)), len(v)) for k, v in groups.items()}


def _curve(stats, method, geometry, boundary, ns=None, ms=None):
    xs, mean, std = [], [], []
    for (me, ge, bo, n, m), (mu, sd, _) in sorted(stats.items(), key=lambda kv: (kv[0][3], kv[0][4])):
        if (me, ge, bo) != (method, geometry, boundary):
            continue
        if ns is not None and (n not in ns or m != PAPER_M):
            continue
        if ms is not None and (m not in ms or n != FIG5_N):
            continue
        xs.append(n if ns is not None else m)
        mean.append(mu)
        std.append(sd)
    return np.array(xs), np.array(mean), np.array(std)


COLOURS = {"fried": "tab:blue", "hudgin": "tab:orange", "southwell": "tab:green"}


def best_geometry(stats: dict, method: str, boundary: str) -> str:
    """The geometry whose mean correlation over N = 2..30 (M = 12) is highest."""

    def score(g):
        _, mu, _ = _curve(stats, method, g, boundary, ns=PAPER_N_RANGE)
        return float(np.nanmean(mu)) if len(mu) else -np.inf

    return max(GEOMETRIES, key=score)


def make_figures(stats: dict, out: Path, trials: int) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []

    def finish(fig, ax, name, title, xlabel):
        ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("correlation (true vs reconstructed phase)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="lower right")
        fig.tight_layout()
        path = out / name
        fig.savefig(path, dpi=120)
        plt.close(fig)
        paths.append(path)

    def band(ax, x, mu, sd, **kw):
        line = ax.plot(x, mu, marker="o", ms=3, **kw)[0]
        ax.fill_between(x, mu - sd, np.minimum(mu + sd, 1), color=line.get_color(), alpha=0.12)

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for g in GEOMETRIES:
        band(ax, *_curve(stats, "lsq", g, "", ns=PAPER_N_RANGE), label=f"least squares, {g}", color=COLOURS[g])
    finish(
        fig,
        ax,
        "fig3.png",
        f"Fig. 3: least squares, M = {PAPER_M} ({trials} trials, mean ± std)",
        "N (phase points per side)",
    )

    def fourier_curves(ax, geometries, **select):
        """Periodic (dashed) and extension (solid) Fourier curves, one colour per geometry."""
        for g in geometries:
            for b, style in [("periodic", "--"), ("extension", "-")]:
                x, mu, sd = _curve(stats, "fourier", g, b, **select)
                band(ax, x, mu, sd, ls=style, color=COLOURS[g], label=f"Fourier {b}, {g}")

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    fourier_curves(ax, GEOMETRIES, ns=PAPER_N_RANGE)
    finish(
        fig, ax, "fig4.png", f"Fig. 4: Fourier, M = {PAPER_M} (dashed: paper's periodic)", "N (phase points per side)"
    )

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    fourier_curves(ax, GEOMETRIES, ms=FIG5_M)
    finish(fig, ax, "fig5.png", f"Fig. 5: Fourier at N = {FIG5_N} against phase randomness M", "M (phase randomness)")

    best_lsq, best_fourier = best_geometry(stats, "lsq", ""), best_geometry(stats, "fourier", "extension")
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    band(
        ax,
        *_curve(stats, "lsq", best_lsq, "", ns=PAPER_N_RANGE),
        label=f"least squares, {best_lsq}",
        color=COLOURS[best_lsq],
    )
    fourier_curves(ax, [best_fourier], ns=PAPER_N_RANGE)
    finish(
        fig,
        ax,
        "fig6.png",
        f"Fig. 6: best least squares ({best_lsq}) against best Fourier ({best_fourier}), M = {PAPER_M}",
        "N (phase points per side)",
    )
    return paths


def _mean(stats, method, geometry, boundary, n, m=PAPER_M) -> float:
    v = stats.get((method, geometry, boundary, n, m))
    return v[0] if v else float("nan")


def findings(stats: dict) -> list[str]:
    """The summary's explanations, each number in it read from `stats`."""
    n_hi = PAPER_N_RANGE[-1]
    lsq_hi = {g: _mean(stats, "lsq", g, "", n_hi) for g in GEOMETRIES}
    lsq_at_m = {g: _mean(stats, "lsq", g, "", PAPER_M) for g in GEOMETRIES}
    worst_at_m = min(GEOMETRIES, key=lambda g: lsq_at_m[g])
    tilt = _mean(stats, "fourier", "hudgin", "periodic", FIG5_N, FIG5_M[0])
    x, mu, _ = _curve(stats, "fourier", "hudgin", "periodic", ns=PAPER_N_RANGE)
    peak_n = int(x[int(np.nanargmax(mu))]) if len(x) else 0
    gain = {
        n: _mean(stats, "fourier", "hudgin", "extension", n) - _mean(stats, "lsq", "hudgin", "", n)
        for n in PAPER_N_RANGE
    }
    n_most = max(gain, key=lambda n: abs(gain[n]))
    above = sum(1 for v in gain.values() if v > 0)
    lowest_hi = min(lsq_hi.values())
    return [
        f"* **Least squares keeps improving with N.** The paper finds least squares best when N matches M and "
        f"worse beyond. With an ideal sensor (spot shift = exact mean gradient over the lenslet) and the exact "
        f"minimum-norm solution, more samples of the same smooth screen can only help: at N = {n_hi} every "
        f"geometry's least squares scores at least {lowest_hi:.3f} "
        f"({', '.join(f'{g} {v:.3f}' for g, v in lsq_hi.items())}; fig3.png). The paper's peak is most likely a "
        f"property of its simulation (for example a screen regenerated at the resolution of each sensor, or a "
        f"reconstruction that is not the minimum-norm solution), not of least squares.",
        f"* **At N = M = {PAPER_M} the worst least-squares geometry here is {worst_at_m}** "
        f"({', '.join(f'{g} {v:.3f}' for g, v in lsq_at_m.items())}). Our spot shifts are mean gradients over "
        "a lenslet. Hudgin and Fried lenslets straddle the phase points, so along the slope direction they "
        "measure the phase difference between the points exactly. Southwell lenslets sit on the points and eq. 3 "
        "only models the difference as the average of two neighbouring slopes: for a spatial frequency k that "
        "average is cos(kh/2) times the true difference, which falls below 1 as soon as the screen varies within "
        "a lenslet and turns negative past kh = π. The paper's ~85 % for Southwell suggests point gradients "
        "(not lenslet means) or another slope model.",
        f"* **Correlation does not see gain errors.** Pearson correlation ignores scale: the periodic Fourier "
        f"reconstruction of a near-tilt has the right shape at a fraction of the amplitude and scores {tilt:.3f} "
        f"(Hudgin, Fig. 5, N = {FIG5_N}, M = {FIG5_M[0]}). results.csv also holds the residual RMS and the "
        f"Maréchal Strehl of every trial.",
        f"* **Fourier: the boundary matters more than the geometry.** The paper's periodic treatment (missing "
        f"wrap-around slopes taken as zero) loses accuracy on a square aperture; the extension method recovers "
        f"it (fig4.png). For Hudgin on the full square the extension method is exact for consistent slopes "
        f"(point differences of any phase), but lenslet-mean slopes are not consistent and there the two differ: "
        f"Fourier Hudgin with extension scores above least squares at {above} of {len(gain)} N, by "
        f"{gain[n_most]:+.3f} at N = {n_most} and {gain[n_hi]:+.1e} at N = {n_hi} (mean correlations). "
        f"The periodic Hudgin curve peaks at N = {peak_n} (M = {PAPER_M}) and falls beyond, "
        f"the 'small peaking' the paper reports: the zero wrap-around slopes, not the sampling, cause it.",
        "* **Quoted paper numbers** are read from its conclusions (~85 % etc.) without the N at which they hold; "
        "the columns above give ours at three N and at the best N.",
    ]


def write_summary(stats: dict, out: Path, trials: int, seconds: float, workers_note: str) -> Path:
    def at(method, geometry, boundary, n, m=PAPER_M):
        v = stats.get((method, geometry, boundary, n, m))
        return f"{v[0]:.3f} ± {v[1]:.3f}" if v else "–"

    def peak(method, geometry, boundary):
        x, mu, _ = _curve(stats, method, geometry, boundary, ns=PAPER_N_RANGE)
        if not len(x):
            return "–"
        i = int(np.nanargmax(mu))
        return f"{mu[i]:.3f} at N = {x[i]}"

    lines = [
        "# wfrecon paper: summary",
        "",
        f"{trials} trials per point, phase randomness M = {PAPER_M} unless stated, ideal noiseless sensor, "
        f"run time {seconds:.1f} s ({workers_note}).",
        "",
        "Correlation between the true phase (the screen at the phase points) and the reconstruction, "
        "mean ± std over trials.",
        "",
        "| method | geometry | boundary | paper (quoted) "
        "| ours at N = 12 | ours at N = 20 | ours at N = 30 | ours, best N |",
        "|---|---|---|---|---|---|---|---|",
    ]
    quoted = {(m, g, b): q for m, g, b, q in PAPER_QUOTES}
    combos = [("lsq", g, "") for g in GEOMETRIES] + [("fourier", g, b) for b in BOUNDARIES for g in GEOMETRIES]
    for m, g, b in combos:
        lines.append(
            f"| {m} | {g} | {b or '–'} | {quoted.get((m, g, b), '–')} | {at(m, g, b, 12)} | {at(m, g, b, 20)} "
            f"| {at(m, g, b, 30)} | {peak(m, g, b)} |"
        )
    lines += [
        "",
        f"Fig. 5 (Fourier, N = {FIG5_N}): correlation at M = {FIG5_M[0]}, 10, 20, {FIG5_M[-1]}:",
        "",
        "| geometry | boundary | " + " | ".join(f"M = {mm}" for mm in (FIG5_M[0], 10, 20, FIG5_M[-1])) + " |",
        "|---|---|" + "---|" * 4,
    ]
    for b in BOUNDARIES:
        for g in GEOMETRIES:
            lines.append(
                f"| {g} | {b} | "
                + " | ".join(at("fourier", g, b, FIG5_N, mm) for mm in (FIG5_M[0], 10, 20, FIG5_M[-1]))
                + " |"
            )
    lines += (
        ["", "## Where and why we differ from the paper", ""]
        + findings(stats)
        + [
            "",
            "Figures: fig3.png, fig4.png, fig5.png, fig6.png. Raw trials: results.csv; "
            "parameters and versions: meta.json.",
            "",
        ]
    )
    path = out / "summary.md"
    path.write_text("\n".join(lines))
    return path


#: The files of the report besides results.csv and meta.json.
OUTPUTS = ("fig3.png", "fig4.png", "fig5.png", "fig6.png", "summary.md")


def run_paper(out, *, trials=100, seed=0, workers=None, executor=None, resume=False, progress=True) -> dict:
    out = Path(out)
    started = time.perf_counter()
    csv_path = run_study(
        sweeps(trials),
        out,
        seed=seed,
        workers=workers,
        executor=executor,
        resume=resume,
        progress=progress,
        label="paper",
        outputs=OUTPUTS,
    )
    seconds = time.perf_counter() - started
    stats = aggregate(read_results(csv_path))
    figures = make_figures(stats, out, trials)
    note = "dask executor" if executor is not None else f"{workers or 'all'} local worker(s)"
    summary = write_summary(stats, out, trials, seconds, note)
    return {"csv": csv_path, "figures": figures, "summary": summary, "seconds": seconds}
