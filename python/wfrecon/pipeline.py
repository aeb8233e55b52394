"""The frames pipeline as two calls: camera frames -> slopes, and slopes -> phase and report.

``wfrecon reconstruct --images`` is these two calls between reading the options and writing
the files::

    slopes = wfr.pipeline.slopes_from_frames("frames.fits", 8, "southwell", reference="ref.fits",
                                             pitch=0.2, wavelength=600e-9, pixel_scale=0.5)
    result = wfr.pipeline.reconstruct(slopes, "map")   # phase (F, N, N), report, turbulence

Steps of ``slopes_from_frames`` (units in each docstring):

1. frames from a FITS/.npy/.npz path or an array, (rows, cols) or (F, rows, cols); a
   reference (flat wavefront) likewise, of the same frame size;
2. valid lenslets: flux of the reference (else the frames' mean) at least
   ``valid_fraction`` of the brightest lenslet's (``centroiding.valid_lenslets``);
3. centroids in pixels from the box centres (any ``centroiding.centroids`` method;
   correlation templates are the reference's or the frames' mean boxes), less the
   reference's (its frames' mean) when given;
4. the geometry of the valid lenslets (``centroiding.phase_mask``): Southwell, or Fried with
   the lenslets between its phase points;
5. every valid lenslet must have a centroid in every frame (ValueError naming the first one
   without), then pixels -> slopes: with ``pitch`` (m), ``wavelength`` (m) and
   ``pixel_scale`` (arcsec per pixel) a centroid of c pixels is the slope
   2π c pixel_scale / wavelength rad/m; without them the slopes stay in centroid pixels per
   pitch (the phase comes out in centroid pixels x pitches, and ``units`` says so).

``reconstruct`` builds the reconstructor by name (``reconstructors.build_reconstructor``;
``"map"`` with r0, L0 and the noise from ``estimate_turbulence`` on the frames' own slopes),
reconstructs every frame, and reports per frame the rms (piston removed), peak-to-valley
and Noll Zernike coefficients 1..21 over the valid points (``files.phase_report``).
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import numpy as np

from ._core import Geometry, Reconstructor
from .io.slopes import Slopes
from .reconstruction.optimal import MAP
from .reconstruction.registry import REGISTRY, build_reconstructor
from .sensing.centroiding import METHOD_PARAMETERS, centroids, lenslet_boxes, phase_mask, valid_lenslets
from .system import validation

#: Radians of angle per arcsecond.
ARCSEC = math.pi / (180 * 3600)
#: Lenslets used: flux at least this fraction of the brightest lenslet's.
DEFAULT_VALID_FRACTION = 0.5
#: The reconstructors ``reconstruct`` takes by name (the command line's --method).
#: The registry's phase reconstructors that need no prior, and "map" with the turbulence
#: estimated from the frames.
PIPELINE_METHODS = (*(n for n, e in REGISTRY.items() if e.output == "phase" and not e.prior), "map")
#: Units of slopes and phase without the optics (pixel scale, wavelength, pitch).
PIXEL_UNITS = "centroid px x pitch (x 2 pi pixel_scale pitch / wavelength for rad)"


@dataclasses.dataclass(frozen=True)
class Reconstruction:
    """What ``reconstruct`` gave: ``phase`` (N, N) or (F, N, N), NaN outside the mask, in
    ``units`` (radians for slopes in rad/m and a pitch in metres); ``report``: per frame
    {"rms", "pv", "zernike"} in the phase's units; ``turbulence``: {"r0", "L0", "noise"}
    (m, m, rad/m) when MAP estimated them, else None; ``reconstructor`` the one used.

    Parameters
    ----------
    phase : numpy.ndarray
        (N, N) or (F, N, N), in ``units``.
    geometry : Geometry
        The geometry reconstructed on.
    method : str
        The reconstructor's name.
    units : str
        The phase's units.
    report : list of dict
        Per frame {"rms", "pv", "zernike"}.
    turbulence : dict, optional
        {"r0", "L0", "noise"} when MAP estimated them.
    reconstructor : Reconstructor
        The reconstructor used.
    """

    phase: np.ndarray
    geometry: Geometry
    method: str
    units: str
    report: list[dict]
    turbulence: dict | None
    reconstructor: Reconstructor


def _frames_of(frames, what: str) -> tuple[np.ndarray, str]:
    """An array of frames and a name for messages, from a path or an array."""
    if isinstance(frames, (str, Path)):
        from .io.files import read_frames

        path = Path(frames)
        return read_frames(path), str(path)
    return np.asarray(frames), what


def slopes_from_frames(
    frames,
    lenslet_pixels: int,
    kind: str,
    *,
    reference=None,
    centroid: str = "cog",
    threshold: float | None = None,
    fwhm: float | None = None,
    window: int | None = None,
    valid_fraction: float = DEFAULT_VALID_FRACTION,
    pitch: float | None = None,
    wavelength: float | None = None,
    pixel_scale: float | None = None,
) -> Slopes:
    """Slopes of camera frames (the module notes' steps 1-5).

    Parameters
    ----------
    frames : str, Path or array
        Camera frames, (rows, cols) or (F, rows, cols), in counts; a FITS, .npy or .npz path.
    lenslet_pixels : int
        Pixels per lenslet side, p.
    kind : {"southwell", "fried"}
        The geometry of the lenslet array.
    reference : str, Path or array, optional
        Frames of a flat wavefront, the same frame size; their centroids are subtracted.
    centroid : str
        A ``wfrecon.centroids`` method.
    threshold, fwhm, window : optional
        The method's parameter: ``threshold`` (fraction of each lenslet's peak) for "tcog",
        ``fwhm`` (pixels) for "wcog", ``window`` (pixels) for "brightest".
    valid_fraction : float
        Lenslets used: flux at least this fraction of the brightest lenslet's.
    pitch, wavelength, pixel_scale : float, optional
        Lenslet pitch (m), wavelength (m) and pixel scale (arcsec per pixel), all three or
        none: with them the slopes are in rad/m, without them in centroid pixels per pitch.

    Returns
    -------
    Slopes
        ``sx``, ``sy`` (the geometry's shapes, with the frame axis), the valid lenslets'
        geometry, the units and the valid-lenslet mask.

    Raises
    ------
    ValueError
        Options that do not go together, frames that are not whole lenslets, NaN pixels, no
        usable pupil, or a valid lenslet without a centroid (naming the first).
    TypeError
        Values of the wrong kind (complex frames, say).
    """
    if kind not in ("southwell", "fried"):
        raise ValueError(f"kind: expected 'southwell' or 'fried' (a lenslet array), got {kind!r}")
    optics = {"pitch": pitch, "wavelength": wavelength, "pixel_scale": pixel_scale}
    missing = [k for k, v in optics.items() if v is None]
    if 0 < len(missing) < 3:
        raise ValueError(f"pitch, wavelength and pixel_scale go together: missing {', '.join(missing)}")
    for name, value in optics.items():
        if value is not None and not (validation.is_real(value) and math.isfinite(value) and value > 0):
            raise ValueError(f"{name}: expected a finite number > 0, got {value!r}")
    own = {"threshold": threshold, "fwhm": fwhm, "window": window}
    needed = {method: name for name, method in METHOD_PARAMETERS.items() if name in own}
    if centroid in needed and own[needed[centroid]] is None:
        raise ValueError(f"centroid {centroid!r} needs {needed[centroid]}=")
    data, source = _frames_of(frames, "frames")
    p = lenslet_pixels
    if data.ndim not in (2, 3):
        raise ValueError(f"{source}: expected a frame (rows, cols) or a cube (frames, rows, cols), got {data.shape}")
    if data.ndim == 3 and data.shape[0] == 0:
        raise ValueError(f"{source}: expected at least one frame, got a cube of 0 frames")
    rows, cols = data.shape[-2:]
    p = validation.integer(p, "lenslet_pixels", 2, what="pixels per lenslet side")
    if rows % p or cols % p:
        raise ValueError(
            f"{source}: a frame of {rows} x {cols} pixels is not a whole number of {p} x {p}-pixel lenslets"
        )
    if rows != cols:
        raise ValueError(f"{source}: expected a square lenslet array, got {rows // p} x {cols // p} lenslets")
    ref = None
    if reference is not None:
        ref, ref_source = _frames_of(reference, "reference")
        if ref.shape[-2:] != data.shape[-2:]:
            raise ValueError(
                f"{ref_source}: expected frames of {rows} x {cols} pixels like {source}, got {ref.shape[-2:]}"
            )
    base = (ref if ref is not None else data).astype(float)
    base = base if base.ndim == 2 else base.mean(axis=0)
    try:
        lit = valid_lenslets(base, p, valid_fraction)
    except ValueError as e:
        raise ValueError(f"{'reference' if ref is not None else source}: {e}") from None
    options: dict = {k: v for k, v in own.items() if v is not None}
    if centroid == "correlation":
        options["template"] = lenslet_boxes(base, p)
    with warnings.catch_warnings():  # dark lenslets outside the pupil are expected; the valid ones are checked
        warnings.simplefilter("ignore", RuntimeWarning)
        cx, cy = centroids(data, p, method=centroid, **options)
        if ref is not None:
            rx, ry = centroids(ref, p, method=centroid, **options)
            if rx.ndim == 3:
                rx, ry = np.nanmean(rx, axis=0), np.nanmean(ry, axis=0)
            cx, cy = cx - rx, cy - ry
    mask = phase_mask(kind, lit)
    n = lit.shape[0] if kind == "southwell" else lit.shape[0] + 1
    h, scale, units = 1.0, 1.0, PIXEL_UNITS  # no optics: slopes in centroid pixels per pitch
    if pitch is not None and wavelength is not None and pixel_scale is not None:
        h, scale, units = float(pitch), 2 * math.pi * pixel_scale * ARCSEC / wavelength, "rad"
    try:
        g = Geometry(kind, n, mask=mask, pitch=h)
    except ValueError as e:
        raise ValueError(f"{source}: the valid lenslets give no usable pupil ({e})") from None
    used = g.slope_masks()[0]
    bad = ~np.isfinite(cx[..., used]) | ~np.isfinite(cy[..., used])
    if bad.any():
        where = np.argwhere(bad)[0]
        raise ValueError(
            f"{source}: {int(bad.sum())} centroid(s) of valid lenslets have no flux (first: frame "
            f"{where[0] if bad.ndim > 1 else 0}); raise valid_fraction or check the frames"
        )
    return Slopes(cx * scale, cy * scale, g, units, lit=lit, frames_shape=tuple(data.shape))


def reconstruct(slopes: Slopes, method: str = "lsq", *, boundary: str | None = None, n_modes: int | None = None):
    """The phase and report of measured slopes.

    Parameters
    ----------
    slopes : Slopes
        From ``slopes_from_frames`` (or made from slope files, as the command line does).
    method : {"lsq", "fourier", "map", "cured"}
        The reconstructor (``reconstructors.build_reconstructor``). "map" estimates r0, L0
        and the noise from the slopes' frames (``estimate_turbulence``): a stack of frames in
        rad/m is needed.
    boundary : str, optional
        The Fourier boundary, for "fourier" only (default "extension").
    n_modes : int, optional
        Noll Zernike modes in the report (default 21).

    Returns
    -------
    Reconstruction
        The phase (N, N) or (F, N, N) in the slopes' units times the pitch's (rad for rad/m
        and metres), NaN outside the mask; per frame rms, PV and Zernike coefficients; the
        estimated turbulence for "map".

    Raises
    ------
    ValueError
        An unknown method, "map" without a stack of frames in rad/m, or a boundary for another
        method than "fourier".
    """
    from .atmosphere.estimation import estimate_turbulence
    from .io.files import REPORT_MODES, phase_report

    if method not in PIPELINE_METHODS:
        raise ValueError(f"method: expected one of {', '.join(map(repr, PIPELINE_METHODS))}, got {method!r}")
    if boundary is not None and method != "fourier":
        raise ValueError(f"boundary: applies to method 'fourier', got method {method!r}; drop it")
    g, sx, sy = slopes.geometry, slopes.sx, slopes.sy
    turbulence = None
    rec: Reconstructor
    if method == "map":
        if sx.ndim != 3 or sx.shape[0] < 2:
            raise ValueError("method 'map' estimates r0, L0 and the noise from the frames: expected a stack of frames")
        if slopes.units == PIXEL_UNITS:
            raise ValueError("method 'map' needs slopes in rad/m: give the optics (pitch, wavelength, pixel_scale)")
        est = estimate_turbulence(sx, sy, g)
        turbulence = {"r0": est.r0, "L0": est.L0, "noise": est.noise}
        # "auto": dense (the lenslet model) where it fits, else sparse with a warning.
        rec = MAP(g, r0=est.r0, L0=est.L0, noise=max(est.noise, 0.0), aliasing=True, method="auto")
    else:
        rec = (
            build_reconstructor(method, g, boundary=boundary) if method == "fourier" else build_reconstructor(method, g)
        )
    phase = rec.reconstruct(sx, sy)
    report = phase_report(phase, g.mask, REPORT_MODES if n_modes is None else n_modes)
    return Reconstruction(phase, g, method, slopes.units, report, turbulence, rec)
