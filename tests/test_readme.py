"""The README's Python quickstart runs as written."""

import re
from pathlib import Path

import numpy as np

README = Path(__file__).resolve().parents[1] / "README.md"


def test_quickstart_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "no python block in README.md"
    exec(compile(blocks[0], "README quickstart", "exec"), {})
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 4, lines
    assert float(lines[0]) < 1e-10  # least squares on exact slopes: rounding (its comment says ~2e-13)
    assert 0.95 < float(lines[1]) <= 1.0  # the simulation chain's correlation
    found = re.match(r"TurbulenceEstimate\(r0=([\d.]+) ± .*noise=([\d.]+) ± .*\) ([\d.e+-]+)$", lines[2])
    assert found, lines[2]
    r0, noise, expected = (float(v) for v in found.groups())
    assert abs(r0 / 0.15 - 1) < 0.1 and abs(noise / 20.0 - 1) < 0.15  # the truth it was drawn with
    assert 0 < expected < 100  # rad² per point, finite
    coefficients = [float(v) for v in lines[3].strip("[]").split()]
    assert len(coefficients) == 4 and all(np.isfinite(coefficients))


def test_the_minimal_loop_runs(capsys):
    """The README's loop, as written: it converges (residual far below the turbulence's,
    about 1.2 µm here) and its Strehls are consistent."""
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    exec(compile(blocks[1], "README loop", "exec"), {})
    residual, strehl, long_exposure = (float(v) for v in capsys.readouterr().out.split())
    assert 60 < residual < 140  # nm; OOPAO gives 95 on this configuration (benches/peer_oopao_loop.py)
    assert 0.5 < strehl < 1 and 0.5 < long_exposure < 1


def test_declared_defaults_are_the_defaults_in_use():
    """The signatures Python shows (and the stubs, checked by stubtest in CI) state the
    defaults; constructing without the optional arguments must behave as stated."""
    import inspect

    import numpy as np

    import wfrecon as wfr

    def defaults(cls):
        return {k: p.default for k, p in inspect.signature(cls).parameters.items() if p.default is not p.empty}

    g = wfr.Geometry("fried", 8)
    assert defaults(wfr.Geometry) == {"mask": None, "pitch": 1.0} and g.pitch == 1.0 and g.mask.all()
    lsq, declared = wfr.LeastSquares(g), defaults(wfr.LeastSquares)
    assert declared == {
        "method": "auto",
        "memory_limit": wfr.DEFAULT_MEMORY_LIMIT,
        "dtype": "float64",
        "noise": None,
        "regularization": None,
        "biharmonic": None,
    }
    assert lsq.dtype == "float64" and lsq.method == "dense"  # "auto" resolved
    # No noise, no prior: the minimum-norm least squares exactly.
    s = np.random.default_rng(0).normal(size=g.n_slopes)
    assert np.array_equal(lsq.matrix(), wfr.LeastSquares(g, method="dense").matrix())
    np.testing.assert_allclose(
        lsq.matrix() @ s, np.linalg.pinv(g.operators()[0].toarray()) @ g.operators()[1] @ s, atol=1e-10
    )
    f, declared = wfr.Fourier(g), defaults(wfr.Fourier)
    assert declared == {
        "boundary": "extension",
        "iterations": None,
        "filter": "least-squares",
        "memory_limit": wfr.DEFAULT_MEMORY_LIMIT,
        "r0": None,
        "L0": float("inf"),
        "noise": 0.0,
        "aliasing": False,
        "dtype": "float64",
    }
    assert (f.boundary, f.iterations, f.filter, f.dtype) == ("extension", 0, "least-squares", "float64")
    assert (f.r0, f.L0, f.noise, f.aliasing) == (None, None, None, False)  # no Wiener filter
    w = wfr.Fourier(g, r0=0.1)
    assert (w.r0, w.L0, w.noise, w.aliasing) == (0.1, float("inf"), 0.0, False)
    assert wfr.Fourier(g, boundary="gerchberg").iterations == wfr.reconstructors.DEFAULT_ITERATIONS
    # CuReD: None means DEFAULT_CURED_DOMAIN lenslets, or all N - 1 when there are fewer.
    assert defaults(wfr.CuReD) == {"domain": None}
    assert wfr.CuReD(wfr.Geometry("fried", 32)).domain == wfr.reconstructors.DEFAULT_CURED_DOMAIN == 8
    assert wfr.CuReD(g).domain == 7


def test_the_stubs_literal_names_are_the_extensions():
    """The stubs spell the canonical names out (a stub cannot import them): they must be
    exactly the lists the extension exports."""
    import ast

    import wfrecon._core as core

    stub = ast.parse((README.parent / "python" / "wfrecon" / "_core.pyi").read_text())
    literals = {}
    for node in stub.body:
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Subscript):
            target = node.targets[0]
            if isinstance(target, ast.Name) and getattr(node.value.value, "id", "") == "Literal":
                elts = node.value.slice.elts if isinstance(node.value.slice, ast.Tuple) else [node.value.slice]
                literals[target.id] = tuple(e.value for e in elts)
    assert literals == {"_Kind": core.GEOMETRIES, "_Boundary": core.BOUNDARIES, "_Filter": core.FILTERS}


def test_the_large_n_block_runs():
    """The README's large-N block, as written: N = 257 is past the dense MAP, so "auto" builds
    the sparse lenslet-aware (lattice) MAP; the Adaptive starts from the same one."""
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    import wfrecon as wfr

    space: dict = {"wfr": wfr}
    exec(compile(blocks[2], "README large N", "exec"), space)
    rec, adaptive = space["rec"], space["adaptive"]
    assert (rec.method, rec.aliasing, rec.lattice) == ("sparse", True, 2)
    assert adaptive.current.lattice == 2 and adaptive.tracker.noise == "temporal"


def test_the_pyramid_and_system_file_block_runs(capsys, monkeypatch):
    """The README's pyramid loop, its optical gains compensated, and a system file, as written
    (from the repository's root, where docs/systems/ is)."""
    monkeypatch.chdir(README.parent)
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    exec(compile(blocks[3], "README pyramid", "exec"), {})
    lines = capsys.readouterr().out.strip().splitlines()
    plain, compensated = (float(v) for v in lines[0].split())
    assert 20 < compensated < 1.02 * plain < 150  # nm at 800 nm; compensation is not worse
    assert lines[1].startswith("8 m telescope") and 10 < float(lines[1].split()[-1]) < 200


def test_the_tomography_block_runs(capsys):
    """The README's MCAO loop, as written: it converges in every science direction, and its
    Strehls are Maréchal's of its residuals (exp(-(2 pi sigma / lambda)²), derived)."""
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    exec(compile(blocks[4], "README tomography", "exec"), {})
    values = np.array([float(v) for v in re.findall(r"[\d.]+(?:e[+-]?\d+)?", capsys.readouterr().out)])
    residual, strehl = values[:3], values[3:]
    assert residual.shape == (3,) and np.all((50 < residual) & (residual < 200)), residual  # nm; 1.2 um open
    assert np.allclose(strehl, np.exp(-((2 * np.pi * residual / 1650) ** 2)), rtol=1e-6)
