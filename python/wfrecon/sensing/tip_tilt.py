"""A natural guide star's tip/tilt sensor: what a laser-star system adds to measure the tip/tilt
its laser stars cannot (their uplink moves the spot).

Model: the least-squares plane of the phase over the telescope's pupil (the Zernike tilt, Z-tilt),
its two slopes in rad per metre (x, then y), plus white noise of ``noise`` per axis. A linear
functional of the lattice's samples: with B = [1, x, y] on the pupil samples, the slopes are rows
2 and 3 of pinv(B) applied to the phase there (``slope_matrix``). With ``focus=True`` it also
measures the focus, as a laser system's natural tip/tilt/focus star does (MAOS's TTF, a 2 x 2
Shack-Hartmann): B = [1, x, y, r²] and a third number, a R with a the r² coefficient and R the
pupil's radius, so in rad per metre too (the focus's radial slope at the edge is 2 a R), with the
same noise. It is the one-lenslet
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
    focus : bool
        Measure the focus too (module notes): three numbers, not two.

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

    def __init__(
        self, telescope: Telescope, source: Source | None = None, noise: float = 0.0, rng=None, *, focus: bool = False
    ):
        if not isinstance(telescope, Telescope):
            raise TypeError(f"telescope: expected a wfrecon.Telescope, got {type(telescope).__name__}")
        source = Source() if source is None else source
        if not isinstance(source, Source):
            raise TypeError(f"source: expected a wfrecon.Source, got {type(source).__name__}")
        if source.laser:
            raise ValueError("source: a tip/tilt sensor needs a natural star (a laser star's tip/tilt is not measured)")
        self.telescope, self.source = telescope, source
        self.focus = validation.boolean(focus, "focus")
        self.noise = validation.number(noise, "noise", "a slope noise in rad per metre", minimum=0.0)
        self._seed = rng
        self._rng = validation.generator(rng)
        self.lattice_size = telescope.lattice_size
        self.geometry = Geometry("fried", 2, pitch=telescope.diameter)
        s = telescope.lattice_size
        c = (np.arange(s) - (s - 1) / 2) * telescope.pixel_scale
        y, x = np.meshgrid(c, c, indexing="ij")
        inside = np.flatnonzero(telescope.pupil.ravel())
        xs, ys = x.ravel()[inside], y.ravel()[inside]
        columns = [np.ones(inside.size), xs, ys] + ([xs**2 + ys**2] if self.focus else [])
        rows = np.linalg.pinv(np.column_stack(columns))[1:]  # the plane's x and y slopes (and r²'s coefficient)
        if self.focus:
            rows[2] *= telescope.diameter / 2
        self.n_measurements = rows.shape[0]
        self._matrix = sp.csr_array(
            (rows.ravel(), (np.repeat(np.arange(rows.shape[0]), inside.size), np.tile(inside, rows.shape[0]))),
            shape=(rows.shape[0], s * s),
        )

    def slope_matrix(self) -> sp.csr_array:
        """The measurement as a matrix: (2, S²) (3 with focus), rad per metre per radian of the lattice's phase.

        Returns
        -------
        scipy.sparse.csr_array
        """
        return self._matrix

    def measure(self, screen) -> np.ndarray:
        """(x, y) tilt (and focus) of one screen with the noise, rad per metre.

        Parameters
        ----------
        screen : array-like
            (S, S), radians.

        Returns
        -------
        numpy.ndarray
            (2,), or (3,) with focus.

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
            out = out + self.noise * self._rng.standard_normal(self.n_measurements)
        return out

    def noiseless(self) -> TipTiltSensor:
        """The same sensor without noise.

        Returns
        -------
        TipTiltSensor
        """
        return TipTiltSensor(self.telescope, self.source, focus=self.focus)

    def __repr__(self) -> str:
        return f"TipTiltSensor(source={self.source.direction}, noise={self.noise}, focus={self.focus})"
