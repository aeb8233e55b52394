"""Reconstruction: slopes -> phase (or commands). Each is built once from a ``Geometry`` (its
factorization, matrix, FFT plans and filters made there) and then called per frame or on
stacks with ``reconstruct(sx, sy, out=None)``: NaN outside the mask, the GIL released,
Ctrl-C honoured between frames. Slopes are phase per unit length (rad per metre when the
pitch is in metres); the phase comes out in the slopes' units times the pitch's: radians
for rad/m and metres (``wfrecon reconstruct --images`` without the optics gives centroid
pixels times pitches, and says so in its outputs).

* :class:`LeastSquares` -- the minimum-norm least-squares solution pinv(A) @ D @ s (the
  paper's "vector matrix multiply"): ``method="dense"`` keeps R = pinv(A) D and multiplies,
  ``"sparse"`` solves a sparse Cholesky factor per frame (any N, no matrix), ``"auto"``
  picks dense while R fits a quarter of ``memory_limit``. Optional: ``noise=`` for weighted
  least squares, ``regularization=α`` for a ridge (Tikhonov) term α/h² |φ|².
* :class:`Fourier` -- O(N² log N) filters of each geometry's periodic model, with
  ``boundary`` "periodic" (the paper's), "extension" (default), "mirror" or "gerchberg"
  (``iterations``); Fried also takes ``filter="modified-hudgin"``.
* :class:`MAP` -- the minimum-variance estimate for von Kármán turbulence (r0, L0) and slope
  noise: dense on the exact covariance of lenslet-mean slopes (``aliasing=True``) or of the
  point model, or sparse with a biharmonic prior for large N.
* :class:`Linear` -- any reconstructor given by its matrix (a calibrated one, say).
* :class:`CuReD` -- the cumulative reconstructor with domain decomposition (Fried): O(N²)
  per frame, no matrix; ``domain`` lenslets per domain side (default 8) trades noise
  propagation (smaller is better) against speed.

Which to use: with little noise and well-sampled turbulence, least squares (exact where the
model holds); with noise, or a pitch not small beside r0 (aliasing), MAP, whose prior knows
what the slopes cannot say; Fourier "extension" when per-frame time matters most, and
"gerchberg" to approach least squares on a pupil. Least squares and Fourier remove the modes
no slope sees (piston per piece; Fried's waffle); MAP estimates every mode its prior informs
and removes only the global piston.

Every one is a kind of :class:`Reconstructor` (``isinstance(r, Reconstructor)``; its
``reconstruct`` runs in Rust, ``wfrecon._core``). MAP builds its matrix here, from the
covariances of :mod:`wfrecon.atmosphere.statistics` (numpy quadrature; the dense solve is LAPACK's
Cholesky through scipy), and shares the engine of the Linear or LeastSquares it makes.

The registry (``build_reconstructor``, ``REGISTRY``) names every reconstructor and loop
controller; ``lattice`` assembles the sparse lenslet-aware MAP; ``adaptive`` rebuilds one from the
tracked r0 and noise; ``tomography`` estimates layers in altitude from many guide stars and fits
mirrors at altitudes over a field (:class:`Tomography`).
"""

from .._core import (
    BOUNDARIES,
    DEFAULT_CURED_DOMAIN,
    DEFAULT_ITERATIONS,
    DEFAULT_MEMORY_LIMIT,
    FILTERS,
    MAX_ITERATIONS,
    METHODS,
    CuReD,
    Fourier,
    LeastSquares,
    Linear,
    MemoryLimitError,
    Reconstructor,
)
from . import fdpcg, lattice, low_order, tomography
from .adaptive import Adaptive
from .low_order import LowOrder
from .optimal import MAP, noise_ratio, noise_vector
from .registry import PHASE_RECONSTRUCTORS, RECONSTRUCTORS, REGISTRY, build_reconstructor
from .tomography import Tomography

__all__ = [
    "Adaptive",
    "BOUNDARIES",
    "CuReD",
    "DEFAULT_CURED_DOMAIN",
    "DEFAULT_ITERATIONS",
    "DEFAULT_MEMORY_LIMIT",
    "FILTERS",
    "Fourier",
    "LeastSquares",
    "Linear",
    "MAP",
    "MAX_ITERATIONS",
    "METHODS",
    "MemoryLimitError",
    "PHASE_RECONSTRUCTORS",
    "RECONSTRUCTORS",
    "REGISTRY",
    "Reconstructor",
    "build_reconstructor",
    "fdpcg",
    "lattice",
    "low_order",
    "tomography",
    "LowOrder",
    "Tomography",
    "noise_ratio",
    "noise_vector",
]
