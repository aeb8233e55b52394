"""`wfrecon loop`: the closed loop with every reconstructor, against gain, photons and wind.

The system (the configuration OOPAO was checked against, ``benches/peer_oopao_loop.py``): an 8 m
circular pupil, 20 x 20 Fried lenslets (those whose centres are inside it), a Gaussian
mirror of 21 x 21 actuators (coupling 0.35), von Kármán turbulence (r0 = 0.15 m at 500 nm, L0 =
25 m) in one frozen-flow layer, 1 kHz, an integrator with delay 2. Controllers (``CONTROLLERS``):
least squares, Fourier (extension boundary), the lenslet-model Wiener filter and the dense lenslet
MAP (both told r0, L0 and the slope noise), CuReD, each followed by the mirror's fit, and the
interaction-matrix TSVD (cut-off 1e-2).

Three scans, each point ``seeds`` independent atmospheres of ``steps`` frames, scored after
``SKIP`` frames (the loop's convergence): the residual rms over the pupil (nm, each step's
variance averaged) and the mean Maréchal Strehl in H band (1.65 µm):

1. gain 0.1-0.8 (geometric sensor, 10 m/s);
2. photons per lenslet per frame 3-1000 (the diffractive sensor: 8 x 8 pixels per lenslet at
   Nyquist, centre of gravity thresholded at 10 % of the peak, 0.5 e- read noise; gain 0.5,
   10 m/s); MAP and Wiener are told the slope noise measured on flat-wavefront frames at that
   flux;
3. wind 5-40 m/s (geometric, gain 0.5).

The geometric sensor is noise-free: MAP and Wiener are told ``MODEL_NOISE`` (0.1 rad per pitch),
a regulariser. Every run is one CSV row (results.csv, appended as it completes; ``resume``
completes an interrupted folder); the base runs (gain 0.5, geometric, 10 m/s, first seed) are
run again at the end for the Strehl-against-time figure and the PSF, into timeseries.csv and
psf.npz. Figures: loop.png, strehl_time.png, psf.png; summary.md states only numbers computed
from those files.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import functools
import math
import time
import warnings
from pathlib import Path

import numpy as np

from .._core import Geometry
from ..atmosphere.frozen_flow import MAX_SCREEN_SIDE, FrozenFlow, screen_side
from ..control.loop import Loop
from ..correction.interaction import interaction_matrix
from ..correction.mirror import DeformableMirror
from ..reconstruction.registry import REGISTRY, build_reconstructor, options_for
from ..sensing.centroiding import phase_mask
from ..sensing.shack_hartmann import ShackHartmann
from ..system.pupil import circular_mask
from .runner import FolderLock, StudyError, read_csv_rows, run_tasks, start_folder, write_atomically

LENSLETS = 20
DIAMETER = 8.0  # metres
OVERSAMPLE = 8
R0, L0 = 0.15, 25.0  # metres, at WAVELENGTH
WAVELENGTH = 500e-9  # metres: the sensing wavelength, where r0 is given
SCIENCE = 1.65e-6  # metres: H band, the Strehl's wavelength
RATE = 1000.0  # Hz
DELAY = 2
BASE_GAIN, BASE_WIND = 0.5, 10.0
GAINS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8)
PHOTONS = (3.0, 10.0, 30.0, 100.0, 1000.0)
WINDS = (5.0, 10.0, 20.0, 40.0)
READ_NOISE = 0.5  # electrons rms, the diffractive scan
LENSLET_PIXELS = 8
THRESHOLD = 0.1  # the diffractive scan's thresholded centre of gravity: 10 % of each spot's peak
MODEL_NOISE = 0.1  # rad per pitch: what MAP and Wiener are told about the noise-free geometric sensor
SKIP = 100  # frames of convergence left out of the scores
#: The controllers the study runs unless told (registry names; any of ``REGISTRY`` may be asked).
CONTROLLERS = ("lsq", "fourier", "wiener", "map", "cured", "im-tsvd")
#: What every registry reconstructor is given here (each takes its own: ``options_for``).
BOUNDARY, ALIASING, CUTOFF = "extension", True, 1e-2


def label(name: str) -> str:
    """A controller's name in figures and summaries: the registry's, with this study's options."""
    entry = REGISTRY[name]
    detail = " (extension)" if "boundary" in entry.takes and not entry.prior else ""
    detail += " (lenslet model)" if "aliasing" in entry.takes else ""
    return f"{entry.label}{detail}" + (" + fit" if entry.output == "phase" else "")


LABELS = {name: label(name) for name in REGISTRY}
KNOBS = {"gain": GAINS, "photons": PHOTONS, "wind": WINDS}
COLUMNS = ["controller", "knob", "value", "seed", "residual_nm", "strehl_h", "diverged", "seconds"]
#: The files the study writes besides meta.json (``study.claim_folder``).
OUTPUTS = ("results.csv", "timeseries.csv", "psf.npz", "loop.png", "strehl_time.png", "psf.png", "summary.md")


def system_geometry():
    """The study's geometry: 20 x 20 Fried lenslets (those with centres inside the 8 m pupil)."""
    lenslets = circular_mask(LENSLETS, diameter=LENSLETS)  # centres inside the 8 m circle
    return Geometry("fried", LENSLETS + 1, mask=phase_mask("fried", lenslets), pitch=DIAMETER / LENSLETS)


@functools.lru_cache(maxsize=16)
def system_parts(photons: float | None):
    """The sensor, mirror and interaction matrix (cached per worker process)."""
    g = system_geometry()
    if photons is None:
        sensor = ShackHartmann(g, OVERSAMPLE)
    else:
        sensor = ShackHartmann(
            g,
            OVERSAMPLE,
            optics="diffractive",
            lenslet_pixels=LENSLET_PIXELS,
            photons=photons,
            read_noise=READ_NOISE,
            centroid="tcog",
            threshold=THRESHOLD,
        )
    dm = DeformableMirror(g, influence="gaussian", coupling=0.35)
    return g, sensor, dm, interaction_matrix(sensor, dm)


@functools.lru_cache(maxsize=16)
def slope_noise(photons: float | None) -> float:
    """The slope noise the optimal reconstructors are told, rad/m: MODEL_NOISE for the
    geometric sensor, else the standard deviation of the slopes of 20 flat-wavefront frames."""
    g, sensor, _, _ = system_parts(photons)
    if photons is None:
        return MODEL_NOISE / g.pitch
    flat = np.zeros((20, sensor.lattice_size, sensor.lattice_size))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # the dark lenslets outside the pupil
        sx, sy = sensor.slopes(flat)
    v = np.stack([g.stack_slopes(a, b) for a, b in zip(sx, sy, strict=True)])
    return float(np.std(v - v.mean(axis=0)))


@functools.lru_cache(maxsize=64)
def _controller(name: str, photons: float | None):
    """The registry's reconstructor ``name`` for this system (cached per worker process)."""
    g, _, _, im = system_parts(photons)
    available = {
        "boundary": BOUNDARY, "r0": R0, "L0": L0, "noise": slope_noise(photons), "aliasing": ALIASING,
        "interaction": im, "cutoff": CUTOFF,
    }  # fmt: skip
    return build_reconstructor(name, g, **options_for(name, available))


def scoring_pupil(sensor) -> np.ndarray:
    """The lattice samples inside the 8 m circle, where the study scores the residual."""
    size = sensor.lattice_size
    yy, xx = np.mgrid[:size, :size]
    centre = (LENSLETS + 1) * OVERSAMPLE / 2  # the lenslet array's centre, samples
    radius = DIAMETER / 2 / (sensor.geometry.pitch / OVERSAMPLE)
    return (yy - centre) ** 2 + (xx - centre) ** 2 <= radius**2


def run_one(controller: str, knob: str, value: float, seed: int, steps: int, master: int, keep: bool = False):
    """One loop run: (row, result if keep)."""
    started = time.perf_counter()
    gain, wind, photons = BASE_GAIN, BASE_WIND, None
    if knob == "gain":
        gain = value
    elif knob == "wind":
        wind = value
    else:
        photons = value
    g, sensor, dm, _ = system_parts(photons)
    rec = _controller(controller, photons)
    rng = np.random.default_rng([master, seed, int(wind * 1000)])
    atm = FrozenFlow(sensor, r0=R0, L0=L0, layers=[(1.0, wind, 0.0)], rate=RATE, rng=rng, steps=steps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a gain scan crosses the stable range on purpose
        loop = Loop(atm, sensor, rec, dm, gain=gain, delay=DELAY, wavelength=WAVELENGTH, pupil=scoring_pupil(sensor))
        result = loop.run(steps, progress=False)
    diverged = result.diverged is not None
    row = {
        "controller": controller,
        "knob": knob,
        "value": value,
        "seed": seed,
        # A diverged run has no residual to speak of: NaN, and the step it diverged at.
        "residual_nm": math.nan if diverged else result.mean_residual_nm(SKIP),
        "strehl_h": math.nan if diverged else float(result.strehl(SCIENCE)[SKIP:].mean()),
        "diverged": result.diverged if diverged else -1,
        "seconds": time.perf_counter() - started,
    }
    return row, (result if keep else None)


def screen_check(steps: int, knobs) -> None:
    """The frozen flow's screens for the fastest wind of the plan over ``steps`` frames, checked
    before anything runs (FrozenFlow refuses one beyond MAX_SCREEN_SIDE, minutes into a study)."""
    wind = max([BASE_WIND, *(WINDS if "wind" in knobs else ())])
    g = system_geometry()
    size, pixel = g.n * OVERSAMPLE + 1, g.pitch / OVERSAMPLE
    side = screen_side(size, pixel, wind, RATE, steps)
    if side > MAX_SCREEN_SIDE:
        longest = int((MAX_SCREEN_SIDE - size - 2) * RATE * pixel / wind) + 1
        raise StudyError(
            f"steps: {steps} frames of a {wind:g} m/s wind need a screen of {side} samples (at most "
            f"{MAX_SCREEN_SIDE}); at most {longest} steps{' with the wind scan' if 'wind' in knobs else ''}"
        )


def plan(seeds: int, controllers=CONTROLLERS, knobs=tuple(KNOBS)) -> list[tuple[str, str, float, int]]:
    """The runs: (controller, knob, value, seed), every controller at every value of each knob."""
    points = [(knob, v) for knob, values in KNOBS.items() if knob in knobs for v in values]
    return [(c, knob, v, s) for knob, v in points for c in controllers for s in range(seeds)]


def _key(row) -> tuple:
    return (row["controller"], row["knob"], float(row["value"]), int(row["seed"]))


def _read_rows(path: Path, wanted: set) -> tuple[list[dict], int]:
    """The complete, valid rows of a results file that the plan wants, and how many lines were
    dropped (junk, strays, rows whose numbers are out of range: a negative or infinite
    residual, a Strehl outside [0, 1], a diverged run with a residual)."""
    rows: list[dict] = []
    raw_rows = read_csv_rows(path)
    for raw in raw_rows:
        try:
            numbers = {c: float(raw[c]) for c in ("value", "residual_nm", "strehl_h", "seconds")}
            row: dict = {**raw, **numbers, "seed": int(raw["seed"]), "diverged": int(raw["diverged"])}
        except (TypeError, ValueError, KeyError):
            continue
        if _key(row) in wanted and _valid_row(row) and _key(row) not in {_key(r) for r in rows}:
            rows.append(row)
    return rows, len(raw_rows) - len(rows)


def _valid_row(row: dict) -> bool:
    residual, strehl, seconds = row["residual_nm"], row["strehl_h"], row["seconds"]
    if not (math.isfinite(seconds) and seconds >= 0 and row["diverged"] >= -1):
        return False
    if row["diverged"] >= 0:
        return math.isnan(residual) and math.isnan(strehl)
    return math.isfinite(residual) and residual >= 0 and 0.0 <= strehl <= 1.0


# Every study's entry point takes the same run options (out, seed, workers, executor, resume,
# progress) with the same numpydoc lines, and passes them to the one runner: declared boilerplate.
def run_loop_study(
    out,
    *,
    seeds: int = 2,
    steps: int = 500,
    seed: int = 0,
    workers: int | None = None,
    executor: cf.Executor | None = None,
    resume: bool = False,
    progress: bool = True,
    controllers=CONTROLLERS,
    knobs=tuple(KNOBS),
) -> dict:
    """Run the three scans into ``out`` (module notes) and write the figures and summary.

    Parameters
    ----------
    out : str or pathlib.Path
        Output folder.
    seeds : int
        Atmospheres per point.
    steps : int
        Frames per run (> ``SKIP``).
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
    controllers : sequence of str
        Registry names (default ``CONTROLLERS``).
    knobs : sequence of str
        Some of ``KNOBS`` ("gain", "photons", "wind"); the base runs are made in any case.

    Returns
    -------
    dict
        Paths ("csv", "figures", "summary") and "seconds".

    Raises
    ------
    StudyError
        An existing results folder without ``resume``, or one made with other settings.
    """
    out = Path(out)
    if steps <= SKIP:
        raise StudyError(f"steps: expected more than the {SKIP} frames of convergence left out, got {steps}")
    unknown = [c for c in controllers if c not in REGISTRY]
    if unknown:
        raise StudyError(f"controller {unknown[0]!r}: expected some of {', '.join(REGISTRY)}")
    strange = [k for k in knobs if k not in KNOBS]
    if strange or not knobs:
        raise StudyError(f"knobs: expected some of {', '.join(KNOBS)}, got {', '.join(knobs) or 'none'}")
    screen_check(steps, knobs)
    started = time.perf_counter()
    csv_path = out / "results.csv"
    settings = {"seeds": seeds, "steps": steps, "seed": seed, "controllers": list(controllers), "knobs": list(knobs)}
    start_folder(out, "loop", settings, OUTPUTS, resume)
    with FolderLock(out):
        tasks = plan(seeds, controllers, knobs)
        done, dropped = _read_rows(csv_path, {(c, k, float(v), s) for c, k, v, s in tasks})
        if dropped:
            import sys

            sys.stderr.write(f"loop: {csv_path}: dropped {dropped} line(s) that are not valid rows of this study\n")
        have = {_key(r) for r in done}
        todo = [t for t in tasks if (t[0], t[1], float(t[2]), t[3]) not in have]
        # Rewrite the kept rows (drops junk lines), then append each new row as it completes.
        write_atomically(csv_path, _csv_text(done))
        runs = run_tasks(
            run_one, [(*t, steps, seed) for t in todo], total=len(tasks), done=len(done), label="loop",
            progress=progress, unit="run", workers=workers, executor=executor,
        )  # fmt: skip
        with open(csv_path, "a", newline="") as f:
            writer = csv.DictWriter(f, COLUMNS)
            for _, (row, _) in runs:
                writer.writerow(row)
                f.flush()
                done.append(row)
        # The plan's order, whatever order the runs finished in: the same settings give the same rows.
        order = {(c, k, float(v), s): i for i, (c, k, v, s) in enumerate(tasks)}
        done.sort(key=lambda r: order[_key(r)])
        write_atomically(csv_path, _csv_text(done))
        base = {c: run_one(c, "gain", BASE_GAIN, 0, steps, seed, keep=True)[1] for c in controllers}
        write_base(base, out)
        seconds = time.perf_counter() - started
        stats = aggregate(done)
        figures = make_figures(stats, base, out)
        summary = write_summary(stats, base, out, seeds, steps, seconds)
    return {"csv": csv_path, "figures": figures, "summary": summary, "seconds": seconds}


def write_base(base: dict, out: Path) -> None:
    """The base runs' data behind the figures and the summary's first table: timeseries.csv
    (per step and controller: residual nm, Strehl H) and psf.npz (each controller's
    long-exposure PSF at 1.65 µm, float32, perfect peak = 1)."""
    import io

    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["step", "controller", "residual_nm", "strehl_h"])
    for c, result in base.items():
        for k, (nm, s) in enumerate(zip(result.residual_nm, result.strehl(SCIENCE), strict=True)):
            writer.writerow([k, c, f"{nm:.6g}", f"{s:.6g}"])
    write_atomically(out / "timeseries.csv", buffer.getvalue())
    psfs = {c: r.psf(SCIENCE, skip=SKIP).astype(np.float32) for c, r in base.items() if r.diverged is None}
    np.savez_compressed(out / "psf.npz", **psfs)


def _csv_text(rows: list[dict]) -> str:
    import io

    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, COLUMNS)
    writer.writeheader()
    for row in rows:
        writer.writerow({k: row[k] for k in COLUMNS})
    return buffer.getvalue()


def aggregate(rows: list[dict]) -> dict:
    """{(controller, knob): (values, residual_nm, strehl_h, diverged)}: the rms residual and
    mean Strehl over seeds at each knob value, NaN where any seed diverged (``diverged`` True
    there)."""
    groups: dict[tuple, dict[float, list[dict]]] = {}
    for r in rows:
        groups.setdefault((r["controller"], r["knob"]), {}).setdefault(float(r["value"]), []).append(r)
    stats = {}
    for key, by_value in groups.items():
        values = sorted(by_value)
        diverged = np.array([any(int(r["diverged"]) >= 0 for r in by_value[v]) for v in values])
        residual = [math.sqrt(np.mean([r["residual_nm"] ** 2 for r in by_value[v]])) for v in values]
        strehl = [float(np.mean([r["strehl_h"] for r in by_value[v]])) for v in values]
        stats[key] = (
            np.array(values),
            np.where(diverged, np.nan, residual),
            np.where(diverged, np.nan, strehl),
            diverged,
        )
    return stats


def make_figures(stats: dict, base: dict, out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FormatStrFormatter

    paths = []
    knobs = [k for k in KNOBS if any((c, k) in stats for c in base)]
    fig, axes = plt.subplots(1, len(knobs), figsize=(5 * len(knobs), 4.5), squeeze=False)
    titles = {"gain": "integrator gain", "photons": "photons per lenslet per frame", "wind": "wind speed (m/s)"}
    for ax, knob in zip(axes[0], knobs, strict=True):
        marks = []  # (knob values, colour) of diverged points, drawn once the axis limits are known
        for c in base:
            if (c, knob) not in stats:
                continue
            values, residual, _, diverged = stats[(c, knob)]
            (line,) = ax.plot(values, residual, "o-", label=LABELS[c], ms=4)
            if diverged.any():
                marks.append((values[diverged], line.get_color()))
        ax.set_xlabel(titles[knob])
        ax.set_ylabel("residual rms (nm)")
        if knob == "photons":
            ax.set_xscale("log")
        ax.set_yscale("log")
        ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))  # nanometres, not 1.35 x 10^2
        ax.yaxis.set_minor_formatter(FormatStrFormatter("%g"))
        ax.grid(alpha=0.3, which="both")
        top = ax.get_ylim()[1]
        for i, (x, colour) in enumerate(marks):
            ax.plot(x, np.full(x.size, top), "x", color=colour, ms=8, mew=2, clip_on=False,
                    label=None if i else "diverged (a seed's loop ran away)")  # fmt: skip
        ax.set_ylim(top=top)
        ax.legend(fontsize="small")
    fig.suptitle(
        f"{LENSLETS} x {LENSLETS} Fried SH, 8 m, r0 {R0} m at 500 nm,\nL0 {L0:g} m, 1 kHz, delay {DELAY}",
        fontsize="medium",
    )
    fig.tight_layout()
    paths.append(out / "loop.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(8, 4.5))
    for c, result in base.items():
        ax.plot(np.arange(result.steps) / RATE, result.strehl(SCIENCE), label=LABELS[c], lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("Strehl at 1.65 µm (Maréchal)")
    ax.set_title(f"gain {BASE_GAIN}, {BASE_WIND:g} m/s, geometric sensor")
    ax.legend(fontsize="small")
    fig.tight_layout()
    paths.append(out / "strehl_time.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)

    converged = [c for c, r in base.items() if r.diverged is None]
    if not converged:
        return paths
    name = "im-tsvd" if "im-tsvd" in converged else converged[0]
    result = base[name]
    psf = result.psf(SCIENCE, skip=SKIP)
    # Pixel = lambda / (psf_pad x the pupil box's side); in lambda / D with D the 8 m pupil.
    box = max(result.pupil_box.shape) * DIAMETER / LENSLETS / OVERSAMPLE  # metres
    pixel = DIAMETER / (result.psf_pad * box)  # lambda / D per pixel
    centre = psf.shape[0] // 2  # the star (fftshift)
    control = LENSLETS / 2  # lambda / (2 d) in lambda / D: a square of the actuators' pitch
    half = min(centre, int(math.ceil(1.6 * control / pixel)))
    crop = psf[centre - half : centre + half + 1, centre - half : centre + half + 1]
    edge = (half + 0.5) * pixel
    fig, ax = plt.subplots(figsize=(6, 5))
    image = ax.imshow(np.log10(np.maximum(crop, 1e-7)), vmin=-5, cmap="magma", origin="lower",
                      extent=(-edge, edge, -edge, edge))  # fmt: skip
    ax.plot([-control, control, control, -control, -control], [-control, -control, control, control, -control],
            "--", color="c", lw=1, label="control radius λ/2d")  # fmt: skip
    fig.colorbar(image, ax=ax, label="log10 PSF (perfect peak = 0)")
    ax.set_title(f"{LABELS[name]}\nlong-exposure Strehl {psf.max():.3f} at 1.65 µm", fontsize="medium")
    ax.set_xlabel("x (λ/D)")
    ax.set_ylabel("y (λ/D)")
    ax.legend(fontsize="small", loc="upper right")
    fig.tight_layout()
    paths.append(out / "psf.png")
    fig.savefig(paths[-1], dpi=100)
    plt.close(fig)
    return paths


def write_summary(stats: dict, base: dict, out: Path, seeds: int, steps: int, seconds: float) -> Path:
    lines = [
        "# wfrecon loop",
        "",
        f"{LENSLETS} x {LENSLETS} Fried Shack-Hartmann on an 8 m pupil, Gaussian DM (coupling 0.35), r0 {R0} m at "
        f"500 nm, L0 {L0:g} m, one layer, {RATE:g} Hz, delay {DELAY}; {seeds} atmospheres x {steps} frames per point, "
        f"the first {SKIP} left out. Residual: rms over the pupil (nm); Strehl: Maréchal at 1.65 µm, mean over frames.",
        "",
        f"## Base configuration (gain {BASE_GAIN}, geometric sensor, {BASE_WIND:g} m/s)",
        "",
        "| controller | residual (nm) | Strehl H | long-exposure Strehl H (first atmosphere) |",
        "|---|---|---|---|",
    ]
    for c, result in base.items():  # the numbers of timeseries.csv and psf.npz
        if result.diverged is not None:
            lines.append(f"| {LABELS[c]} | diverged at step {result.diverged} | - | - |")
            continue
        strehl = float(result.strehl(SCIENCE)[SKIP:].mean())
        lines.append(
            f"| {LABELS[c]} | {result.mean_residual_nm(SKIP):.1f} | {strehl:.3f} | "
            f"{result.long_exposure_strehl(SCIENCE, SKIP):.3f} |"
        )
    if any((c, "gain") in stats for c in base):
        lines += ["", "## Best gain", "", "| controller | best gain | residual (nm) |", "|---|---|---|"]
        for c in base:
            values, residual, _, diverged = stats[(c, "gain")]
            if diverged.all():
                lines.append(f"| {LABELS[c]} | (every gain diverged) | - |")
                continue
            i = int(np.nanargmin(residual))
            lines.append(f"| {LABELS[c]} | {values[i]:g} | {residual[i]:.1f} |")
    for knob, title, unit in (
        ("photons", "Photons (diffractive sensor, gain 0.5)", "ph"),
        ("wind", "Wind (gain 0.5)", "m/s"),
    ):
        if not any((c, knob) in stats for c in base):
            continue
        lines += ["", f"## {title}: residual (nm)", ""]
        lines.append("| controller | " + " | ".join(f"{v:g} {unit}" for v in KNOBS[knob]) + " |")
        lines.append("|---|" + "---|" * len(KNOBS[knob]))
        for c in base:
            _, residual, _, diverged = stats[(c, knob)]
            cells = ("diverged" if d else f"{v:.0f}" for v, d in zip(residual, diverged, strict=True))
            lines.append(f"| {LABELS[c]} | " + " | ".join(cells) + " |")
    lines += ["", f"Ran in {seconds:.0f} s. Figures: loop.png, strehl_time.png, psf.png; every row in results.csv.", ""]
    path = out / "summary.md"
    write_atomically(path, "\n".join(lines))
    return path
