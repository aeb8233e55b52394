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

from .screens import _turbulence_scales, von_karman
from .sensor import ShackHartmann
from .system import validation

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
    """Frozen-flow turbulence on a sensor's screen lattice.

    Parameters
    ----------
    sensor : ShackHartmann
        The sensor whose lattice the screens are on (its pitch in metres).
    r0 : float
        Fried parameter of all the layers together, metres, at the sensing wavelength.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).
    layers : sequence of (float, float, float)
        Per layer: fraction of r0^(-5/3) (fractions sum to 1), wind speed (m/s) and direction
        (radians from +x towards +y).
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

    Raises
    ------
    ValueError
        Parameters out of range, fractions that do not sum to 1, a seeing series too short or
        not positive, or a wind that would need a screen larger than ``MAX_SCREEN_SIDE``
        samples for ``steps`` frames.
    """

    def __init__(
        self,
        sensor: ShackHartmann,
        r0: float,
        L0: float = 25.0,
        layers=((1.0, 10.0, 0.0),),
        rate: float = 1000.0,
        rng=None,
        *,
        steps: int = DEFAULT_FLOW_STEPS,
        seeing=None,
    ):
        if not isinstance(sensor, ShackHartmann):
            raise TypeError(f"sensor: expected a wfrecon.ShackHartmann, got {type(sensor).__name__}")
        r0, L0 = _turbulence_scales(r0, L0)
        rate = validation.positive(rate, "rate", "a frame rate in Hz")
        steps = validation.integer(steps, "steps", 1, what="frames the run may last")
        parsed = _layers(layers)
        gen = validation.generator(rng)
        self.sensor, self.r0, self.L0, self.rate, self.steps = sensor, r0, L0, float(rate), int(steps)
        self.layers = tuple(parsed)
        size = sensor.lattice_size
        self.pixel_scale = sensor.geometry.pitch / sensor.oversample  # metres per sample
        self._screens: list[np.ndarray] = []
        self._motion: list[tuple[np.ndarray, np.ndarray]] = []  # per layer: origin at step 0, shift per step
        for fraction, speed, direction in parsed:
            shift = speed / self.rate / self.pixel_scale * np.array([math.sin(direction), math.cos(direction)])
            travel = shift * (self.steps - 1)  # (rows, cols) samples over the run
            side = size + int(math.ceil(np.abs(travel).max())) + 2
            if side > MAX_SCREEN_SIDE:
                raise ValueError(
                    f"layers: a wind of {speed} m/s over {self.steps} frames at {self.rate} Hz needs a screen of "
                    f"{side} samples (at most {MAX_SCREEN_SIDE}): fewer steps, a coarser oversample, or less wind"
                )
            r0_layer = r0 * fraction ** (-3 / 5)
            pad = 2 if side < 4 * size else 1
            screen = von_karman(side, pixel_scale=self.pixel_scale, r0=r0_layer, L0=L0, rng=gen, pad=pad)
            # The window moves against the wind through the screen: start where the run ends
            # up at the far side, so every origin lies in [0, |travel|].
            start = np.maximum(travel, 0.0)
            self._screens.append(screen)
            self._motion.append((start, shift))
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

    def screen(self, step: int, out: np.ndarray | None = None) -> np.ndarray:
        """The turbulence at frame ``step`` on the sensor's lattice.

        Parameters
        ----------
        step : int
            Frame index, 0 .. steps - 1 (time step / rate).
        out : numpy.ndarray, optional
            (S, S) float64 to fill (no allocation).

        Returns
        -------
        numpy.ndarray
            (S, S) float64, radians at the sensing wavelength.

        Raises
        ------
        ValueError
            A step outside 0 .. steps - 1.
        """
        if isinstance(step, (bool, np.bool_)) or not isinstance(step, (int, np.integer)) or not 0 <= step < self.steps:
            raise ValueError(
                f"step: expected an integer from 0 to {self.steps - 1} (this FrozenFlow covers {self.steps} frames; "
                f"make it with steps= for a longer run), got {step!r}"
            )
        size = self.sensor.lattice_size
        total = np.zeros((size, size)) if out is None else out
        if out is not None:
            if out.shape != (size, size) or out.dtype != np.float64:
                raise ValueError(
                    f"out: expected a float64 array of shape ({size}, {size}), got {out.dtype} {out.shape}"
                )
            total[...] = 0.0
        for screen, (start, shift) in zip(self._screens, self._motion, strict=True):
            _add_translated(total, screen, start - shift * step, self._out)
        if self.seeing is not None:
            total *= (self.r0 / self.seeing[step]) ** (5 / 6)
        return total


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


def _layers(layers) -> list[tuple[float, float, float]]:
    try:
        rows = [tuple(layer) for layer in layers]
    except TypeError:
        raise TypeError("layers: expected a sequence of (fraction, speed m/s, direction rad) triples") from None
    if not rows:
        raise ValueError("layers: expected at least one (fraction, speed m/s, direction rad) layer, got none")
    parsed = []
    for k, row in enumerate(rows):
        if len(row) != 3 or any(
            isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) for v in row
        ):
            raise ValueError(f"layers[{k}]: expected (fraction, speed m/s, direction rad) numbers, got {row!r}")
        fraction, speed, direction = (float(v) for v in row)
        if not (0 < fraction <= 1 and math.isfinite(speed) and speed >= 0 and math.isfinite(direction)):
            raise ValueError(
                f"layers[{k}]: expected a fraction in (0, 1], a finite speed >= 0 and a finite direction, got {row!r}"
            )
        parsed.append((fraction, speed, direction))
    total = sum(f for f, _, _ in parsed)
    if abs(total - 1) > 1e-6:
        raise ValueError(f"layers: the fractions of r0^(-5/3) must sum to 1, got {total:g}")
    return parsed
