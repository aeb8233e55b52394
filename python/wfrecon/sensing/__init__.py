"""Wavefront sensing: the protocol every sensor keeps, the Shack-Hartmann (geometric and
diffractive), the pyramid, a natural star's tip/tilt sensor (for laser-star tomography), and the
centroiders that turn camera frames into spot positions."""

from .centroiding import CENTROID_METHODS, centroids, lenslet_boxes, lenslet_flux, phase_mask, valid_lenslets
from .protocol import Sensor, check_sensor
from .pyramid import Pyramid, lit_lenslets, modulation_points
from .shack_hartmann import ShackHartmann
from .tip_tilt import TipTiltSensor

__all__ = [
    "CENTROID_METHODS",
    "Pyramid",
    "Sensor",
    "ShackHartmann",
    "TipTiltSensor",
    "centroids",
    "check_sensor",
    "lenslet_boxes",
    "lenslet_flux",
    "lit_lenslets",
    "modulation_points",
    "phase_mask",
    "valid_lenslets",
]
