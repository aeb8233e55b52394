"""Scores of a reconstruction against the truth at the phase points.

NaN marks points outside a mask: they, and points outside ``mask``, are left out.
Infinite values are an error (a NaN-free reconstruction that overflowed is not a score).
Inputs: a single set of points (1-D) or phase map (2-D) gives a float; stacks (F, N, N)
(any leading axes) give an array of scores, one per frame. Phases are real, in radians.
"""

from __future__ import annotations

import numpy as np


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
    t = t - t.mean()
    e = e - e.mean()
    denom = np.sqrt(np.dot(t, t) * np.dot(e, e))
    return float(np.dot(t, e) / denom) if denom > 0 else float("nan")


def _rms(t, e):
    d = t - e
    return float(np.sqrt(np.mean((d - d.mean()) ** 2)))


def correlation(truth, estimate, mask=None):
    """Pearson correlation coefficient between truth and estimate (the paper's score):
    dimensionless, blind to scale and offset. NaN when either has no variation."""
    return _per_frame(_pearson, truth, estimate, mask)


def residual_rms(truth, estimate, mask=None):
    """RMS of truth - estimate with its piston removed, in the units of the phase (rad)."""
    return _per_frame(_rms, truth, estimate, mask)


def strehl(truth, estimate, mask=None):
    """Maréchal estimate exp(-σ²) of the Strehl ratio, σ the residual RMS in radians."""
    return np.exp(-(np.asarray(residual_rms(truth, estimate, mask)) ** 2))
