"""`wfrecon bench`: wfrecon against numpy/scipy/pyfftw side by side (benches/compare.py of a checkout)."""

from __future__ import annotations

from pathlib import Path

from .common import UsageError, check_writable


def add_parser(sub) -> None:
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
        help="comma-separated sections: lsq,dense,sparse,fourier,screens,optimal,lattice,spots,cured,jitter,rtc "
        "(default all)",
    )
    p.add_argument(
        "--plot",
        type=Path,
        default=None,
        metavar="PNG",
        help="also time every reconstructor and the numpy/pyfftw baselines against N (16-1024) with the "
        "machine's bandwidth and flop limits, into PNG (log-log); with --only, just those sections before it",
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


def run(args) -> None:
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
