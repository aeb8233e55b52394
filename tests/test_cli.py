"""The command line as a user meets it: exit 2 with one line for bad input (files,
arguments, parameters), exit 1 for a real failure (with --debug for the traceback), and
results written where it says."""

import os
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import numpy as np
import pytest

import wfrecon as wfr
from wfrecon import cli
from wfrecon.cli import main

SWEEP = ["sweep", "--method", "lsq,fourier", "--n", "4:9", "--m", "6", "--trials", "2", "--no-progress"]


def wfrecon(*args, cwd=None, timeout=300):
    return subprocess.run(
        [sys.executable, "-m", "wfrecon.cli", *map(str, args)],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout,
    )


def one_line_exit_2(done, *needles):
    assert done.returncode == 2, (done.returncode, done.stderr)
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    for needle in needles:
        assert needle in lines[0], lines[0]
    return lines[0]


@pytest.fixture
def slope_files(tmp_path):
    """A valid .npz and .npy of Hudgin N = 6 slopes, and the phase they come from."""
    import wfrecon as wfr

    g = wfr.Geometry("hudgin", 6)
    A, _ = g.operators()
    p = np.random.default_rng(0).normal(size=(6, 6))
    s = A @ p.ravel()
    sx, sy = g.split_slopes(s)
    np.savez(tmp_path / "s.npz", sx=sx, sy=sy)
    np.save(tmp_path / "s.npy", s)
    return tmp_path, p


def test_reconstruct_writes_where_it_says(slope_files):
    tmp, p = slope_files
    done = wfrecon("reconstruct", tmp / "s.npz", "--geometry", "hudgin", "--out", tmp / "phase.npy", "--pitch", "0.5")
    assert done.returncode == 0, done.stderr
    assert f"wrote {tmp / 'phase.npy'}" in done.stdout and "pitch 0.5" in done.stdout
    np.testing.assert_allclose(np.load(tmp / "phase.npy"), 0.5 * (p - p.mean()), atol=1e-10)


@pytest.mark.parametrize(
    "make,args,needles",
    [
        (None, ["--pitch", "0"], ["--pitch", "expected a pitch > 0", "'0'"]),
        (None, ["--pitch", "nan"], ["expected a pitch > 0"]),
        (
            lambda t: np.savez(t / "x.npz", sx=np.zeros((6, 5)), sy=np.zeros((5, 6)), pitch=0.0),
            [],
            ["pitch: expected one finite number > 0"],
        ),
        (
            lambda t: np.savez(t / "x.npz", sx=np.zeros((6, 5)), sy=np.zeros((5, 6)), pitch=[1.0, 2.0]),
            [],
            ["pitch: expected one finite number > 0"],
        ),
        (
            lambda t: np.savez(t / "x.npz", sx=np.full((6, 5), "a"), sy=np.zeros((5, 6))),
            [],
            ["sx: expected real numbers", "<U1"],
        ),
        (
            lambda t: np.savez(t / "x.npz", sx=np.zeros((6, 5)), sy=np.zeros((4, 6))),
            [],
            ["sy (hudgin, N=6): expected shape (5, 6)"],
        ),
        (
            lambda t: np.savez(t / "x.npz", sx=np.zeros(5), sy=np.zeros(5)),
            [],
            ["sx: expected a 2-D or 3-D array, got shape (5,)"],
        ),
        (
            lambda t: np.savez(t / "x.npz", sx=np.zeros((6, 5)), sy=np.zeros((5, 6)), mask=np.ones((5, 5), bool)),
            [],
            ["mask: expected shape (6, 6)"],
        ),
        (lambda t: np.savez(t / "x.npz", a=np.zeros(3)), [], ["expected arrays 'sx' and 'sy', found a"]),
        (lambda t: (t / "x.npz").write_bytes(os.urandom(300)), [], ["not a valid slope file"]),
        (
            lambda t: np.save(open(t / "x.npz", "wb"), np.array([object()], dtype=object), allow_pickle=True),
            [],
            ["not a valid slope file", "Python objects"],
        ),
    ],
)
def test_reconstruct_bad_npz(tmp_path, make, args, needles):
    if make is None:
        np.savez(tmp_path / "x.npz", sx=np.zeros((6, 5)), sy=np.zeros((5, 6)))
    else:
        make(tmp_path)
    done = wfrecon("reconstruct", tmp_path / "x.npz", "--geometry", "hudgin", *args, cwd=tmp_path)
    line = one_line_exit_2(done, *needles)
    assert "allow_pickle" not in line


@pytest.mark.parametrize(
    "content,args,needles",
    [
        (lambda: np.zeros((2, 2, 480)), ["--n", "6"], ["expected a 1-D or 2-D array, got shape (2, 2, 480)"]),
        (lambda: np.full(60, "x"), ["--n", "6"], ["expected real numbers"]),
        (lambda: np.zeros(60), [], ["needs --n"]),
        (lambda: np.zeros(59), ["--n", "6"], ["expected 60 stacked slopes", "got 59"]),
    ],
)
def test_reconstruct_bad_npy(tmp_path, content, args, needles):
    np.save(tmp_path / "x.npy", content())
    one_line_exit_2(wfrecon("reconstruct", tmp_path / "x.npy", "--geometry", "hudgin", *args, cwd=tmp_path), *needles)


def test_reconstruct_random_bytes_npy(tmp_path):
    (tmp_path / "x.npy").write_bytes(os.urandom(500))
    line = one_line_exit_2(
        wfrecon("reconstruct", tmp_path / "x.npy", "--geometry", "hudgin", "--n", "6"), "not a valid slope file"
    )
    assert "allow_pickle" not in line


@pytest.mark.parametrize(
    "out,needle",
    [
        ("somedir", "expected a file name ending in .npy or .fits"),
        ("missing/phase.npy", "in an existing folder"),
        ("adir.npy", "in an existing folder"),
    ],
)
def test_reconstruct_out_must_be_a_npy_or_fits_file(slope_files, out, needle):
    tmp, _ = slope_files
    (tmp / "adir.npy").mkdir()
    one_line_exit_2(wfrecon("reconstruct", tmp / "s.npz", "--geometry", "hudgin", "--out", tmp / out), needle)
    assert not (tmp / "somedir.npy").exists()


@pytest.mark.parametrize(
    "args,needles",
    [
        (["sweep", "--n", "100000"], ["--n", "from 2 to 16384", "100000"]),
        (["sweep", "--n", "16384", "--trials", "1"], ["131073 x 131073 samples", "128.00 GiB", "choose a smaller --n"]),
        (
            ["sweep", "--screen", "von-karman", "--aperture", "-1"],
            ["--aperture", "expected an aperture side in metres > 0"],
        ),
        (["sweep", "--L0", "0"], ["--L0"]),
        (["sweep", "--noise", "-0.1"], ["--noise"]),
        (["sweep", "--noise", "1,x"], ["--noise", "numbers like 0,1,2,4,8 (rad per pitch)"]),
        (["sweep", "--method", "map"], ["method 'map': expected --screen von-karman"]),
        (["sweep", "--method", "wiener", "--model", "pixel"], ["unknown 'pixel'", "lenslet, point"]),
        (
            ["sweep", "--method", "map", "--screen", "von-karman", "--n", "200", "--trials", "1"],
            ["the dense MAP (fried) would need", "use --method map-sparse"],
        ),
        (["sweep", "--iterations", "5"], ["--iterations applies to the gerchberg boundary"]),
        (
            ["sweep", "--boundary", "gerchberg", "--iterations", "20000"],
            ["iterations: expected an integer from 0 to 10000"],
        ),
        (["reconstruct", "x.npz", "--geometry", "hudgin", "--n", "1"], ["expected an integer >= 2"]),
    ],
)
def test_bad_arguments_exit_2_with_one_line(args, needles, tmp_path):
    extra = ["--out", tmp_path / "o"] if args[0] == "sweep" else []
    done = wfrecon(*args, *extra, cwd=tmp_path)
    one_line_exit_2(done, *needles)
    assert not done.stdout.strip(), done.stdout  # no table header before the error


def test_bench_runs_the_checkouts_harness_and_checks_its_sections(tmp_path):
    """`wfrecon bench` runs benches/compare.py of the checkout it is started in (the tests run
    from one); outside a checkout it says why it cannot, before any work."""
    root = Path(__file__).resolve().parents[1]
    one_line_exit_2(wfrecon("bench", "--only", "foo", cwd=root), "unknown section 'foo'", "expected some of lsq,")
    assert cli.bench.find_bench_script((root / "tests",)) == root / "benches" / "compare.py"
    with pytest.raises(cli.common.UsageError, match="source checkout, which the installed package does not include"):
        cli.bench.find_bench_script((tmp_path,))


def test_corrupt_meta_json_on_resume_names_the_file(tmp_path):
    out = tmp_path / "o"
    assert wfrecon(*SWEEP, "--out", out, "--workers", "1").returncode == 0
    (out / "meta.json").write_text("{not json")
    one_line_exit_2(wfrecon(*SWEEP, "--out", out, "--resume"), "meta.json: not a readable study description")


def test_resume_drops_junk_and_invalid_rows_and_ends_identical(tmp_path):
    ref, out = tmp_path / "ref", tmp_path / "o"
    assert wfrecon(*SWEEP, "--out", ref, "--workers", "1").returncode == 0
    assert wfrecon(*SWEEP, "--out", out, "--workers", "2").returncode == 0
    lines = (out / "results.csv").read_text().splitlines(keepends=True)
    fields = lines[3].split(",")
    fields[9] = "notanumber"  # correlation
    corrupt = [lines[0], "garbage line\n", *lines[1:3], ",".join(fields), *lines[4:], lines[5], "lsq,fried,,x\n"]
    (out / "results.csv").write_text("".join(corrupt))
    done = wfrecon(*SWEEP, "--out", out, "--resume", "--workers", "2")
    assert done.returncode == 0, done.stderr
    assert "dropped 4 line(s) that are not valid rows" in done.stderr
    assert (out / "results.csv").read_bytes() == (ref / "results.csv").read_bytes()


def test_two_runs_cannot_share_an_output_folder(tmp_path):
    out = tmp_path / "o"
    slow = [
        "sweep",
        "--method",
        "lsq,fourier",
        "--boundary",
        "gerchberg",
        "--n",
        "8:40",
        "--m",
        "12",
        "--trials",
        "40",
        "--workers",
        "1",
        "--no-progress",
        "--out",
        out,
    ]
    first = subprocess.Popen(
        [sys.executable, "-m", "wfrecon.cli", *map(str, slow)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        deadline = time.time() + 60
        while not (out / "results.csv").exists() and time.time() < deadline:
            time.sleep(0.05)
        second = wfrecon(*slow[:-2], "--out", out, "--resume")
        one_line_exit_2(second, "is in use by another run", "pid")
    finally:
        os.killpg(first.pid, signal.SIGKILL)
        first.wait()
    # The lock dies with its process: a resume now completes the study.
    done = wfrecon(*SWEEP, "--out", tmp_path / "fresh")
    assert done.returncode == 0


def test_a_failure_that_is_not_bad_input_exits_1_and_debug_shows_the_traceback(monkeypatch, capsys):
    def broken(args):
        raise TypeError("a bug, not your input")

    monkeypatch.setattr(cli.bench, "run", broken)
    assert cli.main(["bench"]) == 1
    err = capsys.readouterr().err
    assert "failed: TypeError: a bug, not your input" in err and "--debug" in err and "Traceback" not in err
    with pytest.raises(TypeError, match="a bug"):
        cli.main(["--debug", "bench"])
    # A ValueError from deep inside is a failure too, not a usage error.
    monkeypatch.setattr(cli.bench, "run", lambda a: int("x"))
    assert cli.main(["bench"]) == 1


def test_paper_results_are_byte_identical_across_workers_and_seed_matters(tmp_path):
    runs = {}
    for name, extra in [
        ("one", ["--workers", "1"]),
        ("two", ["--workers", "2"]),
        ("seed4", ["--workers", "2", "--seed", "4"]),
    ]:
        seed = [] if name == "seed4" else ["--seed", "3"]
        done = wfrecon("paper", "--trials", "3", *seed, *extra, "--out", tmp_path / name, "--no-progress")
        assert done.returncode == 0, done.stderr
        runs[name] = (tmp_path / name / "results.csv").read_bytes()
    assert runs["one"] == runs["two"]
    assert runs["one"] != runs["seed4"]


def test_sweep_with_map_wiener_and_noise_levels(tmp_path):
    """An end-to-end sweep of the optimal reconstructors over noise levels: every planned row
    in results.csv with its model and noise, and MAP (knowing the noise) below least squares
    at 4 rad per pitch on the paired screens and draws."""
    import csv

    out = tmp_path / "s"
    done = wfrecon(
        "sweep", "--method", "lsq,map,wiener", "--model", "lenslet,point", "--geometry", "hudgin,fried",
        "--screen", "von-karman", "--r0", "0.15", "--L0", "25", "--aperture", "1.5", "--n", "10",
        "--noise", "0,4", "--trials", "6", "--no-progress", "--out", out,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    rows = list(csv.DictReader((out / "results.csv").open()))
    # 6 trials x 2 noise levels x 2 geometries x (lsq + 2 map models + 2 wiener models)
    assert len(rows) == 6 * 2 * 2 * 5
    assert {r["model"] for r in rows if r["method"] == "lsq"} == {""}
    assert {(r["model"], r["boundary"]) for r in rows if r["method"] == "wiener"} == {
        ("lenslet", "extension"),
        ("point", "extension"),
    }
    assert {r["noise"] for r in rows} == {"0.0", "4.0"}

    def mean_rms(method, model, noise):
        return np.mean(
            [float(r["rms"]) for r in rows if (r["method"], r["model"], r["noise"]) == (method, model, noise)]
        )

    assert mean_rms("map", "point", "4.0") < 0.9 * mean_rms("lsq", "", "4.0")
    assert mean_rms("map", "lenslet", "0.0") < mean_rms("lsq", "", "0.0")


def test_bench_quick_sections_and_the_plot_run(tmp_path):
    """The new bench sections run end to end (their numpy and pyfftw baselines are checked
    against wfrecon inside the bench); timings are printed, not asserted."""
    done = wfrecon("bench", "--quick", "--only", "spots,cured,jitter", "--plot", tmp_path / "b.png", timeout=600)
    assert done.returncode == 0, done.stderr
    for needle in ("diffractive frame", "centroids cog", "CuReD per frame", "jitter, CuReD", "plot: CuReD"):
        assert needle in done.stdout, needle
    assert (tmp_path / "b.png").read_bytes()[:4] == b"\x89PNG"


LINUX = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc are Linux's")


# An output that names an input is refused (exit 2) and the input is left as it was.
@pytest.mark.parametrize("case", ["npy", "fits-images", "reference"])
def test_an_output_that_is_an_input_is_refused_and_the_input_kept(tmp_path, case, capsys):
    g = wfr.Geometry("southwell", 4)
    if case == "npy":
        path = tmp_path / "in.npy"
        np.save(path, np.random.default_rng(0).normal(size=g.n_slopes))
        args = [str(path), "--geometry", "southwell", "--n", "4", "--out", str(path)]
    else:
        from astropy.io import fits

        path = tmp_path / "frames.fits"
        frames = np.random.default_rng(0).random((2, 32, 32)).astype(np.float32)
        fits.PrimaryHDU(frames).writeto(path)
        ref = tmp_path / "ref.fits"
        fits.PrimaryHDU(frames[0]).writeto(ref)
        out = path if case == "fits-images" else ref
        args = [str(path), "--images", "--lenslet-pixels", "8", "--geometry", "southwell", "--out", str(out)]
        args += ["--reference", str(ref)]
        path = out
    before = path.read_bytes()
    assert main(["reconstruct", *args]) == 2
    assert "is the" in capsys.readouterr().err
    assert path.read_bytes() == before


# Warnings and errors that name the real cause.
def test_warnings_name_the_real_cause(tmp_path, capsys):
    spot = np.zeros((8, 8))
    spot[3:5, 3:5] = 1.0
    with pytest.warns(RuntimeWarning, match="weight"):
        wfr.centroids(spot, 8, method="wcog", fwhm=1e-3)
    for bad in (np.zeros((8, 8)), -np.ones((8, 8))):
        with pytest.raises(ValueError, match="template: expected a spot image with positive values"):
            wfr.centroids(spot, 8, method="correlation", template=bad)
    big = (spot * 1e38).astype(np.float32)  # the float32 sums overflow: measured in float64
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        np.testing.assert_allclose(wfr.centroids(big, 8), wfr.centroids(spot, 8), atol=1e-12)
    frames = np.ones((3, 16, 16))
    frames[1, 5, 5] = np.nan
    with pytest.raises(ValueError, match="NaN or infinite pixel"):
        wfr.valid_lenslets(frames, 8)
    path = tmp_path / "frames.npy"
    np.save(path, frames)
    args = [str(path), "--images", "--lenslet-pixels", "8", "--geometry", "southwell", "--out", str(tmp_path / "p.npy")]
    assert main(["reconstruct", *args]) == 2
    assert "NaN or infinite pixel" in capsys.readouterr().err


# Exit 2 for bad input, found before any work or file.
@LINUX
def test_bad_cli_input_exits_2_before_any_work(tmp_path, capsys):
    frames = tmp_path / "f.npy"
    np.save(frames, np.ones((2, 16, 16)))
    cases = [
        ["reconstruct", str(frames), "--images", "--lenslet-pixels", "8", "--geometry", "southwell",
         "--centroid", "brightest", "--window", "99", "--out", str(tmp_path / "a.npy")],
        ["sweep", "--optics", "diffractive", "--geometry", "southwell", "--n", "8", "--photons", "1e300",
         "--out", str(tmp_path / "b")],
        ["sweep", "--optics", "diffractive", "--geometry", "southwell", "--n", "8", "--read-noise", "3",
         "--out", str(tmp_path / "c")],
        ["reconstruct", str(frames), "--images", "--lenslet-pixels", "8", "--geometry", "southwell",
         "--out", "/proc/wfrecon-phase.npy"],
        ["sweep", "--n", "4", "--trials", "1", "--out", "/proc/wfrecon-sweep"],
        ["paper", "--trials", "1", "--out", "/proc/wfrecon-paper"],
        ["bench", "--quick", "--plot", "/proc/wfrecon-bench.png"],
    ]  # fmt: skip
    for args in cases:
        start = time.perf_counter()
        assert main(args) == 2, args
        assert time.perf_counter() - start < 10, args
        assert capsys.readouterr().err.count("\n") == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.npy"]  # nothing written


def test_a_stack_of_no_frames_writes_nothing(tmp_path):
    """A 0-frame stack wrote out.fits and out.json, then failed with an IndexError (exit 1)."""
    g = wfr.Geometry("hudgin", 6)
    (xr, xc), (yr, yc) = g.slope_shapes
    np.savez(tmp_path / "empty.npz", sx=np.zeros((0, xr, xc)), sy=np.zeros((0, yr, yc)))
    done = wfrecon("reconstruct", tmp_path / "empty.npz", "--geometry", "hudgin", "--out", tmp_path / "o.fits")
    one_line_exit_2(done, "holds no frame")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.npz"]


def test_what_fits_and_json_cannot_hold_is_written_as_they_can(tmp_path):
    """An outer scale of inf (what MAP estimates when Kolmogorov fits best) in a FITS header and
    the JSON report (FITS refused it; the JSON held Python's non-standard Infinity), and an input
    file named in other than ASCII (exit 1 before)."""
    import json

    from astropy.io import fits

    from wfrecon.io.files import write_phase, write_report

    write_phase(
        tmp_path / "p.fits", np.zeros((3, 3)), {"L0": (np.inf, "estimated L0 (m)"), "INPUT": ("frånk.npz", "x")}
    )
    header = fits.getheader(tmp_path / "p.fits")
    assert header["L0"] == "inf" and header["INPUT"] == "fr\\xe5nk.npz"
    write_report(tmp_path / "r.json", {"turbulence": {"L0": np.inf, "r0": 0.1}, "bad": [np.nan, -np.inf]})
    text = (tmp_path / "r.json").read_text()
    assert json.loads(text) == {"turbulence": {"L0": "inf", "r0": 0.1}, "bad": ["nan", "-inf"]}
    assert "Infinity" not in text and "NaN" not in text
    g = wfr.Geometry("hudgin", 6)
    sx, sy = g.split_slopes(np.random.default_rng(1).normal(size=g.n_slopes))
    np.savez(tmp_path / "ångström.npz", sx=sx, sy=sy)
    done = wfrecon("reconstruct", tmp_path / "ångström.npz", "--geometry", "hudgin", "--out", tmp_path / "a.fits")
    assert done.returncode == 0, done.stderr
    assert fits.getheader(tmp_path / "a.fits")["INPUT"].startswith("\\xe5ngstr")
