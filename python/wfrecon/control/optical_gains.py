"""Optical gains of a non-linear sensor (the pyramid) per mode of its interaction matrix, and
the command matrix that compensates them.

Why. A pyramid's interaction matrix is measured about a flat wavefront. In closed loop a residual
spreads the focal spot over the pyramid's faces and every mode's signal shrinks (the more so the
lower the mode, the lower the modulation and the worse the seeing): the loop runs mode i at
gain x OG_i, below the gain chosen, and lags.

Modes: the interaction matrix's singular modes kept by the truncated SVD, D = U S Vᵀ (singular
values at least ``cutoff`` times the largest): command mode v_i makes the signals s_i u_i about a
flat wavefront, and the TSVD command matrix M = V S⁻¹ Uᵀ reads its coefficient back.

Measurement, by probes. About a residual rho and for a random modal probe z (independent standard
normal coefficients; commands p = a V z / rms(V z)), the push-pull

    y = S⁻¹ Uᵀ [s(rho + p) - s(rho - p)] / 2   ~   G_rho z

reads the modal response G_rho: the optical gains on its diagonal, leaks between modes off it. So
OG_i = sum y_i z_i / sum y0_i z_i over the screens and probes, y0 the same probes about a flat
wavefront (OG = 1 exactly there, and the push-pull's own non-linearity cancels). The leaks enter
with random signs and average out as 1/sqrt(screens x probes); the gains are then averaged over
``window`` neighbouring modes in singular-value order (modes of like singular values have like
spatial frequencies, and like optical gains).

Compensation: ``reconstructor(loop_gain)`` is M_og = V diag(1 / OG) S⁻¹ Uᵀ as a ``Linear`` with
output "commands": in the ``Loop`` each mode then runs at about the gain given. The boost is
bounded: a mode boosted by 1 / OG about one residual runs at loop_gain / OG once the loop improves
and its optical gain rises back towards 1, so OG is taken as at least loop_gain / (0.8 x the
stable limit): every mode stays stable whatever its optical gain becomes. The residuals to measure
about come from a loop run (``Loop.run(..., screens=True)``), re-measured as the residual changes.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .._core import Geometry
from ..correction.mirror import DeformableMirror
from ..reconstruction import Linear
from ..sensing.protocol import check_sensor
from ..system import validation
from ..system.interrupt import interruptible
from .stability import loop_parameters, max_stable_gain

#: The truncated SVD's relative cut-off for the modes (a pyramid sees its low orders least: a
#: 1e-2 cut drops tip, tilt and focus; benches/peer_oopao_pyramid.py).
DEFAULT_CUTOFF = 1e-3
#: Random probes per residual screen (each two frames about the screen, two about a flat one).
DEFAULT_PROBES = 2
#: Optical gains are taken as at least this: a mode the residual all but hides is boosted at
#: most 1 / MIN_OPTICAL_GAIN (and its noise with it).
MIN_OPTICAL_GAIN = 0.1
#: A compensated mode is kept within this fraction of the stable gain even at an optical gain
#: of 1 (measured: without the bound, modes boosted about one residual ran away once the loop
#: had improved, 152 -> 2564 nm at 20 x 20, modulation 1; with it 203 -> 96 nm at 20 m/s).
STABILITY_MARGIN = 0.8


class OpticalGains:
    """A sensor's optical gains per mode of an interaction matrix, measured about residual
    phases by random modal probes (module notes).

    Parameters
    ----------
    sensor : Sensor
        The sensor (its noise-free copy is measured).
    dm : DeformableMirror
        The mirror of the interaction matrix.
    interaction : array-like or scipy.sparse array
        (n_slopes, n_actuators), ``interaction_matrix(sensor, dm)``.
    screens : array-like
        (J, S, S) residual phases on the lattice, radians (``LoopResult.screens``).
    cutoff : float
        The modes' truncated-SVD cut-off, relative to the largest singular value, in (0, 1).
    probes : int
        Random probes per screen.
    amplitude : float, optional
        The probes' rms command, radians (default the sensor's ``calibration_amplitude``).
    window : int, optional
        Neighbouring modes averaged (default max(3, modes // 50)).
    rng : int or numpy.random.Generator
        The probes' seed.

    Raises
    ------
    ValueError
        Shapes that do not match, values out of range.
    TypeError
        Arguments of the wrong kind.

    Attributes
    ----------
    geometry : Geometry
        The sensor's.
    singular_values : numpy.ndarray
        (m,) of the kept modes, largest first.
    raw, gains : numpy.ndarray
        (m,) optical gains per mode as measured, and averaged over ``window`` modes
        (dimensionless).
    """

    def __init__(self, sensor, dm: DeformableMirror, interaction, screens, *, cutoff: float = DEFAULT_CUTOFF,
                 probes: int = DEFAULT_PROBES, amplitude: float | None = None, window: int | None = None,
                 rng=0):  # fmt: skip
        quiet = check_sensor(sensor).noiseless()
        if not isinstance(dm, DeformableMirror):
            raise TypeError(f"dm: expected a wfrecon.DeformableMirror, got {type(dm).__name__}")
        dm.check_sensor(quiet)
        g: Geometry = quiet.geometry
        d = interaction.toarray() if sp.issparse(interaction) else validation.finite_array(interaction, "interaction")
        if d.shape != (g.n_slopes, g.n_phase) or not np.all(np.isfinite(d)):
            raise ValueError(
                f"interaction: expected finite values of shape ({g.n_slopes}, {g.n_phase}) (valid slopes x actuators), "
                f"got {d.shape}"
            )
        size = quiet.lattice_size
        s = validation.finite_array(screens, "screens", "residual phases in radians")
        s = s[None] if s.ndim == 2 else s
        if s.ndim != 3 or s.shape[1:] != (size, size) or s.shape[0] == 0:
            raise ValueError(f"screens: expected (J, {size}, {size}) lattice residuals, got shape {s.shape}")
        c = validation.number(cutoff, "cutoff", "a relative singular-value cut-off", minimum=0.0, strict=True,
                              maximum=1.0, strict_maximum=True)  # fmt: skip
        probes = validation.integer(probes, "probes", 1, what="probes per screen")
        a = quiet.calibration_amplitude if amplitude is None else validation.positive(amplitude, "amplitude", "radians")
        gen = validation.generator(rng)
        u, sv, vt = interruptible(np.linalg.svd, d, full_matrices=False)
        if sv.size == 0 or sv[0] == 0:
            raise ValueError("interaction: the matrix is zero (no slope sees any actuator)")
        keep = sv >= c * sv[0]
        u, sv, v = u[:, keep], sv[keep], vt[keep].T
        m = sv.size
        w = max(3, m // 50) if window is None else validation.integer(window, "window", 1, m, what="modes")
        valid = g.mask
        read = u.T / sv[:, None]  # modal coefficients from stacked slopes

        def response(z: np.ndarray, around: np.ndarray) -> np.ndarray:
            commands = np.zeros((z.shape[0], *g.phase_shape))
            vz = z @ v.T
            scale = a / np.sqrt(np.mean(vz**2, axis=1, keepdims=True))
            commands[:, valid] = vz * scale
            surfaces = dm.surface(commands, quiet)
            plus = g.stack_slopes(*quiet.slopes(around + surfaces))
            minus = g.stack_slopes(*quiet.slopes(around - surfaces))
            return np.nan_to_num((plus - minus) / 2) @ read.T / scale

        numerator, denominator = np.zeros(m), np.zeros(m)
        flat = np.zeros((1, size, size))
        for screen in s:
            z = gen.standard_normal((probes, m))
            numerator += np.sum(response(z, screen[None]) * z, axis=0)
            denominator += np.sum(response(z, flat) * z, axis=0)
        raw = numerator / denominator
        kernel = np.ones(w)
        smooth = np.convolve(raw, kernel, mode="same") / np.convolve(np.ones(m), kernel, mode="same")
        self.geometry, self.singular_values, self.raw = g, sv, raw
        self.gains = smooth
        self._u, self._v = u, v

    def __repr__(self) -> str:
        return (
            f"OpticalGains({self.singular_values.size} modes, gains {self.gains.min():.2f} to {self.gains.max():.2f}, "
            f"median {np.median(self.gains):.2f})"
        )

    # command_matrix and reconstructor document the same loop parameters each in its own numpydoc
    # block, which the docs build validates per function: declared boilerplate.
    def command_matrix(self, loop_gain: float, delay: int = 2, leak: float = 1.0, *, compensate: bool = True):
        """The truncated-SVD command matrix of these modes, each divided by its optical gain,
        bounded so that every mode stays stable at ``loop_gain`` should its optical gain return
        to 1 (the residual shrinks as the loop improves: a mode boosted by 1 / OG then runs at
        loop_gain / OG): OG is taken as at least loop_gain / (``STABILITY_MARGIN`` x the stable
        limit of ``delay`` and ``leak``), and at least ``MIN_OPTICAL_GAIN``.

        Parameters
        ----------
        loop_gain : float
            The Loop's gain, > 0.
        delay : int
            The Loop's delay, frames.
        leak : float
            The Loop's leak.
        compensate : bool
            Divide by the optical gains (False: the plain TSVD).

        Returns
        -------
        numpy.ndarray
            (n_actuators, n_slopes), radians of command per (rad per metre).
        """
        gain, leak, delay, _ = loop_parameters(loop_gain, leak, delay, 1.0)
        if not gain > 0:
            raise ValueError(f"loop_gain: expected the Loop's gain, > 0, got {loop_gain!r}")
        floor = max(MIN_OPTICAL_GAIN, gain / (STABILITY_MARGIN * max_stable_gain(delay, leak)))
        gains = np.maximum(self.gains, floor) if validation.boolean(compensate, "compensate") else 1.0
        return (self._v / (self.singular_values * gains)) @ self._u.T

    def reconstructor(self, loop_gain: float, delay: int = 2, leak: float = 1.0, *, compensate: bool = True,
                      dtype: str = "float64") -> Linear:  # fmt: skip
        """``command_matrix`` as a reconstructor for the ``Loop`` (output "commands").

        Parameters
        ----------
        loop_gain : float
            The Loop's gain, > 0.
        delay : int
            The Loop's delay, frames.
        leak : float
            The Loop's leak.
        compensate : bool
            Divide by the optical gains (False: the plain TSVD).
        dtype : {"float64", "float32"}
            The matrix's precision.

        Returns
        -------
        Linear
        """
        matrix = self.command_matrix(loop_gain, delay, leak, compensate=compensate)
        return Linear(self.geometry, matrix, dtype=dtype, output="commands")
