"""Optimal modal gains for Fourier control (Poyneer & Véran, JOSA A 22, 1515 (2005)): an
integrator gain per spatial frequency, chosen from closed-loop telemetry.

Derivation. Take one Fourier mode k of the reconstructed phase (the reconstructor's output on the
N x N grid, zero outside the mask, through a 2-D FFT). With the loop's timing (``wfrecon.control.loop``)
the commands obey c_{t+1} = leak c_t + g m_{t+1-d}, m the measurement of the residual
e = phi - c plus noise n. In z (z = exp(2 pi i f / rate)):

    C(z) = g z^(1-d) / (z - leak),   e = phi / (1 + C) - C n / (1 + C),   m = e + n = (phi + n) / (1 + C).

So the closed-loop measurement's temporal PSD is |H_rej|² (Phi + N), H_rej = 1 / (1 + C): dividing
by |H_rej(f, g0)|² of the gain the telemetry was taken with gives the pseudo-open-loop PSD
Phi(f) + N. The noise N is white: its level is the pseudo-open-loop PSD's median over the upper
half of the temporal band (rate/4 to rate/2), where frozen-flow turbulence has little power
(a mode of spatial frequency kappa moves at kappa v; the study's highest is 12.5 Hz at 10 m/s).
Then for each mode and each candidate gain g the residual variance is

    J(g) = sum_f |H_rej(f, g)|² Phi(f) + |H_n(f, g)|² N,   H_n = C / (1 + C),

and the mode's gain is the candidate of least J (``CANDIDATES`` gains from 0 to just inside the
stable limit of the delay and leak: every candidate is stable). All modes at once are one matrix
product (candidates x frequencies) @ (frequencies x modes). Temporal PSDs: Welch, Hann windows of
``WELCH_SEGMENT`` frames (512: 2 Hz bins at 1 kHz; 128 lost the turbulence below 8 Hz), half
overlap, no detrending (scipy.signal.welch, two-sided: the modes are complex).

Applying them: ``ModalGains(reconstructor, gains, loop_gain)`` is a reconstructor whose output is
``ifft2(gains / loop_gain * fft2(phase))`` on the mask, so ``Loop(..., gain=loop_gain)`` runs each
mode at its own gain, at the cost of two N x N FFTs per frame.
"""

from __future__ import annotations

import numpy as np

from .._core import Geometry
from ..system import validation
from ..system.validation import to_unit
from .stability import loop_parameters, max_stable_gain, transfer_functions

#: Candidate gains per mode.
CANDIDATES = 64
#: Welch segment, frames.
WELCH_SEGMENT = 512


def optimize_modal_gains(
    slopes,
    reconstructor,
    *,
    gain: float,
    delay: int = 2,
    leak: float = 1.0,
    rate: float = 1000.0,
    optical_gain: float = 1.0,
) -> np.ndarray:
    """The per-frequency gains that minimise each Fourier mode's residual, from closed-loop
    slopes taken with a single gain (module notes).

    Parameters
    ----------
    slopes : array-like
        Closed-loop telemetry (steps, n_slopes): the stacked valid slopes of every frame
        (``LoopResult.slopes``), rad per pitch unit; at least 2 x ``WELCH_SEGMENT`` frames.
    reconstructor : Reconstructor
        The phase reconstructor the loop ran (Fourier, usually).
    gain : float
        The loop gain the telemetry was taken with.
    delay : int
        The loop's delay, frames.
    leak : float
        The loop's leak.
    rate : float
        Frame rate, Hz.
    optical_gain : float
        The sensor's response to a slope relative to its calibration (``optical_gain``; 1 for
        the geometric sensor, below 1 for spots at low flux): the loop's effective gain is
        gain x optical_gain, and the gains returned are effective gains divided by it.

    Returns
    -------
    numpy.ndarray
        (N, N) gains per FFT frequency of the N x N phase grid (numpy.fft order), each in
        [0, the stable limit / optical_gain).

    Raises
    ------
    ValueError
        Too few frames, slopes of the wrong width, or a gain the telemetry cannot be
        inverted with (0).
    """
    g: Geometry = reconstructor.geometry
    s = validation.real_array(slopes, "slopes", "stacked valid slopes per frame, rad/m")
    if s.ndim != 2 or s.shape[1] != g.n_slopes:
        raise ValueError(f"slopes: expected (steps, {g.n_slopes}) stacked valid slopes, got shape {s.shape}")
    if s.shape[0] < 2 * WELCH_SEGMENT:
        raise ValueError(f"slopes: expected at least {2 * WELCH_SEGMENT} frames of telemetry, got {s.shape[0]}")
    bad = int(s.size - np.count_nonzero(np.isfinite(s)))
    if bad:
        raise ValueError(
            f"slopes: expected finite telemetry (a loop's LoopResult.slopes holds 0 where a slope was not measured), "
            f"got {bad} NaN or infinite values"
        )
    gain, leak, delay, rate = loop_parameters(gain, leak, delay, rate)
    if not gain > 0:
        raise ValueError(f"gain: the telemetry's loop gain must be > 0 to invert its rejection, got {gain!r}")
    optical_gain = validation.positive(optical_gain, "optical_gain", "the sensor's relative response")
    # Scale-free: the telemetry times a power of two (exact) whose largest value is in [1/2, 1):
    # slopes of 1e-150 rad/m have PSDs of 1e-300, below which the noise floor is rounding. The
    # gains are the same at any scale (the costs scale together).
    s, exponent = to_unit(s)
    if exponent == 0 and not np.any(s):
        raise ValueError("slopes: the telemetry is all zero (a loop that measured nothing): no gains to choose")
    import scipy.signal  # here, not at import: it pulls in scipy.stats (about 1 s for every `import wfrecon`)

    sx, sy = g.split_slopes(s)
    phase = np.nan_to_num(reconstructor.reconstruct(np.nan_to_num(sx), np.nan_to_num(sy)))
    modes = np.fft.fft2(phase).reshape(s.shape[0], -1)  # (steps, modes)
    f, psd = scipy.signal.welch(modes, fs=rate, nperseg=WELCH_SEGMENT, axis=0, return_onesided=False, detrend=False)
    # f = 0 left out: an integrator (leak 1) rejects it entirely (H_rej(0) = 0), so the
    # closed-loop PSD there cannot be inverted. No detrending: a segment's mean is turbulence
    # below 2 Hz that the gains must see.
    f, psd = f[f != 0], psd[f != 0]
    rejection, _ = transfer_functions(f, gain * optical_gain, delay, leak, rate)
    open_loop = psd / np.abs(rejection[:, None]) ** 2  # Phi + N per frequency and mode
    high = np.abs(f) >= rate / 4
    noise = np.median(open_loop[high], axis=0)  # (modes,)
    turbulence = np.maximum(open_loop - noise[None, :], 0.0)
    limit = max_stable_gain(delay, leak)
    candidates = np.linspace(0.0, 0.98 * limit, CANDIDATES)
    rej = np.empty((CANDIDATES, f.size))
    noi = np.empty((CANDIDATES, f.size))
    for i, c in enumerate(candidates):
        r, n = transfer_functions(f, c, delay, leak, rate)
        rej[i], noi[i] = np.abs(r) ** 2, np.abs(n) ** 2
    cost = rej @ turbulence + noi.sum(axis=1)[:, None] * noise[None, :]  # (candidates, modes)
    best = candidates[np.argmin(cost, axis=0)] / optical_gain
    return best.reshape(g.n, g.n)


def optical_gain(sensor, *, frames: int = 50, amplitude: float = 0.5) -> float:
    """The sensor's mean response to a tilt relative to its noise-free model's: the factor
    by which noise, thresholds and dark lenslets shrink the measured slopes (spots at low flux).

    Parameters
    ----------
    sensor : ShackHartmann
        The sensor, with its noise.
    frames : int
        Noisy frames averaged per push and pull.
    amplitude : float
        Tilt, radians per pitch, along x and along y.

    Returns
    -------
    float
        The least-squares ratio of the mean noisy response to the noise-free one (1 for a
        noise-free or geometric sensor, up to the noise of the average).
    """
    import warnings

    g = sensor.geometry
    size = sensor.lattice_size
    ramp = np.arange(size) / sensor.oversample * amplitude  # radians: amplitude per pitch
    quiet = sensor.noiseless()
    noisy, clean = [], []
    for tilt in (np.broadcast_to(ramp[None, :], (size, size)), np.broadcast_to(ramp[:, None], (size, size))):
        stack = np.broadcast_to(tilt, (frames, size, size))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # dark lenslets: no centroid, as in the loop
            plus, minus = (np.nan_to_num(g.stack_slopes(*sensor.slopes(s))) for s in (stack, -stack))
        noisy.append((plus - minus).mean(axis=0))
        clean.append(g.stack_slopes(*quiet.slopes(tilt)) - g.stack_slopes(*quiet.slopes(-tilt)))
    a, b = np.concatenate(noisy), np.concatenate(clean)
    return float(a @ b / (b @ b))


class ModalGains:
    """A phase reconstructor whose Fourier modes carry their own gains: the inner
    reconstructor's phase, each FFT frequency scaled by ``gains / loop_gain``, on the mask.

    Parameters
    ----------
    reconstructor : Reconstructor
        The phase reconstructor (its geometry is this one's).
    gains : array-like
        (N, N) per-frequency gains (``optimize_modal_gains``), numpy.fft order.
    loop_gain : float
        The gain the ``Loop`` runs with (the weights are relative to it), > 0.

    Raises
    ------
    ValueError
        Gains of the wrong shape or not finite and >= 0, or a loop gain <= 0.
    """

    def __init__(self, reconstructor, gains, loop_gain: float):
        g = getattr(reconstructor, "geometry", None)
        if not isinstance(g, Geometry) or not callable(getattr(reconstructor, "reconstruct", None)):
            raise TypeError(f"reconstructor: expected a wfrecon reconstructor, got {type(reconstructor).__name__}")
        w = validation.real_array(gains, "gains", "gains per FFT frequency")
        if w.shape != (g.n, g.n) or not np.all(np.isfinite(w)) or np.any(w < 0):
            raise ValueError(f"gains: expected finite values >= 0 of shape ({g.n}, {g.n}), got shape {w.shape}")
        loop_gain = validation.positive(loop_gain, "loop_gain", "the Loop's gain")
        self.reconstructor, self.geometry, self.gains, self.loop_gain = reconstructor, g, w, loop_gain
        #: What ``reconstruct`` returns: the inner reconstructor's (a phase, or commands).
        self.output = getattr(reconstructor, "output", "phase")
        self._weights = w / float(loop_gain)
        self._outside = ~g.mask

    def __repr__(self) -> str:
        return f"ModalGains({self.reconstructor!r}, gains in [{self.gains.min():.3g}, {self.gains.max():.3g}])"

    def reconstruct(self, sx, sy, out=None) -> np.ndarray:
        """The weighted phase of one frame or a stack.

        Parameters
        ----------
        sx, sy : array-like
            Slopes, as the inner reconstructor takes them.
        out : numpy.ndarray, optional
            float64 array of the output shape to fill.

        Returns
        -------
        numpy.ndarray
            Phase (N, N) or (F, N, N), radians, NaN outside the mask.
        """
        phase = np.nan_to_num(self.reconstructor.reconstruct(sx, sy))
        weighted = np.fft.ifft2(np.fft.fft2(phase) * self._weights).real
        weighted[..., self._outside] = np.nan
        if out is None:
            return weighted
        out[...] = weighted
        return out
