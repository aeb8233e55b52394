"""A natural guide star's tip/tilt sensor: what a laser-star system adds to measure the tip/tilt
its laser stars cannot (their uplink moves the spot).

Model: the least-squares plane of the phase over the telescope's pupil (the Zernike tilt, Z-tilt),
its two slopes in rad per metre (x, then y), plus white noise of ``noise`` per axis. A linear
functional of the lattice's samples: with B = [1, x, y] on the pupil samples, the slopes are rows
2 and 3 of pinv(B) applied to the phase there (``slope_matrix``). It is the one-lenslet
Shack-Hartmann's measurement for a lenslet as large as the pupil (its geometry is Fried's N = 2 at
a pitch of the diameter: two slopes), without the centroid's G-tilt/Z-tilt difference. Made for
``Tomography`` and its loop, which take it beside the high-order sensors on the same lattice; it is
not a full ``Sensor`` (no frames, no interaction with a single-conjugate ``Loop``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .._core import Geometry
from ..system import validation
from ..system.source import Source
from ..system.telescope import Telescope


class TipTiltSensor:
    """Tip/tilt of a natural star over the pupil (module notes).

    Parameters
    ----------
    telescope : Telescope
        The aperture and lattice (the high-order sensors' own).
    source : Source, optional
        A natural star (default on axis at 500 nm).
    noise : float
        White noise per axis, rad per metre (at the source's wavelength).
    rng : int, numpy.random.Generator or None
        Seed or generator of the noise.

    Raises
    ------
    ValueError
        A laser star, a negative noise.
    TypeError
        A telescope or source of another kind.
    """

    optics = "geometric"
    linear = True
    local = False

    def __init__(self, telescope: Telescope, source: Source | None = None, noise: float = 0.0, rng=None):
        if not isinstance(telescope, Telescope):
            raise TypeError(f"telescope: expected a wfrecon.Telescope, got {type(telescope).__name__}")
        source = Source() if source is None else source
        if not isinstance(source, Source):
            raise TypeError(f"source: expected a wfrecon.Source, got {type(source).__name__}")
        if source.laser:
            raise ValueError("source: a tip/tilt sensor needs a natural star (a laser star's tip/tilt is not measured)")
        self.telescope, self.source = telescope, source
        self.noise = validation.number(noise, "noise", "a slope noise in rad per metre", minimum=0.0)
        self._seed = rng
        self._rng = validation.generator(rng)
        self.lattice_size = telescope.lattice_size
        self.geometry = Geometry("fried", 2, pitch=telescope.diameter)
        s = telescope.lattice_size
        c = (np.arange(s) - (s - 1) / 2) * telescope.pixel_scale
        y, x = np.meshgrid(c, c, indexing="ij")
        inside = np.flatnonzero(telescope.pupil.ravel())
        basis = np.column_stack([np.ones(inside.size), x.ravel()[inside], y.ravel()[inside]])
        rows = np.linalg.pinv(basis)[1:]  # (2, pupil samples): the plane's x and y slopes
        self._matrix = sp.csr_array(
            (rows.ravel(), (np.repeat([0, 1], inside.size), np.tile(inside, 2))), shape=(2, s * s)
        )

    def slope_matrix(self) -> sp.csr_array:
        """The measurement as a matrix: (2, S²), rad per metre per radian of the lattice's phase.

        Returns
        -------
        scipy.sparse.csr_array
        """
        return self._matrix

    def measure(self, screen) -> np.ndarray:
        """(x, y) tilt of one screen with the noise, rad per metre.

        Parameters
        ----------
        screen : array-like
            (S, S), radians.

        Returns
        -------
        numpy.ndarray
            (2,).

        Raises
        ------
        ValueError
            A screen of another shape.
        """
        a = np.asarray(screen, dtype=float)
        if a.shape != (self.lattice_size, self.lattice_size):
            raise ValueError(f"screen: expected ({self.lattice_size}, {self.lattice_size}) radians, got {a.shape}")
        out = self._matrix @ a.ravel()
        if self.noise > 0:
            out = out + self.noise * self._rng.standard_normal(2)
        return out

    def noiseless(self) -> TipTiltSensor:
        """The same sensor without noise.

        Returns
        -------
        TipTiltSensor
        """
        return TipTiltSensor(self.telescope, self.source)

    def __repr__(self) -> str:
        return f"TipTiltSensor(source={self.source.direction}, noise={self.noise})"
