"""The adaptive-optics loop: turbulence -> mirror -> sensor -> reconstructor -> integrator.

Timing (``delay`` d, frames from an exposure to the mirror that corrects it). Step k:

1. the turbulence moves: phi_k = ``atmosphere.screen(k)`` (radians at the sensing wavelength);
2. the residual is rho_k = phi_k - ``dm.surface(c_k)``; its rms over the pupil (piston removed)
   is the step's residual, and every ``psf_every``-th residual is kept for the long-exposure PSF;
3. the sensor measures s_k = ``sensor.slopes(rho_k)`` (a slope the diffractive sensor cannot
   measure, a lenslet without a centroid at low flux, is taken as 0 and counted) and the reconstructor turns them into a
   correction Delta_k: commands as they are (a ``Linear`` with output="commands", e.g.
   ``Linear.from_interaction_matrix``), or a phase followed by ``dm.fit`` (any phase
   reconstructor: "reconstruct, then fit the mirror");
4. the integrator: c_{k+1} = leak c_k + gain Delta_{k+1-d}. With d = 2 the mirror seen at step
   k + 1 includes the slopes measured at step k - 1 (OOPAO's SCAO timing); d = 1 applies each
   measurement at the next frame; d = 0 applies it within the frame (c_k is updated before the
   residual of step 2 is taken, the lag-free reference).

In mode space (a mode the mirror makes and the sensor sees with unit gain) the loop's closed-loop
poles are the roots of z^D - leak z^(D-1) + gain = 0, D = max(d, 1): stable when all are inside
the unit circle (gain < 2 for d = 1, gain < 1 for d = 2 at leak 1). ``Loop`` warns outside that
range (the real loop's modes can have gains other than 1, so it is a warning, not an error).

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
import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np

from ._core import Geometry
from .adaptive import Adaptive
from .atmosphere import FrozenFlow
from .mirror import DeformableMirror, _same_geometry
from .sensor import ShackHartmann, _number

LOOP_MODES = ("closed", "open", "fitting")
#: Residual frames kept for the long-exposure PSF: one every this many steps (the mean PSF of
#: a subsample is unbiased; it bounds the memory and the FFTs).
DEFAULT_PSF_EVERY = 10
#: Zero padding of the PSF's FFT (2: Nyquist-sampled at the science wavelength).
DEFAULT_PSF_PAD = 2
#: Steps from which a run shows a progress bar by default.
PROGRESS_FROM_STEPS = 2000


def stable_gain(gain: float, leak: float, delay: int) -> bool:
    """Whether an integrator of ``gain`` and ``leak`` with ``delay`` frames is stable on a mode
    of unit optical gain (the roots of z^D - leak z^(D-1) + gain inside the unit circle).

    Parameters
    ----------
    gain : float
        Integrator gain.
    leak : float
        Leak factor, 0 < leak <= 1.
    delay : int
        Frames from the exposure to the correction (D = max(delay, 1)).

    Returns
    -------
    bool
        True when every closed-loop pole has modulus < 1.
    """
    d = max(int(delay), 1)
    poly = np.zeros(d + 1)
    poly[0], poly[1] = 1.0, -leak
    poly[d] += gain
    return bool(np.all(np.abs(np.roots(poly)) < 1.0))


def lattice_pupil(geometry: Geometry, oversample: int) -> np.ndarray:
    """The lattice samples a loop scores: inside the valid lenslets (Fried, Southwell) or the
    cells of the valid phase points (Hudgin), on ``ShackHartmann``'s lattice.

    Parameters
    ----------
    geometry : Geometry
        The sensor's geometry.
    oversample : int
        The sensor's samples per pitch.

    Returns
    -------
    numpy.ndarray
        Boolean (S, S), S = N oversample + 1.
    """
    n, q = geometry.n, oversample
    pupil = np.zeros((n * q + 1, n * q + 1), bool)
    if geometry.kind == "fried":
        cells, offset = geometry.slope_masks()[0], q // 2
    else:
        cells, offset = geometry.mask, 0
    for r, c in np.argwhere(cells):
        pupil[r * q + offset : r * q + offset + q + 1, c * q + offset : c * q + offset + q + 1] = True
    return pupil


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
    timing : dict
        Seconds spent per stage over the run.
    interrupted : bool
        Whether Ctrl-C ended the run early (the arrays hold the steps done).
    dropped_slopes : int
        Valid slopes the sensor could not measure (a lenslet without a centroid, diffractive
        sensor at low flux), taken as 0 over the run.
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
    timing: dict = field(default_factory=dict)
    interrupted: bool = False
    dropped_slopes: int = 0

    @property
    def steps(self) -> int:
        """Steps run."""
        return int(self.residual.size)

    @property
    def residual_nm(self) -> np.ndarray:
        """Residual rms per step, nanometres of optical path."""
        return self.residual * self.wavelength / (2 * np.pi) * 1e9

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
        sigma = self.residual * self.wavelength / _positive(wavelength, "wavelength")
        return np.exp(-(sigma**2))

    def psf(self, wavelength: float, skip: int = 0) -> np.ndarray:
        """The long-exposure PSF at a science wavelength, normalised so the diffraction-limited
        PSF's peak is 1 (its maximum is then the long-exposure Strehl).

        Parameters
        ----------
        wavelength : float
            Science wavelength, metres.
        skip : int
            Steps left out at the start (the loop's convergence).

        Returns
        -------
        numpy.ndarray
            (P, P), P = psf_pad x the pupil box's side, centred (numpy.fft.fftshift); pixel
            lambda / (psf_pad x box side) radians.

        Raises
        ------
        ValueError
            No kept residual at or after ``skip``.
        """
        scale = self.wavelength / _positive(wavelength, "wavelength")
        use = self.kept[self.kept_steps >= skip]
        if use.shape[0] == 0:
            raise ValueError(
                f"skip: no residual kept at or after step {skip} (kept every few steps up to {self.steps}): "
                "a smaller skip"
            )
        side = self.psf_pad * max(self.pupil_box.shape)
        amplitude = self.pupil_box.astype(float)
        peak = amplitude.sum() ** 2
        total = np.zeros((side, side))
        for frame in use:
            field_ = amplitude * np.exp(1j * scale * frame.astype(float))
            total += np.abs(np.fft.fft2(field_, s=(side, side))) ** 2
        return np.fft.fftshift(total / (use.shape[0] * peak))

    def long_exposure_strehl(self, wavelength: float, skip: int = 0) -> float:
        """The long-exposure Strehl at a science wavelength: the peak of ``psf``.

        Parameters
        ----------
        wavelength : float
            Science wavelength, metres.
        skip : int
            Steps left out at the start.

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
            Steps left out at the start.

        Returns
        -------
        float
            Nanometres of optical path.
        """
        return float(np.sqrt(np.mean(self.residual_nm[skip:] ** 2)))


class Loop:
    """A single-conjugate adaptive-optics loop with an integrator (module notes).

    Parameters
    ----------
    atmosphere : FrozenFlow
        The turbulence, on the sensor's lattice.
    sensor : ShackHartmann
        The wavefront sensor.
    reconstructor : Reconstructor
        Any wfrecon reconstructor of the sensor's geometry: phase out (followed by
        ``dm.fit``), or a ``Linear`` with output="commands".
    dm : DeformableMirror
        The mirror, of the sensor's geometry.
    gain : float
        Integrator gain, >= 0.
    leak : float
        Leak factor, 0 < leak <= 1 (1: a pure integrator).
    delay : int
        Frames from an exposure to the mirror that corrects it, >= 0.
    wavelength : float
        The sensing wavelength, metres (where r0 is given; phases are radians there).
    mode : {"closed", "open", "fitting"}
        Closed loop, open loop (mirror off) or the mirror's fit alone.
    pupil : array-like, optional
        Boolean (S, S) on the lattice: where the residual is scored (default
        ``lattice_pupil``).
    psf_every : int
        Keep every this many residuals for the long-exposure PSF.
    psf_pad : int
        Zero padding of the PSF's FFT.

    Raises
    ------
    ValueError
        A mirror, reconstructor or atmosphere of another geometry or lattice, a negative
        delay or gain, a leak out of range, or an unknown mode.
    TypeError
        Arguments of the wrong kind.

    Warns
    -----
    RuntimeWarning
        A gain outside the integrator's stable range for this delay and leak.
    """

    def __init__(
        self,
        atmosphere: FrozenFlow,
        sensor: ShackHartmann,
        reconstructor,
        dm: DeformableMirror,
        gain: float = 0.5,
        leak: float = 1.0,
        delay: int = 2,
        wavelength: float = 500e-9,
        *,
        mode: str = "closed",
        pupil=None,
        psf_every: int = DEFAULT_PSF_EVERY,
        psf_pad: int = DEFAULT_PSF_PAD,
    ):
        for name, value, kind in (
            ("atmosphere", atmosphere, FrozenFlow),
            ("sensor", sensor, ShackHartmann),
            ("dm", dm, DeformableMirror),
        ):
            if not isinstance(value, kind):
                raise TypeError(f"{name}: expected a wfrecon.{kind.__name__}, got {type(value).__name__}")
        if mode not in LOOP_MODES:
            raise ValueError(f"mode: expected one of {', '.join(map(repr, LOOP_MODES))}, got {mode!r}")
        dm._check_sensor(sensor)
        if atmosphere.sensor.lattice_size != sensor.lattice_size or atmosphere.pixel_scale != (
            sensor.geometry.pitch / sensor.oversample
        ):
            raise ValueError(
                f"atmosphere: made for a lattice of {atmosphere.sensor.lattice_size} samples of "
                f"{atmosphere.pixel_scale} m, the sensor's is {sensor.lattice_size} of "
                f"{sensor.geometry.pitch / sensor.oversample} m: make it with this sensor"
            )
        output = getattr(reconstructor, "output", "phase")
        rec_geometry = getattr(reconstructor, "geometry", None)
        if mode == "closed":
            if not isinstance(rec_geometry, Geometry) or not callable(getattr(reconstructor, "reconstruct", None)):
                raise TypeError(f"reconstructor: expected a wfrecon reconstructor, got {type(reconstructor).__name__}")
            if not _same_geometry(rec_geometry, sensor.geometry):
                raise ValueError(
                    f"reconstructor: made for {rec_geometry!r}, the sensor's geometry is {sensor.geometry!r}"
                )
        self.gain = _number(gain, "gain", "an integrator gain >= 0", minimum=0.0)
        self.leak = _number(leak, "leak", "a leak factor in (0, 1]", minimum=0.0, strict=True)
        if self.leak > 1:
            raise ValueError(f"leak: expected a leak factor in (0, 1], got {leak!r}")
        if isinstance(delay, bool) or not isinstance(delay, (int, np.integer)) or delay < 0:
            raise ValueError(f"delay: expected an integer >= 0 (frames from exposure to correction), got {delay!r}")
        self.delay = int(delay)
        self.wavelength = _positive(wavelength, "wavelength")
        for name, count in (("psf_every", psf_every), ("psf_pad", psf_pad)):
            if isinstance(count, bool) or not isinstance(count, (int, np.integer)) or count < 1:
                raise ValueError(f"{name}: expected an integer >= 1, got {count!r}")
        size = sensor.lattice_size
        if pupil is None:
            pupil = lattice_pupil(sensor.geometry, sensor.oversample)
        pupil = np.asarray(pupil)
        if pupil.shape != (size, size) or pupil.dtype != bool:
            raise ValueError(
                f"pupil: expected a boolean ({size}, {size}) lattice mask, got {pupil.dtype} {pupil.shape}"
            )
        if pupil.sum() < 2:
            raise ValueError("pupil: expected at least two lattice samples in the pupil")
        if mode == "closed" and not stable_gain(self.gain, self.leak, self.delay):
            warnings.warn(
                f"gain {self.gain} with delay {self.delay} and leak {self.leak} is outside the integrator's "
                "stable range (a closed-loop pole outside the unit circle): the loop will diverge",
                RuntimeWarning,
                stacklevel=2,
            )
        if mode == "closed" and isinstance(reconstructor, Adaptive) and reconstructor.interaction is None:
            raise ValueError(
                "reconstructor: an Adaptive reconstructor in closed loop needs interaction= (its tracker reads "
                "pseudo-open-loop slopes, s + IM c: the residual's slopes are not the turbulence's)"
            )
        self.atmosphere, self.sensor, self.reconstructor, self.dm = atmosphere, sensor, reconstructor, dm
        self.mode, self.output = mode, output
        self.pupil = pupil
        self.psf_every, self.psf_pad = int(psf_every), int(psf_pad)

    def run(self, steps: int, *, telemetry: bool = False, progress: bool | None = None) -> LoopResult:
        """Run the loop from a flat mirror.

        Parameters
        ----------
        steps : int
            Frames, at most the atmosphere's ``steps``.
        telemetry : bool
            Keep the slopes and commands of every step.
        progress : bool, optional
            Show a progress bar (default: from ``PROGRESS_FROM_STEPS`` steps).

        Returns
        -------
        LoopResult
            Residuals, Strehl and PSF methods, telemetry; on Ctrl-C the steps done, with
            ``interrupted`` set.

        Raises
        ------
        ValueError
            More steps than the atmosphere covers.
        """
        if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
            raise ValueError(f"steps: expected an integer >= 1, got {steps!r}")
        if steps > self.atmosphere.steps:
            raise ValueError(
                f"steps: {steps} frames, but the atmosphere covers {self.atmosphere.steps} "
                f"(make the FrozenFlow with steps={steps} or more)"
            )
        g, dm, sensor, rec = self.sensor.geometry, self.dm, self.sensor, self.reconstructor
        valid, q, size = g.mask, sensor.oversample, sensor.lattice_size
        rows, cols = np.nonzero(self.pupil)
        box = (slice(rows.min(), rows.max() + 1), slice(cols.min(), cols.max() + 1))
        pupil_box = self.pupil[box]
        residual, turbulence = np.empty(steps), np.empty(steps)
        kept_steps = np.arange(0, steps, self.psf_every)
        kept = np.empty((kept_steps.size, *pupil_box.shape), np.float32)
        slopes = np.empty((steps, g.n_slopes)) if telemetry else None
        commands_log = np.empty((steps, int(valid.sum()))) if telemetry else None
        # Commands are kept zero outside the mask (what the mirror ignores) and returned NaN there.
        commands = np.zeros(g.phase_shape)
        correction = np.empty(g.phase_shape)
        pending: collections.deque = collections.deque()
        timing = dict.fromkeys(("turbulence", "mirror", "sensing", "reconstruction", "scoring"), 0.0)
        screen, rho = np.empty((size, size)), np.empty((size, size))
        pupil_weights = self.pupil.astype(float)
        weights = pupil_weights.ravel()  # the piston-removed rms as two dot products (open loop)
        weighted, count = np.empty(weights.size), float(weights.sum())
        # The geometric sensor is linear: one sparse product per frame (sensor.slope_matrix).
        linear_sensor = sensor.slope_matrix() if sensor.optics == "geometric" else None
        mask_x, mask_y = g.slope_masks()
        rng = sensor._rng

        dropped = [0]

        def sense(rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            if linear_sensor is None:
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # counted in dropped_slopes instead
                    sx, sy = sensor.slopes(rho)
                # A lenslet without a centroid (too few photons) measures nothing: 0, as a real
                # controller holds it, and counted.
                bad_x, bad_y = ~np.isfinite(sx), ~np.isfinite(sy)
                dropped[0] += int(np.count_nonzero(bad_x & mask_x) + np.count_nonzero(bad_y & mask_y))
                sx[bad_x], sy[bad_y] = 0.0, 0.0
                return sx, sy
            v = linear_sensor @ rho.ravel()
            if sensor.noise > 0:
                v += sensor.noise * rng.standard_normal(v.size)
            return g.split_slopes(v)

        def rms(values: np.ndarray) -> float:
            flat = values.ravel()
            np.multiply(flat, weights, out=weighted)
            mean = float(weights @ flat) / count
            return math.sqrt(max(float(weighted @ flat) / count - mean * mean, 0.0))

        show = steps >= PROGRESS_FROM_STEPS if progress is None else bool(progress)
        bar = None
        if show:
            from tqdm import tqdm

            bar = tqdm(total=steps, desc=f"loop ({self.mode})", unit="step", mininterval=0.5)
        done = 0
        interrupted = False
        clock = time.perf_counter
        try:
            for k in range(steps):
                t0 = clock()
                phi = self.atmosphere.screen(k, out=screen)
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
                    scores = dm._residual(commands, q, phi, pupil_weights, rho)
                t2 = clock()
                timing["mirror"] += t2 - t1
                if self.mode == "closed" or telemetry:
                    sx, sy = sense(rho)
                    if telemetry:
                        slopes[k] = g.stack_slopes(sx, sy)  # type: ignore[index]
                t3 = clock()
                timing["sensing"] += t3 - t2
                if self.mode == "closed":
                    engine = rec
                    if isinstance(rec, Adaptive):  # its tracker sees the turbulence: s + IM c
                        im = rec.interaction
                        assert im is not None  # checked in __init__
                        rec.observe(*g.split_slopes(g.stack_slopes(sx, sy) + im @ commands[valid]))
                        engine = rec.current
                    if self.output == "commands":
                        engine.reconstruct(sx, sy, out=correction)
                    else:
                        correction = dm.fit(engine.reconstruct(sx, sy), sensor, self.pupil)
                    correction[~valid] = 0.0
                    pending.append(correction.copy())
                    if self.delay == 0:
                        commands = self.leak * commands + self.gain * pending.popleft()
                        scores = dm._residual(commands, q, phi, pupil_weights, rho)
                t4 = clock()
                timing["reconstruction"] += t4 - t3
                residual[k], turbulence[k] = scores
                if k % self.psf_every == 0:
                    kept[k // self.psf_every] = rho[box]
                if self.mode == "closed" and self.delay >= 1 and len(pending) == self.delay:
                    commands = self.leak * commands + self.gain * pending.popleft()
                timing["scoring"] += clock() - t4
                done = k + 1
                if bar is not None:
                    bar.update(1)
        except KeyboardInterrupt:
            interrupted = True
            warnings.warn(
                f"loop interrupted after {done} of {steps} steps: returning those", RuntimeWarning, stacklevel=2
            )
        finally:
            if bar is not None:
                bar.close()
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
            timing=timing,
            interrupted=interrupted,
            dropped_slopes=dropped[0],
        )


def _positive(value, name: str) -> float:
    return _number(value, name, "a positive finite wavelength in metres", minimum=0.0, strict=True)
