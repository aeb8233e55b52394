"""Random phase screens, in radians, as numpy arrays.

* :func:`phase_randomness` -- the paper's screens: M x M independent standard Gaussian
  numbers spread over the sensor aperture and interpolated into a smooth surface. The
  coherence length goes as aperture / M.
* :func:`von_karman` -- physical turbulence (Kolmogorov when ``L0`` is infinite): FFT
  screens with subharmonic low-frequency compensation, on a padded grid so that the
  periodicity of the FFT does not shorten the structure function at large lags.
* :func:`structure_function` and :func:`von_karman_structure_function` to check them.

Every random function takes ``rng``: None, an integer seed or a ``numpy.random.Generator``.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import scipy.fft
import scipy.interpolate
import scipy.special

from ..system import validation


def phase_randomness(m: int, samples: int, *, rng=None, order: int = 3) -> np.ndarray:
    """The paper's "phase randomness" screen, sampled on ``samples x samples`` points.

    M x M independent standard Gaussian numbers sit at the centres of an M x M grid of
    square cells covering the sensor aperture (node (i, j) at ``((j + 1/2)/M, (i + 1/2)/M)``
    in units of the aperture side). An interpolating spline of degree ``order`` (bicubic by
    default; ``min(order, M - 1)`` for M < 4) through the nodes, extended to the aperture
    edges, is evaluated on a uniform lattice that includes both edges: sample k sits at
    ``k / (samples - 1)``. A larger M means a shorter coherence length (~ aperture / M).
    Values are in radians with unit variance at the nodes.

    Parameters
    ----------
    m : int
        Nodes per side, M >= 1 (the paper's phase randomness).
    samples : int
        Samples per side of the screen (a sensor's ``lattice_size``), >= 2.
    rng : int, numpy.random.Generator or None
        Seed or generator of the node values.
    order : int
        Spline degree, >= 1 (bicubic by default; at most M - 1 is used).

    Returns
    -------
    numpy.ndarray
        (samples, samples) float64, radians.

    Raises
    ------
    ValueError
        A size or order out of range.
    """
    m = validation.integer(m, "m", 1)
    samples = validation.integer(samples, "samples", 2)
    order = validation.integer(order, "order", 1)
    nodes = validation.generator(rng).standard_normal((m, m))
    return _interpolate_nodes(nodes, samples, order)


def _interpolate_nodes(nodes: np.ndarray, samples: int, order: int) -> np.ndarray:
    m = nodes.shape[0]
    if m == 1:
        return np.full((samples, samples), nodes[0, 0])
    k = min(order, m - 1)
    centres = (np.arange(m) + 0.5) / m
    spline = scipy.interpolate.RectBivariateSpline(centres, centres, nodes, bbox=[0, 1, 0, 1], kx=k, ky=k, s=0)
    x = np.linspace(0.0, 1.0, samples)
    return spline(x, x)


_KOLMOGOROV = 2 * (24 / 5 * math.gamma(6 / 5)) ** (5 / 6)  # 6.8839
_NU = 5 / 6
#: The von Kármán ratio f(x) = D_vK / D_Kolmogorov (x = 2π r / L0) is summed as a series
#: below this x and from the Bessel function K_{5/6} above (where b0 - x^ν K_ν(x) has no
#: cancellation left: at x = 1 it is half of b0).
_VK_SERIES_BELOW = 1.0
_VK_SERIES_TERMS = 30  # (x/2)^(2k) / (k! Γ(k + ν + 1)) < 1e-70 at x = 1, k = 30
_VK_B0 = 2 ** (_NU - 1) * math.gamma(_NU)  # lim x^ν K_ν(x), x -> 0
_VK_LOG_C = math.log(math.pi / (2 * math.sin(_NU * math.pi)) * 2**-_NU / math.gamma(1 + _NU))
#: Beyond this x, x^ν K_ν(x) < 1e-300: the structure function has saturated.
_VK_SATURATED = 700.0


def log_vk_ratio(log_x: np.ndarray) -> np.ndarray:
    """log f(x), f = D_vK(r) / D_Kolmogorov(r) in (0, 1], x = 2π r / L0 given as log x
    (so that x = 0 and x = inf are reachable without overflow).

    Derivation. B(r) ∝ x^ν K_ν(x) (ν = 5/6), D ∝ b0 - x^ν K_ν(x), b0 = 2^(ν-1) Γ(ν). With
    K_ν = π/(2 sin νπ) (I_-ν - I_ν) and the series of I_±ν:

        f(x) = Γ(1+ν) [ Σ_{k>=0} (x/2)^(2k) / (k! Γ(k+ν+1)) - Σ_{k>=1} (x/2)^(2k-2ν) / (k! Γ(k-ν+1)) ],

    f(0) = 1 (Kolmogorov), no cancellation for small x (the direct form b0 - x^ν K_ν loses
    every digit there: at L0 = 1e8 m and r = 1 mm it was 35x Kolmogorov). For x >= 1,
    f = (b0 - x^ν K_ν(x)) / (c x^(2ν)), c the Kolmogorov coefficient, in logarithms.
    """
    log_x = np.asarray(log_x, dtype=float)
    out = np.empty_like(log_x)
    small = log_x < math.log(_VK_SERIES_BELOW)
    if small.any():
        lx = log_x[small]
        log_half = lx - math.log(2.0)
        first = np.full_like(lx, 1 / math.gamma(_NU + 1))  # k = 0 (also at x = 0, log_half = -inf)
        second = np.zeros_like(lx)
        for k in range(1, _VK_SERIES_TERMS):
            first += np.exp(2 * k * log_half - math.lgamma(k + 1) - math.lgamma(k + _NU + 1))
            second += np.exp((2 * k - 2 * _NU) * log_half - math.lgamma(k + 1) - math.lgamma(k - _NU + 1))
        out[small] = np.log(math.gamma(1 + _NU) * (first - second))
    large = ~small
    if large.any():
        lx = log_x[large]
        x = np.exp(np.minimum(lx, math.log(_VK_SATURATED)))
        bessel = np.where(lx < math.log(_VK_SATURATED), x**_NU * scipy.special.kv(_NU, x), 0.0)
        out[large] = np.log(_VK_B0 - bessel) - _VK_LOG_C - 2 * _NU * lx
    return np.minimum(out, 0.0)  # von Kármán never exceeds Kolmogorov (f <= 1; rounding only)


def turbulence_scales(r0, L0) -> tuple[float, float]:
    """r0 > 0 finite and L0 > 0 or inf, metres, as floats (bools and complex refused)."""
    return validation.positive(r0, "r0", "a Fried parameter in metres"), validation.positive(
        L0, "L0", "an outer scale in metres", allow_inf=True
    )


def _distances(r) -> np.ndarray:
    a = validation.real_array(r, "r", "distances in metres")
    if np.any(a < 0) or np.isnan(a).any():
        raise ValueError("r: expected distances >= 0 (metres), got negative or NaN values")
    return a


# The public functions below document their shared parameters (r0, L0) each in its own
# numpydoc block, which the docs build validates per function: declared boilerplate.
def von_karman_structure_function(r, r0: float, L0: float = np.inf) -> np.ndarray:
    """Phase structure function D(r) = 2 [B(0) - B(r)] in rad² of von Kármán turbulence
    (r, r0, L0 in metres): Kolmogorov's 6.88 (r/r0)^(5/3) times the ratio f(2π r / L0) in
    (0, 1] (``log_vk_ratio``: a series where the Bessel form cancels), so every L0 from
    1e-300 to inf is exact to rounding and never above Kolmogorov. Evaluated in logarithms:
    it overflows only where D itself does.

    Parameters
    ----------
    r : float or array-like
        Separations, metres (>= 0).
    r0 : float
        Fried parameter, metres.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).

    Returns
    -------
    numpy.ndarray
        D(r) in rad², the shape of ``r``.

    Raises
    ------
    ValueError
        A negative or non-finite separation, or r0, L0 out of range.
    """
    r = _distances(r)
    r0, L0 = turbulence_scales(r0, L0)
    with np.errstate(divide="ignore"):
        log_r = np.log(r)  # -inf at r = 0: D = 0
    log_d = math.log(_KOLMOGOROV) + 5 / 3 * (log_r - math.log(r0))
    if not np.isinf(L0):
        log_d = log_d + log_vk_ratio(math.log(2 * math.pi) + log_r - math.log(L0))
    with np.errstate(over="ignore"):
        return np.exp(log_d)


def von_karman_psd(f, r0: float, L0: float = np.inf) -> np.ndarray:
    """Phase power spectral density 0.023 r0^(-5/3) (f² + 1/L0²)^(-11/6), rad² m², f in cycles/m.

    Parameters
    ----------
    f : float or array-like
        Spatial frequencies, cycles per metre.
    r0 : float
        Fried parameter, metres.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).

    Returns
    -------
    numpy.ndarray
        The PSD in rad² m², the shape of ``f``.
    """
    f = validation.real_array(f, "f", "spatial frequencies in cycles per metre")
    r0, L0 = turbulence_scales(r0, L0)
    # In logarithms, hypot for f² + 1/L0²: r0 = 1e-300 or f = 1e200 overflow the direct form
    # (L0**2 raises OverflowError at 1e300), where the PSD itself is a float.
    with np.errstate(divide="ignore", over="ignore"):
        log_k = np.log(np.hypot(np.abs(f), 0.0 if np.isinf(L0) else 1.0 / L0))
        return np.exp(math.log(0.023) - 5 / 3 * math.log(r0) - 11 / 3 * log_k)


def von_karman(
    n: int,
    *,
    pixel_scale: float,
    r0: float,
    L0: float = np.inf,
    subharmonics: bool = True,
    rng=None,
    pad: int = 2,
    levels: int = 8,
) -> np.ndarray:
    """An n x n von Kármán phase screen in radians (Kolmogorov when ``L0`` is infinite).

    ``pixel_scale`` is the sample spacing in metres, ``r0`` the Fried parameter and ``L0``
    the outer scale, both in metres. The screen is synthesised by FFT on a grid ``pad``
    times larger and cropped: an FFT screen is periodic, which pulls its structure function
    down at lags approaching its size. With ``subharmonics`` the lowest FFT cell is replaced
    by ``levels`` levels of 3 x 3 subharmonics (Lane et al. 1992; Johansson & Gavel 1994).
    With the defaults (pad 2, 8 levels) the structure function over many screens matches
    :func:`von_karman_structure_function` within 3 % from 2 pixels to n/2 (see the tests;
    the unpadded screens of common packages fall 5-20 % short at large lags). ``pad=1`` is
    4x cheaper and still within ~5 %. The Gaussian numbers are drawn in float32 (plenty for
    a random phase) and the screen is an inverse real FFT (scipy.fft, all cores).

    Parameters
    ----------
    n : int
        Samples per side.
    pixel_scale : float
        Sample spacing, metres.
    r0 : float
        Fried parameter, metres.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).
    subharmonics : bool
        Add the low frequencies the FFT grid misses.
    rng : int, numpy.random.Generator or None
        Seed or generator.
    pad : int
        Synthesis grid, in multiples of ``n`` (>= 1).
    levels : int
        Subharmonic levels.

    Returns
    -------
    numpy.ndarray
        (n, n) float64, radians.

    Raises
    ------
    ValueError
        A size, scale or option out of range.
    """
    n = validation.integer(n, "n", 2)
    dx = validation.positive(pixel_scale, "pixel_scale", "a sample spacing in metres")
    r0, L0 = turbulence_scales(r0, L0)
    pad = validation.integer(pad, "pad", 1)
    levels = validation.integer(levels, "levels", 0)
    gen = validation.generator(rng)
    # Scale-free: in units of the sample spacing (f in cycles per sample, r0 and L0 in
    # samples) the PSD times df² is the same number, and r0 enters only as the factor
    # (r0 / dx)^(-5/6) on the whole screen, taken in logarithms: pitch, r0 and L0 scaled
    # together by 1e-100 or 1e100 give the same screen (the direct products under- or
    # overflow there).
    with np.errstate(over="ignore"):
        amplitude_scale = math.exp(min(-5 / 6 * (math.log(r0) - math.log(dx)), 709.0))
    L0_samples = L0 / dx if math.isfinite(L0) else math.inf
    size = n * pad
    amplitude = _half_spectrum_amplitude(size, L0_samples, subharmonics)
    # A real screen is the inverse real FFT of a Hermitian spectrum: draw the half plane,
    # each mode's pair carrying 2 A² (E|H|² = A²), and make the kx = 0 and kx = size/2
    # columns Hermitian themselves (the rest of their conjugates are implicit).
    half = amplitude.shape[1]
    h = gen.standard_normal((size, half, 2), dtype=np.float32)
    spectrum = (h[..., 0] + 1j * h[..., 1]).astype(np.complex128) * (amplitude * np.sqrt(0.5))
    ky = np.arange(1, (size + 1) // 2)
    for kx in {0, half - 1} if size % 2 == 0 else {0}:
        col = spectrum[:, kx]
        col[size - ky] = np.conj(col[ky])
        col[0] = col[0].real * np.sqrt(2)
        if size % 2 == 0:
            col[size // 2] = col[size // 2].real * np.sqrt(2)
    screen = scipy.fft.irfft2(spectrum, s=(size, size), workers=-1)[:n, :n] * (size * size)
    if subharmonics:
        screen += _subharmonics(n, 1.0 / size, L0_samples, levels, gen)
    with np.errstate(over="ignore"):
        screen *= amplitude_scale
    if not np.isfinite(screen).all():
        raise ValueError(
            f"r0: a screen of r0 = {r0:g} m on samples of {dx:g} m has a phase beyond the float range "
            f"((pixel_scale / r0)^(5/6) = {amplitude_scale:g} rad per sample): a larger r0 or a finer pixel_scale"
        )
    return screen


@functools.lru_cache(maxsize=16)
def _half_spectrum_amplitude(size, L0, subharmonics) -> np.ndarray:
    """sqrt(PSD) df on the half plane kx >= 0 at r0 = 1 sample, frequencies in cycles per
    sample and L0 in samples (read-only, cached: studies reuse it)."""
    df = 1.0 / size
    fy = np.fft.fftfreq(size)
    fx = np.fft.rfftfreq(size)
    f = np.hypot(fx[None, :], fy[:, None])
    f[0, 0] = 1.0
    amplitude = np.sqrt(von_karman_psd(f, 1.0, L0)) * df
    amplitude[0, 0] = 0.0
    if subharmonics:
        # The 3 x 3 innermost FFT cells join the subharmonics (level 0), where the
        # spectrum is too steep for one sample at a cell's centre.
        amplitude[np.ix_([0, 1, -1], [0, 1])] = 0.0
    amplitude.flags.writeable = False
    return amplitude


def _subharmonics(n, df, L0, levels, gen) -> np.ndarray:
    """Low frequencies as sinusoids (in samples, r0 = 1 sample, L0 in samples): levels
    p = 0 .. levels of 3 x 3 cells of side df/3^p around the origin (the centre cell of each
    level is the next level). Each cell's frequency is drawn uniformly inside the cell and its
    power is the PSD there times the cell area, so the expected structure function is the
    integral of the PSD over the cell at every lag (a single sample at the centre is biased
    where the spectrum is steep, the reason unpadded Kolmogorov screens fall short)."""
    x = np.arange(n, dtype=float)
    cells = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)], dtype=float)
    scale = df / 3.0 ** np.arange(levels + 1)
    k = len(cells) * len(scale)
    fy = ((cells[None, :, 0] + gen.uniform(-0.5, 0.5, (len(scale), len(cells)))) * scale[:, None]).ravel()
    fx = ((cells[None, :, 1] + gen.uniform(-0.5, 0.5, (len(scale), len(cells)))) * scale[:, None]).ravel()
    area = np.repeat(scale, len(cells))
    amp = np.sqrt(von_karman_psd(np.hypot(fx, fy), 1.0, L0)) * area
    c = (gen.standard_normal(k) + 1j * gen.standard_normal(k)) * amp
    # Sum of Re(c e^{2πi(fx x + fy y)}) as one real (n, 2k) @ (2k, n) product.
    ey = np.exp(2j * np.pi * np.outer(x, fy)) * c
    ex = np.exp(2j * np.pi * np.outer(x, fx))
    low = ey.real @ ex.real.T - ey.imag @ ex.imag.T
    return low - low.mean()


def structure_function(screens, max_lag: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Empirical structure function of a screen or a stack of screens (F, n, n).

    Averages (φ(x + r) - φ(x))² over positions, screens, and the x and y directions, for
    integer lags r = 1 .. max_lag (default n // 2). Returns (lags, D) with lags in pixels.

    Parameters
    ----------
    screens : array-like
        A screen (n, n) or a stack (F, n, n), radians.
    max_lag : int, optional
        Largest lag in pixels (default n // 2).

    Returns
    -------
    lags : numpy.ndarray
        Lags 1 .. max_lag, pixels.
    D : numpy.ndarray
        The structure function at those lags, rad².
    """
    s = validation.real_array(screens, "screens", "phase in radians")
    if s.ndim == 2:
        s = s[None]
    n = min(s.shape[1:])
    max_lag = n // 2 if max_lag is None else max_lag
    lags = np.arange(1, max_lag + 1)
    d = np.empty(lags.size)
    for k, r in enumerate(lags):
        dx = s[:, :, r:] - s[:, :, :-r]
        dy = s[:, r:, :] - s[:, :-r, :]
        d[k] = 0.5 * (np.mean(dx**2) + np.mean(dy**2))
    return lags, d
