"""What every loop's run shares: the divergence rule, the progress bar, the interrupt warning and
the long-exposure PSF (the single-conjugate ``Loop`` and the ``TomographicLoop`` alike; the PSF's
model is in ``loop``'s notes)."""

from __future__ import annotations

import warnings

import numpy as np

#: A residual this many times the turbulence's rms (or not finite) is a diverged loop.
DIVERGENCE_FACTOR = 10.0
#: Residual frames kept for the long-exposure PSF: one every this many steps (the mean PSF of
#: a subsample is unbiased; it bounds the memory and the FFTs).
DEFAULT_PSF_EVERY = 10
#: Zero padding of the PSF's FFT (2: Nyquist-sampled at the science wavelength).
DEFAULT_PSF_PAD = 2
#: Steps from which a run shows a progress bar by default.
PROGRESS_FROM_STEPS = 2000


def long_exposure_psf(frames: np.ndarray, pupil_box: np.ndarray, pad: int, scale: float) -> np.ndarray:
    """The mean PSF of residual phases over a pupil, normalised to the diffraction-limited peak
    (``loop``'s notes): ``|FFT(pupil exp(i scale rho))|²`` zero-padded to ``pad`` x the box's side.

    Parameters
    ----------
    frames : numpy.ndarray
        (K, rows, cols) residuals over the pupil's bounding box, radians.
    pupil_box : numpy.ndarray
        Boolean (rows, cols).
    pad : int
        Zero padding.
    scale : float
        Radians at the science wavelength per radian of ``frames``.

    Returns
    -------
    numpy.ndarray
        (P, P) centred (fftshift), P = pad x max(rows, cols).
    """
    side = pad * max(pupil_box.shape)
    amplitude = pupil_box.astype(float)
    peak = amplitude.sum() ** 2
    total = np.zeros((side, side))
    for frame in frames:
        field_ = amplitude * np.exp(1j * scale * frame.astype(float))
        total += np.abs(np.fft.fft2(field_, s=(side, side))) ** 2
    return np.fft.fftshift(total / (frames.shape[0] * peak))


def progress_bar(steps: int, progress: bool | None, label: str):
    """A tqdm bar over a run of ``steps`` (shown by default from ``PROGRESS_FROM_STEPS``), or None.

    Parameters
    ----------
    steps : int
        The run's steps.
    progress : bool or None
        Show it (None: by the run's length).
    label : str
        Its description.

    Returns
    -------
    tqdm.tqdm or None
    """
    if not (steps >= PROGRESS_FROM_STEPS if progress is None else bool(progress)):
        return None
    from tqdm import tqdm

    return tqdm(total=steps, desc=label, unit="step", mininterval=0.5)


def warn_interrupted(done: int, steps: int) -> None:
    """The warning of a run Ctrl-C ended: what it returns.

    Parameters
    ----------
    done, steps : int
        Steps done, and asked for.
    """
    warnings.warn(f"loop interrupted after {done} of {steps} steps: returning those", RuntimeWarning, stacklevel=3)


__all__ = [
    "DEFAULT_PSF_EVERY",
    "DEFAULT_PSF_PAD",
    "DIVERGENCE_FACTOR",
    "PROGRESS_FROM_STEPS",
    "long_exposure_psf",
    "progress_bar",
    "warn_interrupted",
]
