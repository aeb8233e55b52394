"""An ideal Shack-Hartmann sensor: slopes from a finely sampled screen.

Model (the same aperture for every geometry, so geometries can be compared on one screen):

* The aperture is a square of side ``N h``. The N x N phase points sit at the centres of an
  N x N grid of ``h x h`` cells: point ``[r, c]`` at ``((c + 1/2) h, (r + 1/2) h)`` from the
  aperture's corner. ``truth(screen)`` is the screen at these points.
* The screen is sampled on a lattice of ``S = N * oversample + 1`` points per side that
  includes both aperture edges: sample ``k`` at ``k h / oversample`` (``oversample`` even, so
  phase points, cell edges and half-cells all fall on samples).
* Each slope is the spot shift of one lenslet of side h: the mean gradient over the
  lenslet square, computed exactly from its edges as (mean of the screen on the far edge -
  mean on the near edge) / h, the edge means by the trapezoid rule.

  - Southwell: N x N lenslets, one on each cell; sx, sy at the phase points.
  - Fried: (N-1) x (N-1) lenslets centred on the corners shared by four phase points
    (the cell ``[(c+1/2)h, (c+3/2)h] x [(r+1/2)h, (r+3/2)h]``).
  - Hudgin: sx from lenslets centred between horizontal neighbours
    (``[(c+1/2)h, (c+3/2)h] x [r h, (r+1) h]``), sy between vertical neighbours.

For a quadratic phase every geometry's equations (paper eqs. 1-3) hold exactly.
"""

from __future__ import annotations

import numpy as np

from ._core import Geometry
from .screens import _generator


class ShackHartmann:
    """Slopes of ``geometry`` from screens sampled on ``lattice_size`` x ``lattice_size``
    points over the aperture, with optional white Gaussian slope noise of standard
    deviation ``noise`` (phase per unit length, rad per pitch unit), drawn from ``rng``.

    Attributes: ``geometry``; ``oversample``, screen samples per pitch (even); ``noise``;
    ``lattice_size`` = N * oversample + 1, the samples per side of the screens it takes.
    Immutable: these and what derives from them (the lenslet boxes) are fixed at
    construction; make a new sensor to change one."""

    geometry: Geometry
    oversample: int
    noise: float
    lattice_size: int
    _rng: np.random.Generator
    _truth_index: np.ndarray
    _x_boxes: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    _y_boxes: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]

    def __init__(self, geometry: Geometry, oversample: int = 8, noise: float = 0.0, rng=None):
        if not isinstance(geometry, Geometry):
            raise TypeError(f"geometry: expected a wfrecon.Geometry, got {type(geometry).__name__}")
        if (
            isinstance(oversample, bool)
            or not isinstance(oversample, (int, np.integer))
            or oversample < 2
            or oversample % 2
        ):
            raise ValueError(f"oversample: expected an even integer >= 2, got {oversample!r}")
        if isinstance(noise, bool) or not isinstance(noise, (int, float, np.floating, np.integer)):
            raise TypeError(f"noise: expected a number (slope-noise standard deviation), got {type(noise).__name__}")
        if not (np.isfinite(noise) and noise >= 0):
            raise ValueError(f"noise: expected a finite number >= 0, got {noise!r}")
        n, q = geometry.n, int(oversample)
        half = q // 2
        # Lenslet boxes (sample-index ranges) for x- and y-slopes, per geometry: (x0, x1)
        # per column, (y0, y1) per row.
        if geometry.kind == "southwell":
            lo = np.arange(n) * q
            x_boxes = y_boxes = (lo, lo + q, lo, lo + q)
        elif geometry.kind == "fried":
            lo = np.arange(n - 1) * q + half
            x_boxes = y_boxes = (lo, lo + q, lo, lo + q)
        else:  # hudgin: sx (N, N-1), sy (N-1, N)
            between, on = np.arange(n - 1) * q + half, np.arange(n) * q
            x_boxes = (between, between + q, on, on + q)
            y_boxes = (on, on + q, between, between + q)
        fixed = {
            "geometry": geometry, "oversample": q, "noise": float(noise), "lattice_size": n * q + 1,
            "_rng": _generator(rng), "_truth_index": np.arange(n) * q + half,  # sample of phase point c
            "_x_boxes": x_boxes, "_y_boxes": y_boxes,
        }  # fmt: skip
        for name, value in fixed.items():
            object.__setattr__(self, name, value)

    def __setattr__(self, name, value):
        raise AttributeError(f"ShackHartmann is immutable: make a new sensor to change {name!r}")

    def __repr__(self) -> str:
        return f"ShackHartmann({self.geometry!r}, oversample={self.oversample}, noise={self.noise})"

    def _check(self, screen) -> np.ndarray:
        s = np.asarray(screen, dtype=float)
        if s.shape[-2:] != (self.lattice_size, self.lattice_size):
            raise ValueError(
                f"screen: expected shape ({self.lattice_size}, {self.lattice_size}) "
                f"(N * oversample + 1 samples over the aperture), got {s.shape}"
            )
        return s

    def truth(self, screen) -> np.ndarray:
        """The screen at the phase points, (N, N) (or a stack)."""
        s = self._check(screen)
        i = self._truth_index
        return s[..., i[:, None], i[None, :]]

    def slopes(self, screen) -> tuple[np.ndarray, np.ndarray]:
        """(sx, sy) of the geometry's shapes for one screen or a stack (F, S, S)."""
        s = self._check(screen)
        h = self.geometry.pitch
        sx = _box_mean_gradient(s, *self._x_boxes, self.oversample) / h
        # y-slopes are x-slopes of the transposed screen, with the boxes' roles swapped.
        x0, x1, y0, y1 = self._y_boxes
        sy = np.swapaxes(_box_mean_gradient(np.swapaxes(s, -1, -2), y0, y1, x0, x1, self.oversample), -1, -2) / h
        if self.noise > 0:
            sx = sx + self.noise * self._rng.standard_normal(sx.shape)
            sy = sy + self.noise * self._rng.standard_normal(sy.shape)
        return sx, sy


def _edge_means(s: np.ndarray, y0: np.ndarray, q: int) -> np.ndarray:
    """Trapezoid means over rows y0 .. y0 + q of every column: (..., len(y0), S)."""
    w = np.ones(q + 1)
    w[0] = w[-1] = 0.5
    w /= q
    rows = y0[:, None] + np.arange(q + 1)[None, :]  # (boxes, q+1)
    return np.einsum("...bks,k->...bs", s[..., rows, :], w)


def _box_mean_gradient(s, x0, x1, y0, y1, q):
    """h times the mean x-derivative over the boxes [x0, x1] x [y0, y1] (sample indices,
    x1 - x0 = y1 - y0 = q): the mean of s on each box's far edge minus that on its near
    edge. Returns (..., len(y0), len(x0))."""
    means = _edge_means(s, y0, q)  # (..., rows, S)
    return means[..., x1] - means[..., x0]
