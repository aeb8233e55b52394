"""The system's description, upstream of the light: the telescope (aperture and simulation
lattice), the sources (and asterisms of guide stars), the pupil masks, and the checks every stage runs on its inputs."""

from .pupil import circular_mask
from .source import ARCSEC, Source, asterism
from .telescope import Telescope, lattice_pupil

__all__ = ["ARCSEC", "Source", "asterism", "Telescope", "circular_mask", "lattice_pupil"]
