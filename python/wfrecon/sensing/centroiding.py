"""Camera frames -> spot centroids -> which lenslets to trust.

Pixel convention: frames are ``[row, col] = [y, x]``; each lenslet owns a box of p x p
pixels; in a box pixel k's centre is at k and the box centre at (p - 1)/2, and centroids
are measured from the box centre (a spot centred on its box gives (0, 0); +x is towards
higher columns, +y towards higher rows). Lenslet ``[j, i]`` is the box of rows
``j p .. j p + p - 1`` and columns ``i p .. i p + p - 1``.

The centroiders run in Rust over all frames and both cores (see ``src/sensor/centroid.rs`` for
each method's definition). Turning pixels into slopes: a centroid of c pixels is a spot
tilt of c x pixel_scale (radians of angle), a wavefront slope of 2 pi c pixel_scale /
wavelength (rad of phase per metre), and a phase step of that times the pitch across one
lenslet (``ShackHartmann`` and ``wfrecon reconstruct`` do this).
"""

from __future__ import annotations

import warnings

import numpy as np

from .._core import CENTROID_METHODS as _METHODS
from .._core import centroid_boxes
from ..system import validation
from ..system.validation import real_array

#: The centroiding methods ``centroids`` accepts.
CENTROID_METHODS: tuple[str, ...] = tuple(_METHODS)

_NATIVE = (np.dtype("float64"), np.dtype("float32"), np.dtype("uint16"), np.dtype("uint8"))


def _frames(frames, lenslet_pixels, what: str = "frames") -> np.ndarray:
    """frames as a C-contiguous array of a pixel type the core reads, at least 2-D."""
    a = np.asarray(frames)
    if a.dtype.kind in "fiu" and not a.dtype.isnative:  # FITS data are big-endian
        a = a.astype(a.dtype.newbyteorder("="))
    if a.dtype.kind == "f" and a.dtype not in _NATIVE:
        a = a.astype(np.float32 if a.dtype.itemsize < 4 else np.float64)
    elif a.dtype.kind in "iu" and a.dtype not in _NATIVE:
        a = a.astype(np.float64)  # int16/int32 cameras and FITS integers: exact in float64
    elif a.dtype not in _NATIVE:
        raise TypeError(f"{what}: expected real pixel values (float or integer), got an array of dtype {a.dtype}")
    if a.ndim < 2:
        raise ValueError(f"{what}: expected a frame (rows, cols) or a stack (..., rows, cols), got shape {a.shape}")
    lenslet_pixels = validation.integer(lenslet_pixels, "lenslet_pixels", 1, what="pixels per lenslet side")
    rows, cols = a.shape[-2:]
    if rows % lenslet_pixels or cols % lenslet_pixels or rows == 0 or cols == 0:
        raise ValueError(
            f"{what}: expected rows and cols that are multiples of lenslet_pixels = {lenslet_pixels}, "
            f"got a frame of {rows} x {cols} pixels"
        )
    return np.ascontiguousarray(a)


def centroids(
    frames,
    lenslet_pixels: int,
    *,
    method: str = "cog",
    threshold: float | None = None,
    fwhm: float | None = None,
    template=None,
    window: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Spot centroids ``(cx, cy)`` in pixels from each lenslet box's centre, shaped
    ``(..., rows / p, cols / p)`` for frames ``(..., rows, cols)`` (p = ``lenslet_pixels``).

    Frames: float64, float32, uint16 or uint8 read as they are (other real dtypes are
    converted); any stack shape.

    ``method``:

    - ``"cog"``: centre of gravity.
    - ``"tcog"``: ``threshold`` (a fraction of each lenslet's peak, 0 <= t < 1) subtracted
      and pixels below it dropped; removes the pull of a uniform background.
    - ``"wcog"``: CoG with a Gaussian weight of ``fwhm`` pixels re-centred on the spot until
      it moves less than 1e-7 px.
    - ``"correlation"``: the peak of the cross-correlation with ``template`` (one (p, p)
      image, or one per lenslet ``(rows / p, cols / p, p, p)``), located to a sub-pixel by a
      three-point Gaussian fit (a parabola through the log; parabola where a value is
      <= 0), plus the template's own CoG: templates cut from a reference frame
      (``lenslet_boxes(reference, p)``) return the reference's centroids for it.
    - ``"brightest"``: CoG in a ``window`` x ``window`` window around the brightest pixel.

    A box gives NaN (and one RuntimeWarning per call counting them by cause) when it holds a
    NaN or infinite pixel, when its flux is not positive (every pixel <= 0 once a threshold
    or weight is applied), or when its centroid falls outside the box: with negative pixels
    (dark-subtracted noise) a centre of gravity can lie anywhere, e.g. +1 and -0.999 at
    opposite corners of an 8-pixel box put it 7000 px away, which measures nothing. A spot
    is never outside its box when the pixels are >= 0.

    Each method's parameter (``threshold`` for tcog, ``fwhm`` for wcog, ``template`` for
    correlation, ``window`` for brightest) is an error with any other method.

    Parameters
    ----------
    frames : array-like
        Camera frames (..., rows, cols), counts; rows and cols multiples of ``lenslet_pixels``.
    lenslet_pixels : int
        Pixels per lenslet side, p.
    method : {"cog", "tcog", "wcog", "correlation", "brightest"}
        The centroider.
    threshold : float, optional
        For "tcog": a fraction of each lenslet's peak, 0 <= t < 1.
    fwhm : float, optional
        For "wcog": the weight's full width at half maximum, pixels.
    template : array-like, optional
        For "correlation": (p, p), or (rows / p, cols / p, p, p) one per lenslet.
    window : int, optional
        For "brightest": the window's side, pixels (1 to p).

    Returns
    -------
    cx, cy : numpy.ndarray
        Centroids in pixels from each box centre, (..., rows / p, cols / p) each, float64.

    Raises
    ------
    ValueError
        Frames that are not whole lenslets, an unknown method, a parameter of another method.
    TypeError
        Frames that are not real numbers.
    """
    a = _frames(frames, lenslet_pixels)
    if not isinstance(method, str) or method.lower() not in CENTROID_METHODS:
        raise ValueError(f"method: expected one of {', '.join(map(repr, CENTROID_METHODS))}, got {method!r}")
    method = method.lower()
    for name, value in (("threshold", threshold), ("fwhm", fwhm), ("template", template), ("window", window)):
        if value is not None and METHOD_PARAMETERS[name] != method:
            raise ValueError(
                f"{name}: applies to method={METHOD_PARAMETERS[name]!r} only, got it with method={method!r}"
            )
    p = int(lenslet_pixels)
    stack_shape, (rows, cols) = a.shape[:-2], a.shape[-2:]
    lenslets = (rows // p, cols // p)
    if template is not None:
        t = real_array(template, "template", "a reference spot image")
        if t.shape not in ((p, p), (*lenslets, p, p)):
            raise ValueError(
                f"template: expected shape ({p}, {p}) or one per lenslet {(*lenslets, p, p)}, got {t.shape}"
            )
        if not np.any(t > 0):
            raise ValueError("template: expected a spot image with positive values, got none above 0")
        template = t
    options = {"threshold": threshold, "fwhm": fwhm, "template": template, "window": window}
    flat = a.reshape(-1, rows, cols)
    cx, cy, empty = centroid_boxes(flat, p, method, **options)
    if empty and flat.dtype == np.float32:
        # float32 pixels are summed in float32 (twice the SIMD lanes); near its range
        # (~3e38) a box's sums overflow, so those frames are measured again in float64.
        cx, cy, empty = centroid_boxes(flat.astype(np.float64), p, method, **options)
    if empty:
        warnings.warn(_why_no_centroid(flat, p, method, cx, fwhm), RuntimeWarning, stacklevel=2)
    return cx.reshape(*stack_shape, *lenslets), cy.reshape(*stack_shape, *lenslets)


#: Each centroider's own parameter: given with another method, an error (not ignored).
METHOD_PARAMETERS = {"threshold": "tcog", "fwhm": "wcog", "template": "correlation", "window": "brightest"}


def _why_no_centroid(frames: np.ndarray, p: int, method: str, cx: np.ndarray, fwhm) -> str:
    """The warning for the boxes whose centroids came out NaN, counted by cause."""
    f, rows, cols = frames.shape
    boxes = frames.reshape(f, rows // p, p, cols // p, p).astype(float)
    nan = np.isnan(cx)
    bad_pixel = ~np.isfinite(boxes).all(axis=(2, 4))
    with np.errstate(invalid="ignore", over="ignore"):
        dark = ~bad_pixel & ~(boxes.sum(axis=(2, 4)) > 0)
    other = int((nan & ~bad_pixel & ~dark).sum())
    parts = []
    if (nan & bad_pixel).any():
        parts.append(f"{int((nan & bad_pixel).sum())} with a NaN or infinite pixel")
    if (nan & dark).any():
        parts.append(f"{int((nan & dark).sum())} without flux (pixels sum to <= 0)")
    if other:
        cause = {
            "wcog": f"whose weight (fwhm={fwhm} px) leaves no positive flux, or whose centroid falls outside the box",
            "correlation": "whose correlation with the template has no peak inside the box",
            "tcog": "whose centroid falls outside the box (negative pixels)",
        }.get(method, "whose centroid falls outside the box (negative pixels)")
        parts.append(f"{other} {cause}")
    return f"{int(nan.sum())} lenslet box(es) give no centroid (NaN): " + "; ".join(parts)


def lenslet_boxes(frame, lenslet_pixels: int) -> np.ndarray:
    """The p x p box of every lenslet of a frame (rows, cols): shape (rows / p, cols / p, p, p),
    e.g. per-lenslet correlation templates from a reference frame.

    Parameters
    ----------
    frame : array-like
        One frame (rows, cols), counts.
    lenslet_pixels : int
        Pixels per lenslet side, p.

    Returns
    -------
    numpy.ndarray
        (rows / p, cols / p, p, p) float64.
    """
    a = _frames(frame, lenslet_pixels, "frame")
    if a.ndim != 2:
        raise ValueError(f"frame: expected one frame (rows, cols), got shape {a.shape}")
    p = int(lenslet_pixels)
    return a.reshape(a.shape[0] // p, p, a.shape[1] // p, p).swapaxes(1, 2).astype(float)


def lenslet_flux(frames, lenslet_pixels: int) -> np.ndarray:
    """Total counts of every lenslet box, (..., rows / p, cols / p).

    Parameters
    ----------
    frames : array-like
        Frames (..., rows, cols), counts.
    lenslet_pixels : int
        Pixels per lenslet side, p.

    Returns
    -------
    numpy.ndarray
        (..., rows / p, cols / p) float64, counts.
    """
    a = _frames(frames, lenslet_pixels)
    p = int(lenslet_pixels)
    *stack, rows, cols = a.shape
    return a.reshape(*stack, rows // p, p, cols // p, p).sum(axis=(-3, -1), dtype=float)


def valid_lenslets(frames, lenslet_pixels: int, fraction: float = 0.5) -> np.ndarray:
    """Lenslets lit well enough to centroid: flux (summed over a stack) at least
    ``fraction`` of the brightest lenslet's. Boolean (rows / p, cols / p).

    Parameters
    ----------
    frames : array-like
        Frames (..., rows, cols), counts (a stack is summed).
    lenslet_pixels : int
        Pixels per lenslet side, p.
    fraction : float
        The flux threshold, a fraction of the brightest lenslet's, in [0, 1].

    Returns
    -------
    numpy.ndarray
        Boolean (rows / p, cols / p).

    Raises
    ------
    ValueError
        NaN or infinite pixels, no light, or a fraction out of range.
    """
    if not validation.is_real(fraction) or not (0.0 <= fraction <= 1.0):
        raise ValueError(f"fraction: expected a fraction of the brightest lenslet's flux in [0, 1], got {fraction!r}")
    a = _frames(frames, lenslet_pixels)
    bad = ~np.isfinite(a)
    if bad.any():
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise ValueError(
            f"frames: expected finite pixel values, got {int(bad.sum())} NaN or infinite pixel(s) (the first at "
            f"index {where}); replace them (e.g. by 0 or a neighbour's value) or drop those frames"
        )
    flux = lenslet_flux(a, lenslet_pixels)
    flux = flux.reshape(-1, *flux.shape[-2:]).sum(axis=0)
    peak = flux.max()
    if not (np.isfinite(peak) and peak > 0):
        raise ValueError("frames: no lenslet has flux (every box sums to <= 0)")
    return flux >= fraction * peak


def phase_mask(kind: str, lenslets: np.ndarray) -> np.ndarray:
    """The mask of phase points a reconstructor takes for a mask of valid lenslets.

    Southwell: lenslets and phase points coincide (N x N), so the mask is the lenslet mask.
    Fried: lenslet [j, i] sits between phase points [j, i], [j, i+1], [j+1, i], [j+1, i+1]
    ((N-1) x (N-1) lenslets, N x N points); the phase points are the corners of valid
    lenslets. Where that would make an invalid lenslet's slope valid (all four corners
    valid: a notch in the pupil), the corner shared with the fewest valid lenslets is
    dropped (the first in row-major order on ties), until no invalid lenslet is used: the
    geometry's valid slopes are then exactly a subset of the valid lenslets.

    Parameters
    ----------
    kind : {"southwell", "fried"}
        The geometry.
    lenslets : array-like
        Boolean mask of valid lenslets: (N, N) for Southwell, (N - 1, N - 1) for Fried.

    Returns
    -------
    numpy.ndarray
        Boolean (N, N) mask of phase points, for ``Geometry(kind, N, mask=...)``.

    Raises
    ------
    ValueError
        Another geometry, or a mask that is not 2-D boolean.
    """
    lit = np.asarray(lenslets)
    if lit.dtype != bool or lit.ndim != 2 or lit.shape[0] != lit.shape[1]:
        raise ValueError(f"lenslets: expected a square boolean lenslet mask, got {lit.dtype} {lit.shape}")
    if kind == "southwell":
        return lit.copy()
    if kind != "fried":
        raise ValueError(f"kind: expected 'fried' or 'southwell' (Hudgin has no lenslet array), got {kind!r}")
    m = lit.shape[0]
    touching = np.zeros((m + 1, m + 1), dtype=int)  # valid lenslets at each phase point
    for dr in (0, 1):
        for dc in (0, 1):
            touching[dr : dr + m, dc : dc + m] += lit
    mask = touching > 0
    while True:
        used = mask[:-1, :-1] & mask[:-1, 1:] & mask[1:, :-1] & mask[1:, 1:]
        bad = np.argwhere(used & ~lit)
        if len(bad) == 0:
            return mask
        j, i = bad[0]
        corners = [(j, i), (j, i + 1), (j + 1, i), (j + 1, i + 1)]
        mask[min(corners, key=lambda c: touching[c])] = False
