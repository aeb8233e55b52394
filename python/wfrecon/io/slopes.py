"""Measured slopes from files: a .npz of ``sx`` and ``sy``, a .npy of stacked slope vectors, a
FITS file (image HDUs SX and SY, or a primary image of stacked slopes), or an AOT telemetry file;
``read_slopes`` is what ``wfrecon reconstruct`` reads and what a Python user calls.

Shapes follow the geometry (``wfrecon.conventions``): Fried sx, sy (N-1, N-1); Hudgin sx (N, N-1),
sy (N-1, N); Southwell (N, N); with a leading frame axis for a stack. N is taken from sx's shape
unless given (a stacked vector needs it). The pitch from the file (a ``pitch`` array in a .npz,
PITCH in a FITS header, the AOT telescope's diameter over its subaperture mask) unless given;
1 (slopes per pitch) when neither says.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
import zipfile
from pathlib import Path

import numpy as np

from .._core import Geometry
from ..system import validation
from .files import FileProblem, is_fits, read_fits

#: The units of slopes read from a file that does not state them.
FILE_UNITS = "the slopes' units x the pitch's (rad for rad/m and metres)"


@dataclasses.dataclass(frozen=True)
class Slopes:
    """Measured slopes and what they belong to. ``sx``, ``sy``: the geometry's shapes, with a
    leading frame axis for a stack, in rad/m (``units`` "rad") or in the units ``units`` says;
    ``geometry``: their geometry (pitch in metres where known, else 1); ``lit``: the valid-lenslet
    mask (lenslet rows, cols) when they came from camera frames; ``frames_shape``: the frames'.

    Parameters
    ----------
    sx, sy : numpy.ndarray
        The slopes, rad/m (or the units ``units`` says).
    geometry : Geometry
        Their geometry.
    units : str
        What the phase reconstructed from them is in.
    lit : numpy.ndarray, optional
        Valid-lenslet mask.
    frames_shape : tuple of int, optional
        The camera frames' shape.
    """

    sx: np.ndarray
    sy: np.ndarray
    geometry: Geometry
    units: str
    lit: np.ndarray | None = None
    frames_shape: tuple[int, ...] | None = None

    @property
    def valid_lenslets(self) -> int:
        """Valid lenslets used (slopes of the geometry)."""
        return int(self.geometry.slope_masks()[0].sum())


def read_slopes(path, kind: str, *, n: int | None = None, pitch: float | None = None, aot: bool = False) -> Slopes:
    """The slopes of a file (module notes).

    Parameters
    ----------
    path : str or pathlib.Path
        A .npz, .npy, FITS or (with ``aot``) AOT file.
    kind : {"fried", "hudgin", "southwell"}
        The geometry the slopes are of (AOT: "fried" or "southwell").
    n : int, optional
        Phase points per side (default from sx's shape; required for stacked vectors; not with AOT).
    pitch : float, optional
        Lenslet pitch, metres (default the file's, else 1).
    aot : bool
        Read an AOT telemetry file's first Shack-Hartmann (``wfrecon.io.aot.read_aot``).

    Returns
    -------
    Slopes
        sx, sy (a frame, or a stack), the geometry and the units.

    Raises
    ------
    FileProblem
        A file that is missing, unreadable, or whose arrays are not slopes of the geometry (a
        ValueError, naming the file and what was expected).
    ImportError
        An AOT file without aotpy.
    """
    path = Path(path)
    validation.choice(kind, "kind", ("fried", "hudgin", "southwell"))
    if n is not None:
        n = validation.integer(n, "n", 2, what="phase points per side")
    if pitch is not None:
        pitch = validation.positive(pitch, "pitch", "a lenslet pitch in metres")
    if not path.exists():
        raise FileProblem(f"{path}: no such file")
    if aot:
        return _from_aot(path, kind, n, pitch)
    if is_fits(path):
        g, sx, sy = _from_fits(path, kind, n, pitch)
    else:
        g, sx, sy = _from_numpy(path, kind, n, pitch)
    return Slopes(sx, sy, g, FILE_UNITS)


def _from_aot(path: Path, kind: str, n, pitch) -> Slopes:
    from .aot import read_aot

    if kind not in ("fried", "southwell"):
        raise FileProblem(f"{path}: an AOT file's lenslets are read as 'fried' or 'southwell', got {kind!r}")
    if n is not None:
        raise FileProblem(f"{path}: an AOT file's subaperture mask gives N and the slopes; drop n")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # aotpy's verification notes; a failure raises below
            sx, sy, g, units = read_aot(path, kind=kind)
    except ImportError:
        raise
    except Exception as e:  # noqa: BLE001 - aotpy raises its own kinds for files it cannot read
        raise FileProblem(f"{path}: not a readable AOT file ({type(e).__name__}: {e})") from None
    if pitch is not None:
        g = Geometry(g.kind, g.n, mask=g.mask, pitch=pitch)
    if sx.shape[0] == 1:
        sx, sy = sx[0], sy[0]
    return Slopes(sx, sy, g, f"the file's slope units ({units or 'not stated'}) x the pitch's")


def _load_numpy(path: Path):
    """np.load of a slope file, with an error that says what the file should be."""
    expected = "expected a .npz with arrays sx and sy, or a .npy of stacked slopes"
    if path.is_dir():
        raise FileProblem(f"{path}: is a folder ({expected})")
    try:
        return np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError, zipfile.BadZipFile) as e:
        reason = "it holds Python objects" if "allow_pickle" in str(e) or "pickle" in str(e) else type(e).__name__
        raise FileProblem(f"{path}: not a valid slope file ({reason}; {expected})") from None


def _numeric(array: np.ndarray, what: str, ndims: tuple[int, ...]) -> np.ndarray:
    if array.dtype.kind not in "fiu":
        raise FileProblem(f"{what}: expected real numbers, got an array of dtype {array.dtype}")
    if array.ndim not in ndims:
        dims = " or ".join(f"{d}-D" for d in ndims)
        raise FileProblem(f"{what}: expected a {dims} array, got shape {array.shape}")
    return array


def _geometry(path: Path, kind: str, n, sx: np.ndarray, mask, pitch) -> Geometry:
    # N from the shape of sx: Fried (N-1, N-1), Hudgin (N, N-1), Southwell (N, N).
    inferred = {"fried": sx.shape[-1] + 1, "hudgin": sx.shape[-2], "southwell": sx.shape[-1]}[kind]
    try:
        return Geometry(kind, n or inferred, mask=mask, pitch=1.0 if pitch is None else pitch)
    except (ValueError, TypeError) as e:
        raise FileProblem(f"{path}: {e}") from None


def _from_numpy(path: Path, kind: str, n, pitch):
    data = _load_numpy(path)
    if isinstance(data, np.lib.npyio.NpzFile):
        with data:
            if "sx" not in data or "sy" not in data:
                raise FileProblem(f"{path}: expected arrays 'sx' and 'sy', found {', '.join(data.files) or 'none'}")
            sx = _numeric(data["sx"], f"{path}: sx", (2, 3))
            sy = _numeric(data["sy"], f"{path}: sy", (2, 3))
            mask = data["mask"] if "mask" in data else None
            if pitch is None and "pitch" in data:
                p = data["pitch"]
                if p.shape != () or p.dtype.kind not in "fiu" or not (np.isfinite(p) and p > 0):
                    raise FileProblem(f"{path}: pitch: expected one finite number > 0, got {p!r}")
                pitch = float(p)
        return _geometry(path, kind, n, sx, mask, pitch), sx, sy
    return _stacked(path, kind, n, data, pitch)


def _from_fits(path: Path, kind: str, n, pitch):
    arrays, header = read_fits(path)
    if pitch is None and "PITCH" in header:
        value = header["PITCH"]
        number = float(value) if validation.is_real(value) else math.nan  # type: ignore[arg-type]
        if not (math.isfinite(number) and number > 0):
            raise FileProblem(f"{path}: PITCH: expected one finite number > 0, got {value!r}")
        pitch = number
    if "SX" in arrays and "SY" in arrays:
        sx = _numeric(arrays["SX"], f"{path}: SX", (2, 3))
        sy = _numeric(arrays["SY"], f"{path}: SY", (2, 3))
        return _geometry(path, kind, n, sx, arrays.get("MASK"), pitch), sx.astype(float), sy.astype(float)
    return _stacked(path, kind, n, next(iter(arrays.values())), pitch)


def _stacked(path: Path, kind: str, n, data, pitch):
    if n is None:
        raise FileProblem(f"{path}: a file of stacked slopes needs --n (N, the phase points per side)")
    vec = _numeric(data, f"{path}", (1, 2)).astype(float)
    try:
        g = Geometry(kind, n, pitch=1.0 if pitch is None else pitch)
    except (ValueError, TypeError) as e:
        raise FileProblem(str(e)) from None
    if vec.shape[-1] != g.n_slopes:
        raise FileProblem(f"{path}: expected {g.n_slopes} stacked slopes for {kind} N={n}, got {vec.shape[-1]}")
    sx, sy = g.split_slopes(vec)
    return g, sx, sy
