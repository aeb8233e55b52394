"""wfrecon: wavefront reconstruction from slope measurements.

The package follows the data, the physics first: ``screens`` (random phase, radians) ->
``Geometry`` and ``pupil`` (where phase and slopes sit) -> ``sensor`` (slopes, or camera
images, from a screen) -> ``centroiding`` (frames -> centroids -> valid lenslets) ->
``reconstructors`` (slopes -> phase, in Rust; ``turbulence`` gives MAP its statistics) ->
``metrics`` (scores) and ``zernike`` (modes, fits) -> ``files`` (FITS and reports);
the loop: ``atmosphere`` (frozen-flow turbulence) -> ``mirror`` (deformable mirror,
interaction matrices) -> ``loop`` (the integrator, residuals, Strehl, PSF) -> ``modal``
(per-frequency gains from telemetry);
``pipeline`` joins frames -> slopes -> phase -> report in two calls. The tools are apart,
in ``wfrecon.tools``: ``study`` and ``paper``, ``noise_study`` (Monte Carlo studies),
and ``cli`` (the ``wfrecon`` command).

Conventions: arrays ``[row, col] = [y, x]`` in C order; phase (N, N); slopes ``sx`` along x
(axis 1) and ``sy`` along y (axis 0) with the shapes of ``Geometry.slope_shapes``; slopes in
phase per unit length (a slope times the pitch is a phase difference); NaN outside the mask.
"""

from . import (
    aot,
    atmosphere,
    centroiding,
    files,
    loop,
    metrics,
    mirror,
    modal,
    pipeline,
    reconstructors,
    screens,
    turbulence,
    zernike,
)
from ._core import GEOMETRIES, MAX_N, Geometry, __version__
from .adaptive import Adaptive
from .aot import read_aot, write_aot
from .atmosphere import FrozenFlow, SeeingWalk
from .centroiding import centroids, lenslet_boxes, lenslet_flux, phase_mask, valid_lenslets
from .loop import Loop, LoopResult
from .metrics import correlation, expected_error, residual_rms, strehl
from .mirror import DeformableMirror, interaction_matrix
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
from .turbulence import TurbulenceEstimate, TurbulenceTracker, estimate_turbulence

__all__ = [
    "Adaptive",
    "DEFAULT_MEMORY_LIMIT",
    "GEOMETRIES",
    "MAX_N",
    "CuReD",
    "DeformableMirror",
    "Fourier",
    "FrozenFlow",
    "SeeingWalk",
    "Geometry",
    "LeastSquares",
    "Linear",
    "Loop",
    "LoopResult",
    "MAP",
    "MemoryLimitError",
    "Reconstructor",
    "ShackHartmann",
    "TurbulenceEstimate",
    "TurbulenceTracker",
    "__version__",
    "aot",
    "atmosphere",
    "circular_mask",
    "centroiding",
    "centroids",
    "correlation",
    "estimate_turbulence",
    "expected_error",
    "files",
    "interaction_matrix",
    "lenslet_boxes",
    "lenslet_flux",
    "loop",
    "metrics",
    "mirror",
    "modal",
    "phase_mask",
    "pipeline",
    "read_aot",
    "reconstructors",
    "residual_rms",
    "screens",
    "strehl",
    "turbulence",
    "valid_lenslets",
    "write_aot",
    "zernike",
]
