"""Every bad input gets a ValueError or TypeError that names what was expected and what came."""

import numpy as np
import pytest

import wfrecon as wfr
from wfrecon.cli import main

G = wfr.Geometry("hudgin", 5)  # sx (5, 4), sy (4, 5)
SX, SY = np.zeros((5, 4)), np.zeros((4, 5))


def lsq():
    return wfr.LeastSquares(G)


def nan_at(a, idx):
    a = a.copy()
    a[idx] = np.nan
    return a


CASES = [
    # (description, callable, exception, message pattern)
    ("unknown kind", lambda: wfr.Geometry("zernike", 5), ValueError, r"unknown geometry kind 'zernike'.*fried"),
    (
        "kind not a string",
        lambda: wfr.Geometry(3, 5),
        TypeError,
        r"kind: expected one of 'fried', 'hudgin', 'southwell', got int",
    ),
    (
        "n float",
        lambda: wfr.Geometry("fried", 5.5),
        TypeError,
        r"n: expected an integer from 2 to 16384.*got float 5.5",
    ),
    ("n bool", lambda: wfr.Geometry("fried", True), TypeError, r"n: expected an integer.*got bool"),
    ("n string", lambda: wfr.Geometry("fried", "8"), TypeError, r"n: expected an integer.*got str"),
    ("n too small", lambda: wfr.Geometry("fried", 1), ValueError, r"n: expected an integer from 2 to 16384.*got 1"),
    (
        "n too large",
        lambda: wfr.Geometry("fried", 10**6),
        ValueError,
        r"n: expected an integer from 2 to 16384.*got 1000000",
    ),
    ("n negative", lambda: wfr.Geometry("fried", -4), ValueError, r"got -4"),
    (
        "pitch zero",
        lambda: wfr.Geometry("fried", 4, pitch=0.0),
        ValueError,
        r"pitch: expected a finite number > 0, got 0",
    ),
    ("pitch negative", lambda: wfr.Geometry("fried", 4, pitch=-1), ValueError, r"pitch.*got -1"),
    ("pitch inf", lambda: wfr.Geometry("fried", 4, pitch=float("inf")), ValueError, r"pitch.*got inf"),
    ("pitch nan", lambda: wfr.Geometry("fried", 4, pitch=float("nan")), ValueError, r"pitch.*got NaN"),
    ("pitch string", lambda: wfr.Geometry("fried", 4, pitch="1"), TypeError, r"pitch.*got str"),
    (
        "mask shape",
        lambda: wfr.Geometry("fried", 4, mask=np.ones((4, 5), bool)),
        ValueError,
        r"mask: expected shape \(4, 4\), got \(4, 5\)",
    ),
    (
        "mask no slope",
        lambda: wfr.Geometry("fried", 4, mask=np.eye(4, dtype=bool)),
        ValueError,
        r"mask.*no valid slope",
    ),
    ("mask all false", lambda: wfr.Geometry("hudgin", 4, mask=np.zeros((4, 4), bool)), ValueError, r"no valid slope"),
    (
        "mask non-binary",
        lambda: wfr.Geometry("fried", 4, mask=np.full((4, 4), 0.5)),
        ValueError,
        r"mask.*got a value 0.5",
    ),
    ("mask strings", lambda: wfr.Geometry("fried", 2, mask=[["a", "b"], ["c", "d"]]), TypeError, r"mask.*dtype"),
    (
        "unknown method",
        lambda: wfr.LeastSquares(G, method="qr"),
        ValueError,
        r"unknown least-squares method 'qr'.*dense",
    ),
    (
        "memory_limit negative",
        lambda: wfr.LeastSquares(G, memory_limit=-1),
        ValueError,
        r"memory_limit: expected a whole number of bytes >= 0.*got -1",
    ),
    (
        "memory_limit str",
        lambda: wfr.LeastSquares(G, memory_limit="2G"),
        TypeError,
        r"memory_limit: expected a whole number of bytes.*got str",
    ),
    (
        "sparse matrix too big",
        lambda: wfr.LeastSquares(wfr.Geometry("hudgin", 128), method="sparse").matrix(),
        wfr.MemoryLimitError,
        r"would need \d+ bytes",
    ),
    ("method not str", lambda: wfr.LeastSquares(G, method=1), TypeError, r"method"),
    (
        "geometry not a Geometry",
        lambda: wfr.LeastSquares("hudgin"),
        TypeError,
        r"geometry: expected a wfrecon.Geometry, got str",
    ),
    (
        "sx wrong shape",
        lambda: lsq().reconstruct(np.zeros((4, 4)), SY),
        ValueError,
        r"sx \(hudgin, N=5\): expected shape \(5, 4\).*got \(4, 4\)",
    ),
    (
        "sy wrong shape",
        lambda: lsq().reconstruct(SX, np.zeros((5, 5))),
        ValueError,
        r"sy .*expected shape \(4, 5\).*got \(5, 5\)",
    ),
    ("sx 1-D", lambda: lsq().reconstruct(np.zeros(20), SY), ValueError, r"sx: expected shape .*got \(20,\)"),
    (
        "sx complex",
        lambda: lsq().reconstruct(SX.astype(complex), SY),
        TypeError,
        r"sx: expected a real float array.*complex128",
    ),
    (
        "sx strings",
        lambda: lsq().reconstruct(np.full((5, 4), "a"), SY),
        TypeError,
        r"sx: expected a real float array.*<U1",
    ),
    ("sx None", lambda: lsq().reconstruct(None, SY), TypeError, r"sx: expected a real float array.*got None"),
    ("sy object", lambda: lsq().reconstruct(SX, object()), TypeError, r"sy: expected a real float array.*object"),
    ("sx bool", lambda: lsq().reconstruct(SX.astype(bool), SY), TypeError, r"sx.*bool"),
    (
        "sx nan",
        lambda: lsq().reconstruct(nan_at(SX, (1, 1)), SY),
        ValueError,
        r"sx \(inside the mask\): expected finite values, got 1 NaN",
    ),
    (
        "sy inf",
        lambda: lsq().reconstruct(SX, SY + np.inf),
        ValueError,
        r"sy \(inside the mask\): expected finite values, got 20",
    ),
    (
        "frame counts",
        lambda: lsq().reconstruct(np.zeros((3, 5, 4)), np.zeros((2, 4, 5))),
        ValueError,
        r"sy: expected the same number of frames as sx \(3\), got 2",
    ),
    (
        "frame ndim mismatch",
        lambda: lsq().reconstruct(SX, np.zeros((1, 4, 5))),
        ValueError,
        r"sy: expected .*2 dimensions like sx",
    ),
    (
        "out shape",
        lambda: lsq().reconstruct(SX, SY, out=np.zeros((4, 4))),
        ValueError,
        r"out: expected shape \(5, 5\), got \(4, 4\)",
    ),
    (
        "out stack shape",
        lambda: lsq().reconstruct(SX[None], SY[None], out=np.zeros((2, 5, 5))),
        ValueError,
        r"out: expected shape \(1, 5, 5\)",
    ),
    (
        "out dtype",
        lambda: lsq().reconstruct(SX, SY, out=np.zeros((5, 5), np.float32)),
        TypeError,
        r"out: expected a float64 numpy array, got an array of dtype float32",
    ),
    (
        "out list",
        lambda: lsq().reconstruct(SX, SY, out=[[0.0] * 5] * 5),
        TypeError,
        r"out: expected a float64 numpy array, got list",
    ),
    (
        "out read-only",
        lambda: lsq().reconstruct(SX, SY, out=np.broadcast_to(np.zeros(5), (5, 5))),
        ValueError,
        r"out: expected a writeable array",
    ),
]


@pytest.mark.parametrize("desc,call,exc,pattern", CASES, ids=[c[0] for c in CASES])
def test_bad_input(desc, call, exc, pattern):
    with pytest.raises(exc, match=pattern):
        call()


@pytest.mark.parametrize("mask", [None, "circle"])
def test_sparse_method_names_non_finite_slopes(mask):
    """The sparse method reads the slope arrays directly and notices a NaN or inf from the
    result; the message must still name the array and the count, and `out` stays untouched."""
    n = 12
    g = wfr.Geometry("southwell", n, mask=None if mask is None else wfr.circular_mask(n))
    lsq = wfr.LeastSquares(g, method="sparse")
    mx, my = g.slope_masks()
    rng = np.random.default_rng(5)
    # 9 frames: a block of 8 solved together (the bad frame among them), then one alone.
    sx, sy = rng.normal(size=(9,) + mx.shape), rng.normal(size=(9,) + my.shape)
    bad_x = sx.copy()
    first, last = np.argwhere(mx)[[0, -1]]
    bad_x[2][tuple(first)] = bad_x[2][tuple(last)] = np.nan
    out = np.full((9, n, n), 7.0)
    with pytest.raises(ValueError, match=r"sx \(inside the mask\): expected finite values, got 2 NaN"):
        lsq.reconstruct(bad_x, sy, out=out)
    bad_y = np.asfortranarray(sy[0].copy())
    bad_y[tuple(np.argwhere(my)[3])] = -np.inf
    with pytest.raises(ValueError, match=r"sy \(inside the mask\): expected finite values, got 1"):
        lsq.reconstruct(sx[0], bad_y, out=out[0])
    assert (out == 7.0).all()


# Arguments that would be ignored or misread are errors.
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


# Complex input is a TypeError everywhere.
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
