"""The `wfrecon` command: paper | noise | sweep | loop | reconstruct | bench.

Exit codes: 0 done; 2 bad input (arguments, files, parameters that cannot work), with one
line on stderr saying what was expected and what came; 1 anything else (a failure that is
not the user's: the message, and the traceback with --debug); 130 interrupted.
"""

from __future__ import annotations

import argparse
import math
import sys
import zipfile
from pathlib import Path

import numpy as np

from .. import _core
from ..centroiding import CENTROID_METHODS
from ..pipeline import DEFAULT_VALID_FRACTION

#: How long the command waits for a dask scheduler before saying it cannot reach it (s).
DASK_CONNECT_SECONDS = 10


class UsageError(Exception):
    """Bad input the command has validated: exit 2 with the message."""


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


def int_range(text: str) -> tuple[int, ...]:
    """'2:30' (inclusive), '2:30:2', '12' or '12,16,20'."""
    try:
        if ":" in text:
            parts = [int(p) for p in text.split(":")]
            if len(parts) not in (2, 3):
                raise ValueError
            start, stop = parts[0], parts[1]
            step = parts[2] if len(parts) == 3 else 1
            if step <= 0:
                raise argparse.ArgumentTypeError(f"range {text!r}: the step must be positive")
            values = tuple(range(start, stop + 1, step))
        else:
            values = tuple(int(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected an integer, a list like 12,16 or a range like 2:30[:step], got {text!r}"
        ) from None
    if not values:
        raise argparse.ArgumentTypeError(f"range {text!r} is empty (start after stop)")
    return values


def n_range(text: str) -> tuple[int, ...]:
    """int_range within the geometry's 2 .. MAX_N."""
    values = int_range(text)
    bad = [v for v in values if not 2 <= v <= _core.MAX_N]
    if bad:
        raise argparse.ArgumentTypeError(f"expected phase points per side from 2 to {_core.MAX_N}, got {bad[0]}")
    return values


def number_list(example: str, *, allow_zero: bool):
    """Comma-separated finite numbers > 0 (>= 0 with `allow_zero`), e.g. `example`."""
    bound = ">= 0" if allow_zero else "> 0"

    def parse(text: str) -> tuple[float, ...]:
        try:
            values = tuple(float(p) for p in text.split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected numbers like {example}, got {text!r}") from None
        if any(not (math.isfinite(v) and (v >= 0 if allow_zero else v > 0)) for v in values):
            raise argparse.ArgumentTypeError(f"expected finite numbers {bound}, got {text!r}")
        return values

    return parse


float_list = number_list("0.05,0.1", allow_zero=False)
noise_list = number_list("0,1,2,4,8 (rad per pitch)", allow_zero=True)


def number(minimum: float, *, strict: bool, allow_inf: bool = False, what: str = "a number"):
    """A float >= minimum (> with `strict`), finite unless `allow_inf`."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        bound = f"> {minimum:g}" if strict else f">= {minimum:g}"
        if math.isnan(v) or (v <= minimum if strict else v < minimum) or (math.isinf(v) and not allow_inf):
            raise argparse.ArgumentTypeError(f"expected {what} {bound}{' or inf' if allow_inf else ''}, got {text!r}")
        return v

    return parse


def name_list(allowed):
    def parse(text: str) -> tuple[str, ...]:
        values = tuple(v.strip() for v in text.split(",") if v.strip())
        for v in values:
            if v not in allowed:
                raise argparse.ArgumentTypeError(f"unknown {v!r}: expected one of {', '.join(allowed)}")
        if not values:
            raise argparse.ArgumentTypeError("expected at least one name")
        return values

    return parse


def int_at_least(minimum: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if v < minimum:
            raise argparse.ArgumentTypeError(f"expected an integer >= {minimum}, got {v}")
        return v

    return parse


positive_int = int_at_least(1)
nonnegative_int = int_at_least(0)


def _add_run_options(p, default_out, *, trials: bool = True):
    if trials:
        p.add_argument("--trials", type=positive_int, default=100, help="Monte Carlo trials per point (default 100)")
    p.add_argument(
        "--seed", type=nonnegative_int, default=0, help="master seed; every trial derives from it (default 0)"
    )
    p.add_argument("--out", type=Path, default=Path(default_out), help=f"output folder (default {default_out})")
    p.add_argument("--workers", type=positive_int, default=None, help="local worker processes (default: all cores)")
    p.add_argument(
        "--dask", metavar="ADDRESS", default=None, help="run on a dask.distributed scheduler, e.g. tcp://host:8786"
    )
    p.add_argument("--resume", action="store_true", help="complete an interrupted run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    from . import study

    parser = _Parser(
        prog="wfrecon",
        description="Wavefront reconstruction from slopes: the paper's study, sweeps, reconstruction of real data.",
        epilog="Exit codes: 0 done, 2 bad input, 1 failure (--debug shows the traceback), 130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=f"wfrecon {_core.__version__}")
    parser.add_argument("--debug", action="store_true", help="on a failure, show the Python traceback")
    sub = parser.add_subparsers(
        dest="command", metavar="{paper,noise,sweep,loop,adaptive,reconstruct,bench}", parser_class=_Parser
    )

    p = sub.add_parser(
        "paper",
        help="reproduce the paper's Figs. 3-6 (results.csv, fig3..6.png, summary.md)",
        description="Reproduce Roopashree, Vyas & Prasad's Monte Carlo study: least squares and Fourier "
        "(periodic and extension) in the three geometries against N = 2..30 at M = 12, and "
        "Fourier at N = 20 against M. Writes results.csv, meta.json, fig3.png..fig6.png and summary.md.",
    )
    _add_run_options(p, "results/paper")

    p = sub.add_parser(
        "noise",
        help="optimal reconstruction on noisy and aliased slopes (noise.png, aliasing.png, mismatch.png, summary.md)",
        description="Least squares, Fourier, Wiener and MAP (lenslet and point models, dense and sparse) on von "
        "Karman screens (L0 = 25 m, N = 16, pitch 0.15 m): residual rms and Strehl against slope noise "
        "(0-8 rad per pitch) at pitch = r0, against pitch/r0 (0.5-2.5) without noise, and MAP/Wiener built "
        "for r0 = 0.15 m applied to screens of 0.5-2 times that r0, with and without estimate_turbulence "
        "supplying r0, L0 and the noise. Writes results.csv, mismatch.csv, estimates.csv, meta.json, "
        "noise.png, aliasing.png, mismatch.png, estimate.png and summary.md (about 15 s on 2 cores at the defaults).",
    )
    _add_run_options(p, "results/noise")

    from .loop_study import CONTROLLERS

    p = sub.add_parser(
        "loop",
        help="the closed loop with every reconstructor against gain, photons and wind (loop.png, summary.md)",
        description="An 8 m SCAO loop (20 x 20 Fried lenslets, Gaussian DM of 21 x 21 actuators, r0 0.15 m at "
        "500 nm, L0 25 m, one frozen-flow layer, 1 kHz, delay 2) with least squares, Fourier, Wiener, MAP and "
        "CuReD (each followed by the mirror fit) and the interaction-matrix TSVD: residual and H-band Strehl "
        "against the integrator gain (0.1-0.8), photons per lenslet (3-1000, diffractive sensor) and wind "
        "(5-40 m/s). Writes results.csv (one row per run, resumable), meta.json, timeseries.csv, psf.npz, "
        "loop.png, strehl_time.png, psf.png and summary.md (about 2 minutes on 2 cores at the defaults).",
    )
    p.add_argument("--seeds", type=positive_int, default=2, help="atmospheres per point (default 2)")
    p.add_argument("--steps", type=int_at_least(101), default=500, help="frames per run (default 500, 0.5 s)")
    p.add_argument(
        "--controllers",
        type=name_list(CONTROLLERS),
        default=CONTROLLERS,
        help=f"comma-separated, some of {','.join(CONTROLLERS)} (default all)",
    )
    p.add_argument(
        "--knobs",
        type=name_list(("gain", "photons", "wind")),
        default=("gain", "photons", "wind"),
        help="comma-separated scans, some of gain,photons,wind (default all)",
    )
    _add_run_options(p, "results/loop", trials=False)

    p = sub.add_parser(
        "sweep",
        help="a custom Monte Carlo sweep into OUT/results.csv",
        description="Sweep methods x geometries x boundaries x N x (M or r0) x trials; one CSV row per trial.",
    )
    p.add_argument(
        "--method",
        type=name_list(study.METHODS),
        default=("lsq", "fourier"),
        help="lsq,fourier,map,map-sparse,wiener,cured (default lsq,fourier); map (dense), map-sparse (point "
        "model, biharmonic prior, any N) and wiener are built for the screens' r0, L0 and the row's noise "
        "and need --screen von-karman; cured (the cumulative reconstructor, domains of 8 lenslets) is for "
        "fried only",
    )
    p.add_argument(
        "--model",
        type=name_list(study.MODELS),
        default=("lenslet",),
        help="what map and wiener assume the slopes are: lenslet (lenslet means, aliasing modelled) or "
        "point (the geometry's model of eq. 4); default lenslet",
    )
    p.add_argument(
        "--geometry", type=name_list(study.GEOMETRIES), default=study.GEOMETRIES, help=",".join(study.GEOMETRIES)
    )
    p.add_argument(
        "--boundary",
        type=name_list(study.BOUNDARIES),
        default=("extension",),
        help=f"Fourier and Wiener boundaries: {','.join(study.BOUNDARIES)} (default extension)",
    )
    p.add_argument(
        "--n",
        type=n_range,
        default=tuple(range(2, 31)),
        help=f"phase points per side: 2:30[:step] or 8,16 (2 to {_core.MAX_N}; default 2:30)",
    )
    p.add_argument(
        "--m", type=int_range, default=(12,), help="phase randomness M for phase-randomness screens (default 12)"
    )
    p.add_argument(
        "--screen", choices=study.SCREENS, default="phase-randomness", help="screen model (default phase-randomness)"
    )
    p.add_argument("--r0", type=float_list, default=(0.1,), help="von Karman r0 in metres, e.g. 0.05,0.1 (default 0.1)")
    # One add_argument per option, each a declaration of its type, default and help (the same
    # shape over and over: declared boilerplate, the way argparse is written).
    p.add_argument(
        "--L0",
        type=number(0, strict=True, allow_inf=True, what="an outer scale in metres"),
        default=math.inf,
        help="von Karman outer scale in metres (default inf: Kolmogorov)",
    )
    p.add_argument(
        "--aperture",
        type=number(0, strict=True, what="an aperture side in metres"),
        default=1.0,
        help="aperture side in metres for von Karman screens (default 1)",
    )
    p.add_argument(
        "--noise",
        type=noise_list,
        default=(0.0,),
        help="white slope-noise levels, e.g. 0,1,2,4,8: standard deviation in rad per pitch (slope noise "
        "in rad/m times the pitch in m: the phase error it implies across one lenslet); default 0",
    )
    p.add_argument(
        "--iterations",
        type=int_at_least(0),
        default=None,
        help=f"Gerchberg iterations, with --boundary gerchberg (default {_core.DEFAULT_ITERATIONS})",
    )
    spots = p.add_argument_group("camera spots (--optics diffractive)")
    spots.add_argument(
        "--optics",
        choices=study.OPTICS,
        default="geometric",
        help="geometric (exact lenslet-mean slopes, default) or diffractive (camera spots of Fried and Southwell "
        "lenslets, centroided; writes photons.png when several --photons are given)",
    )
    spots.add_argument(
        "--photons",
        type=number_list("10,100,1000", allow_zero=False),
        default=None,
        help="photons per lenslet per frame, e.g. 10,100,1000 (default: noiseless)",
    )
    spots.add_argument(
        "--read-noise",
        type=number(0, strict=False, what="electrons rms"),
        default=0.0,
        help="electrons rms (default 0)",
    )
    spots.add_argument(
        "--centroid",
        type=name_list(study.CENTROIDS),
        default=("cog",),
        help=f"centroiders, e.g. cog,tcog ({','.join(study.CENTROIDS)}; default cog)",
    )
    spots.add_argument("--lenslet-pixels", type=int_at_least(2), default=8, help="pixels per lenslet side (default 8)")
    spots.add_argument(
        "--sampling",
        type=number(0, strict=True, what="pixels per lambda/d"),
        default=2.0,
        help="pixels per lambda/d (default 2: Nyquist)",
    )
    spots.add_argument(
        "--threshold", type=number(0, strict=False, what="a fraction of the peak"), default=None, help="tcog threshold"
    )
    spots.add_argument("--fwhm", type=number(0, strict=True, what="pixels"), default=None, help="wcog FWHM (pixels)")
    spots.add_argument("--window", type=int_at_least(1), default=None, help="brightest-pixel window (pixels)")
    _add_run_options(p, "results/sweep")

    p = sub.add_parser(
        "reconstruct",
        help="reconstruct a phase from measured slopes or camera frames (FITS, .npy, .npz)",
        description="SLOPES is a .npz with arrays sx and sy (2-D, or 3-D stacks of frames), and optionally "
        "mask (N x N booleans) and pitch; a FITS file with image HDUs SX and SY (optionally MASK; PITCH in the "
        "header); or a .npy (or FITS primary image) holding the stacked valid-slope vector "
        "[valid sx, valid sy] (1-D, or 2-D frames x slopes). Shapes follow the geometry: "
        "Fried sx, sy (N-1, N-1); Hudgin sx (N, N-1), sy (N-1, N); Southwell (N, N). "
        "With --images, SLOPES is camera frames instead (a 2-D frame or a 3-D cube, FITS/.npy/.npz): "
        "each lenslet a box of --lenslet-pixels pixels, centroided, the --reference frame's centroids "
        "subtracted, lenslets with at least --valid-fraction of the brightest one's flux used. "
        "Writes the phase (--out, .fits with the parameters in its header, or .npy) and beside it "
        "OUT.json (rms, PV and Noll Zernike coefficients 1-21 per frame, over the valid points, unit "
        "radius N/2 pitches) and OUT.png.",
    )
    p.add_argument("slopes", type=Path, metavar="SLOPES")
    p.add_argument("--geometry", required=True, choices=study.GEOMETRIES)
    p.add_argument("--n", type=int_at_least(2), default=None, help="phase points per side (needed for .npy input)")
    p.add_argument(
        "--method",
        choices=("lsq", "fourier", "map", "cured"),
        default="lsq",
        help="lsq (default), fourier (--boundary), cured (fried only: the cumulative reconstructor), or map: "
        "minimum variance with r0, L0 and noise estimated from "
        "the frames (estimate_turbulence; needs a stack of frames and slopes in rad/m: --pitch in metres, and "
        "with --images --wavelength and --pixel-scale)",
    )
    p.add_argument(
        "--boundary",
        choices=study.BOUNDARIES,
        default=None,
        help="Fourier boundary, with --method fourier (default extension)",
    )
    p.add_argument(
        "--pitch",
        type=number(0, strict=True, what="a pitch"),
        default=None,
        help="lenslet pitch in metres (slopes: default the file's pitch, else 1)",
    )
    p.add_argument("--out", type=Path, default=Path("phase.npy"), help="output .fits or .npy file (default phase.npy)")
    p.add_argument(
        "--aot",
        action="store_true",
        help="SLOPES is an AO Telemetry (AOT) FITS file: its Shack-Hartmann's measurements, in the order its "
        "subaperture mask gives, on --geometry fried (or southwell) lenslets (needs wfrecon[aot])",
    )
    images = p.add_argument_group("camera frames (--images)")
    images.add_argument("--images", action="store_true", help="SLOPES is camera frames: centroid them first")
    images.add_argument("--lenslet-pixels", type=int_at_least(2), default=None, help="pixels per lenslet side")
    images.add_argument("--reference", type=Path, default=None, help="reference frame(s) of a flat wavefront")
    images.add_argument("--centroid", choices=CENTROID_METHODS, default="cog", help="centroiding method (default cog)")
    images.add_argument(
        "--threshold",
        type=number(0, strict=False, what="a fraction of each lenslet's peak"),
        default=None,
        help="tcog: the threshold, a fraction of each lenslet's peak (0 <= T < 1)",
    )
    images.add_argument(
        "--fwhm", type=number(0, strict=True, what="a width in pixels"), default=None, help="wcog weight FWHM in pixels"
    )
    images.add_argument("--window", type=int_at_least(1), default=None, help="brightest-pixel window in pixels")
    images.add_argument(
        "--valid-fraction",
        type=number(0, strict=False, what="a fraction of the brightest lenslet's flux"),
        default=DEFAULT_VALID_FRACTION,
        help="lenslets used: flux (of the reference, else of the frames) at least this fraction of the brightest "
        f"lenslet's (default {DEFAULT_VALID_FRACTION})",
    )
    images.add_argument(
        "--wavelength", type=number(0, strict=True, what="a wavelength in metres"), default=None, help="metres"
    )
    images.add_argument(
        "--pixel-scale",
        type=number(0, strict=True, what="arcseconds per pixel"),
        default=None,
        help="arcseconds of angle per camera pixel; with --pitch and --wavelength the phase is in radians, "
        "without all three it is in centroid pixels x pitches",
    )

    p = sub.add_parser(
        "bench",
        help="time wfrecon against numpy/scipy side by side and print ratios (in a source checkout)",
        description="Side-by-side timings in one process with one BLAS thread: runs benches/compare.py of "
        "the wfrecon source checkout the current folder is in (the baselines are development code, not "
        "part of the installed package; python benches/compare.py is the same).",
    )
    p.add_argument("--quick", action="store_true", help="small sizes only")
    p.add_argument(
        "--only",
        default=None,
        metavar="SECTIONS",
        help="comma-separated sections: lsq,dense,sparse,fourier,screens,optimal,spots,cured,jitter (default all)",
    )
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="PNG",
        help="also time every reconstructor and the numpy/pyfftw baselines against N (16-1024) with the "
        "machine's bandwidth and flop limits, into PNG (log-log); with --only, just those sections before it",
    )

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
    _add_run_options(p, "results/adaptive", trials=False)
    return parser


def _executor(args):
    if args.dask is None:
        return None, None
    try:
        from distributed import Client
    except ImportError:
        raise UsageError("--dask needs dask.distributed: pip install 'wfrecon[dask]'") from None
    try:
        client = Client(args.dask, timeout=DASK_CONNECT_SECONDS)
    except Exception as e:  # noqa: BLE001 - any connection failure is a usage problem here
        raise UsageError(f"cannot reach the dask scheduler at {args.dask}: {e}") from None
    return client, client.get_executor()


def _study_errors():
    """The errors a study raises for its parameters (exit 2)."""
    from .study import StudyError

    return (StudyError, _core.MemoryLimitError)


def _run_report(run, args, extra_files: str = "", **options) -> None:
    """Runs a report study (paper, noise, loop) with the run options of `args` (and the
    study's own `options`; the trials by default) and says what it wrote."""
    check_writable(args.out, folder=True)
    client, executor = _executor(args)
    try:
        result = run(
            args.out,
            **(options or {"trials": args.trials}),
            seed=args.seed,
            workers=args.workers,
            executor=executor,
            resume=args.resume,
            progress=not args.no_progress,
        )
    except _study_errors() as e:
        raise UsageError(str(e)) from None
    finally:
        if client is not None:
            client.close()
    print(
        f"wrote {result['csv'].name}, {extra_files}{', '.join(p.name for p in result['figures'])} and "
        f"{result['summary'].name} in {args.out} ({result['seconds']:.1f} s)"
    )


def cmd_paper(args):
    from .paper import run_paper

    _run_report(run_paper, args)


def cmd_noise(args):
    from .noise_study import run_noise

    _run_report(run_noise, args, extra_files="mismatch.csv, estimates.csv, ")


def cmd_loop(args):
    from .loop_study import run_loop_study

    _run_report(
        run_loop_study,
        args,
        extra_files="timeseries.csv, psf.npz, ",
        seeds=args.seeds,
        steps=args.steps,
        controllers=args.controllers,
        knobs=args.knobs,
    )


def cmd_adaptive(args):
    from .adaptive_study import run_adaptive_study

    _run_report(run_adaptive_study, args, extra_files="seed_K.npz, ", seeds=args.seeds, steps=args.steps)


def cmd_sweep(args):
    from .study import Sweep, run_study

    if args.iterations is not None and "gerchberg" not in args.boundary:
        raise UsageError("--iterations applies to the gerchberg boundary: add --boundary gerchberg or drop it")
    detector = [o for o in ("photons", "read_noise", "threshold", "fwhm", "window") if getattr(args, o)]
    if args.optics == "geometric" and (detector or args.centroid != ("cog",)):
        name = "--" + (detector[0] if detector else "centroid").replace("_", "-")
        raise UsageError(f"{name} applies to camera spots: add --optics diffractive or drop it")
    try:
        sweep = Sweep(
            methods=args.method,
            geometries=args.geometry,
            boundaries=args.boundary,
            n=args.n,
            m=args.m,
            r0=args.r0,
            screen=args.screen,
            trials=args.trials,
            noise=args.noise,
            models=args.model,
            L0=args.L0,
            aperture=args.aperture,
            gerchberg_iterations=_core.DEFAULT_ITERATIONS if args.iterations is None else args.iterations,
            optics=args.optics,
            photons=args.photons or (math.inf,),
            read_noise=args.read_noise,
            centroids=args.centroid,
            lenslet_pixels=args.lenslet_pixels,
            sampling=args.sampling,
            threshold=args.threshold,
            fwhm=args.fwhm,
            window=args.window,
        )
    except ValueError as e:  # Sweep validates every parameter
        raise UsageError(str(e)) from None
    check_writable(args.out, folder=True)
    client, executor = _executor(args)
    try:
        path = run_study(
            sweep,
            args.out,
            seed=args.seed,
            workers=args.workers,
            executor=executor,
            resume=args.resume,
            progress=not args.no_progress,
            label="sweep",
            outputs=("photons.png",),
        )
    except _study_errors() as e:
        raise UsageError(str(e)) from None
    finally:
        if client is not None:
            client.close()
    print(f"wrote {path}")
    if args.optics == "diffractive" and len(sweep.photons) > 1:
        from .study import plot_photons, read_results

        figure = plot_photons(read_results(path), path.with_name("photons.png"))
        print(f"wrote {figure}")


def _load_slope_file(path: Path):
    """np.load of a slope file, with an error that says what the file should be."""
    expected = "expected a .npz with arrays sx and sy, or a .npy of stacked slopes"
    if not path.exists():
        raise UsageError(f"{path}: no such file")
    if path.is_dir():
        raise UsageError(f"{path}: is a folder ({expected})")
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        reason = "it holds Python objects" if "allow_pickle" in str(e) or "pickle" in str(e) else type(e).__name__
        raise UsageError(f"{path}: not a valid slope file ({reason}; {expected})") from None


def _numeric(array: np.ndarray, what: str, ndims: tuple[int, ...]) -> np.ndarray:
    if array.dtype.kind not in "fiu":
        raise UsageError(f"{what}: expected real numbers, got an array of dtype {array.dtype}")
    if array.ndim not in ndims:
        dims = " or ".join(f"{d}-D" for d in ndims)
        raise UsageError(f"{what}: expected a {dims} array, got shape {array.shape}")
    return array


def _slopes_from_aot(args):
    """The Slopes of an AOT file's first Shack-Hartmann (wfrecon.aot.read_aot)."""
    import wfrecon as wfr

    from ..aot import read_aot
    from ..files import FileProblem
    from ..pipeline import Slopes

    if not args.slopes.exists():
        raise FileProblem(f"{args.slopes}: no such file")
    import warnings

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # aotpy's verification notes; a failure raises below
            sx, sy, g, units = read_aot(args.slopes, kind=args.geometry)
    except ImportError as e:
        raise UsageError(str(e)) from None
    except Exception as e:  # noqa: BLE001 - aotpy raises its own kinds for files it cannot read
        raise FileProblem(f"{args.slopes}: not a readable AOT file ({type(e).__name__}: {e})") from None
    if args.pitch is not None:
        g = wfr.Geometry(g.kind, g.n, mask=g.mask, pitch=args.pitch)
    if sx.shape[0] == 1:
        sx, sy = sx[0], sy[0]
    return Slopes(sx, sy, g, f"the file's slope units ({units or 'not stated'}) x the pitch's")


def _read_slopes(args):
    """(geometry, sx, sy) from the SLOPES file and the options."""
    import wfrecon as wfr

    data = _load_slope_file(args.slopes)
    pitch = args.pitch
    if isinstance(data, np.lib.npyio.NpzFile):
        with data:
            if "sx" not in data or "sy" not in data:
                raise UsageError(
                    f"{args.slopes}: expected arrays 'sx' and 'sy', found {', '.join(data.files) or 'none'}"
                )
            sx = _numeric(data["sx"], f"{args.slopes}: sx", (2, 3))
            sy = _numeric(data["sy"], f"{args.slopes}: sy", (2, 3))
            mask = data["mask"] if "mask" in data else None
            if pitch is None and "pitch" in data:
                p = data["pitch"]
                if p.shape != () or p.dtype.kind not in "fiu" or not (np.isfinite(p) and p > 0):
                    raise UsageError(f"{args.slopes}: pitch: expected one finite number > 0, got {p!r}")
                pitch = float(p)
        # N from the shape of sx: Fried (N-1, N-1), Hudgin (N, N-1), Southwell (N, N).
        inferred = {"fried": sx.shape[-1] + 1, "hudgin": sx.shape[-2], "southwell": sx.shape[-1]}[args.geometry]
        n = args.n if args.n is not None else inferred
        try:
            g = wfr.Geometry(args.geometry, n, mask=mask, pitch=1.0 if pitch is None else pitch)
        except (ValueError, TypeError) as e:
            raise UsageError(f"{args.slopes}: {e}") from None
        return g, sx, sy
    return _stacked_slopes(args, data, pitch)


def _check_out(out: Path) -> None:
    from ..files import is_fits

    if out.suffix != ".npy" and not is_fits(out):
        raise UsageError(f"--out {out}: expected a file name ending in .npy or .fits")
    if out.is_dir() or not out.parent.is_dir():
        raise UsageError(f"--out {out}: expected a .npy or .fits file in an existing folder")


def _report_paths(out: Path) -> tuple[Path, Path, Path]:
    """The phase file and the OUT.json and OUT.png written beside it."""
    stem = out.with_name(out.name[: -len(".fits.gz")] if out.name.lower().endswith(".fits.gz") else out.stem)
    return out, stem.with_suffix(".json"), stem.with_suffix(".png")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


def check_outputs_are_not_inputs(outputs, inputs) -> None:
    """An output that names an input (itself, through a link, or by another path) would
    destroy it: refused before anything is read or written."""
    for o in outputs:
        for option, i in inputs:
            if i is not None and _same_file(Path(o), Path(i)):
                raise UsageError(
                    f"output {o} is the {option} file {i}: choose another --out (inputs are never written)"
                )


def check_writable(path: Path, *, folder: bool = False) -> None:
    """That `path` (a file, or with `folder` a folder, which need not exist) can be written, by
    trying in it (or in its nearest existing parent): the checks run before any work, so that no
    run ends in a PermissionError after its computing or leaves a result without its report.
    Nothing is left behind, not even the folder (a run refused later must not leave one)."""
    import tempfile

    try:
        if folder:
            if path.exists() and not path.is_dir():
                raise UsageError(f"{path} is a file: expected a folder for the results; choose another --out")
            existing = path
            while not existing.exists() and existing != existing.parent:
                existing = existing.parent
            with tempfile.TemporaryFile(dir=existing):
                pass
        elif path.exists():
            with open(path, "ab"):
                pass
        else:
            with tempfile.TemporaryFile(dir=path.parent):
                pass
    except OSError as e:
        raise UsageError(f"{path}: cannot write here ({e.strerror or e}); choose another path") from None


def _read_fits_slopes(args):
    """(geometry, sx, sy) from a FITS slope file: image HDUs SX and SY (and MASK), or a
    primary image of stacked slopes; PITCH from the header."""
    import wfrecon as wfr

    from ..files import read_fits

    arrays, header = read_fits(args.slopes)
    pitch = args.pitch
    if pitch is None and "PITCH" in header:
        value = header["PITCH"]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not (math.isfinite(value) and value > 0):
            raise UsageError(f"{args.slopes}: PITCH: expected one finite number > 0, got {value!r}")
        pitch = float(value)
    if "SX" in arrays and "SY" in arrays:
        sx = _numeric(arrays["SX"], f"{args.slopes}: SX", (2, 3))
        sy = _numeric(arrays["SY"], f"{args.slopes}: SY", (2, 3))
        mask = arrays.get("MASK")
        inferred = {"fried": sx.shape[-1] + 1, "hudgin": sx.shape[-2], "southwell": sx.shape[-1]}[args.geometry]
        try:
            g = wfr.Geometry(args.geometry, args.n or inferred, mask=mask, pitch=1.0 if pitch is None else pitch)
        except (ValueError, TypeError) as e:
            raise UsageError(f"{args.slopes}: {e}") from None
        return g, sx.astype(float), sy.astype(float)
    return _stacked_slopes(args, next(iter(arrays.values())), pitch)


def _stacked_slopes(args, data, pitch):
    import wfrecon as wfr

    if args.n is None:
        raise UsageError("a file of stacked slopes needs --n")
    vec = _numeric(data, f"{args.slopes}", (1, 2)).astype(float)
    try:
        g = wfr.Geometry(args.geometry, args.n, pitch=1.0 if pitch is None else pitch)
    except (ValueError, TypeError) as e:
        raise UsageError(str(e)) from None
    if vec.shape[-1] != g.n_slopes:
        raise UsageError(
            f"{args.slopes}: expected {g.n_slopes} stacked slopes for {args.geometry} N={args.n}, got {vec.shape[-1]}"
        )
    sx, sy = g.split_slopes(vec)
    return g, sx, sy


def _slopes_from_frames(args):
    """The frames pipeline's slopes (``pipeline.slopes_from_frames``) for --images, after
    the checks of the options' combinations."""
    from ..pipeline import slopes_from_frames

    if args.geometry == "hudgin":
        raise UsageError("--images: expected --geometry southwell or fried (a lenslet array), got hudgin")
    if args.lenslet_pixels is None:
        raise UsageError("--images needs --lenslet-pixels (pixels per lenslet side)")
    optical = {"--pitch": args.pitch, "--wavelength": args.wavelength, "--pixel-scale": args.pixel_scale}
    missing = [k for k, v in optical.items() if v is None]
    if 0 < len(missing) < 3:
        raise UsageError(f"--pitch, --wavelength and --pixel-scale go together: missing {', '.join(missing)}")
    needs = {
        "tcog": ("--threshold", args.threshold),
        "wcog": ("--fwhm", args.fwhm),
        "brightest": ("--window", args.window),
    }
    if args.centroid in needs and needs[args.centroid][1] is None:
        raise UsageError(f"--centroid {args.centroid} needs {needs[args.centroid][0]}")
    for method, (option, value) in needs.items():
        if value is not None and args.centroid != method:
            raise UsageError(f"{option} applies to --centroid {method}: drop it or add --centroid {method}")
    if args.window is not None and args.window > args.lenslet_pixels:
        raise UsageError(
            f"--window: expected at most --lenslet-pixels = {args.lenslet_pixels} pixels per side, got {args.window}"
        )
    if args.threshold is not None and not args.threshold < 1:
        raise UsageError(f"--threshold: expected a fraction of each lenslet's peak below 1, got {args.threshold}")
    if args.valid_fraction > 1:
        raise UsageError(f"--valid-fraction: expected a fraction in [0, 1], got {args.valid_fraction}")
    try:
        return slopes_from_frames(
            args.slopes, args.lenslet_pixels, args.geometry, reference=args.reference, centroid=args.centroid,
            threshold=args.threshold, fwhm=args.fwhm, window=args.window, valid_fraction=args.valid_fraction,
            pitch=args.pitch, wavelength=args.wavelength, pixel_scale=args.pixel_scale,
        )  # fmt: skip
    except ValueError as e:  # the files (FileProblem) and what the frames hold
        raise UsageError(str(e)) from None


def cmd_reconstruct(args):
    from ..files import FileProblem, is_fits, plot_phase, write_phase, write_report

    out = args.out
    _check_out(out)
    outputs = _report_paths(out)
    check_outputs_are_not_inputs(outputs, [("SLOPES", args.slopes), ("--reference", args.reference)])
    for path in outputs:
        check_writable(path)
    if args.boundary is not None and args.method != "fourier":
        raise UsageError(f"--boundary applies to --method fourier: drop it or add --method fourier (got {args.method})")
    args.boundary = args.boundary or "extension"
    if args.images and args.n is not None:
        raise UsageError("--n applies to stacked slopes; with --images the frames give N (drop --n)")
    if args.aot and (args.images or args.n is not None):
        raise UsageError(
            f"--aot: the file's subaperture mask gives N and the slopes; drop {'--images' if args.images else '--n'}"
        )
    if args.aot and args.geometry not in ("fried", "southwell"):
        raise UsageError(f"--aot: expected --geometry fried or southwell (a lenslet array), got {args.geometry}")
    frame_options = {
        "--lenslet-pixels": args.lenslet_pixels, "--reference": args.reference, "--threshold": args.threshold,
        "--fwhm": args.fwhm, "--window": args.window, "--wavelength": args.wavelength,
        "--pixel-scale": args.pixel_scale, "--centroid": None if args.centroid == "cog" else args.centroid,
        "--valid-fraction": None if args.valid_fraction == DEFAULT_VALID_FRACTION else args.valid_fraction,
    }  # fmt: skip
    given = [k for k, v in frame_options.items() if v is not None]
    if given and not args.images:
        raise UsageError(f"{given[0]} applies to camera frames: add --images or drop it")
    from ..pipeline import Slopes, reconstruct

    try:
        if args.images:
            slopes = _slopes_from_frames(args)
        elif args.aot:
            slopes = _slopes_from_aot(args)
        else:
            g, sx, sy = _read_fits_slopes(args) if is_fits(args.slopes) else _read_slopes(args)
            slopes = Slopes(sx, sy, g, "the slopes' units x the pitch's (rad for rad/m and metres)")
    except FileProblem as e:
        raise UsageError(str(e)) from None
    g, units = slopes.geometry, slopes.units
    if args.method == "cured" and g.kind != "fried":
        raise UsageError(f"--method cured: expected --geometry fried, got {g.kind}")
    if slopes.sx.ndim == 3 and slopes.sx.shape[0] == 0:
        raise UsageError(f"{args.slopes}: holds no frame (a stack of 0): nothing to reconstruct")
    if args.method == "map" and (slopes.sx.ndim != 3 or slopes.sx.shape[0] < 2):
        raise UsageError("--method map estimates r0, L0 and the noise from the frames: expected a stack of frames")
    if args.method == "map" and args.pitch is None and g.pitch == 1.0:
        raise UsageError("--method map needs slopes in rad/m: give --pitch in metres (and with --images the optics)")
    try:
        result = reconstruct(slopes, args.method, boundary=args.boundary if args.method == "fourier" else None)
    except (ValueError, TypeError) as e:  # estimate_turbulence, MAP or the reconstructor refusing these slopes
        raise UsageError(f"{args.slopes}: --method {args.method}: {e}") from None
    phase, turbulence = result.phase, result.turbulence
    # A FITS card holds 80 characters: BUNIT gets a short unit, the full sentence goes in a
    # long-string card (astropy writes CONTINUE cards for it).
    unit_code = "rad" if units == "rad" else ("pixel pitch" if args.images else "slope unit pitch")
    header = {
        "UNITS": (units, None),
        "GEOMETRY": (g.kind, "sampling geometry"),
        "N": (g.n, "phase points per side"),
        "PITCH": (g.pitch, "lenslet pitch (m when the optics are given)"),
        "METHOD": (args.method, "reconstructor"),
        "BUNIT": (unit_code, "phase units (UNITS below says more)"),
        "INPUT": (args.slopes.name[:68], "slopes or frames file"),
        "NFRAMES": (1 if phase.ndim == 2 else phase.shape[0], "frames"),
    }
    if args.method == "fourier":
        header["BOUNDARY"] = (args.boundary, "Fourier boundary")
    if args.images:
        header.update(
            LENSPIX=(args.lenslet_pixels, "pixels per lenslet side"),
            CENTROID=(args.centroid, "centroiding method"),
            VALIDFR=(args.valid_fraction, "valid lenslets: flux fraction of the brightest"),
            NVALID=(slopes.valid_lenslets, "valid lenslets used"),
        )
        for key, value, comment in (
            ("THRESH", args.threshold, "tcog threshold (fraction of peak)"),
            ("FWHM", args.fwhm, "wcog weight FWHM (pixels)"),
            ("WINDOW", args.window, "brightest-pixel window (pixels)"),
            ("WAVELEN", args.wavelength, "wavelength (m)"),
            ("PIXSCALE", args.pixel_scale, "pixel scale (arcsec per pixel)"),
            ("REFFILE", args.reference.name[:68] if args.reference else None, "reference frames"),
        ):
            if value is not None:
                header[key] = (value, comment)
    if turbulence:
        header.update(
            R0=(turbulence["r0"], "estimated r0 (m)"),
            L0=(turbulence["L0"], "estimated L0 (m)"),
            NOISE=(turbulence["noise"], "estimated slope noise (rad/m)"),
        )
    write_phase(out, phase, header)
    mask = g.mask
    _, report_path, figure_path = outputs
    report = {
        "frames": result.report,
        "units": units,
        "zernike": "Noll 1..21 (unit rms on the unit disk), x = column, y = row, unit radius N/2 pitches "
        "centred at ((N-1)/2, (N-1)/2), fitted over the valid points",
        "valid_points": int(mask.sum()),
        "valid_lenslets": slopes.valid_lenslets if args.images else None,
        "geometry": g.kind,
        "n": g.n,
        "pitch": g.pitch,
        "method": args.method,
        "input": str(args.slopes),
        "output": str(out),
        **({"turbulence": turbulence} if turbulence else {}),
    }
    if args.images:
        report.update(
            centroid=args.centroid,
            lenslet_pixels=args.lenslet_pixels,
            reference=None if args.reference is None else str(args.reference),
            wavelength=args.wavelength,
            pixel_scale_arcsec=args.pixel_scale,
        )
    write_report(report_path, report)
    title = f"{args.method} {g.kind} N={g.n}"
    plot_phase(figure_path, phase, units if len(units) < 12 else "see json", title)
    print(
        f"wrote {out}: phase {phase.shape}, {args.method} {g.kind} N={g.n}, pitch {g.pitch}, units {units}; "
        f"{report_path.name} and {figure_path.name} beside it"
    )


BENCH_SCRIPT = Path("benches") / "compare.py"


def find_bench_script(starts: tuple[Path, ...] | None = None) -> Path:
    """benches/compare.py of the source checkout the current folder (or, for an editable
    install, this file) is in: a folder holding it beside Cargo.toml."""
    if starts is None:
        starts = (Path.cwd().resolve(), Path(__file__).resolve().parent)
    for start in starts:
        for folder in (start, *start.parents):
            if (folder / BENCH_SCRIPT).is_file() and (folder / "Cargo.toml").is_file():
                return folder / BENCH_SCRIPT
    raise UsageError(
        f"wfrecon bench runs {BENCH_SCRIPT} of a wfrecon source checkout, which the installed package does "
        f"not include, and none contains {Path.cwd()}: run it from inside a checkout"
    )


def load_bench(script: Path | None = None):
    """The bench harness (``script``, default :func:`find_bench_script`) as a module:
    benches/ is not a package."""
    import importlib.util

    script = find_bench_script() if script is None else script
    spec = importlib.util.spec_from_file_location("wfrecon_bench_compare", script)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def cmd_bench(args):
    bench = load_bench()
    sections = [s for s in (args.only or "").split(",") if s]
    unknown = [s for s in sections if s not in bench.SECTIONS]
    if args.only is not None and (unknown or not sections):
        raise UsageError(
            f"--only {args.only!r}: unknown section {unknown[0]!r}" * bool(unknown)
            + f"{'; ' * bool(unknown)}expected some of {','.join(bench.SECTIONS)}"
        )
    if args.plot is not None:
        if args.plot.suffix.lower() != ".png":
            raise UsageError(f"--plot {args.plot}: expected a file name ending in .png")
        check_writable(args.plot)

    bench.main(
        ["--quick"] * args.quick
        + (["--only", ",".join(sections)] if sections else [])
        + (["--plot", str(args.plot)] if args.plot else [])
    )


COMMANDS = {
    "paper": cmd_paper,
    "noise": cmd_noise,
    "sweep": cmd_sweep,
    "loop": cmd_loop,
    "adaptive": cmd_adaptive,
    "reconstruct": cmd_reconstruct,
    "bench": cmd_bench,
}


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        COMMANDS[args.command](args)
    except UsageError as e:
        sys.stderr.write(f"wfrecon {args.command}: error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("wfrecon: interrupted; rerun with --resume to complete the results\n")
        return 130
    except Exception as e:  # noqa: BLE001 - a real failure: say so, traceback on request
        if args.debug:
            raise
        sys.stderr.write(
            f"wfrecon {args.command}: failed: {type(e).__name__}: {e} (rerun with --debug for the traceback)\n"
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
