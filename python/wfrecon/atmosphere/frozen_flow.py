"""Moving turbulence: von Kármán layers carried across the aperture by the wind (frozen flow).

Model. Each layer l is a von Kármán screen of Fried parameter r0_l = r0 f_l^(-3/5) (the layer's
fraction f_l of the integrated r0^(-5/3); the fractions sum to 1, so the layers' sum has the
given r0) and outer scale L0, moving at v_l m/s towards direction θ_l (radians from +x
towards +y: θ = 0 moves the turbulence towards higher columns). At step k (time k / rate) the
phase at lattice point x is the layer's screen at x - v_l k / rate.

Screens. One screen per layer is drawn at construction (``screens.von_karman``, subharmonics on)
on the sensor's lattice spacing h / q, large enough that the window of the aperture stays inside
it for ``steps`` frames: the phase never wraps or repeats within a run (a step past ``steps``
is refused). Screens of side below 4 x the aperture are synthesised with the validated padding
(pad 2, structure function within 3 % up to half the screen); larger ones with pad 1, whose
shortfall shows only at lags approaching the screen's side, far beyond the aperture.

Sub-pixel motion: bilinear interpolation between the four samples around the shifted window
(a translation: the same four weights for every point, so a step is four scaled slices).
Interpolation averages neighbours: half-way between samples on both axes (the worst case; on
the samples nothing changes) the structure function is that of the four-point average,
D'(r) = -1/2 sum_ij w_i w_j D(|p_i - p_j|) (w = +-1/4 at the corners around each end), 7 % below
von Kármán's at 4 samples and 3 % at 8 (a lenslet at oversample 8), 1.3 % at 16. The tests check
moved screens against D' and screens on whole samples against D.

Altitude and sources. A layer has an altitude h (metres); what a source sees of it is its
screen sampled at c x + h theta (``wfrecon.system.Source``: theta its direction, c = 1 - h / H
the cone of a source at a finite altitude H, 1 for a natural star), in radians at the
atmosphere's ``wavelength`` times wavelength / the source's. ``screen(k)`` is the on-axis view
at the atmosphere's wavelength (the layers' sum, every altitude alike). Each layer's screen is
drawn large enough for the window of every direction within ``field`` arcsec of the axis
(h x field on each side, in samples) over the run: a source outside it is refused. A source that
needs no compression is a translation (the four slices above); a cone, a separable bilinear
resampling (the rows' and the columns' weights, the lattice scaled by c about its centre).

Changing seeing (``SeeingWalk``): r0 follows a log-normal random walk, ln r0 an Ornstein-
Uhlenbeck process about ln of the median with correlation time τ, reflected into [low, high].
A von Kármán screen of Fried parameter r0 is the r0 = 1 m screen times r0^(-5/6) (its PSD is
proportional to r0^(-5/3) at a fixed L0), so a FrozenFlow with a seeing series draws its
screens once at its ``r0`` and scales step k's phase by (r0 / r0_k)^(5/6): at every step the
statistics are von Kármán at r0_k, the flow's shape unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from ..system import validation
from ..system.source import ARCSEC, DEFAULT_WAVELENGTH, Source
from ..system.telescope import Telescope
from .screens import turbulence_scales, von_karman

#: Frames a FrozenFlow covers when none are given (1 s at 1 kHz).
DEFAULT_FLOW_STEPS = 1000
#: SeeingWalk's defaults: the range r0 wanders over (metres) and its correlation time (s).
SEEING_LOW, SEEING_HIGH, SEEING_TIME = 0.08, 0.20, 2.0

#: Largest screen side (samples) a layer may need: beyond it the wind times the run is more
#: than the memory a screen should take (4096² float64 = 134 MB per layer, ~1 GB to make).
MAX_SCREEN_SIDE = 4096


def screen_side(lattice_size: int, pixel_scale: float, speed: float, rate: float, steps: int) -> int:
    """Samples per side of the screen a layer of wind ``speed`` (m/s) needs for ``steps``
    frames at ``rate`` Hz over a lattice of ``lattice_size`` samples of ``pixel_scale`` metres
    (the window's travel, rounded up, and two samples for the interpolation): what FrozenFlow
    draws, and what a study checks against ``MAX_SCREEN_SIDE`` before it starts.

    Parameters
    ----------
    lattice_size : int
        The sensor's lattice, samples per side.
    pixel_scale : float
        Metres per sample.
    speed : float
        Wind speed, m/s.
    rate : float
        Frame rate, Hz.
    steps : int
        Frames.

    Returns
    -------
    int
        Samples per side.
    """
    travel = speed / rate / pixel_scale * (steps - 1)
    return int(lattice_size + math.ceil(travel) + 2)


class SeeingWalk:
    """A Fried parameter that changes with time: ln r0 an Ornstein-Uhlenbeck process about
    ln sqrt(low high) (the median), stationary standard deviation ln(high / low) / 4 (so that
    ±2σ spans the range), correlation time ``tau``, reflected into [low, high] (module notes).

    Parameters
    ----------
    low, high : float
        The range of r0, metres, 0 < low < high.
    tau : float
        Correlation time of ln r0, seconds.
    rng : int, numpy.random.Generator or None
        Seed or generator.
    start : float, optional
        r0 at step 0, metres (default the median).

    Raises
    ------
    ValueError
        A range or time out of bounds.
    """

    def __init__(self, low=SEEING_LOW, high=SEEING_HIGH, tau=SEEING_TIME, rng=None, *, start=None):
        low = validation.positive(low, "low", "a Fried parameter in metres")
        high = validation.positive(high, "high", "a Fried parameter in metres, above low")
        if not high > low:
            raise ValueError(f"high: expected a Fried parameter above low = {low} m, got {high}")
        self.low, self.high = low, high
        self.tau = validation.positive(tau, "tau", "a correlation time in seconds")
        self.median = math.sqrt(low * high)
        self.start = self.median if start is None else validation.positive(start, "start", "r0 at step 0 in metres")
        if not low <= self.start <= high:
            raise ValueError(f"start: expected r0 in [{low}, {high}] m, got {self.start}")
        self._rng = validation.generator(rng)

    def __repr__(self) -> str:
        return f"SeeingWalk(low={self.low}, high={self.high}, tau={self.tau})"

    def sample(self, steps: int, rate: float) -> np.ndarray:
        """r0 at each of ``steps`` frames at ``rate`` Hz (the exact OU update between frames).

        Parameters
        ----------
        steps : int
            Frames.
        rate : float
            Frames per second (Hz).

        Returns
        -------
        numpy.ndarray
            (steps,) r0 in metres, within [low, high].
        """
        steps = validation.integer(steps, "steps", 0, what="frames")
        rate = validation.positive(rate, "rate", "a frame rate in Hz")
        lo, hi, mu = math.log(self.low), math.log(self.high), math.log(self.median)
        sigma = (hi - lo) / 4
        a = math.exp(-1.0 / (rate * self.tau))
        kicks = sigma * math.sqrt(1 - a * a) * self._rng.standard_normal(steps)
        out = np.empty(steps)
        x = math.log(self.start)
        width = hi - lo
        for k in range(steps):
            out[k] = x
            x = mu + a * (x - mu) + kicks[k]
            if not lo <= x <= hi:  # reflect: fold onto a period of 2 (hi - lo), then mirror
                t = (x - lo) % (2 * width)
                x = lo + (t if t <= width else 2 * width - t)
        return np.exp(out)


class FrozenFlow:
    """Frozen-flow turbulence on a telescope's lattice (module notes).

    Parameters
    ----------
    sensor : Sensor or Telescope
        The lattice the screens are on: a sensor's telescope (its pitch in metres), or a
        ``wfrecon.Telescope``.
    r0 : float
        Fried parameter of all the layers together, metres, at ``wavelength``.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).
    layers : sequence of tuples
        Per layer (fraction, speed, direction) or (fraction, speed, direction, altitude):
        fraction of r0^(-5/3) (the fractions sum to 1), wind speed (m/s), direction (radians from
        +x towards +y), altitude (metres above the telescope, default 0).
    rate : float
        Frames per second (Hz).
    rng : int, numpy.random.Generator or None
        Seed or generator of the screens.
    steps : int
        Frames the run may last (steps 0 .. steps - 1).
    seeing : SeeingWalk or array-like, optional
        r0 changing with time: a SeeingWalk (sampled at ``rate`` for ``steps`` frames) or the
        r0 of each step (metres, at least ``steps`` of them); the screens are drawn at ``r0``
        and scaled per step (module notes). ``r0_at(step)`` reads it back.
    wavelength : float
        Where r0 is given and the phases are in radians, metres.
    field : float
        Radius of the field every source may be in, arcsec (0: on axis only).

    Raises
    ------
    ValueError
        Parameters out of range, fractions that do not sum to 1, a seeing series too short or
        not positive, or a wind (or a field at altitude) that would need a screen larger than
        ``MAX_SCREEN_SIDE`` samples for ``steps`` frames.
    """

    def __init__(
        self,
        sensor,
        r0: float,
        L0: float = 25.0,
        layers=((1.0, 10.0, 0.0),),
        rate: float = 1000.0,
        rng=None,
        *,
        steps: int = DEFAULT_FLOW_STEPS,
        seeing=None,
        wavelength: float = DEFAULT_WAVELENGTH,
        field: float = 0.0,
    ):
        self.telescope = _telescope(sensor)
        r0, L0 = turbulence_scales(r0, L0)
        rate = validation.positive(rate, "rate", "a frame rate in Hz")
        steps = validation.integer(steps, "steps", 1, what="frames the run may last")
        parsed = _layers(layers)
        gen = validation.generator(rng)
        self.wavelength = validation.positive(wavelength, "wavelength", "metres (where r0 is given)")
        self.field = validation.number(field, "field", "a field radius in arcsec", minimum=0.0)
        self.r0, self.L0, self.rate, self.steps = r0, L0, float(rate), int(steps)
        self.layers = tuple(parsed)
        size = self.telescope.lattice_size
        self.pixel_scale = self.telescope.pixel_scale  # metres per sample
        self._screens: list[np.ndarray] = []
        # Per layer: the window's origin at step 0 (rows, cols; samples), its shift per step, and
        # the margin (samples) kept on each side for directions within the field.
        self._motion: list[tuple[np.ndarray, np.ndarray, int]] = []
        for fraction, speed, direction, altitude in parsed:
            shift = speed / self.rate / self.pixel_scale * np.array([math.sin(direction), math.cos(direction)])
            travel = shift * (self.steps - 1)  # (rows, cols) samples over the run
            margin = int(math.ceil(altitude * self.field * ARCSEC / self.pixel_scale))
            side = size + int(math.ceil(np.abs(travel).max())) + 2 + 2 * margin
            if side > MAX_SCREEN_SIDE:
                raise ValueError(
                    f"layers: a wind of {speed} m/s over {self.steps} frames at {self.rate} Hz"
                    + (f" and a field of {self.field:g} arcsec at {altitude:g} m" if margin else "")
                    + f" needs a screen of {side} samples (at most {MAX_SCREEN_SIDE}): fewer steps, a coarser "
                    "lattice, less wind or a smaller field"
                )
            r0_layer = r0 * fraction ** (-3 / 5)
            pad = 2 if side < 4 * size else 1
            screen = von_karman(side, pixel_scale=self.pixel_scale, r0=r0_layer, L0=L0, rng=gen, pad=pad)
            # The window moves against the wind through the screen: start where the run ends
            # up at the far side, so every origin lies in [0, |travel|] (plus the field's margin).
            start = np.maximum(travel, 0.0) + margin
            self._screens.append(screen)
            self._motion.append((start, shift, margin))
        self._out = np.empty((size, size))
        self.seeing: np.ndarray | None = None
        if isinstance(seeing, SeeingWalk):
            self.seeing = seeing.sample(self.steps, self.rate)
        elif seeing is not None:
            series = validation.real_array(seeing, "seeing", "r0 per step in metres")
            if series.ndim != 1 or series.size < self.steps or not np.all(np.isfinite(series) & (series > 0)):
                raise ValueError(
                    f"seeing: expected a SeeingWalk or at least {self.steps} finite r0 values > 0 (metres), "
                    f"got {series.shape} values"
                    + ("" if series.ndim != 1 or series.size < self.steps else ", some not finite and > 0")
                )
            self.seeing = series[: self.steps].copy()

    @property
    def sensor(self):
        """The telescope (kept under the name of what used to give the lattice)."""
        return self.telescope

    def r0_at(self, step: int) -> float:
        """The Fried parameter at frame ``step``, metres (``r0`` without a seeing series).

        Parameters
        ----------
        step : int
            Frame index.

        Returns
        -------
        float
            r0, metres.
        """
        return self.r0 if self.seeing is None else float(self.seeing[step])

    def __repr__(self) -> str:
        return (
            f"FrozenFlow(r0={self.r0}, L0={self.L0}, layers={list(self.layers)}, rate={self.rate}, steps={self.steps})"
        )

    def screen(self, step: int, out: np.ndarray | None = None, source: Source | None = None) -> np.ndarray:
        """The turbulence at frame ``step`` on the telescope's lattice, as ``source`` sees it
        (module notes; default: on axis, at the atmosphere's wavelength).

        Parameters
        ----------
        step : int
            Frame index, 0 .. steps - 1 (time step / rate).
        out : numpy.ndarray, optional
            (S, S) float64 to fill (no allocation).
        source : Source, optional
            The source whose view is returned.

        Returns
        -------
        numpy.ndarray
            (S, S) float64, radians at the source's wavelength (the atmosphere's without one).

        Raises
        ------
        ValueError
            A step outside 0 .. steps - 1, a source outside the field, or a laser source below a
            layer.
        """
        if isinstance(step, (bool, np.bool_)) or not isinstance(step, (int, np.integer)) or not 0 <= step < self.steps:
            raise ValueError(
                f"step: expected an integer from 0 to {self.steps - 1} (this FrozenFlow covers {self.steps} frames; "
                f"make it with steps= for a longer run), got {step!r}"
            )
        size = self.telescope.lattice_size
        total = np.zeros((size, size)) if out is None else out
        if out is not None:
            if out.shape != (size, size) or out.dtype != np.float64:
                raise ValueError(
                    f"out: expected a float64 array of shape ({size}, {size}), got {out.dtype} {out.shape}"
                )
            total[...] = 0.0
        if source is not None and not isinstance(source, Source):
            raise TypeError(f"source: expected a wfrecon.Source, got {type(source).__name__}")
        if source is not None and math.hypot(*source.direction) > self.field * (1 + 1e-12):
            raise ValueError(
                f"source: direction {source.direction} arcsec is outside the field of {self.field:g} arcsec the "
                "screens "
                "cover (make the FrozenFlow with field=)"
            )
        for screen, (start, shift, _), layer in zip(self._screens, self._motion, self.layers, strict=True):
            origin = start - shift * step
            if source is None or (source.direction == (0.0, 0.0) and not source.laser):
                _add_translated(total, screen, origin, self._out)
                continue
            altitude = layer[3]
            dx, dy = source.shift(altitude)
            cone = source.cone(altitude)
            origin = origin + np.array([dy, dx]) / self.pixel_scale
            if cone == 1.0:
                _add_translated(total, screen, origin, self._out)
            else:
                _add_resampled(total, screen, origin, cone)
        if self.seeing is not None:
            total *= (self.r0 / self.seeing[step]) ** (5 / 6)
        if source is not None and source.wavelength != self.wavelength:
            total *= self.wavelength / source.wavelength
        return total


def _telescope(value) -> Telescope:
    """The lattice of a sensor (its telescope) or a Telescope. (A sensor is taken by what it has,
    not by its type: the atmosphere is upstream of the sensing package.)"""
    if isinstance(value, Telescope):
        return value
    telescope = getattr(value, "telescope", None)
    if not isinstance(telescope, Telescope):
        raise TypeError(f"sensor: expected a wavefront sensor or a wfrecon.Telescope, got {type(value).__name__}")
    return telescope


def _add_resampled(total: np.ndarray, screen: np.ndarray, origin: np.ndarray, cone: float) -> None:
    """total += the screen sampled at origin + cone x (lattice position about its centre) +
    (1 - cone) x the window's centre: the footprint compressed by the cone about the pupil's
    centre, bilinear and separable (rows' and columns' weights)."""
    size = total.shape[0]
    centre = (size - 1) / 2
    k = np.arange(size)
    rows = origin[0] + centre + cone * (k - centre)
    cols = origin[1] + centre + cone * (k - centre)
    r0, c0 = np.floor(rows).astype(int), np.floor(cols).astype(int)
    fr, fc = rows - r0, cols - c0
    block = screen[r0[0] : r0[-1] + 2, c0[0] : c0[-1] + 2]
    ri, ci = r0 - r0[0], c0 - c0[0]
    top = block[ri][:, ci] * (1 - fc)[None, :] + block[ri][:, ci + 1] * fc[None, :]
    bottom = block[ri + 1][:, ci] * (1 - fc)[None, :] + block[ri + 1][:, ci + 1] * fc[None, :]
    total += top * (1 - fr)[:, None] + bottom * fr[:, None]


def _add_translated(total: np.ndarray, screen: np.ndarray, origin: np.ndarray, scratch: np.ndarray) -> None:
    """total += the screen's window at a sub-sample origin (rows, cols), bilinear."""
    size = total.shape[0]
    i0, j0 = int(math.floor(origin[0])), int(math.floor(origin[1]))
    fy, fx = origin[0] - i0, origin[1] - j0
    for di, wy in ((0, 1 - fy), (1, fy)):
        for dj, wx in ((0, 1 - fx), (1, fx)):
            w = wy * wx
            if w == 0.0:
                continue
            np.multiply(screen[i0 + di : i0 + di + size, j0 + dj : j0 + dj + size], w, out=scratch)
            total += scratch


def _layers(layers) -> list[tuple[float, float, float, float]]:
    """(fraction, speed m/s, direction rad, altitude m) per layer, checked."""
    what = "(fraction, speed m/s, direction rad[, altitude m])"
    try:
        rows = [tuple(layer) for layer in layers]
    except TypeError:
        raise TypeError(f"layers: expected a sequence of {what} tuples") from None
    if not rows:
        raise ValueError(f"layers: expected at least one {what} layer, got none")
    parsed = []
    for k, row in enumerate(rows):
        if len(row) not in (3, 4) or not all(validation.is_real(v) for v in row):
            raise ValueError(f"layers[{k}]: expected {what} numbers, got {row!r}")
        fraction, speed, direction, altitude = (float(v) for v in (*row, 0.0)[:4])
        if not (
            0 < fraction <= 1
            and math.isfinite(speed)
            and speed >= 0
            and math.isfinite(direction)
            and math.isfinite(altitude)
            and altitude >= 0
        ):
            raise ValueError(
                f"layers[{k}]: expected a fraction in (0, 1], a finite speed >= 0, a finite direction and an "
                f"altitude >= 0 m, got {row!r}"
            )
        parsed.append((fraction, speed, direction, altitude))
    total = sum(f for f, *_ in parsed)
    if abs(total - 1) > 1e-6:
        raise ValueError(f"layers: the fractions of r0^(-5/3) must sum to 1, got {total:g}")
    return parsed
