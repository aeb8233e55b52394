"""System description files: a whole single-conjugate AO system in one file, and its loop.

Two formats, one ``System``:

* **TOML** (``load_system("scao.toml")``, read by ``tomllib``): sections ``[telescope]``,
  ``[atmosphere]`` (with ``[[atmosphere.layers]]``), ``[source]``, ``[sensor]``, ``[mirror]``,
  ``[controller]`` and ``[run]``. Every dimensioned value is a string with its unit (``"8 m"``,
  ``"15 cm"``, ``"500 nm"``, ``"10 m/s"``, ``"1 kHz"``, ``"30 arcsec"``, ``"45 deg"``, ``"3 lambda/D"``,
  ``"inf"`` for a star at infinity); dimensionless ones are plain numbers. An unknown key, a
  missing unit, a unit of the wrong kind or a value out of range is an error naming the file, the
  key, what was expected and what came. ``KEYS`` lists every key with its kind and default;
  ``examples/`` in the repository holds one file per system kind.
* **P3 / TIPTOP .ini** (ESO's analytic AO simulators; their files describe ERIS, SPHERE, HARMONI,
  MAVIS, MOSAIC...): sections ``[telescope]``, ``[atmosphere]``, ``[sources_science]``,
  ``[sources_HO]``, ``[sensor_HO]``, ``[DM]``, ``[RTC]``, values as Python literals in their units
  (metres, arcsec, degrees, Hz). ``INI_KEYS`` says which keys are used and how; every other key is
  reported in ``System.ignored`` (the low-order and focus sensors, the science camera, static
  aberrations: what a single-conjugate loop does not simulate). Several high-order guide stars or
  mirrors are refused here (tomography: a TOML file with a [tomography] section, ``tomography_file``).

The ``System`` holds the parts built (telescope, geometry, source, sensor, mirror) and the rest as
numbers; ``loop()`` builds the frozen flow and the ``Loop``, ``run()`` runs it. Without a
``[source]`` the sensor's star is a natural one on axis at 500 nm (the wavelength r0 is usually given
at); the loop senses what that star sees of the layers, at its wavelength.

Decisions a file cannot make (written here once): the lenslet array spans the telescope's
diameter (pitch D / lenslets); the valid lenslets are those at least ``valid`` lit (0.5, OOPAO's
light ratio); the mirror has an actuator at every lenslet corner (the Fried geometry: lenslets + 1
across); the science wavelength only scales the reported Strehl.
"""

from __future__ import annotations

import ast
import configparser
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import tomllib

from .._core import Geometry
from ..atmosphere.frozen_flow import FrozenFlow
from ..control.loop import Loop, LoopResult
from ..control.stability import CONTROLS, loop_parameters
from ..correction.interaction import interaction_matrix
from ..correction.mirror import INFLUENCES, DeformableMirror
from ..reconstruction.registry import REGISTRY, build_reconstructor, options_for
from ..sensing.pyramid import Pyramid
from ..system.source import Source
from ..system.telescope import Telescope
from .system_keys import (
    ARCSEC,
    KEYS,
    SENSOR_ONLY,
    SENSOR_TYPES,
    UNITS,
    SystemFileError,
    lenslet_geometry,
    quantity,
    read_section,
    shack_hartmann,
)

#: The P3 / TIPTOP keys read (section -> key -> what it becomes); the others are reported ignored.
INI_KEYS = {
    "telescope": {
        "TelescopeDiameter": "telescope diameter (m)",
        "ObscurationRatio": "central obstruction",
        "ZenithAngle": "airmass: r0 x cos(z)^(3/5), layer altitudes / cos(z)",
        "Resolution": "lattice samples per lenslet: Resolution / NumberLenslets, rounded to an even number >= 2",
    },
    "atmosphere": {
        "Seeing": "r0 = 0.976 lambda / seeing (arcsec)",
        "r0_value": "r0 (m), if no Seeing",
        "Wavelength": "where r0 and the seeing are given (m, default 500 nm)",
        "L0": "outer scale (m)",
        "Cn2Weights": "layer fractions",
        "Cn2Heights": "layer altitudes (m)",
        "WindSpeed": "layer speeds (m/s)",
        "WindDirection": "layer directions (deg from +x)",
    },
    "sources_science": {"Wavelength": "the Strehl's wavelength (first)"},
    "sources_HO": {
        "Wavelength": "the guide star's",
        "Zenith": "its distance from the axis (arcsec)",
        "Azimuth": "its angle from +x (deg)",
        "Height": "its altitude (m; 0: infinity)",
    },  # fmt: skip
    "sensor_HO": {
        "WfsType": "Shack-Hartmann or Pyramid",
        "NumberLenslets": "lenslets across",
        "Modulation": "lambda/D",
        "Binning": "the pyramid's camera pixels per lenslet",
        "NumberPhotons": "photons per lenslet per frame",
        "SigmaRON": "read noise (e-)",
        "FieldOfView": "Shack-Hartmann pixels per lenslet (diffractive)",
        "PixelScale": "Shack-Hartmann pixel (mas): sampling = lambda / (d pixel)",
        "Algorithm": "centroider",
    },
    "DM": {
        "InfCoupling": "coupling",
        "InfModel": "influence",
        "DmHeights": "altitude (0 for this loop)",
        "NumberActuators": "checked: wfrecon's mirror has lenslets + 1 actuators across",
        "DmPitchs": "checked against the lenslet pitch",
    },  # fmt: skip
    "RTC": {"LoopGain_HO": "gain", "SensorFrameRate_HO": "frame rate (Hz)", "LoopDelaySteps_HO": "delay (frames)"},
}


@dataclass
class System:
    """A single-conjugate AO system read from a file (module notes; ``load_system`` makes it).

    Parameters
    ----------
    telescope, geometry, source, sensor, dm
        The parts, built.
    r0, L0, wavelength : float
        The turbulence (metres; r0 and L0 at ``wavelength``).
    layers : list of tuple
        (fraction, speed m/s, direction rad, altitude m) per layer.
    controller : str
        A reconstructor of the registry (``wfrecon.reconstruction.REGISTRY``).
    controller_options : dict
        What it is given besides the geometry (r0, L0, noise, cutoff, boundary).
    gain, leak, delay, rate, control
        The control law (delay in frames, rate in Hz).
    steps, seed : int
        The run's frames and its atmosphere's seed.
    science_wavelength : float
        Metres, for the Strehl.
    path : pathlib.Path
        The file.
    used, ignored : list of str
        For .ini files: the keys read and those not.
    """

    telescope: Telescope
    geometry: Geometry
    source: Source
    sensor: object
    dm: DeformableMirror
    r0: float
    L0: float
    wavelength: float
    layers: list
    controller: str
    controller_options: dict
    gain: float
    leak: float
    delay: int
    rate: float
    control: str
    steps: int
    seed: int
    science_wavelength: float
    path: Path
    used: list = field(default_factory=list)
    ignored: list = field(default_factory=list)

    def frozen_flow(self, steps: int | None = None, seed: int | None = None) -> FrozenFlow:
        """The system's turbulence in frozen flow over ``steps`` frames (default the file's).

        Parameters
        ----------
        steps : int, optional
            Frames.
        seed : int, optional
            The atmosphere's seed (default the file's).

        Returns
        -------
        FrozenFlow
        """
        layers = [(f, v, d, h) for f, v, d, h in self.layers]
        return FrozenFlow(
            self.sensor, r0=self.r0, L0=self.L0, layers=layers, rate=self.rate, wavelength=self.wavelength,
            rng=self.seed if seed is None else seed, steps=self.steps if steps is None else steps,
        )  # fmt: skip

    def reconstructor(self):
        """The controller's reconstructor (an interaction matrix measured when it needs one).

        Returns
        -------
        Reconstructor
        """
        available = dict(self.controller_options)
        if "interaction" in REGISTRY[self.controller].takes:
            available["interaction"] = interaction_matrix(self.sensor, self.dm)
        return build_reconstructor(self.controller, self.geometry, **options_for(self.controller, available))

    def loop(self, steps: int | None = None, seed: int | None = None) -> Loop:
        """The ``Loop`` of this system (sensing at the source's wavelength).

        Parameters
        ----------
        steps : int, optional
            Frames its atmosphere covers (default the file's).
        seed : int, optional
            The atmosphere's seed (default the file's).

        Returns
        -------
        Loop
        """
        flow = self.frozen_flow(steps, seed)
        return Loop(
            flow, self.sensor, self.reconstructor(), self.dm, gain=self.gain, leak=self.leak, delay=self.delay,
            wavelength=self.source.wavelength, control=self.control,
        )  # fmt: skip

    def run(self, steps: int | None = None, seed: int | None = None, **options) -> LoopResult:
        """``loop(steps, seed).run(steps)``.

        Parameters
        ----------
        steps : int, optional
            Frames (default the file's).
        seed : int, optional
            The atmosphere's seed.
        **options
            ``Loop.run``'s (telemetry, screens, progress).

        Returns
        -------
        LoopResult
        """
        n = self.steps if steps is None else steps
        return self.loop(n, seed).run(n, **options)

    def describe(self) -> str:
        """One paragraph: what the file describes.

        Returns
        -------
        str
        """
        kind = type(self.sensor).__name__
        lenslets = self.geometry.n - 1 if self.geometry.kind == "fried" else self.geometry.n
        layers = ", ".join(f"{f:g} at {h:g} m ({v:g} m/s)" for f, v, _, h in self.layers)
        return (
            f"{self.telescope.diameter:g} m telescope (obstruction {self.telescope.obstruction:g}); {kind} of "
            f"{lenslets} x {lenslets} lenslets ({self.geometry.n_slopes // 2} valid) at "
            f"{self.source.wavelength * 1e9:.0f} nm; r0 {self.r0:.3g} m at {self.wavelength * 1e9:.0f} nm, L0 "
            f"{self.L0:g} m, layers {layers}; mirror {self.dm.influence} ({self.geometry.n_phase} actuators); "
            f"{self.controller} ({self.control}), gain {self.gain:g}, delay {self.delay}, {self.rate:g} Hz"
        )


def load_system(path):
    """Read a system description (TOML, or P3 / TIPTOP .ini by its suffix; module notes); a TOML
    file with a [tomography] section is a tomographic system (``tomography_file``).

    Parameters
    ----------
    path : str or pathlib.Path
        The file.

    Returns
    -------
    System or TomographicSystem

    Raises
    ------
    SystemFileError
        (a ValueError) A file that cannot be read or describes no valid system, saying where.
    """
    p = Path(path)
    if not p.is_file():
        raise SystemFileError(f"{p}: no such file (a system description: .toml, or a P3/TIPTOP .ini)")
    if p.suffix.lower() == ".ini":
        return _from_ini(p)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise SystemFileError(f"{p}: not a TOML file ({e})") from None
    if "tomography" in data:
        from .tomography_file import from_toml

        return from_toml(p, data)
    return _from_toml(p, data)


# --- TOML ---------------------------------------------------------------------------------
def _section(p: Path, data: dict, name: str, required: bool = True) -> dict:
    if name not in data:
        if required:
            raise SystemFileError(f"{p}: no [{name}] section (expected {', '.join(f'[{s}]' for s in _SECTIONS)})")
        return {}
    table = data[name]
    if not isinstance(table, dict):
        raise SystemFileError(f"{p}: {name}: expected a [{name}] table, got {table!r}")
    return table


_SECTIONS = ("telescope", "atmosphere", "source", "sensor", "mirror", "controller", "run")


def _read(p: Path, table: dict, section: str, allowed: set | None = None) -> dict:
    """The section's values in SI units, defaults filled, unknown keys refused."""
    return read_section(p, table, section, KEYS[section], _REQUIRED.get(section, ()), allowed)


_REQUIRED = {
    "telescope": ("diameter",), "atmosphere": ("r0",), "layer": ("fraction", "speed"),
    "sensor": ("type", "lenslets", "oversample"),
}  # fmt: skip


def _from_toml(p: Path, data: dict) -> System:
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise SystemFileError(f"{p}: [{unknown[0]}]: not a section (expected {', '.join(f'[{s}]' for s in _SECTIONS)})")
    telescope = _read(p, _section(p, data, "telescope"), "telescope")
    atmosphere_table = _section(p, data, "atmosphere")
    atmosphere = _read(p, atmosphere_table, "atmosphere")
    raw_layers = atmosphere_table.get("layers")
    if not isinstance(raw_layers, list) or not raw_layers or not all(isinstance(x, dict) for x in raw_layers):
        raise SystemFileError(f"{p}: [atmosphere] layers: expected one [[atmosphere.layers]] table per layer, got none")
    layers = []
    for raw in raw_layers:
        layer = _read(p, raw, "layer")
        layers.append((layer["fraction"], layer["speed"], layer["direction"], layer["altitude"]))
    source = _read(p, _section(p, data, "source", required=False), "source")
    sensor_table = _section(p, data, "sensor")
    kind = sensor_table.get("type")
    if kind not in SENSOR_TYPES:
        raise SystemFileError(f"{p}: [sensor] type: expected one of {', '.join(map(repr, SENSOR_TYPES))}, got {kind!r}")
    other = next(t for t in SENSOR_TYPES if t != kind)
    sensor = _read(p, sensor_table, "sensor", allowed=set(KEYS["sensor"]) - SENSOR_ONLY[other])
    mirror = _read(p, _section(p, data, "mirror", required=False), "mirror")
    controller = _read(p, _section(p, data, "controller", required=False), "controller")
    run = _read(p, _section(p, data, "run", required=False), "run")
    return _build(p, telescope, atmosphere, layers, source, kind, sensor, mirror, controller, run)


def _build(p, telescope, atmosphere, layers, source, kind, sensor, mirror, controller, run, used=(), ignored=()):
    """The System of the values read (SI units), every part's own checks turned into file errors."""
    try:
        return _assemble(p, telescope, atmosphere, layers, source, kind, sensor, mirror, controller, run, used, ignored)
    except SystemFileError:
        raise
    except (ValueError, TypeError) as e:
        raise SystemFileError(f"{p}: {e}") from None


def _assemble(p, telescope, atmosphere, layers, source, kind, sensor, mirror, controller, run, used, ignored):
    q = int(sensor["oversample"])
    tel, g = lenslet_geometry(p, telescope, sensor)
    pitch = g.pitch
    star = Source(direction=source["direction"], wavelength=source["wavelength"], altitude=source["altitude"])
    common = {"noise": sensor["noise"], "rng": run["seed"], "source": star, "telescope": tel}
    detector = {k: sensor[k] for k in ("photons", "read_noise", "background")}
    if kind == "shack-hartmann":
        the_sensor: object = shack_hartmann(sensor, g, tel, star, run["seed"])
    else:
        the_sensor = Pyramid(g, q, **common, **detector, modulation=sensor["modulation"], points=sensor["points"],
                             separation=sensor["separation"], binning=sensor["binning"],
                             normalization=sensor["normalization"], dtype=sensor["dtype"])  # fmt: skip
    if mirror["altitude"] < 0:
        raise SystemFileError(
            f"{p}: [mirror] altitude: expected a height above the telescope, got {mirror['altitude']:g} m"
        )
    if mirror["altitude"] != 0:
        raise SystemFileError(
            f"{p}: [mirror] altitude: this loop corrects in the pupil (0 m); a mirror at {mirror['altitude']:g} m is "
            "tomography's"
        )
    if mirror["influence"] not in INFLUENCES:
        raise SystemFileError(
            f"{p}: [mirror] influence: expected one of {', '.join(map(repr, INFLUENCES))}, got {mirror['influence']!r}"
        )
    dm = DeformableMirror(g, influence=mirror["influence"], coupling=mirror["coupling"])
    try:
        gain, leak, delay, rate = loop_parameters(controller["gain"], controller["leak"], controller["delay"],
                                                  controller["rate"])  # fmt: skip
    except ValueError as e:
        raise SystemFileError(f"{p}: [controller] {e}") from None
    if controller["control"] not in CONTROLS:
        raise SystemFileError(
            f"{p}: [controller] control: expected one of {', '.join(map(repr, CONTROLS))}, got "
            f"{controller['control']!r}"
        )
    name = controller["reconstructor"]
    if name not in REGISTRY:
        raise SystemFileError(f"{p}: [controller] reconstructor: expected one of {', '.join(REGISTRY)}, got {name!r}")
    options = {"r0": atmosphere["r0"], "L0": atmosphere["L0"]}
    for key in ("cutoff", "boundary", "noise"):
        if controller[key] is not None:
            options[key] = controller[key]
    if "noise" not in options:
        options["noise"] = max(sensor["noise"], 0.1 / pitch)  # a regulariser for a noise-free sensor
    return System(
        telescope=tel, geometry=g, source=star, sensor=the_sensor, dm=dm, r0=atmosphere["r0"], L0=atmosphere["L0"],
        wavelength=atmosphere["wavelength"], layers=layers, controller=name, controller_options=options,
        gain=gain, leak=leak, delay=delay, rate=rate,
        control=controller["control"], steps=int(run["steps"]), seed=int(run["seed"]),
        science_wavelength=run["science_wavelength"], path=p, used=list(used), ignored=list(ignored),
    )  # fmt: skip


# --- P3 / TIPTOP .ini -----------------------------------------------------------------------
def _from_ini(p: Path) -> System:
    parser = configparser.ConfigParser(inline_comment_prefixes=(";", "#"))
    parser.optionxform = str  # type: ignore[assignment,method-assign]  # keys are case-sensitive
    try:
        parser.read_string(p.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, configparser.Error) as e:
        raise SystemFileError(f"{p}: not a P3/TIPTOP parameter file ({e})") from None
    values: dict[str, dict] = {}
    for section in parser.sections():
        values[section] = {}
        for key, text in parser.items(section):
            try:
                values[section][key] = ast.literal_eval(text.strip())
            except (ValueError, SyntaxError):
                values[section][key] = text.strip().strip("'\"")
    used = [f"[{s}] {k}" for s, keys in INI_KEYS.items() for k in keys if k in values.get(s, {})]
    ignored = [f"[{s}] {k}" for s, keys in values.items() for k in keys if k not in INI_KEYS.get(s, {})]

    def get(section: str, key: str, default=None, required: bool = False):
        table = values.get(section, {})
        if key not in table:
            if required:
                raise SystemFileError(f"{p}: [{section}] {key}: required (TIPTOP's parameter file)")
            return default
        return table[key]

    def first(section: str, key: str, default=None, required: bool = False, many: str = ""):
        v = get(section, key, default, required)
        if isinstance(v, (list, tuple)):
            if len(v) != 1 and many:
                raise SystemFileError(f"{p}: [{section}] {key}: {len(v)} values: {many}")
            v = v[0] if v else default
        return v

    def number(section: str, key: str, default=None, required: bool = False, many: str = "") -> float:
        v = first(section, key, default, required, many)
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SystemFileError(f"{p}: [{section}] {key}: expected a number, got {v!r}")
        return float(v)

    single = "wfrecon's loop has one high-order guide star and one mirror (several are tomography's)"
    zenith = number("telescope", "ZenithAngle", 0.0)
    airmass = 1 / math.cos(math.radians(zenith))
    d = number("telescope", "TelescopeDiameter", required=True)
    lam = number("atmosphere", "Wavelength", 500e-9)
    if get("atmosphere", "Seeing") is not None:
        r0 = 0.976 * lam / (number("atmosphere", "Seeing") * ARCSEC)
    else:
        r0 = number("atmosphere", "r0_value", required=True)
    r0 *= airmass ** (-3 / 5)
    weights = list(np.atleast_1d(get("atmosphere", "Cn2Weights", [1.0])))
    count = len(weights)
    heights = list(np.atleast_1d(get("atmosphere", "Cn2Heights", [0.0] * count)))
    speeds = list(np.atleast_1d(get("atmosphere", "WindSpeed", [10.0] * count)))
    directions = list(np.atleast_1d(get("atmosphere", "WindDirection", [0.0] * count)))
    if not len(heights) == len(speeds) == len(directions) == count:
        raise SystemFileError(
            f"{p}: [atmosphere] Cn2Weights, Cn2Heights, WindSpeed, WindDirection: expected one value per layer each, "
            f"got {count}, {len(heights)}, {len(speeds)}, {len(directions)}"
        )
    total = float(sum(weights))
    layers = [(float(w) / total, float(v), math.radians(float(a)), float(h) * airmass)
              for w, h, v, a in zip(weights, heights, speeds, directions, strict=True)]  # fmt: skip
    height = number("sources_HO", "Height", 0.0)
    zen = number("sources_HO", "Zenith", 0.0, many=single)
    az = math.radians(number("sources_HO", "Azimuth", 0.0, many=single))
    wavelength = number("sources_HO", "Wavelength", required=True, many=single)
    source = {
        "wavelength": wavelength,
        "direction": (zen * math.cos(az), zen * math.sin(az)),
        "altitude": math.inf if height == 0 else height * airmass,
    }
    lenslets = int(number("sensor_HO", "NumberLenslets", 20, many=single))
    resolution = number("telescope", "Resolution", 8 * lenslets)
    q = max(2, 2 * round(resolution / lenslets / 2))
    wfs = str(get("sensor_HO", "WfsType", "Shack-Hartmann")).lower().replace(" ", "-")
    kind = "pyramid" if wfs.startswith("pyramid") else "shack-hartmann"
    photons = number("sensor_HO", "NumberPhotons", math.inf, many=single)
    detector = {"photons": None if math.isinf(photons) else photons,
                "read_noise": number("sensor_HO", "SigmaRON", 0.0) if not math.isinf(photons) else 0.0}  # fmt: skip
    sensor = {"lenslets": lenslets, "oversample": q, "geometry": "fried", "valid": 0.5, "noise": 0.0,
              "background": 0.0, **detector}  # fmt: skip
    if kind == "pyramid":
        sensor.update(modulation=number("sensor_HO", "Modulation", required=True), points=None, separation=2,
                      binning=int(number("sensor_HO", "Binning", 1)), normalization="mean",
                      dtype="float32")  # fmt: skip
    else:
        sensor.update(optics="geometric", lenslet_pixels=None, sampling=2.0, centroid="cog", threshold=None)
        if detector["photons"] is not None:
            pixels = int(number("sensor_HO", "FieldOfView", required=True))
            scale = number("sensor_HO", "PixelScale", required=True) * 1e-3 * ARCSEC
            algorithm = str(get("sensor_HO", "Algorithm", "cog")).lower()
            sensor.update(optics="diffractive", lenslet_pixels=pixels, sampling=wavelength / (d / lenslets)
                          / scale, centroid=algorithm if algorithm in ("cog", "tcog", "wcog") else "cog")  # fmt: skip
    dm_heights = np.atleast_1d(get("DM", "DmHeights", [0.0]))
    if dm_heights.size != 1:
        raise SystemFileError(f"{p}: [DM] DmHeights: {dm_heights.size} mirrors: {single}")
    actuators = get("DM", "NumberActuators")
    if actuators is not None and int(np.atleast_1d(actuators)[0]) not in (lenslets, lenslets + 1):
        ignored.append(f"[DM] NumberActuators = {actuators} (wfrecon's mirror has {lenslets + 1} across)")
    mirror = {"influence": str(get("DM", "InfModel", "gaussian")).lower(),
              "coupling": number("DM", "InfCoupling", 0.2, many=single), "altitude": float(dm_heights[0])}  # fmt: skip
    controller = {"reconstructor": "lsq", "gain": number("RTC", "LoopGain_HO", 0.5), "leak": 1.0,
                  "delay": int(number("RTC", "LoopDelaySteps_HO", 2)),
                  "rate": number("RTC", "SensorFrameRate_HO", 500.0),
                  "control": "integrator", "cutoff": None, "boundary": None, "noise": None}  # fmt: skip
    run = {"steps": 1000, "seed": 0, "science_wavelength": number("sources_science", "Wavelength", 1.65e-6)}
    telescope = {"diameter": d, "obstruction": number("telescope", "ObscurationRatio", 0.0)}
    atmosphere = {"r0": r0, "L0": number("atmosphere", "L0", 25.0), "wavelength": lam}
    return _build(p, telescope, atmosphere, layers, source, kind, sensor, mirror, controller, run, used, ignored)


__all__ = [
    "ARCSEC",
    "INI_KEYS",
    "KEYS",
    "SENSOR_ONLY",
    "SENSOR_TYPES",
    "UNITS",
    "System",
    "SystemFileError",
    "lenslet_geometry",
    "load_system",
    "quantity",
    "read_section",
    "shack_hartmann",
]
