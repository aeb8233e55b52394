"""The stability of a control law, and its temporal transfer functions (module notes of
``wfrecon.control.loop`` for the laws and their characteristic polynomials).
"""

from __future__ import annotations

import numpy as np

from ..system import validation

#: Control laws (``wfrecon.control.loop``).
CONTROLS = ("integrator", "polc")


def stable_gain(
    gain: float, leak: float = 1.0, delay: int = 2, *, optical_gain: float = 1.0, control: str = "integrator"
) -> bool:
    """Whether a control law of ``gain`` (and ``leak``) with ``delay`` frames is stable on a
    mode seen with ``optical_gain`` (module notes: every closed-loop pole inside the unit
    circle; a gain of 0 is the open loop, marginally stable, counted as stable).

    Parameters
    ----------
    gain : float
        Loop gain, >= 0.
    leak : float
        Leak factor, 0 < leak <= 1 (the integrator's).
    delay : int
        Frames from the exposure to the correction (D = max(delay, 1)), >= 0.
    optical_gain : float
        The mode's response relative to the reconstructor's model (1: as calibrated).
    control : {"integrator", "polc"}
        The control law.

    Returns
    -------
    bool
        True when every closed-loop pole has modulus < 1 (or the gain is 0).
    """
    gain = validation.number(gain, "gain", "a loop gain", minimum=0.0)
    leak = validation.number(leak, "leak", "a leak factor", minimum=0.0, strict=True, maximum=1.0)
    d = max(validation.integer(delay, "delay", 0, what="frames"), 1)
    a = validation.number(optical_gain, "optical_gain", "an optical gain")
    validation.choice(control, "control", CONTROLS)
    if gain == 0.0:
        return True
    poly = np.zeros(d + 1)
    poly[0] = 1.0
    if control == "integrator":
        poly[1] -= leak
        poly[d] += gain * a
    else:
        poly[1] -= 1.0 - gain
        poly[d] -= gain * (1.0 - a)
    return schur_stable(poly)


def schur_stable(poly: np.ndarray) -> bool:
    """Whether every root of the real polynomial ``poly`` is strictly inside the unit circle,
    by the Schur-Cohn recursion: with p of degree m and reflection k = p[m] / p[0], abs(k) < 1
    at every step is necessary and sufficient, and the next polynomial is
    (p[0] p(z) - p[m] p*(z)) / z, p* the reversed p (degree m - 1). Normalised at each step (no
    over- or underflow at any degree); O(m²).

    Parameters
    ----------
    poly : array-like
        Coefficients, highest degree first, poly[0] != 0.

    Returns
    -------
    bool
    """
    p = np.asarray(poly, dtype=float)
    while p.size > 1:
        k = p[-1] / p[0]
        if not abs(k) < 1.0:
            return False
        p = (p - k * p[::-1])[:-1]
        p = p / p[0]
    return True


def transfer_functions(f, gain: float, delay: int, leak: float, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """The loop's rejection and noise transfer functions at temporal frequencies ``f``.

    Parameters
    ----------
    f : array-like
        Temporal frequencies, Hz.
    gain : float
        Integrator gain.
    delay : int
        Frames from exposure to correction (as ``Loop``; D = max(delay, 1)).
    leak : float
        Leak factor.
    rate : float
        Frame rate, Hz.

    Returns
    -------
    rejection, noise : numpy.ndarray
        H_rej = 1 / (1 + C) and H_n = C / (1 + C), complex, the shape of ``f``.
    """
    gain, leak, delay, rate = loop_parameters(gain, leak, delay, rate)
    z = np.exp(2j * np.pi * validation.real_array(f, "f", "temporal frequencies in Hz") / rate)
    c = gain * z ** (1 - max(delay, 1)) / (z - leak)
    return 1 / (1 + c), c / (1 + c)


def loop_parameters(gain, leak, delay, rate) -> tuple[float, float, int, float]:
    """(gain, leak, delay, rate) checked: gain >= 0, leak in (0, 1], delay an integer >= 0
    (frames), rate > 0 (Hz)."""
    return (
        validation.number(gain, "gain", "a loop gain", minimum=0.0),
        validation.number(leak, "leak", "a leak factor", minimum=0.0, strict=True, maximum=1.0),
        validation.integer(delay, "delay", 0, what="frames from exposure to correction"),
        validation.positive(rate, "rate", "a frame rate in Hz"),
    )


def max_stable_gain(delay: int, leak: float) -> float:
    """The largest integrator gain stable at unit optical gain for ``delay`` and ``leak`` (bisection
    on ``stable_gain``)."""
    lo, hi = 0.0, 4.0
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if stable_gain(mid, leak, delay) else (lo, mid)
    return lo
