"""The loop over many sensors and mirrors: turbulence -> mirrors -> every guide star's sensor ->
tomography -> fit -> every mirror, scored in any number of science directions.

Step k (``delay`` d frames from an exposure to the mirrors that correct it):

1. each sensor g sees phi_g = ``atmosphere.screen(k, source=g's star)`` (through the cone for a
   laser star) minus the mirrors' phase along its light, A_g c (``mirror_matrix``: each mirror's
   surface at the footprint of g's lattice on its conjugation altitude; radians at the
   tomography's wavelength scaled to g's);
2. it measures s_g (its noise included);
3. pseudo-open-loop control (``control="polc"``, the default): the tomography is given the slopes
   the turbulence alone would give, s_g + G_g A_g c (G_g the sensor's geometric model, so for a
   geometric sensor this is exact up to the noise), estimates the layers and fits the mirrors:
   Delta_j = ``tomography.reconstruct(s_j + IM c_j)`` from the exposure j with the commands c_j on the
   mirrors; the error is Delta_j - c_j (what the turbulence needs beyond what the mirrors held during
   that exposure) and it is integrated d frames later: c_{k+1} = c_k + gain (Delta_j - c_j), j =
   k + 1 - d (Ellerbroek & Vogel 2003; MAOS's form: its error is the reconstruction minus the
   commands the pseudo-open-loop slopes were made with). A minimum-variance tomography needs the
   open-loop slopes: its prior is the turbulence's, not a residual's. With R IM = I on the mirrors'
   modes this is an integrator of delay d on the residual (stable for gain < 1 at d = 2); at d = 0 it
   is c = (1 - gain) c + gain Delta. (wfrecon's single-conjugate ``Loop`` uses (1 - gain) c_k + gain
   Delta_j instead, the same at d <= 1 and a slower low-pass at d = 2; on MAOS's NGS SCAO case this
   form took the total residual from 115.6 to 113.3 nm, measured before the prior's fix that took it
   to 99.) ``control="integrator"`` integrates the estimate from
   the closed-loop slopes, c_{k+1} = c_k + gain Delta(s_j).
   Split tomography (``natural=``: MAOS's "ad hoc split"): the tomography is the laser stars' alone; its
   Delta_j is cleared of the low-order modes (``LowOrder.remove``: tip/tilt, focus if a natural star
   measures it, plate scale with two mirrors or more) before the update above, and the natural stars'
   closed-loop measurements m_j (the turbulence's low orders minus the mirrors', along each star)
   drive the modes' amplitudes a by their own integrator, a_{k+1} = a_k + ``low_order_gain``
   ``LowOrder.estimate``(m_j), at the same delay. The mirrors hold c + Psi a; the laser stars' pseudo-
   open-loop slopes are made with all of it.
4. in each science direction the residual is the turbulence seen there minus the mirrors' phase
   along it, over the telescope's pupil: its rms with the piston removed, and with tip/tilt removed
   too ("high order": what laser stars alone can correct).

Timing as in ``wfrecon.Loop``: d = 2 applies the slopes measured at step k at step k + 2.
Divergence: a step whose science residual is not finite or exceeds ``DIVERGENCE_FACTOR`` x the
turbulence's ends the run with a warning; the result holds the steps done.
"""

from __future__ import annotations

import collections
import math
import time
import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..atmosphere.frozen_flow import FrozenFlow
from ..reconstruction.low_order import LowOrder
from ..reconstruction.tomography import Tomography, geometric_model, lattice_points, mirrors_matrix
from ..system import validation
from ..system.source import Source
from .runs import (
    DEFAULT_PSF_EVERY,
    DEFAULT_PSF_PAD,
    DIVERGENCE_FACTOR,
    long_exposure_psf,
    progress_bar,
    warn_interrupted,
)
from .stability import CONTROLS


@dataclass
class TomographyResult:
    """What a ``TomographicLoop`` run gives.

    Parameters
    ----------
    residual : numpy.ndarray
        (steps, n_science) piston-removed residual rms, radians at ``wavelength``.
    residual_ho : numpy.ndarray
        (steps, n_science) the same with tip/tilt removed too.
    turbulence : numpy.ndarray
        (steps, n_science) the turbulence's piston-removed rms.
    science : tuple of Source
        The science directions.
    wavelength : float
        Metres.
    timing : dict
        Seconds spent per stage.
    diverged : int or None
        The step at which the run stopped, if it diverged.
    interrupted : bool
        Whether Ctrl-C ended it.
    kept : numpy.ndarray or None
        Residual phases kept for the PSF, (n_science, K, rows, cols) float32 over the pupil's box,
        radians at ``wavelength``.
    kept_steps : numpy.ndarray or None
        Their step indices.
    pupil_box : numpy.ndarray or None
        Boolean (rows, cols): the pupil inside its bounding box.
    psf_pad : int
        Zero padding of the PSF's FFT.
    """

    residual: np.ndarray
    residual_ho: np.ndarray
    turbulence: np.ndarray
    science: tuple
    wavelength: float
    timing: dict = field(default_factory=dict)
    diverged: int | None = None
    interrupted: bool = False
    kept: np.ndarray | None = None
    kept_steps: np.ndarray | None = None
    pupil_box: np.ndarray | None = None
    psf_pad: int = DEFAULT_PSF_PAD

    @property
    def residual_nm(self) -> np.ndarray:
        """(steps, n_science) residual rms, nm of optical path."""
        return self.residual * self.wavelength * 1e9 / (2 * math.pi)

    @property
    def residual_ho_nm(self) -> np.ndarray:
        """(steps, n_science) high-order (tip/tilt removed) residual rms, nm."""
        return self.residual_ho * self.wavelength * 1e9 / (2 * math.pi)

    def mean_residual_nm(self, skip: int = 0, *, high_order: bool = False) -> np.ndarray:
        """The residual's rms over steps ``skip`` onwards per science direction, nm
        (sqrt of the mean of the squares, as MAOS's "Mean").

        Parameters
        ----------
        skip : int
            Steps left out at the start (the loop converging), 0 <= skip < steps.
        high_order : bool
            Tip/tilt removed.

        Returns
        -------
        numpy.ndarray
            (n_science,) nm.
        """
        skip = validation.integer(skip, "skip", 0, self.residual.shape[0] - 1, what="steps left out")
        r = (self.residual_ho_nm if high_order else self.residual_nm)[skip:]
        return np.sqrt(np.mean(r**2, axis=0))

    def psf(self, wavelength: float, skip: int = 0, direction: int = 0) -> np.ndarray:
        """The long-exposure PSF in one science direction at a science wavelength, normalised so
        the diffraction-limited PSF's peak is 1 (its maximum is the long-exposure Strehl; as
        ``LoopResult.psf``).

        Parameters
        ----------
        wavelength : float
            Science wavelength, metres.
        skip : int
            Steps left out at the start (the loop's convergence), 0 <= skip < steps.
        direction : int
            Index into ``science``.

        Returns
        -------
        numpy.ndarray
            (P, P) centred, P = psf_pad x the pupil box's side; pixel lambda / (psf_pad x box side).

        Raises
        ------
        ValueError
            A skip or direction out of range, or no residual kept at or after ``skip``.
        """
        wavelength = validation.positive(wavelength, "wavelength", "metres")
        skip = validation.integer(skip, "skip", 0, self.residual.shape[0] - 1, what="steps left out")
        direction = validation.integer(direction, "direction", 0, len(self.science) - 1, what="a science direction")
        if self.kept is None or self.kept_steps is None or self.pupil_box is None:
            raise ValueError("psf: this result kept no residual phases")
        use = self.kept[direction][self.kept_steps >= skip]
        if use.shape[0] == 0:
            raise ValueError(f"skip: no residual kept at or after step {skip}: a smaller skip")
        return long_exposure_psf(use, self.pupil_box, self.psf_pad, self.wavelength / wavelength)

    def long_exposure_strehl(self, wavelength: float, skip: int = 0) -> np.ndarray:
        """The long-exposure Strehl per science direction: the peak of each ``psf``.

        Parameters
        ----------
        wavelength : float
            Science wavelength, metres.
        skip : int
            Steps left out at the start.

        Returns
        -------
        numpy.ndarray
            (n_science,), in (0, 1].
        """
        return np.array([self.psf(wavelength, skip, j).max() for j in range(len(self.science))])

    def strehl(self, wavelength: float, skip: int = 0, *, high_order: bool = False) -> np.ndarray:
        """Maréchal's Strehl per direction, exp(-sigma²) with sigma the mean residual at ``wavelength``.

        Parameters
        ----------
        wavelength : float
            Metres.
        skip : int
            Steps left out at the start.
        high_order : bool
            Tip/tilt removed.

        Returns
        -------
        numpy.ndarray
            (n_science,).
        """
        wavelength = validation.positive(wavelength, "wavelength", "metres")
        sigma = self.mean_residual_nm(skip, high_order=high_order) * 1e-9 * 2 * math.pi / wavelength
        return np.exp(-(sigma**2))


class TomographicLoop:
    """A loop over many sensors and mirrors (module notes); ``wfrecon.Loop`` makes one when given
    a list of sensors, a ``Tomography`` and a list of mirrors.

    Parameters
    ----------
    atmosphere : FrozenFlow
        The turbulence, on the sensors' lattice, with a ``field`` covering every guide star and
        science direction, at the tomography's wavelength.
    sensors : sequence of ShackHartmann
        The tomography's sensors (the same objects).
    tomography : Tomography
        Made with ``mirrors``.
    mirrors : sequence of DeformableMirror
        The tomography's mirrors (the same objects).
    gain : float
        Loop gain, in (0, 1] for polc.
    delay : int
        Frames from an exposure to the mirrors that correct it, >= 0.
    science : sequence of Source, optional
        Where the residual is scored (default on axis).
    control : {"polc", "integrator"}
        The control law (module notes).
    natural : sequence of TipTiltSensor, optional
        Split tomography (module notes): the natural stars' sensors, not the tomography's, that
        drive the low-order modes (``LowOrder``: tip/tilt, focus if one measures it, plate scale
        with two mirrors or more); the tomography's output is then cleared of those modes.
    low_order_gain : float, optional
        The low-order integrator's gain (default ``gain``).
    psf_every : int
        Keep every this many science residuals for the long-exposure PSF.
    psf_pad : int
        Zero padding of the PSF's FFT (2: Nyquist at the science wavelength).

    Raises
    ------
    ValueError
        Sensors or mirrors that are not the tomography's, an atmosphere of another lattice or
        wavelength, a gain or delay out of range.
    TypeError
        Arguments of the wrong kind.
    """

    def __init__(self, atmosphere, sensors, tomography, mirrors, gain: float = 0.5, delay: int = 2, *,
                 science=None, control: str = "polc", natural=None, low_order_gain: float | None = None,
                 psf_every: int = DEFAULT_PSF_EVERY, psf_pad: int = DEFAULT_PSF_PAD):  # fmt: skip
        if not isinstance(atmosphere, FrozenFlow):
            raise TypeError(f"atmosphere: expected a wfrecon.FrozenFlow, got {type(atmosphere).__name__}")
        if not isinstance(tomography, Tomography):
            raise TypeError(f"tomography: expected a wfrecon.Tomography, got {type(tomography).__name__}")
        sensors, mirrors = tuple(sensors), tuple(mirrors)
        if len(sensors) != len(tomography.sensors) or any(
            a is not b for a, b in zip(sensors, tomography.sensors, strict=True)
        ):
            raise ValueError("sensors: expected the tomography's own sensors, in its order")
        if (
            not mirrors
            or len(mirrors) != len(tomography.mirrors)
            or any(a is not b for a, b in zip(mirrors, tomography.mirrors, strict=True))
        ):
            raise ValueError("mirrors: expected the tomography's own mirrors (make it with them), in its order")
        for k, s in enumerate(sensors):
            if not atmosphere.telescope.same_lattice(s.telescope):
                raise ValueError(f"sensors[{k}]: its lattice is not the atmosphere's (make the FrozenFlow with it)")
        if not math.isclose(atmosphere.wavelength, tomography.wavelength, rel_tol=1e-12):
            raise ValueError(
                f"atmosphere: its phases are radians at {atmosphere.wavelength * 1e9:g} nm, the tomography's at "
                f"{tomography.wavelength * 1e9:g} nm: give them the same wavelength"
            )
        self.control = validation.choice(control, "control", CONTROLS)
        self.psf_every = validation.integer(psf_every, "psf_every", 1, what="steps")
        self.psf_pad = validation.integer(psf_pad, "psf_pad", 1)
        self.gain = validation.number(gain, "gain", "a loop gain", minimum=0.0, strict=True,
                                      maximum=1.0 if self.control == "polc" else 2.0)  # fmt: skip
        self.delay = validation.integer(delay, "delay", 0, what="frames from exposure to correction")
        self.science = (Source(),) if science is None else tuple(science)
        for k, s in enumerate(self.science):
            if not isinstance(s, Source):
                raise TypeError(f"science[{k}]: expected a wfrecon.Source, got {type(s).__name__}")
            if math.hypot(*s.direction) > atmosphere.field * (1 + 1e-12):
                raise ValueError(
                    f"science[{k}]: {s.direction} arcsec is outside the atmosphere's field of {atmosphere.field:g} "
                    "arcsec (make the FrozenFlow with field=)"
                )
        for k, s in enumerate(sensors):
            if math.hypot(*s.source.direction) > atmosphere.field * (1 + 1e-12):
                raise ValueError(f"sensors[{k}]: its star is outside the atmosphere's field of {atmosphere.field:g}\"")
        self.natural = () if natural is None else tuple(natural)
        for k, s in enumerate(self.natural):
            if any(s is t for t in sensors):
                raise ValueError(f"natural[{k}]: already one of the tomography's sensors (split: the high orders from "
                                 "the tomography's, the low orders from these)")  # fmt: skip
            if not atmosphere.telescope.same_lattice(s.telescope):
                raise ValueError(f"natural[{k}]: its lattice is not the atmosphere's (make the FrozenFlow with it)")
            if math.hypot(*s.source.direction) > atmosphere.field * (1 + 1e-12):
                raise ValueError(f"natural[{k}]: its star is outside the atmosphere's field of {atmosphere.field:g}\"")
        self.low_order = LowOrder(self.natural, tomography) if self.natural else None
        self.low_order_gain = self.gain if low_order_gain is None else validation.number(
            low_order_gain, "low_order_gain", "a loop gain", minimum=0.0, strict=True, maximum=2.0
        )  # fmt: skip
        self.atmosphere, self.sensors, self.tomography, self.mirrors = atmosphere, sensors, tomography, mirrors
        xs, ys = lattice_points(sensors[0].telescope)
        # The mirrors along each sensor's light (radians at the sensor's wavelength per command)
        # and its interaction matrix G A; along each science direction (at the atmosphere's).
        self._seen = []
        self._im = []
        for s in sensors:
            a = mirrors_matrix(mirrors, s.source, xs, ys) * (tomography.wavelength / s.source.wavelength)
            self._seen.append(a)
            self._im.append(sp.csr_array(sp.csr_array(geometric_model(s).slope_matrix()) @ a))
        self._natural_seen = [] if self.low_order is None else self.low_order.seen
        self._science = [mirrors_matrix(mirrors, s, xs, ys) for s in self.science]
        pupil = sensors[0].telescope.pupil
        self._pupil = np.flatnonzero(pupil.ravel())
        yy, xx = np.nonzero(pupil)
        basis = np.column_stack([np.ones(xx.size), xx, yy])
        self._tilt = (basis, np.linalg.pinv(basis))
        self.n_commands = sum(m.n_actuators for m in mirrors)

    def run(self, steps: int, *, progress: bool | None = None) -> TomographyResult:
        """Run from flat mirrors.

        Parameters
        ----------
        steps : int
            Frames, at most the atmosphere's.
        progress : bool, optional
            Show a progress bar (default from ``PROGRESS_FROM_STEPS`` steps).

        Returns
        -------
        TomographyResult
            The steps done (all, unless it diverged or was interrupted: then a RuntimeWarning).

        Raises
        ------
        ValueError
            More steps than the atmosphere covers.
        """
        steps = validation.integer(steps, "steps", 1, what="frames")
        if steps > self.atmosphere.steps:
            raise ValueError(
                f"steps: {steps} frames, but the atmosphere covers {self.atmosphere.steps} (make the FrozenFlow with "
                f"steps={steps} or more)"
            )
        self.tomography.reset()  # method="cg" starts cold: a run does not depend on the one before
        n_sci = len(self.science)
        residual, residual_ho, turbulence = (np.empty((steps, n_sci)) for _ in range(3))
        pupil = self.sensors[0].telescope.pupil
        rows, cols = np.nonzero(pupil)
        box = (slice(rows.min(), rows.max() + 1), slice(cols.min(), cols.max() + 1))
        kept_steps = np.arange(0, steps, self.psf_every)
        kept = np.empty((n_sci, kept_steps.size, *pupil[box].shape), np.float32)
        high = np.zeros(self.n_commands)  # the tomography's commands (all of them without split)
        low = np.zeros(0 if self.low_order is None else len(self.low_order.names))  # split: the modes' amplitudes
        commands = high.copy()
        pending: collections.deque = collections.deque()
        polc = self.control == "polc"
        timing = dict.fromkeys(("turbulence", "sensing", "tomography", "scoring"), 0.0)
        basis, pinv = self._tilt
        size = self.sensors[0].lattice_size
        bar = progress_bar(steps, progress, "tomographic loop")
        done, diverged, interrupted = 0, None, False
        clock = time.perf_counter

        def scores(values: np.ndarray) -> tuple[float, float]:
            e = values[self._pupil]
            e = e - e.mean()
            ho = e - basis @ (pinv @ e)
            return math.sqrt(float(np.mean(e * e))), math.sqrt(float(np.mean(ho * ho)))

        try:
            for k in range(steps):
                t0 = clock()
                slopes = []
                screens = [self.atmosphere.screen(k, source=s.source).ravel() for s in self.sensors]
                natural = [self.atmosphere.screen(k, source=s.source).ravel() for s in self.natural]
                t1 = clock()
                for s, phi, seen, im in zip(self.sensors, screens, self._seen, self._im, strict=True):
                    v = s.measure((phi - seen @ commands).reshape(size, size))
                    v[~np.isfinite(v)] = 0.0
                    slopes.append(v + im @ commands if polc else v)
                measured = [
                    s.measure((phi - seen @ commands).reshape(size, size))
                    for s, phi, seen in zip(self.natural, natural, self._natural_seen, strict=True)
                ]
                t2 = clock()
                delta = np.concatenate(
                    [c[m.geometry.mask] for m, c in zip(self.mirrors, self.tomography.reconstruct(slopes), strict=True)]
                )
                modes = low
                if self.low_order is not None:
                    delta = self.low_order.remove(delta)
                    modes = self.low_order.estimate([np.nan_to_num(v) for v in measured])
                pending.append((delta, high, modes))  # with the commands of its exposure
                if self.delay == 0:
                    delta, exposed, modes = pending.popleft()
                    high, low = self._update(high, low, delta, exposed, modes, polc)
                    commands = self._total(high, low)
                t3 = clock()
                for j, (src, seen) in enumerate(zip(self.science, self._science, strict=True)):
                    phi = self.atmosphere.screen(k, source=src).ravel()
                    rho = phi - seen @ commands
                    residual[k, j], residual_ho[k, j] = scores(rho)
                    turbulence[k, j] = scores(phi)[0]
                    if k % self.psf_every == 0:
                        kept[j, k // self.psf_every] = rho.reshape(size, size)[box]
                done = k + 1
                worst = residual[k] / np.maximum(turbulence[k], 1e-300)
                if not (np.all(np.isfinite(residual[k])) and worst.max() <= DIVERGENCE_FACTOR):
                    diverged = k
                    break
                if self.delay >= 1 and len(pending) == self.delay:
                    delta, exposed, modes = pending.popleft()
                    high, low = self._update(high, low, delta, exposed, modes, polc)
                    commands = self._total(high, low)
                timing["turbulence"] += t1 - t0
                timing["sensing"] += t2 - t1
                timing["tomography"] += t3 - t2
                timing["scoring"] += clock() - t3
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
                f"loop diverged at step {diverged} of {steps}: a science residual above {DIVERGENCE_FACTOR:g} x the "
                f"turbulence's, or not finite; returning the {done} steps done (a lower gain)",
                RuntimeWarning,
                stacklevel=2,
            )
        n_kept = int(np.count_nonzero(kept_steps < done))
        return TomographyResult(residual[:done], residual_ho[:done], turbulence[:done], self.science,
                                self.tomography.wavelength, timing, diverged, interrupted, kept[:, :n_kept],
                                kept_steps[:n_kept], pupil[box], self.psf_pad)  # fmt: skip

    def _update(self, high: np.ndarray, low: np.ndarray, delta: np.ndarray, exposed: np.ndarray, modes: np.ndarray,
                polc: bool) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
        """The tomography's commands and the low-order amplitudes after integrating one
        reconstruction (module notes): ``exposed`` are the tomography's commands of its exposure,
        ``modes`` the low-order residual the natural stars measured then (split only)."""
        high = high + self.gain * (delta - exposed) if polc else high + self.gain * delta
        if self.low_order is not None:
            low = low + self.low_order_gain * modes
        return high, low

    def _total(self, high: np.ndarray, low: np.ndarray) -> np.ndarray:
        """The mirrors' commands: the tomography's plus the low-order modes (split)."""
        return high if self.low_order is None else high + self.low_order.modes @ low

    def __repr__(self) -> str:
        return (
            f"TomographicLoop({len(self.sensors)} sensors, {len(self.mirrors)} mirrors, {len(self.science)} science "
            f"directions, gain={self.gain}, delay={self.delay}, control={self.control!r})"
        )
