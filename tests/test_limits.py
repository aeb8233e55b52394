"""Resource limits: memory (refused before allocating, or a MemoryError, never an abort), work
that Ctrl-C must stop, and threads sharing one reconstructor."""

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


LINUX = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_AS and /proc are Linux's")


# A sparse build whose peak the system cannot give is a MemoryError, never an abort.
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


# An output stack that cannot be allocated: MemoryError before any work, every family.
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


# Ctrl-C during a large sparse factorization returns promptly.
@LINUX
def test_ctrl_c_stops_a_sparse_build_promptly():
    child = subprocess.Popen(
        # SIGINT's default handler restored: a child of a background job inherits it ignored, and Python
        # then never raises KeyboardInterrupt (how this test failed in a CI run started with nohup ... &).
        [sys.executable, "-c", "import signal, sys\nsignal.signal(signal.SIGINT, signal.default_int_handler)\n"
         "import wfrecon as w\n"
         "print('go', flush=True)\n"
         "try:\n    w.LeastSquares(w.Geometry('hudgin', 1400), method='sparse', memory_limit=2**34)\n    print('built')\n"
         "except KeyboardInterrupt:\n    print('interrupted', flush=True)\n"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    assert child.stdout.readline().strip() == "go"
    time.sleep(2.5)  # into the ordering and factorization (about 5 s here)
    sent = time.perf_counter()
    child.send_signal(signal.SIGINT)
    out, _ = child.communicate(timeout=60)
    assert "interrupted" in out
    assert time.perf_counter() - sent < 2.0
