"""The adaptive-optics loop: turbulence -> mirror -> sensor -> reconstructor -> integrator.

Timing (``delay`` d, frames from an exposure to the mirror that corrects it). Step k:

1. the turbulence moves: phi_k = ``atmosphere.screen(k, source=sensor.source)``, what the sensor's
   star sees (radians at its wavelength, the sensing wavelength);
2. the residual is rho_k = phi_k - ``dm.surface(c_k)``; its rms over the pupil (piston removed)
   is the step's residual, and every ``psf_every``-th residual is kept for the long-exposure PSF;
3. the sensor measures s_k = ``sensor.slopes(rho_k)`` (a slope the diffractive sensor cannot
   measure, a lenslet without a centroid at low flux, is taken as 0 and counted) and the reconstructor turns them into a
   correction Delta_k: commands as they are (a ``Linear`` with output="commands", e.g.
   ``Linear.from_interaction_matrix``), or a phase followed by ``dm.fit`` (any phase
   reconstructor: "reconstruct, then fit the mirror");
4. the control law (``control``):

   * "integrator": c_{k+1} = leak c_k + gain Delta_{k+1-d}, Delta reconstructed from the
     closed-loop slopes s_k (the residual's);
   * "polc" (pseudo-open-loop control): the reconstructor sees the slopes the turbulence alone
     would give, s_k + IM c_k (IM the interaction matrix, c_k the commands on the mirror during
     exposure k), so Delta estimates the whole turbulence and the commands relax to it:
     c_{k+1} = (1 - gain) c_k + gain Delta_{k+1-d}. This is what lets a minimum-variance
     reconstructor's prior act on turbulence with the statistics it was built for (a residual's
     are not); MAOS's default for tomography.

   With d = 2 the mirror seen at step k + 1 includes the slopes measured at step k - 1
   (OOPAO's SCAO timing); d = 1 applies each measurement at the next frame; d = 0 applies it
   within the frame (c_k is updated before the residual of step 2 is taken, the lag-free
   reference).

Stability. In mode space (a mode the mirror makes, seen by the sensor with optical gain a
relative to the reconstructor's model) the closed-loop poles are the roots of

    integrator: z^D - leak z^(D-1) + gain a = 0,       polc: z^D - (1 - gain) z^(D-1) - gain (1 - a) = 0,

D = max(d, 1) (for polc: Delta = a phi + (1 - a) c when the sensor's response differs from the
model's by a). Stable when all are inside the unit circle (integrator at a = 1: gain < 2 for
d = 1, gain < 1 for d = 2). ``stable_gain`` decides it by the Schur-Cohn recursion (O(D²), no
roots: a delay of 3000 frames takes milliseconds). ``Loop`` estimates the largest a of its own
modes (``optical_gain``: the dominant eigenvalue of commands -> sensor -> reconstructor ->
commands, by power iteration, for a linear sensor) and warns when gain x a is outside the
range: a warning, not an error (the user may mean it).

Divergence: a step whose residual is not finite or exceeds ``DIVERGENCE_FACTOR`` times the
turbulence's rms ends the run (with a warning naming the step): the result holds the steps up
to it and ``diverged`` says which.

Modes: "closed" (the above), "open" (mirror off, commands stay 0: the residual is the
turbulence), "fitting" (each step the mirror takes ``dm.fit_surface`` of the turbulence on the
pupil: no sensor, no delay, no noise; the fitting error alone). Together with d = 0 and
noise-free sensors they split the error budget: fitting, temporal, noise, aliasing.

Strehl: Maréchal per step, exp(-sigma²) with sigma the residual at the science wavelength
(radians scale as wavelength / science wavelength). Long-exposure Strehl: the peak of the mean
PSF over the peak of the diffraction-limited one, the PSF |FFT(pupil exp(i rho))|² of the
pupil's bounding box zero-padded ``psf_pad`` times (pixel = lambda / (psf_pad x box side): Nyquist
at 2), averaged over the kept residuals.
"""

from __future__ import annotations

import collections
import inspect
import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from .._core import Geometry
from ..atmosphere.frozen_flow import FrozenFlow
from ..correction.interaction import interaction_matrix
from ..correction.mirror import DeformableMirror
from ..reconstruction.adaptive import Adaptive
from ..sensing.protocol import check_sensor
from ..system import validation
from ..system.validation import to_unit
from .runs import (
    DEFAULT_PSF_EVERY,
    DEFAULT_PSF_PAD,
    DIVERGENCE_FACTOR,
    long_exposure_psf,
    progress_bar,
    warn_interrupted,
)
from .stability import CONTROLS, stable_gain

LOOP_MODES = ("closed", "open", "fitting")
#: Power iterations of the optical-gain estimate (commands -> slopes -> commands).
OPTICAL_GAIN_ITERATIONS = 30


@dataclass
class LoopResult:
    """What ``Loop.run`` measured.

    Parameters
    ----------
    residual : numpy.ndarray
        Residual rms per step (piston removed, over the pupil), radians at ``wavelength``.
    wavelength : float
        The sensing wavelength, metres.
    turbulence : numpy.ndarray
        The turbulence's rms per step over the same pupil, radians.
    kept : numpy.ndarray
        Residual phases kept for the PSF, (K, rows, cols) float32 over the pupil's box, radians.
    kept_steps : numpy.ndarray
        Their step indices.
    pupil_box : numpy.ndarray
        Boolean (rows, cols): the pupil inside its bounding box.
    psf_pad : int
        Zero padding of the PSF's FFT.
    slopes, commands : numpy.ndarray or None
        Telemetry when asked: (steps, n_slopes) stacked valid slopes (rad/m) and (steps,
        n_actuators) commands applied at each step (radians).
    screens : numpy.ndarray or None
        When asked: the residual on the whole lattice at ``kept_steps``, (K, S, S) float32,
        radians (what a sensor saw: e.g. to measure a pyramid's optical gains about it).
    timing : dict
        Seconds spent per stage over the run.
    interrupted : bool
        Whether Ctrl-C ended the run early (the arrays hold the steps done).
    dropped_slopes : int
        Valid slopes the sensor could not measure (a lenslet without a centroid, diffractive
        sensor at low flux), taken as 0 over the run.
    diverged : int or None
        The step at which the loop diverged (its residual not finite, or above
        ``DIVERGENCE_FACTOR`` times the turbulence's), the last one held; None if it did not.
    """

    residual: np.ndarray
    wavelength: float
    turbulence: np.ndarray
    kept: np.ndarray
    kept_steps: np.ndarray
    pupil_box: np.ndarray
    psf_pad: int
    slopes: np.ndarray | None = None
    commands: np.ndarray | None = None
    screens: np.ndarray | None = None
    timing: dict = field(default_factory=dict)
    interrupted: bool = False
    dropped_slopes: int = 0
    diverged: int | None = None

    @property
    def steps(self) -> int:
        """Steps run."""
        return int(self.residual.size)

    @property
    def residual_nm(self) -> np.ndarray:
        """Residual rms per step, nanometres of optical path."""
        return self.residual * self.wavelength / (2 * np.pi) * 1e9

    def _skip(self, skip) -> int:
        """``skip`` checked: an integer from 0 to steps - 1 (at least one step is scored)."""
        if self.steps == 0:
            raise ValueError("skip: the run holds no step to summarise")
        return validation.integer(skip, "skip", 0, self.steps - 1, what="steps left out at the start of the run")

    def strehl(self, wavelength: float) -> np.ndarray:
        """Maréchal Strehl per step at a science wavelength.

        Parameters
        ----------
        wavelength : float
            Science wavelength, metres.

        Returns
        -------
        numpy.ndarray
            exp(-sigma²) per step, sigma the residual in radians at ``wavelength``.
        """
        sigma = self.residual * self.wavelength / _wavelength(wavelength)
        return np.exp(-(sigma**2))

    def psf(self, wavelength: float, skip: int = 0) -> np.ndarray:
        """The long-exposure PSF at a science wavelength, normalised so the diffraction-limited
        PSF's peak is 1 (its maximum is then the long-exposure Strehl).

        Parameters
        ----------
        wavelength : float
            Science wavelength, metres.
        skip : int
            Steps left out at the start (the loop's convergence), 0 <= skip < steps.

        Returns
        -------
        numpy.ndarray
            (P, P), P = psf_pad x the pupil box's side, centred (numpy.fft.fftshift: the star at
            pixel (P // 2, P // 2)); pixel lambda / (psf_pad x box side) radians.

        Raises
        ------
        ValueError
            A skip out of range, or no kept residual at or after it.
        """
        scale = self.wavelength / _wavelength(wavelength)
        skip = self._skip(skip)
        use = self.kept[self.kept_steps >= skip]
        if use.shape[0] == 0:
            raise ValueError(
                f"skip: no residual kept at or after step {skip} (kept every few steps up to {self.steps}): "
                "a smaller skip"
            )
        return long_exposure_psf(use, self.pupil_box, self.psf_pad, scale)

    def long_exposure_strehl(self, wavelength: float, skip: int = 0) -> float:
        """The long-exposure Strehl at a science wavelength: the peak of ``psf``.

        Parameters
        ----------
        wavelength : float
            Science wavelength, metres.
        skip : int
            Steps left out at the start, 0 <= skip < steps.

        Returns
        -------
        float
            Dimensionless, in (0, 1].
        """
        return float(self.psf(wavelength, skip).max())

    def mean_residual_nm(self, skip: int = 0) -> float:
        """The residual's rms over the steps from ``skip`` (the square root of the mean
        variance), nanometres.

        Parameters
        ----------
        skip : int
            Steps left out at the start, 0 <= skip < steps.

        Returns
        -------
        float
            Nanometres of optical path.
        """
        values = self.residual_nm[self._skip(skip) :]
        scaled, exponent = to_unit(values)  # 1e200 nm squared is not a float
        return float(np.ldexp(np.sqrt(np.mean(scaled**2)), exponent))


class Loop:
    """A single-conjugate adaptive-optics loop (module notes). Given a list of sensors, a
    ``wfrecon.Tomography`` and a list of mirrors, it is a ``TomographicLoop`` instead
    (``wfrecon.control.tomographic_loop``: many guide stars, mirrors at altitude, science
    directions).

    Parameters
    ----------
    atmosphere : FrozenFlow
        The turbulence, on the sensor's lattice.
    sensor : Sensor
        The wavefront sensor (any: ``wfrecon.ShackHartmann``, ``wfrecon.Pyramid``).
    reconstructor : Reconstructor or None
        Any wfrecon reconstructor of the sensor's geometry: phase out (followed by
        ``dm.fit``), or a ``Linear`` with output="commands". None (and only None) in the "open"
        and "fitting" modes, which use none.
    dm : DeformableMirror
        The mirror, of the sensor's geometry.
    gain : float
        Loop gain, >= 0.
    leak : float
        The integrator's leak factor, 0 < leak <= 1 (1: a pure integrator; polc takes none).
    delay : int
        Frames from an exposure to the mirror that corrects it, >= 0.
    wavelength : float, optional
        The sensing wavelength, metres: the sensor's source's (the default), where the phases are
        radians; another is refused (give the sensor a ``Source(wavelength=...)`` instead).
    mode : {"closed", "open", "fitting"}
        Closed loop, open loop (mirror off) or the mirror's fit alone.
    control : {"integrator", "polc"}
        The control law (module notes).
    interaction : scipy.sparse array or array-like, optional
        The interaction matrix (n_slopes, n_actuators) for the pseudo-open-loop slopes (polc, and
        an ``Adaptive`` reconstructor's tracker); measured with ``interaction_matrix`` when needed
        and not given.
    pupil : array-like, optional
        Boolean (S, S) on the lattice: where the residual is scored (default the sensor's
        telescope's pupil: for a geometry's own telescope, ``wfrecon.system.lattice_pupil``).
    psf_every : int
        Keep every this many residuals for the long-exposure PSF.
    psf_pad : int
        Zero padding of the PSF's FFT.

    Raises
    ------
    ValueError
        A mirror, reconstructor or atmosphere of another geometry or lattice, a mirror at
        altitude, a negative
        delay or gain, a leak out of range, a reconstructor given to a mode that uses none, or an
        unknown mode or control.
    TypeError
        Arguments of the wrong kind.

    Warns
    -----
    RuntimeWarning
        A gain outside the stable range for this delay, leak and the loop's optical gain.
    """

    def __new__(cls, atmosphere=None, sensor=None, reconstructor=None, dm=None, *args, **kwargs):
        """A ``TomographicLoop`` when ``reconstructor`` is a ``Tomography`` (then ``sensor`` and
        ``dm`` are its lists of sensors and mirrors; the keywords gain, delay, science, control are
        that loop's); a single-conjugate ``Loop`` otherwise."""
        from ..reconstruction.tomography import Tomography

        if isinstance(reconstructor, Tomography):
            from .tomographic_loop import TomographicLoop

            if len(args) > 1:
                raise TypeError("Loop with a Tomography: give gain, delay, science and control by keyword")
            if args:
                kwargs["gain"] = args[0]
            return TomographicLoop(atmosphere, sensor, reconstructor, dm, **kwargs)
        return super().__new__(cls)

    def __init__(
        self,
        atmosphere: FrozenFlow,
        sensor,
        reconstructor,
        dm: DeformableMirror,
        gain: float = 0.5,
        leak: float = 1.0,
        delay: int = 2,
        wavelength: float | None = None,
        *,
        mode: str = "closed",
        control: str = "integrator",
        interaction=None,
        pupil=None,
        psf_every: int = DEFAULT_PSF_EVERY,
        psf_pad: int = DEFAULT_PSF_PAD,
    ):
        for name, value, kind in (("atmosphere", atmosphere, FrozenFlow), ("dm", dm, DeformableMirror)):
            if not isinstance(value, kind):
                raise TypeError(f"{name}: expected a wfrecon.{kind.__name__}, got {type(value).__name__}")
        check_sensor(sensor)
        validation.choice(mode, "mode", LOOP_MODES)
        validation.choice(control, "control", CONTROLS)
        dm.check_sensor(sensor)
        if dm.altitude != 0.0:
            raise ValueError(
                f"dm: conjugated at {dm.altitude:g} m; this loop corrects in the pupil (altitude 0): mirrors at "
                "altitude are tomography's"
            )
        if not atmosphere.telescope.same_lattice(sensor.telescope):
            raise ValueError(
                f"atmosphere: made for a lattice of {atmosphere.telescope.lattice_size} samples of "
                f"{atmosphere.pixel_scale} m, the sensor's is {sensor.lattice_size} of "
                f"{sensor.telescope.pixel_scale} m: make it with this sensor"
            )
        if mode != "closed" and reconstructor is not None:
            what = "off" if mode == "open" else "fitted to the turbulence directly"
            raise ValueError(
                f"reconstructor: mode={mode!r} uses none (the mirror is {what}); pass None, or mode='closed'"
            )
        output = getattr(reconstructor, "output", "phase")
        if mode == "closed":
            rec_geometry = getattr(reconstructor, "geometry", None)
            if not isinstance(rec_geometry, Geometry) or not callable(getattr(reconstructor, "reconstruct", None)):
                raise TypeError(f"reconstructor: expected a wfrecon reconstructor, got {type(reconstructor).__name__}")
            if not validation.same_geometry(rec_geometry, sensor.geometry):
                raise ValueError(
                    f"reconstructor: made for {rec_geometry!r}, the sensor's geometry is {sensor.geometry!r}"
                )
            if output not in ("phase", "commands"):
                raise ValueError(f"reconstructor: its output is {output!r}, expected 'phase' or 'commands'")
        self.gain = validation.number(gain, "gain", "a loop gain", minimum=0.0)
        self.leak = validation.number(leak, "leak", "a leak factor", minimum=0.0, strict=True, maximum=1.0)
        if control == "polc" and self.leak != 1.0:
            raise ValueError(
                f"leak: pseudo-open-loop control has no leak (its commands relax to the estimate), got {leak}"
            )
        self.delay = validation.integer(delay, "delay", 0, what="frames from exposure to correction")
        sensing = float(sensor.source.wavelength)
        if wavelength is not None and not math.isclose(_wavelength(wavelength), sensing, rel_tol=1e-12):
            raise ValueError(
                f"wavelength: the loop senses at its sensor's source wavelength, {sensing * 1e9:g} nm (the phases are "
                f"radians there), got {wavelength!r} m: make the sensor with source=Source(wavelength=...)"
            )
        self.wavelength = sensing
        self.psf_every = validation.integer(psf_every, "psf_every", 1, what="steps")
        self.psf_pad = validation.integer(psf_pad, "psf_pad", 1)
        size = sensor.lattice_size
        pupil = np.asarray(sensor.telescope.pupil if pupil is None else pupil)
        if pupil.shape != (size, size) or pupil.dtype != bool:
            raise ValueError(
                f"pupil: expected a boolean ({size}, {size}) lattice mask, got {pupil.dtype} {pupil.shape}"
            )
        if pupil.sum() < 2:
            raise ValueError("pupil: expected at least two lattice samples in the pupil")
        self.atmosphere, self.sensor, self.reconstructor, self.dm = atmosphere, sensor, reconstructor, dm
        self.mode, self.output, self.control = mode, output, control
        self.pupil = pupil
        self._interaction = None
        if interaction is not None:
            self._interaction = _interaction_matrix(interaction, sensor.geometry)
        elif isinstance(reconstructor, Adaptive) and reconstructor.interaction is not None:
            self._interaction = reconstructor.interaction
        self._optical_gain: float | None = None
        if mode == "closed" and self.gain > 0:
            a = self.optical_gain()
            if not stable_gain(self.gain, self.leak, self.delay, optical_gain=1.0 if a is None else a, control=control):
                seen = "" if a is None else f" and the loop's optical gain {a:.3g}"
                warnings.warn(
                    f"gain {self.gain} with delay {self.delay}, leak {self.leak}{seen} is outside the {control}'s "
                    "stable range (a closed-loop pole outside the unit circle): the loop will diverge",
                    RuntimeWarning,
                    stacklevel=2,
                )

    @property
    def interaction(self):
        """The interaction matrix the pseudo-open-loop slopes use (n_slopes, n_actuators),
        measured on first use when not given."""
        if self._interaction is None:
            self._interaction = interaction_matrix(self.sensor, self.dm)
        return self._interaction

    def optical_gain(self) -> float | None:
        """The largest modulus of the loop's modal gains: the dominant eigenvalue of commands ->
        mirror -> sensor (noise-free) -> reconstructor [-> fit] -> commands, by power iteration
        (``OPTICAL_GAIN_ITERATIONS``, a fixed start); 1 for a reconstructor that inverts the
        sensor on what the mirror makes. None for a sensor that is not linear (diffractive).

        Returns
        -------
        float or None
            Dimensionless.
        """
        if self._optical_gain is not None or not self.sensor.linear or self.mode != "closed":
            return self._optical_gain
        g, dm, q = self.sensor.geometry, self.dm, self.sensor.oversample
        matrix = self.sensor.slope_matrix()
        valid = g.mask
        engine = self.reconstructor.current if isinstance(self.reconstructor, Adaptive) else self.reconstructor
        c = np.zeros(g.phase_shape)
        c[valid] = np.random.default_rng(0).standard_normal(int(valid.sum()))
        norm = 0.0
        for _ in range(OPTICAL_GAIN_ITERATIONS):
            c /= max(float(np.linalg.norm(c[valid])), np.finfo(float).tiny)
            sx, sy = g.split_slopes(matrix @ dm.lattice_surface(c, q).ravel())
            c = self._correction(engine, np.nan_to_num(sx), np.nan_to_num(sy))
            norm = float(np.linalg.norm(c[valid]))
            if not (norm > 0 and math.isfinite(norm)):
                break
        self._optical_gain = norm if math.isfinite(norm) else None
        return self._optical_gain

    def _correction(self, engine, sx, sy) -> np.ndarray:
        """Commands (N, N), zero outside the mask, for one slope frame."""
        if self.output == "commands":
            out = np.empty(self.sensor.geometry.phase_shape)
            engine.reconstruct(sx, sy, out=out)
        else:
            out = self.dm.fit(engine.reconstruct(sx, sy), self.sensor, self.pupil)
        out[~self.sensor.geometry.mask] = 0.0
        return out

    def run(
        self, steps: int, *, telemetry: bool = False, screens: bool = False, progress: bool | None = None
    ) -> LoopResult:
        """Run the loop from a flat mirror.

        Parameters
        ----------
        steps : int
            Frames, at most the atmosphere's ``steps``.
        telemetry : bool
            Keep the slopes and commands of every step.
        screens : bool
            Keep the residual on the whole lattice at the kept steps (``LoopResult.screens``).
        progress : bool, optional
            Show a progress bar (default: from ``PROGRESS_FROM_STEPS`` steps).

        Returns
        -------
        LoopResult
            Residuals, Strehl and PSF methods, telemetry; on Ctrl-C or divergence the steps done,
            with ``interrupted`` or ``diverged`` set (and a RuntimeWarning).

        Raises
        ------
        ValueError
            More steps than the atmosphere covers.
        """
        steps = validation.integer(steps, "steps", 1, what="frames")
        if steps > self.atmosphere.steps:
            raise ValueError(
                f"steps: {steps} frames, but the atmosphere covers {self.atmosphere.steps} "
                f"(make the FrozenFlow with steps={steps} or more)"
            )
        telemetry = validation.boolean(telemetry, "telemetry")
        keep_screens = validation.boolean(screens, "screens")
        g, dm, sensor, rec = self.sensor.geometry, self.dm, self.sensor, self.reconstructor
        valid, q, size = g.mask, sensor.oversample, sensor.lattice_size
        closed, polc = self.mode == "closed", self.control == "polc"
        rows, cols = np.nonzero(self.pupil)
        box = (slice(rows.min(), rows.max() + 1), slice(cols.min(), cols.max() + 1))
        pupil_box = self.pupil[box]
        residual, turbulence = np.empty(steps), np.empty(steps)
        kept_steps = np.arange(0, steps, self.psf_every)
        kept = np.empty((kept_steps.size, *pupil_box.shape), np.float32)
        lattices = np.empty((kept_steps.size, size, size), np.float32) if keep_screens else None
        slopes = np.empty((steps, g.n_slopes)) if telemetry else None
        commands_log = np.empty((steps, int(valid.sum()))) if telemetry else None
        # Commands are kept zero outside the mask (what the mirror ignores) and returned NaN there.
        commands = np.zeros(g.phase_shape)
        pending: collections.deque = collections.deque()
        timing = dict.fromkeys(("turbulence", "mirror", "sensing", "reconstruction", "scoring"), 0.0)
        screen, rho = np.empty((size, size)), np.empty((size, size))
        pupil_weights = self.pupil.astype(float)
        weights = pupil_weights.ravel()  # the piston-removed rms as two dot products (open loop)
        weighted, count = np.empty(weights.size), float(weights.sum())
        adaptive = closed and isinstance(rec, Adaptive)
        im = self.interaction if closed and (polc or adaptive) else None

        dropped = 0

        def rms(values: np.ndarray) -> float:
            flat = values.ravel()
            np.multiply(flat, weights, out=weighted)
            mean = float(weights @ flat) / count
            variance = float(weighted @ flat) / count - mean * mean
            return math.sqrt(max(variance, 0.0)) if math.isfinite(variance) else math.nan

        def update(commands: np.ndarray, correction: np.ndarray) -> np.ndarray:
            if polc:
                return (1.0 - self.gain) * commands + self.gain * correction
            return self.leak * commands + self.gain * correction

        bar = progress_bar(steps, progress, f"loop ({self.mode})")
        done = 0
        interrupted = False
        diverged: int | None = None
        clock = time.perf_counter
        try:
            for k in range(steps):
                t0 = clock()
                phi = self.atmosphere.screen(k, out=screen, source=sensor.source)
                t1 = clock()
                timing["turbulence"] += t1 - t0
                if self.mode == "fitting":
                    commands = np.where(valid, dm.fit_surface(phi, sensor, self.pupil), 0.0)
                if telemetry:
                    commands_log[k] = commands[valid]  # type: ignore[index]
                if self.mode == "open":
                    np.copyto(rho, phi)
                    scores = (rms(rho), rms(phi))
                else:  # rho = phi - surface, and both rms, in one Rust pass (control/surface.rs)
                    scores = dm.residual_into(commands, q, phi, pupil_weights, rho)
                t2 = clock()
                timing["mirror"] += t2 - t1
                if closed or telemetry:
                    v = sensor.measure(rho)
                    # A lenslet without a centroid (too few photons) measures nothing: 0, as a real
                    # controller holds it, and counted.
                    bad = ~np.isfinite(v)
                    if bad.any():
                        dropped += int(np.count_nonzero(bad))
                        v[bad] = 0.0
                    if telemetry:
                        slopes[k] = v  # type: ignore[index]
                t3 = clock()
                timing["sensing"] += t3 - t2
                if closed:
                    engine = rec
                    if im is not None:  # the slopes of the turbulence alone: s + IM c
                        v_open = v + im @ commands[valid]
                    if adaptive:  # its tracker sees the turbulence
                        rec.observe(*g.split_slopes(v_open))
                        engine = rec.current
                    sx, sy = g.split_slopes(v_open if polc else v)
                    pending.append(self._correction(engine, np.nan_to_num(sx), np.nan_to_num(sy)))
                    if self.delay == 0:
                        commands = update(commands, pending.popleft())
                        scores = dm.residual_into(commands, q, phi, pupil_weights, rho)
                t4 = clock()
                timing["reconstruction"] += t4 - t3
                residual[k], turbulence[k] = scores
                done = k + 1
                if k % self.psf_every == 0:
                    kept[k // self.psf_every] = rho[box]
                    if lattices is not None:
                        lattices[k // self.psf_every] = rho
                if not (math.isfinite(scores[0]) and scores[0] <= DIVERGENCE_FACTOR * max(scores[1], 1e-300)):
                    diverged = k
                    break
                if closed and self.delay >= 1 and len(pending) == self.delay:
                    commands = update(commands, pending.popleft())
                timing["scoring"] += clock() - t4
                if bar is not None:
                    bar.update(1)
        except KeyboardInterrupt:
            interrupted = True
            warn_interrupted(done, steps)
        finally:
            if bar is not None:
                bar.close()
        if diverged is not None:
            warnings.warn(
                f"loop diverged at step {diverged} of {steps}: residual {residual[diverged]:.3g} rad against the "
                f"turbulence's {turbulence[diverged]:.3g} rad (more than {DIVERGENCE_FACTOR:g} times, or not finite); "
                f"returning the {done} steps done (a lower gain, or see Loop.optical_gain())",
                RuntimeWarning,
                stacklevel=2,
            )
        nkept = int(np.count_nonzero(kept_steps < done))
        return LoopResult(
            residual=residual[:done],
            wavelength=self.wavelength,
            turbulence=turbulence[:done],
            kept=kept[:nkept],
            kept_steps=kept_steps[:nkept],
            pupil_box=pupil_box,
            psf_pad=self.psf_pad,
            slopes=None if slopes is None else slopes[:done],
            commands=None if commands_log is None else commands_log[:done],
            screens=None if lattices is None else lattices[:nkept],
            timing=timing,
            interrupted=interrupted,
            dropped_slopes=dropped,
            diverged=diverged,
        )


def _interaction_matrix(value, geometry: Geometry):
    """An interaction matrix given by the user, as a csr array of the geometry's shape."""
    import scipy.sparse as sp

    a = value if sp.issparse(value) else validation.finite_array(value, "interaction", "slopes per radian of command")
    if sp.issparse(a) and a.dtype.kind not in "fiu":
        raise TypeError(f"interaction: expected real numbers (slopes per radian of command), got dtype {a.dtype}")
    expected = (geometry.n_slopes, geometry.n_phase)
    if a.shape != expected:
        raise ValueError(f"interaction: expected shape {expected} (valid slopes x valid actuators), got {a.shape}")
    return sp.csr_array(a, dtype=float)


def _wavelength(value) -> float:
    return validation.positive(value, "wavelength", "a wavelength in metres")


# Loop.__new__ dispatches to the tomographic loop; the signature users see (help, the docs) is the
# single-conjugate loop's own.
_SIGNATURE = inspect.signature(Loop.__init__)
Loop.__signature__ = _SIGNATURE.replace(parameters=list(_SIGNATURE.parameters.values())[1:])  # type: ignore[attr-defined]
