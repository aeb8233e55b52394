"""Turbulence statistics at the sensor: the covariances that minimum-variance reconstructors
and turbulence estimators need, from the phase structure function D(r) of von Kármán
turbulence (Kolmogorov when L0 is infinite). Phase in radians, lengths in metres, slopes in
rad per metre (phase per unit length, as everywhere in wfrecon).

Why the structure function: the phase covariance B(r) = B(0) - D(r) / 2 has an infinite
B(0) for Kolmogorov turbulence (piston has infinite variance). Every quantity used here is a
covariance of *zero-sum* combinations of phase values (a slope is a difference; a phase point
is taken with the piston removed afterwards), in which B(0) cancels. So only D enters, and
L0 = inf needs no special case.

Lenslets (``ShackHartmann``'s model, see sensor.py): in pitch units, with phase point [r, c]
at (x, y) = (c, r), every lenslet is a unit square with its lower-left corner at

* Southwell: (c - 1/2, r - 1/2) for sx and sy at point [r, c];
* Fried: (c, r) for the cell [r, c];
* Hudgin: sx[r, c] at (c, r - 1/2), sy[r, c] at (c - 1/2, r).

A lenslet-mean x-slope is sx = (1/h) ∫₀¹ [φ(x0 + 1, y0 + t) - φ(x0, y0 + t)] dt (h the pitch,
coordinates scaled by h). For two x-slopes whose corners differ by Δ = a - b:

    Cov(sx_a, sx_b) = -1/(2h²) ∫_{-1}^{1} (1 - |u|) [2 D(Δx, Δy + u) - D(Δx + 1, Δy + u) - D(Δx - 1, Δy + u)] du

(the double integral over t, t' depends on t - t' = u only, with weight 1 - |u|); y-slopes
likewise with x and y exchanged. An x-slope and a y-slope (edges at right angles) need the
full double integral over (t, t') in [0, 1]²:

    Cov(sx_a, sy_b) = -1/(2h²) ∫∫ [D(Δx + 1 - t', Δy + t - 1) - D(Δx + 1 - t', Δy + t)
                                   - D(Δx - t', Δy + t - 1) + D(Δx - t', Δy + t)] dt dt'

and a phase point p with an x-slope: Cov(φ(p), sx_b) = -1/(2h) ∫₀¹ [D(p - R_b(t)) - D(p - L_b(t))] dt
(R_b, L_b the lenslet's right and left edges). D(x, y) means D(h √(x² + y²)).

Quadrature: every corner and point lies on the half-pitch lattice, so every place where an
integrand is not smooth (|u| at 0, D's r^(5/3) at r = 0) falls on a multiple of 1/2: Gauss-
Legendre on fixed panels of width 1/2 (``QUADRATURE_NODES`` per panel) never straddles one.
Accuracy, measured against twice the nodes (tests): better than 1e-7 relative on every
covariance entry at N = 8.
"""

from __future__ import annotations

import functools

import numpy as np

from ._core import Geometry
from .screens import von_karman_structure_function

#: Gauss-Legendre nodes per half-pitch panel, for slopes within NEAR pitches of each other
#: (where D's r^(5/3) point can sit on a panel edge), and beyond (smooth integrands).
QUADRATURE_NODES = 12
FAR_NODES = 4
NEAR = 3.0


def structure_function(r, r0: float, L0: float = np.inf) -> np.ndarray:
    """Phase structure function D(r) in rad², r in metres (von Kármán; Kolmogorov for L0 = inf)."""
    return von_karman_structure_function(r, r0, L0)


def _check_turbulence(r0, L0) -> tuple[float, float]:
    try:
        r0, L0 = float(r0), float(L0)
    except (TypeError, ValueError):
        raise TypeError(f"r0, L0: expected numbers (metres), got {type(r0).__name__}, {type(L0).__name__}") from None
    if not (np.isfinite(r0) and r0 > 0):
        raise ValueError(f"r0: expected a finite number > 0 (metres), got {r0!r}")
    if not (L0 > 0 and not np.isnan(L0)):
        raise ValueError(f"L0: expected a number > 0 (metres) or inf, got {L0!r}")
    return r0, L0


@functools.lru_cache(maxsize=8)
def _panels(panels: tuple[float, ...], n: int) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Legendre nodes and weights on consecutive panels (edges `panels`)."""
    x, w = np.polynomial.legendre.leggauss(n)
    nodes, weights = [], []
    for a, b in zip(panels[:-1], panels[1:], strict=True):
        nodes.append(a + (b - a) * (x + 1) / 2)
        weights.append(w * (b - a) / 2)
    return np.concatenate(nodes), np.concatenate(weights)


def lenslet_corners(geometry: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """Lower-left corners (x, y), in pitch units, of the lenslets of the valid sx and the
    valid sy (in the stacked order of ``Geometry.stack_slopes``): arrays (n_sx, 2), (n_sy, 2)."""
    mx, my = geometry.slope_masks()
    ry, cy = np.nonzero(my)
    rx, cx = np.nonzero(mx)
    if geometry.kind == "southwell":
        return np.stack([cx - 0.5, rx - 0.5], 1), np.stack([cy - 0.5, ry - 0.5], 1)
    if geometry.kind == "fried":
        return np.stack([cx, rx], 1).astype(float), np.stack([cy, ry], 1).astype(float)
    return np.stack([cx, rx - 0.5], 1), np.stack([cy - 0.5, ry], 1)


class _Structure:
    """D(r) for one (r0, L0), fast: Kolmogorov's power law, or for von Kármán a cubic spline
    of log(D(r) / r^(5/3)) in log r (smooth: the ratio falls from Kolmogorov's constant as r
    nears L0), exact to ~1e-10 relative; the quadratures evaluate it millions of times."""

    def __init__(self, r0: float, L0: float, rmax: float):
        self.r0, self.L0 = r0, L0
        if np.isinf(L0):
            self.spline = None
            return
        import scipy.interpolate

        self.rmin = 1e-6 * min(r0, L0)
        r = np.geomspace(self.rmin, max(rmax, 10 * self.rmin) * 1.01, 1200)
        ratio = von_karman_structure_function(r, r0, L0) / r ** (5 / 3)
        self.spline = scipy.interpolate.CubicSpline(np.log(r), np.log(ratio))

    def __call__(self, r: np.ndarray) -> np.ndarray:
        if self.spline is None:
            return von_karman_structure_function(r, self.r0, self.L0)
        logr = np.log(np.maximum(r, self.rmin))
        return np.where(r > 0, np.exp(self.spline(logr)) * r ** (5 / 3), 0.0)


def _d(x, y, h, structure):
    return structure(h * np.hypot(x, y))


def _table(kind: str, deltas: np.ndarray, h: float, structure, nodes: int) -> np.ndarray:
    """Covariance (rad/m)² of two lenslet-mean slopes (kind "xx", "yy" or "xy") whose
    corners differ by each row of `deltas` (a - b, pitch units)."""
    dx, dy = deltas[:, :1], deltas[:, 1:]
    if kind in ("xx", "yy"):
        u, w = _panels((-1.0, -0.5, 0.0, 0.5, 1.0), nodes)
        w = w * (1 - np.abs(u))
        if kind == "yy":  # x and y exchanged
            dx, dy = dy, dx
        terms = 2 * _d(dx, dy + u, h, structure) - _d(dx + 1, dy + u, h, structure) - _d(dx - 1, dy + u, h, structure)
        return -(terms @ w) / (2 * h * h)
    t, wt = _panels((0.0, 0.5, 1.0), nodes)
    tt, vv = (a.ravel() for a in np.meshgrid(t, t, indexing="ij"))  # t (along sx's edge), t' (along sy's)
    ww = np.outer(wt, wt).ravel()
    terms = (
        _d(dx + 1 - vv, dy + tt - 1, h, structure)
        - _d(dx + 1 - vv, dy + tt, h, structure)
        - _d(dx - vv, dy + tt - 1, h, structure)
        + _d(dx - vv, dy + tt, h, structure)
    )
    return -(terms @ ww) / (2 * h * h)


def _tabulate(kind: str, keys: np.ndarray, h: float, structure, nodes: int) -> np.ndarray:
    """`_table` for integer half-pitch displacement keys: `nodes` per panel near, FAR_NODES
    beyond NEAR pitches."""
    deltas = keys / 2.0
    far = np.abs(deltas).max(1) > NEAR
    out = np.empty(len(keys))
    for select, n in [(~far, nodes), (far, min(nodes, FAR_NODES))]:
        idx = np.flatnonzero(select)
        for start in range(0, len(idx), 2048):  # bounded temporaries
            part = idx[start : start + 2048]
            out[part] = _table(kind, deltas[part], h, structure, n)
    return out


def _by_displacement(kind, a: np.ndarray, b: np.ndarray, h, r0, L0, nodes) -> np.ndarray:
    """The (len(a), len(b)) block of covariances between slopes with corners `a` and `b`.
    The statistics are stationary: every displacement a - b in the (half-pitch) box the
    corners span is integrated once into a table, and the block is read from it row block by
    row block (no len(a) x len(b) x 2 temporary)."""
    ia, ib = (np.round(c * 2).astype(np.int64) for c in (a, b))
    lo = ia.min(0) - ib.max(0)
    span = ia.max(0) - ib.min(0) - lo + 1
    keys = np.stack(np.meshgrid(np.arange(span[0]), np.arange(span[1]), indexing="ij"), -1).reshape(-1, 2) + lo
    structure = _Structure(r0, L0, h * (np.hypot(*span) / 2 + 2))
    table = _tabulate(kind, keys, h, structure, nodes)
    out = np.empty((len(a), len(b)))
    for start in range(0, len(a), 256):
        d = ia[start : start + 256, None, :] - ib[None, :, :] - lo
        out[start : start + 256] = table[d[..., 0] * span[1] + d[..., 1]]
    return out


def slope_covariance(geometry: Geometry, r0: float, L0: float = np.inf, *, nodes: int = QUADRATURE_NODES) -> np.ndarray:
    """Covariance (n_slopes, n_slopes) of the lenslet-mean slopes of `geometry`'s valid
    slopes (stacked order), in (rad/m)², for turbulence of Fried parameter r0 and outer scale
    L0 (metres); the pitch is the geometry's, in metres."""
    r0, L0 = _check_turbulence(r0, L0)
    h = geometry.pitch
    cx, cy = lenslet_corners(geometry)
    xx = _by_displacement("xx", cx, cx, h, r0, L0, nodes)
    yy = _by_displacement("yy", cy, cy, h, r0, L0, nodes)
    xy = _by_displacement("xy", cx, cy, h, r0, L0, nodes)
    c = np.block([[xx, xy], [xy.T, yy]])
    # Δ and -Δ are integrated separately: symmetric to rounding, made exactly so.
    return (c + c.T) / 2


def phase_slope_covariance(
    geometry: Geometry, r0: float, L0: float = np.inf, *, nodes: int = QUADRATURE_NODES
) -> np.ndarray:
    """Cross-covariance (n_phase, n_slopes) of the phase at the valid points with the
    lenslet-mean slopes, in rad²/m, up to a term constant over the phase points (B(0) times
    the slope's zero-sum weights: exactly zero; see the module notes)."""
    r0, L0 = _check_turbulence(r0, L0)
    h = geometry.pitch
    cx, cy = lenslet_corners(geometry)
    rows, cols = np.nonzero(geometry.mask)
    points = np.stack([cols, rows], 1).astype(float)
    t, w = _panels((0.0, 0.5, 1.0), nodes)
    out = np.empty((len(points), len(cx) + len(cy)))
    ip = np.round(points * 2).astype(np.int64)
    for block, corners, along_x in [(slice(0, len(cx)), cx, True), (slice(len(cx), None), cy, False)]:
        ic = np.round(corners * 2).astype(np.int64)
        lo = ip.min(0) - ic.max(0)
        span = ip.max(0) - ic.min(0) - lo + 1
        keys = np.stack(np.meshgrid(np.arange(span[0]), np.arange(span[1]), indexing="ij"), -1).reshape(-1, 2) + lo
        structure = _Structure(r0, L0, h * (np.hypot(*span) / 2 + 2))
        px, py = keys[:, :1] / 2.0, keys[:, 1:] / 2.0
        if along_x:  # edges x = x0 + 1 (far) and x0 (near), y = y0 + t
            terms = _d(px - 1, py - t, h, structure) - _d(px, py - t, h, structure)
        else:  # edges y = y0 + 1 and y0, x = x0 + t
            terms = _d(px - t, py - 1, h, structure) - _d(px - t, py, h, structure)
        table = -(terms @ w) / (2 * h)
        target = out[:, block]
        for start in range(0, len(points), 256):
            d = ip[start : start + 256, None, :] - ic[None, :, :] - lo
            target[start : start + 256] = table[d[..., 0] * span[1] + d[..., 1]]
    return out


def point_structure(geometry: Geometry, r0: float, L0: float = np.inf) -> np.ndarray:
    """D(|p_i - p_j|) (n_phase, n_phase) between the valid phase points, rad²."""
    r0, L0 = _check_turbulence(r0, L0)
    rows, cols = np.nonzero(geometry.mask)
    r = geometry.pitch * np.hypot(cols[:, None] - cols[None, :], rows[:, None] - rows[None, :])
    return von_karman_structure_function(r, r0, L0)


def laplacian_variance(pitch: float, r0: float, L0: float = np.inf) -> float:
    """Variance (rad²) of the 5-point Laplacian of the phase, Σ_neighbours φ - 4 φ, on a grid
    of `pitch` metres: with c = (-4 at the centre, 1 at the four neighbours), Σc = 0 and
    Var = -½ Σ_jk c_j c_k D(r_jk) = 16 D(h) - 4 D(√2 h) - 2 D(2h). The biharmonic prior
    C⁻¹ ≈ LᵀL / Var treats the Laplacian as white (MAOS's scaling, derived)."""
    r0, L0 = _check_turbulence(r0, L0)
    d = von_karman_structure_function(np.array([1.0, np.sqrt(2.0), 2.0]) * pitch, r0, L0)
    return float(16 * d[0] - 4 * d[1] - 2 * d[2])
