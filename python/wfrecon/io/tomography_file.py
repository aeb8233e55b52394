"""Tomographic system files: many guide stars, mirrors at altitude, a turbulence profile, in TOML.

A TOML system file with a ``[tomography]`` section (``load_system`` sends it here) describes a
GLAO, LTAO or MCAO system and its loop (``TomographicLoop``). Sections, with every dimensioned
value a string with its unit as in the single-conjugate files (``system_file``):

* ``[telescope]``: ``diameter``, ``obstruction``.
* ``[atmosphere]``: ``profile``, a name of ``wfrecon.PROFILES`` (its layers, r0 and L0), or ``r0``,
  ``L0`` and ``[[atmosphere.layers]]`` (``fraction``, ``speed``, ``direction``, ``altitude``);
  ``r0`` and ``L0`` also override a named profile's; ``wavelength`` (where r0 is given, 500 nm).
* ``[sensor]``: the Shack-Hartmann every high-order guide star has (``lenslets``, ``oversample``,
  ``noise``, ``optics`` and the detector's keys, as the single-conjugate ``[sensor]``).
* ``[[guide_stars]]``: ``direction`` (two directions), ``altitude`` (``"90 km"`` for a laser star,
  ``"inf"`` for a natural one), ``wavelength``.
* ``[[natural_stars]]`` (optional): tip/tilt sensors (``TipTiltSensor``): ``direction``, ``noise``
  (rad/m), ``focus`` (true: tip/tilt/focus), ``wavelength``.
* ``[[mirrors]]``: ``altitude`` (negative: below the telescope), ``pitch`` (default the lenslets'),
  ``actuators`` across (default: enough to cover every fit and science direction at that
  altitude, an actuator on the axis's grid and a guard ring), ``coupling``.
* ``[tomography]``: ``layers`` (reconstruction layers: the profile compressed to that many),
  ``method`` ("sparse", "cg", "dense"), ``fit`` (a list of directions; default on axis),
  ``laser_focus`` (false: the laser stars' focus is not used), ``split`` (true: the natural stars
  drive the low orders, split tomography; false: they are in the tomography).
* ``[controller]``: ``gain``, ``delay``, ``rate``, ``control`` ("polc" or "integrator"),
  ``low_order_gain``.
* ``[run]``: ``steps``, ``seed``, ``science`` (a list of directions; default the fit's),
  ``science_wavelength``.

Decisions a file cannot make (written here once): the lenslet array spans the diameter and its
lenslets are those at least ``valid`` lit, as for one star; every high-order guide star has the
same sensor, each with its own noise seed (``seed`` + its index); the atmosphere's field covers
every star and science direction by 1 %.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from .._core import Geometry
from ..atmosphere.frozen_flow import FrozenFlow
from ..atmosphere.profiles import PROFILES, Profile
from ..control.stability import CONTROLS
from ..correction.mirror import DeformableMirror
from ..reconstruction.tomography import METHODS, Tomography
from ..sensing.tip_tilt import TipTiltSensor
from ..system.source import ARCSEC, Source
from ..system.telescope import Telescope
from .system_keys import KEYS, SystemFileError, lenslet_geometry, read_section, shack_hartmann

#: The tomographic file's own sections (the others are the single-conjugate file's ``KEYS``).
TOMOGRAPHY_KEYS: dict[str, dict[str, tuple[str, object]]] = {
    "atmosphere": {
        "profile": ("text", None),
        "r0": ("length", None),
        "L0": ("length", None),
        "wavelength": ("length", "500 nm"),
        "layers": ("layers", None),
    },  # fmt: skip
    "guide_star": {
        "direction": ("directions", ["0 arcsec", "0 arcsec"]),
        "altitude": ("length", "inf"),
        "wavelength": ("length", "500 nm"),
    },  # fmt: skip
    "natural_star": {
        "direction": ("directions", None),
        "noise": ("slope", "0 rad/m"),
        "focus": ("bool", False),
        "wavelength": ("length", "500 nm"),
    },  # fmt: skip
    "mirror": {
        "altitude": ("length", "0 m"),
        "pitch": ("length", None),
        "actuators": ("integer", None),
        "coupling": ("number", 0.3),
    },  # fmt: skip
    "tomography": {
        "layers": ("integer", None),
        "method": ("text", "sparse"),
        "fit": ("direction_list", None),
        "laser_focus": ("bool", True),
        "split": ("bool", False),
    },  # fmt: skip
    "controller": {
        "gain": ("number", 0.5),
        "delay": ("integer", 2),
        "rate": ("frequency", "500 Hz"),
        "control": ("text", "polc"),
        "low_order_gain": ("number", None),
    },  # fmt: skip
    "run": {
        "steps": ("integer", 500),
        "seed": ("integer", 0),
        "science": ("direction_list", None),
        "science_wavelength": ("length", "1.65 um"),
    },  # fmt: skip
}
SECTIONS = ("telescope", "atmosphere", "sensor", "guide_stars", "natural_stars", "mirrors", "tomography", "controller",
            "run")  # fmt: skip


@dataclass
class TomographicSystem:
    """A tomographic AO system read from a file (module notes; ``load_system`` makes it).

    Parameters
    ----------
    telescope : Telescope
    sensors : tuple
        The high-order guide stars' sensors.
    natural : tuple of TipTiltSensor
        The natural stars' sensors.
    mirrors : tuple of DeformableMirror
    profile : Profile
        The simulated turbulence.
    recon_layers : int or None
        Reconstruction layers (None: the profile's own).
    method : str
    fit, science : tuple of Source
    laser_focus, split : bool
    gain, delay, rate, control, low_order_gain
        The control law (delay in frames, rate in Hz).
    steps, seed : int
    science_wavelength : float
        Metres.
    path : pathlib.Path
    used, ignored : list of str
        As ``System``'s (a TOML file uses every key it holds: both empty).
    """

    telescope: Telescope
    sensors: tuple
    natural: tuple
    mirrors: tuple
    profile: Profile
    recon_layers: int | None
    method: str
    fit: tuple
    science: tuple
    laser_focus: bool
    split: bool
    gain: float
    delay: int
    rate: float
    control: str
    low_order_gain: float | None
    steps: int
    seed: int
    science_wavelength: float
    path: Path
    used: list = field(default_factory=list)
    ignored: list = field(default_factory=list)

    @property
    def controller(self) -> str:
        """What drives the mirrors, in words."""
        return f"{'split ' if self.split else ''}tomography ({self.method}, {self.control})"

    def frozen_flow(self, steps: int | None = None, seed: int | None = None) -> FrozenFlow:
        """The profile in frozen flow over every star's and science direction's field.

        Parameters
        ----------
        steps : int, optional
            Frames (default the file's).
        seed : int, optional
            The atmosphere's seed (default the file's).

        Returns
        -------
        FrozenFlow
        """
        directions = [s.source.direction for s in self.sensors + self.natural] + [s.direction for s in self.science]
        reach = max(math.hypot(*d) for d in directions)
        return FrozenFlow(
            self.sensors[0], r0=self.profile.r0, L0=self.profile.L0, layers=self.profile.layers(), rate=self.rate,
            rng=self.seed if seed is None else seed, steps=self.steps if steps is None else steps,
            field=max(reach * 1.01, 1.0), wavelength=self.profile.wavelength,
        )  # fmt: skip

    def tomography(self) -> Tomography:
        """The tomography of the file's guide stars (and natural stars, unless split).

        Returns
        -------
        Tomography
        """
        layers = self.profile if self.recon_layers is None else self.profile.compress(self.recon_layers)
        sensors = self.sensors if self.split else self.sensors + self.natural
        return Tomography(sensors, self.mirrors, r0=self.profile.r0, L0=self.profile.L0, profile=layers,
                          fit=self.fit, method=self.method, laser_focus=self.laser_focus,
                          wavelength=self.profile.wavelength)  # fmt: skip

    def loop(self, steps: int | None = None, seed: int | None = None):
        """The ``TomographicLoop`` of this system.

        Parameters
        ----------
        steps : int, optional
            Frames its atmosphere covers (default the file's).
        seed : int, optional
            The atmosphere's seed (default the file's).

        Returns
        -------
        TomographicLoop
        """
        from ..control.tomographic_loop import TomographicLoop

        tomo = self.tomography()
        return TomographicLoop(
            self.frozen_flow(steps, seed), tomo.sensors, tomo, self.mirrors, gain=self.gain, delay=self.delay,
            science=self.science, control=self.control, natural=self.natural if self.split else None,
            low_order_gain=self.low_order_gain,
        )  # fmt: skip

    def run(self, steps: int | None = None, seed: int | None = None, **options):
        """``loop(steps, seed).run(steps)``.

        Parameters
        ----------
        steps : int, optional
            Frames (default the file's).
        seed : int, optional
            The atmosphere's seed.
        **options
            ``TomographicLoop.run``'s (progress).

        Returns
        -------
        TomographyResult
        """
        n = self.steps if steps is None else steps
        return self.loop(n, seed).run(n, **options)

    def describe(self) -> str:
        """One paragraph: what the file describes.

        Returns
        -------
        str
        """
        g = self.sensors[0].geometry
        lasers = sum(s.source.laser for s in self.sensors)
        mirrors = ", ".join(f"{m.altitude / 1e3:g} km ({m.n_actuators} actuators)" for m in self.mirrors)
        layers = self.recon_layers or len(self.profile.altitudes)
        return (
            f"{self.telescope.diameter:g} m telescope; {len(self.sensors)} guide stars ({lasers} laser) with "
            f"{g.n - 1} x {g.n - 1} lenslets, {len(self.natural)} natural tip/tilt stars; "
            f"{len(self.profile.altitudes)} layers (r0 {self.profile.r0:.3g} m, L0 {self.profile.L0:g} m) "
            f"reconstructed on {layers}; mirrors at {mirrors}; {self.controller}, gain {self.gain:g}, delay "
            f"{self.delay}, {self.rate:g} Hz; science in {len(self.science)} direction(s), the first "
            f"{self.science[0].direction} arcsec"
        )


def from_toml(p: Path, data: dict) -> TomographicSystem:
    """The ``TomographicSystem`` of a parsed TOML file with a [tomography] section (module notes).

    Parameters
    ----------
    p : pathlib.Path
        The file, for messages.
    data : dict
        ``tomllib``'s output.

    Returns
    -------
    TomographicSystem

    Raises
    ------
    SystemFileError
        Anything the file gets wrong, saying where.
    """
    try:
        return _assemble(p, data)
    except SystemFileError:
        raise
    except (ValueError, TypeError) as e:
        raise SystemFileError(f"{p}: {e}") from None


def _table(p: Path, data: dict, name: str, required: bool) -> dict:
    table = data.get(name, {})
    if name not in data and required:
        raise SystemFileError(f"{p}: no [{name}] section (a tomographic file has {', '.join(SECTIONS)})")
    if not isinstance(table, dict):
        raise SystemFileError(f"{p}: {name}: expected a [{name}] table, got {table!r}")
    return table


def _tables(p: Path, data: dict, name: str, required: bool) -> list:
    tables = data.get(name, [])
    if required and not tables:
        raise SystemFileError(f"{p}: no [[{name}]] tables (expected at least one)")
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise SystemFileError(f"{p}: {name}: expected [[{name}]] tables, got {tables!r}")
    return tables


def _read(p: Path, table: dict, section: str, required=()) -> dict:
    """``read_section`` with this file's own keys (``TOMOGRAPHY_KEYS``)."""
    return read_section(p, table, section, TOMOGRAPHY_KEYS[section], required)


def _assemble(p: Path, data: dict) -> TomographicSystem:
    unknown = sorted(set(data) - set(SECTIONS))
    if unknown:
        raise SystemFileError(
            f"{p}: [{unknown[0]}]: not a section of a tomographic file (expected {', '.join(SECTIONS)})"
        )
    telescope = read_section(p, _table(p, data, "telescope", True), "telescope", KEYS["telescope"], ("diameter",))
    sensor_table = _table(p, data, "sensor", True)
    if sensor_table.get("type", "shack-hartmann") != "shack-hartmann":
        raise SystemFileError(f"{p}: [sensor] type: tomography's guide stars have Shack-Hartmann sensors, got "
                              f"{sensor_table.get('type')!r}")  # fmt: skip
    sensor = read_section(p, {"type": "shack-hartmann", **sensor_table}, "sensor", KEYS["sensor"],
                          ("lenslets", "oversample"))  # fmt: skip
    tel, g = lenslet_geometry(p, telescope, sensor)
    run = _read(p, _table(p, data, "run", False), "run")
    profile = _profile(p, _table(p, data, "atmosphere", True))

    sensors = []
    for k, raw in enumerate(_tables(p, data, "guide_stars", True)):
        star = _read(p, raw, "guide_star")
        source = Source(direction=star["direction"], wavelength=star["wavelength"], altitude=star["altitude"])
        sensors.append(shack_hartmann(sensor, g, tel, source, run["seed"] + k))
    natural = []
    for k, raw in enumerate(_tables(p, data, "natural_stars", False)):
        star = _read(p, raw, "natural_star", ("direction",))
        source = Source(direction=star["direction"], wavelength=star["wavelength"])
        natural.append(TipTiltSensor(tel, source, noise=star["noise"], rng=run["seed"] + 100 + k, focus=star["focus"]))

    tomo = _read(p, _table(p, data, "tomography", True), "tomography")
    if tomo["method"] not in METHODS:
        raise SystemFileError(f"{p}: [tomography] method: expected one of {', '.join(METHODS)}, got {tomo['method']!r}")
    if tomo["split"] and not natural:
        raise SystemFileError(f"{p}: [tomography] split: split tomography needs [[natural_stars]]")
    fit = tuple(Source(d) for d in (tomo["fit"] or [(0.0, 0.0)]))
    science = tuple(Source(d) for d in run["science"]) if run["science"] else fit
    mirrors = []
    for k, raw in enumerate(_tables(p, data, "mirrors", True)):
        m = _read(p, raw, "mirror")
        pitch = g.pitch if m["pitch"] is None else m["pitch"]
        if m["actuators"] is None:
            reach = max(math.hypot(*s.direction) for s in fit + science) * ARCSEC * abs(m["altitude"])
            n = 2 * math.ceil((tel.diameter / 2 + reach) / pitch + 0.5) + 1  # the axis's grid, a guard ring
        else:
            n = int(m["actuators"])
        if n < 2:
            raise SystemFileError(f"{p}: [[mirrors]] {k}: actuators: expected at least 2 across, got {n}")
        geometry = Geometry("fried", n, pitch=pitch)  # actuators at its phase points, centred on the axis
        mirrors.append(DeformableMirror(geometry, coupling=m["coupling"], altitude=m["altitude"]))

    controller = _read(p, _table(p, data, "controller", False), "controller")
    if controller["control"] not in CONTROLS:
        raise SystemFileError(
            f"{p}: [controller] control: expected one of {', '.join(CONTROLS)}, got {controller['control']!r}"
        )
    return TomographicSystem(
        telescope=tel, sensors=tuple(sensors), natural=tuple(natural), mirrors=tuple(mirrors), profile=profile,
        recon_layers=tomo["layers"], method=tomo["method"], fit=fit, science=science,
        laser_focus=tomo["laser_focus"], split=tomo["split"], gain=controller["gain"], delay=int(controller["delay"]),
        rate=controller["rate"], control=controller["control"], low_order_gain=controller["low_order_gain"],
        steps=int(run["steps"]), seed=int(run["seed"]), science_wavelength=run["science_wavelength"], path=p,
    )  # fmt: skip


def _profile(p: Path, table: dict) -> Profile:
    """A named profile (r0 and L0 overridable) or r0, L0 and the layers."""
    values = _read(p, table, "atmosphere")
    raw_layers = table.get("layers")
    name = values["profile"]
    if name is not None:
        if raw_layers is not None:
            raise SystemFileError(f"{p}: [atmosphere]: a named profile ({name!r}) or [[atmosphere.layers]], not both")
        if name not in PROFILES:
            raise SystemFileError(f"{p}: [atmosphere] profile: expected one of {', '.join(PROFILES)}, got {name!r}")
        base = PROFILES[name]
        r0 = base.r0 if values["r0"] is None else values["r0"]
        L0 = base.L0 if values["L0"] is None else values["L0"]
        wavelength = base.wavelength if values["r0"] is None else values["wavelength"]
        return Profile(base.altitudes, base.fractions, base.speeds, base.directions, r0=r0, L0=L0,
                       wavelength=wavelength, name=base.name)  # fmt: skip
    if values["r0"] is None:
        raise SystemFileError(f"{p}: [atmosphere]: give a profile name or r0 with [[atmosphere.layers]]")
    if not isinstance(raw_layers, list) or not raw_layers or not all(isinstance(x, dict) for x in raw_layers):
        raise SystemFileError(f"{p}: [atmosphere] layers: expected one [[atmosphere.layers]] table per layer, got none")
    layers = [read_section(p, raw, "layer", KEYS["layer"], ("fraction", "speed")) for raw in raw_layers]
    return Profile(
        tuple(x["altitude"] for x in layers), tuple(x["fraction"] for x in layers), tuple(x["speed"] for x in layers),
        tuple(x["direction"] for x in layers), r0=values["r0"], L0=25.0 if values["L0"] is None else values["L0"],
        wavelength=values["wavelength"],
    )  # fmt: skip


__all__ = ["SECTIONS", "TOMOGRAPHY_KEYS", "TomographicSystem", "from_toml"]
