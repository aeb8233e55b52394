"""Monte Carlo studies: screens -> sensor -> reconstructors -> scores, swept over parameters.

A study is a set of trials, one CSV row each: (method, geometry, boundary, model, screen,
n, m, r0, noise, trial) and the scores. Trials sharing a screen (same screen parameters, n
and trial) run together as a *unit*, so every method, geometry and noise level sees the same
screen, and every noise level the same normal draws (scaled): comparisons across them are
paired.

Noise is in rad per pitch: the standard deviation of the phase difference a slope error
implies across one lenslet (slope noise in rad per metre times the pitch in metres), so that
one number means the same at every N. ``map`` and ``wiener`` know the truth: the screen's r0
and L0 and the row's noise (their ``model``: "lenslet", the lenslet-mean slopes with their
aliasing, or "point", the geometry's point model); they need von Kármán screens.

Reproducibility: a screen's randomness derives from the seed and the screen's own
parameters (phase randomness: m and trial; von Kármán: r0, n and trial) and slope noise
from those plus the geometry, through ``numpy.random.SeedSequence``, never from the order
of work. A finished ``results.csv`` is written in the canonical order of the plan (the
sweeps' order of screens, N, M or r0, trials and combinations), so the same parameters and
seed give the same bytes whatever the worker count, the executor (Dask) or interruptions.

Durability: while a study runs, rows are appended to ``OUT/results.csv`` as units finish
(one write and flush per unit, by the single process that owns the file; a lock on
``OUT/.lock`` keeps a second run out of the folder). A run killed at any moment loses at
most the units in flight; ``resume=True`` drops a torn last line and any row that is not
a valid row of this study (with a message saying how many), computes only the missing
rows, and rewrites the file in canonical order when every row is in (temp file + rename,
so a crash then leaves the old file or the new one, never half of one).
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import functools
import json
import math
import os
import sys
import time
import warnings
import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import metrics
from .._core import (
    BOUNDARIES,
    CENTROID_METHODS,
    DEFAULT_ITERATIONS,
    DEFAULT_MEMORY_LIMIT,
    GEOMETRIES,
    MAX_ITERATIONS,
    MAX_N,
    Geometry,
)
from ..atmosphere import screens
from ..reconstruction.registry import PHASE_RECONSTRUCTORS, REGISTRY, build_reconstructor, options_for
from ..sensing.centroiding import METHOD_PARAMETERS
from ..sensing.shack_hartmann import ShackHartmann
from ..system import validation
from .runner import FolderLock, StudyError, claim_folder, execute, human_bytes, progress_bar, versions, write_atomically

COLUMNS = [
    "method",
    "geometry",
    "boundary",
    "model",
    "screen",
    "n",
    "m",
    "r0",
    "noise",
    "optics",
    "centroid",
    "photons",
    "trial",
    "correlation",
    "rms",
    "strehl",
]
KEY_COLUMNS = COLUMNS[:13]
SCORE_COLUMNS = COLUMNS[13:]
#: The study's reconstructors (names of the CLI's --method): the registry's phase reconstructors:
#: least squares, Fourier, CuReD (Fried only: its rows are made for Fried geometries and skipped
#: for the others), the minimum-variance MAP (dense; "map-sparse": the sparse point-model one with
#: a biharmonic prior) and the Wiener Fourier filter (these von Kármán only).
METHODS = PHASE_RECONSTRUCTORS
#: What MAP and Wiener assume the slopes are: lenslet means (aliasing known) or points.
MODELS = ("lenslet", "point")
#: Methods with a boundary, and methods with a prior (r0, L0, noise) and a model.
BOUNDED_METHODS = tuple(n for n in METHODS if "boundary" in REGISTRY[n].takes)
PRIOR_METHODS = tuple(n for n in METHODS if REGISTRY[n].prior)
# GEOMETRIES and BOUNDARIES: the extension's, imported above (the sweep's choices are all of them).
SCREENS = ("phase-randomness", "von-karman")
OPTICS = ("geometric", "diffractive")
CENTROIDS: tuple[str, ...] = CENTROID_METHODS
#: A study refuses to start when one screen would take more than this (bytes): the lattice
#: of (n * oversample + 1)² samples and the FFT grid a von Kármán screen is made on.
SCREEN_MEMORY_LIMIT = DEFAULT_MEMORY_LIMIT


@dataclass(frozen=True)
class Sweep:
    """A cartesian sweep. ``m`` applies to phase-randomness screens, ``r0`` (metres, over an
    aperture of ``aperture`` metres with outer scale ``L0``) to von Kármán screens.
    ``boundaries`` apply to Fourier and Wiener, ``models`` to MAP and Wiener; ``noise``:
    slope-noise levels in rad per pitch (module notes)."""

    methods: tuple[str, ...] = ("lsq", "fourier")
    geometries: tuple[str, ...] = GEOMETRIES
    boundaries: tuple[str, ...] = ("extension",)
    models: tuple[str, ...] = ("lenslet",)
    n: tuple[int, ...] = tuple(range(2, 31))
    m: tuple[int, ...] = (12,)
    r0: tuple[float, ...] = (0.1,)
    screen: str = "phase-randomness"
    trials: int = 100
    noise: tuple[float, ...] = (0.0,)
    oversample: int = 8
    aperture: float = 1.0
    L0: float = math.inf
    gerchberg_iterations: int = DEFAULT_ITERATIONS
    #: The sensor: "geometric" (exact lenslet-mean slopes) or "diffractive" (camera spots,
    #: Fried and Southwell): ``lenslet_pixels`` at ``sampling`` pixels per lambda/d,
    #: ``photons`` per lenslet per frame (inf: noiseless), ``read_noise`` (e- rms), each of
    #: ``centroids`` (with ``threshold``, ``fwhm``, ``window`` where the method needs them).
    optics: str = "geometric"
    photons: tuple[float, ...] = (math.inf,)
    read_noise: float = 0.0
    centroids: tuple[str, ...] = ("cog",)
    lenslet_pixels: int = 8
    sampling: float = 2.0
    threshold: float | None = None
    fwhm: float | None = None
    window: int | None = None

    def detector(self) -> tuple:
        """The sensor settings shared by every row (part of a unit's settings)."""
        if self.optics == "geometric":
            return ()
        return (self.lenslet_pixels, self.sampling, self.read_noise, self.threshold, self.fwhm, self.window)

    def __post_init__(self):
        if validation.is_real(self.noise):  # one level
            object.__setattr__(self, "noise", (self.noise,))
        for name, values, allowed in [
            ("method", self.methods, METHODS),
            ("geometry", self.geometries, GEOMETRIES),
            ("boundary", self.boundaries, BOUNDARIES),
            ("model", self.models, MODELS),
        ]:
            if not values:
                raise ValueError(f"{name}: expected at least one of {', '.join(allowed)}, got none")
            for v in values:
                if v not in allowed:
                    raise ValueError(f"unknown {name} {v!r}: expected one of {', '.join(allowed)}")
        if self.screen not in SCREENS:
            raise ValueError(f"unknown screen {self.screen!r}: expected one of {', '.join(SCREENS)}")
        if not self.n or any(_not_int(v) or not 2 <= v <= MAX_N for v in self.n):
            raise ValueError(f"n: expected integers from 2 to {MAX_N}, got {list(self.n)}")
        if self.screen == "phase-randomness" and (not self.m or any(_not_int(v) or v < 1 for v in self.m)):
            raise ValueError(f"m: expected integers >= 1, got {list(self.m)}")
        if self.screen == "von-karman" and (not self.r0 or any(not _positive(v) for v in self.r0)):
            raise ValueError(f"r0: expected finite numbers > 0 (metres), got {list(self.r0)}")
        if _not_int(self.trials) or self.trials < 1:
            raise ValueError(f"trials: expected an integer >= 1, got {self.trials!r}")
        if not self.noise or not all(validation.is_real(v) and math.isfinite(v) and v >= 0 for v in self.noise):
            raise ValueError(
                f"noise: expected finite numbers >= 0 (slope noise, rad per pitch), got {list(self.noise)!r}"
            )
        prior = [m for m in self.methods if m in PRIOR_METHODS]
        for method in self.methods:
            kinds = REGISTRY[method].kinds
            if not any(kind in kinds for kind in self.geometries):
                raise ValueError(
                    f"method {method!r}: expected the {' or '.join(map(repr, kinds))} geometry among the geometries"
                )
        if prior and self.screen != "von-karman":
            raise ValueError(
                f"method {prior[0]!r}: expected --screen von-karman (it is built for the screens' r0 and L0), "
                f"got {self.screen!r}"
            )
        if _not_int(self.oversample) or self.oversample < 2 or self.oversample % 2:
            raise ValueError(f"oversample: expected an even integer >= 2, got {self.oversample!r}")
        if not _positive(self.aperture):
            raise ValueError(f"aperture: expected a finite number > 0 (metres), got {self.aperture!r}")
        if not (validation.is_real(self.L0) and self.L0 > 0 and not math.isnan(self.L0)):
            raise ValueError(f"L0: expected a number > 0 or inf (metres), got {self.L0!r}")
        if _not_int(self.gerchberg_iterations) or not 0 <= self.gerchberg_iterations <= MAX_ITERATIONS:
            raise ValueError(
                f"iterations: expected an integer from 0 to {MAX_ITERATIONS}, got {self.gerchberg_iterations!r}"
            )
        if self.optics not in OPTICS:
            raise ValueError(f"unknown optics {self.optics!r}: expected one of {', '.join(OPTICS)}")
        if self.optics == "diffractive":
            self._check_detector()

    def _check_detector(self) -> None:
        if "hudgin" in self.geometries:
            raise ValueError("optics 'diffractive': expected fried and southwell geometries (Hudgin has no lenslets)")
        if not self.photons or not all(validation.is_real(v) and v > 0 and not math.isnan(v) for v in self.photons):
            raise ValueError(
                f"photons: expected numbers > 0 per lenslet per frame (inf: noiseless), got {self.photons}"
            )
        if not self.centroids:
            raise ValueError(f"centroid: expected at least one of {', '.join(CENTROIDS)}, got none")
        # The sensor checks the rest (pixels, sampling, each photon level with the read
        # noise, each centroider's parameter) for every sensor the rows will make, before
        # any file is written; a centroider's parameter without that centroider is an error.
        for name, owner in METHOD_PARAMETERS.items():
            if getattr(self, name, None) is not None and owner not in self.centroids:
                raise ValueError(f"{name}: applies to centroid {owner!r}, which is not among {list(self.centroids)}")
        g = Geometry(self.geometries[0], 4)
        for photons in self.photons:
            for c in self.centroids:
                ShackHartmann(
                    g, oversample=self.oversample, optics="diffractive", lenslet_pixels=self.lenslet_pixels,
                    sampling=self.sampling, photons=None if math.isinf(photons) else photons,
                    read_noise=self.read_noise, centroid=c, **_own_options(c, self.threshold, self.fwhm, self.window),
                )  # fmt: skip

    def screen_bytes(self, n: int) -> int:
        """Bytes of one trial's screen at this n: the lattice (float64) and, for von
        Kármán, its padded FFT grid (complex128 half spectrum, float32 normals, the real
        screen)."""
        samples = n * self.oversample + 1
        lattice = 8 * samples**2
        if self.screen == "von-karman":
            size = 2 * samples  # screens.von_karman's default pad
            lattice += (16 + 8 + 8) * size * (size // 2 + 1) + 8 * size * size
        return lattice

    def screen_values(self) -> list[tuple[int | str, float | str]]:
        if self.screen == "phase-randomness":
            return [(m, "") for m in self.m]
        return [("", r0) for r0 in self.r0]

    def combos(self) -> list[tuple]:
        """(method, geometry, boundary, model, noise, optics, centroid, photons) of every row
        of a screen (centroid and photons "" for geometric optics)."""
        if self.optics == "geometric":
            sensors: list[tuple[str, str, float | str]] = [("geometric", "", "")]
        else:
            sensors = [("diffractive", c, float(ph)) for ph in self.photons for c in self.centroids]
        out = []
        for optics, centroid, photons in sensors:
            for noise in self.noise:
                for method in self.methods:
                    for geometry in self.geometries:
                        if geometry not in REGISTRY[method].kinds:  # CuReD: Fried's rows only
                            continue
                        for boundary in self.boundaries if method in BOUNDED_METHODS else ("",):
                            for model in _models(method, self.models):
                                out.append((method, geometry, boundary, model, float(noise), optics, centroid, photons))
        return out


@dataclass(frozen=True)
class Unit:
    """Trials sharing one screen: all combos for (screen, n, m, r0, trial)."""

    screen: str
    n: int
    m: int | str
    r0: float | str
    trial: int
    combos: tuple[tuple, ...]
    settings: tuple = field(default=())  # (oversample, aperture, L0, iterations, seed, detector)

    def key(self, combo: tuple) -> tuple:
        method, geometry, boundary, model, noise, optics, centroid, photons = combo
        return row_key(
            method, geometry, boundary, model, self.screen, self.n, self.m, self.r0, noise, optics, centroid, photons,
            self.trial,
        )  # fmt: skip


def _not_int(v) -> bool:
    return not validation.is_integer(v)


def _positive(v) -> bool:
    return validation.is_real(v) and math.isfinite(v) and v > 0


def row_key(method, geometry, boundary, model, screen, n, m, r0, noise, optics, centroid, photons, trial) -> tuple:
    """The identity of a row, in the string form it has in the CSV."""
    return (
        str(method), str(geometry), str(boundary), str(model), str(screen),
        str(n), str(m), _fmt(r0), _fmt(noise), str(optics), str(centroid), _fmt(photons), str(trial),
    )  # fmt: skip


def _fmt(v) -> str:
    if isinstance(v, str):
        return v
    return repr(float(v))


def plan_units(sweeps: list[Sweep], seed: int) -> list[Unit]:
    """Units of the union of sweeps, trials shared by several sweeps counted once."""
    grouped: dict[tuple, dict] = {}
    for sw in sweeps:
        settings = (sw.oversample, sw.aperture, sw.L0, sw.gerchberg_iterations, seed, sw.detector())
        for m, r0 in sw.screen_values():
            for n in sw.n:
                for trial in range(sw.trials):
                    k = (sw.screen, n, m, r0, trial, settings)
                    grouped.setdefault(k, {}).update(dict.fromkeys(sw.combos()))
    return [
        Unit(screen, n, m, r0, trial, tuple(combos), settings)
        for (screen, n, m, r0, trial, settings), combos in grouped.items()
    ]


def _code(text: str) -> int:
    return zlib.crc32(text.encode())


def seeded_generator(seed: int, *parts) -> np.random.Generator:
    """A generator determined by the seed and the given parameters alone."""
    ints = [seed]
    for p in parts:
        if isinstance(p, str):
            ints.append(_code(p))
        elif isinstance(p, float):
            ints.append(_code(repr(p)))
        else:
            ints.append(int(p))
    return np.random.default_rng(np.random.SeedSequence(ints))


def _models(method: str, models: tuple[str, ...]) -> tuple[str, ...]:
    """The model column of a method's rows: none without a prior, always "point" for the
    sparse MAP (its biharmonic prior is of the point model)."""
    if method not in PRIOR_METHODS:
        return ("",)
    return ("point",) if method == "map-sparse" else models


@functools.lru_cache(maxsize=256)
def _reconstructor(method, kind, n, pitch, boundary, model, iterations, r0, L0, noise):
    """The study's reconstructor for one combination; noise in rad per pitch (MAP and Wiener
    take it in rad per metre: noise / pitch)."""
    g = Geometry(kind, n, pitch=pitch)
    available = {
        "boundary": boundary, "iterations": iterations if boundary == "gerchberg" else None,
        "r0": r0, "L0": L0, "noise": None if r0 is None else noise / pitch, "aliasing": model == "lenslet",
    }  # fmt: skip
    return build_reconstructor(method, g, **options_for(method, available))


def run_unit(unit: Unit) -> list[dict]:
    """Runs one unit; returns its rows (dicts with COLUMNS)."""
    oversample, aperture, L0, iterations, seed, detector = unit.settings
    n = unit.n
    samples = n * oversample + 1
    if unit.screen == "phase-randomness":
        pitch = 1.0
        m = int(unit.m)
        screen = screens.phase_randomness(m, samples, rng=seeded_generator(seed, "phase-randomness", m, unit.trial))
    else:
        pitch = aperture / n
        screen = screens.von_karman(
            samples,
            pixel_scale=pitch / oversample,
            r0=float(unit.r0),
            L0=L0,
            rng=seeded_generator(seed, "von-karman", float(unit.r0), n, unit.trial),
        )
    rows = []
    truth = None
    by_sensor: dict[tuple, tuple] = {}
    for method, kind, boundary, model, noise, optics, centroid, photons in unit.combos:
        sensor_key = (kind, centroid, photons)
        if sensor_key not in by_sensor:
            g = Geometry(kind, n, pitch=pitch)
            if optics == "geometric":
                sh = ShackHartmann(g, oversample=oversample)
            else:
                p, sampling, read_noise, threshold, fwhm, window = detector
                # The detector's draws depend on the screen, geometry and photons, not on the
                # centroider: every centroider sees the same frame.
                sh = ShackHartmann(
                    g, oversample=oversample, optics="diffractive", lenslet_pixels=p, sampling=sampling,
                    photons=None if math.isinf(photons) else photons, read_noise=read_noise, centroid=centroid,
                    **_own_options(centroid, threshold, fwhm, window),
                    rng=seeded_generator(
                        seed, "detector", unit.screen, unit.m, _fmt(unit.r0), n, unit.trial, kind, float(photons)
                    ),
                )  # fmt: skip
            if optics == "geometric":
                sx, sy = sh.slopes(screen)
            else:  # a lenslet that caught no photon reads slope 0, as a real-time system would
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)
                    sx, sy = (np.nan_to_num(v, nan=0.0) for v in sh.slopes(screen))
            # One draw of normals per geometry, scaled for every noise level.
            rng = seeded_generator(seed, "noise", unit.screen, unit.m, _fmt(unit.r0), n, unit.trial, kind)
            by_sensor[sensor_key] = (sx, sy, rng.standard_normal(sx.shape), rng.standard_normal(sy.shape))
            if truth is None:
                truth = sh.truth(screen)
        sx, sy, zx, zy = by_sensor[sensor_key]
        if noise > 0:
            sx, sy = sx + (noise / pitch) * zx, sy + (noise / pitch) * zy
        r0 = float(unit.r0) if unit.r0 != "" else None  # phase randomness: no r0
        rec = _reconstructor(method, kind, n, pitch, boundary, model, iterations, r0, L0, noise)
        est = rec.reconstruct(sx, sy)
        rms = metrics.residual_rms(truth, est)
        rows.append(
            {
                "method": method,
                "geometry": kind,
                "boundary": boundary,
                "model": model,
                "screen": unit.screen,
                "n": n,
                "m": unit.m,
                "r0": unit.r0,
                "noise": noise,
                "optics": optics,
                "centroid": centroid,
                "photons": photons,
                "trial": unit.trial,
                "correlation": metrics.correlation(truth, est),
                "rms": rms,
                "strehl": math.exp(-rms * rms),
            }
        )
    return rows


def plot_photons(rows: list[dict], path: Path) -> Path:
    """Correlation and residual rms (rad) against photons per lenslet, a line per
    reconstructor, geometry and centroider (means over trials and the other parameters;
    noiseless rows drawn as dashed levels)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    groups: dict[tuple, dict[float, list[tuple[float, float]]]] = {}
    for r in rows:
        if r["optics"] != "diffractive":
            continue
        label = (r["method"], r["geometry"], r["centroid"], r["boundary"], r["model"])
        groups.setdefault(label, {}).setdefault(float(r["photons"]), []).append(
            (float(r["correlation"]), float(r["rms"]))
        )
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    for (method, geometry, centroid, boundary, model), by_photons in sorted(groups.items()):
        name = " ".join(v for v in (method, boundary, model, geometry, centroid) if v)
        finite = sorted(k for k in by_photons if math.isfinite(k))
        corr = [np.mean([c for c, _ in by_photons[k]]) for k in finite]
        rms = [np.sqrt(np.mean([e * e for _, e in by_photons[k]])) for k in finite]
        (line,) = left.plot(finite, corr, "o-", label=name)
        right.plot(finite, rms, "o-", color=line.get_color(), label=name)
        if math.inf in by_photons:
            noiseless = by_photons[math.inf]
            left.axhline(np.mean([c for c, _ in noiseless]), color=line.get_color(), ls="--", lw=0.8)
            right.axhline(np.sqrt(np.mean([e * e for _, e in noiseless])), color=line.get_color(), ls="--", lw=0.8)
    for ax, what in ((left, "correlation with the truth"), (right, "residual rms (rad)")):
        ax.set_xscale("log")
        ax.set_xlabel("photons per lenslet per frame")
        ax.set_ylabel(what)
        ax.grid(alpha=0.3)
    right.set_yscale("log")
    right.legend(fontsize=7)
    fig.suptitle("diffractive Shack-Hartmann spots: reconstruction against photons (dashed: noiseless)")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def run_units(units: list[Unit]) -> list[dict]:
    """Worker entry point: a chunk of units."""
    return [row for unit in units for row in run_unit(unit)]


def _own_options(centroid: str, threshold, fwhm, window) -> dict:
    """The one parameter of ``centroid`` (threshold for tcog, ...) a sweep's sensor takes."""
    given = {"threshold": threshold, "fwhm": fwhm, "window": window}
    return {k: v for k, v in given.items() if METHOD_PARAMETERS[k] == centroid}


def csv_line(row: dict, columns: list[str] = COLUMNS) -> str:
    values = []
    for c in columns:
        v = row[c]
        values.append(_fmt(v) if isinstance(v, float) else str(v))
    return ",".join(values) + "\n"


def read_results(path: Path, repair: bool = False) -> list[dict]:
    """Rows of a results.csv. With ``repair``, a torn last line (no newline: the run was
    killed mid-write) is cut off the file first."""
    if not path.exists():
        return []
    data = path.read_bytes()
    end = data.rfind(b"\n") + 1
    if repair and end < len(data):
        with open(path, "r+b") as f:
            f.truncate(end)
    text = data[:end].decode(errors="replace")
    return list(csv.DictReader(text.splitlines()))


def _valid_lines(path: Path, wanted: dict[tuple, int]) -> tuple[dict[tuple, str], int]:
    """The lines of an existing results.csv that are rows of this study, by key (the
    first of duplicates), and how many lines were dropped: a torn last line, junk, a
    wrong column count, a key the study does not plan, or a score that is not a number."""
    if not path.exists():
        return {}, 0
    lines = path.read_bytes().decode(errors="replace").split("\n")
    dropped = 1 if lines[-1] else 0  # no newline at the end: a line torn by a kill
    body = lines[1:-1] if lines[0] == ",".join(COLUMNS) else lines[:-1]
    kept: dict[tuple, str] = {}
    for line in body:
        try:
            fields = next(csv.reader([line]), [])
        except csv.Error:  # NUL bytes, a stray carriage return: junk, dropped like the rest
            fields = []
        key = tuple(fields[: len(KEY_COLUMNS)])
        ok = len(fields) == len(COLUMNS) and key in wanted and key not in kept
        if ok:
            try:
                ok = _valid_scores(*(float(v) for v in fields[len(KEY_COLUMNS) :]))
            except ValueError:
                ok = False
        if ok:
            kept[key] = line + "\n"
        elif line:
            dropped += 1
    return kept, dropped


def _valid_scores(correlation: float, rms: float, strehl: float) -> bool:
    """Scores a trial can have: a correlation in [-1, 1] (NaN when a side has no variation), a
    finite rms >= 0, and a Strehl in [0, 1] (exp(-rms²))."""
    corr_ok = math.isnan(correlation) or abs(correlation) <= 1.0 + 1e-12  # rounding of a perfect fit
    return corr_ok and math.isfinite(rms) and rms >= 0 and 0.0 <= strehl <= 1.0


def _check_screen_memory(sweeps: list[Sweep]) -> None:
    for sw in sweeps:
        n = max(sw.n)
        needed = sw.screen_bytes(n)
        if needed > SCREEN_MEMORY_LIMIT:
            samples = n * sw.oversample + 1
            raise StudyError(
                f"n = {n}: one {sw.screen} screen of {samples} x {samples} samples (oversample {sw.oversample}) "
                f"would need {human_bytes(needed)}, above the {human_bytes(SCREEN_MEMORY_LIMIT)} a study allows per "
                "screen; "
                f"choose a smaller --n"
            )


def _check_map_memory(sweeps: list[Sweep]) -> None:
    """The lenslet MAP is dense: refuse a plan whose matrices would not fit."""
    for sw in sweeps:
        if "map" not in sw.methods:
            continue
        for kind in sw.geometries:
            g = Geometry(kind, max(sw.n))
            need = 8 * (2 * g.n_slopes**2 + 3 * g.n_phase * g.n_slopes)
            if need > DEFAULT_MEMORY_LIMIT:
                raise StudyError(
                    f"n = {g.n}: the dense MAP ({kind}) would need {human_bytes(need)} of matrices, above "
                    f"{human_bytes(DEFAULT_MEMORY_LIMIT)}; use --method map-sparse or a smaller --n"
                )


def run_study(
    sweeps: list[Sweep] | Sweep,
    out: str | os.PathLike,
    *,
    seed: int = 0,
    workers: int | None = None,
    executor: cf.Executor | None = None,
    resume: bool = False,
    progress: bool = True,
    label: str = "study",
    outputs=(),
) -> Path:
    """Runs the sweeps into ``out/results.csv`` (+ ``meta.json``); returns the CSV path.

    ``workers``: local processes (default: all cores; 1 runs in this process).
    ``executor``: any concurrent.futures.Executor instead, e.g. a dask.distributed
    ``client.get_executor()``. ``resume``: complete an interrupted run in ``out``.
    ``outputs``: the report's other files (names or glob patterns), which a folder not
    written by this study must not hold (``claim_folder``).
    """
    sweeps = [sweeps] if isinstance(sweeps, Sweep) else list(sweeps)
    if _not_int(seed) or seed < 0:
        raise ValueError(f"seed: expected an integer >= 0, got {seed!r}")
    if workers is not None and (_not_int(workers) or workers < 1):
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    _check_screen_memory(sweeps)
    _check_map_memory(sweeps)
    out = Path(out)
    csv_path, meta_path = out / "results.csv", out / "meta.json"
    parameters = {"label": label, "seed": seed, "sweeps": [_jsonable(asdict(s)) for s in sweeps]}
    files = ("results.csv", *outputs)
    claim_folder(out, label, parameters, files, resume)  # before the folder is made
    out.mkdir(parents=True, exist_ok=True)
    with FolderLock(out):
        claim_folder(out, label, parameters, files, resume)  # again, now that no other run can start
        if csv_path.exists() and not csv_path.is_file():
            raise StudyError(
                f"{csv_path} is not a file: expected the study's results (remove it or choose another --out)"
            )
        units = plan_units(sweeps, seed)
        order = {u.key(c): i for i, (u, c) in enumerate((u, c) for u in units for c in u.combos)}
        done, dropped = _valid_lines(csv_path, order)
        if dropped:
            sys.stderr.write(f"{label}: {csv_path}: dropped {dropped} line(s) that are not valid rows of this study\n")
        if dropped or csv_path.exists():
            # Start from exactly the valid rows (header first), so that appends follow them.
            write_atomically(csv_path, ",".join(COLUMNS) + "\n" + "".join(done.values()))
        todo = []
        for u in units:
            missing = tuple(c for c in u.combos if u.key(c) not in done)
            if missing:
                todo.append(Unit(u.screen, u.n, u.m, u.r0, u.trial, missing, u.settings))
        meta = {
            "study": label,
            "settings": parameters,
            "versions": versions(),
            "command": sys.argv,
            "units": len(units),
            "rows": len(order),
        }
        write_atomically(meta_path, json.dumps(meta, indent=2) + "\n")
        bar = progress_bar(len(units), len(units) - len(todo), label, progress)
        started = time.perf_counter()
        with open(csv_path, "a", newline="") as f:
            if f.tell() == 0:
                f.write(",".join(COLUMNS) + "\n")
                f.flush()
            for rows, count in _execute(todo, workers, executor):
                f.write("".join(csv_line(r) for r in rows))
                f.flush()
                bar.update(count)
        bar.close()
        # Every row is in: the canonical order, whatever order the units finished in.
        lines, _ = _valid_lines(csv_path, order)
        if len(lines) != len(order):
            raise RuntimeError(f"{csv_path}: {len(lines)} valid rows after the run, expected {len(order)}")
        ordered = sorted(lines.items(), key=lambda kv: order[kv[0]])
        write_atomically(csv_path, ",".join(COLUMNS) + "\n" + "".join(line for _, line in ordered))
        meta["seconds"] = round(time.perf_counter() - started, 3)
        write_atomically(meta_path, json.dumps(meta, indent=2) + "\n")
    return csv_path


def _jsonable(d: dict) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else ("inf" if v == math.inf else v)) for k, v in d.items()}


#: Units are sent to the workers in chunks: about this many chunks per worker (so the last
#: ones finish close together), each of at most MAX_CHUNK_UNITS units (so progress and the
#: rows on disk advance steadily).
CHUNKS_PER_WORKER = 8
MAX_CHUNK_UNITS = 64


def _execute(units: list[Unit], workers: int | None, executor: cf.Executor | None):
    """Yields (rows, units done) as chunks finish."""
    if not units:
        return
    n_workers = workers or os.cpu_count() or 1
    size = max(1, min(MAX_CHUNK_UNITS, len(units) // (n_workers * CHUNKS_PER_WORKER) or 1))
    # Keep units of one N together: a worker then reuses its reconstructors.
    units = sorted(units, key=lambda u: (u.n, str(u.m), str(u.r0), u.trial))
    chunks = [units[i : i + size] for i in range(0, len(units), size)]
    if executor is None and n_workers <= 1:
        chunks = [[u] for u in units]
    for (chunk,), rows in execute(run_units, [(c,) for c in chunks], workers, executor, local=n_workers <= 1):
        yield rows, len(chunk)
