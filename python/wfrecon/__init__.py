"""wfrecon: wavefront reconstruction from slope measurements.

The package follows the data, the physics first: ``screens`` (random phase, radians) ->
``Geometry`` and ``pupil`` (where phase and slopes sit) -> ``sensor`` (slopes, or camera
images, from a screen) -> ``centroiding`` (frames -> centroids -> valid lenslets) ->
``reconstructors`` (slopes -> phase, in Rust; ``turbulence`` gives MAP its statistics) ->
``metrics`` (scores) and ``zernike`` (modes, fits) -> ``files`` (FITS and reports);
``pipeline`` joins frames -> slopes -> phase -> report in two calls. The tools are apart,
in ``wfrecon.tools``: ``study`` and ``paper``, ``noise_study`` (Monte Carlo studies),
and ``cli`` (the ``wfrecon`` command).

Conventions: arrays ``[row, col] = [y, x]`` in C order; phase (N, N); slopes ``sx`` along x
(axis 1) and ``sy`` along y (axis 0) with the shapes of ``Geometry.slope_shapes``; slopes in
phase per unit length (a slope times the pitch is a phase difference); NaN outside the mask.
"""

from . import centroiding, files, metrics, pipeline, reconstructors, screens, turbulence, zernike
from ._core import GEOMETRIES, MAX_N, Geometry, __version__
from .centroiding import centroids, lenslet_boxes, lenslet_flux, phase_mask, valid_lenslets
from .metrics import correlation, expected_error, residual_rms, strehl
from .pupil import circular_mask
from .reconstructors import (
    DEFAULT_MEMORY_LIMIT,
    MAP,
    CuReD,
    Fourier,
    LeastSquares,
    Linear,
    MemoryLimitError,
    Reconstructor,
)
from .sensor import ShackHartmann
from .turbulence import TurbulenceEstimate, estimate_turbulence

__all__ = [
    "DEFAULT_MEMORY_LIMIT",
    "GEOMETRIES",
    "MAX_N",
    "CuReD",
    "Fourier",
    "Geometry",
    "LeastSquares",
    "Linear",
    "MAP",
    "MemoryLimitError",
    "Reconstructor",
    "ShackHartmann",
    "TurbulenceEstimate",
    "__version__",
    "circular_mask",
    "centroiding",
    "centroids",
    "correlation",
    "estimate_turbulence",
    "expected_error",
    "files",
    "lenslet_boxes",
    "lenslet_flux",
    "metrics",
    "phase_mask",
    "pipeline",
    "reconstructors",
    "residual_rms",
    "screens",
    "strehl",
    "turbulence",
    "valid_lenslets",
    "zernike",
]
