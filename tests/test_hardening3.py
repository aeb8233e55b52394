"""Hardening, round three: one test per class of problem a new user found (issue 20), each
checking the number where there is one (against a stable reference: mpmath, exact
rational arithmetic, a brute-force numpy solve, the same call at a safe scale)."""

import math
import os
import signal
import subprocess
import sys
import time
import warnings
from fractions import Fraction

import numpy as np
import pytest
from test_hardening import CAPPED, run_python

import wfrecon as wfr
from wfrecon.tools.cli import main

LINUX = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc are Linux's")


def exact_slopes(g, rng):
    a, _ = g.operators()
    truth = rng.normal(size=g.n_phase)
    return g.split_slopes(a @ truth), a


# 1. An output that names an input is refused (exit 2) and the input is left as it was.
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


# 2. A sparse build whose peak the system cannot give is a MemoryError, never an abort.
@LINUX
def test_a_sparse_build_beyond_the_address_space_is_a_memory_error():
    done = run_python(
        CAPPED.replace("(1 << 30)", "(600 << 20)")
        + """
try:
    wfr.LeastSquares(wfr.Geometry('fried', 1024), method='sparse', memory_limit=2**34)
    print("built")
except MemoryError as e:
    print("MemoryError:", e)
"""
    )
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    assert "MemoryError:" in done.stdout and "refused" in done.stdout, done.stdout


# 3. An output stack that cannot be allocated: MemoryError before any work, every family.
@LINUX
def test_an_output_stack_that_cannot_be_had_is_a_memory_error_for_every_family():
    done = run_python(
        CAPPED
        + """
g = wfr.Geometry('fried', 64)
(xr, xc), (yr, yc) = g.slope_shapes
sx = np.broadcast_to(np.zeros((xr, xc)), (200000, xr, xc))   # a 6.5 GB phase stack out
sy = np.broadcast_to(np.zeros((yr, yc)), (200000, yr, yc))
for rec in [wfr.LeastSquares(g, method='sparse'), wfr.Fourier(g), wfr.CuReD(g),
            wfr.MAP(g, r0=0.15, noise=1.0, method='sparse', aliasing=False)]:
    try:
        rec.reconstruct(sx, sy)
    except MemoryError as e:
        print("MemoryError", type(rec).__name__)
"""
    )
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.count("MemoryError") == 4, done.stdout


# 4. A spot transform beyond the limit is refused at construction (and by sweep), at once.
def test_a_runaway_spot_transform_is_refused_at_once(tmp_path, capsys):
    g = wfr.Geometry("southwell", 8)
    with pytest.raises(ValueError, match="at most 32768"):
        wfr.ShackHartmann(g, optics="diffractive", lenslet_pixels=8, sampling=1e6)
    start = time.perf_counter()
    code = main(["sweep", "--optics", "diffractive", "--geometry", "southwell", "--n", "8", "--sampling", "1e6",
                 "--trials", "1", "--out", str(tmp_path / "s"), "--no-progress"])  # fmt: skip
    assert code == 2 and time.perf_counter() - start < 10
    assert not (tmp_path / "s").exists()


# 5. The ridge tends to least squares as alpha -> 0, and equals the brute-force solve.
@pytest.mark.parametrize("method", ["dense", "sparse"])
@pytest.mark.parametrize("kind,mask", [("hudgin", None), ("fried", "annulus")])
def test_the_ridge_is_exact_and_tends_to_least_squares(method, kind, mask, rng):
    g = wfr.Geometry(kind, 10, mask=None if mask is None else wfr.circular_mask(10, obstruction=0.3))
    (sx, sy), a = exact_slopes(g, rng)
    dense_a = a.toarray()
    s = g.stack_slopes(sx, sy)
    lsq = np.linalg.pinv(dense_a) @ s
    for alpha in (1e-300, 1e-16):
        phase = wfr.LeastSquares(g, method=method, regularization=alpha).reconstruct(sx, sy)[g.mask]
        np.testing.assert_allclose(phase, lsq, atol=1e-10)
    for alpha in (1e-3, 0.1, 10.0):
        phase = wfr.LeastSquares(g, method=method, regularization=alpha).reconstruct(sx, sy)[g.mask]
        brute = np.linalg.solve(dense_a.T @ dense_a + alpha * np.eye(g.n_phase), dense_a.T @ s)
        np.testing.assert_allclose(phase, brute, atol=1e-10)
    r = wfr.LeastSquares(g, method=method, regularization=0.5)
    assert r.noise_propagation() == pytest.approx(np.sum(r.matrix() ** 2) / g.n_phase, rel=1e-10)


# 6. The von Karman structure function against mpmath, for every outer scale.
def test_the_von_karman_structure_function_is_exact_at_every_outer_scale():
    mp = pytest.importorskip("mpmath")
    mp.mp.dps = 40

    def reference(r, r0, L0):
        r, r0, L0 = mp.mpf(r), mp.mpf(r0), mp.mpf(L0)
        nu = mp.mpf(5) / 6
        b = (
            2**-nu
            * mp.gamma(mp.mpf(11) / 6)
            / mp.pi ** (mp.mpf(8) / 3)
            * (mp.mpf(24) / 5 * mp.gamma(mp.mpf(6) / 5)) ** nu
        )
        x = 2 * mp.pi * r / L0
        return 2 * (L0 / r0) ** (mp.mpf(5) / 3) * b * (2 ** (nu - 1) * mp.gamma(nu) - x**nu * mp.besselk(nu, x))

    r = np.array([1e-7, 1e-3, 0.05, 0.3, 1.0, 3.0, 10.0, 100.0, 1e4])
    for L0 in (1e-3, 0.1, 1.0, 25.0, 1e3, 1e5, 1e8):
        got = wfr.turbulence.structure_function(r, 0.1, L0)
        want = np.array([float(reference(v, 0.1, L0)) for v in r])
        np.testing.assert_allclose(got, want, rtol=1e-12)
        assert np.all(got <= wfr.turbulence.structure_function(r, 0.1))  # never above Kolmogorov
    np.testing.assert_allclose(
        wfr.turbulence.structure_function(r, 0.1, 1e300), wfr.turbulence.structure_function(r, 0.1), rtol=1e-13
    )
    tiny = wfr.turbulence.structure_function(r, 0.1, 1e-300)
    assert np.all(np.isfinite(tiny)) and np.all(tiny >= 0)
    # Consumers at large L0 run and approach Kolmogorov.
    g = wfr.Geometry("fried", 9, pitch=0.15)
    lsq = wfr.LeastSquares(g)
    assert wfr.expected_error(lsq, g, r0=0.15, L0=1e8) == pytest.approx(wfr.expected_error(lsq, g, r0=0.15), rel=1e-3)
    assert np.isfinite(wfr.MAP(g, r0=0.15, L0=1e4, noise=1.0).matrix()).all()


# 7. Zernike modes stay within their bound at high order; the recurrence is exact.
def test_zernike_modes_are_bounded_at_high_order_and_the_recurrence_is_exact():
    mask = wfr.circular_mask(32)
    modes = wfr.zernike.basis(mask, 1500)
    bound = np.array([math.sqrt(2 * (wfr.zernike.noll_indices(j)[0] + 1)) for j in range(1, 1501)])
    assert np.all(np.nanmax(np.abs(modes), axis=(1, 2)) <= bound * (1 + 1e-9))

    def exact(n, m, rho):  # the explicit sum in rational arithmetic
        return sum(
            (-1) ** k * Fraction(math.factorial(n - k), math.factorial(k) * math.factorial((n + m) // 2 - k)
                                 * math.factorial((n - m) // 2 - k)) * rho ** (n - 2 * k)
            for k in range((n - m) // 2 + 1)
        )  # fmt: skip

    rho = np.array([0.1, 0.55, 0.9, 1.0])
    for n, m in [(40, 0), (41, 3), (60, 10), (80, 2)]:
        got = wfr.zernike._radial(n, m, rho, {})
        want = [float(exact(n, m, Fraction(v).limit_denominator(10**6))) for v in rho]
        np.testing.assert_allclose(got, want, atol=1e-11)
    with pytest.raises(ValueError, match="radius"):
        wfr.zernike.basis(mask, 10, radius=1e-300)


def _turbulent_slopes(frames, seed, noise=20.0):
    g = wfr.Geometry("fried", 9, pitch=0.15)
    sensor = wfr.ShackHartmann(g, noise=noise, rng=seed)
    screens = np.stack(
        [wfr.screens.von_karman(sensor.lattice_size, pixel_scale=0.15 / 8, r0=0.15, L0=25.0, rng=seed * 1000 + i)
         for i in range(frames)]
    )  # fmt: skip
    return g, *sensor.slopes(screens)


# 8. Few frames: the estimate, and no error bar a jackknife cannot honestly give.
def test_few_frames_give_an_estimate_without_dishonest_error_bars():
    for frames in (2, 5, wfr.turbulence.MIN_ERROR_FRAMES - 1):
        g, sx, sy = _turbulent_slopes(frames, 3)
        est = wfr.estimate_turbulence(sx, sy, g, L0=25.0)
        assert np.isfinite(est.r0) and math.isnan(est.r0_error) and math.isnan(est.noise_error)
    g, sx, sy = _turbulent_slopes(wfr.turbulence.MIN_ERROR_FRAMES, 3)
    est = wfr.estimate_turbulence(sx, sy, g, L0=25.0)
    assert np.isfinite(est.r0_error) and est.r0_error > 0


# 9. Degenerate geometries: a clear error naming the geometry, or the right answer.
def test_degenerate_geometries_get_a_clear_error_or_an_answer():
    with pytest.raises(ValueError, match=r"Geometry\(\"fried\", 2"):
        wfr.estimate_turbulence(np.ones((3, 1, 1)), np.ones((3, 1, 1)), wfr.Geometry("fried", 2))
    row = np.zeros((8, 8), bool)
    row[3] = True
    g = wfr.Geometry("hudgin", 8, mask=row)  # x-slopes only
    c = wfr.turbulence.slope_covariance(g, 0.1)
    assert c.shape == (7, 7) and np.all(np.linalg.eigvalsh(c) > 0)
    m = wfr.MAP(g, r0=0.1, noise=1.0)
    assert (
        0 < wfr.expected_error(m, g, r0=0.1, noise=1.0) < wfr.expected_error(wfr.LeastSquares(g), g, r0=0.1, noise=1.0)
    )


# 10. Extreme scales: scale-free algorithms, or a clear error where the result overflows.
def test_extreme_scales_give_the_scaled_answer_or_a_clear_error(rng):
    g, sx, sy = _turbulent_slopes(30, 4)
    base = wfr.estimate_turbulence(sx, sy, g, L0=25.0)
    for k in (1e160, 1e-160):
        est = wfr.estimate_turbulence(sx * k, sy * k, g, L0=25.0)
        assert est.r0 * k ** (6 / 5) == pytest.approx(base.r0, rel=1e-9)  # D ∝ r0^(-5/3)
        assert est.noise / k == pytest.approx(base.noise, rel=1e-9)
    # MAP at absurd scales: built, finite, and the limits it tends to.
    assert np.isfinite(wfr.MAP(g, r0=1e-300, noise=1.0).matrix()).all()
    assert np.abs(wfr.MAP(g, r0=0.15, noise=1e200).matrix()).max() == 0.0  # noise drowns all: R = 0
    assert np.abs(wfr.MAP(g, r0=0.15, noise=1e200, aliasing=False).matrix()).max() == 0.0
    tiny = wfr.Geometry("fried", 9, pitch=1e-200)
    np.testing.assert_allclose(
        wfr.MAP(tiny, r0=0.15 * 1e-200 / 0.15, noise=1.0 * 1e200).matrix() / 1e-200,
        wfr.MAP(wfr.Geometry("fried", 9), r0=1.0, noise=1.0).matrix(),
        rtol=1e-9, atol=1e-12,
    )  # fmt: skip
    # Reconstructors on slopes near 1e307: 1e307 times the phase of the unit slopes.
    for kind in ("hudgin", "fried"):
        h = wfr.Geometry(kind, 16)
        (ux, uy), _ = exact_slopes(h, rng)
        recs = [wfr.LeastSquares(h, method="dense"), wfr.LeastSquares(h, method="sparse"), wfr.Fourier(h),
                wfr.Fourier(h, dtype="float32"), wfr.Fourier(h, boundary="gerchberg")]  # fmt: skip
        if kind == "fried":
            recs.append(wfr.CuReD(h))
        for rec in recs:
            unit = rec.reconstruct(ux, uy)
            big = rec.reconstruct(ux * 1e307, uy * 1e307)
            single = getattr(rec, "dtype", "float64") == "float32"  # its own rounding of other values
            np.testing.assert_allclose(big / 1e307, unit, rtol=0, atol=(1e-5 if single else 1e-12) * np.abs(unit).max())
    h = wfr.Geometry("hudgin", 16)
    (ux, uy), _ = exact_slopes(h, rng)
    r = wfr.LeastSquares(h).matrix()
    with pytest.raises(ValueError, match="overflows float64"):
        wfr.Linear(h, r * 1e307 / np.abs(r).max()).reconstruct(ux * 1e10, uy * 1e10)


# 11. A centroid outside its box is NaN, with a warning; within the box as before.
def test_centroids_outside_their_box_are_nan_and_said():
    box = np.zeros((8, 8))
    box[0, 0], box[7, 7] = 1.0, -0.999
    for method, options in [("cog", {}), ("brightest", {"window": 8})]:
        with pytest.warns(RuntimeWarning, match="outside the box"):
            cx, cy = wfr.centroids(box, 8, method=method, **options)
        assert np.isnan(cx).all() and np.isnan(cy).all()
    noise = np.random.default_rng(1).normal(0.0, 1.0, (100, 8, 8)) + 0.05  # dark-subtracted noise boxes
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        cx, cy = wfr.centroids(noise, 8)
    finite = np.isfinite(cx)
    assert np.all(np.abs(cx[finite]) <= 4) and np.all(np.abs(cy[finite]) <= 4)
    spot = np.zeros((8, 8))
    spot[3:5, 4:6] = 1.0
    assert wfr.centroids(spot, 8) == (pytest.approx(1.0), pytest.approx(0.0))


# 12. Warnings and errors that name the real cause.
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


# 13. Exit 2 for bad input, found before any work or file.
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


# 14. --resume on a results.csv of random bytes drops them as junk.
def test_resume_drops_a_file_of_random_bytes(tmp_path, capsys):
    out = tmp_path / "s"
    args = ["sweep", "--n", "4", "--trials", "1", "--geometry", "hudgin", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    good = (out / "results.csv").read_bytes()
    (out / "results.csv").write_bytes(np.random.default_rng(0).bytes(4000) + b"\x00\r\n")
    assert main([*args, "--resume"]) == 0
    assert "dropped" in capsys.readouterr().err
    assert (out / "results.csv").read_bytes() == good


# 15. Ctrl-C during a large sparse factorization returns promptly.
@LINUX
def test_ctrl_c_stops_a_sparse_build_promptly():
    child = subprocess.Popen(
        [sys.executable, "-c", "import wfrecon as w, sys\n"
         "print('go', flush=True)\n"
         "try:\n    w.LeastSquares(w.Geometry('hudgin', 1400), method='sparse', memory_limit=2**34)\n    print('built')\n"
         "except KeyboardInterrupt:\n    print('interrupted', flush=True)\n"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert child.stdout.readline().strip() == "go"
    time.sleep(2.5)  # into the ordering and factorization (about 8 s here)
    sent = time.perf_counter()
    child.send_signal(signal.SIGINT)
    out, _ = child.communicate(timeout=60)
    assert "interrupted" in out
    assert time.perf_counter() - sent < 2.0


# 16. Workers exit when their parent is killed.
@LINUX
def test_workers_exit_when_the_study_is_killed(tmp_path):
    psutil = pytest.importorskip("psutil")
    parent = subprocess.Popen(
        [sys.executable, "-m", "wfrecon.tools.cli", "sweep", "--n", "8:30", "--trials", "400", "--workers", "2",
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


# 17. Detector extremes are refused, naming the parameter.
@pytest.mark.parametrize("option", [{"photons": 1e300}, {"photons": 100.0, "background": 1e20},
                                    {"photons": 100.0, "read_noise": 1e300}])  # fmt: skip
def test_detector_extremes_are_refused(option):
    name = "background" if "background" in option else "read_noise" if "read_noise" in option else "photons"
    with pytest.raises(ValueError, match=rf"{name}: expected .* at most"):
        wfr.ShackHartmann(wfr.Geometry("southwell", 4), optics="diffractive", lenslet_pixels=8, **option)


# 18. Arguments that would be ignored or misread are errors.
def test_ignored_or_misread_arguments_are_errors(tmp_path, capsys):
    g = wfr.Geometry("fried", 8)
    with pytest.raises(TypeError, match="kind"):
        wfr.Geometry(None, 8)
    with pytest.raises(TypeError, match="r0"):
        wfr.MAP(g, r0=True, noise=1.0)
    with pytest.raises(TypeError, match="r0"):
        wfr.Fourier(g, r0=True)
    with pytest.raises(ValueError, match="r0: expected a Fried parameter"):
        wfr.Fourier(g, L0=float("nan"))  # an L0 without r0 is not ignored, whatever its value
    with pytest.raises(ValueError, match="L0: expected a number > 0"):
        wfr.Fourier(g, r0=0.1, L0=-1.0)  # checked once, in the core
    with pytest.raises(TypeError, match="per_point"):
        wfr.expected_error(wfr.LeastSquares(g), g, r0=0.1, per_point="no")
    box = np.ones((8, 8))
    for options in ({"threshold": 0.1}, {"template": box}, {"window": 3}, {"fwhm": 2.0}):
        with pytest.raises(ValueError, match="applies to method"):
            wfr.centroids(box, 8, method="cog", **options)
    with pytest.raises(ValueError, match="camera spots"):
        wfr.ShackHartmann(g, centroid="tcog", threshold=0.1)
    slopes = tmp_path / "s.npy"
    np.save(slopes, np.zeros(wfr.Geometry("southwell", 4).n_slopes))
    frames = tmp_path / "f.npy"
    np.save(frames, np.ones((16, 16)))
    out = str(tmp_path / "p.npy")
    for args in (
        ["reconstruct", str(frames), "--images", "--lenslet-pixels", "8", "--geometry", "southwell", "--threshold",
         "0.1", "--out", out],
        ["reconstruct", str(slopes), "--geometry", "southwell", "--n", "4", "--boundary", "mirror", "--out", out],
        ["reconstruct", str(frames), "--images", "--lenslet-pixels", "8", "--geometry", "southwell", "--n", "3",
         "--out", out],
        ["sweep", "--optics", "diffractive", "--geometry", "southwell", "--n", "8", "--fwhm", "2",
         "--out", str(tmp_path / "w")],
    ):  # fmt: skip
        assert main(args) == 2, args
        assert "applies to" in capsys.readouterr().err


# 19. The turbulence helpers validate their arguments.
def test_the_turbulence_helpers_validate():
    t = wfr.turbulence
    g = wfr.Geometry("fried", 4)
    for call, exc in [
        (lambda: t.structure_function(1.0, 0.1, -5.0), ValueError),
        (lambda: t.structure_function(1.0, 0.0), ValueError),
        (lambda: t.structure_function(-1.0, 0.1), ValueError),
        (lambda: t.structure_function(1j, 0.1), TypeError),
        (lambda: t.laplacian_variance(0.0, 0.1), ValueError),
        (lambda: t.slope_covariance(g, 0.1, nodes=0), ValueError),
        (lambda: t.slope_covariance("fried", 0.1), TypeError),
        (lambda: t.point_structure("fried", 0.1), TypeError),
    ]:
        with pytest.raises(exc):
            call()


# 20. Scores of finite values, however large.
def test_scores_of_any_finite_values():
    assert wfr.correlation([1.0, 2.0, 3.0], [1e200, -1e200, 3e200]) == pytest.approx(0.5, rel=1e-12)
    a, b = np.array([1.0, 2.0, 4.0]), np.array([0.5, 2.5, 3.0])
    for k in (1e200, 1e-200, 1e307, 4e307):  # 4e307: values above 2^1023, whose next power of two overflows
        assert wfr.residual_rms(a * k, b * k) == pytest.approx(wfr.residual_rms(a, b) * k, rel=1e-12)


# 21. Complex input is a TypeError everywhere.
def test_complex_input_is_a_type_error_everywhere():
    g = wfr.Geometry("southwell", 4)
    (xr, xc), (yr, yc) = g.slope_shapes
    box = np.ones((8, 8))
    sensor = wfr.ShackHartmann(g)
    for call in [
        lambda: wfr.LeastSquares(g, noise=(np.ones((xr, xc)) * 1j, np.ones((yr, yc)))),
        lambda: wfr.MAP(g, r0=0.1, noise=1j),
        lambda: wfr.centroids(box, 8, method="correlation", template=box * 1j),
        lambda: sensor.slopes(np.zeros((sensor.lattice_size,) * 2, complex)),
        lambda: wfr.zernike.fit(np.zeros((4, 4), complex), np.ones((4, 4), bool), 3),
    ]:
        with pytest.raises(TypeError, match="complex"):
            call()


# 22. --images without optics: a short BUNIT, the full units in UNITS, no astropy warning.
def test_fits_units_fit_their_cards(tmp_path):
    from astropy.io import fits

    frames = tmp_path / "f.npy"
    spots = np.zeros((32, 32))
    spots[3::8, 3::8] = spots[4::8, 4::8] = 1.0
    np.save(frames, spots)
    out = tmp_path / "p.fits"
    done = subprocess.run(
        [sys.executable, "-W", "error::astropy.io.fits.verify.VerifyWarning", "-m", "wfrecon.tools.cli", "reconstruct",
         str(frames), "--images", "--lenslet-pixels", "8", "--geometry", "southwell", "--out", str(out)],
        capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": ""},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    header = fits.getheader(out)
    assert header["BUNIT"] == "pixel pitch" and header["UNITS"].startswith("centroid px x pitch")
    assert "wavelength" in header["UNITS"]
