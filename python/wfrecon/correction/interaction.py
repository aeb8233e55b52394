"""Calibration of a mirror with a sensor: interaction matrices, and command matrices made from them.

``interaction_matrix(sensor, dm)``: column k is d(stacked valid slopes) / d(command k),
measured push-pull, (s(+a e_k) - s(-a e_k)) / (2 a), through a noiseless copy of the sensor
model. Actuators are poked in groups: those whose indices agree modulo ``spacing`` along both
axes (spacing = the least integer > 2 (support + 1/2) pitches: no lenslet sees two of them),
so a group's slopes split exactly into its actuators' columns, each lenslet taken by the
group actuator nearest it. ``spacing²`` pokes measure the whole matrix at any N (64 for the
Gaussian at 0.35): exact for the geometric sensor (it is linear), and for the diffractive one
the same as one actuator at a time (each lenslet sees only one poked actuator). That holds for
a sensor whose measurements are ``local``; a pyramid's are not (its signals are Fourier-filtered),
and its actuators are poked one at a time, ``POKE_BATCH`` per call of the sensor model.

``command_matrix(im, geometry)``: a regularised pseudo-inverse of the interaction matrix, commands
from slopes: the truncated SVD, or Tikhonov, both from one SVD (run on a worker thread so that
Ctrl-C stops the wait), its memory estimated and refused over a limit before it starts.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp

from .._core import DEFAULT_MEMORY_LIMIT, Geometry, MemoryLimitError
from ..system import validation
from ..system.interrupt import interruptible
from ..system.validation import real_array
from .mirror import DeformableMirror

#: Command-matrix regularisation when none is given: the truncated SVD drops singular values
#: below 1e-2 of the largest; Tikhonov adds 1e-2 of the largest squared.
DEFAULT_CUTOFF = 1e-2
DEFAULT_ALPHA = 1e-2
COMMAND_METHODS = ("tsvd", "tikhonov")
#: Pokes measured per call of the sensor model (bounds the memory of the screens).
POKE_BATCH = 16


def slope_centres(geometry: Geometry) -> tuple[np.ndarray, np.ndarray]:
    """Centres (y, x) of the lenslets of the stacked valid slopes, in phase-point units
    (phase point [r, c] at (r, c)).

    Parameters
    ----------
    geometry : Geometry
        The sensor's geometry.

    Returns
    -------
    y, x : numpy.ndarray
        (n_slopes,) each.
    """
    mx, my = geometry.slope_masks()
    rx, cx = np.nonzero(mx)
    ry, cy = np.nonzero(my)
    shift = {"fried": (0.5, 0.5, 0.5, 0.5), "southwell": (0.0, 0.0, 0.0, 0.0), "hudgin": (0.0, 0.5, 0.5, 0.0)}
    a, b, c, d = shift[geometry.kind]
    return np.concatenate([rx + a, ry + c]), np.concatenate([cx + b, cy + d])


def interaction_matrix(sensor, dm: DeformableMirror, amplitude: float | None = None) -> sp.csr_array:
    """The interaction matrix of a mirror seen by a sensor, measured push-pull in grouped
    pokes through the noiseless sensor model (module notes).

    Parameters
    ----------
    sensor : Sensor
        The sensor (``sensor.noiseless()`` is measured: its noise is left out, its optics and
        centroider are used).
    dm : DeformableMirror
        A mirror of the sensor's geometry.
    amplitude : float, optional
        Push-pull amplitude, radians of command (default the sensor's ``calibration_amplitude``).

    Returns
    -------
    scipy.sparse.csr_array
        (n_slopes, n_actuators): stacked valid slopes (``Geometry.stack_slopes``, rad per
        pitch unit) per radian of command, actuators the valid phase points in C order.

    Raises
    ------
    ValueError
        A mirror of another geometry, or an amplitude that is not a positive finite number.
    """
    if not isinstance(dm, DeformableMirror):
        raise TypeError(f"dm: expected a wfrecon.DeformableMirror, got {type(dm).__name__}")
    dm.check_sensor(sensor)
    amp = sensor.calibration_amplitude if amplitude is None else amplitude
    if (
        isinstance(amp, bool)
        or not isinstance(amp, (int, float, np.integer, np.floating))
        or not (math.isfinite(amp) and amp > 0)
    ):
        raise ValueError(f"amplitude: expected a positive finite number (radians of command), got {amplitude!r}")
    g, quiet = dm.geometry, sensor.noiseless()
    if not getattr(sensor, "local", True):
        return _one_at_a_time(quiet, dm, float(amp))
    n, s = g.n, dm.spacing
    reach = dm.support + 0.5
    actuator = np.full((n, n), -1)
    actuator[dm.geometry.mask] = np.arange(dm.n_actuators)
    yc, xc = slope_centres(g)
    groups = [(a, b) for a in range(min(s, n)) for b in range(min(s, n))]
    rows, cols, values = [], [], []
    for start in range(0, len(groups), POKE_BATCH):
        batch = groups[start : start + POKE_BATCH]
        pokes = np.zeros((len(batch), n, n))
        for k, (a, b) in enumerate(batch):
            pokes[k, a::s, b::s] = amp
        surfaces = dm.surface(pokes, quiet)
        plus = g.stack_slopes(*quiet.slopes(surfaces))
        minus = g.stack_slopes(*quiet.slopes(-surfaces))
        response = (plus - minus) / (2 * amp)
        for k, (a, b) in enumerate(batch):
            i = a + s * np.round((yc - a) / s).astype(int)
            j = b + s * np.round((xc - b) / s).astype(int)
            inside = (i >= 0) & (i < n) & (j >= 0) & (j < n) & (np.abs(yc - i) < reach) & (np.abs(xc - j) < reach)
            col = np.where(inside, actuator[np.clip(i, 0, n - 1), np.clip(j, 0, n - 1)], -1)
            keep = (col >= 0) & (response[k] != 0)
            rows.append(np.flatnonzero(keep))
            cols.append(col[keep])
            values.append(response[k][keep])
    shape = (g.n_slopes, dm.n_actuators)
    im = sp.csr_array((np.concatenate(values), (np.concatenate(rows), np.concatenate(cols))), shape=shape)
    im.sum_duplicates()
    return im


def _one_at_a_time(quiet, dm: DeformableMirror, amp: float) -> sp.csr_array:
    """The interaction matrix of a sensor whose measurements are not local (a pyramid): each
    actuator poked alone, push-pull, ``POKE_BATCH`` pokes per call of the sensor model."""
    g = dm.geometry
    rows, cols = np.nonzero(g.mask)
    columns = []
    for start in range(0, rows.size, POKE_BATCH):
        count = min(POKE_BATCH, rows.size - start)
        pokes = np.zeros((count, g.n, g.n))
        pokes[np.arange(count), rows[start : start + count], cols[start : start + count]] = amp
        surfaces = dm.surface(pokes, quiet)
        plus = g.stack_slopes(*quiet.slopes(surfaces))
        minus = g.stack_slopes(*quiet.slopes(-surfaces))
        columns.append(((plus - minus) / (2 * amp)).T)
    return sp.csr_array(np.nan_to_num(np.concatenate(columns, axis=1)))


def command_matrix(
    im, geometry: Geometry, *, method: str = "tsvd", cutoff=None, alpha=None, memory_limit=None
) -> np.ndarray:
    """A regularised pseudo-inverse of an interaction matrix: commands from slopes.

    Parameters
    ----------
    im : scipy.sparse array or array-like
        (n_slopes, n_actuators), the geometry's stacked valid slopes per radian of command.
    geometry : Geometry
        The sensor's geometry (its valid phase points are the actuators).
    method : {"tsvd", "tikhonov"}
        Truncated SVD, M = V S⁺ Uᵀ keeping singular values >= cutoff x the largest; or
        Tikhonov, M = (imᵀ im + alpha s_max² I)⁻¹ imᵀ.
    cutoff : float, optional
        tsvd's relative cut-off, 0 <= cutoff < 1 (default ``DEFAULT_CUTOFF``).
    alpha : float, optional
        tikhonov's relative weight, > 0 (default ``DEFAULT_ALPHA``).
    memory_limit : int, optional
        Bytes the SVD may take (default ``DEFAULT_MEMORY_LIMIT``): the matrix, its factors, the
        workspace and the result, about 8 (2 m n + m k + k n + 4 k²) for an m x n matrix,
        k = min(m, n); refused before anything is allocated. The SVD runs on a worker thread:
        Ctrl-C stops the wait at once (the thread finishes in the background).

    Returns
    -------
    numpy.ndarray
        M (n_actuators, n_slopes), radians of command per (rad per pitch unit).

    Raises
    ------
    ValueError
        A matrix whose shape is not the geometry's (n_slopes, n_phase), an unknown method,
        or a parameter of the other method or out of range.
    MemoryLimitError
        An SVD over ``memory_limit``.
    """
    if method not in COMMAND_METHODS:
        raise ValueError(f"method: expected one of {', '.join(map(repr, COMMAND_METHODS))}, got {method!r}")
    if method == "tsvd" and alpha is not None:
        raise ValueError("alpha: a Tikhonov weight; the truncated SVD takes cutoff= (or method='tikhonov')")
    if method == "tikhonov" and cutoff is not None:
        raise ValueError("cutoff: a truncated-SVD cut-off; Tikhonov takes alpha= (or method='tsvd')")
    limit = DEFAULT_MEMORY_LIMIT if memory_limit is None else validation.memory_limit(memory_limit)
    expected = (geometry.n_slopes, geometry.n_phase)
    m, n = expected
    k = min(m, n)
    need = 8 * (2 * m * n + m * k + k * n + 4 * k * k)
    if need > limit:
        raise MemoryLimitError(
            f"the SVD of a {m} x {n} interaction matrix would need about {need} bytes, above the memory limit of "
            f"{limit} bytes: raise memory_limit=, or reconstruct then fit the mirror (a phase reconstructor in the "
            "Loop needs no command matrix)"
        )
    if sp.issparse(im):
        if im.dtype.kind not in "fiu":
            raise TypeError(f"im: expected real numbers (slopes per radian of command), got dtype {im.dtype}")
        if im.shape != expected:
            raise ValueError(
                f"im: expected shape {expected} (the geometry's valid slopes x its valid phase points, the mirror's "
                f"actuators), got {im.shape}: a matrix measured with another sensor or mirror?"
            )
    a = im.toarray() if sp.issparse(im) else real_array(im, "im", "slopes per radian of command")
    if a.shape != expected:
        raise ValueError(
            f"im: expected shape {expected} (the geometry's valid slopes x its valid phase points, the mirror's "
            f"actuators), got {a.shape}: a matrix measured with another sensor or mirror?"
        )
    if not np.isfinite(a).all():
        raise ValueError("im: expected finite values, got NaN or infinite entries")
    u, sv, vt = interruptible(np.linalg.svd, a, full_matrices=False)
    if sv.size == 0 or sv[0] == 0:
        raise ValueError("im: the interaction matrix is zero (no slope sees any actuator)")
    if method == "tsvd":
        c = DEFAULT_CUTOFF if cutoff is None else _fraction(cutoff, "cutoff", "a number in [0, 1)")
        keep = sv >= c * sv[0]
        return (vt[keep].T / sv[keep]) @ u[:, keep].T
    w = DEFAULT_ALPHA if alpha is None else _fraction(alpha, "alpha", "a number > 0", positive=True)
    # (AᵀA + w s0² I)⁻¹ Aᵀ = V diag(s / (s² + w s0²)) Uᵀ: the same SVD, no normal equations.
    return (vt.T * (sv / (sv**2 + w * sv[0] ** 2))) @ u.T


def _fraction(value, name: str, expected: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name}: expected {expected}, got {type(value).__name__}")
    v = float(value)
    ok = v > 0 and math.isfinite(v) if positive else 0 <= v < 1
    if not ok:
        raise ValueError(f"{name}: expected {expected}, got {value!r}")
    return v
