"""`wfrecon loop` end to end on disk: a small study, its files, a summary whose numbers come
from them, resume, and bad arguments."""

import csv
import json
import math
import subprocess
import sys

import numpy as np
import pytest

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
        [sys.executable, "-m", "wfrecon.cli", *map(str, args)], capture_output=True, text=True, timeout=timeout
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


# --- every study's folder is its own (the class: no study writes over files it did not make) --


def _studies():
    from wfrecon.studies import adaptive as adaptive_study
    from wfrecon.studies import loop as loop_study
    from wfrecon.studies import noise as noise_study
    from wfrecon.studies import paper
    from wfrecon.studies import sweep as study

    small = study.Sweep(methods=("lsq",), geometries=("fried",), n=(4,), trials=1)
    return {
        "paper": lambda out, resume: paper.run_paper(out, trials=1, workers=1, resume=resume, progress=False),
        "noise": lambda out, resume: noise_study.run_noise(out, trials=1, workers=1, resume=resume, progress=False),
        "sweep": lambda out, resume: study.run_study(
            small, out, workers=1, resume=resume, progress=False, label="sweep", outputs=("photons.png",)
        ),
        "loop": lambda out, resume: loop_study.run_loop_study(
            out, seeds=1, steps=101, controllers=("im-tsvd",), knobs=("wind",), workers=1, resume=resume,
            progress=False,
        ),
        "adaptive": lambda out, resume: adaptive_study.run_adaptive_study(
            out, seeds=1, steps=700, workers=1, resume=resume, progress=False
        ),
    }  # fmt: skip


@pytest.mark.parametrize("name", ["paper", "noise", "sweep", "loop", "adaptive"])
def test_no_study_writes_over_files_it_did_not_make(tmp_path, name):
    """A folder holding one of the study's outputs and no meta.json of it (a user's results.csv,
    summary.md; a sweep's photons.png) is refused, with or without resume, and the file is kept byte for byte; so is a
    folder another study's meta.json owns."""
    from wfrecon.studies.runner import StudyError

    run = _studies()[name]
    for foreign in ("results.csv", "photons.png" if name == "sweep" else "summary.md"):
        out = tmp_path / f"{name}-{foreign}"
        out.mkdir()
        (out / foreign).write_bytes(b"mine, not the study's\n")
        for resume in (False, True):
            with pytest.raises(StudyError, match=f"no meta.json says '{name}' wrote it"):
                run(out, resume)
            assert (out / foreign).read_bytes() == b"mine, not the study's\n"
            assert sorted(p.name for p in out.iterdir()) == [foreign]
    other = tmp_path / "other"
    other.mkdir()
    owner = "adaptive" if name != "adaptive" else "loop"
    (other / "meta.json").write_text(json.dumps({"study": owner, "settings": {}}))
    for resume in (False, True):
        with pytest.raises(StudyError, match=f"holds the results of a '{owner}' study"):
            run(other, resume)


def test_resume_survives_what_it_finds(tmp_path):
    """--resume on a results.csv of random bytes or latin-1 text drops its lines and completes;
    rows with an infinite or negative residual or a Strehl of 7 are dropped, not summarised; a
    folder where results.csv should be is refused; the adaptive study recomputes a corrupt
    atmosphere file."""
    from wfrecon.studies import loop as loop_study
    from wfrecon.studies.runner import StudyError

    run = _studies()["loop"]
    out = tmp_path / "loop"
    run(out, False)

    def numbers():  # the rows without their timings
        return [{k: v for k, v in r.items() if k != "seconds"} for r in rows(out / "results.csv")]

    good = numbers()
    for junk in (bytes(range(256)) * 8, "résumé,é,ü\n".encode("latin-1")):
        (out / "results.csv").write_bytes(junk)
        run(out, True)
        assert numbers() == good
    text = (out / "results.csv").read_text().splitlines()
    bad = []
    changes = (("residual_nm", "inf"), ("residual_nm", "-3"), ("strehl_h", "7"))
    for line, (column, value) in zip(text[1:4], changes, strict=True):
        cells = dict(zip(loop_study.COLUMNS, line.split(","), strict=True))
        cells[column] = value
        bad.append(",".join(cells[c] for c in loop_study.COLUMNS))
    (out / "results.csv").write_text("\n".join([text[0], *bad, *text[4:]]) + "\n")
    run(out, True)
    assert numbers() == good
    (out / "results.csv").unlink()
    (out / "results.csv").mkdir()
    with pytest.raises(StudyError, match="is not a file"):
        run(out, True)
    adaptive = tmp_path / "adaptive"
    _studies()["adaptive"](adaptive, False)
    first = (adaptive / "results.csv").read_text()
    (adaptive / "seed_0.npz").write_bytes(b"not a zip file")
    _studies()["adaptive"](adaptive, True)
    assert (adaptive / "results.csv").read_text() == first


def test_a_run_that_cannot_finish_is_refused_before_it_starts(tmp_path):
    """5000 steps of the 40 m/s wind need a screen beyond MAX_SCREEN_SIDE: said at once (it took
    7 minutes to fail), no folder made; the adaptive study likewise at 10000 steps."""
    done = wfrecon("loop", "--steps", "5000", "--out", tmp_path / "a")
    assert done.returncode == 2 and "at most 4907 steps" in done.stderr, done.stderr
    done = wfrecon("adaptive", "--steps", "10000", "--out", tmp_path / "b")
    assert done.returncode == 2 and "fewer steps" in done.stderr, done.stderr
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    assert "default results/loop" in wfrecon("loop", "--help").stdout
