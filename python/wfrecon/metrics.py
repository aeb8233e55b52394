"""Scores of a reconstruction against the truth at the phase points.

NaN marks points outside a mask: they, and points outside ``mask``, are left out.
Infinite values are an error (a NaN-free reconstruction that overflowed is not a score).
Inputs: a single set of points (1-D) or phase map (2-D) gives a float; stacks (F, N, N)
(any leading axes) give an array of scores, one per frame. Phases are real, in radians.

:func:`expected_error` is the theory behind a residual: the mean residual variance a linear
reconstructor leaves, from the turbulence and noise statistics instead of screens.
"""

from __future__ import annotations

import math

import numpy as np

from ._core import DEFAULT_MEMORY_LIMIT, Geometry, MemoryLimitError
from .atmosphere import statistics
from .reconstruction.optimal import noise_ratio, noise_vector
from .system import validation
from .system.validation import to_unit


def _real(a, what: str) -> np.ndarray:
    arr = np.asarray(a)
    if arr.dtype.kind == "c":
        raise TypeError(f"{what}: expected a real array (phase in radians), got dtype {arr.dtype}")
    if arr.dtype.kind not in "fiub":
        raise TypeError(f"{what}: expected a real numeric array, got dtype {arr.dtype}")
    arr = arr.astype(float, copy=False)
    infinite = int(np.isinf(arr).sum())
    if infinite:
        raise ValueError(f"{what}: expected finite values (NaN outside a mask), got {infinite} infinite value(s)")
    return arr


def _valid(truth, estimate, mask):
    t = _real(truth, "truth")
    e = _real(estimate, "estimate")
    if t.shape != e.shape:
        raise ValueError(f"estimate: expected the shape of truth {t.shape}, got {e.shape}")
    if t.ndim == 0:
        raise ValueError("truth: expected points (1-D), a phase map (2-D) or a stack of them, got a scalar")
    frame = t.shape[-2:] if t.ndim >= 2 else t.shape
    valid = ~(np.isnan(t) | np.isnan(e))
    if mask is not None:
        m = np.asarray(mask)
        if m.dtype != bool:
            raise TypeError(f"mask: expected a boolean array, got dtype {m.dtype}")
        if m.shape != frame:
            raise ValueError(f"mask: expected shape {frame}, got {m.shape}")
        valid &= m
    return t, e, valid


def _per_frame(fn, truth, estimate, mask):
    t, e, valid = _valid(truth, estimate, mask)
    if t.ndim <= 2:
        return fn(t[valid], e[valid])
    lead = t.shape[:-2]
    t, e, valid = (a.reshape((-1,) + a.shape[-2:]) for a in (t, e, valid))
    return np.array([fn(tf[v], ef[v]) for tf, ef, v in zip(t, e, valid, strict=True)]).reshape(lead)


def _pearson(t, e):
    # Scale-free: each side to [-1, 1] first (values near 1e200 overflow the sums).
    t, e = to_unit(t)[0], to_unit(e)[0]
    t, e = t - t.mean(), e - e.mean()
    denom = np.sqrt(np.dot(t, t) * np.dot(e, e))
    return float(np.dot(t, e) / denom) if denom > 0 else float("nan")


def _rms(t, e):
    # Both sides by one power of two first: the difference of values near 1e308 overflows,
    # and their squares from 1e155 on.
    scale = to_unit(np.concatenate([t, e]))[1]
    d = np.ldexp(t, -scale) - np.ldexp(e, -scale)
    d, inner = to_unit(d - d.mean())
    with np.errstate(over="ignore"):  # an rms above 1.8e308 is inf, as it is
        return float(np.ldexp(np.sqrt(np.mean(d**2)), scale + inner))


# The public functions below document their shared parameters (truth, estimate, mask; r0, L0, noise) each in its own
# numpydoc block, which the docs build validates per function: declared boilerplate.
def correlation(truth, estimate, mask=None):
    """Pearson correlation coefficient between truth and estimate (the paper's score):
    dimensionless, blind to scale and offset. NaN when either has no variation.

    Parameters
    ----------
    truth, estimate : array-like
        Phases of one shape (N, N) or stacks (F, N, N), radians; NaN outside the pupil.
    mask : array-like, optional
        Boolean (N, N): the points scored (default: where both are finite).

    Returns
    -------
    float or numpy.ndarray
        The coefficient in [-1, 1], one per frame for a stack.
    """
    return _per_frame(_pearson, truth, estimate, mask)


def residual_rms(truth, estimate, mask=None):
    """RMS of truth - estimate with its piston removed, in the units of the phase (rad).

    Parameters
    ----------
    truth, estimate : array-like
        Phases of one shape (N, N) or stacks (F, N, N), radians; NaN outside the pupil.
    mask : array-like, optional
        Boolean (N, N): the points scored (default: where both are finite).

    Returns
    -------
    float or numpy.ndarray
        RMS residual in the phase's units (rad), one per frame for a stack.
    """
    return _per_frame(_rms, truth, estimate, mask)


def strehl(truth, estimate, mask=None):
    """Maréchal estimate exp(-σ²) of the Strehl ratio, σ the residual RMS in radians.

    Parameters
    ----------
    truth, estimate : array-like
        Phases of one shape (N, N) or stacks (F, N, N), radians at the wavelength of interest.
    mask : array-like, optional
        Boolean (N, N): the points scored (default: where both are finite).

    Returns
    -------
    float or numpy.ndarray
        exp(-σ²), dimensionless, one per frame for a stack.
    """
    return np.exp(-(np.asarray(residual_rms(truth, estimate, mask)) ** 2))


def reconstructor_matrix(reconstructor, geometry: Geometry, memory_limit: int = DEFAULT_MEMORY_LIMIT) -> np.ndarray:
    """R (n_phase, n_slopes), phase (rad) at the valid points from the stacked valid slopes:
    a matrix as given, an object's ``matrix()``, or, for any other linear reconstructor (a
    Fourier one), its responses to the unit slope vectors (n_slopes reconstructions).

    Parameters
    ----------
    reconstructor : Reconstructor or array-like
        The reconstructor, or a matrix (n_phase, n_slopes).
    geometry : Geometry
        Its geometry.
    memory_limit : int
        Bytes the matrix may take.

    Returns
    -------
    numpy.ndarray
        R (n_phase, n_slopes) float64.

    Raises
    ------
    MemoryLimitError
        The matrix would exceed ``memory_limit``.
    """
    n, m = geometry.n_phase, geometry.n_slopes
    memory_limit = validation.memory_limit(memory_limit)
    if isinstance(reconstructor, np.ndarray):
        r = _real(reconstructor, "reconstructor")
    else:
        owner = getattr(reconstructor, "geometry", None)
        if owner is not None and (owner.kind, owner.n, owner.pitch) != (geometry.kind, geometry.n, geometry.pitch):
            raise ValueError(f"reconstructor: expected one built for {geometry!r}, got one built for {owner!r}")
        if owner is not None and not np.array_equal(owner.mask, geometry.mask):
            raise ValueError("reconstructor: expected one built on geometry's mask, got another mask")
        if hasattr(reconstructor, "matrix"):
            r = np.asarray(reconstructor.matrix(), float)
        elif hasattr(reconstructor, "reconstruct"):
            need = 8 * (2 * m * geometry.n**2 + n * m)
            if need > memory_limit:
                raise MemoryLimitError(
                    f"the {m} unit responses of the reconstructor would need {need} bytes, above the memory "
                    f"limit of {memory_limit} bytes"
                )
            sx, sy = geometry.split_slopes(np.eye(m))
            r = np.asarray(reconstructor.reconstruct(sx, sy))[:, geometry.mask].T
        else:
            raise TypeError(
                "reconstructor: expected a matrix (n_phase, n_slopes) or a wfrecon reconstructor, "
                f"got {type(reconstructor).__name__}"
            )
    if r.shape != (n, m):
        raise ValueError(f"reconstructor: expected a matrix of shape ({n}, {m}) (n_phase, n_slopes), got {r.shape}")
    if not np.isfinite(r).all():
        raise ValueError("reconstructor: expected finite values")
    return r


def expected_error(reconstructor, geometry: Geometry, *, r0: float, L0: float = math.inf, noise=0.0, per_point=False):
    """Theoretical residual variance (rad²) of a linear reconstructor, piston removed:
    the mean over the valid points of E[residual_rms²] for von Kármán turbulence (``r0``,
    ``L0`` in metres; the geometry's pitch in metres) seen through ``ShackHartmann``'s
    lenslet-mean slopes (rad per metre) plus white noise (``noise``: standard deviation in
    rad per metre, a number or a pair of arrays shaped like sx, sy).

    With e = P (φ - R (s + n)), P = I - 11ᵀ/n the piston removal over the valid points:

        Cov(e) = P (C_φφ - R C_sφ - C_φs Rᵀ + R (C_ss + Cn) Rᵀ) P,   P C_φφ P = -P D P / 2,

    the covariances of ``wfrecon.atmosphere.statistics`` (exact quadrature; only the structure function
    D enters, so Kolmogorov needs nothing special). Returns trace(Cov e)/n, or with
    ``per_point=True`` the (N, N) map of its diagonal (NaN outside the mask). Dense: for
    small N (the covariances are n_slopes²). Strehl ≈ exp(-expected_error).

    Parameters
    ----------
    reconstructor : Reconstructor or array-like
        A linear reconstructor of ``geometry``, or its matrix (n_phase, n_slopes).
    geometry : Geometry
        The geometry, pitch in metres.
    r0 : float
        Fried parameter, metres.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).
    noise : float or tuple of array-like
        Slope-noise standard deviation, rad per metre.
    per_point : bool
        Return the map of the variance instead of its mean.

    Returns
    -------
    float or numpy.ndarray
        Residual variance, rad² (a float, or the (N, N) map with ``per_point``).

    Raises
    ------
    ValueError
        Parameters out of range, or a matrix of the wrong shape.
    """
    if not isinstance(geometry, Geometry):
        raise TypeError(f"geometry: expected a wfrecon.Geometry, got {type(geometry).__name__}")
    r0, L0 = statistics.check_turbulence(r0, L0)
    if not isinstance(per_point, (bool, np.bool_)):
        raise TypeError(f"per_point: expected True or False, got {type(per_point).__name__}")
    sigma = noise_vector(geometry, noise)
    # At unit pitch and r0 = 1 pitch (as MAP builds its matrix): with s = (h/r0)^(5/3) and
    # R1 = R/h, Cov(e) = s Cov1(e; R1, λ), λ = σ² h²/s; so no product of extreme scales
    # is formed before the last one.
    r = reconstructor_matrix(reconstructor, geometry) / geometry.pitch
    unit, L0_pitches = statistics.unit_geometry(geometry), L0 / geometry.pitch
    css = statistics.slope_covariance_unit(unit, L0_pitches, statistics.QUADRATURE_NODES)
    css[np.diag_indices_from(css)] += noise_ratio(geometry, r0, sigma)
    cross = r @ statistics.phase_slope_covariance_unit(unit, L0_pitches, statistics.QUADRATURE_NODES).T
    cov = -0.5 * statistics.point_structure_unit(unit, L0_pitches) - cross - cross.T + r @ css @ r.T
    cov -= cov.mean(axis=0, keepdims=True)
    cov -= cov.mean(axis=1, keepdims=True)
    scale = statistics.covariance_scale(geometry, r0, 0)
    if not per_point:
        return float(np.trace(cov) / geometry.n_phase) * scale
    out = np.full((geometry.n, geometry.n), np.nan)
    out[geometry.mask] = np.diag(cov) * scale
    return out
