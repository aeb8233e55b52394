"""The one registry from a name to a reconstructor: for the command line, the studies, the frames
pipeline and the loop's controllers. A new reconstructor is an entry here (its builder, the
options it takes, whether it knows the turbulence) and its own module; nothing else lists names.
"""

from __future__ import annotations

import dataclasses
import math

from .._core import CuReD, Fourier, Geometry, LeastSquares, Linear, Reconstructor
from .optimal import MAP


@dataclasses.dataclass(frozen=True)
class Entry:
    """One reconstructor of the registry.

    Parameters
    ----------
    label : str
        What figures and summaries call it.
    takes : tuple of str
        The options ``build_reconstructor`` passes it.
    prior : bool
        Whether it is built for the turbulence (needs ``r0``).
    output : str
        "phase" (then the loop fits the mirror to it) or "commands".
    kinds : tuple of str
        The geometries it works on.
    """

    label: str
    takes: tuple[str, ...]
    prior: bool = False
    output: str = "phase"
    kinds: tuple[str, ...] = ("fried", "hudgin", "southwell")


#: Every reconstructor by name (the command line's --method, the studies', the loop's controllers).
REGISTRY: dict[str, Entry] = {
    "lsq": Entry("least squares", ()),
    "fourier": Entry("Fourier", ("boundary", "iterations")),
    "cured": Entry("CuReD", (), kinds=("fried",)),
    "map": Entry("MAP", ("r0", "L0", "noise", "aliasing"), prior=True),
    "map-sparse": Entry("sparse point-model MAP", ("r0", "L0", "noise"), prior=True),
    "wiener": Entry("Wiener", ("boundary", "iterations", "r0", "L0", "noise", "aliasing"), prior=True),
    "im-tsvd": Entry("interaction-matrix TSVD", ("interaction", "cutoff"), output="commands"),
}
#: The names, in the registry's order.
RECONSTRUCTORS = tuple(REGISTRY)
#: The phase reconstructors (slopes -> phase): what sweeps and the frames pipeline run.
PHASE_RECONSTRUCTORS = tuple(n for n, e in REGISTRY.items() if e.output == "phase")
#: Options the builders read, and their defaults where the caller gives none.
OPTIONS = ("boundary", "iterations", "r0", "L0", "noise", "aliasing", "interaction", "cutoff")


def options_for(name: str, available: dict) -> dict:
    """The subset of ``available`` options that reconstructor ``name`` takes (a study offers every
    option it has; each reconstructor gets its own).

    Parameters
    ----------
    name : str
        A registry name.
    available : dict
        Option name -> value.

    Returns
    -------
    dict
    """
    return {k: v for k, v in available.items() if k in _entry(name).takes}


def _entry(name: str) -> Entry:
    if not isinstance(name, str) or name not in REGISTRY:
        raise ValueError(f"unknown reconstructor {name!r}: expected one of {', '.join(map(repr, RECONSTRUCTORS))}")
    return REGISTRY[name]


def build_reconstructor(name: str, geometry: Geometry, **options) -> Reconstructor:
    """The reconstructor ``name`` of ``geometry``. Each takes only what it uses; an option it
    would ignore is an error (a reconstructor silently built without the r0 a user gave is not the
    one asked for):

    * ``"lsq"``: ``LeastSquares``; ``"cured"``: ``CuReD`` (Fried): no options;
    * ``"fourier"``: ``Fourier`` with ``boundary`` (default "extension"; ``iterations`` with
      "gerchberg" only);
    * ``"map"``: the dense ``MAP`` (``aliasing``: the lenslet model, default, or the point
      model); ``"map-sparse"``: the sparse point-model MAP; ``"wiener"``: ``Fourier`` with the
      Wiener filter (``boundary``, ``iterations``, ``aliasing`` as above). These three need
      ``r0`` (metres) and take ``L0`` (metres, default inf) and ``noise`` (slope-noise standard
      deviation, rad per metre, or a pair of arrays; default 0);
    * ``"im-tsvd"``: ``Linear.from_interaction_matrix`` of ``interaction`` (n_slopes, n_actuators)
      with the truncated SVD at ``cutoff`` (default 1e-2): commands, not a phase.

    Parameters
    ----------
    name : str
        The reconstructor (``RECONSTRUCTORS``).
    geometry : Geometry
        Its geometry.
    **options
        Some of ``OPTIONS``, as the entry takes them: boundary (str), iterations (int), r0 and L0
        (metres), noise (rad per metre), aliasing (bool), interaction (matrix), cutoff (relative).

    Returns
    -------
    Reconstructor
        The reconstructor.

    Raises
    ------
    ValueError
        An unknown name, a prior reconstructor without ``r0``, "im-tsvd" without ``interaction``,
        a geometry it does not work on, or an option it does not take.
    """
    entry = _entry(name)
    unknown = [k for k in options if k not in OPTIONS]
    if unknown:
        raise TypeError(f"{unknown[0]}: not an option of build_reconstructor (it knows {', '.join(OPTIONS)})")
    given = {k: v for k, v in options.items() if v is not None}
    extra = [k for k in given if k not in entry.takes]
    if extra:
        uses = f"takes {', '.join(entry.takes)}" if entry.takes else "takes no options"
        raise ValueError(f"{extra[0]}: reconstructor {name!r} does not use it ({name} {uses}); drop it")
    if geometry.kind not in entry.kinds:
        raise ValueError(
            f"reconstructor {name!r}: expected a {' or '.join(map(repr, entry.kinds))} geometry, got {geometry.kind!r}"
        )
    boundary = given.get("boundary")
    if "iterations" in given and boundary != "gerchberg":
        raise ValueError(f"iterations: apply to boundary='gerchberg', got boundary={boundary!r}; drop iterations")
    boundary = "extension" if boundary is None else boundary
    if name == "lsq":
        return LeastSquares(geometry)
    if name == "fourier":
        return Fourier(geometry, boundary=boundary, iterations=given.get("iterations"))
    if name == "cured":
        return CuReD(geometry)
    if name == "im-tsvd":
        if "interaction" not in given:
            raise ValueError("reconstructor 'im-tsvd': expected interaction= (the interaction matrix it inverts)")
        return Linear.from_interaction_matrix(given["interaction"], geometry, method="tsvd", cutoff=given.get("cutoff"))
    if "r0" not in given:
        raise ValueError(f"reconstructor {name!r}: expected r0= (metres): it knows the turbulence")
    r0, L0, noise = given["r0"], given.get("L0", math.inf), given.get("noise", 0.0)
    aliasing = given.get("aliasing", True)
    if name == "map":
        return MAP(geometry, r0=r0, L0=L0, noise=noise, aliasing=aliasing, method="dense")
    if name == "map-sparse":
        return MAP(geometry, r0=r0, L0=L0, noise=noise, aliasing=False, method="sparse")
    return Fourier(geometry, boundary=boundary, iterations=given.get("iterations"), r0=r0, L0=L0, noise=noise,
                   aliasing=aliasing)  # fmt: skip
