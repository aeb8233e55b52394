"""Turbulence statistics at the sensor: the covariances that minimum-variance reconstructors
and turbulence estimators need, from the phase structure function D(r) of von Kármán
turbulence (Kolmogorov when L0 is infinite). Phase in radians, lengths in metres, slopes in
rad per metre (phase per unit length, as everywhere in wfrecon).

Why the structure function: the phase covariance B(r) = B(0) - D(r) / 2 has an infinite
B(0) for Kolmogorov turbulence (piston has infinite variance). Every quantity used here is a
covariance of *zero-sum* combinations of phase values (a slope is a difference; a phase point
is taken with the piston removed afterwards), in which B(0) cancels. So only D enters, and
L0 = inf needs no special case.

Lenslets (``ShackHartmann``'s model, see ``wfrecon.sensing.shack_hartmann``): in pitch units, with phase point [r, c]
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
import math

import numpy as np

from .._core import Geometry
from ..system import validation
from .screens import log_vk_ratio, turbulence_scales, von_karman_structure_function

#: Gauss-Legendre nodes per half-pitch panel, for slopes within NEAR pitches of each other
#: (where D's r^(5/3) point can sit on a panel edge), and beyond (smooth integrands).
QUADRATURE_NODES = 12
FAR_NODES = 4
NEAR = 3.0


#: The phase structure function D(r), rad² (r, r0, L0 in metres): ``screens.von_karman_structure_function``
#: itself, under the name the covariances here use.
structure_function = von_karman_structure_function


def check_turbulence(r0, L0) -> tuple[float, float]:
    """r0 (finite, > 0) and L0 (> 0 or inf), metres; bools, complex and strings refused."""
    return turbulence_scales(r0, L0)


def _check_geometry(geometry) -> Geometry:
    if not isinstance(geometry, Geometry):
        raise TypeError(f"geometry: expected a wfrecon.Geometry, got {type(geometry).__name__}")
    return geometry


def _check_nodes(nodes) -> int:
    return validation.integer(nodes, "nodes", 1, what="Gauss-Legendre nodes per half-pitch panel")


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
    valid sy (in the stacked order of ``Geometry.stack_slopes``): arrays (n_sx, 2), (n_sy, 2).

    Parameters
    ----------
    geometry : Geometry
        Fried or Southwell (lenslet slopes).

    Returns
    -------
    x_corners, y_corners : numpy.ndarray
        (n_sx, 2) and (n_sy, 2), pitches.
    """
    mx, my = geometry.slope_masks()
    ry, cy = np.nonzero(my)
    rx, cx = np.nonzero(mx)
    if geometry.kind == "southwell":
        return np.stack([cx - 0.5, rx - 0.5], 1), np.stack([cy - 0.5, ry - 0.5], 1)
    if geometry.kind == "fried":
        return np.stack([cx, rx], 1).astype(float), np.stack([cy, ry], 1).astype(float)
    return np.stack([cx, rx - 0.5], 1), np.stack([cy - 0.5, ry], 1)


class StructureFunction:
    """D(r) for one (r0, L0), fast: Kolmogorov's power law, or for von Kármán a cubic spline
    of log f(x) in log x (f = D / D_Kolmogorov, x = 2π r / L0; smooth, from 0 at small x
    to the saturated -5/3 log x + const), exact to ~1e-10 relative; the quadratures evaluate
    it millions of times. Below 1e-6 min(r0, L0) the ratio is held at its value there."""

    def __init__(self, r0: float, L0: float, rmax: float):
        self.r0, self.L0 = r0, L0
        self.log_kolmogorov = math.log(von_karman_structure_function(1.0, 1.0)) - 5 / 3 * math.log(r0)
        if np.isinf(L0):
            self.spline = None
            return
        import scipy.interpolate

        self.rmin = 1e-6 * min(r0, L0)
        log_x = math.log(2 * math.pi) - math.log(L0)
        knots = np.linspace(math.log(self.rmin), math.log(max(rmax, 10 * self.rmin) * 1.01), 1200)
        self.log_x = log_x
        self.spline = scipy.interpolate.CubicSpline(knots, log_vk_ratio(knots + log_x))

    def __call__(self, r: np.ndarray) -> np.ndarray:
        with np.errstate(divide="ignore"):
            log_r = np.log(r)
        log_d = self.log_kolmogorov + 5 / 3 * log_r
        if self.spline is not None:
            log_d = log_d + self.spline(np.maximum(log_r, math.log(self.rmin)))
        with np.errstate(over="ignore"):
            return np.where(r > 0, np.exp(log_d), 0.0)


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


def lenslet_table(kind: str, keys: np.ndarray, h: float, structure, nodes: int) -> np.ndarray:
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
    row block (no len(a) x len(b) x 2 temporary). An empty side (a geometry whose mask
    leaves no x- or no y-slope, e.g. one row of Hudgin points) is an empty block."""
    if len(a) == 0 or len(b) == 0:
        return np.empty((len(a), len(b)))
    ia, ib = (np.round(c * 2).astype(np.int64) for c in (a, b))
    lo = ia.min(0) - ib.max(0)
    span = ia.max(0) - ib.min(0) - lo + 1
    keys = np.stack(np.meshgrid(np.arange(span[0]), np.arange(span[1]), indexing="ij"), -1).reshape(-1, 2) + lo
    structure = StructureFunction(r0, L0, h * (np.hypot(*span) / 2 + 2))
    table = lenslet_table(kind, keys, h, structure, nodes)
    out = np.empty((len(a), len(b)))
    for start in range(0, len(a), 256):
        d = ia[start : start + 256, None, :] - ib[None, :, :] - lo
        out[start : start + 256] = table[d[..., 0] * span[1] + d[..., 1]]
    return out


def unit_geometry(geometry: Geometry) -> Geometry:
    """The same geometry at unit pitch (lengths in pitches)."""
    return Geometry(geometry.kind, geometry.n, mask=geometry.mask, pitch=1.0)


def covariance_scale(geometry: Geometry, r0: float, power: int) -> float:
    """(h/r0)^(5/3) / h^power, in logarithms (no intermediate overflow): what turns a
    covariance at unit pitch and r0 = 1 pitch into metres (power 2 for slope-slope, 1 for
    phase-slope, 0 for phase-phase)."""
    log_h = math.log(geometry.pitch)
    with np.errstate(over="ignore"):
        return float(np.exp(5 / 3 * (log_h - math.log(r0)) - power * log_h))


# The public functions below document their shared parameters (geometry, r0, L0, nodes) each in its own
# numpydoc block, which the docs build validates per function: declared boilerplate.
def slope_covariance(geometry: Geometry, r0: float, L0: float = np.inf, *, nodes: int = QUADRATURE_NODES) -> np.ndarray:
    """Covariance (n_slopes, n_slopes) of the lenslet-mean slopes of `geometry`'s valid
    slopes (stacked order), in (rad/m)², for turbulence of Fried parameter r0 and outer scale
    L0 (metres); the pitch is the geometry's, in metres. Computed at unit pitch and r0 = 1
    pitch (the statistics scale as (h/r0)^(5/3)), then scaled: any pitch and r0.

    Parameters
    ----------
    geometry : Geometry
        The geometry, pitch in metres.
    r0 : float
        Fried parameter, metres.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).
    nodes : int
        Gauss-Legendre nodes per axis of the lenslet quadrature.

    Returns
    -------
    numpy.ndarray
        (n_slopes, n_slopes), (rad/m)².
    """
    geometry, nodes = _check_geometry(geometry), _check_nodes(nodes)
    r0, L0 = check_turbulence(r0, L0)
    return slope_covariance_unit(unit_geometry(geometry), L0 / geometry.pitch, nodes) * covariance_scale(
        geometry, r0, 2
    )


def slope_covariance_unit(geometry: Geometry, L0: float, nodes: int) -> np.ndarray:
    """``slope_covariance`` at unit pitch and r0 = 1 (L0 in pitches)."""
    h, r0 = 1.0, 1.0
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
    the slope's zero-sum weights: exactly zero; see the module notes).

    Parameters
    ----------
    geometry : Geometry
        The geometry, pitch in metres.
    r0 : float
        Fried parameter, metres.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).
    nodes : int
        Gauss-Legendre nodes per axis of the lenslet quadrature.

    Returns
    -------
    numpy.ndarray
        (n_phase, n_slopes), rad²/m.
    """
    geometry, nodes = _check_geometry(geometry), _check_nodes(nodes)
    r0, L0 = check_turbulence(r0, L0)
    unit = phase_slope_covariance_unit(unit_geometry(geometry), L0 / geometry.pitch, nodes)
    return unit * covariance_scale(geometry, r0, 1)


def phase_slope_covariance_unit(geometry: Geometry, L0: float, nodes: int) -> np.ndarray:
    """``phase_slope_covariance`` at unit pitch and r0 = 1 (L0 in pitches)."""
    h, r0 = 1.0, 1.0
    cx, cy = lenslet_corners(geometry)
    rows, cols = np.nonzero(geometry.mask)
    points = np.stack([cols, rows], 1).astype(float)
    t, w = _panels((0.0, 0.5, 1.0), nodes)
    out = np.empty((len(points), len(cx) + len(cy)))
    ip = np.round(points * 2).astype(np.int64)
    for block, corners, along_x in [(slice(0, len(cx)), cx, True), (slice(len(cx), None), cy, False)]:
        if len(corners) == 0:
            continue  # no slope of this direction is valid
        ic = np.round(corners * 2).astype(np.int64)
        lo = ip.min(0) - ic.max(0)
        span = ip.max(0) - ic.min(0) - lo + 1
        keys = np.stack(np.meshgrid(np.arange(span[0]), np.arange(span[1]), indexing="ij"), -1).reshape(-1, 2) + lo
        structure = StructureFunction(r0, L0, h * (np.hypot(*span) / 2 + 2))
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
    """``D(|p_i - p_j|)`` (n_phase, n_phase) between the valid phase points, rad².

    Parameters
    ----------
    geometry : Geometry
        The geometry, pitch in metres.
    r0 : float
        Fried parameter, metres.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).

    Returns
    -------
    numpy.ndarray
        (n_phase, n_phase), rad².
    """
    geometry = _check_geometry(geometry)
    r0, L0 = check_turbulence(r0, L0)
    return point_structure_unit(geometry, L0 / geometry.pitch) * covariance_scale(geometry, r0, 0)


def point_structure_unit(geometry: Geometry, L0: float) -> np.ndarray:
    """``point_structure`` at unit pitch and r0 = 1 (L0 in pitches)."""
    rows, cols = np.nonzero(geometry.mask)
    r = np.hypot(cols[:, None] - cols[None, :], rows[:, None] - rows[None, :])
    return von_karman_structure_function(r, 1.0, L0)


def laplacian_variance(pitch: float, r0: float, L0: float = np.inf) -> float:
    """Variance (rad²) of the 5-point Laplacian of the phase, Σ_neighbours φ - 4 φ, on a grid
    of `pitch` metres: with c = (-4 at the centre, 1 at the four neighbours), Σc = 0 and
    Var = -½ Σ_jk c_j c_k D(r_jk) = 16 D(h) - 4 D(√2 h) - 2 D(2h). The biharmonic prior
    C⁻¹ ≈ LᵀL / Var treats the Laplacian as white (MAOS's scaling, derived).

    Parameters
    ----------
    pitch : float
        Grid spacing h, metres.
    r0 : float
        Fried parameter, metres.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).

    Returns
    -------
    float
        Var(Lφ), rad².
    """
    pitch = validation.positive(pitch, "pitch", "a grid spacing in metres")
    r0, L0 = check_turbulence(r0, L0)
    d = von_karman_structure_function(np.array([1.0, np.sqrt(2.0), 2.0]) * pitch, r0, L0)
    return float(16 * d[0] - 4 * d[1] - 2 * d[2])
