"""The minimum-variance (MAP) reconstructor, built here from the covariances of
``wfrecon.atmosphere.statistics`` (numpy quadrature; the dense solve is LAPACK's Cholesky through
scipy), sharing the Rust engine of the Linear, LeastSquares or lattice factor it makes; and the
noise helpers the scores use (``noise_vector``, ``noise_ratio``).
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import scipy.linalg

from .._core import (
    DEFAULT_MEMORY_LIMIT,
    METHODS,
    Geometry,
    LatticeMap,
    LeastSquares,
    Linear,
    MemoryLimitError,
    Reconstructor,
)
from ..atmosphere import statistics
from ..system import validation
from ..system.validation import real_array
from .lattice import DEFAULT_LATTICE, check_lattice
from .lattice import engine as lattice_engine


def noise_vector(geometry: Geometry, noise) -> np.ndarray:
    """Slope-noise standard deviations of the valid slopes (stacked order) from a number or
    a pair of arrays shaped like sx and sy; rad per length unit, finite and >= 0."""
    expected = "a standard deviation >= 0 (the slopes' units), or a pair of arrays shaped like sx and sy"
    if isinstance(noise, (bool, np.bool_)) or noise is None:
        raise TypeError(f"noise: expected {expected}, got {type(noise).__name__}")
    if isinstance(noise, (complex, np.complexfloating, str, bytes)):
        raise TypeError(f"noise: expected {expected}, got {type(noise).__name__}")
    if not isinstance(noise, (tuple, list, np.ndarray)):
        try:
            sigma = np.full(geometry.n_slopes, float(noise))
        except (TypeError, ValueError):
            raise TypeError(f"noise: expected {expected}, got {type(noise).__name__}") from None
    else:
        if not (isinstance(noise, (tuple, list)) and len(noise) == 2):
            shape = np.shape(noise) if isinstance(noise, np.ndarray) else f"a {type(noise).__name__} of {len(noise)}"
            raise ValueError(f"noise: expected {expected}, got {shape}")
        (xr, xc), (yr, yc) = geometry.slope_shapes
        for arr, name, shape in [(noise[0], "noise[0]", (xr, xc)), (noise[1], "noise[1]", (yr, yc))]:
            if np.shape(arr) != shape:
                raise ValueError(
                    f"{name}: expected shape {shape} (like {'sx' if name.endswith('0]') else 'sy'}), "
                    f"got {np.shape(arr)}"
                )
        sigma = geometry.stack_slopes(
            real_array(noise[0], "noise[0]", "slope-noise standard deviations"),
            real_array(noise[1], "noise[1]", "slope-noise standard deviations"),
        )
    bad = int(np.sum(~(np.isfinite(sigma) & (sigma >= 0))))
    if bad:
        raise ValueError(f"noise: expected finite standard deviations >= 0, got {bad} that are not")
    return sigma


def _solve_spd(m: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """m⁻¹ rhs for a symmetric positive (semi-)definite m: Cholesky, or, where m is singular
    (zero noise: the model's equations are not independent), its pseudo-inverse."""
    try:
        return scipy.linalg.cho_solve(
            scipy.linalg.cho_factor(m, lower=True, check_finite=False), rhs, check_finite=False
        )
    except np.linalg.LinAlgError:
        return scipy.linalg.pinvh(m, atol=0.0, rtol=1e-12 * m.shape[0]) @ rhs


def noise_ratio(g: Geometry, r0: float, sigma: np.ndarray) -> np.ndarray:
    """λ = σ² h² (r0/h)^(5/3) per slope: the noise variance in units of the turbulence's
    slope variance scale at unit pitch and r0 = 1 pitch, in logarithms (r0 = 1e-300,
    σ = 1e200 or h = 1e-200 overflow the direct products). inf where the noise swamps
    every turbulence the floats can hold: such a slope says nothing."""
    with np.errstate(divide="ignore", over="ignore"):
        log_ratio = 2 * np.log(sigma) + 2 * math.log(g.pitch) + 5 / 3 * (math.log(r0) - math.log(g.pitch))
        return np.exp(log_ratio)


def _dense_matrix(g: Geometry, r0: float, L0: float, sigma: np.ndarray, aliasing: bool) -> np.ndarray:
    """The dense MAP matrix (n_phase, n_slopes), global piston removed.

    Scale-free: with s = (h/r0)^(5/3), C_ss = s/h² C1_ss, C_φs = s/h C1_φs (the covariances
    at unit pitch and r0 = 1 pitch, L0/h), so R = C_φs (C_ss + σ²)⁻¹ = h C1_φs (C1_ss + λ)⁻¹
    with λ = σ² h²/s (``noise_ratio``); the point model likewise. No product of r0, the
    pitch or the noise is formed outside logarithms."""
    unit = statistics.unit_geometry(g)
    L0_pitches = L0 / g.pitch
    lam = noise_ratio(g, r0, sigma)
    seen = np.isfinite(lam)  # an infinitely noisy slope gets a zero column: it is left out
    r = np.zeros((g.n_phase, g.n_slopes))
    if aliasing:
        css = statistics.slope_covariance_unit(unit, L0_pitches, statistics.QUADRATURE_NODES)[np.ix_(seen, seen)]
        css[np.diag_indices_from(css)] += lam[seen]
        cross = statistics.phase_slope_covariance_unit(unit, L0_pitches, statistics.QUADRATURE_NODES)[:, seen]
        if seen.any():
            r[:, seen] = _solve_spd(css, cross.T).T
    else:
        a, d = (op.toarray() for op in unit.operators())
        kept = ~(d[:, ~seen] != 0).any(axis=1)  # the equations that read only seen slopes
        a, d = a[kept], d[kept]
        c_at = -0.5 * statistics.point_structure_unit(unit, L0_pitches) @ a.T  # C Aᵀ (A 1 = 0)
        m = a @ c_at + (d[:, seen] * lam[seen]) @ d[:, seen].T  # A C Aᵀ + D Λ Dᵀ
        if kept.any():
            r = _solve_spd(m, c_at.T).T @ d
    r = r * g.pitch
    return r - r.mean(axis=0)  # the global piston


def _sparse_engine(g: Geometry, r0: float, L0: float, sigma: np.ndarray, memory_limit: int) -> LeastSquares:
    """The sparse MAP: weighted least squares with the biharmonic prior."""
    if not np.any(sigma > 0):
        # No noise: the data term outweighs any prior; the estimate is least squares.
        return LeastSquares(g, method="sparse", memory_limit=memory_limit)
    floor = 1e-6 * sigma.max()  # an exact slope among noisy ones: weighted, not infinitely
    sx, sy = g.split_slopes(np.maximum(sigma, floor))
    precision = 1.0 / statistics.laplacian_variance(g.pitch, r0, L0)
    return LeastSquares(g, method="sparse", memory_limit=memory_limit, noise=(sx, sy), biharmonic=precision)


# The public functions below document their shared parameters (geometry, r0, L0, noise) each in its own
# numpydoc block, which the docs build validates per function: declared boilerplate.
class MAP(Reconstructor):
    """Minimum-variance (maximum a posteriori, for Gaussian statistics) reconstructor.

    Knows the turbulence (von Kármán, Fried parameter ``r0`` and outer scale ``L0`` in
    metres, Kolmogorov for ``L0=inf``; the geometry's pitch is taken in metres) and the slope
    noise (``noise``: standard deviation in the slopes' units, rad per metre; a number or a
    pair of arrays shaped like sx and sy). The estimate of the phase at the valid points:

    * ``aliasing=True`` (the sensor's lenslets known): R = C_φs (C_ss + Cn)⁻¹, C_ss the
      covariance of the lenslet-mean slopes and C_φs their cross-covariance with the phase
      points (``wfrecon.atmosphere.statistics``, exact quadrature), Cn = diag(noise²).
    * ``aliasing=False`` (the point model of eq. 4): R = C Aᵀ (A C Aᵀ + D Cn Dᵀ)⁻¹ D, C the
      phase covariance at the points.

    Both are computed from the structure function alone (C = -D/2 on zero-sum combinations),
    so Kolmogorov needs no special case, and the global piston (mean over the valid points,
    which no slope sees and whose variance is infinite) is removed. Everything else the prior
    informs is estimated (Fried's waffle, the relative pistons of separate pieces).

    ``method``: "dense" (the matrices above, then one product per frame), "sparse" (large N,
    no matrix: one sparse Cholesky solve per frame), or "auto": dense while its matrices
    (about 8 (2m² + 3nm) bytes for n phase points and m slopes) fit in ``memory_limit``,
    else sparse. The sparse MAPs:

    * ``aliasing=True`` (Fried and Southwell): the lenslet-mean slopes made exact on a finer
      lattice of ``lattice`` (q) samples per pitch, the biharmonic prior at the fine spacing,
      the estimate read at the phase points (derivation: the ``wfrecon.reconstruction.lattice`` module notes); within
      1-3 % of the dense lenslet MAP's residual at q = 2 (measured), at q² times the unknowns
      of least squares. q = 1 on Fried is the point model.
    * ``aliasing=False``: the point model with a biharmonic prior,
      (AᵀWA + LᵀL/Var(Lφ)) φ = AᵀW D s through the sparse Cholesky solve of LeastSquares;
      W = Cn⁻¹, for Southwell its diagonal.

    Both remove a piston per connected piece. Hudgin (no lenslet squares) has only the point
    model when sparse: "auto" with ``aliasing=True`` then falls back to it with a warning.
    ``dtype="float32"`` keeps a dense R, or the lattice MAP's factor, in single precision (the
    per-frame solves read half the bytes; accumulation stays float64).

    Parameters
    ----------
    geometry : Geometry
        The geometry, pitch in metres.
    r0 : float
        Fried parameter, metres.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).
    noise : float or tuple of array-like
        Slope-noise standard deviation, rad per metre.
    aliasing : bool
        Model the lenslets' averaging (and so the aliasing).
    method : {"auto", "dense", "sparse"}
        How the estimate is computed.
    lattice : int, optional
        The sparse lenslet-aware MAP's fine samples per pitch q >= 1 (even for Southwell;
        default ``wfrecon.reconstruction.lattice.DEFAULT_LATTICE``); only with aliasing=True and a sparse (or
        "auto") method.
    memory_limit : int
        Bytes the build may take.
    dtype : {"float64", "float32"}
        Precision of a dense R or of the lattice MAP's factor.

    Raises
    ------
    ValueError
        Parameters out of range, or a method that cannot honour them.
    MemoryLimitError
        A dense build over ``memory_limit``.
    """

    r0: float
    L0: float
    noise: np.ndarray  # per valid slope, rad per metre
    aliasing: bool
    method: str  # "dense" or "sparse"
    lattice: int | None  # fine samples per pitch of the sparse lenslet-aware MAP, else None
    _engine: Linear | LeastSquares | LatticeMap
    _memory_limit: int

    def __new__(
        cls,
        geometry: Geometry,
        *,
        r0: float,
        L0: float = math.inf,
        noise,
        aliasing: bool = True,
        method: str = "auto",
        memory_limit: int = DEFAULT_MEMORY_LIMIT,
        dtype="float64",
        lattice: int | None = None,
    ) -> MAP:
        if not isinstance(geometry, Geometry):
            raise TypeError(f"geometry: expected a wfrecon.Geometry, got {type(geometry).__name__}")
        r0, L0 = statistics.check_turbulence(r0, L0)
        sigma = noise_vector(geometry, noise)
        memory_limit = validation.memory_limit(memory_limit)
        if method not in METHODS:
            raise ValueError(f"unknown MAP method {method!r}: expected one of {', '.join(map(repr, METHODS))}")
        if not isinstance(aliasing, (bool, np.bool_)):
            raise TypeError(f"aliasing: expected True or False, got {type(aliasing).__name__}")
        if method == "sparse" and aliasing and geometry.kind == "hudgin":
            raise ValueError(
                "aliasing: expected False for a sparse Hudgin MAP (the lenslet-aware sparse MAP needs Fried or "
                "Southwell lenslets), got True"
            )
        if lattice is not None and (method == "dense" or not aliasing):
            why = "method='dense'" if method == "dense" else "aliasing=False (the point model)"
            raise ValueError(
                f"lattice: the fine lattice is the sparse lenslet-aware MAP's; with {why} it is not used: drop it"
            )
        if lattice is None:
            lattice = DEFAULT_LATTICE
        q = check_lattice(lattice, geometry) if geometry.kind != "hudgin" else None
        n, m = geometry.n_phase, geometry.n_slopes
        dense_bytes = 8 * (2 * m * m + 3 * n * m)
        if method == "auto":
            method = "dense" if dense_bytes <= memory_limit else "sparse"
            if method == "sparse" and aliasing and geometry.kind == "hudgin":
                warnings.warn(
                    f"MAP: the dense matrices ({dense_bytes} bytes) exceed memory_limit={memory_limit}; "
                    "using the sparse MAP with the point model (aliasing=False: Hudgin has no lenslet squares)",
                    stacklevel=2,
                )
                aliasing = False
        if method == "dense" and dense_bytes > memory_limit:
            raise MemoryLimitError(
                f"a dense MAP with {n} phase points and {m} slopes would need {dense_bytes} bytes, above the memory "
                f"limit of {memory_limit} bytes; raise memory_limit= or use method='sparse'"
            )
        engine: Linear | LeastSquares | LatticeMap
        if method == "dense":
            engine = Linear(geometry, _dense_matrix(geometry, r0, L0, sigma, bool(aliasing)), dtype=dtype)
        elif aliasing:
            assert q is not None
            engine = lattice_engine(geometry, r0, L0, noise_ratio(geometry, r0, sigma), q, memory_limit, dtype)
        else:
            engine = _sparse_engine(geometry, r0, L0, sigma, memory_limit)
        self = super().__new__(cls, engine)  # reconstruct() is the engine's, in Rust
        self._engine, self._memory_limit = engine, int(memory_limit)
        self.r0, self.L0, self.noise, self.aliasing, self.method = r0, L0, sigma, bool(aliasing), method
        self.lattice = q if method == "sparse" and aliasing else None
        return self

    def matrix(self) -> np.ndarray:
        """R (n_phase, n_slopes) on the stacked valid slopes (the sparse method builds it on
        request, within its memory limit).

        Returns
        -------
        numpy.ndarray
            R (n_phase, n_slopes) float64, rad per (rad/m).

        Raises
        ------
        MemoryLimitError
            R over the memory limit the MAP was built with.
        """
        if not isinstance(self._engine, LatticeMap):
            return self._engine.matrix()
        g = self.geometry
        n, m = g.n_phase, g.n_slopes
        if 8 * n * m > self._memory_limit:
            raise MemoryLimitError(
                f"R ({n} x {m}) would need {8 * n * m} bytes, above the memory limit of {self._memory_limit} bytes; "
                "reconstruct() needs no matrix"
            )
        r = np.empty((n, m))
        chunk = max(1, min(m, (64 << 20) // (8 * 2 * m)))  # unit slope frames, 64 MB at a time
        for start in range(0, m, chunk):
            stop = min(m, start + chunk)
            unit = np.zeros((stop - start, m))
            unit[np.arange(stop - start), np.arange(start, stop)] = 1.0
            sx, sy = g.split_slopes(unit)
            r[:, start:stop] = self._engine.reconstruct(np.nan_to_num(sx), np.nan_to_num(sy))[:, g.mask].T
        return r

    def __repr__(self) -> str:
        extra = f", lattice={self.lattice}" if self.lattice is not None else ""
        return (
            f"MAP({self.geometry!r}, r0={self.r0}, L0={self.L0}, aliasing={self.aliasing}, "
            f"method={self.method!r}{extra})"
        )
