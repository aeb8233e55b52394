"""Estimating r0, L0 and the slope noise from the slopes themselves: ``estimate_turbulence`` on a
stack of frames, and ``TurbulenceTracker``, the same fit online over a window of a stream (the
paper's closing wish: the coherence length changes, so its real-time measurement matters). The
theory fitted is ``wfrecon.atmosphere.statistics``' lenslet-mean slope covariances. Slopes in rad
per metre, r0 and L0 in metres.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from .._core import Geometry
from ..system import validation
from ..system.validation import to_unit
from .statistics import QUADRATURE_NODES, StructureFunction, check_turbulence, lenslet_table

# --- Estimating r0, L0 and the noise from the slopes -------------------------------------
#
# The structure function of the x-slopes (and likewise the y-slopes) at a lenslet
# displacement Δ ≠ 0,
#
#     Ds(Δ) = E[(sx_a - sx_b)²] = 2 (C(0) - C(Δ)) + 2σ²,
#
# is, for von Kármán turbulence, a Dt(Δ; L0) + 2σ² with Dt the value at r0 = 1 m (D ∝
# r0^(-5/3) at fixed L0, so a = r0^(-5/3)) and σ² the white-noise variance, which enters at
# lag 0 only of the covariance and so as the same 2σ² at every Δ ≠ 0 of the structure
# function: the noise is the excess of the lag-0 variance over the turbulence's, read from
# lenslets ≥ 1 pitch apart. For each L0 the model is linear in (a, σ²): weighted least
# squares. A structure function, not the covariance: differences cancel what the slopes of
# all lenslets share (the tilt of the whole aperture, which 200 frames sample only 200
# times, and which would make a covariance fit of a, and the noise read as C(0) - a T(0),
# scatter by tens of per cent). L0 is scanned on a grid; uncertainties by a delete-one-block
# jackknife over frames.

#: Displacements whose pair count is below this fraction of the largest are left out of the
#: fit (a few pairs at the pupil's far corners estimate nothing).
MIN_PAIR_FRACTION = 0.25
#: Blocks of frames for the jackknife uncertainties, and the fewest frames they are made
#: from: every block then holds two frames or more, so each left-out sample is the same
#: estimator (temporal means removed). With fewer frames the errors are NaN: a jackknife
#: over single frames understated them about 3x (rms z-score 3.1 at 2 frames, 12 seeds).
JACKKNIFE_BLOCKS = 10
MIN_ERROR_FRAMES = 2 * JACKKNIFE_BLOCKS
#: Frames whose slopes change by at most this fraction of the largest slope between frames
#: are the same frame (rounding of a copy, not turbulence).
STILL_FRAMES = 1e-12
#: Outer scales scanned when L0 is fitted: from 2 pitches to this many times the aperture
#: (log-spaced), and infinity.
L0_SCAN_POINTS, L0_SCAN_MAX_APERTURES = 40, 1000.0


@dataclasses.dataclass(frozen=True, repr=False)
class TurbulenceEstimate:
    """What ``estimate_turbulence`` read from the slopes.

    ``r0`` and ``L0`` in metres (L0 = inf: Kolmogorov fits best), ``noise`` the slope-noise
    standard deviation in the slopes' units (rad per metre), each with a jackknife standard
    error (``*_error``; NaN from a single frame; 0 for a given L0). The fit, for every
    displacement used: ``lags`` (distance between the lenslets, pitch units), ``kinds``
    ("xx" or "yy"), ``pairs`` (lenslet pairs averaged), and the slope structure function
    ``measured`` and ``fitted`` ((rad/m)², noise's 2σ² included).

    Parameters
    ----------
    r0, L0 : float
        Fried parameter and outer scale, metres.
    noise : float
        Slope-noise standard deviation, rad per metre.
    r0_error, L0_error, noise_error : float
        Their jackknife standard errors.
    frames : int
        Frames fitted.
    L0_fitted : bool
        Whether L0 was fitted (else held).
    lags, kinds, pairs, measured, fitted : numpy.ndarray
        The fit, one entry per displacement (see above).
    """

    r0: float
    L0: float
    noise: float
    r0_error: float
    L0_error: float
    noise_error: float
    frames: int
    L0_fitted: bool
    lags: np.ndarray
    kinds: np.ndarray
    pairs: np.ndarray
    measured: np.ndarray
    fitted: np.ndarray

    def __repr__(self) -> str:
        L0 = f"{self.L0:.3g} ± {self.L0_error:.2g} m" if self.L0_fitted else f"{self.L0:.3g} m (given)"
        return (
            f"TurbulenceEstimate(r0={self.r0:.4g} ± {self.r0_error:.2g} m, L0={L0}, "
            f"noise={self.noise:.4g} ± {self.noise_error:.2g} rad/m, frames={self.frames})"
        )

    def plot(self, ax=None):
        """Measured and fitted slope structure functions against lag (matplotlib axes).

        Parameters
        ----------
        ax : matplotlib.axes.Axes, optional
            Where to draw (default a new figure's).

        Returns
        -------
        matplotlib.axes.Axes
            The axes drawn on.
        """
        import matplotlib.pyplot as plt

        ax = ax if ax is not None else plt.gca()
        for kind, colour in [("xx", "C0"), ("yy", "C1")]:
            k = self.kinds == kind
            order = np.argsort(self.lags[k])
            ax.plot(self.lags[k], self.measured[k], ".", color=colour, alpha=0.3, label=f"{kind} measured")
            ax.plot(self.lags[k][order], self.fitted[k][order], "-", color=colour, lw=0.8, label=f"{kind} fitted")
        ax.axhline(2 * self.noise**2, color="0.5", ls=":", lw=0.8, label="2σ² (noise)")
        ax.set_xlabel("lenslet separation (pitches)")
        ax.set_ylabel("slope structure function (rad/m)²")
        ax.legend(fontsize="small")
        return ax


def _slope_frames(geometry: Geometry, sx, sy) -> tuple[np.ndarray, np.ndarray]:
    """sx, sy as float stacks (F, ...) with zeros outside the valid slopes."""
    out = []
    for arr, name, shape, valid in zip(
        (sx, sy), ("sx", "sy"), geometry.slope_shapes, geometry.slope_masks(), strict=True
    ):
        a = np.asarray(arr)
        if a.dtype.kind not in "fiu":
            raise TypeError(f"{name}: expected a real array of slopes (rad per metre), got dtype {a.dtype}")
        a = a.astype(float)
        if a.ndim == 2:
            a = a[None]
        if a.ndim != 3 or a.shape[1:] != tuple(shape) or a.shape[0] < 1:
            raise ValueError(
                f"{name}: expected shape (F, {shape[0]}, {shape[1]}) or {tuple(shape)}, got {np.shape(arr)}"
            )
        bad = int((~np.isfinite(a[:, valid])).sum())
        if bad:
            raise ValueError(f"{name}: expected finite values at the valid slopes, got {bad} that are not")
        a[:, ~valid] = 0.0
        out.append(a)
    if out[0].shape[0] != out[1].shape[0]:
        raise ValueError(f"sx, sy: expected the same number of frames, got {out[0].shape[0]} and {out[1].shape[0]}")
    return out[0], out[1]


def _correlation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Σ_f Σ_p a_f(p) b_f(p + Δ) for every grid lag Δ = (dr, dc), in an array indexed
    [dr + R - 1, dc + C - 1] for a and b of one shape (F, R, C)."""
    import scipy.fft

    r, c = a.shape[1:]
    s = (2 * r - 1, 2 * c - 1)  # no lag wraps onto another
    spectrum = np.zeros((s[0], s[1] // 2 + 1), complex)
    for start in range(0, a.shape[0], 64):  # bounded temporaries
        fa = scipy.fft.rfft2(a[start : start + 64], s=s)
        fb = scipy.fft.rfft2(b[start : start + 64], s=s)
        spectrum += (np.conj(fa) * fb).sum(0)
    return np.roll(scipy.fft.irfft2(spectrum, s=s), (r - 1, c - 1), axis=(0, 1))


class _Lags:
    """The displacements fitted (xx and yy, lenslets ≥ 1 pitch apart, enough pairs) and
    their measured structure functions."""

    def __init__(self, geometry: Geometry):
        self.geometry = geometry
        self.masks = [m.astype(float)[None] for m in geometry.slope_masks()]
        keys, kinds, pairs, self.where = [], [], [], []
        for kind, mask in zip(("xx", "yy"), self.masks, strict=True):
            counts = np.rint(_correlation(mask, mask)).astype(np.int64)
            r, c = mask.shape[1:]
            dr, dc = np.meshgrid(np.arange(2 * r - 1) - (r - 1), np.arange(2 * c - 1) - (c - 1), indexing="ij")
            use = (counts > 0) & (counts >= MIN_PAIR_FRACTION * counts.max()) & (np.hypot(dr, dc) >= 1)
            keys.append(np.stack([dc[use], dr[use]], 1) * 2)  # (x, y) in half pitches
            kinds += [kind] * int(use.sum())
            pairs.append(counts[use])
            self.where.append(np.nonzero(use))
        self.keys = keys
        self.kinds = np.array(kinds)
        self.pairs = np.concatenate(pairs)
        self.lags = np.concatenate([np.hypot(*(k / 2.0).T) for k in keys])
        if len(self.lags) == 0:
            raise ValueError(
                f"geometry: expected lenslets at least one pitch apart to compare, got {geometry!r} with "
                f"{geometry.n_slopes} valid slope(s) and no such pair"
            )

    def theory(self, L0: float) -> np.ndarray:
        """Dt = 2 (T(0) - T(Δ)) at the fitted displacements, at unit pitch and r0 = 1 pitch
        ((rad/pitch)²; L0 in metres): the fit scales it (``_physical``)."""
        h = self.geometry.pitch
        span = max(np.abs(k).max() for k in self.keys if len(k)) / 2 + 2
        structure = StructureFunction(1.0, L0 / h, span * np.sqrt(2))
        parts = []
        for kind, k in zip(("xx", "yy"), self.keys, strict=True):
            t = lenslet_table(kind, np.vstack([np.zeros((1, 2), np.int64), k]), 1.0, structure, QUADRATURE_NODES)
            parts.append(2 * (t[0] - t[1:]))
        return np.concatenate(parts)

    def measure(
        self, x: np.ndarray, y: np.ndarray, weights: np.ndarray | None = None, remove_static: bool = True
    ) -> np.ndarray:
        """Measured structure functions at the fitted displacements, (rad/m)². With
        ``remove_static`` each slope's temporal mean is removed first (static offsets are not
        turbulence) when there are two frames or more, the degrees of freedom counted
        accordingly: unbiased for independent frames, but frames of frozen flow share their
        large scales, so the mean holds much of the turbulence and removing it biases r0 high
        (44-57 % at 200 frames of a 10 m/s flow over 8 m: the tracker's default keeps it).
        Without it, E[(s_p - s_q)²] = Ds + 2σ² whatever the frames' correlation. ``weights``
        (F,) weight the frames (a tracker's forgetting): the weighted mean is removed and the
        sums divided by V1 - V2/V1 (V1 = Σw, V2 = Σw²: F - 1 for equal weights; V1 without the
        mean removed), which keeps the weighted variance unbiased."""
        frames = x.shape[0]
        centre = remove_static and frames > 1
        w = None if weights is None else np.asarray(weights, float)
        if w is None:
            dof = float(frames - 1 if centre else frames)
        else:
            v1 = float(w.sum())
            dof = v1 - float(np.square(w).sum()) / v1 if centre else v1
        out = []
        for a, mask, where in zip((x, y), self.masks, self.where, strict=True):
            if w is None:
                if centre:
                    a = a - a.mean(0)
                squares = np.square(a).sum(0)[None]
                weighted = a
            else:
                if centre:
                    a = a - np.tensordot(w, a, axes=1)[None] / v1
                squares = np.tensordot(w, np.square(a), axes=1)[None]
                weighted = a * np.sqrt(w)[:, None, None]
            # Σ (a_p - a_q)² over pairs = Σ a_p² m_q + Σ m_p a_q² - 2 Σ a_p a_q
            total = _correlation(squares, mask) + _correlation(mask, squares) - 2 * _correlation(weighted, weighted)
            out.append(total[where])
        return np.concatenate(out) / (self.pairs * dof)


def _fit(lags: _Lags, tables, measured, noise2=None):
    """(A, L0, Σ², index of the best table) for one measurement of scaled slopes (see
    ``estimate_turbulence``): measured = A Dt + 2 Σ², Dt at unit pitch and r0 = 1 pitch;
    tables [(L0, Dt)]: for each, (A, Σ²) by least squares weighted by pairs / Ds² (each
    lag's relative error counts: the small lags, which hold the noise, are not drowned by
    the large ones). With ``noise2`` given (Σ² measured otherwise), A alone."""
    if not np.all(measured > 0):
        raise ValueError(
            "sx, sy: expected slopes that vary between lenslets (turbulence, rad per metre), got "
            f"{int(np.sum(measured <= 0))} separations with no variation"
        )
    weights = lags.pairs / measured**2
    fits = []
    known = noise2
    for i, (L0, t) in enumerate(tables):
        if known is None:
            design = np.stack([t, np.full_like(t, 2.0)], 1) * np.sqrt(weights)[:, None]
            (a, n2), *_ = np.linalg.lstsq(design, measured * np.sqrt(weights), rcond=None)
        else:
            a, n2 = float(np.sum(weights * t * (measured - 2 * known)) / np.sum(weights * t * t)), known
        cost = float(np.sum(weights * (measured - a * t - 2 * n2) ** 2))
        fits.append((cost, float(a), float(n2), L0, i))
    _, a, noise2, L0, index = min(fits, key=lambda f: f[0])
    if not a > 0:
        raise ValueError(
            "sx, sy: the slopes' structure function does not grow with separation; expected slopes "
            "of turbulence (rad per metre), not noise alone"
        )
    return a, L0, noise2, index


def _temporal_noise2(lags: _Lags, x: np.ndarray, y: np.ndarray, weights) -> float:
    """σ² from frames in time order: d_k = E[(s_t - s_(t-k))²] = 2σ² + D(k), with the
    turbulence's D(k) ∝ k² while the flow moves a small fraction of a lenslet per frame (a
    lenslet-mean slope changes linearly with a small shift), so 2σ² = (4 d_1 - d_2) / 3:
    exact for a quadratic D, and free of r0 (which the spatial fit then reads alone). Each
    difference pair weighted by the later frame's weight."""
    count = int(lags.masks[0].sum() + lags.masks[1].sum())
    d = []
    for k in (1, 2):
        total = np.zeros(x.shape[0] - k)
        for a, mask in ((x, lags.masks[0]), (y, lags.masks[1])):
            total += np.square((a[k:] - a[:-k]) * mask).sum(axis=(1, 2))
        w = np.ones(total.size) if weights is None else np.asarray(weights)[k:]
        d.append(float(w @ total) / (float(w.sum()) * count))
    return max((4 * d[0] - d[1]) / 6, 0.0)


def _physical(a: float, noise2: float, pitch: float, log_scale: float) -> tuple[float, float]:
    """(r0 in metres, σ in rad/m, 0 for a negative Σ²) from a fit of slopes multiplied by
    c = e^log_scale:
    A = c² (h/r0)^(5/3) / h², Σ² = c² σ², in logarithms (the slopes may be 1e160 or
    1e-160 rad/m, whose squares are not floats)."""
    log_h = math.log(pitch)
    r0 = math.exp(log_h - 0.6 * (math.log(a) + 2 * log_h - 2 * log_scale))
    return r0, math.sqrt(max(noise2, 0.0)) * math.exp(-log_scale)


def estimate_turbulence(sx, sy, geometry: Geometry, *, L0=None, remove_static: bool = True) -> TurbulenceEstimate:
    """Fried parameter r0, outer scale L0 (metres) and slope-noise standard deviation
    (rad per metre) from a stack of slope frames (F, ...) of ``geometry`` (its pitch in
    metres; masks allowed; values outside the valid slopes ignored), by fitting the structure
    function of lenslet-mean slopes (``ShackHartmann``'s model) plus white noise to the
    measured one at lenslets ≥ 1 pitch apart (derivation in the module source).

    ``L0``: a number (metres, or inf) to hold it, or None to fit it from a scan of outer
    scales (it shows only at separations approaching L0: expect a wide uncertainty for
    apertures much smaller than L0). Frames are taken as independent (frames of frozen flow
    at a high rate are not; the uncertainties assume they are). With ``remove_static`` (the
    default) each slope's temporal mean is removed first (static aberrations and centroid
    offsets are not turbulence): right for independent frames, biased for a time series of
    frozen flow, whose mean over the frames holds part of the turbulence (r0 44-57 % high at
    200 frames of a 10 m/s layer over 8 m): give ``remove_static=False`` for those (a
    reference-subtracted sensor has no static offset to remove). A single frame is fitted
    from its spatial averages alone; frames that never change are refused. Uncertainties (jackknife over
    ``JACKKNIFE_BLOCKS`` blocks) need ``MIN_ERROR_FRAMES`` (20) frames; with fewer they are
    NaN. The fit is scale-free (slopes of 1e-160 or 1e160 rad/m give the same r0 relative
    to the pitch), and needs two lenslets at least one pitch apart (ValueError otherwise).

    Parameters
    ----------
    sx, sy : array-like
        Slope frames (F, ...) of the geometry's shapes (or one frame), rad per metre.
    geometry : Geometry
        The geometry, pitch in metres.
    L0 : float, optional
        Outer scale to hold, metres (inf: Kolmogorov); None fits it.
    remove_static : bool
        Remove each slope's mean over the frames first (independent frames with static
        offsets); False for a time series (frozen flow at an AO rate).

    Returns
    -------
    TurbulenceEstimate
        r0, L0, the noise and their standard errors, and the fit.

    Raises
    ------
    ValueError
        Slopes of the wrong shape, no finite slope, frames that never change, or a geometry
        with no two lenslets a pitch apart.
    """
    if not isinstance(geometry, Geometry):
        raise TypeError(f"geometry: expected a wfrecon.Geometry, got {type(geometry).__name__}")
    remove_static = validation.boolean(remove_static, "remove_static")
    x, y = _slope_frames(geometry, sx, sy)
    if L0 is not None:
        check_turbulence(1.0, L0)
    lags = _Lags(geometry)
    return _estimate(geometry, lags, _tables(geometry, lags, L0), x, y, L0, remove_static=remove_static)


def _tables(geometry: Geometry, lags: _Lags, L0) -> list[tuple[float, np.ndarray]]:
    """The theory at the fitted displacements for each outer scale fitted: the given L0, or
    the scan (2 pitches to L0_SCAN_MAX_APERTURES apertures, and infinity)."""
    if L0 is None:
        h = geometry.pitch
        grid = np.geomspace(2 * h, L0_SCAN_MAX_APERTURES * h * geometry.n, L0_SCAN_POINTS)
        scales = [*map(float, grid), math.inf]
    else:
        scales = [float(L0)]
    return [(scale, lags.theory(scale)) for scale in scales]


def _estimate(
    geometry, lags, tables, x, y, L0, weights=None, errors=True, temporal=False, remove_static=True
) -> TurbulenceEstimate:
    """The fit of ``estimate_turbulence`` on checked slope stacks x, y (zeros outside the
    valid slopes), frames weighted by ``weights`` (None: equally), with the jackknife
    errors if ``errors`` (else NaN); ``temporal``: the noise from consecutive frames
    (``_temporal_noise2``), r0 and L0 fitted with it held; ``remove_static``: each slope's
    temporal mean removed (``_Lags.measure``)."""
    # Scale-free: the slopes times a power of two c that brings the largest to [1/2, 1)
    # (exact), the fit in those units, r0 and σ back through logarithms (``_physical``).
    exponent = to_unit(np.concatenate([x.ravel(), y.ravel()]))[1]
    if not (np.any(x) or np.any(y)):
        raise ValueError("sx, sy: expected slopes that vary (turbulence, rad per metre), got all zero")
    x, y = np.ldexp(x, -exponent), np.ldexp(y, -exponent)
    log_scale = -exponent * math.log(2.0)
    if x.shape[0] > 1 and (remove_static or temporal):
        # Frames that never change (a frozen camera, copies of one frame): with the static part
        # removed nothing is left but rounding (an r0 of 1e18 m), and consecutive frames say
        # the noise is 0. Relative to the slopes' scale, which is 1/2 .. 1 here.
        change = max(float(np.ptp(x, axis=0).max(initial=0.0)), float(np.ptp(y, axis=0).max(initial=0.0)))
        if change <= STILL_FRAMES:
            raise ValueError(
                f"sx, sy: the {x.shape[0]} frames do not change (every slope the same in each, to "
                f"{STILL_FRAMES:g} of the largest): a frozen camera or copies of one frame, which hold no "
                "turbulence that moves" + ("" if temporal else "; to fit the one frame they hold, give it alone")
            )
    measured = lags.measure(x, y, weights, remove_static)
    held = _temporal_noise2(lags, x, y, weights) if temporal else None
    a, L0_hat, noise2_scaled, best = _fit(lags, tables, measured, held)
    r0, noise = _physical(a, noise2_scaled, geometry.pitch, log_scale)
    frames = x.shape[0]
    jackknife = errors
    errors = [math.nan] * 3
    if jackknife and frames >= MIN_ERROR_FRAMES:
        blocks = np.array_split(np.arange(frames), JACKKNIFE_BLOCKS)
        estimates = []
        for block in blocks:
            keep = np.setdiff1d(np.arange(frames), block)
            w_k = None if weights is None else weights[keep]
            a_k, L0_k, n2_k, _ = _fit(lags, tables, lags.measure(x[keep], y[keep], w_k, remove_static))
            r0_k, noise_k = _physical(a_k, n2_k, geometry.pitch, log_scale)
            estimates.append((r0_k, math.log(L0_k), noise_k))
        est = np.array(estimates)
        k = len(blocks)
        with np.errstate(invalid="ignore"):  # each column scaled first: r0 may be 1e191 m
            scale = np.where(np.isfinite(est).all(0), np.abs(est).max(0), 1.0)
            scale[scale == 0] = 1.0
            z = est / scale
            errors = list(np.sqrt((k - 1) / k * np.sum((z - z.mean(0)) ** 2, axis=0)) * scale)
        # L0's error from its logarithm's (relative), inf if a block preferred L0 = inf
        errors[1] = 0.0 if L0 is not None else (errors[1] * L0_hat if np.isfinite(est[:, 1]).all() else math.inf)
    with np.errstate(over="ignore"):  # (rad/m)², as the user's slopes give them (inf past 1e308)
        unscale = np.exp(-2 * log_scale)
        fitted = (a * tables[best][1] + 2 * noise2_scaled) * unscale
        measured = measured * unscale
    return TurbulenceEstimate(
        r0=float(r0),
        L0=float(L0_hat),
        noise=noise,
        r0_error=float(errors[0]),
        L0_error=float(errors[1]),
        noise_error=float(errors[2]),
        frames=frames,
        L0_fitted=L0 is None,
        lags=lags.lags,
        kinds=lags.kinds,
        pairs=lags.pairs,
        measured=measured,
        fitted=fitted,
    )


# --- Following r0 and the noise as they change -------------------------------------------
#
# The tracker keeps the last `window` frames in a ring buffer; `update` copies one frame in
# (O(slopes): a copy and a finiteness check, nothing else). An estimate is the fit of
# ``estimate_turbulence`` on the buffered frames, frame k steps old weighted by
# forgetting^k: with forgetting = 1 it is exactly ``estimate_turbulence(...,
# remove_static=False)`` on the last `window` frames. The frames of a loop are a time series:
# their mean over a window of frozen flow holds much of the turbulence (the wind carries 2 m
# of it past an 8 m pupil in 200 frames at 10 m/s), so the tracker does not remove it unless
# told (``remove_static=True``: static offsets in frames that are independent). Why not per-frame running sums of
# the structure function itself: its cross term Σ a_p a_q over every displacement is a 2-D
# autocorrelation, an FFT per frame (~0.1 ms at N = 64, more than the sparse reconstruction
# it would serve); done once per estimate over the buffered frames it is one batched FFT.

#: Frames a TurbulenceTracker keeps unless told (the issue's window: r0 within 10 %), and
#: where it may read the noise.
TRACKER_WINDOW = 200
TRACKER_NOISE = ("spatial", "temporal")


class TurbulenceTracker:
    """Online estimate of r0 and the slope noise (and L0 if asked) from a stream of slope
    frames: ``update(sx, sy)`` per frame (O(slopes)), ``estimate()`` when wanted.

    The estimate is ``estimate_turbulence``'s fit on the last ``window`` frames, frame k steps
    old weighted by ``forgetting``^k (1: a plain window, the same numbers as
    ``estimate_turbulence`` on those frames; below 1: recent frames count more, an effective
    memory of about 1 / (1 - forgetting) frames within the window). Each slope's mean over
    the window is kept (``remove_static=False``): removing it biases r0 high on frozen flow
    (module notes). The jackknife errors are not computed (NaN): they would cost ten fits per
    estimate.

    Parameters
    ----------
    geometry : Geometry
        The sensor's geometry, pitch in metres.
    window : int
        Frames kept, >= 2.
    forgetting : float
        Weight ratio between consecutive frames, in (0, 1].
    L0 : float, optional
        Outer scale to hold, metres (inf: Kolmogorov); None fits it (a scan per estimate).
    noise : {"spatial", "temporal"}
        Where the noise is read: "spatial", ``estimate_turbulence``'s (the excess of the
        slopes' variance over the turbulence's, fitted with r0: frames may be independent);
        "temporal", from consecutive frames (frames in time order at a rate where the
        turbulence moves a small fraction of a lenslet per frame: an AO loop's; σ² =
        (4 d₁ - d₂) / 6 with d_k the mean squared change over k frames), r0 then fitted
        with it held.
    remove_static : bool
        Remove each slope's mean over the window first: for independent frames with static
        offsets (centroid references not subtracted), not for an AO loop's time series.

    Raises
    ------
    ValueError
        A window below 2 (3 for "temporal"), a forgetting factor outside (0, 1], an L0 <= 0,
        or an unknown noise method.
    """

    def __init__(
        self,
        geometry: Geometry,
        *,
        window: int = TRACKER_WINDOW,
        forgetting: float = 1.0,
        L0=None,
        noise: str = "spatial",
        remove_static: bool = False,
    ):
        if not isinstance(geometry, Geometry):
            raise TypeError(f"geometry: expected a wfrecon.Geometry, got {type(geometry).__name__}")
        window = validation.integer(window, "window", 2, what="frames")
        forgetting = validation.number(forgetting, "forgetting", "a number", minimum=0.0, strict=True, maximum=1.0)
        self.remove_static = validation.boolean(remove_static, "remove_static")
        if L0 is not None:
            check_turbulence(1.0, L0)
        if noise not in TRACKER_NOISE:
            raise ValueError(f"noise: expected one of {', '.join(map(repr, TRACKER_NOISE))}, got {noise!r}")
        if noise == "temporal" and window < 3:
            raise ValueError(f"window: expected at least 3 frames for noise='temporal', got {window}")
        self.geometry, self.window, self.forgetting, self.L0 = geometry, int(window), float(forgetting), L0
        self.noise = noise
        self._lags = _Lags(geometry)
        self._tables = _tables(geometry, self._lags, L0)
        (xr, xc), (yr, yc) = geometry.slope_shapes
        self._x = np.zeros((self.window, xr, xc))
        self._y = np.zeros((self.window, yr, yc))
        self._valid = geometry.slope_masks()
        self._next = 0  # ring position of the next frame
        self.frames = 0  # frames seen in all

    def update(self, sx, sy) -> None:
        """Adds one slope frame (or a stack, oldest first), rad per metre.

        Parameters
        ----------
        sx, sy : array-like
            One frame of the geometry's slope shapes, or a stack (F, ...).

        Raises
        ------
        ValueError
            Slopes of another geometry's shapes, or not finite at the valid slopes.
        """
        x, y = np.asarray(sx), np.asarray(sy)
        if x.ndim == 3 or y.ndim == 3:
            x, y = _slope_frames(self.geometry, sx, sy)  # checked and zeroed outside the mask
            for fx, fy in zip(x, y, strict=True):
                self._store(fx, fy)
            return
        if x.shape != self._x.shape[1:] or y.shape != self._y.shape[1:] or x.dtype.kind not in "fiu":
            x, y = _slope_frames(self.geometry, sx, sy)  # the full check, for its message
            x, y = x[0], y[0]
        elif not (np.isfinite(x).all() and np.isfinite(y).all()):
            x, y = _slope_frames(self.geometry, sx, sy)  # NaN outside the mask is allowed
            x, y = x[0], y[0]
        self._store(x, y)

    def _store(self, x: np.ndarray, y: np.ndarray) -> None:
        i = self._next
        self._x[i] = x
        self._y[i] = y
        self._next = (i + 1) % self.window
        self.frames += 1

    def estimate(self) -> TurbulenceEstimate:
        """The fit on the frames in the window (errors NaN).

        Returns
        -------
        TurbulenceEstimate
            r0 (m), L0 (m), noise (rad/m).

        Raises
        ------
        ValueError
            No frame yet, or slopes with no turbulence in them.
        """
        kept = min(self.frames, self.window)
        least = 3 if self.noise == "temporal" else 1
        if kept < least:
            raise ValueError(
                f"TurbulenceTracker: expected at least {least} frame{'s' if least > 1 else ''} (update() first), "
                f"got {kept}"
            )
        order = (self._next - kept + np.arange(kept)) % self.window  # oldest first
        x, y = self._x[order], self._y[order]
        x[:, ~self._valid[0]] = 0.0
        y[:, ~self._valid[1]] = 0.0
        weights = None if self.forgetting == 1.0 else self.forgetting ** np.arange(kept - 1, -1, -1, dtype=float)
        temporal = self.noise == "temporal"
        return _estimate(
            self.geometry, self._lags, self._tables, x, y, self.L0, weights, False, temporal, self.remove_static
        )

    def __repr__(self) -> str:
        return (
            f"TurbulenceTracker({self.geometry!r}, window={self.window}, forgetting={self.forgetting}, "
            f"noise={self.noise!r}, frames={self.frames})"
        )
