"""wfrecon: wavefront reconstruction from slope measurements.

Geometries (Fried, Hudgin, Southwell) with masks, exact least-squares and Fourier
reconstructors in Rust, and the simulation around them (screens, sensor, scores, studies).
Conventions: arrays ``[row, col] = [y, x]`` in C order; phase (N, N); slopes ``sx`` along x
(axis 1) and ``sy`` along y (axis 0) with the shapes of ``Geometry.slope_shapes``; slopes in
phase per unit length (a slope times the pitch is a phase difference); NaN outside the mask.
"""

from ._core import (
    DEFAULT_MEMORY_LIMIT,
    Fourier,
    Geometry,
    LeastSquares,
    MemoryLimitError,
    __version__,
)
from . import metrics, screens
from .metrics import correlation, residual_rms, strehl
from .pupil import circular_mask
from .sensor import ShackHartmann

__all__ = [
    "DEFAULT_MEMORY_LIMIT",
    "Fourier",
    "Geometry",
    "LeastSquares",
    "MemoryLimitError",
    "__version__",
    "ShackHartmann",
    "circular_mask",
    "correlation",
    "metrics",
    "residual_rms",
    "screens",
    "strehl",
]
