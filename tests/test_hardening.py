"""Bad input and misuse, class by class: huge sizes, runaway work, empty stacks, extreme
pitches, threads sharing one reconstructor, immutable objects, and the metrics' inputs.
Every case gets an exception that names what was expected, never a crash or a hang."""

import signal
import subprocess
import sys
import textwrap
import time
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import wfrecon as wfr

KINDS = wfr.GEOMETRIES


def run_python(code: str, timeout: float = 120, **kwargs):
    return subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=timeout, **kwargs
    )


# The process's address space capped (RLIMIT_AS) a little above what it uses after the
# imports: an allocation beyond that fails, as it would on a machine with less memory.
CAPPED = """
import resource
import numpy as np
import wfrecon as wfr
vm = int(next(l for l in open("/proc/self/status") if l.startswith("VmSize")).split()[1]) * 1024
resource.setrlimit(resource.RLIMIT_AS, (vm + (1 << 30), vm + (1 << 30)))
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc are Linux's")
@pytest.mark.parametrize(
    "make",
    [
        "wfr.Geometry('hudgin', 16384)",  # 3.25 GiB of valid-point lists
        "wfr.LeastSquares(wfr.Geometry('hudgin', 100), method='dense', memory_limit=2**40)",  # R: 1.5 GB
        "wfr.Fourier(wfr.Geometry('hudgin', 4096), memory_limit=2**40)",  # filters and buffers: 2 GB
    ],
)
def test_allocation_failure_is_a_memory_error_not_an_abort(make):
    done = run_python(
        CAPPED
        + f"""
try:
    {make}
except MemoryError as e:
    print("MemoryError:", e)
"""
    )
    assert done.returncode == 0, (done.returncode, done.stderr[-2000:])
    assert "MemoryError:" in done.stdout and "refused" in done.stdout, done.stdout


def test_huge_reconstructors_are_refused_before_allocating():
    g = wfr.Geometry("hudgin", 4096)
    with pytest.raises(wfr.MemoryLimitError, match=r"factorization for 16777216 phase points \(at least\) would need"):
        wfr.LeastSquares(g, method="sparse")
    with pytest.raises(wfr.MemoryLimitError, match=r"Fourier reconstructor on a 4096 x 4096 grid"):
        wfr.Fourier(g, boundary="gerchberg")
    with pytest.raises(wfr.MemoryLimitError, match=r"dense hudgin reconstructor"):
        wfr.LeastSquares(wfr.Geometry("hudgin", 200), method="dense")


@pytest.mark.parametrize(
    "value,ok",
    [
        (1e9, True),
        (2**80, True),
        (np.int64(10**9), True),
        (4e9, True),
        (1.5e9 + 0.5, False),
        (-1, False),
        (float("inf"), False),
        (True, False),
    ],
)
def test_memory_limit_is_any_whole_number_of_bytes(value, ok):
    g = wfr.Geometry("hudgin", 6)
    if ok:
        assert wfr.LeastSquares(g, memory_limit=value, method="sparse").method == "sparse"
        wfr.Fourier(g, memory_limit=value)
    else:
        with pytest.raises((ValueError, TypeError), match="memory_limit: expected a whole number of bytes"):
            wfr.LeastSquares(g, memory_limit=value)


def test_a_zero_memory_limit_is_understood_and_refuses_everything():
    g = wfr.Geometry("hudgin", 6)
    for make in [lambda: wfr.LeastSquares(g, memory_limit=0), lambda: wfr.Fourier(g, memory_limit=0.0)]:
        with pytest.raises(wfr.MemoryLimitError, match="above the memory limit of 0 bytes"):
            make()


def test_iterations_are_bounded_and_only_for_gerchberg():
    g = wfr.Geometry("fried", 8)
    with pytest.raises(ValueError, match=r"iterations: expected an integer from 0 to 10000.*got 1000000000000"):
        wfr.Fourier(g, boundary="gerchberg", iterations=10**12)
    with pytest.raises(
        ValueError, match=r"iterations: expected an integer from 0 to 10000.*got 10000000000000000000000"
    ):
        wfr.Fourier(g, boundary="gerchberg", iterations=10**22)
    for boundary in ["periodic", "extension", "mirror"]:
        with pytest.raises(ValueError, match=r"apply to boundary='gerchberg' only.*iterations=5"):
            wfr.Fourier(g, boundary=boundary, iterations=5)
        assert wfr.Fourier(g, boundary=boundary).iterations == 0
    assert wfr.Fourier(g, boundary="gerchberg").iterations == wfr.reconstructors.DEFAULT_ITERATIONS


@pytest.mark.skipif(sys.platform == "win32", reason="SIGINT to a child")
@pytest.mark.parametrize(
    "work",
    [
        # ~20 s of Gerchberg iterations on one frame
        "f = wfr.Fourier(wfr.Geometry('hudgin', 256), boundary='gerchberg', iterations=10000)\n"
        "f.reconstruct(np.zeros((256, 255)), np.zeros((255, 256)))",
        # a long stack through the sparse solve (both threads)
        "r = wfr.LeastSquares(wfr.Geometry('hudgin', 128), method='sparse')\n"
        "r.reconstruct(np.broadcast_to(np.ones((128, 127)), (50000, 128, 127)), np.broadcast_to(np.ones((127, 128)), (50000, 127, 128)))",
        # noise propagation streamed over many solves
        "wfr.LeastSquares(wfr.Geometry('fried', 192), method='sparse').noise_propagation()",
    ],
)
def test_ctrl_c_stops_long_rust_work(work):
    # A child of a background job (nohup, `cmd &`) starts with SIGINT ignored, and Python then
    # keeps ignoring it; restore the handler a terminal's Ctrl-C meets.
    code = (
        "import signal, sys, numpy as np, wfrecon as wfr\n"
        "signal.signal(signal.SIGINT, signal.default_int_handler)\n"
        "print('ready', flush=True)\n" + work + "\nprint('finished')\n"
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "ready"
    time.sleep(1.5)  # well inside the work
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=10)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the work did not notice Ctrl-C within 10 s")
    assert "KeyboardInterrupt" in err and "finished" not in out, err[-1500:]


def reconstructors(g):
    yield wfr.LeastSquares(g, method="dense")
    yield wfr.LeastSquares(g, method="sparse")
    for boundary in wfr.reconstructors.BOUNDARIES:
        if g.mask.all() or boundary in ("extension", "gerchberg"):
            yield wfr.Fourier(g, boundary=boundary)


@pytest.mark.parametrize("kind", KINDS)
def test_zero_frames_give_an_empty_stack(kind):
    g = wfr.Geometry(kind, 6)
    (xr, xc), (yr, yc) = g.slope_shapes
    for rec in reconstructors(g):
        out = rec.reconstruct(np.zeros((0, xr, xc)), np.zeros((0, yr, yc)))
        assert out.shape == (0, 6, 6), rec
        assert rec.reconstruct(np.zeros((0, xr, xc)), np.zeros((0, yr, yc)), out=np.empty((0, 6, 6))).shape == (0, 6, 6)
    assert g.stack_slopes(np.zeros((0, xr, xc)), np.zeros((0, yr, yc))).shape == (0, g.n_slopes)


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("pitch", [1e-300, 1e200])
def test_extreme_pitches_scale_the_phase(kind, pitch, rng):
    """A slope times the pitch is a phase difference: the same phase differences at any
    pitch give the same phase (no overflow, no failed factorization)."""
    unit = wfr.Geometry(kind, 7)
    g = wfr.Geometry(kind, 7, pitch=pitch)
    (xr, xc), (yr, yc) = g.slope_shapes
    dx, dy = rng.normal(size=(xr, xc)), rng.normal(size=(yr, yc))
    for ref, rec in zip(reconstructors(unit), reconstructors(g), strict=True):
        want = ref.reconstruct(dx, dy)
        got = rec.reconstruct(dx / pitch, dy / pitch)
        np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-12, err_msg=repr(rec))


@pytest.mark.parametrize(
    "make",
    [
        lambda g: wfr.LeastSquares(g, method="dense"),
        lambda g: wfr.LeastSquares(g, method="sparse"),
        lambda g: wfr.LeastSquares(g, method="dense", dtype="float32"),
        lambda g: wfr.LeastSquares(g, method="sparse", dtype="float32"),
        lambda g: wfr.Fourier(g, boundary="extension"),
        lambda g: wfr.Fourier(g, boundary="gerchberg", iterations=3),
    ],
)
def test_threads_sharing_one_reconstructor_get_their_own_answers(make, rng):
    g = wfr.Geometry("southwell", 70, mask=wfr.circular_mask(70))  # large enough to split a sparse solve
    rec = make(g)
    frames = [rng.normal(size=(2, 70, 70)) for _ in range(12)]
    serial = [rec.reconstruct(sx, sy) for sx, sy in frames]
    with ThreadPoolExecutor(max_workers=4) as pool:
        for _ in range(3):
            threaded = list(pool.map(lambda f: rec.reconstruct(*f), frames))
            for a, b in zip(serial, threaded, strict=True):
                np.testing.assert_array_equal(a, b)


def test_objects_are_immutable():
    g = wfr.Geometry("hudgin", 8, pitch=0.5)
    for name, value in [("kind", "fried"), ("n", 9), ("pitch", 1.0)]:
        with pytest.raises(AttributeError):
            setattr(g, name, value)
    sh = wfr.ShackHartmann(g, oversample=4, noise=0.1, rng=1)
    for name, value in [("oversample", 8), ("lattice_size", 3), ("noise", 0.0), ("geometry", g)]:
        with pytest.raises(AttributeError):
            setattr(sh, name, value)
    assert (sh.oversample, sh.lattice_size, sh.noise) == (4, 33, 0.1)


@pytest.mark.parametrize(
    "dtype,single",
    [
        ("float32", True),
        (np.float32, True),
        (np.dtype("f4"), True),
        ("f4", True),
        ("float64", False),
        (float, False),
        (np.float64, False),
        (None, False),
    ],
)
def test_dtype_is_understood_as_numpy_does(dtype, single):
    lsq = wfr.LeastSquares(wfr.Geometry("hudgin", 6), method="dense", dtype=dtype)
    assert lsq.dtype == ("float32" if single else "float64")


def test_dtype_errors():
    g = wfr.Geometry("hudgin", 6)
    with pytest.raises(ValueError, match=r"dtype: expected 'float64' or 'float32'.*got 'float16'"):
        wfr.LeastSquares(g, dtype=np.float16)
    with pytest.raises(ValueError, match=r"dtype: expected 'float64' or 'float32'.*'not a dtype'"):
        wfr.LeastSquares(g, dtype="not a dtype")


def test_metrics_refuse_what_they_cannot_score():
    t = np.random.default_rng(0).normal(size=(6, 6))
    bad = t.copy()
    bad[2, 3] = np.inf
    with pytest.raises(ValueError, match=r"estimate: expected finite values \(NaN outside a mask\), got 1 infinite"):
        wfr.correlation(t, bad)
    with pytest.raises(TypeError, match=r"truth: expected a real array.*complex128"):
        wfr.residual_rms(t + 1j, t)
    with pytest.raises(TypeError, match=r"mask: expected a boolean array"):
        wfr.correlation(t, t, mask=np.ones((6, 6)))
    # 1-D: one set of points, one score (not one NaN per point)
    a, b = t.ravel(), 2 * t.ravel() + 1
    assert wfr.correlation(a, b) == pytest.approx(1.0)
    assert isinstance(wfr.residual_rms(a, a + 3), float)
    # Stacks with any leading axes give one score per frame.
    stack = np.stack([t, -t, t]).reshape(3, 1, 6, 6)
    np.testing.assert_allclose(wfr.correlation(stack, np.broadcast_to(t, stack.shape)), [[1.0], [-1.0], [1.0]])


def test_screen_rng_errors_say_what_a_seed_is():
    with pytest.raises(ValueError, match=r"rng: expected a seed >= 0.*got -1"):
        wfr.screens.phase_randomness(4, 9, rng=-1)
    with pytest.raises(TypeError, match=r"rng: expected None, an integer seed"):
        wfr.screens.von_karman(8, pixel_scale=0.1, r0=0.1, rng=True)


def test_stack_and_split_slopes_are_inverse_and_validate(rng):
    for kind in KINDS:
        g = wfr.Geometry(kind, 7, mask=wfr.circular_mask(7))
        v = rng.normal(size=(3, g.n_slopes))
        sx, sy = g.split_slopes(v)
        mx, my = g.slope_masks()
        assert np.isnan(sx[:, ~mx]).all() and np.isnan(sy[:, ~my]).all()
        np.testing.assert_array_equal(g.stack_slopes(sx, sy), v)
        np.testing.assert_array_equal(g.stack_slopes(sx[1], sy[1]), v[1])
        A, D = g.operators()
        assert A.shape[1] == g.n_phase and D.shape[1] == g.n_slopes
    with pytest.raises(ValueError, match=r"slopes: expected shape \(\d+,\) or \(frames, \d+\)"):
        g.split_slopes(np.zeros(5))
    with pytest.raises(ValueError, match=r"sx \(southwell, N=7\): expected shape \(7, 7\)"):
        g.stack_slopes(np.zeros((6, 6)), np.zeros((7, 7)))


@pytest.mark.parametrize(
    "make",
    [
        lambda g: wfr.LeastSquares(g, method="dense"),
        lambda g: wfr.LeastSquares(g, method="sparse"),
        lambda g: wfr.LeastSquares(g, method="sparse", dtype="float32"),
        lambda g: wfr.Linear(g, wfr.LeastSquares(g, method="dense").matrix()),
        lambda g: wfr.CuReD(g, domain=4),
        lambda g: wfr.Fourier(g),
    ],
)
def test_float32_slopes_give_the_phase_of_their_float64_values(make, rng):
    """float32 slope arrays go to the reconstructor as they are (each makes its own float64
    copy, or reads them directly): the phase of the same values given as float64, exactly."""
    g = wfr.Geometry("fried", 12, mask=wfr.circular_mask(12))
    rec = make(g)
    sx, sy = rng.normal(size=(2, 3, 11, 11)).astype(np.float32)
    want = rec.reconstruct(sx.astype(np.float64), sy.astype(np.float64))
    np.testing.assert_array_equal(rec.reconstruct(sx, sy), want)
    np.testing.assert_array_equal(rec.reconstruct(sx[:, ::-1][:, ::-1], np.asfortranarray(sy)), want)
    out = np.empty((12, 12))
    assert rec.reconstruct(sx[2], sy[2], out=out) is out  # one frame (its own path in some)
    np.testing.assert_array_equal(out, rec.reconstruct(sx[2].astype(np.float64), sy[2].astype(np.float64)))
