"""The telescope: its aperture, and the lattice every phase of a simulation is sampled on.

The lattice: S x S samples ``pixel_scale`` metres apart, centred on the optical axis (sample
[i, j] at x = (j - (S - 1)/2) p, y = (i - (S - 1)/2) p; rows are y, columns x, as everywhere).
A sensor of a geometry of N phase points at pitch h with q samples per pitch reads the lattice
S = N q + 1 of spacing h / q, both aperture edges included (phase point [r, c] at sample
(r q + q/2, c q + q/2)): ``Telescope.for_geometry(geometry, q)`` is that lattice, the one every
wfrecon sensor, mirror and frozen flow of that geometry shares.

The pupil: a boolean S x S mask of the lattice samples inside the aperture, where the residual
is scored and the light enters a sensor. By default for a geometry, the samples inside its valid
lenslets (``lattice_pupil``); for a telescope given its diameter, the circle of that diameter
with its central obstruction; or any mask given.
"""

from __future__ import annotations

import math

import numpy as np

from .._core import Geometry
from . import validation


def lattice_pupil(geometry: Geometry, oversample: int) -> np.ndarray:
    """The lattice samples inside the valid lenslets (Fried, Southwell) or the cells of the
    valid phase points (Hudgin), on the lattice of ``geometry`` at ``oversample`` samples per
    pitch: where a loop scores the residual by default.

    Parameters
    ----------
    geometry : Geometry
        The sensor's geometry.
    oversample : int
        Lattice samples per pitch.

    Returns
    -------
    numpy.ndarray
        Boolean (S, S), S = N oversample + 1.
    """
    n, q = geometry.n, validation.integer(oversample, "oversample", 1, what="lattice samples per pitch")
    pupil = np.zeros((n * q + 1, n * q + 1), bool)
    if geometry.kind == "fried":
        cells, offset = geometry.slope_masks()[0], q // 2
    else:
        cells, offset = geometry.mask, 0
    for r, c in np.argwhere(cells):
        pupil[r * q + offset : r * q + offset + q + 1, c * q + offset : c * q + offset + q + 1] = True
    return pupil


class Telescope:
    """An aperture on a sampled lattice (module notes).

    Parameters
    ----------
    diameter : float
        The pupil's outer diameter, metres.
    lattice_size : int
        Lattice samples per side, S >= 2.
    pixel_scale : float, optional
        Metres between samples (default: the diameter over S - 1, the lattice spanning the pupil).
    obstruction : float
        Central obstruction, a fraction of the diameter in [0, 1).
    pupil : array-like, optional
        Boolean (S, S): the samples inside the aperture (default: the circle of ``diameter`` with
        the obstruction, centred on the lattice).

    Raises
    ------
    ValueError
        Sizes out of range, a pupil of another shape or with no sample in it.
    TypeError
        Arguments of the wrong kind.

    Attributes
    ----------
    diameter, obstruction, lattice_size, pixel_scale : float, float, int, float
        As given (metres; a fraction; samples; metres).
    pupil : numpy.ndarray
        Boolean (S, S), read-only.
    """

    def __init__(self, diameter: float, *, lattice_size: int, pixel_scale: float | None = None,
                 obstruction: float = 0.0, pupil=None):  # fmt: skip
        self.diameter = validation.positive(diameter, "diameter", "a pupil diameter in metres")
        self.lattice_size = validation.integer(lattice_size, "lattice_size", 2, what="samples per side")
        self.obstruction = validation.number(
            obstruction, "obstruction", "a fraction of the diameter", minimum=0.0, maximum=1.0, strict_maximum=True
        )
        if pixel_scale is None:
            pixel_scale = self.diameter / (self.lattice_size - 1)
        self.pixel_scale = validation.positive(pixel_scale, "pixel_scale", "metres between lattice samples")
        size = self.lattice_size
        if pupil is None:
            c = (np.arange(size) - (size - 1) / 2) * self.pixel_scale
            r = np.hypot(c[None, :], c[:, None])
            outer = self.diameter / 2 * (1 + 1e-12)
            mask = (r <= outer) & (r >= self.obstruction * self.diameter / 2 * (1 - 1e-12))
        else:
            mask = np.asarray(pupil)
            if mask.dtype != bool or mask.shape != (size, size):
                raise ValueError(
                    f"pupil: expected a boolean ({size}, {size}) lattice mask, got {mask.dtype} {mask.shape}"
                )
        if mask.sum() < 2:
            raise ValueError("pupil: expected at least two lattice samples inside the aperture")
        mask = mask.copy()
        mask.setflags(write=False)
        self.pupil = mask
        self._circular = pupil is None

    @classmethod
    def for_geometry(cls, geometry: Geometry, oversample: int, pupil=None) -> Telescope:
        """The lattice of a sensor of ``geometry`` at ``oversample`` samples per pitch (module
        notes): S = N oversample + 1 samples of pitch / oversample; the diameter the lenslet
        array's side ((N - 1) h for Fried, N h otherwise); the pupil ``lattice_pupil`` unless given.

        Parameters
        ----------
        geometry : Geometry
            The geometry, pitch in metres.
        oversample : int
            Samples per pitch, >= 1.
        pupil : array-like, optional
            Boolean (S, S).

        Returns
        -------
        Telescope
        """
        if not isinstance(geometry, Geometry):
            raise TypeError(f"geometry: expected a wfrecon.Geometry, got {type(geometry).__name__}")
        q = validation.integer(oversample, "oversample", 1, what="lattice samples per pitch")
        lenslets = geometry.n - 1 if geometry.kind == "fried" else geometry.n
        return cls(
            max(lenslets, 1) * geometry.pitch,
            lattice_size=geometry.n * q + 1,
            pixel_scale=geometry.pitch / q,
            pupil=lattice_pupil(geometry, q) if pupil is None else pupil,
        )

    def cell_pupil(self, origin: int, cells: int) -> np.ndarray:
        """The lattice cells whose light enters the aperture: cell [i, j] spans samples
        ``origin + i .. origin + i + 1`` (rows) and ``origin + j .. origin + j + 1`` (columns).
        For a telescope made from its diameter, a cell is open when its centre is inside the
        annulus (as a pupil sampled at pixel centres); for a given pupil mask, when its four corner
        samples are in the mask. What a sensor sampling the field per cell (the pyramid) lets in.

        Parameters
        ----------
        origin : int
            The lattice sample at the first cell's corner.
        cells : int
            Cells per side.

        Returns
        -------
        numpy.ndarray
            Boolean (cells, cells).

        Raises
        ------
        ValueError
            Cells outside the lattice.
        """
        origin = validation.integer(origin, "origin", 0, what="the first cell's lattice sample")
        cells = validation.integer(cells, "cells", 1, what="cells per side")
        if origin + cells >= self.lattice_size:
            raise ValueError(
                f"cells: expected cells inside the lattice ({self.lattice_size} samples), got {cells} cells from "
                f"sample {origin}"
            )
        if self._circular:
            c = (origin + np.arange(cells) + 0.5 - (self.lattice_size - 1) / 2) * self.pixel_scale
            r = np.hypot(c[None, :], c[:, None])
            return (r <= self.diameter / 2 * (1 + 1e-12)) & (r >= self.obstruction * self.diameter / 2 * (1 - 1e-12))
        p = self.pupil[origin : origin + cells + 1, origin : origin + cells + 1]
        return p[:-1, :-1] & p[1:, :-1] & p[:-1, 1:] & p[1:, 1:]

    @property
    def extent(self) -> float:
        """The lattice's side, metres ((S - 1) x pixel_scale)."""
        return (self.lattice_size - 1) * self.pixel_scale

    def same_lattice(self, other: Telescope) -> bool:
        """Whether ``other`` samples the same lattice (size and spacing).

        Parameters
        ----------
        other : Telescope
            Another telescope.

        Returns
        -------
        bool
        """
        return self.lattice_size == other.lattice_size and math.isclose(
            self.pixel_scale, other.pixel_scale, rel_tol=1e-12, abs_tol=0.0
        )

    def __repr__(self) -> str:
        return (
            f"Telescope(diameter={self.diameter:g} m, lattice {self.lattice_size} x {self.pixel_scale:g} m, "
            f"obstruction={self.obstruction:g}, {int(self.pupil.sum())} pupil samples)"
        )
