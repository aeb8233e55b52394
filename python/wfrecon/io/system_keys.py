"""The system files' shared vocabulary: units, the single-conjugate file's keys, how a value and a
table are read, the lenslets and the Shack-Hartmann a [telescope] and [sensor] make. Used by
``system_file`` (single-conjugate and .ini systems) and ``tomography_file`` (tomographic ones); the
formats themselves are described there."""

from __future__ import annotations

import math
import re
from pathlib import Path

from .._core import Geometry
from ..sensing.centroiding import phase_mask
from ..sensing.pyramid import lit_lenslets
from ..sensing.shack_hartmann import ShackHartmann
from ..system.source import Source
from ..system.telescope import Telescope

ARCSEC = math.pi / 180 / 3600

#: Units by kind, each as its factor to the SI unit (metres, m/s, Hz, radians for angles;
#: arcsec for directions, lambda/D for modulation). Longest names first in the pattern.
UNITS = {
    "length": {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "µm": 1e-6, "nm": 1e-9, "km": 1e3},
    "speed": {"m/s": 1.0, "km/h": 1 / 3.6},
    "frequency": {"Hz": 1.0, "kHz": 1e3},
    "angle": {"deg": math.pi / 180, "rad": 1.0},
    "direction": {"arcsec": 1.0, "arcmin": 60.0, "mas": 1e-3, "deg": 3600.0},
    "modulation": {"lambda/D": 1.0},
    "slope": {"rad/m": 1.0},
}
_QUANTITY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?|inf)\s*([^\s\d].*?)?\s*$")

#: The TOML keys: section -> key -> (kind, default). Kinds: a unit kind of ``UNITS``, "number",
#: "integer", "text", "bool", "directions" (two direction quantities), "direction_list" (a list of
#: such pairs). ``None``: required.
KEYS: dict[str, dict[str, tuple[str, object]]] = {
    "telescope": {"diameter": ("length", None), "obstruction": ("number", 0.0)},
    "atmosphere": {
        "r0": ("length", None),
        "L0": ("length", "25 m"),
        "wavelength": ("length", "500 nm"),
        "layers": ("layers", None),
    },  # fmt: skip
    "layer": {
        "fraction": ("number", None),
        "speed": ("speed", None),
        "direction": ("angle", "0 deg"),
        "altitude": ("length", "0 m"),
    },  # fmt: skip
    "source": {
        "wavelength": ("length", "500 nm"),
        "direction": ("directions", ["0 arcsec", "0 arcsec"]),
        "altitude": ("length", "inf"),
    },  # fmt: skip
    "sensor": {
        "type": ("text", None),
        "lenslets": ("integer", None),
        "oversample": ("integer", None),
        "geometry": ("text", "fried"),
        "valid": ("number", 0.5),
        "noise": ("slope", "0 rad/m"),
        "optics": ("text", "geometric"),
        "lenslet_pixels": ("integer", None),
        "sampling": ("number", 2.0),
        "centroid": ("text", "cog"),
        "threshold": ("number", None),
        "photons": ("number", None),
        "read_noise": ("number", 0.0),
        "background": ("number", 0.0),
        "modulation": ("modulation", "3 lambda/D"),
        "points": ("integer", None),
        "separation": ("integer", 2),
        "binning": ("integer", 1),
        "normalization": ("text", "mean"),
        "dtype": ("text", "float32"),
    },  # fmt: skip
    "mirror": {"influence": ("text", "gaussian"), "coupling": ("number", 0.35), "altitude": ("length", "0 m")},
    "controller": {
        "reconstructor": ("text", "lsq"),
        "gain": ("number", 0.5),
        "leak": ("number", 1.0),
        "delay": ("integer", 2),
        "rate": ("frequency", "1 kHz"),
        "control": ("text", "integrator"),
        "cutoff": ("number", None),
        "boundary": ("text", None),
        "noise": ("slope", None),
    },  # fmt: skip
    "run": {"steps": ("integer", 1000), "seed": ("integer", 0), "science_wavelength": ("length", "1.65 um")},
}
#: Keys of each sensor type that the other does not take.
SENSOR_ONLY = {
    "shack-hartmann": {"optics", "lenslet_pixels", "sampling", "centroid", "threshold"},
    "pyramid": {"modulation", "points", "separation", "binning", "normalization", "dtype"},
}
SENSOR_TYPES = tuple(SENSOR_ONLY)


class SystemFileError(ValueError):
    """A system file that cannot be read: what, where, what was expected and what came."""


def quantity(value, kind: str, where: str) -> float:
    """A value of ``kind`` (``KEYS``) in SI units (directions in arcsec, modulation in
    lambda/D): a string with its unit for a unit kind, a number otherwise.

    Parameters
    ----------
    value : object
        What the file holds.
    kind : str
        A kind of ``UNITS``, "number" or "integer".
    where : str
        The file and key, for the message.

    Returns
    -------
    float
    """
    if kind in ("number", "integer"):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise SystemFileError(f"{where}: expected a plain number, got {value!r}")
        if kind == "integer" and not isinstance(value, int):
            raise SystemFileError(f"{where}: expected an integer, got {value!r}")
        return value
    units = UNITS[kind]
    expected = f'a quantity with its unit, one of {", ".join(units)} (e.g. "{_example(kind)}")'
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        raise SystemFileError(f"{where}: expected {expected}, got the bare number {value!r} (no unit)")
    if not isinstance(value, str):
        raise SystemFileError(f"{where}: expected {expected}, got {value!r}")
    m = _QUANTITY.match(value)
    if m is None:
        raise SystemFileError(f"{where}: expected {expected}, got {value!r}")
    number, unit = m.group(1), m.group(2)
    if number == "inf" and unit is None and kind == "length":
        return math.inf
    if unit is None:
        raise SystemFileError(f"{where}: expected {expected}, got {value!r} (no unit)")
    if unit not in units:
        raise SystemFileError(f"{where}: expected {expected}, got the unit {unit!r} in {value!r}")
    return float(number) * units[unit]


def _example(kind: str) -> str:
    return {"length": "8 m", "speed": "10 m/s", "frequency": "1 kHz", "angle": "0 deg", "direction": "30 arcsec",
            "modulation": "3 lambda/D", "slope": "0.5 rad/m"}[kind]  # fmt: skip


def read_section(p: Path, table: dict, section: str, keys: dict, required=(), allowed: set | None = None) -> dict:
    """A TOML table's values in SI units by ``keys`` (as ``KEYS[section]``: key -> (kind, default)),
    defaults filled, unknown keys refused, ``required`` keys demanded.

    Parameters
    ----------
    p : pathlib.Path
        The file, for messages.
    table : dict
        What the file holds there.
    section : str
        Its name, for messages.
    keys : dict
        key -> (kind, default); kinds as ``KEYS``'s.
    required : sequence of str
        Keys without a default that must be given.
    allowed : set, optional
        The keys this table may hold (a subset of ``keys``).

    Returns
    -------
    dict
        key -> value (None where absent and without a default).

    Raises
    ------
    SystemFileError
        An unknown key, a missing required one, a value of the wrong kind or unit.
    """
    unknown = sorted(set(table) - set(keys) - ({"layers"} if section == "atmosphere" else set()))
    if unknown:
        raise SystemFileError(f"{p}: [{section}] {unknown[0]}: not a key of [{section}] (expected {', '.join(keys)})")
    if allowed is not None:
        stray = sorted(set(table) & (set(keys) - allowed))
        if stray:
            raise SystemFileError(f"{p}: [{section}] {stray[0]}: not a key of this sensor type ({table.get('type')!r})")
    out: dict = {}
    for key, (kind, default) in keys.items():
        if kind == "layers":
            continue
        where = f"{p}: [{section}] {key}"
        value = table.get(key, default)
        if value is None:
            if key in table or default is None and key in required:
                raise SystemFileError(f"{where}: required (expected {kind})")
            out[key] = None
            continue
        if kind == "text":
            if not isinstance(value, str):
                raise SystemFileError(f"{where}: expected text, got {value!r}")
            out[key] = value
        elif kind == "bool":
            if not isinstance(value, bool):
                raise SystemFileError(f"{where}: expected true or false, got {value!r}")
            out[key] = value
        elif kind == "directions":
            if not (isinstance(value, list) and len(value) == 2):
                raise SystemFileError(f'{where}: expected two directions [x, y], e.g. ["10 arcsec", "0 arcsec"]')
            out[key] = tuple(quantity(v, "direction", where) for v in value)
        elif kind == "direction_list":
            if not (isinstance(value, list) and value and all(isinstance(v, list) and len(v) == 2 for v in value)):
                raise SystemFileError(
                    f'{where}: expected a list of directions [[x, y], ...], e.g. [["0 arcsec", "0 arcsec"]], got '
                    f"{value!r}"
                )
            out[key] = [tuple(quantity(c, "direction", where) for c in v) for v in value]
        else:
            out[key] = quantity(value, kind, where)
    return out


def lenslet_geometry(p: Path, telescope: dict, sensor: dict) -> tuple[Telescope, Geometry]:
    """The telescope and the lenslets of a [telescope] and a [sensor] read by ``read_section``: the
    array spans the diameter, lenslets at least ``valid`` lit (module notes).

    Parameters
    ----------
    p : pathlib.Path
        The file, for messages.
    telescope, sensor : dict
        The sections' values.

    Returns
    -------
    tuple
        (Telescope, Geometry).

    Raises
    ------
    SystemFileError
        An unknown geometry, fewer than 2 lenslets, fewer than two lit.
    """
    lenslets, q = int(sensor["lenslets"]), int(sensor["oversample"])
    geometry_kind = sensor["geometry"]
    if geometry_kind not in ("fried", "southwell"):
        raise SystemFileError(f"{p}: [sensor] geometry: expected 'fried' or 'southwell', got {geometry_kind!r}")
    if lenslets < 2:
        raise SystemFileError(f"{p}: [sensor] lenslets: expected at least 2 across, got {lenslets}")
    d = telescope["diameter"]
    n = lenslets + 1 if geometry_kind == "fried" else lenslets
    pitch = d / lenslets
    tel = Telescope(d, lattice_size=n * q + 1, pixel_scale=pitch / q, obstruction=telescope["obstruction"])
    origin = q // 2 if geometry_kind == "fried" else 0
    lit = lit_lenslets(tel, lenslets, q, origin, sensor["valid"])
    if lit.sum() < 2:
        raise SystemFileError(f"{p}: [sensor] valid: fewer than two lenslets are {sensor['valid']:g} lit")
    mask = phase_mask("fried", lit) if geometry_kind == "fried" else lit
    return tel, Geometry(geometry_kind, n, mask=mask, pitch=pitch)


def shack_hartmann(sensor: dict, geometry: Geometry, telescope: Telescope, star: Source, seed) -> ShackHartmann:
    """The Shack-Hartmann of a [sensor] read by ``read_section`` (geometric, or diffractive with its
    detector), looking at ``star``.

    Parameters
    ----------
    sensor : dict
        The section's values.
    geometry : Geometry
    telescope : Telescope
    star : Source
    seed : int or None
        Its noise's seed.

    Returns
    -------
    ShackHartmann
    """
    common = {"noise": sensor["noise"], "rng": seed, "source": star, "telescope": telescope}
    detector = {k: sensor[k] for k in ("photons", "read_noise", "background")}
    optics = {k: sensor[k] for k in ("optics", "lenslet_pixels", "sampling", "centroid", "threshold")}
    if optics["optics"] == "geometric":
        return ShackHartmann(geometry, int(sensor["oversample"]), **common)
    return ShackHartmann(geometry, int(sensor["oversample"]), **common, **optics, **detector)


__all__ = [
    "ARCSEC",
    "KEYS",
    "SENSOR_ONLY",
    "SENSOR_TYPES",
    "UNITS",
    "SystemFileError",
    "lenslet_geometry",
    "quantity",
    "read_section",
    "shack_hartmann",
]
