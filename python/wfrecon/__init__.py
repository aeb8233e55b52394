"""wfrecon: wavefront reconstruction from slope measurements, and the adaptive-optics loop.

The package follows the light; each subpackage imports only from those before it:

* ``system`` -- the telescope (aperture, simulation lattice), sources, pupils, input checks;
* ``atmosphere`` -- phase screens, von Kármán layers at altitudes in frozen flow, the
  turbulence's statistics, and r0, L0 and the noise estimated (once, or tracked);
* ``sensing`` -- the sensor protocol, the Shack-Hartmann (geometric and diffractive), the pyramid,
  the centroiders;
* ``correction`` -- the deformable mirror and its interaction and command matrices;
* ``reconstruction`` -- slopes -> phase (or commands): least squares, Fourier, MAP, the lattice
  MAP, CuReD, the one registry, the adaptive reconstructor (in Rust, ``_core``, where it counts);
* ``control`` -- the loop, its stability, modal gains;
* ``metrics`` and ``zernike`` -- scores and modes; ``io`` -- files (FITS, npz, AOT telemetry,
  slopes, system descriptions); ``pipeline`` -- camera frames to a phase and a report in two calls;
* ``studies`` and ``cli`` -- the Monte Carlo studies and the ``wfrecon`` command.

Conventions: arrays ``[row, col] = [y, x]`` in C order; phase (N, N); slopes ``sx`` along x
(axis 1) and ``sy`` along y (axis 0) with the shapes of ``Geometry.slope_shapes``; slopes in
phase per unit length (a slope times the pitch is a phase difference); NaN outside the mask.
The modules of earlier versions (``wfrecon.screens``, ``wfrecon.loop``, ``wfrecon.mirror``, ...)
are still importable under their old names: each is the module it became.
"""

import sys as _sys

from . import (
    atmosphere,
    control,
    correction,
    io,
    metrics,
    pipeline,
    reconstruction,
    sensing,
    system,
    zernike,
)
from ._core import GEOMETRIES, MAX_N, Geometry, __version__
from .atmosphere import (
    PROFILES,
    FrozenFlow,
    Profile,
    SeeingWalk,
    TurbulenceEstimate,
    TurbulenceTracker,
    estimate_turbulence,
    screens,
)
from .control import Loop, LoopResult, RealTime, TomographicLoop, TomographyResult, modal
from .control import loop as _loop
from .correction import DeformableMirror, interaction_matrix
from .io import aot, files, read_aot, read_slopes, write_aot
from .metrics import correlation, expected_error, residual_rms, strehl
from .reconstruction import (
    DEFAULT_MEMORY_LIMIT,
    MAP,
    Adaptive,
    CuReD,
    Fourier,
    LeastSquares,
    Linear,
    LowOrder,
    MemoryLimitError,
    Reconstructor,
    Tomography,
    lattice,
)
from .reconstruction import adaptive as _adaptive
from .sensing import (
    Pyramid,
    ShackHartmann,
    TipTiltSensor,
    centroids,
    lenslet_boxes,
    lenslet_flux,
    lit_lenslets,
    phase_mask,
    valid_lenslets,
)
from .sensing import centroiding as _centroiding
from .sensing import shack_hartmann as _shack_hartmann
from .system import Source, Telescope, asterism, circular_mask
from .system import pupil as _pupil

# The modules of earlier versions, under their old names (``import wfrecon.loop``, ``from
# wfrecon.sensor import ShackHartmann`` keep working): each is the module or package its public
# names went to (``turbulence`` -> ``atmosphere``, ``mirror`` -> ``correction``,
# ``reconstructors`` -> ``reconstruction``: packages that re-export them).
_OLD_NAMES = {
    "screens": screens,
    "atmosphere": atmosphere,
    "turbulence": atmosphere,
    "sensor": _shack_hartmann,
    "centroiding": _centroiding,
    "pupil": _pupil,
    "mirror": correction,
    "reconstructors": reconstruction,
    "adaptive": _adaptive,
    "loop": _loop,
    "modal": modal,
    "files": files,
    "aot": aot,
}
for _name, _module in _OLD_NAMES.items():
    _sys.modules.setdefault(f"{__name__}.{_name}", _module)
turbulence = atmosphere
sensor = _shack_hartmann
centroiding = _centroiding
mirror = correction
reconstructors = reconstruction
loop = _loop
del _name, _module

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
    "Pyramid",
    "RealTime",
    "Reconstructor",
    "ShackHartmann",
    "TipTiltSensor",
    "Source",
    "Telescope",
    "LowOrder",
    "Tomography",
    "TomographicLoop",
    "TomographyResult",
    "Profile",
    "PROFILES",
    "asterism",
    "TurbulenceEstimate",
    "TurbulenceTracker",
    "__version__",
    "aot",
    "atmosphere",
    "centroiding",
    "centroids",
    "circular_mask",
    "control",
    "correction",
    "correlation",
    "estimate_turbulence",
    "expected_error",
    "files",
    "interaction_matrix",
    "io",
    "lattice",
    "lenslet_boxes",
    "lenslet_flux",
    "lit_lenslets",
    "loop",
    "metrics",
    "mirror",
    "modal",
    "phase_mask",
    "pipeline",
    "read_aot",
    "read_slopes",
    "reconstruction",
    "reconstructors",
    "residual_rms",
    "screens",
    "sensing",
    "sensor",
    "strehl",
    "system",
    "turbulence",
    "valid_lenslets",
    "write_aot",
    "zernike",
]
