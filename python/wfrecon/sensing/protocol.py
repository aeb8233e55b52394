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
