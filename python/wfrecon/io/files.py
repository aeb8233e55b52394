"""Files in and out of ``wfrecon reconstruct``: FITS (astropy.io.fits), .npy and .npz arrays,
the phase written with its parameters, and the report beside it (a JSON of rms, PV and
Zernike coefficients per frame, and a PNG of the phase).
"""

from __future__ import annotations

import json
import zipfile
from pathlib import Path

import numpy as np

from ..zernike import fit as zernike_fit

FITS_SUFFIXES = (".fits", ".fit", ".fts", ".fits.gz")
#: Zernike modes in the report (Noll 1 .. 21: up to the fifth radial order).
REPORT_MODES = 21


class FileProblem(ValueError):
    """A file that is missing or not what it should be (the CLI's exit 2)."""


def is_fits(path: Path) -> bool:
    return any(str(path).lower().endswith(s) for s in FITS_SUFFIXES)


def read_fits(path: Path) -> tuple[dict[str, np.ndarray], dict[str, object]]:
    """Every HDU of a FITS file that holds an array, by EXTNAME ("PRIMARY" for the first),
    and the primary header updated with the first data HDU's.

    Parameters
    ----------
    path : pathlib.Path
        A FITS file.

    Returns
    -------
    arrays : dict
        EXTNAME -> numpy.ndarray.
    header : dict
        Keyword -> value.

    Raises
    ------
    ValueError
        A file that is not FITS, naming it.
    """
    from astropy.io import fits

    if not path.exists():
        raise FileProblem(f"{path}: no such file")
    if path.is_dir():
        raise FileProblem(f"{path}: is a folder, expected a FITS file")
    try:
        with fits.open(path, memmap=False) as hdus:
            arrays, header, primary = {}, None, dict(hdus[0].header)
            for i, hdu in enumerate(hdus):
                data = getattr(hdu, "data", None)
                if data is None or not isinstance(data, np.ndarray) or data.dtype.names is not None:
                    continue  # empty primary HDUs and tables
                arrays[hdu.name or f"HDU{i}"] = np.array(data)
                if header is None:
                    header = dict(hdu.header)
    except (OSError, ValueError, TypeError, EOFError) as e:
        raise FileProblem(f"{path}: not a readable FITS file ({type(e).__name__}: {e})") from None
    if not arrays:
        raise FileProblem(f"{path}: the FITS file holds no image data (every HDU is empty or a table)")
    return arrays, {**primary, **(header or {})}


def read_frames(path: Path) -> np.ndarray:
    """Camera frames from FITS (the first HDU with an image), .npy, or .npz (the array
    'frames', or its only array): (rows, cols) or (F, rows, cols).

    Parameters
    ----------
    path : pathlib.Path
        A FITS, .npy or .npz file.

    Returns
    -------
    numpy.ndarray
        (rows, cols) or (F, rows, cols), as stored.

    Raises
    ------
    ValueError
        A file that is not readable as frames, naming it.
    """
    if is_fits(path):
        arrays, _ = read_fits(path)
        frames = next(iter(arrays.values()))
    elif path.suffix in (".npy", ".npz"):
        if not path.exists():
            raise FileProblem(f"{path}: no such file")
        try:
            data = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
            raise FileProblem(f"{path}: not a readable {path.suffix} file ({type(e).__name__})") from None
        if isinstance(data, np.lib.npyio.NpzFile):
            with data:
                if "frames" in data.files:
                    frames = data["frames"]
                elif len(data.files) == 1:
                    frames = data[data.files[0]]
                else:
                    raise FileProblem(f"{path}: expected an array 'frames', found {', '.join(data.files) or 'none'}")
        else:
            frames = data
    else:
        raise FileProblem(f"{path}: expected a .fits, .npy or .npz file of camera frames")
    if frames.dtype.kind not in "fiu":
        raise FileProblem(f"{path}: expected real pixel values, got an array of dtype {frames.dtype}")
    if frames.ndim not in (2, 3):
        raise FileProblem(
            f"{path}: expected a frame (rows, cols) or a cube (frames, rows, cols), got shape {frames.shape}"
        )
    return frames


def write_phase(out: Path, phase: np.ndarray, header: dict[str, tuple[object, str | None]]) -> None:
    """The phase (N, N) or (F, N, N) to ``out``: FITS with ``header`` (key: (value, comment);
    NaN outside the mask), or .npy.

    Parameters
    ----------
    out : pathlib.Path
        The file: FITS (.fits, .fit, .fts, .fits.gz) or .npy.
    phase : numpy.ndarray
        (N, N) or (F, N, N), radians (or the units ``header`` states).
    header : dict
        FITS keyword -> (value, comment).
    """
    if is_fits(out):
        from astropy.io import fits

        hdu = fits.PrimaryHDU(np.asarray(phase, dtype=np.float64))
        for key, (value, comment) in header.items():
            hdu.header[key] = (fits_value(value), None if comment is None else fits_value(comment))
        hdu.writeto(out, overwrite=True)
    else:
        np.save(out, phase)


def phase_report(phase: np.ndarray, mask: np.ndarray, n_modes: int = REPORT_MODES) -> list[dict[str, object]]:
    """Per frame: rms (piston removed) and peak-to-valley over ``mask``, and the Zernike
    coefficients (Noll 1 .. n_modes, ``wfrecon.zernike`` conventions, the phase's units; fewer
    when the mask's points cannot tell that many apart). Any finite scale (1e-200 to 1e200 rad)
    gives its own numbers.

    Parameters
    ----------
    phase : numpy.ndarray
        (N, N) or (F, N, N), radians.
    mask : numpy.ndarray
        Boolean (N, N): the points reported.
    n_modes : int
        Zernike modes, Noll 1 .. n_modes.

    Returns
    -------
    list of dict
        One {"rms", "pv", "zernike"} per frame, in the phase's units.
    """
    from ..system.validation import to_unit

    frames = phase.reshape(-1, *phase.shape[-2:])
    if frames.shape[0] == 0:
        return []
    modes = min(n_modes, int(mask.sum()))
    while modes > 1:  # the modes the mask's points can tell apart (zernike.fit refuses more)
        try:
            zernike_fit(np.zeros(mask.shape), mask, modes)
            break
        except ValueError:
            modes -= 1
    # Each frame by a power of two first (exact): the squares of 1e200 overflow and those of
    # 1e-200 underflow; the report is in the phase's own scale.
    report = []
    for frame in frames:
        v, exponent = to_unit(frame[mask])
        c = zernike_fit(np.where(mask, np.ldexp(np.nan_to_num(frame), -exponent), np.nan), mask, modes)
        with np.errstate(over="ignore"):
            report.append({
                "rms": float(np.ldexp(np.std(v), exponent)),
                "pv": float(np.ldexp(v.max() - v.min(), exponent)),
                "zernike": [float(x) for x in np.ldexp(c, exponent)],
            })  # fmt: skip
    return report


def write_report(path: Path, report: dict[str, object]) -> None:
    """The report as standard JSON: a number that is not finite (an outer scale of inf, a score
    of NaN) is written as the string "inf", "-inf" or "nan" (JSON has no such numbers; Python's
    ``Infinity`` is not JSON)."""
    path.write_text(json.dumps(_json_safe(report), indent=1, allow_nan=False) + "\n")


def _json_safe(value):
    if isinstance(value, float) and not np.isfinite(value):
        return "nan" if np.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    return value


def fits_value(value):
    """A FITS card's value: floats that are not finite as the strings "inf", "-inf", "nan" (FITS
    has no such numbers), text as ASCII (FITS cards hold no other; other characters as
    backslash escapes)."""
    if isinstance(value, float) and not np.isfinite(value):
        return "nan" if np.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):
        return value.encode("ascii", "backslashreplace").decode("ascii")
    return value


def plot_phase(path: Path, phase: np.ndarray, units: str, title: str) -> None:
    """The phase map (or the first frame and the mean of a cube) with colour bars."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = (
        [(phase, title)]
        if phase.ndim == 2
        else [(phase[0], "frame 0"), (phase.mean(axis=0), f"mean of {len(phase)} frames")]
    )
    fig, axes = plt.subplots(1, len(panels), figsize=(4.6 * len(panels), 4), squeeze=False)
    for ax, (image, name) in zip(axes[0], panels, strict=True):
        shown = ax.imshow(image, origin="lower", cmap="RdBu_r", interpolation="nearest")
        ax.set_title(name)
        ax.set_xlabel("x (column)")
        ax.set_ylabel("y (row)")
        fig.colorbar(shown, ax=ax, label=f"phase ({units})")
    if phase.ndim == 3:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def write_interaction_matrix(path: Path, im, geometry) -> None:
    """An interaction matrix to FITS: the dense matrix (n_slopes, n_actuators) in the primary
    HDU (rad per pitch unit per radian of command), the geometry's mask in the "MASK" HDU, and
    the geometry in the header (GEOMETRY, N, PITCH), so ``read_interaction_matrix`` rebuilds
    both.

    Parameters
    ----------
    path : pathlib.Path
        A FITS file name (written atomically: a temporary file, then renamed).
    im : scipy.sparse array or array-like
        (geometry.n_slopes, geometry.n_phase).
    geometry : Geometry
        The sensor's geometry (its valid phase points are the actuators).

    Raises
    ------
    ValueError
        A matrix whose shape is not the geometry's.
    """
    import os

    import scipy.sparse as sp
    from astropy.io import fits

    a = im.toarray() if sp.issparse(im) else np.asarray(im, dtype=float)
    if a.shape != (geometry.n_slopes, geometry.n_phase):
        raise ValueError(
            f"im: expected shape ({geometry.n_slopes}, {geometry.n_phase}) (the geometry's valid slopes x "
            f"phase points), got {a.shape}"
        )
    primary = fits.PrimaryHDU(a.astype(np.float64))
    primary.header["GEOMETRY"] = (geometry.kind, "wfrecon sampling geometry")
    primary.header["N"] = (geometry.n, "phase points (actuators) per side")
    primary.header["PITCH"] = (geometry.pitch, "lenslet pitch (m)")
    primary.header["BUNIT"] = ("rad/m/rad", "slope per radian of command")
    primary.header["CONTENT"] = ("interaction matrix", "rows: stacked valid slopes; cols: valid actuators")
    mask = fits.ImageHDU(geometry.mask.astype(np.uint8), name="MASK")
    path = Path(path)
    partial = path.with_name(path.name + ".partial")
    fits.HDUList([primary, mask]).writeto(partial, overwrite=True)
    os.replace(partial, path)


def read_interaction_matrix(path: Path):
    """An interaction matrix written by ``write_interaction_matrix``.

    Parameters
    ----------
    path : pathlib.Path
        The FITS file.

    Returns
    -------
    im : scipy.sparse.csr_array
        (n_slopes, n_actuators).
    geometry : Geometry
        The geometry it was measured on.

    Raises
    ------
    ValueError
        A file that is not such a matrix, or whose matrix does not match its geometry.
    """
    import scipy.sparse as sp

    from .._core import Geometry

    arrays, header = read_fits(Path(path))
    try:
        kind, n, pitch = str(header["GEOMETRY"]), int(str(header["N"])), float(str(header["PITCH"]))
        matrix, mask = arrays["PRIMARY"], arrays["MASK"].astype(bool)
    except (KeyError, TypeError, ValueError):
        raise FileProblem(
            f"{path}: not an interaction matrix file (expected GEOMETRY, N, PITCH and a MASK HDU)"
        ) from None
    geometry = Geometry(kind, n, mask=mask, pitch=pitch)
    if matrix.shape != (geometry.n_slopes, geometry.n_phase):
        raise FileProblem(
            f"{path}: a {matrix.shape} matrix for a geometry of {geometry.n_slopes} slopes and "
            f"{geometry.n_phase} actuators (mismatched interaction matrix)"
        )
    return sp.csr_array(matrix.astype(np.float64)), geometry  # FITS is big-endian
