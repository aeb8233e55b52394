"""What every `wfrecon` command shares: the argument types (ranges, lists, bounded numbers), the
run options of the studies, the checks made before any work (outputs writable, never an input),
the Dask executor, and the one way a study is run and reported. Bad input raises ``UsageError``
(exit 2 with one line).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from .._core import MAX_N, MemoryLimitError

#: How long the command waits for a dask scheduler before saying it cannot reach it (s).
DASK_CONNECT_SECONDS = 10


class UsageError(Exception):
    """Bad input the command has validated: exit 2 with the message."""


class Parser(argparse.ArgumentParser):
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
    bad = [v for v in values if not 2 <= v <= MAX_N]
    if bad:
        raise argparse.ArgumentTypeError(f"expected phase points per side from 2 to {MAX_N}, got {bad[0]}")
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


def add_run_options(p, default_out, *, trials: bool = True):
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


def executor(args):
    """(client, executor) for --dask ADDRESS, or (None, None): connected before any folder is made."""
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
    return client, client.getexecutor()


def study_errors():
    """The errors a study raises for its parameters (exit 2)."""
    from ..studies.runner import StudyError

    return (StudyError, MemoryLimitError)


def run_report(run, args, extra_files: str = "", **options) -> None:
    """Runs a report study (paper, noise, loop) with the run options of `args` (and the
    study's own `options`; the trials by default) and says what it wrote."""
    check_writable(args.out, folder=True)
    client, pool = executor(args)
    try:
        result = run(
            args.out,
            **(options or {"trials": args.trials}),
            seed=args.seed,
            workers=args.workers,
            executor=pool,
            resume=args.resume,
            progress=not args.no_progress,
        )
    except study_errors() as e:
        raise UsageError(str(e)) from None
    finally:
        if client is not None:
            client.close()
    print(
        f"wrote {result['csv'].name}, {extra_files}{', '.join(p.name for p in result['figures'])} and "
        f"{result['summary'].name} in {args.out} ({result['seconds']:.1f} s)"
    )


def check_out(out: Path) -> None:
    from ..files import is_fits

    if out.suffix != ".npy" and not is_fits(out):
        raise UsageError(f"--out {out}: expected a file name ending in .npy or .fits")
    if out.is_dir() or not out.parent.is_dir():
        raise UsageError(f"--out {out}: expected a .npy or .fits file in an existing folder")


def report_paths(out: Path) -> tuple[Path, Path, Path]:
    """The phase file and the OUT.json and OUT.png written beside it."""
    stem = out.with_name(out.name[: -len(".fits.gz")] if out.name.lower().endswith(".fits.gz") else out.stem)
    return out, stem.with_suffix(".json"), stem.with_suffix(".png")


def same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (a.exists() and b.exists() and a.samefile(b))
    except OSError:
        return False


def check_outputs_are_not_inputs(outputs, inputs) -> None:
    """An output that names an input (itself, through a link, or by another path) would
    destroy it: refused before anything is read or written."""
    for o in outputs:
        for option, i in inputs:
            if i is not None and same_file(Path(o), Path(i)):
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
