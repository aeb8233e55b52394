"""The system's description, upstream of the light: the telescope (aperture and simulation
lattice), the sources, the pupil masks, and the checks every stage runs on its inputs."""

from .pupil import circular_mask
from .source import ARCSEC, Source
from .telescope import Telescope, lattice_pupil

__all__ = ["ARCSEC", "Source", "Telescope", "circular_mask", "lattice_pupil"]
