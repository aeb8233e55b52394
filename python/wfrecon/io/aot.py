"""AO telemetry in the AO Telemetry (AOT) standard, through ``aotpy`` (``pip install
'wfrecon[aot]'``): a loop's telemetry written as an AOT FITS file, and the measurements and
subaperture mask of any AOT file read back as slopes of a wfrecon geometry.

Mapping (AOT's conventions on the left):

* the Shack-Hartmann's ``subaperture_mask`` (s x s, -1 invalid, else the subaperture's index in
  the measurements) is the geometry's lenslet grid: Fried, N = s + 1 phase points per side, the
  phase mask ``phase_mask("fried", lenslets)`` (or Southwell, N = s, with ``kind="southwell"``);
  the index map fixes the order of the measurements, whatever it is;
* ``measurements`` (t x 2 x s_v: x then y per valid subaperture) are the slopes, in the file's
  units (wfrecon writes rad/m). Measurements in detector pixels (unit "pix", "pixel" or
  "pixels", as real instruments record them) are turned into rad/m when the file gives the
  sensor's ``wavelength`` and its detector's ``pixel_scale`` (rad per pixel): a centroid shift of
  c pixels is a wavefront tilt of c x pixel_scale radians, a phase slope of
  2 pi c pixel_scale / wavelength rad/m;
* the lenslet pitch: AOT has none in metres (``subaperture_size`` is the subapertures' size in
  detector *pixels*); the main telescope's ``enclosing_diameter`` (m) over the subaperture mask's
  side s is the pitch (the mask spans the pupil), 1 (pitch units) when the file gives no
  diameter. ``write_aot`` writes the diameter as pitch x s and ``subaperture_size`` as the
  sensor's pixels per lenslet (diffractive optics; a geometric sensor has no detector, so none);
* actuator coordinates (m) are measured from the pupil's centre, x along the columns: phase point
  [r, c] at ((c - (N - 1)/2) h, (r - (N - 1)/2) h), as ``wfrecon.system.pupil`` places them;
* the loop's ``commands`` (t x a_v) are in metres of optical path in AOT: wfrecon's radians
  times wavelength / 2 pi; its ``interaction_matrix`` is s_v x 2 x a_v (slopes per metre of
  command); ``framerate`` in Hz and ``delay`` in frames.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .._core import Geometry
from ..sensing.centroiding import phase_mask
from ..system import validation

#: Measurement units read as detector pixels (AOT leaves the unit to the user).
PIXEL_UNITS = ("pix", "pixel", "pixels", "px")


def _aotpy():
    try:
        import aotpy
    except ImportError:
        raise ImportError("AOT files need aotpy: pip install 'wfrecon[aot]'") from None
    return aotpy


def index_map(geometry: Geometry) -> np.ndarray:
    """The AOT subaperture mask of a Fried or Southwell geometry: the lenslets of its valid
    slopes numbered in C order, -1 elsewhere.

    Parameters
    ----------
    geometry : Geometry
        Fried or Southwell.

    Returns
    -------
    numpy.ndarray
        int32 (lenslet rows, lenslet cols).

    Raises
    ------
    ValueError
        A Hudgin geometry (no lenslet array), or one whose x and y slopes sit on different
        lenslets.
    """
    if geometry.kind == "hudgin":
        raise ValueError("geometry: AOT describes a Shack-Hartmann's lenslets; Hudgin has none (fried or southwell)")
    mx, my = geometry.slope_masks()
    if not np.array_equal(mx, my):
        raise ValueError("geometry: its valid x and y slopes sit on different lenslets")
    out = np.full(mx.shape, -1, np.int32)
    out[mx] = np.arange(int(mx.sum()))
    return out


def write_aot(path, result, loop, interaction_matrix=None, *, name: str = "wfrecon loop", overwrite: bool = False):
    """A loop's telemetry as an AOT file (module notes for the units).

    Parameters
    ----------
    path : str or pathlib.Path
        The file (.fits).
    result : LoopResult
        A run with ``telemetry=True``.
    loop : Loop
        The loop that made it (its sensor, mirror, rate, delay and wavelength).
    interaction_matrix : scipy.sparse array or array-like, optional
        (n_slopes, n_actuators) in rad/m per radian of command, written in AOT's units.
    name : str
        The system's name in the file.
    overwrite : bool
        Replace an existing file (default: refuse it).

    Raises
    ------
    ValueError
        A result without telemetry, an interaction matrix of another shape, or an existing file
        without ``overwrite``.
    TypeError
        A complex or non-numeric interaction matrix.
    ImportError
        Without aotpy.
    """
    path = Path(path)
    if path.exists() and not validation.boolean(overwrite, "overwrite"):
        raise ValueError(f"{path} exists: choose another path or pass overwrite=True")
    aotpy = _aotpy()
    if result.slopes is None or result.commands is None:
        raise ValueError("result: expected a run with telemetry=True (its slopes and commands)")
    g = loop.sensor.geometry
    mask = index_map(g)
    n_sub = int((mask >= 0).sum())
    per_metre = None
    metres_per_radian = loop.wavelength / (2 * np.pi)
    if interaction_matrix is not None:
        import scipy.sparse as sp

        a = interaction_matrix.toarray() if sp.issparse(interaction_matrix) else interaction_matrix
        a = validation.finite_array(a, "interaction_matrix", "slopes per radian of command")
        if a.shape != (g.n_slopes, g.n_phase):
            raise ValueError(
                f"interaction_matrix: expected shape ({g.n_slopes}, {g.n_phase}) (the loop's valid slopes x its "
                f"actuators), got {a.shape}" + (": transposed?" if a.shape == (g.n_phase, g.n_slopes) else "")
            )
        per_metre = a.reshape(2, n_sub, -1).transpose(1, 0, 2) / metres_per_radian  # s_v x d x a_v
    t = result.slopes.shape[0]
    measurements = result.slopes.reshape(t, 2, n_sub)  # stacked: all x, then all y, same lenslet order
    sensor = loop.sensor
    telescope = aotpy.MainTelescope(uid="telescope", enclosing_diameter=float(g.pitch * mask.shape[0]))
    star = aotpy.NaturalGuideStar(uid="NGS")
    wfs = aotpy.ShackHartmann(
        uid="WFS",
        source=star,
        n_valid_subapertures=n_sub,
        measurements=aotpy.Image("WFS measurements", measurements.astype(np.float64), unit="rad/m"),
        subaperture_mask=aotpy.Image("WFS subaperture mask", mask),
        subaperture_size=float(sensor.lenslet_pixels) if sensor.optics == "diffractive" else None,
        wavelength=float(loop.wavelength),
        centroiding_algorithm=sensor.centroid if sensor.optics == "diffractive" else "geometric",
    )
    centre = (g.n - 1) / 2
    actuators = np.argwhere(g.mask)
    mirror = aotpy.DeformableMirror(
        uid="DM",
        telescope=telescope,
        n_valid_actuators=int(g.mask.sum()),
        actuator_coordinates=[
            aotpy.Coordinates(float((c - centre) * g.pitch), float((r - centre) * g.pitch)) for r, c in actuators
        ],
    )
    control = aotpy.ControlLoop(
        uid="loop",
        input_sensor=wfs,
        commanded_corrector=mirror,
        commands=aotpy.Image("DM commands", result.commands * metres_per_radian, unit="m"),
        framerate=float(loop.atmosphere.rate),
        delay=float(loop.delay),
    )
    if per_metre is not None:
        control.interaction_matrix = aotpy.Image("interaction matrix", per_metre, unit="rad/m/m")
    system = aotpy.AOSystem(
        ao_mode="SCAO",
        name=name,
        main_telescope=telescope,
        sources=[star],
        wavefront_sensors=[wfs],
        wavefront_correctors=[mirror],
        loops=[control],
    )
    system.write_to_file(path, overwrite=bool(overwrite))


def check_index_map(mask, n_valid: int | None = None) -> np.ndarray:
    """An AOT subaperture mask checked: a square integer array, -1 at invalid cells and each of
    0 .. s_v - 1 exactly once elsewhere (s_v the valid cells, or ``n_valid`` when the file states
    it).

    Parameters
    ----------
    mask : array-like
        The subaperture mask.
    n_valid : int, optional
        The file's ``n_valid_subapertures``.

    Returns
    -------
    numpy.ndarray
        int64 (s, s).

    Raises
    ------
    ValueError
        A mask that is not square, not integer, or whose indices repeat, skip or leave the range.
    """
    m = np.asarray(mask)
    if m.ndim != 2 or m.shape[0] != m.shape[1] or m.shape[0] < 1:
        raise ValueError(f"subaperture_mask: expected a square (s, s) index map, got shape {m.shape}")
    if m.dtype.kind not in "iu":
        if m.dtype.kind != "f" or not np.all(np.isfinite(m)) or not np.all(m == np.round(m)):
            raise ValueError(f"subaperture_mask: expected integer indices (-1 for invalid cells), got dtype {m.dtype}")
        m = m.astype(np.int64)
    m = m.astype(np.int64)
    valid = m >= 0
    count = int(valid.sum())
    if np.any(m < -1):
        raise ValueError(f"subaperture_mask: expected -1 or an index >= 0, got {int(m.min())}")
    if n_valid is not None and int(n_valid) != count:
        raise ValueError(f"subaperture_mask: {count} valid cells, but the file states n_valid_subapertures = {n_valid}")
    indices = np.sort(m[valid])
    if not np.array_equal(indices, np.arange(count)):
        repeated = indices[1:][indices[1:] == indices[:-1]]
        what = f"index {int(repeated[0])} used twice" if repeated.size else f"indices outside 0 .. {count - 1}"
        raise ValueError(
            f"subaperture_mask: expected each of 0 .. {count - 1} once over the {count} valid cells, got {what}"
        )
    return m


def read_aot(path, *, kind: str = "fried", sensor: int = 0):
    """The slopes of an AOT file's Shack-Hartmann as frames of a wfrecon geometry (module notes).

    Parameters
    ----------
    path : str or pathlib.Path
        An AOT FITS file.
    kind : {"fried", "southwell"}
        The geometry the lenslets are read as (module notes).
    sensor : int
        Which of the file's wavefront sensors.

    Returns
    -------
    sx, sy : numpy.ndarray
        (t, rows, cols) slopes, NaN at invalid lenslets: rad/m when the file's units are rad/m or
        detector pixels with the optics to convert them, else the file's units.
    geometry : Geometry
        The lenslets' geometry, pitch the telescope's enclosing diameter over the mask's side
        (metres), or 1 when the file has no diameter.
    units : str
        The slopes' unit ("rad/m" after a conversion from pixels; the file's as stated, "" when
        it states none).

    Raises
    ------
    ValueError
        No such sensor, no measurements or subaperture mask, a mask that is not a valid index
        map, or measurements that do not match the mask.
    ImportError
        Without aotpy.
    """
    kind = validation.choice(kind, "kind", ("fried", "southwell"))
    aotpy = _aotpy()
    system = aotpy.AOSystem.read_from_file(Path(path))
    sensors = system.wavefront_sensors
    index = validation.integer(sensor, "sensor", 0)
    if index >= len(sensors):
        raise ValueError(f"sensor: the file has {len(sensors)} wavefront sensor(s), got index {index}")
    wfs = sensors[index]
    if wfs.measurements is None or wfs.subaperture_mask is None:
        raise ValueError(f"{path}: sensor {wfs.uid!r} has no measurements or no subaperture mask")
    mask = check_index_map(wfs.subaperture_mask.data, wfs.n_valid_subapertures)
    data = validation.real_array(wfs.measurements.data, "measurements")
    if data.ndim == 2:
        data = data[None]
    n_sub = int((mask >= 0).sum())
    if data.ndim != 3 or data.shape[1:] != (2, n_sub):
        raise ValueError(
            f"{path}: measurements of shape {data.shape}, expected (t, 2, {n_sub}) for a mask of {n_sub} "
            "valid subapertures"
        )
    units = (wfs.measurements.unit or "").strip()
    pixel_scale = getattr(wfs.detector, "pixel_scale", None) if wfs.detector is not None else None
    if units.lower() in PIXEL_UNITS and wfs.wavelength and pixel_scale:
        data = data * (2 * np.pi * float(pixel_scale) / float(wfs.wavelength))
        units = "rad/m"
    lenslets = mask >= 0
    sx = np.full((data.shape[0], *mask.shape), np.nan)
    sy = np.full_like(sx, np.nan)
    rows, cols = np.nonzero(lenslets)
    order = mask[rows, cols]
    sx[:, rows, cols] = data[:, 0, order]
    sy[:, rows, cols] = data[:, 1, order]
    diameter = getattr(system.main_telescope, "enclosing_diameter", None)
    pitch = float(diameter) / mask.shape[0] if diameter else 1.0
    if kind == "fried":
        geometry = Geometry("fried", mask.shape[0] + 1, mask=phase_mask("fried", lenslets), pitch=pitch)
    else:
        geometry = Geometry("southwell", mask.shape[0], mask=phase_mask("southwell", lenslets), pitch=pitch)
    return sx, sy, geometry, units
