"""`wfrecon noise`: what optimal reconstruction buys on noisy and aliased slopes.

Three studies on von Kármán screens (L0 = 25 m) through ``ShackHartmann``, N = 16, pitch
0.15 m (aperture 2.4 m):

1. **Noise**: residual rms and Strehl against slope noise (0-8 rad per pitch) at pitch = r0,
   for least squares, Fourier (mirror boundary), the Wiener filter (point and lenslet models),
   and MAP (dense on the lenslet and point models, sparse with the biharmonic prior). MAP and
   Wiener know the true r0, L0 and noise.
2. **Aliasing**: the same against pitch / r0 (0.5-2.5) without noise.
3. **Fluctuating coherence length** (the paper's closing concern): MAP and Wiener (lenslet
   models) built for r0_assumed = 0.15 m, applied to screens of r0_true = 0.5-2 r0_assumed
   (noise 2 rad per pitch); and the same built from ``estimate_turbulence`` on the very frames
   being reconstructed (r0, L0 and noise all estimated).

Studies 1 and 2 run through ``study.run_study`` (results.csv, resumable, any executor); study
3 runs in this process into mismatch.csv and estimates.csv. Figures: noise.png, aliasing.png,
mismatch.png, estimate.png; summary.md states only numbers computed from those files.
"""

from __future__ import annotations

import csv
import math
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from .. import metrics
from .._core import Geometry, Reconstructor
from ..atmosphere import screens
from ..atmosphere.estimation import estimate_turbulence
from ..reconstruction.registry import build_reconstructor
from ..sensing.shack_hartmann import ShackHartmann
from .runner import write_atomically
from .sweep import GEOMETRIES, Sweep, csv_line, read_results, run_study, seeded_generator

N = 16
PITCH = 0.15  # metres
R0 = 0.15  # metres: pitch = r0 in studies 1 and 3 (r0_assumed)
L0 = 25.0  # metres
NOISE_LEVELS = (0.0, 1.0, 2.0, 4.0, 8.0)  # rad per pitch
PITCH_OVER_R0 = (0.5, 1.0, 1.67, 2.5)
MISMATCH_RATIOS = (0.5, 0.71, 1.0, 1.41, 2.0)  # r0_true / r0_assumed
MISMATCH_NOISE = 2.0  # rad per pitch
BOUNDARY = "mirror"  # Fourier and Wiener: the boundary that propagates least noise (docs/guide.md)

#: (method, model) of studies 1 and 2, with their labels, in plotting order.
CURVES = [
    ("lsq", "", "least squares"),
    ("fourier", "", f"Fourier ({BOUNDARY})"),
    ("wiener", "point", "Wiener, point model"),
    ("wiener", "lenslet", "Wiener, lenslet model (anti-aliasing)"),
    ("map-sparse", "point", "MAP sparse (biharmonic)"),
    ("map", "point", "MAP dense, point model"),
    ("map", "lenslet", "MAP dense, lenslet model"),
]
MISMATCH_METHODS = [
    ("lsq", "least squares"),
    ("map", "MAP, r0 assumed"),
    ("map-estimated", "MAP, r0 L0 noise estimated"),
    ("wiener", "Wiener, r0 assumed"),
    ("wiener-estimated", "Wiener, r0 L0 noise estimated"),
]


def sweeps(trials: int) -> list[Sweep]:
    def sweep(r0: tuple[float, ...], noise: tuple[float, ...]) -> Sweep:
        return Sweep(
            methods=("lsq", "fourier", "map", "map-sparse", "wiener"),
            boundaries=(BOUNDARY,),
            models=("lenslet", "point"),
            n=(N,),
            r0=r0,
            screen="von-karman",
            trials=trials,
            noise=noise,
            aperture=N * PITCH,
            L0=L0,
        )

    return [sweep((R0,), NOISE_LEVELS), sweep(tuple(round(PITCH / q, 6) for q in PITCH_OVER_R0), (0.0,))]


def aggregate(rows: list[dict]) -> dict:
    """(method, model, geometry, r0, noise) -> (rms of the residual over trials (rad), mean
    Strehl, trials)."""
    groups = defaultdict(list)
    for r in rows:
        key = (r["method"], r["model"], r["geometry"], float(r["r0"]), float(r["noise"]))
        groups[key].append((float(r["rms"]), float(r["strehl"])))
    out = {}
    for k, v in groups.items():
        a = np.array(v)
        out[k] = (float(np.sqrt(np.mean(a[:, 0] ** 2))), float(a[:, 1].mean()), len(v))
    return out


def run_mismatch(out: Path, trials: int, seed: int, progress: bool) -> tuple[Path, Path, dict]:
    """Study 3: mismatch.csv (one row per trial and method) and estimates.csv."""
    from .runner import progress_bar

    rows, estimates, fits = [], [], {}
    steps = [(kind, q) for kind in GEOMETRIES for q in MISMATCH_RATIOS]
    bar = progress_bar(len(steps), 0, "noise: r0 mismatch", progress, unit="batch")
    assumed: dict[str, dict[str, Reconstructor]] = {}
    screens_by_r0: dict[float, np.ndarray] = {}
    for kind, q in steps:
        r0_true = round(q * R0, 6)
        g = Geometry(kind, N, pitch=PITCH)
        sensor = ShackHartmann(g, oversample=8)
        if r0_true not in screens_by_r0:  # every geometry sees the same screens
            screens_by_r0[r0_true] = np.stack(
                [
                    screens.von_karman(
                        sensor.lattice_size,
                        pixel_scale=PITCH / 8,
                        r0=r0_true,
                        L0=L0,
                        rng=seeded_generator(seed, "mismatch", r0_true, t),
                    )
                    for t in range(trials)
                ]
            )
        frames = screens_by_r0[r0_true]
        sx, sy = sensor.slopes(frames)
        rng = seeded_generator(seed, "mismatch-noise", kind, r0_true)
        sigma = MISMATCH_NOISE / PITCH
        sx = sx + sigma * rng.standard_normal(sx.shape)
        sy = sy + sigma * rng.standard_normal(sy.shape)
        truth = sensor.truth(frames)
        est = estimate_turbulence(sx, sy, g)
        fits[(kind, r0_true)] = est
        estimates.append(
            {
                "geometry": kind, "r0_true": r0_true, "r0": est.r0, "r0_error": est.r0_error,
                "L0_true": L0, "L0": est.L0, "L0_error": est.L0_error,
                "noise_true": sigma, "noise": est.noise, "noise_error": est.noise_error, "frames": est.frames,
            }
        )  # fmt: skip
        if kind not in assumed:
            assumed[kind] = {
                "map": build_reconstructor("map", g, r0=R0, L0=L0, noise=sigma),
                "wiener": build_reconstructor("wiener", g, boundary=BOUNDARY, r0=R0, L0=L0, noise=sigma),
            }
        recs: dict[str, Reconstructor] = {
            "lsq": build_reconstructor("lsq", g),
            **assumed[kind],
            "map-estimated": build_reconstructor("map", g, r0=est.r0, L0=est.L0, noise=est.noise),
            "wiener-estimated": build_reconstructor(
                "wiener", g, boundary=BOUNDARY, r0=est.r0, L0=est.L0, noise=est.noise
            ),
        }
        for method, rec in recs.items():
            rms = metrics.residual_rms(truth, rec.reconstruct(sx, sy))
            for t in range(trials):
                rows.append(
                    {"geometry": kind, "r0_true": r0_true, "r0_assumed": R0, "method": method, "trial": t,
                     "rms": float(rms[t]), "strehl": math.exp(-float(rms[t]) ** 2)}
                )  # fmt: skip
        bar.update(1)
    bar.close()
    return _write_csv(out / "mismatch.csv", rows), _write_csv(out / "estimates.csv", estimates), fits


def _write_csv(path: Path, rows: list[dict]) -> Path:
    columns = list(rows[0])
    write_atomically(path, ",".join(columns) + "\n" + "".join(csv_line(r, columns) for r in rows))
    return path


def aggregate_mismatch(rows: list[dict]) -> dict:
    """(method, geometry, r0_true) -> rms of the residual over trials (rad)."""
    groups = defaultdict(list)
    for r in rows:
        groups[(r["method"], r["geometry"], float(r["r0_true"]))].append(float(r["rms"]))
    return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in groups.items()}


def make_figures(stats: dict, mismatch: dict, fits: dict, out: Path, trials: int) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []

    def save(fig, name):
        fig.tight_layout()
        fig.savefig(out / name, dpi=110)
        plt.close(fig)
        paths.append(out / name)

    fig, axes = plt.subplots(2, 3, figsize=(13, 7.5), sharex=True)
    for j, kind in enumerate(GEOMETRIES):
        for method, model, label in CURVES:
            pts = [
                (s, stats[(method, model, kind, R0, s)]) for s in NOISE_LEVELS if (method, model, kind, R0, s) in stats
            ]
            x = [p[0] for p in pts]
            axes[0, j].plot(x, [p[1][0] for p in pts], marker="o", ms=3, label=label)
            axes[1, j].plot(x, [p[1][1] for p in pts], marker="o", ms=3, label=label)
        axes[0, j].set_title(f"{kind}, N = {N}, pitch = r0 = {R0} m")
        axes[0, j].set_ylabel("residual rms (rad)")
        axes[0, j].set_yscale("log")
        axes[1, j].set_ylabel("Strehl (Maréchal, mean)")
        axes[1, j].set_xlabel("slope noise (rad per pitch)")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(f"Residual against slope noise ({trials} screens per point, L0 = {L0:g} m)")
    save(fig, "noise.png")

    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    r0s = [round(PITCH / q, 6) for q in PITCH_OVER_R0]
    for j, kind in enumerate(GEOMETRIES):
        for method, model, label in CURVES:
            pts = [
                (PITCH / r0, stats[(method, model, kind, r0, 0.0)])
                for r0 in r0s
                if (method, model, kind, r0, 0.0) in stats
            ]
            axes[j].plot([p[0] for p in pts], [p[1][0] for p in pts], marker="o", ms=3, label=label)
        axes[j].set_title(f"{kind}, no noise")
        axes[j].set_xlabel("pitch / r0")
        axes[j].set_ylabel("residual rms (rad)")
        axes[j].grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle("Aliasing: residual against pitch / r0 (lenslet-aware MAP and Wiener know the lenslets)")
    save(fig, "aliasing.png")

    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    for j, kind in enumerate(GEOMETRIES):
        for method, label in MISMATCH_METHODS:
            qs = [q for q in MISMATCH_RATIOS if (method, kind, round(q * R0, 6)) in mismatch]
            axes[j].plot(qs, [mismatch[(method, kind, round(q * R0, 6))] for q in qs], marker="o", ms=3, label=label)
        axes[j].set_xscale("log")
        axes[j].minorticks_off()
        axes[j].set_xticks(MISMATCH_RATIOS, [f"{q:g}" for q in MISMATCH_RATIOS])
        axes[j].set_title(f"{kind}, noise {MISMATCH_NOISE:g} rad per pitch")
        axes[j].set_xlabel("r0_true / r0_assumed")
        axes[j].set_ylabel("residual rms (rad)")
        axes[j].grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(f"Fluctuating coherence length: built for r0 = {R0} m, or from estimate_turbulence ({trials} frames)")
    save(fig, "mismatch.png")

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    kind = GEOMETRIES[0]
    est = fits[(kind, R0)]
    est.plot(ax)
    ax.set_title(f"estimate_turbulence, {kind} N = {N}: r0 {est.r0:.3f} (true {R0}), {trials} frames", fontsize=9)
    save(fig, "estimate.png")
    return paths


def write_summary(stats, mismatch, estimates, out: Path, trials: int, seconds: float) -> Path:
    def rms(method, model, kind, r0, noise):
        v = stats.get((method, model, kind, r0, noise))
        return v[0] if v else math.nan

    lines = [
        "# wfrecon noise: summary",
        "",
        f"von Kármán screens (L0 = {L0:g} m) through ShackHartmann, N = {N}, pitch {PITCH} m, {trials} screens "
        f"per point; run time {seconds:.1f} s. Residual rms (rad, piston removed; rms over trials). "
        "Noise in rad per pitch (slope noise times the pitch). MAP and Wiener know the true r0, L0 and "
        f"noise in studies 1 and 2. Fourier and Wiener use the {BOUNDARY} boundary.",
        "",
        f"## 1. Against noise (pitch = r0 = {R0} m)",
        "",
        "| geometry | method | " + " | ".join(f"noise {s:g}" for s in NOISE_LEVELS) + " | vs least squares at 4 |",
        "|---|---|" + "---|" * (len(NOISE_LEVELS) + 1),
    ]
    for kind in GEOMETRIES:
        for method, model, label in CURVES:
            vals = [rms(method, model, kind, R0, s) for s in NOISE_LEVELS]
            gain = rms(method, model, kind, R0, 4.0) / rms("lsq", "", kind, R0, 4.0) - 1
            lines.append(f"| {kind} | {label} | " + " | ".join(f"{v:.3f}" for v in vals) + f" | {gain:+.1%} |")
    r0s = [round(PITCH / q, 6) for q in PITCH_OVER_R0]
    lines += [
        "",
        "## 2. Against pitch / r0 (no noise)",
        "",
        "| geometry | method | " + " | ".join(f"pitch/r0 {q:g}" for q in PITCH_OVER_R0) + " |",
        "|---|---|" + "---|" * len(PITCH_OVER_R0),
    ]
    for kind in GEOMETRIES:
        for method, model, label in CURVES:
            lines.append(
                f"| {kind} | {label} | " + " | ".join(f"{rms(method, model, kind, r0, 0.0):.3f}" for r0 in r0s) + " |"
            )
    lines += [
        "",
        f"## 3. Fluctuating coherence length (noise {MISMATCH_NOISE:g} rad per pitch, lenslet models)",
        "",
        "| geometry | method | " + " | ".join(f"r0_true/r0_assumed {q:g}" for q in MISMATCH_RATIOS) + " |",
        "|---|---|" + "---|" * len(MISMATCH_RATIOS),
    ]
    for kind in GEOMETRIES:
        for method, label in MISMATCH_METHODS:
            vals = [mismatch.get((method, kind, round(q * R0, 6)), math.nan) for q in MISMATCH_RATIOS]
            lines.append(f"| {kind} | {label} | " + " | ".join(f"{v:.3f}" for v in vals) + " |")
    lines += [
        "",
        f"estimate_turbulence on the same {trials} frames (r0 in m, noise in rad/m; ± jackknife standard error):",
        "",
        "| geometry | r0 true | r0 estimated | L0 estimated | noise true | noise estimated |",
        "|---|---|---|---|---|---|",
    ]
    for e in estimates:
        lines.append(
            f"| {e['geometry']} | {float(e['r0_true']):.4g} | {float(e['r0']):.4g} ± {float(e['r0_error']):.2g} "
            f"| {float(e['L0']):.3g} ± {float(e['L0_error']):.2g} | {float(e['noise_true']):.4g} "
            f"| {float(e['noise']):.4g} ± {float(e['noise_error']):.2g} |"
        )
    worst_r0 = max(abs(float(e["r0"]) / float(e["r0_true"]) - 1) for e in estimates)
    worst_noise = max(abs(float(e["noise"]) / float(e["noise_true"]) - 1) for e in estimates)
    lines += [
        "",
        f"Largest estimate errors over these runs: r0 {worst_r0:.1%}, noise {worst_noise:.1%}.",
        "",
        "Figures: noise.png, aliasing.png, mismatch.png, estimate.png. Raw trials: results.csv (studies 1, 2), "
        "mismatch.csv and estimates.csv (study 3); parameters and versions: meta.json.",
        "",
    ]
    path = out / "summary.md"
    path.write_text("\n".join(lines))
    return path


#: The files of the report besides results.csv and meta.json.
OUTPUTS = ("mismatch.csv", "estimates.csv", "noise.png", "aliasing.png", "mismatch.png", "estimate.png", "summary.md")


def run_noise(out, *, trials=100, seed=0, progress=True, **run) -> dict:
    """Studies 1-3 into `out`; `run`: run_study's workers, executor, resume."""
    out = Path(out)
    started = time.perf_counter()
    csv_path = run_study(sweeps(trials), out, seed=seed, progress=progress, label="noise", outputs=OUTPUTS, **run)
    mismatch_path, estimates_path, fits = run_mismatch(out, trials, seed, progress)
    seconds = time.perf_counter() - started
    stats = aggregate(read_results(csv_path))
    with open(mismatch_path) as f:
        mismatch = aggregate_mismatch(list(csv.DictReader(f)))
    with open(estimates_path) as f:
        estimates = list(csv.DictReader(f))
    figures = make_figures(stats, mismatch, fits, out, trials)
    summary = write_summary(stats, mismatch, estimates, out, trials, seconds)
    return {"csv": csv_path, "figures": figures, "summary": summary, "seconds": seconds}
