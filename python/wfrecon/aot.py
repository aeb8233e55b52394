"""AO telemetry in the AO Telemetry (AOT) standard, through ``aotpy`` (``pip install
'wfrecon[aot]'``): a loop's telemetry written as an AOT FITS file, and the measurements and
subaperture mask of any AOT file read back as slopes of a wfrecon geometry.

Mapping (AOT's conventions on the left):

* the Shack-Hartmann's ``subaperture_mask`` (s x s, -1 invalid, else the subaperture's index in
  the measurements) is the geometry's lenslet grid: Fried, N = s + 1 phase points per side, the
  phase mask ``phase_mask("fried", lenslets)`` (or Southwell, N = s, with ``kind="southwell"``);
  the index map fixes the order of the measurements, whatever it is;
* ``measurements`` (t x 2 x s_v: x then y per valid subaperture) are the slopes, in the file's
  units (wfrecon writes rad/m); ``subaperture_size`` is the pitch (m);
* the loop's ``commands`` (t x a_v) are in metres of optical path in AOT: wfrecon's radians
  times wavelength / 2 pi; its ``interaction_matrix`` is s_v x 2 x a_v (slopes per metre of
  command); ``framerate`` in Hz and ``delay`` in frames.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._core import Geometry
from .centroiding import phase_mask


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


def write_aot(path, result, loop, interaction_matrix=None, *, name: str = "wfrecon loop") -> None:
    """A loop's telemetry as an AOT file.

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

    Raises
    ------
    ValueError
        A result without telemetry.
    ImportError
        Without aotpy.
    """
    aotpy = _aotpy()
    if result.slopes is None or result.commands is None:
        raise ValueError("result: expected a run with telemetry=True (its slopes and commands)")
    g = loop.sensor.geometry
    mask = index_map(g)
    n_sub = int((mask >= 0).sum())
    t = result.slopes.shape[0]
    measurements = result.slopes.reshape(t, 2, n_sub)  # stacked: all x, then all y, same lenslet order
    metres_per_radian = loop.wavelength / (2 * np.pi)
    telescope = aotpy.MainTelescope(uid="telescope", enclosing_diameter=float(g.pitch * mask.shape[0]))
    star = aotpy.NaturalGuideStar(uid="NGS")
    sensor = aotpy.ShackHartmann(
        uid="WFS",
        source=star,
        n_valid_subapertures=n_sub,
        measurements=aotpy.Image("WFS measurements", measurements.astype(np.float64), unit="rad/m"),
        subaperture_mask=aotpy.Image("WFS subaperture mask", mask),
        subaperture_size=float(g.pitch),
        wavelength=float(loop.wavelength),
        centroiding_algorithm=loop.sensor.centroid if loop.sensor.optics == "diffractive" else "geometric",
    )
    actuators = np.argwhere(g.mask)
    mirror = aotpy.DeformableMirror(
        uid="DM",
        telescope=telescope,
        n_valid_actuators=int(g.mask.sum()),
        actuator_coordinates=[aotpy.Coordinates(float(c * g.pitch), float(r * g.pitch)) for r, c in actuators],
    )
    control = aotpy.ControlLoop(
        uid="loop",
        input_sensor=sensor,
        commanded_corrector=mirror,
        commands=aotpy.Image("DM commands", result.commands * metres_per_radian, unit="m"),
        framerate=float(loop.atmosphere.rate),
        delay=float(loop.delay),
    )
    if interaction_matrix is not None:
        import scipy.sparse as sp

        a = interaction_matrix.toarray() if sp.issparse(interaction_matrix) else np.asarray(interaction_matrix)
        per_metre = a.reshape(2, n_sub, -1).transpose(1, 0, 2) / metres_per_radian  # s_v x d x a_v
        control.interaction_matrix = aotpy.Image("interaction matrix", per_metre, unit="rad/m/m")
    system = aotpy.AOSystem(
        ao_mode="SCAO",
        name=name,
        main_telescope=telescope,
        sources=[star],
        wavefront_sensors=[sensor],
        wavefront_correctors=[mirror],
        loops=[control],
    )
    system.write_to_file(Path(path), overwrite=True)


def read_aot(path, *, kind: str = "fried", sensor: int = 0):
    """The slopes of an AOT file's Shack-Hartmann as frames of a wfrecon geometry.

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
        (t, rows, cols) slopes in the file's units, NaN at invalid lenslets.
    geometry : Geometry
        The lenslets' geometry (pitch the subaperture size in metres, or 1 when the file has
        none).
    units : str
        The measurements' unit as the file states it ("" when it does not).

    Raises
    ------
    ValueError
        No such sensor, no measurements or subaperture mask, or measurements that do not
        match the mask.
    ImportError
        Without aotpy.
    """
    aotpy = _aotpy()
    system = aotpy.AOSystem.read_from_file(Path(path))
    sensors = system.wavefront_sensors
    if not 0 <= sensor < len(sensors):
        raise ValueError(f"sensor: the file has {len(sensors)} wavefront sensor(s), got index {sensor}")
    wfs = sensors[sensor]
    if wfs.measurements is None or wfs.subaperture_mask is None:
        raise ValueError(f"{path}: sensor {wfs.uid!r} has no measurements or no subaperture mask")
    mask = np.asarray(wfs.subaperture_mask.data)
    data = np.asarray(wfs.measurements.data, dtype=float)
    if data.ndim == 2:
        data = data[None]
    n_sub = int((mask >= 0).sum())
    if data.ndim != 3 or data.shape[1:] != (2, n_sub):
        raise ValueError(
            f"{path}: measurements of shape {data.shape}, expected (t, 2, {n_sub}) for a mask of {n_sub} "
            "valid subapertures"
        )
    if kind not in ("fried", "southwell"):
        raise ValueError(f"kind: expected 'fried' or 'southwell' (a lenslet array), got {kind!r}")
    lenslets = mask >= 0
    sx = np.full((data.shape[0], *mask.shape), np.nan)
    sy = np.full_like(sx, np.nan)
    rows, cols = np.nonzero(lenslets)
    order = mask[rows, cols]
    sx[:, rows, cols] = data[:, 0, order]
    sy[:, rows, cols] = data[:, 1, order]
    pitch = float(wfs.subaperture_size) if wfs.subaperture_size else 1.0
    if kind == "fried":
        geometry = Geometry("fried", mask.shape[0] + 1, mask=phase_mask("fried", lenslets), pitch=pitch)
    else:
        geometry = Geometry("southwell", mask.shape[0], mask=phase_mask("southwell", lenslets), pitch=pitch)
    return sx, sy, geometry, wfs.measurements.unit or ""
