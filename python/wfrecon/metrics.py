"""Scores of a reconstruction against the truth at the phase points.

NaN (outside a mask) and points outside ``mask`` are left out. Each function takes a single
(N, N) pair or stacks (F, N, N) and returns a float or an array of F floats.
"""

from __future__ import annotations

import numpy as np


def _valid(truth, estimate, mask):
    t = np.asarray(truth, dtype=float)
    e = np.asarray(estimate, dtype=float)
    if t.shape != e.shape:
        raise ValueError(f"estimate: expected the shape of truth {t.shape}, got {e.shape}")
    valid = np.isfinite(t) & np.isfinite(e)
    if mask is not None:
        m = np.asarray(mask, dtype=bool)
        if m.shape != t.shape[-2:]:
            raise ValueError(f"mask: expected shape {t.shape[-2:]}, got {m.shape}")
        valid &= m
    return t, e, valid


def _per_frame(fn, truth, estimate, mask):
    t, e, valid = _valid(truth, estimate, mask)
    if t.ndim == 2:
        return fn(t[valid], e[valid])
    return np.array([fn(tf[v], ef[v]) for tf, ef, v in zip(t, e, valid)])


def _pearson(t, e):
    t = t - t.mean()
    e = e - e.mean()
    denom = np.sqrt(np.dot(t, t) * np.dot(e, e))
    return float(np.dot(t, e) / denom) if denom > 0 else float("nan")


def _rms(t, e):
    d = t - e
    return float(np.sqrt(np.mean((d - d.mean()) ** 2)))


def correlation(truth, estimate, mask=None):
    """Pearson correlation coefficient between truth and estimate (the paper's score)."""
    return _per_frame(_pearson, truth, estimate, mask)


def residual_rms(truth, estimate, mask=None):
    """RMS of truth - estimate with its piston removed (same units as the phase)."""
    return _per_frame(_rms, truth, estimate, mask)


def strehl(truth, estimate, mask=None):
    """Maréchal estimate exp(-σ²) of the Strehl ratio, σ the residual RMS in radians."""
    return np.exp(-np.asarray(residual_rms(truth, estimate, mask)) ** 2)
