"""Zernike polynomials on the phase grid: Noll (1976) ordering and normalisation.

Conventions: x = column, y = row (axis 0); ``theta = atan2(y, x)``, from +x towards +y;
the unit radius is the pupil radius, ``N/2`` pitches by default (the default
``circular_mask``), centred at ((N - 1)/2, (N - 1)/2). Noll index j (1-based): j = 1
piston, 2 tilt along x (``2 rho cos theta``), 3 tilt along y, 4 defocus, 5-6 astigmatism,
7-8 coma, 9-10 trefoil, 11 spherical ...; even j with m != 0 carry cos(m theta), odd j
sin(m theta). Normalised to unit rms over the unit disk:
``Z_j = sqrt(n + 1) R_n^m(rho)`` (m = 0) or ``sqrt(2 (n + 1)) R_n^m(rho) cos|sin (m theta)``.

Written here rather than taken from aotools or hcipy: aotools' ``zernikeArray`` fixes its
own grid (unit radius at the outer pixel centres, (N - 1)/2 pitches, not the pupil's N/2),
and hcipy needs its Field and Grid types and a large dependency for a formula of a few
lines; both are checked against here in the tests' derivation (orthonormality on a fine
grid, Noll's table of the first modes).
"""

from __future__ import annotations

from math import factorial

import numpy as np


def noll_indices(j: int) -> tuple[int, int]:
    """(n, m) of Noll index j >= 1; m < 0 marks a sin(|m| theta) mode."""
    if isinstance(j, bool) or not isinstance(j, (int, np.integer)) or j < 1:
        raise ValueError(f"j: expected a Noll index >= 1, got {j!r}")
    n = int((np.sqrt(8 * j - 7) - 1) // 2)
    k = j - n * (n + 1) // 2  # position in row n, 1-based
    m = 2 * (k // 2) if n % 2 == 0 else 2 * ((k - 1) // 2) + 1
    return n, (-m if (m and j % 2) else m)


def _radial(n: int, m: int, rho: np.ndarray) -> np.ndarray:
    m = abs(m)
    out = np.zeros_like(rho)
    for k in range((n - m) // 2 + 1):
        c = (-1) ** k * factorial(n - k) / (factorial(k) * factorial((n + m) // 2 - k) * factorial((n - m) // 2 - k))
        out += c * rho ** (n - 2 * k)
    return out


def _check_mask(mask) -> np.ndarray:
    m = np.asarray(mask)
    if m.dtype != bool or m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(f"mask: expected a square boolean (N, N) array, got {m.dtype} {m.shape}")
    if not m.any():
        raise ValueError("mask: expected at least one valid point, got none")
    return m


def _check_modes(n_modes) -> int:
    if isinstance(n_modes, bool) or not isinstance(n_modes, (int, np.integer)) or n_modes < 1:
        raise ValueError(f"n_modes: expected an integer >= 1 (Noll modes 1 .. n_modes), got {n_modes!r}")
    return int(n_modes)


def basis(mask, n_modes: int, *, radius: float | None = None) -> np.ndarray:
    """Zernike modes 1 .. n_modes sampled on the phase points, (n_modes, N, N), NaN outside
    ``mask``. ``radius`` is the unit radius in pitches (default N/2)."""
    m = _check_mask(mask)
    count = _check_modes(n_modes)
    n = m.shape[0]
    r_unit = n / 2 if radius is None else float(radius)
    if not (np.isfinite(r_unit) and r_unit > 0):
        raise ValueError(f"radius: expected a finite radius > 0 in pitches, got {radius!r}")
    c = (np.arange(n) - (n - 1) / 2) / r_unit
    x, y = np.meshgrid(c, c)  # x along columns, y along rows
    rho, theta = np.hypot(x, y), np.arctan2(y, x)
    modes = np.empty((count, n, n))
    for j in range(1, count + 1):
        order, azimuth = noll_indices(j)
        z = _radial(order, azimuth, rho)
        if azimuth == 0:
            z *= np.sqrt(order + 1)
        else:
            z *= np.sqrt(2 * (order + 1)) * (np.cos(azimuth * theta) if azimuth > 0 else np.sin(-azimuth * theta))
        modes[j - 1] = np.where(m, z, np.nan)
    return modes


def fit(phase, mask, n_modes: int, *, radius: float | None = None) -> np.ndarray:
    """Least-squares Zernike coefficients (Noll 1 .. n_modes, in the phase's units, rad) of
    a phase (N, N) or a stack (F, N, N) over the points of ``mask``: (n_modes,) or
    (F, n_modes). A phase made of sampled Zernikes gives its coefficients back exactly."""
    m = _check_mask(mask)
    count = _check_modes(n_modes)
    p = np.asarray(phase, dtype=float)
    if p.shape[-2:] != m.shape or p.ndim not in (2, 3):
        raise ValueError(f"phase: expected shape {m.shape} or (F, {m.shape[0]}, {m.shape[1]}), got {p.shape}")
    if count > m.sum():
        raise ValueError(f"n_modes: expected at most the {int(m.sum())} valid points of the mask, got {count}")
    values = p[..., m]  # (..., points)
    if not np.isfinite(values).all():
        raise ValueError("phase: expected finite values inside the mask, got NaN or infinity")
    z = basis(m, count, radius=radius)[:, m]  # (modes, points)
    coef, *_ = np.linalg.lstsq(z.T, values.reshape(-1, values.shape[-1]).T, rcond=None)
    return coef.T.reshape(*p.shape[:-2], count)
