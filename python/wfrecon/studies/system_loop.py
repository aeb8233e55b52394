"""`wfrecon loop --system FILE`: the loop of a system described in a file, over several atmospheres.

The system (``wfrecon.io.load_system``: TOML, or a P3 / TIPTOP .ini) runs its own controller for
``seeds`` atmospheres (seeds file seed, file seed + 1, ...) of ``steps`` frames; each run is scored
after ``SKIP`` frames (the loop's convergence): the residual rms over the pupil (nm, each step's
variance averaged) and the mean Maréchal Strehl at the file's science wavelength. Writes
results.csv (one row per seed, appended as each completes; ``resume`` completes an interrupted
folder), timeseries.csv (the residual of every step of every seed), loop.png (the residual against
time) and summary.md (what the file describes, the numbers from results.csv, the keys of an .ini
that were not used). A loop that diverges is a row with its step and no residual. A tomographic
system (a TOML file with [tomography]) is scored in its first science direction (the summary's
description says how many it has and which is first).
"""

from __future__ import annotations

import csv
import math
import time
import warnings
from pathlib import Path

import numpy as np

from ..control.tomographic_loop import TomographyResult
from ..io.system_file import System, load_system
from .runner import FolderLock, StudyError, read_csv_rows, start_folder, write_atomically

SKIP = 100  # frames of convergence left out of the scores
COLUMNS = ["seed", "residual_nm", "strehl", "diverged", "seconds"]
OUTPUTS = ("results.csv", "timeseries.csv", "loop.png", "summary.md")


def run_system_study(path, out, *, seeds: int = 1, steps: int | None = None, resume: bool = False,
                     progress: bool = True) -> dict:  # fmt: skip
    """Run the file's loop for ``seeds`` atmospheres into ``out`` (module notes).

    Parameters
    ----------
    path : str or pathlib.Path
        The system file.
    out : str or pathlib.Path
        Output folder.
    seeds : int
        Atmospheres.
    steps : int, optional
        Frames per run (default the file's), more than ``SKIP``.
    resume : bool
        Complete an interrupted run in ``out``.
    progress : bool
        Show a progress bar per run.

    Returns
    -------
    dict
        Paths ("csv", "figures", "summary"), "seconds" and the "system".

    Raises
    ------
    StudyError
        A file that describes no system, steps out of range, or a folder that is not this study's.
    """
    started = time.perf_counter()
    try:
        system = load_system(path)
    except ValueError as e:
        raise StudyError(str(e)) from None
    steps = system.steps if steps is None else int(steps)
    if steps <= SKIP:
        raise StudyError(f"steps: expected more than the {SKIP} frames of convergence left out, got {steps}")
    out = Path(out)
    settings = {"system": str(Path(path).resolve()), "seeds": seeds, "steps": steps}
    start_folder(out, "loop --system", settings, OUTPUTS, resume)
    csv_path, series_path = out / "results.csv", out / "timeseries.csv"
    with FolderLock(out):
        rows = _read_rows(csv_path, seeds, system.seed)
        series = _read_series(series_path, {int(r["seed"]) for r in rows}, steps)
        rows = [r for r in rows if int(r["seed"]) in series]
        write_atomically(csv_path, _csv_text(rows))
        for k in range(seeds):
            seed = system.seed + k
            if seed in series:
                continue
            row, residual = run_one(system, seed, steps, progress)
            rows.append(row)
            series[seed] = residual
            write_atomically(series_path, _series_text(series, steps))
            with open(csv_path, "a", newline="") as f:
                csv.DictWriter(f, COLUMNS).writerow(row)
        rows.sort(key=lambda r: int(r["seed"]))
        write_atomically(csv_path, _csv_text(rows))
        seconds = time.perf_counter() - started
        figure = make_figure(series, system, out)
        summary = write_summary(rows, system, out, steps, seconds)
    return {"csv": csv_path, "figures": [figure], "summary": summary, "seconds": seconds, "system": system}


def run_one(system: System, seed: int, steps: int, progress: bool) -> tuple[dict, np.ndarray]:
    """One run: its row and its residual per step (nm)."""
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a divergence is recorded in the row
        result = system.run(steps, seed, progress=progress)
    diverged = result.diverged is not None
    residual = np.full(steps, np.nan)
    if isinstance(result, TomographyResult):  # a tomographic system: its first science direction
        done = result.residual.shape[0]
        residual[:done] = result.residual_nm[:, 0]
        radians = residual[SKIP:done] * 1e-9 * 2 * math.pi / system.science_wavelength
        score = math.sqrt(float(np.mean(residual[SKIP:done] ** 2))) if done > SKIP else math.nan
        strehl = float(np.mean(np.exp(-(radians**2)))) if done > SKIP else math.nan
    else:
        residual[: result.steps] = result.residual_nm
        score = result.mean_residual_nm(SKIP) if not diverged else math.nan
        strehl = float(result.strehl(system.science_wavelength)[SKIP:].mean()) if not diverged else math.nan
    row = {
        "seed": seed,
        "residual_nm": math.nan if diverged else score,
        "strehl": math.nan if diverged else strehl,
        "diverged": result.diverged if diverged else -1,
        "seconds": time.perf_counter() - t0,
    }
    return row, residual


def _read_rows(path: Path, seeds: int, first: int) -> list[dict]:
    """The valid rows of an earlier run of these settings (a resumed folder)."""
    wanted = set(range(first, first + seeds))
    rows: list[dict] = []
    for raw in read_csv_rows(path):
        try:
            row = {"seed": int(raw["seed"]), **{c: float(raw[c]) for c in ("residual_nm", "strehl", "seconds")},
                   "diverged": int(raw["diverged"])}  # fmt: skip
        except (TypeError, ValueError, KeyError):
            continue
        if row["seed"] in wanted and row["seed"] not in {r["seed"] for r in rows}:
            rows.append(row)
    return rows


def _read_series(path: Path, seeds: set, steps: int) -> dict[int, np.ndarray]:
    """The time series of ``seeds`` in an earlier timeseries.csv (those complete)."""
    out: dict[int, np.ndarray] = {}
    if not path.exists():
        return out
    try:
        data = np.genfromtxt(path, delimiter=",", names=True)
    except ValueError:
        return out
    names = data.dtype.names or ()
    for seed in seeds:
        name = f"seed_{seed}"
        if name in names and data[name].size == steps:
            out[seed] = np.asarray(data[name], float)
    return out


def _csv_text(rows: list[dict]) -> str:
    import io

    buf = io.StringIO()
    writer = csv.DictWriter(buf, COLUMNS)
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _series_text(series: dict[int, np.ndarray], steps: int) -> str:
    seeds = sorted(series)
    lines = ["step," + ",".join(f"seed_{s}" for s in seeds)]
    for k in range(steps):
        lines.append(f"{k}," + ",".join(f"{series[s][k]:.6g}" for s in seeds))
    return "\n".join(lines) + "\n"


def make_figure(series: dict[int, np.ndarray], system: System, out: Path) -> Path:
    """loop.png: the residual against time, every seed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for seed in sorted(series):
        t = np.arange(series[seed].size) / system.rate * 1e3
        ax.plot(t, series[seed], lw=0.8, label=f"seed {seed}")
    ax.axvline(SKIP / system.rate * 1e3, color="grey", lw=0.6, ls=":")
    ax.set_xlabel("time (ms)")
    ax.set_ylabel("residual rms (nm)")
    ax.set_yscale("log")
    ax.set_title(f"{system.path.name}: {system.controller}, gain {system.gain:g}", fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "loop.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_summary(rows: list[dict], system: System, out: Path, steps: int, seconds: float) -> Path:
    """summary.md: the system and the numbers of results.csv, nothing else."""
    lines = [f"# {system.path.name}", "", system.describe() + ".", ""]
    lines += [f"{len(rows)} atmosphere(s) of {steps} frames, scored after {SKIP}; Strehl at "
              f"{system.science_wavelength * 1e6:.3g} µm.", ""]  # fmt: skip
    lines += ["| seed | residual (nm) | Strehl | diverged at |", "|---|---|---|---|"]
    for r in rows:
        diverged = "" if int(r["diverged"]) < 0 else str(int(r["diverged"]))
        lines.append(f"| {int(r['seed'])} | {r['residual_nm']:.1f} | {r['strehl']:.3f} | {diverged} |")
    good = [r for r in rows if int(r["diverged"]) < 0]
    if good:
        mean = math.sqrt(float(np.mean([r["residual_nm"] ** 2 for r in good])))
        lines += ["", f"Mean residual over the runs that did not diverge: {mean:.1f} nm "
                  f"(Strehl {np.mean([r['strehl'] for r in good]):.3f})."]  # fmt: skip
    if system.ignored:
        lines += ["", "Keys of the file not used: " + ", ".join(system.ignored) + "."]
    lines += ["", f"{seconds:.1f} s."]
    path = out / "summary.md"
    write_atomically(path, "\n".join(lines) + "\n")
    return path
