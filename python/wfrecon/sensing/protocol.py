"""The contract between a wavefront sensor and the rest of wfrecon.

A sensor is given a telescope (the lattice it reads, ``wfrecon.system.Telescope``), a source
(``wfrecon.system.Source``) and, each frame, the phase on that lattice (radians at the sensing
wavelength). It gives:

* ``measure(screen)``: its measurements of one screen as a vector, noise included, NaN where one
  could not be made (a lenslet without light): what a loop reads every frame;
* ``slopes(screen)`` and ``geometry``: its measurements as slopes of a ``Geometry`` (rad per
  metre), the maps every phase reconstructor takes, and the geometry that says where they sit
  (its phase points are also the mirror's actuators); ``measure`` is ``geometry.stack_slopes``
  of ``slopes``;
* ``truth(screen)``: the screen at the geometry's phase points, to score a reconstruction;
* ``noiseless()``: the same sensor without noise, for calibration (interaction matrices,
  references); ``calibration_amplitude``: the push-pull amplitude (radians of command) its
  interaction matrix is measured with;
* ``linear`` and ``slope_matrix()``: whether its measurements are linear in the screen, and then
  the sparse matrix that makes them (the loop's fast path, the loop's optical-gain estimate);
* ``local``: whether each measurement sees only the phase over its own lenslet (a
  Shack-Hartmann's), so that an interaction matrix may poke actuators far apart at once; a
  pyramid's are not (its signals are Fourier-filtered);
* ``noise``, ``oversample`` (lattice samples per pitch) and ``lattice_size`` (samples per side).

``ShackHartmann`` and ``Pyramid`` implement it; ``FrozenFlow``, ``DeformableMirror``,
``interaction_matrix``, ``Loop`` and the studies take any object that does (``check_sensor``).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .._core import Geometry
from ..system import validation
from ..system.source import Source
from ..system.telescope import Telescope

#: What ``check_sensor`` asks of an object.
SENSOR_ATTRIBUTES = (
    "geometry", "telescope", "source", "oversample", "lattice_size", "noise", "linear", "local",
    "calibration_amplitude", "measure", "slopes", "truth", "noiseless", "slope_matrix",
)  # fmt: skip


@runtime_checkable
class Sensor(Protocol):
    """The sensor protocol (module notes): the attributes and methods every sensor has. Not
    made itself: ``isinstance(obj, Sensor)`` tells whether an object keeps it.

    Parameters
    ----------
    *args, **kwargs
        None are taken (a protocol is not instantiated).
    """

    geometry: Geometry
    telescope: Telescope
    source: Source
    oversample: int
    lattice_size: int
    noise: float
    linear: bool
    local: bool
    calibration_amplitude: float

    def measure(self, screen) -> np.ndarray: ...

    def slopes(self, screen) -> tuple[np.ndarray, np.ndarray]: ...

    # truth documents the screen as every sensor method does, in its own numpydoc block (validated
    # per function by the docs build): declared boilerplate.
    def truth(self, screen) -> np.ndarray: ...

    def noiseless(self) -> Sensor: ...

    def slope_matrix(self): ...


def check_sensor(value, name: str = "sensor"):
    """``value`` if it is a sensor (it has every member of ``SENSOR_ATTRIBUTES``), else a
    TypeError naming what it lacks.

    Parameters
    ----------
    value : object
        What the caller gave.
    name : str
        The argument's name, for the message.

    Returns
    -------
    Sensor
        ``value``.

    Raises
    ------
    TypeError
        An object that is not a sensor.
    """
    missing = [a for a in SENSOR_ATTRIBUTES if not hasattr(value, a)]
    if missing:
        raise TypeError(
            f"{name}: expected a wavefront sensor (wfrecon.ShackHartmann, wfrecon.Pyramid, or an object with "
            f"{', '.join(SENSOR_ATTRIBUTES)}), got {type(value).__name__} without {', '.join(missing)}"
        )
    return value


def sensor_system(geometry: Geometry, oversample: int, source, telescope) -> tuple[Source, Telescope]:
    """A sensor's source and telescope checked: the given ones, or an on-axis natural star at 500 nm
    and ``Telescope.for_geometry(geometry, oversample)``; a given telescope must have that lattice.

    Parameters
    ----------
    geometry : Geometry
        The sensor's.
    oversample : int
        Lattice samples per pitch.
    source : Source or None
        The star.
    telescope : Telescope or None
        The aperture and lattice.

    Returns
    -------
    (Source, Telescope)

    Raises
    ------
    TypeError
        A source or telescope of another kind.
    ValueError
        A telescope of another lattice.
    """
    if source is not None and not isinstance(source, Source):
        raise TypeError(f"source: expected a wfrecon.Source, got {type(source).__name__}")
    own = Telescope.for_geometry(geometry, oversample)
    if telescope is None:
        telescope = own
    elif not isinstance(telescope, Telescope):
        raise TypeError(f"telescope: expected a wfrecon.Telescope, got {type(telescope).__name__}")
    elif not telescope.same_lattice(own):
        raise ValueError(
            f"telescope: its lattice ({telescope.lattice_size} samples of {telescope.pixel_scale:g} m) is not this "
            f"sensor's ({own.lattice_size} of {own.pixel_scale:g} m: N x oversample + 1 samples of pitch / "
            "oversample)"
        )
    return (Source() if source is None else source), telescope


class LatticeSensor:
    """What every wfrecon sensor reading the lattice shares: the check of a screen's shape and
    the truth at the geometry's phase points (point [r, c] at lattice sample (r q + q/2, c q + q/2)).
    A subclass sets ``lattice_size`` and ``_truth_index`` (the sample of each phase point)."""

    lattice_size: int
    _truth_index: np.ndarray

    def _check(self, screen) -> np.ndarray:
        s = validation.real_array(screen, "screen", "phase in radians")
        if s.ndim < 2 or s.shape[-2:] != (self.lattice_size, self.lattice_size):
            raise ValueError(
                f"screen: expected shape ({self.lattice_size}, {self.lattice_size}) "
                f"(N * oversample + 1 samples over the aperture), got {s.shape}"
            )
        return s

    def truth(self, screen) -> np.ndarray:
        """The screen at the phase points, (N, N) (or a stack).

        Parameters
        ----------
        screen : array-like
            (lattice_size, lattice_size) or (F, lattice_size, lattice_size), radians.

        Returns
        -------
        numpy.ndarray
            (N, N) or (F, N, N), radians.
        """
        s = self._check(screen)
        i = self._truth_index
        return s[..., i[:, None], i[None, :]]
