"""Reconstructors: slopes -> phase. Each is built once from a ``Geometry`` (its
factorization, matrix, FFT plans and filters made there) and then called per frame or on
stacks with ``reconstruct(sx, sy, out=None)``: NaN outside the mask, the modes no slope
sees removed (piston per piece; for Fried also waffle), the GIL released, Ctrl-C honoured
between frames. Slopes are phase per unit length (rad per pitch unit); the phase comes out
in radians.

* :class:`LeastSquares` -- the minimum-norm least-squares solution pinv(A) @ D @ s (the
  paper's "vector matrix multiply"): ``method="dense"`` keeps R = pinv(A) D and multiplies,
  ``"sparse"`` solves a sparse Cholesky factor per frame (any N, no matrix), ``"auto"``
  picks dense while R fits a quarter of ``memory_limit``. The most accurate on ideal data.
* :class:`Fourier` -- O(N² log N) filters of each geometry's periodic model, with
  ``boundary`` "periodic" (the paper's), "extension" (default), "mirror" or "gerchberg"
  (``iterations``); Fried also takes ``filter="modified-hudgin"``. The fastest at large N.

Which to use: least squares for accuracy (exact where the model holds) at any N that fits
(dense to N ~ 64, sparse beyond); Fourier "extension" when per-frame time matters most,
"gerchberg" to approach least squares on a pupil. The formulas are in the Rust sources
(src/grounded.rs, src/dense.rs, src/fourier.rs) and the README.

Both are kinds of :class:`Reconstructor` (``isinstance(r, Reconstructor)``), which holds the
shared ``geometry`` and ``reconstruct``. They are implemented in Rust (``wfrecon._core``);
this module is where they are found.
"""

from ._core import (
    BOUNDARIES,
    DEFAULT_ITERATIONS,
    DEFAULT_MEMORY_LIMIT,
    FILTERS,
    MAX_ITERATIONS,
    METHODS,
    Fourier,
    LeastSquares,
    MemoryLimitError,
    Reconstructor,
)

__all__ = [
    "BOUNDARIES",
    "DEFAULT_ITERATIONS",
    "DEFAULT_MEMORY_LIMIT",
    "FILTERS",
    "MAX_ITERATIONS",
    "METHODS",
    "Fourier",
    "LeastSquares",
    "MemoryLimitError",
    "Reconstructor",
]
