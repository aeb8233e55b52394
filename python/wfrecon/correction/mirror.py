"""The correcting element of an adaptive-optics loop: a deformable mirror (its influence, its
surface on a sensor's lattice, its fits), conjugated to an altitude (0, the pupil, for the loop).

Model
-----
Actuators sit at the geometry's phase points (Fried: the lenslet corners, the classic Fried
configuration; Southwell: the lenslet centres; Hudgin: its phase points), valid where the
geometry's mask is. Commands are an (N, N) array in radians of phase at the sensing
wavelength, NaN outside the mask, like every phase in wfrecon (a command of 1 raises the
mirror's phase by 1 rad at its actuator when its neighbours are at 0). The mirror's phase is

    surface(x, y) = sum_ij c_ij f((x - x_j) / h) f((y - y_i) / h),

h the pitch, (x_j, y_i) actuator (i, j), f a one-dimensional profile: every influence function
is separable, f(u) f(v), so the surface on a lattice is two small products, ``Fy @ C @ Fx.T``
with ``Fx`` (lattice samples x actuator columns) made once. Profiles:

* ``"gaussian"``: f(u) = coupling^(u²) = exp(ln(coupling) u²), so the surface at the
  neighbouring actuator per unit command is ``coupling`` (OOPAO's ``mechCoupling``; its
  influence exp(ln(c) (x² + y²) / h²) is this function). Cut to zero where f <
  ``INFLUENCE_FLOOR``: |u| > sqrt(ln(floor) / ln(coupling)) (3.3 pitches at 0.35), which
  gives the support the grouped pokes below rely on.
* ``"linear"``: f(u) = max(0, 1 - |u|), the surface is the bilinear interpolant of the
  commands (coupling 0 at the neighbours by construction).

On the sensor's lattice (its telescope's, ``wfrecon.system.Telescope``: S = N q + 1 samples,
sample k at k h / q from the aperture's corner) phase point [r, c] sits at sample
(r q + q/2, c q + q/2).

Fits
----
``fit_surface(screen, sensor, pupil)``: the least-squares fit over a pupil on the lattice with
the piston free (a residual is scored piston-removed, and a mirror that spends its stroke on the
screen's piston fits the rest worse: 28 % more fitting error for Hudgin and Southwell actuators,
which cannot make a piston at the pupil's edge), min over c and p of |P (screen - H c - p 1)|² +
ε |c|². Eliminating p = (1ᵀ P screen - uᵀ c) / n (u = Hᵀ P 1, n = 1ᵀ P 1, the pupil's samples):

    (B - u uᵀ / n) c = Hᵀ P screen - u (1ᵀ P screen) / n,   B = Hᵀ P H + ε I,

solved by Sherman-Morrison on B's factor: c = y + w (uᵀ y / n) / (1 - uᵀ w / n), y = B⁻¹ rhs,
w = B⁻¹ u made once (the denominator is the Schur complement of the augmented system, > 0).
Hᵀ P H is sparse; ε = ``FIT_RIDGE`` x its mean diagonal; B is factorized once as a band by
LAPACK's Cholesky; Hᵀ P screen goes through the separable products. ``piston=True`` fits the
piston too (B c = Hᵀ P screen). The mirror's fitting error, without sensor or reconstructor.

``fit(phase)``: commands for a phase given at the phase points (a reconstructor's output).
Without a sensor, the commands whose surface equals the phase at the valid points: with as many
actuators as points this is interpolation, F c = phi, F = kron(Fy_p, Fx_p) the profile at the
points (sparse, restricted to the valid ones, ``splu`` once; "linear": F = I). With a sensor
(what ``Loop`` uses), the least-squares fit on its lattice of the phase's bilinear interpolant,
``fit_surface(linear surface of phi)``. Why the loop needs the second: a Gaussian surface that
matches the phase at the points overshoots between them at high spatial frequencies (F is 0.33
at waffle for coupling 0.35 and its inverse amplifies), which the lenslets see. Measured on the
20 x 20 Fried loop of the tests (circular pupil, least squares): the loop's optical gain
(eigenvalues of fit ∘ R ∘ interaction matrix) reaches 2.17 with the point fit, unstable at
gain 0.5 with delay 2, and 1.39 with the lattice fit (stable; its residual within 1 % of the
interaction-matrix TSVD's).
"""

from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .._core import DEFAULT_MEMORY_LIMIT, Geometry, MemoryLimitError, mirror_project, mirror_residual
from ..sensing.protocol import check_sensor
from ..system import validation
from ..system.interrupt import interruptible
from ..system.telescope import lattice_pupil
from ..system.validation import real_array

INFLUENCES = ("gaussian", "linear")
#: The Gaussian influence profile is cut to zero below this value (its support is then
#: finite: 3.3 pitches at coupling 0.35, 2.5 at 0.15).
INFLUENCE_FLOOR = 1e-5
#: Relative ridge of the lattice fits (``fit_surface``): keeps actuators outside or at the
#: edge of the pupil finite without changing the fit inside it (1e-9 of the mean diagonal).
FIT_RIDGE = 1e-9
#: The lattice fit's banded factor may take at most this many bytes (a coupling near 1 makes
#: every actuator see every other: the band is then the whole matrix).
FIT_MEMORY_LIMIT = DEFAULT_MEMORY_LIMIT


class DeformableMirror:
    """A continuous-facesheet deformable mirror with actuators at a geometry's phase points.

    Commands are (N, N) arrays (or stacks (F, N, N)) in radians of phase at the sensing
    wavelength, NaN (or any value: ignored) outside the geometry's mask. See the module notes
    for the influence model.

    Parameters
    ----------
    geometry : Geometry
        Where the actuators are: its phase points, valid where its mask is; pitch in metres.
    influence : {"gaussian", "linear"}
        The influence profile.
    coupling : float, optional
        Gaussian: the surface at the neighbouring actuator per unit command, 0 < coupling < 1
        (default 0.35, OOPAO's). Not taken by "linear".
    altitude : float
        Conjugation altitude, metres above the telescope (0: the pupil; the loop takes 0, a
        mirror at altitude is the tomography's; negative: conjugated below the telescope, as an
        adaptive secondary is, TMT's AM2 at -280 m).

    Raises
    ------
    ValueError
        An unknown influence, a coupling out of range or given with "linear", or an altitude that is
        not a finite number.
    TypeError
        A geometry that is not a ``wfrecon.Geometry``.

    Attributes
    ----------
    geometry : Geometry
        The actuators' geometry.
    support : float
        Pitches beyond which an actuator's influence is zero.
    altitude : float
        Conjugation altitude, metres.
    n_actuators : int
        Valid actuators (the geometry's valid phase points).
    """

    def __init__(
        self, geometry: Geometry, influence: str = "gaussian", coupling: float | None = None, *, altitude: float = 0.0
    ):
        if not isinstance(geometry, Geometry):
            raise TypeError(f"geometry: expected a wfrecon.Geometry, got {type(geometry).__name__}")
        if influence not in INFLUENCES:
            raise ValueError(f"influence: expected one of {', '.join(map(repr, INFLUENCES))}, got {influence!r}")
        if influence == "linear":
            if coupling is not None:
                raise ValueError("coupling: the linear influence has none (0 at the neighbours); drop it")
            support = 1.0
        else:
            coupling = 0.35 if coupling is None else coupling
            if isinstance(coupling, bool) or not isinstance(coupling, (int, float, np.integer, np.floating)):
                raise TypeError(f"coupling: expected a number in (0, 1), got {type(coupling).__name__}")
            if not 0.0 < float(coupling) < 1.0:
                raise ValueError(f"coupling: expected a number in (0, 1) (surface at the neighbour), got {coupling!r}")
            coupling = float(coupling)
            support = math.sqrt(math.log(INFLUENCE_FLOOR) / math.log(coupling))
        self.altitude = validation.number(
            altitude, "altitude", "a conjugation altitude in metres above the telescope (0: the pupil)"
        )
        self.geometry = geometry
        self.influence = influence
        self.coupling = coupling
        self.support = support
        self._valid = geometry.mask
        self.n_actuators = int(self._valid.sum())
        self._lattices: dict[tuple[str, int], np.ndarray] = {}
        self._default_pupils: dict[int, np.ndarray] = {}
        self._point_fit: spla.SuperLU | None = None
        self._surface_fits: dict[tuple[int, bytes], tuple[_BandedCholesky, np.ndarray, np.ndarray, float]] = {}

    def __repr__(self) -> str:
        coupling = "" if self.influence == "linear" else f", coupling={self.coupling}"
        altitude = f", altitude={self.altitude:g}" if self.altitude else ""
        return f"DeformableMirror({self.geometry!r}, influence={self.influence!r}{coupling}{altitude})"

    def profile(self, u) -> np.ndarray:
        """The one-dimensional influence profile f(u), u in pitches (f(0) = 1).

        Parameters
        ----------
        u : array-like
            Distances from the actuator, pitches.

        Returns
        -------
        numpy.ndarray
            f(u), dimensionless, zero beyond ``support``.
        """
        u = np.asarray(u, dtype=float)
        if self.influence == "linear":
            return np.maximum(0.0, 1.0 - np.abs(u))
        f = np.exp(math.log(self.coupling) * u * u)  # type: ignore[arg-type]
        return np.where(f >= INFLUENCE_FLOOR, f, 0.0)

    def _on_lattice(self, kind: str, oversample: int) -> np.ndarray:
        """(S, N), S = N q + 1: a profile of actuator column j at lattice sample k, made once:
        the mirror's own ("influence") or the bilinear tent ("tent", for phase interpolants)."""
        key = (kind, oversample)
        if key not in self._lattices:
            n, q = self.geometry.n, oversample
            u = np.arange(n * q + 1)[:, None] / q - (np.arange(n)[None, :] + 0.5)
            f = self.profile(u) if kind == "influence" else np.maximum(0.0, 1.0 - np.abs(u))
            f.setflags(write=False)
            self._lattices[key] = f
        return self._lattices[key]

    def _lattice_profile(self, oversample: int) -> np.ndarray:
        """F (S, N): the mirror's profile on the lattice."""
        return self._on_lattice("influence", oversample)

    def _interpolant(self, oversample: int) -> np.ndarray:
        """L (S, N): the bilinear (tent) profile on the lattice, for phase interpolants."""
        return self._on_lattice("tent", oversample)

    def lattice_surface(self, commands: np.ndarray, oversample: int, out: np.ndarray | None = None) -> np.ndarray:
        """The surface on the lattice of ``oversample`` samples per pitch of commands already
        checked (float64 (N, N), zeros outside the mask): the loop's fast path, no validation.

        Parameters
        ----------
        commands : numpy.ndarray
            (N, N) float64, radians, zero outside the mask.
        oversample : int
            Lattice samples per pitch.
        out : numpy.ndarray, optional
            (S, S) float64 to fill.

        Returns
        -------
        numpy.ndarray
            (S, S), radians.
        """
        f = self._lattice_profile(oversample)
        return np.matmul(f @ commands, f.T, out=out)

    def _interpolate(self, phase: np.ndarray, oversample: int) -> np.ndarray:
        """The bilinear interpolant of (N, N) phases (zeros outside the mask) on the lattice:
        L phi Lᵀ, one frame through the banded kernel (the surface of the tent profile, as
        0 - (-L phi Lᵀ)), stacks through numpy."""
        lin = self._interpolant(oversample)
        if phase.ndim != 2:
            return lin @ phase @ lin.T
        size = lin.shape[0]
        out, zeros = np.empty((size, size)), np.zeros((size, size))
        mirror_residual(lin, np.ascontiguousarray(phase), zeros, zeros, out)
        return np.negative(out, out=out)

    def residual_into(self, commands: np.ndarray, oversample: int, screen: np.ndarray, pupil: np.ndarray, out):
        """out = screen - surface(commands) for checked (N, N) commands (float64, zeros outside
        the mask), and the piston-removed rms of out and of screen over the float pupil weights:
        the loop's step in one pass over the banded profile (``mirror_residual``), no
        validation.

        Parameters
        ----------
        commands : numpy.ndarray
            (N, N) float64, radians, zero outside the mask.
        oversample : int
            Lattice samples per pitch.
        screen : numpy.ndarray
            (S, S) float64, radians.
        pupil : numpy.ndarray
            (S, S) float64 weights (1 in the pupil, 0 outside).
        out : numpy.ndarray
            (S, S) float64, the residual.

        Returns
        -------
        tuple of float
            The rms of the residual and of the screen, radians (NaN where not finite).
        """
        return mirror_residual(self._lattice_profile(oversample), commands, screen, pupil, out)

    def _commands(self, commands) -> np.ndarray:
        c = real_array(commands, "commands", "radians of phase at the actuators")
        n = self.geometry.n
        if c.shape[-2:] != (n, n):
            raise ValueError(
                f"commands: expected shape ({n}, {n}) (the geometry's phase points) or a stack, got {c.shape}"
            )
        bad = int(np.count_nonzero(~np.isfinite(c[..., self._valid])))
        if bad:
            raise ValueError(
                f"commands: expected finite values at the {self.n_actuators} valid actuators, got {bad} NaN or "
                "infinite (outside the mask any value is ignored)"
            )
        return np.where(self._valid, c, 0.0)

    def surface(self, commands, sensor) -> np.ndarray:
        """The mirror's phase on ``sensor``'s screen lattice (the samples ``slopes`` reads).

        Parameters
        ----------
        commands : array-like
            (N, N) or (F, N, N), radians; values outside the mask are ignored.
        sensor : Sensor
            A sensor of this geometry: its ``oversample`` fixes the lattice.

        Returns
        -------
        numpy.ndarray
            (S, S) or (F, S, S) float64, radians, S = ``sensor.lattice_size``.

        Raises
        ------
        ValueError
            Commands of the wrong shape, or a sensor of another geometry.
        """
        self.check_sensor(sensor)
        return self.lattice_surface(self._commands(commands), sensor.oversample)

    def check_sensor(self, sensor) -> None:
        """That ``sensor`` is a sensor of this mirror's geometry (its phase points are the
        actuators).

        Parameters
        ----------
        sensor : Sensor
            The sensor.

        Raises
        ------
        TypeError
            An object that is not a sensor.
        ValueError
            A sensor of another geometry.
        """
        check_sensor(sensor)
        if not validation.same_geometry(sensor.geometry, self.geometry):
            raise ValueError(
                f"sensor: its geometry {sensor.geometry!r} is not the mirror's {self.geometry!r} "
                "(the actuators sit at the sensor geometry's phase points: make both from one Geometry)"
            )

    def at_points(self, commands) -> np.ndarray:
        """The mirror's phase at the geometry's phase points, (N, N) (NaN outside the mask).

        Parameters
        ----------
        commands : array-like
            (N, N) or (F, N, N), radians.

        Returns
        -------
        numpy.ndarray
            The surface at the phase points, radians, the commands' shape.
        """
        n = self.geometry.n
        f = self.profile(np.arange(n)[:, None] - np.arange(n)[None, :])
        out = f @ self._commands(commands) @ f.T
        return np.where(self._valid, out, np.nan)

    def fit(self, phase, sensor=None, pupil=None) -> np.ndarray:
        """Commands for a phase at the phase points: the surface equal to it at the valid
        points, or with ``sensor`` the least-squares fit of its bilinear interpolant on the
        sensor's lattice (module notes).

        Parameters
        ----------
        phase : array-like
            (N, N) or (F, N, N), radians (a reconstructor's output; NaN outside the mask).
        sensor : Sensor, optional
            Fit on this sensor's lattice.
        pupil : array-like, optional
            Boolean (S, S): the lattice samples fitted (default ``loop.lattice_pupil``).

        Returns
        -------
        numpy.ndarray
            Commands of the same shape, radians, NaN outside the mask.

        Raises
        ------
        ValueError
            A phase of the wrong shape or not finite on the mask.
        """
        p = real_array(phase, "phase", "radians at the phase points")
        n = self.geometry.n
        if p.shape[-2:] != (n, n):
            raise ValueError(
                f"phase: expected shape ({n}, {n}) (the geometry's phase points) or a stack, got {p.shape}"
            )
        values = p[..., self._valid]
        if not np.isfinite(values).all():
            raise ValueError("phase: expected finite values inside the mask, got NaN or infinite values")
        if sensor is not None:
            if pupil is None:  # made once per lattice: lattice_pupil walks the cells in Python
                if sensor.oversample not in self._default_pupils:
                    self._default_pupils[sensor.oversample] = lattice_pupil(self.geometry, sensor.oversample)
                pupil = self._default_pupils[sensor.oversample]
            return self.fit_surface(self._interpolate(np.where(self._valid, p, 0.0), sensor.oversample), sensor, pupil)
        if self.influence == "linear":
            c = values
        else:
            if self._point_fit is None:
                self._point_fit = spla.splu(self.point_matrix().tocsc())
            c = self._point_fit.solve(values.reshape(-1, values.shape[-1]).T).T.reshape(values.shape)
        out = np.full(p.shape, np.nan)
        out[..., self._valid] = c
        return out

    def point_matrix(self) -> sp.csr_array:
        """The mirror at its own actuators: entry (i, k) is actuator k's surface at valid point i
        (the actuators are the valid points, so it is symmetric); ``fit(phase)`` without a
        sensor solves it.

        Returns
        -------
        scipy.sparse.csr_array
            (n_actuators, n_actuators), radians of surface per radian of command.
        """
        n = self.geometry.n
        f1 = sp.csr_array(self.profile(np.arange(n)[:, None] - np.arange(n)[None, :]))
        index = np.flatnonzero(self._valid.ravel())
        return sp.csr_array(sp.kron(f1, f1, format="csr")[index][:, index])

    def influence_matrix(self, sensor, pupil=None) -> sp.csr_array:
        """H (lattice points, valid actuators): actuator k's surface at every lattice sample
        (C order), optionally only the samples in ``pupil``.

        Parameters
        ----------
        sensor : Sensor
            The sensor whose lattice is sampled.
        pupil : array-like, optional
            Boolean (S, S): the rows kept.

        Returns
        -------
        scipy.sparse.csr_array
            (S² or pupil points, n_actuators), radians per unit command.
        """
        self.check_sensor(sensor)
        f = sp.csr_array(self._lattice_profile(sensor.oversample))
        h = sp.kron(f, f, format="csr")[:, np.flatnonzero(self._valid.ravel())]
        if pupil is not None:
            h = h[np.flatnonzero(np.asarray(pupil, dtype=bool).ravel())]
        return sp.csr_array(h)

    def fit_surface(self, screen, sensor, pupil, *, piston: bool = False) -> np.ndarray:
        """The commands whose surface best fits ``screen`` over ``pupil`` (least squares on
        the lattice, the piston free unless ``piston``; module notes): the fitting-error floor
        of this mirror.

        Parameters
        ----------
        screen : array-like
            (S, S) or (F, S, S) on ``sensor``'s lattice, radians, finite on the pupil.
        sensor : Sensor
            The sensor whose lattice the screen is on.
        pupil : array-like
            Boolean (S, S): the samples fitted (at least one).
        piston : bool
            Fit the screen's piston over the pupil too (default: leave it free, as a residual
            scored piston-removed wants).

        Returns
        -------
        numpy.ndarray
            Commands (N, N) or (F, N, N), radians, NaN outside the mask.

        Raises
        ------
        ValueError
            A screen or pupil of another shape, a screen not finite on the pupil, an empty pupil,
            or a fit whose banded factor would exceed ``FIT_MEMORY_LIMIT`` bytes.
        """
        self.check_sensor(sensor)
        piston = validation.boolean(piston, "piston")
        size = sensor.lattice_size
        s = real_array(screen, "screen", "radians on the sensor's lattice")
        if s.shape[-2:] != (size, size) or s.ndim not in (2, 3):
            raise ValueError(
                f"screen: expected shape ({size}, {size}) (the sensor's lattice) or a stack, got {s.shape}"
            )
        p = self._pupil(pupil, size)
        # The screen on the pupil, zero elsewhere, checked whole (a boolean gather of the pupil's
        # samples took 0.9 ms of a 2.8 ms fit at 64 x 64).
        masked = np.where(p, s, 0.0)
        if not np.isfinite(masked).all():
            raise ValueError("screen: expected finite values on the pupil, got NaN or infinite values")
        key = (sensor.oversample, np.packbits(p).tobytes())
        if key not in self._surface_fits:
            self._surface_fits.clear()  # one pupil at a time: the factor is the memory
            self._surface_fits[key] = self._surface_fit(sensor, p)
        factor, u, w, denominator = self._surface_fits[key]
        f = self._lattice_profile(sensor.oversample)
        if masked.ndim == 2:  # H^T P screen through the banded profile (control/surface.rs)
            rhs = np.empty((self.geometry.n, self.geometry.n))
            mirror_project(f, masked, rhs)
        else:
            rhs = f.T @ masked @ f
        values = rhs[..., self._valid].reshape(-1, self.n_actuators).T  # (actuators, frames)
        if piston:
            c = factor.solve(values)
        else:
            count = float(p.sum())
            values = values - np.outer(u, masked.reshape(-1, size * size).sum(axis=1) / count)
            y = factor.solve(values)
            c = y + np.outer(w, (u @ y) / (count * denominator))
        out = np.full(rhs.shape, np.nan)
        out[..., self._valid] = c.T.reshape(rhs.shape[:-2] + (self.n_actuators,))
        return out

    def _pupil(self, pupil, size: int) -> np.ndarray:
        if pupil is None:
            raise ValueError(
                f"pupil: expected a boolean ({size}, {size}) lattice mask (e.g. wfrecon.system.lattice_pupil), got None"
            )
        p = np.asarray(pupil)
        if p.dtype != bool or p.shape != (size, size):
            raise ValueError(f"pupil: expected a boolean ({size}, {size}) lattice mask, got {p.dtype} {p.shape}")
        if not p.any():
            raise ValueError("pupil: expected at least one lattice sample to fit, got an empty mask")
        return p

    def _surface_fit(self, sensor, p: np.ndarray):
        """(factor of B, u, w = B⁻¹ u, 1 - uᵀ w / n) of the piston-free fit over pupil p."""
        n = self.geometry.n
        # What the build holds: H (a value and an index per pupil sample and actuator it sees,
        # the actuators within the support along each axis) and the band of HᵀH (actuator rows
        # within 2 x support pitches of each other couple, in C order), with LAPACK's factor of it.
        seen = min(n, int(2 * self.support) + 1) ** 2
        band = min(self.n_actuators, int(math.ceil(2 * self.support + 1)) * n + n)
        need = 16 * int(p.sum()) * seen + 16 * (band + 1) * self.n_actuators
        if need > FIT_MEMORY_LIMIT:
            raise MemoryLimitError(
                f"the lattice fit of {self.n_actuators} actuators of support {self.support:.3g} pitches would need "
                f"about {need} bytes (each of {int(p.sum())} samples sees {seen} actuators; a band of {band} "
                f"diagonals), above {FIT_MEMORY_LIMIT} bytes: a smaller coupling (now {self.coupling}) or fewer "
                "actuators"
            )
        h = self.influence_matrix(sensor, p)
        normal = h.T @ h
        # A ridge of FIT_RIDGE x the mean diagonal: actuators the pupil does not see (or
        # barely sees, at its edge) get commands near 0 instead of a singular system.
        ridge = FIT_RIDGE * max(float(normal.diagonal().mean()), np.finfo(float).tiny)
        normal = (normal + ridge * sp.eye_array(normal.shape[0])).tocsc()
        factor = interruptible(_BandedCholesky, normal)
        u = np.asarray(h.sum(axis=0)).ravel()  # Hᵀ P 1
        w = factor.solve(u)
        denominator = max(1.0 - float(u @ w) / float(p.sum()), np.finfo(float).eps)
        return factor, u, w, denominator

    @property
    def spacing(self) -> int:
        """Actuators poked together are this many pitches apart along each axis."""
        return int(math.floor(2 * (self.support + 0.5))) + 1


class _BandedCholesky:
    """The lattice fit's normal matrix factorized as a band (LAPACK dpbtrf / dpbtrs through
    scipy.linalg): with the actuators in C order the matrix couples actuators up to about
    2 x support rows apart, a band of ~ 7 N, and a banded solve is several times faster per
    frame than SuperLU's general sparse one (measured at N = 65: 5 ms for splu's solve)."""

    def __init__(self, normal):
        import scipy.linalg

        a = sp.coo_array(normal)
        upper = a.col >= a.row
        rows, cols, vals = a.row[upper], a.col[upper], a.data[upper]
        width = int((cols - rows).max()) if vals.size else 0
        band = np.zeros((width + 1, a.shape[0]))
        band[width + rows - cols, cols] = vals
        self._factor = scipy.linalg.cholesky_banded(band, lower=False)
        self._solve = scipy.linalg.cho_solve_banded

    def solve(self, b: np.ndarray) -> np.ndarray:
        return self._solve((self._factor, False), b, check_finite=False)
