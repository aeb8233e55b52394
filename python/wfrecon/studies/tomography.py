"""`wfrecon tomography`: one 8 m telescope in SCAO, GLAO, LTAO and MCAO, side by side over a field.

The system: 16 x 16 Fried lenslets of 0.5 m (geometric, 0.2 rad/m of slope noise at 500 nm, 4
lattice samples per pitch), Gaussian mirrors of coupling 0.3 at the lenslet corners; the
turbulence the Mauna Kea 13N median profile (``PROFILES["mk13n50"]``: 7 layers to 16 km, r0 =
0.186 m at 500 nm, L0 = 30 m), reconstructed on it compressed to ``RECON_LAYERS`` equivalent layers
(the truth has all seven). Sources and mirrors per mode (the asterism: ``count`` sodium laser stars
at 90 km on a ring of ``radius`` arcsec):

* SCAO: one natural star on axis, the ground mirror, fit on axis;
* GLAO: the asterism, the ground mirror, fit on the guide stars' directions (their average);
* LTAO: the asterism, the ground mirror, fit on axis;
* MCAO: the asterism, mirrors at 0 and 11 km (the upper one covers the field's meta-pupil), fit on
  a 5 x 5 grid over the science field (a ring at 0.7 x the field left the corners at Strehl 0:
  the upper mirror is free outside what the fit sees).

Each is a ``Tomography`` (sparse). Science: a 7 x 7 grid of directions over +-``FIELD`` arcsec;
the residual in each (phase minus the mirrors' correction, tip/tilt removed: the laser stars do not
measure it and a natural tip/tilt star's loop is not modelled, so every mode is scored on its high
orders), in nm, and the Strehl at 1.65 um by Maréchal, exp(-(2 pi sigma / lambda)²). The trials
are independent frozen atmospheres (one screen each, no time: the tomographic and fitting error and
the noise, without the servo lag; the closed loop with pseudo-open-loop control is not part of it).
Every case sees the same atmospheres (seeded by trial). Sweeps: LTAO, GLAO and MCAO against the
number of laser stars (3, 4, 6 at 30") and the ring's radius (15, 30, 45" with 4 stars).

Resumable: results.csv holds a row per (case, trial, direction); a case whose rows are all there
is not computed again. Figures strehl_maps.png (the Strehl map per mode at 4 stars on 30") and
sweep.png; summary.md states only numbers computed from results.csv.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import io
import math
import time
from collections import defaultdict
from pathlib import Path

import numpy as np

from .._core import Geometry
from ..atmosphere.frozen_flow import FrozenFlow
from ..atmosphere.profiles import PROFILES
from ..correction.mirror import DeformableMirror
from ..reconstruction.tomography import Tomography, lattice_points, mirrors_matrix
from ..sensing.shack_hartmann import ShackHartmann
from ..system.pupil import circular_mask
from ..system.source import ARCSEC, Source, asterism
from .runner import FolderLock, StudyError, read_csv_rows, run_tasks, start_folder, write_atomically

LENSLETS, PITCH, OVERSAMPLE = 16, 0.5, 4  # an 8 m aperture
NOISE = 0.2  # rad per metre of slope noise, at 500 nm
COUPLING = 0.3
LASER_ALTITUDE = 90e3  # metres
RECON_LAYERS = 4
FIELD = 30.0  # arcsec: the science grid spans +-FIELD
GRID = 7  # science directions per side
SCIENCE_WAVELENGTH = 1.65e-6
HIGH_MIRROR = 11000.0  # metres (NFIRAOS's upper mirror is at 11.8 km; 8 km measured 7 % worse on axis here)
MODES = ("SCAO", "GLAO", "LTAO", "MCAO")
MAIN_COUNT, MAIN_RADIUS = 4, 30.0
COUNTS = (3, 4, 6)
RADII = (15.0, 30.0, 45.0)
COLUMNS = ["mode", "count", "radius", "trial", "x", "y", "residual_nm", "strehl"]
OUTPUTS = ("results.csv", "summary.md", "strehl_maps.png", "sweep.png")


def cases(modes=MODES, sweep: bool = True) -> list[tuple[str, int, float]]:
    """(mode, laser stars, ring radius in arcsec) of every case of ``modes``, the main ones
    first, then (``sweep``) the counts and radii."""
    out = [("SCAO", 1, 0.0)] if "SCAO" in modes else []
    out += [(m, MAIN_COUNT, MAIN_RADIUS) for m in MODES[1:] if m in modes]
    for m in MODES[1:]:
        if sweep and m in modes:
            out += [(m, c, MAIN_RADIUS) for c in COUNTS if c != MAIN_COUNT]
            out += [(m, MAIN_COUNT, r) for r in RADII if r != MAIN_RADIUS]
    return out


def science() -> list[Source]:
    c = np.linspace(-FIELD, FIELD, GRID)
    return [Source((float(x), float(y))) for y in c for x in c]


def _field() -> float:
    """The radius (arcsec) every screen must cover: the science grid's corners and the widest ring."""
    return max(FIELD * math.sqrt(2), max(RADII)) * 1.01


def build(mode: str, count: int, radius: float) -> Tomography:
    """The case's sensors, mirrors and fit (module notes)."""
    g = _geometry()
    stars = [Source()] if mode == "SCAO" else list(asterism(count, radius, altitude=LASER_ALTITUDE))
    sensors = [ShackHartmann(g, oversample=OVERSAMPLE, source=s, noise=NOISE) for s in stars]
    ground = DeformableMirror(g, coupling=COUPLING)
    mirrors = [ground]
    fit: list[Source] = [Source()]
    if mode == "GLAO":
        fit = [Source(s.direction) for s in stars]
    if mode == "MCAO":
        reach = LENSLETS * PITCH / 2 + HIGH_MIRROR * _field() * ARCSEC
        high_n = 2 * math.ceil(reach / PITCH) + 3
        mirrors.append(DeformableMirror(_high_geometry(high_n), coupling=COUPLING, altitude=HIGH_MIRROR))
        c = np.linspace(-FIELD, FIELD, 5)
        fit = [Source((float(x), float(y))) for y in c for x in c]
    profile = PROFILES["mk13n50"]
    return Tomography(sensors, mirrors, r0=profile.r0, L0=profile.L0, profile=profile.compress(RECON_LAYERS), fit=fit)


def _geometry() -> Geometry:
    return Geometry("fried", LENSLETS + 1, mask=circular_mask(LENSLETS + 1), pitch=PITCH)


def _high_geometry(n: int) -> Geometry:
    return Geometry("fried", n, pitch=PITCH)


def run_case(mode: str, count: int, radius: float, trials: int, seed: int) -> list[list]:
    """Every trial of one case: rows of COLUMNS."""
    tomo = build(mode, count, radius)
    sensors, tel = tomo.sensors, tomo.telescope
    xs, ys = lattice_points(tel)
    pupil = tel.pupil.ravel()
    yy, xx = np.nonzero(tel.pupil)
    basis = np.column_stack([np.ones(xx.size), xx, yy])
    projector = np.linalg.pinv(basis)
    sci = science()
    profile = PROFILES["mk13n50"]
    corrections = [(s, mirrors_matrix(tomo.mirrors, s, xs, ys)) for s in sci]
    rows = []
    nm = profile.wavelength * 1e9 / (2 * math.pi)
    for trial in range(trials):
        atm = FrozenFlow(sensors[0], r0=profile.r0, L0=profile.L0, layers=profile.layers(),
                         rng=np.random.default_rng([seed, trial]), steps=1, field=_field())  # fmt: skip
        noise = np.random.default_rng([seed, trial, 1])
        slopes = []
        for s in sensors:
            clean = s.noiseless().measure(atm.screen(0, source=s.source))
            slopes.append(clean + NOISE * noise.standard_normal(clean.size))
        commands = np.concatenate(
            [c[m.geometry.mask] for m, c in zip(tomo.mirrors, tomo.reconstruct(slopes), strict=True)]
        )
        for s, f in corrections:
            e = (atm.screen(0, source=s).ravel() - f @ commands)[pupil]
            e = e - basis @ (projector @ e)
            rms = math.sqrt(float(np.mean(e**2))) * nm
            strehl = math.exp(-((2 * math.pi * rms * 1e-9 / SCIENCE_WAVELENGTH) ** 2))
            rows.append([mode, count, radius, trial, s.direction[0], s.direction[1], rms, strehl])
    return rows


# The run options (workers, executor, resume, progress) are documented in each study's own numpydoc
# block, which the docs build validates per function: declared boilerplate.
def run_tomography_study(out, *, trials: int = 8, modes=MODES, sweep: bool = True, seed: int = 0,
                         workers: int | None = None, executor: cf.Executor | None = None, resume: bool = False,
                         progress: bool = True) -> dict:  # fmt: skip
    """Run every case into ``out`` (module notes), then the figures and the summary.

    Parameters
    ----------
    out : str or pathlib.Path
        Output folder.
    trials : int
        Independent atmospheres per case.
    modes : sequence of str
        Of ``MODES``.
    sweep : bool
        Also the counts and radii of the laser stars (module notes).
    seed : int
        Master seed.
    workers : int, optional
        Local worker processes (default: all cores).
    executor : concurrent.futures.Executor, optional
        Where to run instead (a dask client's).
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
        A mode not in ``MODES``, an existing results folder without ``resume``, or one made with
        other settings.
    """
    out = Path(out)
    modes = tuple(modes)
    unknown = [m for m in modes if m not in MODES]
    if unknown or not modes:
        raise StudyError(f"modes: expected some of {', '.join(MODES)}, got {', '.join(modes) or 'none'}")
    wanted = cases(modes, sweep)
    started = time.perf_counter()
    settings = {"trials": trials, "seed": seed, "modes": list(modes), "sweep": bool(sweep)}
    start_folder(out, "tomography", settings, OUTPUTS, resume)
    csv_path = out / "results.csv"
    with FolderLock(out):
        rows = _read(csv_path, trials)
        done = {(r[0], int(r[1]), float(r[2])) for r in rows}
        per_case: dict[tuple, int] = defaultdict(int)
        for r in rows:
            per_case[(r[0], int(r[1]), float(r[2]))] += 1
        complete = {k for k in done if per_case[k] == trials * GRID * GRID}
        rows = [r for r in rows if (r[0], int(r[1]), float(r[2])) in complete]
        rows = [r for r in rows if (r[0], int(r[1]), float(r[2])) in set(wanted)]
        todo = [c for c in wanted if c not in complete]
        _write(csv_path, rows)
        for _, result in run_tasks(
            run_case, [(*c, trials, seed) for c in todo], total=len(wanted), done=len(wanted) - len(todo),
            label="tomography", progress=progress, unit="case", workers=workers, executor=executor,
        ):  # fmt: skip
            rows += result
            _write(csv_path, rows)
        seconds = time.perf_counter() - started
        table = aggregate(rows)
        figures = [strehl_maps(rows, out), sweep_figure(table, out)]
        summary = write_summary(table, out, trials, seconds, wanted)
    return {"csv": csv_path, "figures": figures, "summary": summary, "seconds": seconds}


def _read(path: Path, trials: int) -> list[list]:
    """The rows on disk that are this study's and sound (others dropped, and said)."""
    rows = []
    for r in read_csv_rows(path):
        try:
            row = [r["mode"], int(r["count"]), float(r["radius"]), int(r["trial"]), float(r["x"]), float(r["y"]),
                   float(r["residual_nm"]), float(r["strehl"])]  # fmt: skip
        except (KeyError, TypeError, ValueError):
            continue
        if row[0] in MODES and 0 <= row[3] < trials and math.isfinite(row[6]) and row[6] >= 0 and 0 <= row[7] <= 1:
            rows.append(row)
    return rows


def _write(path: Path, rows: list[list]) -> None:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(COLUMNS)
    for r in rows:
        writer.writerow([r[0], r[1], f"{r[2]:g}", r[3], f"{r[4]:.6g}", f"{r[5]:.6g}", f"{r[6]:.6g}", f"{r[7]:.6g}"])
    write_atomically(path, buffer.getvalue())


def aggregate(rows: list[list]) -> dict:
    """(mode, count, radius) -> {"on_axis_nm", "field_nm" (rms over the field), "on_axis_strehl",
    "field_strehl" (mean), "map" (GRID x GRID mean Strehl), "trials"}."""
    groups: dict = defaultdict(list)
    for r in rows:
        groups[(r[0], int(r[1]), float(r[2]))].append(r)
    c = np.linspace(-FIELD, FIELD, GRID)
    out = {}
    for key, rs in groups.items():
        a = np.array([[r[4], r[5], r[6], r[7]] for r in rs])
        centre = (np.abs(a[:, 0]) < 1e-9) & (np.abs(a[:, 1]) < 1e-9)
        grid = np.zeros((GRID, GRID))
        for i, y in enumerate(c):
            for j, x in enumerate(c):
                sel = (np.abs(a[:, 0] - x) < 1e-6) & (np.abs(a[:, 1] - y) < 1e-6)
                grid[i, j] = a[sel, 3].mean() if sel.any() else np.nan
        out[key] = {
            "on_axis_nm": float(np.sqrt(np.mean(a[centre, 2] ** 2))),
            "field_nm": float(np.sqrt(np.mean(a[:, 2] ** 2))),
            "on_axis_strehl": float(a[centre, 3].mean()),
            "field_strehl": float(a[:, 3].mean()),
            "map": grid,
            "trials": len({r[3] for r in rs}),
        }
    return out


def strehl_maps(rows: list[list], out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    table = aggregate(rows)
    fig, axes = plt.subplots(1, 4, figsize=(14, 3.8), constrained_layout=True)
    keys = [("SCAO", 1, 0.0)] + [(m, MAIN_COUNT, MAIN_RADIUS) for m in MODES[1:]]
    for ax, key in zip(axes, keys, strict=True):
        if key not in table:
            ax.set_axis_off()
            continue
        im = ax.imshow(table[key]["map"], origin="lower", extent=(-FIELD, FIELD, -FIELD, FIELD), vmin=0, vmax=1,
                       cmap="viridis")  # fmt: skip
        ax.set_title(f"{key[0]}: field mean {table[key]['field_strehl']:.2f}")
        ax.set_xlabel("x (arcsec)")
        if key[0] != "SCAO":
            t = np.linspace(0, 2 * np.pi, key[1], endpoint=False)
            ax.plot(key[2] * np.cos(t), key[2] * np.sin(t), "r*", ms=9, label="laser stars")
    axes[0].set_ylabel("y (arcsec)")
    fig.colorbar(im, ax=axes, label=f"Strehl at {SCIENCE_WAVELENGTH * 1e6:.2f} µm (high orders)")
    path = out / "strehl_maps.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def sweep_figure(table: dict, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(11, 4), constrained_layout=True)
    for mode, colour in zip(MODES[1:], ("C1", "C2", "C3"), strict=True):
        by_count = [(mode, c, MAIN_RADIUS) for c in COUNTS]
        by_radius = [(mode, MAIN_COUNT, r) for r in RADII]
        for ax, keys, axis in ((a, by_count, 1), (b, by_radius, 2)):
            keys = [k for k in keys if k in table]
            x = [k[axis] for k in keys]
            ax.plot(x, [table[k]["field_nm"] for k in keys], "o-", color=colour, label=f"{mode} field")
            ax.plot(x, [table[k]["on_axis_nm"] for k in keys], "s--", color=colour, label=f"{mode} on axis")
    if ("SCAO", 1, 0.0) in table:
        for ax in (a, b):
            ax.axhline(table[("SCAO", 1, 0.0)]["on_axis_nm"], color="k", lw=0.8, ls=":", label="SCAO on axis")
    a.set_xlabel(f'laser stars (ring of {MAIN_RADIUS:g}")')
    a.set_xticks(COUNTS)
    b.set_xlabel(f"ring radius (arcsec, {MAIN_COUNT} stars)")
    for ax in (a, b):
        ax.set_ylabel("high-order residual (nm rms)")
        ax.grid(alpha=0.3)
    b.legend(fontsize=7, ncol=2)
    path = out / "sweep.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_summary(table: dict, out: Path, trials: int, seconds: float, wanted) -> Path:
    lines = [
        "# wfrecon tomography",
        "",
        f"8 m, {LENSLETS} x {LENSLETS} Fried lenslets of {PITCH} m, MK13N median profile (7 layers) reconstructed on "
        f"{RECON_LAYERS}; laser stars at {LASER_ALTITUDE / 1e3:g} km; {trials} independent atmospheres per case; "
        f'science on a {GRID} x {GRID} grid over +-{FIELD:g}"; high-order residual (tip/tilt removed), Strehl at '
        f"{SCIENCE_WAVELENGTH * 1e6:.2f} um by Maréchal. No servo lag (open-loop snapshots).",
        "",
        '| mode | stars | ring (") | on axis (nm) | field rms (nm) | Strehl on axis | Strehl field mean |',
        "|---|---|---|---|---|---|---|",
    ]
    for key in wanted:
        if key not in table:
            continue
        t = table[key]
        lines.append(
            f"| {key[0]} | {key[1]} | {key[2]:g} | {t['on_axis_nm']:.1f} | {t['field_nm']:.1f} | "
            f"{t['on_axis_strehl']:.3f} | {t['field_strehl']:.3f} |"
        )
    lines += ["", f"Computed in {seconds:.0f} s (this run; cases already on disk are not recomputed).", ""]
    path = out / "summary.md"
    write_atomically(path, "\n".join(lines))
    return path
