"""`wfrecon adaptive`: a reconstructor that follows r0 against one fixed at the median r0 and
an oracle told the true r0(t).

The system: 16 x 16 Fried lenslets on a circular pupil (pitch 0.15 m), the geometric sensor
(``OVERSAMPLE`` samples per lenslet) with white slope noise of ``NOISE`` rad per pitch, one
frozen-flow layer (``WIND`` m/s, L0 = 25 m) at ``RATE`` Hz whose r0 follows a ``SeeingWalk``
over 0.08-0.20 m (ln r0 an Ornstein-Uhlenbeck process, correlation time ``TAU`` s). Each
frame is reconstructed (frame by frame, no loop) by three sparse lenslet-aware MAPs:

* fixed: built once for the walk's median r0 and the true noise;
* adaptive: ``Adaptive`` with a ``TurbulenceTracker`` (a window of ``WINDOW`` frames, the
  noise read from consecutive frames), looking every ``EVERY`` frames and rebuilding when r0
  or the noise moved by 5 %; its first guess is the fixed one's;
* oracle: rebuilt every ``EVERY`` frames for the true r0 at that frame and the true noise.

The score is the residual rms over the mask (rad, piston removed) of each frame; frames
before the tracker's first window is full are left out of every mean (the adaptive one has
not adapted yet). One atmosphere per seed, each kept as seed_K.npz (so ``resume`` skips those
done); results.csv (a row per seed and reconstructor), adaptive.png and summary.md are made
from those files, the summary stating only numbers computed from them.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import io
import math
import os
import time
from pathlib import Path

import numpy as np

from .._core import Geometry
from ..atmosphere.estimation import TurbulenceTracker
from ..atmosphere.frozen_flow import MAX_SCREEN_SIDE, SEEING_HIGH, SEEING_LOW, FrozenFlow, SeeingWalk, screen_side
from ..metrics import residual_rms
from ..reconstruction.adaptive import RETUNE_EVERY, Adaptive
from ..reconstruction.optimal import MAP
from ..sensing.shack_hartmann import ShackHartmann
from ..system.pupil import circular_mask
from .runner import FolderLock, StudyError, run_tasks, start_folder, write_atomically

LENSLETS = 16  # Fried: N = 17 phase points per side
PITCH, L0 = 0.15, 25.0  # metres
OVERSAMPLE = 4
NOISE = 1.0  # rad per pitch of white slope noise
RATE, WIND = 500.0, 8.0  # Hz, m/s
TAU = 3.0  # s: the seeing's correlation time
WINDOW, EVERY = 500, RETUNE_EVERY  # tracker frames; frames between looks and oracle rebuilds
RECONSTRUCTORS = ("fixed", "adaptive", "oracle")
COLUMNS = ["seed", "reconstructor", "residual_rad", "frames", "rebuilds"]
#: The files the study writes besides meta.json (``study.claim_folder``).
OUTPUTS = ("results.csv", "seed_*.npz", "adaptive.png", "summary.md")


def _geometry():
    n = LENSLETS + 1
    return Geometry("fried", n, mask=circular_mask(n), pitch=PITCH)


def run_seed(seed: int, steps: int, master: int) -> dict:
    """One atmosphere of ``steps`` frames through the three reconstructors: per-frame
    residuals (rad), the true r0 (m) and the adaptive one's rebuilds."""
    g = _geometry()
    sigma = NOISE / PITCH
    rng = np.random.default_rng(np.random.SeedSequence([master, seed]))
    sensor = ShackHartmann(Geometry("fried", g.n, pitch=PITCH), oversample=OVERSAMPLE, noise=sigma, rng=rng)
    walk = SeeingWalk(SEEING_LOW, SEEING_HIGH, TAU, rng=rng)
    atm = FrozenFlow(sensor, walk.median, L0, [(1.0, WIND, 0.3)], RATE, rng=rng, steps=steps, seeing=walk)

    def build(r0, noise):
        return MAP(g, r0=r0, L0=L0, noise=noise, method="sparse")

    fixed = build(walk.median, sigma)
    adaptive = Adaptive(
        build, g, r0=walk.median, noise=sigma, tracker=TurbulenceTracker(g, window=WINDOW, L0=L0, noise="temporal")
    )
    oracle = fixed
    residual = np.empty((len(RECONSTRUCTORS), steps))
    for k in range(steps):
        phi = atm.screen(k)
        sx, sy = sensor.slopes(phi)
        truth = sensor.truth(phi)
        if k % EVERY == 0:
            oracle = build(atm.r0_at(k), sigma)
        for i, rec in enumerate((fixed, adaptive, oracle)):
            residual[i, k] = residual_rms(truth, rec.reconstruct(sx, sy), mask=g.mask)
    history = np.array(adaptive.history, float)  # (frame, r0, noise)
    return {"residual": residual, "r0": np.asarray(atm.seeing), "history": history}


def run_adaptive_study(
    out,
    *,
    seeds: int = 2,
    steps: int = 5000,
    seed: int = 0,
    workers: int | None = None,
    executor: cf.Executor | None = None,
    resume: bool = False,
    progress: bool = True,
) -> dict:
    """Run ``seeds`` atmospheres into ``out`` (module notes), then the figure and summary.

    Parameters
    ----------
    out : str or pathlib.Path
        Output folder.
    seeds : int
        Atmospheres.
    steps : int
        Frames per atmosphere (more than the tracker's window).
    seed : int
        Master seed.
    workers : int, optional
        Local worker processes (default: all cores).
    executor : concurrent.futures.Executor, optional
        Where to run (e.g. a dask client's), instead of local processes.
    resume : bool
        Complete an interrupted run in ``out``.
    progress : bool
        Show a progress bar.

    Returns
    -------
    dict
        Paths ("csv", "figures", "summary") and "seconds".

    Raises
    ------
    StudyError
        Too few steps, an existing results folder without ``resume``, or one made with other
        settings.
    """
    out = Path(out)
    if steps <= WINDOW + EVERY:
        raise StudyError(f"steps: expected more than {WINDOW + EVERY} (the tracker's window and one look), got {steps}")
    side = screen_side(_geometry().n * OVERSAMPLE + 1, PITCH / OVERSAMPLE, WIND, RATE, steps)
    if side > MAX_SCREEN_SIDE:
        raise StudyError(
            f"steps: {steps} frames of the {WIND:g} m/s wind need a screen of {side} samples (at most "
            f"{MAX_SCREEN_SIDE}): fewer steps"
        )
    started = time.perf_counter()
    start_folder(out, "adaptive", {"seeds": seeds, "steps": steps, "seed": seed}, OUTPUTS, resume)
    with FolderLock(out):
        loaded = {s: _load_seed(out / f"seed_{s}.npz", steps) for s in range(seeds)}
        runs = {s: run for s, run in loaded.items() if run is not None}
        todo = [s for s in range(seeds) if s not in runs]
        for (s, _, _), result in run_tasks(
            run_seed, [(s, steps, seed) for s in todo], total=seeds, done=seeds - len(todo), label="adaptive",
            progress=progress, unit="atmosphere", workers=workers, executor=executor,
        ):  # fmt: skip
            tmp = out / f"seed_{s}.tmp.npz"
            np.savez_compressed(tmp, **result)
            os.replace(tmp, out / f"seed_{s}.npz")
            runs[s] = result
        runs = dict(sorted(runs.items()))
        csv_path = write_results(runs, out)
        seconds = time.perf_counter() - started
        figures = [make_figure(runs[0], out)]
        summary = write_summary(runs, out, steps, seconds)
    return {"csv": csv_path, "figures": figures, "summary": summary, "seconds": seconds}


def _load_seed(path: Path, steps: int) -> dict | None:
    """A finished atmosphere's file, or None when there is none or it is not one (a torn or
    foreign file is said and recomputed)."""
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as f:
            run = {k: np.asarray(f[k]) for k in ("residual", "r0", "history")}
        ok = (
            run["residual"].shape == (len(RECONSTRUCTORS), steps)
            and run["r0"].shape == (steps,)
            and run["history"].ndim == 2
            and run["history"].shape[1] == 3
            and all(np.isfinite(v).all() for v in run.values())
        )
    except Exception:  # noqa: BLE001 - any unreadable file: a zip error, a missing key, random bytes
        ok = False
    if not ok:
        import sys

        sys.stderr.write(f"adaptive: {path}: not a complete atmosphere of this study; computing it again\n")
        return None
    return run


def _scored(run: dict) -> np.ndarray:
    """(3, frames) residuals after the tracker's first window."""
    return run["residual"][:, WINDOW:]


def write_results(runs: dict, out: Path) -> Path:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(COLUMNS)
    for s, run in runs.items():
        scored = _scored(run)
        for i, name in enumerate(RECONSTRUCTORS):
            rebuilds = len(run["history"]) - 1 if name == "adaptive" else ""
            rms = math.sqrt(float(np.mean(np.square(scored[i]))))
            writer.writerow([s, name, f"{rms:.6g}", scored.shape[1], rebuilds])
    path = out / "results.csv"
    write_atomically(path, buffer.getvalue())
    return path


def _ratio_error(a: np.ndarray, b: np.ndarray, blocks: int = 10) -> tuple[float, float]:
    """rms(a) / rms(b) over paired frames and its standard error from ``blocks`` contiguous
    blocks (the frames of a frozen flow are correlated; blocks of hundreds are not)."""
    ratio = math.sqrt(float(np.mean(a**2) / np.mean(b**2)))
    pairs = zip(np.array_split(a, blocks), np.array_split(b, blocks), strict=True)
    parts = [math.sqrt(float(np.mean(x**2) / np.mean(y**2))) for x, y in pairs]
    return ratio, float(np.std(parts, ddof=1) / math.sqrt(blocks))


def write_summary(runs: dict, out: Path, steps: int, seconds: float) -> Path:
    scored = np.concatenate([_scored(r) for r in runs.values()], axis=1)
    rms = {name: math.sqrt(float(np.mean(scored[i] ** 2))) for i, name in enumerate(RECONSTRUCTORS)}
    adaptive, ae = _ratio_error(scored[1], scored[2])
    fixed, fe = _ratio_error(scored[0], scored[2])
    r0 = np.concatenate([r["r0"] for r in runs.values()])
    rebuilds = [len(r["history"]) - 1 for r in runs.values()]
    lines = [
        "# wfrecon adaptive",
        "",
        f"{len(runs)} atmospheres of {steps} frames at {RATE:g} Hz ({steps / RATE:g} s each): {LENSLETS} x {LENSLETS} "
        f"Fried lenslets, pitch {PITCH} m, {NOISE:g} rad of slope noise per pitch, one layer at {WIND:g} m/s, r0 a "
        f"log-normal walk over {SEEING_LOW}-{SEEING_HIGH} m (correlation time {TAU:g} s; seen {r0.min():.3f}-"
        f"{r0.max():.3f} m). Scored after the first {WINDOW} frames of each ({scored.shape[1]} frames in all). "
        f"Sparse lenslet-aware MAPs; the adaptive one rebuilt {sum(rebuilds)} times in all.",
        "",
        "| reconstructor | residual rms (rad) | / oracle |",
        "|---|---|---|",
        f"| fixed at the median r0 | {rms['fixed']:.4f} | {fixed:.4f} ± {fe:.4f} |",
        f"| adaptive (tracked r0 and noise) | {rms['adaptive']:.4f} | {adaptive:.4f} ± {ae:.4f} |",
        f"| oracle (true r0) | {rms['oracle']:.4f} | 1 |",
        "",
        "(± the standard error of the paired ratio from 10 blocks of consecutive frames.)",
        "",
        f"{seconds:.1f} s.",
        "",
    ]
    path = out / "summary.md"
    write_atomically(path, "\n".join(lines))
    return path


def make_figure(run: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.arange(run["residual"].shape[1]) / RATE
    fig, (top, bottom) = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    top.plot(t, run["r0"], "k-", lw=1, label="true r0")
    h = run["history"]
    top.step(h[:, 0] / RATE, h[:, 1], where="post", color="C1", label="adaptive's r0 (tracked)")
    top.set_ylabel("r0 (m)")
    top.legend(fontsize="small")
    # The three residuals differ by tenths of a per cent: their mean squares over half a
    # second, each over the oracle's, show it where the raw curves overlap.
    smooth = max(1, int(RATE / 2))
    kernel = np.ones(smooth) / smooth
    oracle = np.convolve(run["residual"][2] ** 2, kernel, "valid")
    for i, name in enumerate(RECONSTRUCTORS[:2]):
        ratio = np.sqrt(np.convolve(run["residual"][i] ** 2, kernel, "valid") / oracle)
        bottom.plot(t[smooth - 1 :], ratio, lw=1, label=f"{name} / oracle", color=f"C{i}")
    bottom.axhline(1.0, color="C2", lw=0.8, label="oracle")
    bottom.axvline(WINDOW / RATE, color="0.6", ls=":", lw=0.8, label="tracker's first window")
    bottom.set_xlabel("time (s)")
    bottom.set_ylabel(f"residual rms / oracle's ({smooth}-frame means)")
    bottom.legend(fontsize="small")
    fig.tight_layout()
    path = out / "adaptive.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
