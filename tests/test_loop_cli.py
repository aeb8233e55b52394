"""`wfrecon loop` end to end on disk: a small study, its files, a summary whose numbers come
from them, resume, and bad arguments."""

import csv
import math
import subprocess
import sys

import numpy as np

SMALL = [
    "loop",
    "--seeds",
    "1",
    "--steps",
    "120",
    "--controllers",
    "lsq,im-tsvd",
    "--knobs",
    "gain,wind",
    "--no-progress",
]


def wfrecon(*args, timeout=600):
    return subprocess.run(
        [sys.executable, "-m", "wfrecon.tools.cli", *map(str, args)], capture_output=True, text=True, timeout=timeout
    )


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_a_small_loop_study_writes_its_files_and_resumes(tmp_path):
    out = tmp_path / "loop"
    done = wfrecon(*SMALL, "--out", out, "--workers", "1")
    assert done.returncode == 0, done.stderr
    for name in (
        "results.csv",
        "meta.json",
        "timeseries.csv",
        "psf.npz",
        "loop.png",
        "strehl_time.png",
        "psf.png",
        "summary.md",
    ):
        assert (out / name).exists(), name
    table = rows(out / "results.csv")
    assert len(table) == 2 * (8 + 4)  # controllers x (gains + winds), one seed
    assert {r["controller"] for r in table} == {"lsq", "im-tsvd"}
    # The base run is the gain scan's point at 0.5, seed 0: the summary's first table is the
    # time series' numbers and equals that row.
    series = rows(out / "timeseries.csv")
    summary = (out / "summary.md").read_text()
    for controller, label in (("lsq", "least squares + fit"), ("im-tsvd", "interaction-matrix TSVD")):
        nm = np.array([float(r["residual_nm"]) for r in series if r["controller"] == controller])
        assert nm.size == 120
        mean = math.sqrt(np.mean(nm[100:] ** 2))
        row = next(
            r for r in table if r["controller"] == controller and r["knob"] == "gain" and float(r["value"]) == 0.5
        )
        assert abs(float(row["residual_nm"]) - mean) < 1e-3 * mean
        assert f"| {label} | {mean:.1f} |" in summary
        psf = np.load(out / "psf.npz")[controller]
        assert f"{psf.max():.3f} |" in summary.split(f"| {label} |")[1].splitlines()[0]
    # Closing the loop works: the wind scan's residual grows with the wind.
    wind = sorted(
        (float(r["value"]), float(r["residual_nm"]))
        for r in table
        if r["knob"] == "wind" and r["controller"] == "im-tsvd"
    )
    assert wind[-1][1] > wind[0][1]
    # Resume: drop rows and a junk line; the resumed file has the same rows.
    lines = (out / "results.csv").read_text().splitlines()
    (out / "results.csv").write_text("\n".join(lines[:8] + ["junk,line"]) + "\n")
    again = wfrecon(*SMALL, "--out", out, "--workers", "1", "--resume")
    assert again.returncode == 0, again.stderr
    key = lambda r: (r["controller"], r["knob"], r["value"], r["seed"])  # noqa: E731
    before = {key(r): r["residual_nm"] for r in table}
    after = {key(r): r["residual_nm"] for r in rows(out / "results.csv")}
    assert after == before
    # Without --resume an existing folder is refused.
    refused = wfrecon(*SMALL, "--out", out)
    assert refused.returncode == 2 and "add --resume" in refused.stderr


def test_loop_bad_arguments_exit_2(tmp_path):
    for args, needle in (
        (["--steps", "50"], "expected an integer >= 101"),
        (["--controllers", "foo"], "unknown 'foo'"),
        (["--knobs", "seeing"], "unknown 'seeing'"),
    ):
        done = wfrecon("loop", *args, "--out", tmp_path / "x")
        assert done.returncode == 2 and needle in done.stderr, (args, done.stderr)
        assert done.stderr.count("\n") == 1
    assert not (tmp_path / "x").exists()
