"""The checks every public function runs on what it is given, written once.

Each returns the value in its canonical type (``int``, ``float``, a float64 array, a
``numpy.random.Generator``) or raises with a message that names the argument, what was
expected and what came: ``TypeError`` for a value of the wrong kind (a bool, a complex
number, a string where a number goes), ``ValueError`` for one of the right kind out of range.
numpy scalars count as the Python numbers they hold (``np.float32(0.05)`` is a number,
``np.bool_`` is not); complex values are refused rather than cut to their real part.
"""

from __future__ import annotations

import math

import numpy as np

_INTEGERS = (int, np.integer)
_NUMBERS = (int, float, np.integer, np.floating)


def _is_bool(value) -> bool:
    return isinstance(value, (bool, np.bool_))


def is_integer(value) -> bool:
    """Whether ``value`` is an int or a numpy integer, not a bool.

    Parameters
    ----------
    value : object
        What the caller gave.

    Returns
    -------
    bool
    """
    return isinstance(value, _INTEGERS) and not _is_bool(value)


def is_real(value) -> bool:
    """Whether ``value`` is a real number (int, float, numpy integer or floating), not a bool.

    Parameters
    ----------
    value : object
        What the caller gave.

    Returns
    -------
    bool
    """
    return isinstance(value, _NUMBERS) and not _is_bool(value)


def integer(value, name: str, minimum: int | None = None, maximum: int | None = None, *, what: str = "") -> int:
    """``value`` as an int in [minimum, maximum] (either bound optional).

    Parameters
    ----------
    value : object
        What the caller gave.
    name : str
        The argument's name, for the message.
    minimum, maximum : int, optional
        Inclusive bounds.
    what : str
        What the integer counts (", frames", say), added to the message.

    Returns
    -------
    int

    Raises
    ------
    TypeError
        Not an integer (a bool, a float, a string).
    ValueError
        Out of the bounds.
    """
    bounds = _bounds_text(minimum, maximum, "")
    expected = f"an integer{bounds}{f' ({what})' if what else ''}"
    if _is_bool(value) or not isinstance(value, _INTEGERS):
        raise TypeError(f"{name}: expected {expected}, got {_describe(value)}")
    v = int(value)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        raise ValueError(f"{name}: expected {expected}, got {v}")
    return v


def number(
    value,
    name: str,
    what: str = "",
    *,
    minimum: float | None = None,
    maximum: float | None = None,
    strict: bool = False,
    strict_maximum: bool = False,
    allow_inf: bool = False,
) -> float:
    """``value`` as a float, finite (or +inf with ``allow_inf``), within the bounds.

    Parameters
    ----------
    value : object
        What the caller gave.
    name : str
        The argument's name.
    what : str
        What it is, with its unit ("a frame rate in Hz"), for the message.
    minimum, maximum : float, optional
        Bounds; inclusive unless ``strict`` (for the minimum) or ``strict_maximum``.
    strict, strict_maximum : bool
        Whether the minimum, the maximum, is excluded.
    allow_inf : bool
        Accept +inf (an outer scale, a natural star's altitude).

    Returns
    -------
    float

    Raises
    ------
    TypeError
        Not a real number.
    ValueError
        NaN, infinite (unless allowed) or out of the bounds.
    """
    if minimum is not None and maximum is not None:
        bounds = f"in {'(' if strict else '['}{minimum:g}, {maximum:g}{')' if strict_maximum else ']'}"
    elif minimum is not None:
        bounds = f"> {minimum:g}" if strict else f">= {minimum:g}"
    elif maximum is not None:
        bounds = f"< {maximum:g}" if strict_maximum else f"<= {maximum:g}"
    else:
        bounds = ""
    finite = "" if allow_inf or what else "finite "
    expected = (what or f"a {finite}number") + (f" {bounds}" if bounds else "") + (" or inf" if allow_inf else "")
    if _is_bool(value) or not isinstance(value, _NUMBERS):
        raise TypeError(f"{name}: expected {expected}, got {_describe(value)}")
    v = float(value)
    ok = not math.isnan(v) and (math.isfinite(v) or (allow_inf and v == math.inf))
    if ok and minimum is not None:
        ok = v > minimum if strict else v >= minimum
    if ok and maximum is not None:
        ok = v < maximum if strict_maximum else v <= maximum
    if not ok:
        raise ValueError(f"{name}: expected {expected}, got {value!r}")
    return v


def positive(value, name: str, what: str = "", *, allow_inf: bool = False) -> float:
    """``number`` > 0 (finite unless ``allow_inf``).

    Parameters
    ----------
    value : object
        What the caller gave.
    name : str
        The argument's name.
    what : str
        What it is, with its unit.
    allow_inf : bool
        Accept +inf.

    Returns
    -------
    float

    Raises
    ------
    TypeError, ValueError
        As ``number``.
    """
    return number(value, name, what or "a number", minimum=0.0, strict=True, allow_inf=allow_inf)


def boolean(value, name: str) -> bool:
    """True or False (numpy's bool too); anything else is a TypeError.

    Parameters
    ----------
    value : object
        What the caller gave.
    name : str
        The argument's name.

    Returns
    -------
    bool
    """
    if not _is_bool(value):
        raise TypeError(f"{name}: expected True or False, got {_describe(value)}")
    return bool(value)


def choice(value, name: str, allowed) -> str:
    """``value`` if it is one of ``allowed`` (strings), else a ValueError listing them.

    Parameters
    ----------
    value : object
        What the caller gave.
    name : str
        The argument's name.
    allowed : sequence of str
        The names accepted.

    Returns
    -------
    str
    """
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"{name}: expected one of {', '.join(map(repr, allowed))}, got {value!r}")
    return value


def real_array(value, what: str, units: str = "") -> np.ndarray:
    """``value`` as a float64 array: complex, boolean, string and object arrays are a
    TypeError naming ``what`` (numpy alone would drop an imaginary part with only a
    ComplexWarning).

    Parameters
    ----------
    value : array-like
        What the caller gave.
    what : str
        The argument's name.
    units : str
        Its units, for the message.

    Returns
    -------
    numpy.ndarray
        float64 (no copy when it already is).
    """
    a = np.asarray(value)
    if a.dtype.kind not in "fiu":
        kind = "complex numbers" if a.dtype.kind == "c" else f"dtype {a.dtype}"
        raise TypeError(f"{what}: expected real numbers{f' ({units})' if units else ''}, got {kind}")
    return a.astype(float, copy=False)


def to_unit(a) -> tuple[np.ndarray, int]:
    """(a x 2^-e, e) with e = frexp(max abs(a))[1]: the largest magnitude brought to [1/2, 1)
    by a power of two, exactly, so that sums of squares neither overflow nor underflow; every
    scale-free computation here (scores, the turbulence fit) goes through it. (a, 0) for
    zeros or no values.

    Parameters
    ----------
    a : array-like
        Numbers.

    Returns
    -------
    scaled : numpy.ndarray
        float64.
    exponent : int
        e, with ``a == numpy.ldexp(scaled, e)``.
    """
    a = np.asarray(a, dtype=float)
    largest = float(np.max(np.abs(a))) if a.size else 0.0
    if not (largest > 0 and math.isfinite(largest)):
        return a, 0
    e = math.frexp(largest)[1]
    return np.ldexp(a, -e), e


def finite_array(value, what: str, units: str = "") -> np.ndarray:
    """``real_array`` whose every value is finite.

    Parameters
    ----------
    value : array-like
        What the caller gave.
    what : str
        The argument's name.
    units : str
        Its units, for the message.

    Returns
    -------
    numpy.ndarray
    """
    a = real_array(value, what, units)
    bad = int(a.size - np.count_nonzero(np.isfinite(a)))
    if bad:
        raise ValueError(f"{what}: expected finite values{f' ({units})' if units else ''}, got {bad} NaN or infinite")
    return a


def generator(rng) -> np.random.Generator:
    """A numpy Generator from None, a seed >= 0, a SeedSequence or a Generator.

    Parameters
    ----------
    rng : None, int, numpy.random.SeedSequence or numpy.random.Generator
        The seed or generator.

    Returns
    -------
    numpy.random.Generator
    """
    if isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, _INTEGERS) and not _is_bool(rng) and rng < 0:
        raise ValueError(f"rng: expected a seed >= 0 (or None, or a numpy Generator), got {rng}")
    if rng is None or isinstance(rng, np.random.SeedSequence) or (isinstance(rng, _INTEGERS) and not _is_bool(rng)):
        return np.random.default_rng(rng)
    raise TypeError(f"rng: expected None, an integer seed >= 0 or a numpy Generator, got {type(rng).__name__}")


#: Largest mean count a detector pixel or lenslet may be asked for (photons, background) and
#: largest read noise, electrons: numpy's Poisson draws stop near 9.2e18, and 1e15 e- is far past
#: any camera's full well.
MAX_ELECTRONS = 1e15


# electrons documents the arguments every check here takes, in its own numpydoc block (validated
# per function by the docs build): declared boilerplate.
def electrons(value, name: str, expected: str, strict: bool = False) -> float:
    """A detector count: a number >= 0 (> 0 with ``strict``) at most ``MAX_ELECTRONS``.

    Parameters
    ----------
    value : object
        What the caller gave.
    name : str
        The argument's name.
    expected : str
        What it is, for the message (its unit).
    strict : bool
        Refuse 0.

    Returns
    -------
    float
    """
    v = number(value, name, expected, minimum=0.0, strict=strict)
    if v > MAX_ELECTRONS:
        raise ValueError(f"{name}: expected {expected} and at most {MAX_ELECTRONS:g} electrons, got {value!r}")
    return v


def memory_limit(value, name: str = "memory_limit") -> int:
    """A byte count >= 0 (an integer, or a float holding a whole number: 4e9).

    Parameters
    ----------
    value : object
        What the caller gave.
    name : str
        The argument's name.

    Returns
    -------
    int
    """
    if isinstance(value, _NUMBERS) and not _is_bool(value) and not isinstance(value, _INTEGERS):
        v = float(value)
        if math.isfinite(v) and v == math.floor(v):
            value = int(v)
    return integer(value, name, 0, what="bytes")


def same_geometry(a, b) -> bool:
    """Whether two ``Geometry`` objects describe the same grid: kind, N, pitch and mask.

    Parameters
    ----------
    a, b : Geometry
        The geometries.

    Returns
    -------
    bool
    """
    return a.kind == b.kind and a.n == b.n and a.pitch == b.pitch and np.array_equal(a.mask, b.mask)


def _bounds_text(minimum, maximum, unit: str) -> str:
    if minimum is not None and maximum is not None:
        return f" from {minimum} to {maximum}{unit}"
    if minimum is not None:
        return f" >= {minimum}{unit}"
    if maximum is not None:
        return f" <= {maximum}{unit}"
    return ""


def _describe(value) -> str:
    if isinstance(value, (str, bytes)):
        return f"{type(value).__name__} {value!r}"[:80]
    if _is_bool(value) or isinstance(value, (complex, np.complexfloating)):
        return f"{type(value).__name__} {value!r}"
    return type(value).__name__
