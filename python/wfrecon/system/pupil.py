"""Pupil masks on the phase grid.

Phase point ``[r, c]`` sits at ``((c - (N-1)/2) h, (r - (N-1)/2) h)``: the grid is centred
on the optical axis and the N points span a square of side ``N h`` (each point in the middle
of an ``h x h`` cell, as the lenslet centres of an N x N Shack-Hartmann sensor do).
"""

from __future__ import annotations

import numpy as np

from . import validation


def circular_mask(n: int, diameter: float | None = None, obstruction: float = 0.0) -> np.ndarray:
    """Boolean (n, n) mask of phase points inside a circular pupil.

    ``diameter`` is in grid pitches (default ``n``: the circle inscribed in the square of
    side ``n h``); a point is valid when its distance from the centre is at most
    ``diameter / 2`` and at least ``obstruction * diameter / 2`` (``obstruction`` is the
    central obstruction as a fraction of the diameter, 0 <= obstruction < 1).

    Parameters
    ----------
    n : int
        Phase points per side, N >= 2.
    diameter : float, optional
        Pupil diameter in grid pitches (default ``n``).
    obstruction : float
        Central obstruction as a fraction of the diameter, 0 <= obstruction < 1.

    Returns
    -------
    numpy.ndarray
        Boolean (n, n), True at the valid phase points.

    Raises
    ------
    ValueError
        A size, diameter or obstruction out of range.
    """
    n = validation.integer(n, "n", 2, what="phase points per side")
    d = float(n if diameter is None else diameter)
    if not np.isfinite(d) or d <= 0:
        raise ValueError(f"diameter: expected a finite number > 0, got {diameter!r}")
    if not (0.0 <= obstruction < 1.0):
        raise ValueError(f"obstruction: expected a fraction in [0, 1), got {obstruction!r}")
    c = np.arange(n) - (n - 1) / 2.0
    r = np.hypot(c[None, :], c[:, None])
    outer = d / 2.0
    return (r <= outer + 1e-9) & (r >= obstruction * outer - 1e-9)
