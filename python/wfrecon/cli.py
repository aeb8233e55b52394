"""The `wfrecon` command: paper | sweep | reconstruct | bench.

Bad arguments get one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np


class UsageError(Exception):
    pass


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
        raise argparse.ArgumentTypeError(f"expected an integer, a list like 12,16 or a range like 2:30[:step], got {text!r}") from None
    if not values:
        raise argparse.ArgumentTypeError(f"range {text!r} is empty (start after stop)")
    return values


def float_list(text: str) -> tuple[float, ...]:
    try:
        values = tuple(float(p) for p in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected numbers like 0.05,0.1, got {text!r}") from None
    if any(not (v > 0 and math.isfinite(v)) for v in values):
        raise argparse.ArgumentTypeError(f"expected finite numbers > 0, got {text!r}")
    return values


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


def _add_run_options(p, default_out):
    p.add_argument("--trials", type=positive_int, default=100, help="Monte Carlo trials per point (default 100)")
    p.add_argument("--seed", type=nonnegative_int, default=0, help="master seed; every trial derives from it (default 0)")
    p.add_argument("--out", type=Path, default=Path(default_out), help=f"output folder (default {default_out})")
    p.add_argument("--workers", type=positive_int, default=None, help="local worker processes (default: all cores)")
    p.add_argument("--dask", metavar="ADDRESS", default=None, help="run on a dask.distributed scheduler, e.g. tcp://host:8786")
    p.add_argument("--resume", action="store_true", help="complete an interrupted run in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def build_parser() -> argparse.ArgumentParser:
    from . import study

    parser = _Parser(prog="wfrecon", description="Wavefront reconstruction from slopes: the paper's study, sweeps, reconstruction of real data.")
    parser.add_argument("--version", action="version", version=f"wfrecon {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="{paper,sweep,reconstruct,bench}", parser_class=_Parser)

    p = sub.add_parser("paper", help="reproduce the paper's Figs. 3-6 (results.csv, fig3..6.png, summary.md)",
                       description="Reproduce Roopashree, Vyas & Prasad's Monte Carlo study: least squares and Fourier "
                                   "(periodic and extension) in the three geometries against N = 2..30 at M = 12, and "
                                   "Fourier at N = 20 against M. Writes results.csv, meta.json, fig3.png..fig6.png and summary.md.")
    _add_run_options(p, "results/paper")

    p = sub.add_parser("sweep", help="a custom Monte Carlo sweep into OUT/results.csv",
                       description="Sweep methods x geometries x boundaries x N x (M or r0) x trials; one CSV row per trial.")
    p.add_argument("--method", type=name_list(study.METHODS), default=("lsq", "fourier"), help="lsq,fourier")
    p.add_argument("--geometry", type=name_list(study.GEOMETRIES), default=study.GEOMETRIES, help="fried,hudgin,southwell")
    p.add_argument("--boundary", type=name_list(study.BOUNDARIES), default=("extension",), help="Fourier boundaries: periodic,extension,mirror,gerchberg")
    p.add_argument("--n", type=int_range, default=tuple(range(2, 31)), help="phase points per side: 2:30[:step] or 8,16 (default 2:30)")
    p.add_argument("--m", type=int_range, default=(12,), help="phase randomness M for phase-randomness screens (default 12)")
    p.add_argument("--screen", choices=study.SCREENS, default="phase-randomness", help="screen model (default phase-randomness)")
    p.add_argument("--r0", type=float_list, default=(0.1,), help="von Karman r0 in metres, e.g. 0.05,0.1 (default 0.1)")
    p.add_argument("--L0", type=float, default=math.inf, help="von Karman outer scale in metres (default inf: Kolmogorov)")
    p.add_argument("--aperture", type=float, default=1.0, help="aperture side in metres for von Karman screens (default 1)")
    p.add_argument("--noise", type=float, default=0.0, help="white slope noise, std in phase per pitch-length (default 0)")
    p.add_argument("--iterations", type=nonnegative_int, default=10, help="Gerchberg iterations (default 10)")
    _add_run_options(p, "results/sweep")

    p = sub.add_parser("reconstruct", help="reconstruct a phase from measured slopes in a .npz or .npy file",
                       description="SLOPES is a .npz with arrays sx and sy (2-D, or 3-D stacks of frames), and optionally "
                                   "mask (N x N booleans) and pitch; or a .npy holding the stacked valid-slope vector "
                                   "[valid sx, valid sy] (1-D, or 2-D frames x slopes). Shapes follow the geometry: "
                                   "Fried sx, sy (N-1, N-1); Hudgin sx (N, N-1), sy (N-1, N); Southwell (N, N).")
    p.add_argument("slopes", type=Path, metavar="SLOPES")
    p.add_argument("--geometry", required=True, choices=study.GEOMETRIES)
    p.add_argument("--n", type=int, default=None, help="phase points per side (needed for .npy input)")
    p.add_argument("--method", choices=("lsq", "fourier"), default="lsq")
    p.add_argument("--boundary", choices=study.BOUNDARIES, default="extension", help="Fourier boundary (default extension)")
    p.add_argument("--pitch", type=float, default=None, help="pitch h (default: the file's pitch, else 1)")
    p.add_argument("--out", type=Path, default=Path("phase.npy"), help="output .npy (default phase.npy)")

    p = sub.add_parser("bench", help="time wfrecon against numpy/scipy side by side and print ratios",
                       description="Side-by-side timings in one process with OPENBLAS_NUM_THREADS=1.")
    p.add_argument("--quick", action="store_true", help="small sizes only")
    p.add_argument("--only", default=None, help="comma-separated sections (lsq,fourier)")
    return parser


def _version():
    from . import __version__

    return __version__


def _executor(args):
    if args.dask is None:
        return None, None
    try:
        from distributed import Client
    except ImportError:
        raise UsageError("--dask needs dask.distributed: pip install 'wfrecon[dask]'") from None
    try:
        client = Client(args.dask, timeout=10)
    except Exception as e:  # noqa: BLE001 - any connection failure is a usage problem here
        raise UsageError(f"cannot reach the dask scheduler at {args.dask}: {e}") from None
    return client, client.get_executor()


def cmd_paper(args):
    from .paper import run_paper

    client, executor = _executor(args)
    try:
        result = run_paper(args.out, trials=args.trials, seed=args.seed, workers=args.workers, executor=executor,
                           resume=args.resume, progress=not args.no_progress)
    finally:
        if client is not None:
            client.close()
    print(f"wrote {result['csv']}, {', '.join(p.name for p in result['figures'])} and {result['summary'].name} "
          f"in {args.out} ({result['seconds']:.1f} s)")


def cmd_sweep(args):
    from .study import Sweep, run_study

    sweep = Sweep(methods=args.method, geometries=args.geometry, boundaries=args.boundary, n=args.n, m=args.m,
                  r0=args.r0, screen=args.screen, trials=args.trials, noise=args.noise, L0=args.L0,
                  aperture=args.aperture, gerchberg_iterations=args.iterations)
    client, executor = _executor(args)
    try:
        path = run_study(sweep, args.out, seed=args.seed, workers=args.workers, executor=executor, resume=args.resume,
                         progress=not args.no_progress, label="sweep")
    finally:
        if client is not None:
            client.close()
    print(f"wrote {path}")


def cmd_reconstruct(args):
    import wfrecon as wfr

    if not args.slopes.exists():
        raise UsageError(f"{args.slopes}: no such file")
    mask, pitch = None, args.pitch
    try:
        data = np.load(args.slopes, allow_pickle=False)
    except Exception as e:  # noqa: BLE001
        raise UsageError(f"{args.slopes}: not a .npy/.npz file numpy can read ({e})") from None
    if isinstance(data, np.lib.npyio.NpzFile):
        if "sx" not in data or "sy" not in data:
            raise UsageError(f"{args.slopes}: expected arrays 'sx' and 'sy', found {', '.join(data.files) or 'none'}")
        sx, sy = data["sx"], data["sy"]
        mask = data["mask"] if "mask" in data else None
        if pitch is None and "pitch" in data:
            pitch = float(data["pitch"])
        # N from the shape of sx: Fried (N-1, N-1), Hudgin (N, N-1), Southwell (N, N).
        if sx.ndim < 2:
            raise UsageError(f"{args.slopes}: sx must be 2-D (or a 3-D stack), got shape {sx.shape}")
        inferred = {"fried": sx.shape[-1] + 1, "hudgin": sx.shape[-2], "southwell": sx.shape[-1]}[args.geometry]
        n = args.n if args.n is not None else inferred
        g = wfr.Geometry(args.geometry, n, mask=mask, pitch=pitch or 1.0)
    else:
        if args.n is None:
            raise UsageError("a .npy of stacked slopes needs --n")
        g = wfr.Geometry(args.geometry, args.n, pitch=pitch or 1.0)
        vec = np.atleast_2d(data)
        if vec.shape[-1] != g.n_slopes:
            raise UsageError(f"{args.slopes}: expected {g.n_slopes} stacked slopes for {args.geometry} N={args.n}, got {vec.shape[-1]}")
        mx, my = g.slope_masks()
        sx = np.zeros((len(vec),) + mx.shape)
        sy = np.zeros((len(vec),) + my.shape)
        sx[:, mx] = vec[:, : mx.sum()]
        sy[:, my] = vec[:, mx.sum():]
        if data.ndim == 1:
            sx, sy = sx[0], sy[0]
    rec = wfr.LeastSquares(g) if args.method == "lsq" else wfr.Fourier(g, boundary=args.boundary)
    phase = rec.reconstruct(sx, sy)
    np.save(args.out, phase)
    print(f"wrote {args.out}: phase {phase.shape}, {args.method} {args.geometry} N={g.n}")


def cmd_bench(args):
    from . import bench

    bench.main(["--quick"] * args.quick + (["--only", args.only] if args.only else []))


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    from .study import StudyError

    try:
        {"paper": cmd_paper, "sweep": cmd_sweep, "reconstruct": cmd_reconstruct, "bench": cmd_bench}[args.command](args)
    except (UsageError, StudyError, ValueError, TypeError, OSError) as e:
        sys.stderr.write(f"wfrecon {args.command}: error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("wfrecon: interrupted; rerun with --resume to complete the results\n")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
