"""Zernike polynomials on the phase grid: Noll (1976) ordering and normalisation.

Conventions: x = column, y = row (axis 0); ``theta = atan2(y, x)``, from +x towards +y;
the unit radius is the pupil radius, ``N/2`` pitches by default (the default
``circular_mask``), centred at ((N - 1)/2, (N - 1)/2). Noll index j (1-based): j = 1
piston, 2 tilt along x (``2 rho cos theta``), 3 tilt along y, 4 defocus, 5-6 astigmatism,
7-8 coma, 9-10 trefoil, 11 spherical ...; even j with m != 0 carry cos(m theta), odd j
sin(m theta). Normalised to unit rms over the unit disk:
``Z_j = sqrt(n + 1) R_n^m(rho)`` (m = 0) or ``sqrt(2 (n + 1)) R_n^m(rho) cos|sin (m theta)``.

Written here rather than taken from aotools or hcipy: aotools' ``zernikeArray`` makes its
own square grid (its unit radius is also N/2 pixels) rather than taking the pupil's mask
and points, and hcipy needs its Field and Grid types for a formula of a few lines; the
tests check these against their derivation (orthonormality on a fine grid, Noll's table of
the first modes, the radial recurrence against exact rational arithmetic).
"""

from __future__ import annotations

import numpy as np

from .system import validation
from .system.validation import real_array


def noll_indices(j: int) -> tuple[int, int]:
    """(n, m) of Noll index j >= 1; m < 0 marks a ``sin(|m| theta)`` mode.

    Parameters
    ----------
    j : int
        Noll index, >= 1.

    Returns
    -------
    tuple of int
        The radial order n and the azimuthal frequency m.
    """
    j = validation.integer(j, "j", 1, what="a Noll index")
    n = int((np.sqrt(8 * j - 7) - 1) // 2)
    k = j - n * (n + 1) // 2  # position in row n, 1-based
    m = 2 * (k // 2) if n % 2 == 0 else 2 * ((k - 1) // 2) + 1
    return n, (-m if (m and j % 2) else m)


def _radial(n: int, m: int, rho: np.ndarray, cache: dict) -> np.ndarray:
    """R_n^|m|(rho) by Kintner's three-term recurrence in n at fixed m (the Jacobi
    polynomials' recurrence, stable on the unit disk), from R_m^m = rho^m and
    R_{m+2}^m = (m+2) rho^(m+2) - (m+1) rho^m:

        K1 R_n = (K2 rho² + K3) R_{n-2} + K4 R_{n-4},
        K1 = (n+m)(n-m)(n-2)/2, K2 = 2n(n-1)(n-2), K3 = -m²(n-1) - n(n-1)(n-2),
        K4 = -n(n+m-2)(n-m-2)/2.

    The explicit sum of factorials cancels catastrophically at high order (|Z| reached 329
    at Noll j = 1500 on a 32-point disk, bound sqrt(2(n+1)) = 10.5; 5.5e13 at j = 5000).
    ``cache`` keeps (n, m) -> R for the modes of one basis."""
    m = abs(m)
    key = (n, m)
    if key in cache:
        return cache[key]
    if n == m:
        out = rho**m
    elif n == m + 2:
        out = (m + 2) * rho ** (m + 2) - (m + 1) * rho**m
    else:
        k1 = (n + m) * (n - m) * (n - 2) / 2
        k2 = 2 * n * (n - 1) * (n - 2)
        k3 = -(m**2) * (n - 1) - n * (n - 1) * (n - 2)
        k4 = -n * (n + m - 2) * (n - m - 2) / 2
        out = ((k2 * rho**2 + k3) * _radial(n - 2, m, rho, cache) + k4 * _radial(n - 4, m, rho, cache)) / k1
    cache[key] = out
    return out


#: The largest distance from the centre, in unit radii, at which modes are evaluated: the
#: polynomials are defined on the unit disk and grow as rho^n outside it (a square pupil's
#: corners sit at 1.41 with the default radius).
MAX_RHO = 2.0
#: ``fit`` refuses a mask on which the modes' smallest singular value is below this fraction
#: of the largest (they are not independent there: the fit would be one of many).
RANK_TOLERANCE = 1e-8


def _check_mask(mask) -> np.ndarray:
    m = np.asarray(mask)
    if m.dtype != bool or m.ndim != 2 or m.shape[0] != m.shape[1]:
        raise ValueError(f"mask: expected a square boolean (N, N) array, got {m.dtype} {m.shape}")
    if not m.any():
        raise ValueError("mask: expected at least one valid point, got none")
    return m


def _check_modes(n_modes) -> int:
    return validation.integer(n_modes, "n_modes", 1, what="Noll modes 1 .. n_modes")


# The public functions below document their shared parameters (mask, n_modes, radius) each in its own
# numpydoc block, which the docs build validates per function: declared boilerplate.
def basis(mask, n_modes: int, *, radius: float | None = None) -> np.ndarray:
    """Zernike modes 1 .. n_modes sampled on the phase points, (n_modes, N, N), NaN outside
    ``mask``. ``radius`` is the unit radius in pitches (default N/2).

    Parameters
    ----------
    mask : array-like
        Boolean (N, N) mask of the phase points.
    n_modes : int
        Number of modes, Noll 1 .. n_modes.
    radius : float, optional
        Unit radius, pitches (default N / 2).

    Returns
    -------
    numpy.ndarray
        (n_modes, N, N), unit rms over the unit disk.
    """
    m = _check_mask(mask)
    count = _check_modes(n_modes)
    n = m.shape[0]
    r_unit = n / 2 if radius is None else float(radius)
    if not (np.isfinite(r_unit) and r_unit > 0):
        raise ValueError(f"radius: expected a finite radius > 0 in pitches, got {radius!r}")
    c = np.arange(n) - (n - 1) / 2
    x, y = np.meshgrid(c, c)  # x along columns, y along rows, in pitches
    distance, theta = np.hypot(x, y), np.arctan2(y, x)
    reach = float(distance[m].max())
    if reach > MAX_RHO * r_unit:
        raise ValueError(
            f"radius: expected a unit radius that puts the mask's points within {MAX_RHO:g} unit radii of the centre "
            f"(Zernike polynomials live on the unit disk), got {radius!r} pitches for points {reach:.4g} pitches out"
        )
    rho = distance / r_unit
    rho[~m] = 0.0  # outside the mask: not evaluated (NaN below)
    modes = np.empty((count, n, n))
    cache: dict = {}
    for j in range(1, count + 1):
        order, azimuth = noll_indices(j)
        z = _radial(order, azimuth, rho, cache).copy()
        if azimuth == 0:
            z *= np.sqrt(order + 1)
        else:
            z *= np.sqrt(2 * (order + 1)) * (np.cos(azimuth * theta) if azimuth > 0 else np.sin(-azimuth * theta))
        modes[j - 1] = np.where(m, z, np.nan)
    return modes


def fit(phase, mask, n_modes: int, *, radius: float | None = None) -> np.ndarray:
    """Least-squares Zernike coefficients (Noll 1 .. n_modes, in the phase's units, rad) of
    a phase (N, N) or a stack (F, N, N) over the points of ``mask``: (n_modes,) or
    (F, n_modes). A phase made of sampled Zernikes gives its coefficients back exactly.

    Parameters
    ----------
    phase : array-like
        (N, N) or (F, N, N), radians.
    mask : array-like
        Boolean (N, N): the points fitted.
    n_modes : int
        Number of modes, Noll 1 .. n_modes.
    radius : float, optional
        Unit radius, pitches (default N / 2).

    Returns
    -------
    numpy.ndarray
        Coefficients (n_modes,) or (F, n_modes), the phase's units (rad).

    Raises
    ------
    ValueError
        Fewer valid points than modes, or a phase not finite on the mask.
    """
    m = _check_mask(mask)
    count = _check_modes(n_modes)
    p = real_array(phase, "phase", "radians")
    if p.shape[-2:] != m.shape or p.ndim not in (2, 3):
        raise ValueError(f"phase: expected shape {m.shape} or (F, {m.shape[0]}, {m.shape[1]}), got {p.shape}")
    if count > m.sum():
        raise ValueError(f"n_modes: expected at most the {int(m.sum())} valid points of the mask, got {count}")
    values = p[..., m]  # (..., points)
    if not np.isfinite(values).all():
        raise ValueError("phase: expected finite values inside the mask, got NaN or infinity")
    z = basis(m, count, radius=radius)[:, m]  # (modes, points)
    coef, _, rank, singular = np.linalg.lstsq(z.T, values.reshape(-1, values.shape[-1]).T, rcond=None)
    # The modes must be independent on the mask's points (three points in a row cannot tell
    # tilt along y from piston, say): else the coefficients are one of infinitely many.
    conditioned = singular.size == count and singular[-1] > RANK_TOLERANCE * singular[0]
    if rank < count or not conditioned:
        raise ValueError(
            f"mask: its {int(m.sum())} points cannot tell Noll modes 1 .. {count} apart (the modes sampled there "
            f"have rank {int(rank)}{'' if rank < count else ', or are nearly dependent'}): fewer modes or more points"
        )
    return coef.T.reshape(*p.shape[:-2], count)
