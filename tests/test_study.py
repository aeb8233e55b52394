"""Studies and the command line: reproducibility, resume after a kill, Dask, end-to-end runs."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import wfrecon as wfr
from wfrecon.cli import main
from wfrecon.studies import sweep as study
from wfrecon.studies.sweep import Sweep, Unit, read_results, run_study

SMALL = Sweep(methods=("lsq", "fourier"), boundaries=("periodic", "extension"), n=(4, 9, 16), m=(6, 12), trials=3)


def same_bytes(a, b):
    """The two results.csv files are identical, byte for byte."""
    return Path(a).read_bytes() == Path(b).read_bytes()


def test_rows_and_columns(tmp_path):
    path = run_study(SMALL, tmp_path / "a", seed=1, workers=1, progress=False)
    rows = read_results(path)
    # 3 n x 2 m x 3 trials x (3 lsq + 3 geometries x 2 boundaries)
    assert len(rows) == 3 * 2 * 3 * 9
    assert list(rows[0]) == study.COLUMNS
    keys = {tuple(r[c] for c in study.KEY_COLUMNS) for r in rows}
    assert len(keys) == len(rows)
    assert all(-1 <= float(r["correlation"]) <= 1 for r in rows)


def test_results_do_not_depend_on_order_or_workers(tmp_path):
    one = run_study(SMALL, tmp_path / "one", seed=7, workers=1, progress=False)
    two = run_study(SMALL, tmp_path / "two", seed=7, workers=2, progress=False)
    assert same_bytes(one, two)
    other_seed = run_study(SMALL, tmp_path / "seed8", seed=8, workers=1, progress=False)
    assert not same_bytes(one, other_seed)
    # A trial alone, outside any sweep, gives its row of the sweep.
    unit = Unit(
        "phase-randomness",
        9,
        6,
        "",
        2,
        (("lsq", "southwell", "", "", 0.0, "geometric", "", ""),),
        (8, 1.0, float("inf"), 10, 7, ()),
    )
    (row,) = study.run_unit(unit)
    match = [
        r
        for r in read_results(one)
        if (r["n"], r["m"], r["trial"], r["method"], r["geometry"]) == ("9", "6", "2", "lsq", "southwell")
    ]
    assert float(match[0]["correlation"]) == row["correlation"]


def test_least_squares_reaches_099_at_n30_m12():
    """An ideal sensor reconstructs smooth screens almost perfectly: at N = 30, M = 12 every
    geometry's least squares correlates >= 0.99 with the truth."""
    combos = tuple(("lsq", g, "", "", 0.0, "geometric", "", "") for g in study.GEOMETRIES)
    for trial in range(5):
        rows = study.run_unit(Unit("phase-randomness", 30, 12, "", trial, combos, (8, 1.0, float("inf"), 10, 0, ())))
        for r in rows:
            assert r["correlation"] >= 0.99, r


def test_existing_results_are_never_overwritten(tmp_path):
    run_study(SMALL, tmp_path, seed=1, workers=1, progress=False)
    with pytest.raises(study.StudyError, match="holds a run of this study.*--resume"):
        run_study(SMALL, tmp_path, seed=1, workers=1, progress=False)
    with pytest.raises(study.StudyError, match="other settings"):
        run_study(SMALL, tmp_path, seed=2, workers=1, progress=False, resume=True)


def test_resume_repairs_a_torn_line_and_fills_gaps(tmp_path):
    ref = run_study(SMALL, tmp_path / "ref", seed=3, workers=1, progress=False)
    part = tmp_path / "part"
    path = run_study(SMALL, part, seed=3, workers=1, progress=False)
    lines = path.read_text().splitlines(keepends=True)
    # Keep the header, drop every third row, and leave half a line at the end.
    kept = [lines[0]] + [line for i, line in enumerate(lines[1:]) if i % 3] + [lines[5][: len(lines[5]) // 2]]
    path.write_text("".join(kept))
    run_study(SMALL, part, seed=3, workers=2, progress=False, resume=True)
    assert same_bytes(path, ref)


def wfrecon_cmd(*args):
    return [sys.executable, "-m", "wfrecon.cli", *args]


def test_kill_and_resume_a_real_run(tmp_path):
    args = [
        "sweep",
        "--method",
        "lsq,fourier",
        "--boundary",
        "periodic,extension,gerchberg",
        "--n",
        "8:30",
        "--m",
        "8,12",
        "--trials",
        "6",
        "--seed",
        "5",
        "--workers",
        "2",
        "--no-progress",
    ]
    ref = tmp_path / "ref"
    subprocess.run(wfrecon_cmd(*args, "--out", str(ref)), check=True, capture_output=True)
    out = tmp_path / "killed"
    proc = subprocess.Popen(
        wfrecon_cmd(*args, "--out", str(out)),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    csv_path = out / "results.csv"
    deadline = time.time() + 120
    while time.time() < deadline:
        if csv_path.exists() and csv_path.read_text().count("\n") > 40:
            break
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)  # the command and its worker processes, mid-run
    proc.wait()
    partial = csv_path.read_text().count("\n")
    total = (ref / "results.csv").read_text().count("\n")
    assert 40 < partial < total, (partial, total)
    done = subprocess.run(wfrecon_cmd(*args, "--out", str(out), "--resume"), capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert same_bytes(csv_path, ref / "results.csv")


def test_dask_local_cluster_matches_local_processes(tmp_path):
    distributed = pytest.importorskip("distributed")
    local = run_study(SMALL, tmp_path / "local", seed=4, workers=1, progress=False)
    with (
        distributed.LocalCluster(
            n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
        ) as cluster,
        distributed.Client(cluster) as client,
    ):
        remote = run_study(SMALL, tmp_path / "dask", seed=4, executor=client.get_executor(), progress=False)
    assert same_bytes(local, remote)


def recomputed(path):
    """(method, geometry, boundary, n, m) -> correlations, straight from results.csv."""
    import csv

    groups = {}
    with open(path) as f:
        for r in csv.DictReader(f):
            key = (r["method"], r["geometry"], r["boundary"], int(r["n"]), int(r["m"]))
            groups.setdefault(key, []).append(float(r["correlation"]))
    return {k: np.array(v) for k, v in groups.items()}


def test_cli_paper_end_to_end_and_the_summary_states_only_what_the_data_say(tmp_path):
    # Runs the command as the noise study's test does (the same few setup lines: declared
    # boilerplate of the end-to-end tests).
    import re

    out = tmp_path / "paper"
    done = subprocess.run(
        wfrecon_cmd("paper", "--trials", "3", "--out", str(out), "--workers", "2", "--no-progress"),
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    for name in ["results.csv", "meta.json", "summary.md", "fig3.png", "fig4.png", "fig5.png", "fig6.png"]:
        assert (out / name).stat().st_size > 0, name
    rows = read_results(out / "results.csv")
    assert {r["boundary"] for r in rows if r["method"] == "fourier"} == {"periodic", "extension"}
    assert {int(r["n"]) for r in rows} == set(range(2, 31))
    data = recomputed(out / "results.csv")
    # Means and deviations over the trials that scored (a flat reconstruction has no correlation).
    mean = lambda *k: float(np.nanmean(data[k]))  # noqa: E731
    fmt = lambda *k: f"{np.nanmean(data[k]):.3f} ± {np.nanstd(data[k]):.3f}"  # noqa: E731
    summary = (out / "summary.md").read_text()
    # Every cell of the first table: three N and the best N.
    table = re.findall(
        r"^\| (lsq|fourier) \| (\w+) \| (\S+) \| [^|]+ \| ([^|]+) \| ([^|]+) \| ([^|]+) \| ([^|]+) \|$",
        summary,
        flags=re.M,
    )
    assert len(table) == 9
    for method, geometry, boundary, at12, at20, at30, best in table:
        b = "" if boundary == "–" else boundary
        assert [at12.strip(), at20.strip(), at30.strip()] == [fmt(method, geometry, b, n, 12) for n in (12, 20, 30)]
        curve = {n: mean(method, geometry, b, n, 12) for n in range(2, 31)}
        n_best = max((n for n in curve if not np.isnan(curve[n])), key=curve.get)
        assert best.strip() == f"{curve[n_best]:.3f} at N = {n_best}"
    # Fig. 5's table.
    fig5 = re.findall(r"^\| (\w+) \| (periodic|extension) \| (.+) \|$", summary, flags=re.M)
    assert len(fig5) == 6
    for geometry, boundary, cells in fig5:
        assert [c.strip() for c in cells.split("|")] == [
            fmt("fourier", geometry, boundary, 20, m) for m in (2, 10, 20, 30)
        ]
    # The prose: each number it states, recomputed.
    lsq30 = {g: mean("lsq", g, "", 30, 12) for g in study.GEOMETRIES}
    assert f"scores at least {min(lsq30.values()):.3f}" in summary
    at12 = {g: mean("lsq", g, "", 12, 12) for g in lsq30}
    assert f"the worst least-squares geometry here is {min(at12, key=at12.get)}**" in summary
    assert ", ".join(f"{g} {v:.3f}" for g, v in at12.items()) in summary
    assert f"scores {mean('fourier', 'hudgin', 'periodic', 20, 2):.3f} (Hudgin, Fig. 5" in summary
    gain = {n: mean("fourier", "hudgin", "extension", n, 12) - mean("lsq", "hudgin", "", n, 12) for n in range(2, 31)}
    n_most = max(gain, key=lambda n: abs(gain[n]))
    assert (
        f"scores above least squares at {sum(v > 0 for v in gain.values())} of 29 N, by {gain[n_most]:+.3f} at N = {n_most}"
        in summary
    )
    periodic = {n: mean("fourier", "hudgin", "periodic", n, 12) for n in range(2, 31)}
    assert f"curve peaks at N = {max(periodic, key=periodic.get)} (M = 12)" in summary
    assert "~85 %" in summary  # the paper's quoted numbers are kept, marked as quoted


@pytest.mark.parametrize(
    "args,message",
    [
        (["sweep", "--n", "30:2"], "empty"),
        (["sweep", "--geometry", "zernike"], "unknown 'zernike'"),
        (["sweep", "--trials", "0"], "expected an integer >= 1"),
        (["sweep", "--method", "svd"], "unknown 'svd'"),
        (["reconstruct", "missing.npz", "--geometry", "fried"], "no such file"),
        (["reconstruct", "x.npz", "--geometry", "shack"], "invalid choice"),
        (["paper", "--dask", "tcp://127.0.0.1:1"], "cannot reach the dask scheduler"),
        (["frobnicate"], "invalid choice"),
    ],
)
def test_cli_bad_arguments_one_line_exit_2(args, message, tmp_path):
    done = subprocess.run(
        wfrecon_cmd(*args, *(["--out", str(tmp_path / "o")] if args[0] in ("sweep", "paper") else [])),
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert done.returncode == 2
    assert message in done.stderr
    assert "Traceback" not in done.stderr and len(done.stderr.strip().splitlines()) == 1, done.stderr
    assert not (tmp_path / "o").exists()  # refused before the folder was made (dask: before it connects)


def test_cli_reconstruct_npz_and_npy(tmp_path):

    g = wfr.Geometry("hudgin", 6)
    A, _ = g.operators()
    p = np.random.default_rng(0).normal(size=(6, 6))
    s = A @ p.ravel()
    sx, sy = s[:30].reshape(6, 5), s[30:].reshape(5, 6)
    np.savez(tmp_path / "s.npz", sx=sx, sy=sy)
    np.save(tmp_path / "s.npy", s)
    for src, extra in [("s.npz", []), ("s.npy", ["--n", "6"])]:
        out = tmp_path / f"{src}.phase.npy"
        done = subprocess.run(
            wfrecon_cmd("reconstruct", str(tmp_path / src), "--geometry", "hudgin", "--out", str(out), *extra),
            capture_output=True,
            text=True,
        )
        assert done.returncode == 0, done.stderr
        np.testing.assert_allclose(np.load(out), p - p.mean(), atol=1e-10)
    done = subprocess.run(
        wfrecon_cmd("reconstruct", str(tmp_path / "s.npy"), "--geometry", "hudgin", "--n", "7"),
        capture_output=True,
        text=True,
        cwd=tmp_path,
    )
    assert done.returncode == 2 and "expected 84 stacked slopes" in done.stderr


def test_cli_noise_end_to_end_and_its_summary_is_the_data(tmp_path):
    """`wfrecon noise` writes every file it names; each table cell of summary.md is the rms
    over trials recomputed from results.csv / mismatch.csv, each estimate row is estimates.csv."""
    import csv
    import re

    from wfrecon.studies import noise as ns

    out = tmp_path / "noise"
    done = subprocess.run(
        wfrecon_cmd("noise", "--trials", "4", "--out", str(out), "--workers", "2", "--no-progress"),
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr
    names = ["results.csv", "mismatch.csv", "estimates.csv", "meta.json", "summary.md"]
    for name in names + ["noise.png", "aliasing.png", "mismatch.png", "estimate.png"]:
        assert (out / name).stat().st_size > 0, name
    rows = read_results(out / "results.csv")
    # 4 trials x (5 noise levels + 3 other r0) x 3 geometries x (lsq, fourier, map x 2, map-sparse, wiener x 2)
    assert len(rows) == 4 * 8 * 3 * 7
    summary = (out / "summary.md").read_text()
    label = {lab: (m, mo) for m, mo, lab in ns.CURVES}

    def rms(key):
        """rms over trials of the rows of (method, model, geometry, r0, noise)."""
        v = [
            float(r["rms"])
            for r in rows
            if (r["method"], r["model"], r["geometry"], float(r["r0"]), float(r["noise"])) == key
        ]
        assert len(v) == 4
        return f"{np.sqrt(np.mean(np.square(v))):.3f}"

    table1 = re.findall(r"^\| (\w+) \| ([^|]+) \| ((?:[-\d.]+ \| ){5})([-+\d.]+%) \|$", summary, flags=re.M)
    assert len(table1) == 3 * 7
    for kind, lab, cells, _ in table1:
        method, model = label[lab.strip()]
        want = [rms((method, model, kind, ns.R0, s)) for s in ns.NOISE_LEVELS]
        assert cells.split(" | ")[:-1] == want
    mismatch = list(csv.DictReader((out / "mismatch.csv").open()))
    labels3 = dict((lab, m) for m, lab in ns.MISMATCH_METHODS)
    table3 = re.findall(r"^\| (\w+) \| ([^|]+) \| ((?:[\d.]+ \| ){4}[\d.]+) \|$", summary, flags=re.M)
    table3 = [t for t in table3 if t[1].strip() in labels3]
    assert len(table3) == 3 * 5
    for kind, lab, cells in table3:
        want = []
        for q in ns.MISMATCH_RATIOS:
            v = [
                float(r["rms"])
                for r in mismatch
                if (r["method"], r["geometry"], float(r["r0_true"]))
                == (labels3[lab.strip()], kind, round(q * ns.R0, 6))
            ]
            want.append(f"{np.sqrt(np.mean(np.square(v))):.3f}")
        assert cells.split(" | ") == want
    estimates = list(csv.DictReader((out / "estimates.csv").open()))
    assert len(estimates) == 15 and all(
        f"{float(e['r0']):.4g} ± {float(e['r0_error']):.2g}" in summary for e in estimates
    )
    worst = max(abs(float(e["r0"]) / float(e["r0_true"]) - 1) for e in estimates)
    assert f"r0 {worst:.1%}" in summary


LINUX = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc are Linux's")


# --resume on a results.csv of random bytes drops them as junk.
def test_resume_drops_a_file_of_random_bytes(tmp_path, capsys):
    out = tmp_path / "s"
    args = ["sweep", "--n", "4", "--trials", "1", "--geometry", "hudgin", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    good = (out / "results.csv").read_bytes()
    (out / "results.csv").write_bytes(np.random.default_rng(0).bytes(4000) + b"\x00\r\n")
    assert main([*args, "--resume"]) == 0
    assert "dropped" in capsys.readouterr().err
    assert (out / "results.csv").read_bytes() == good


# Workers exit when their parent is killed.
@LINUX
def test_workers_exit_when_the_study_is_killed(tmp_path):
    psutil = pytest.importorskip("psutil")
    parent = subprocess.Popen(
        [sys.executable, "-m", "wfrecon.cli", "sweep", "--n", "8:30", "--trials", "400", "--workers", "2",
         "--out", str(tmp_path / "s"), "--no-progress"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    deadline = time.time() + 60
    workers = []
    while time.time() < deadline and len(workers) < 2:
        time.sleep(0.5)
        workers = [
            c for c in psutil.Process(parent.pid).children(recursive=True) if "spawn_main" in " ".join(c.cmdline())
        ]
    assert len(workers) >= 2
    parent.kill()
    parent.wait()
    gone, alive = psutil.wait_procs(workers, timeout=10)
    assert not alive
