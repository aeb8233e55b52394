"""The installed wheel's smoke test (CI runs it in a fresh virtualenv with no Rust on PATH):
the extension imports, and every reconstructor family reconstructs the exact slopes of a
smooth phase (least squares to rounding, the others within their stated error)."""

import numpy as np

import wfrecon as wfr

g = wfr.Geometry("fried", 12, mask=wfr.circular_mask(12), pitch=0.2)
a, _ = g.operators()
rows, cols = np.nonzero(g.mask)
x, y = (cols - 5.5) / 6, (rows - 5.5) / 6
truth = 0.7 * x - 0.3 * y + 0.5 * (x * x - y * y) + 0.2 * x * y  # smooth: every family's domain
truth -= truth.mean()
sx, sy = g.split_slopes(a @ truth)
seen = np.linalg.pinv(a.toarray()) @ (a @ truth)  # least squares' answer: waffle removed (Fried)
families = {
    "lsq dense": (wfr.LeastSquares(g, method="dense"), 1e-9),
    "lsq sparse": (wfr.LeastSquares(g, method="sparse"), 1e-9),
    "linear": (wfr.Linear(g, wfr.LeastSquares(g).matrix()), 1e-9),
    "fourier gerchberg": (wfr.Fourier(g, boundary="gerchberg", iterations=200), 1e-6),
    "map": (wfr.MAP(g, r0=0.15, noise=1e-3), 0.05),
    "cured": (wfr.CuReD(g), 0.05),
}
for name, (rec, bound) in families.items():
    phase = rec.reconstruct(sx, sy)
    assert np.isfinite(phase[g.mask]).all() and np.isnan(phase[~g.mask]).all(), name
    reference = seen if bound < 1e-3 else truth
    error = float(np.abs(phase[g.mask] - phase[g.mask].mean() - reference).max() / np.abs(truth).max())
    assert error < bound, (name, error)
    print(f"{name}: largest error {error:.2e} of the phase's largest value")
print("wfrecon", wfr.__version__, "from", wfr._core.__file__)
