"""Sources: where the light comes from.

A source has a direction on the sky, (x, y) in arcsec with x along the lattice's columns (the
optical axis at (0, 0)); a wavelength (metres), the one its sensor senses at; an altitude above
the telescope (metres): infinite for a natural star, finite for a laser guide star (~90 km); and a
flux (photons per second per square metre at the telescope, optional: a sensor's own photon
settings apply when it is None).

What a source sees of a layer at altitude h: the pupil's footprint on the layer is shifted by
h x direction (the direction in radians) and, for a source at a finite altitude H, compressed by
the cone: a pupil point x sees the layer at x (1 - h / H) + h theta. A layer at or above a laser
source's altitude is not crossed by its light: refused (``cone``).
"""

from __future__ import annotations

import dataclasses
import math

from . import validation

#: Radians per arcsecond.
ARCSEC = math.pi / (180 * 3600)
#: The wavelength a source senses at when none is given, metres (where r0 is usually quoted).
DEFAULT_WAVELENGTH = 500e-9


@dataclasses.dataclass(frozen=True)
class Source:
    """A natural or laser guide star, or a science direction (module notes).

    Parameters
    ----------
    direction : tuple of float
        (x, y) on the sky, arcsec.
    wavelength : float
        Metres.
    altitude : float
        Metres above the telescope (inf: a natural star).
    flux : float, optional
        Photons per second per square metre at the telescope.

    Raises
    ------
    ValueError
        A direction that is not two finite numbers, a wavelength or altitude <= 0, a flux < 0.
    """

    direction: tuple[float, float] = (0.0, 0.0)
    wavelength: float = DEFAULT_WAVELENGTH
    altitude: float = math.inf
    flux: float | None = None

    def __post_init__(self):
        try:
            x, y = self.direction
        except (TypeError, ValueError):
            raise ValueError(f"direction: expected (x, y) in arcsec, got {self.direction!r}") from None
        x = validation.number(x, "direction[0]", "an angle in arcsec")
        y = validation.number(y, "direction[1]", "an angle in arcsec")
        object.__setattr__(self, "direction", (x, y))
        object.__setattr__(self, "wavelength", validation.positive(self.wavelength, "wavelength", "metres"))
        object.__setattr__(
            self,
            "altitude",
            validation.positive(self.altitude, "altitude", "metres above the telescope", allow_inf=True),
        )
        if self.flux is not None:
            object.__setattr__(
                self, "flux", validation.number(self.flux, "flux", "photons per second per m²", minimum=0.0)
            )

    @property
    def laser(self) -> bool:
        """Whether the source is at a finite altitude (a laser guide star)."""
        return math.isfinite(self.altitude)

    def shift(self, altitude: float) -> tuple[float, float]:
        """Where the footprint of the pupil's centre falls on a layer: altitude x direction.

        Parameters
        ----------
        altitude : float
            The layer's, metres.

        Returns
        -------
        tuple of float
            (x, y), metres.
        """
        return (altitude * self.direction[0] * ARCSEC, altitude * self.direction[1] * ARCSEC)

    def cone(self, altitude: float) -> float:
        """The footprint's scale on a layer: 1 - altitude / H (1 for a natural star).

        Parameters
        ----------
        altitude : float
            The layer's, metres.

        Returns
        -------
        float
            In (0, 1].

        Raises
        ------
        ValueError
            A layer at or above the source's altitude (its light does not cross it).
        """
        if not self.laser:
            return 1.0
        if altitude >= self.altitude:
            raise ValueError(
                f"altitude: a layer at {altitude:g} m is at or above this laser source ({self.altitude:g} m): "
                "its light does not cross it"
            )
        return 1.0 - altitude / self.altitude


def asterism(count: int, radius: float, *, altitude: float = math.inf, wavelength: float = DEFAULT_WAVELENGTH,
             angle: float = 0.0, centre: bool = False, flux: float | None = None) -> tuple[Source, ...]:  # fmt: skip
    """Guide stars on a ring: ``count`` sources at ``radius`` arcsec, the first at ``angle``
    (radians from +x towards +y), evenly spaced, with an optional one on axis first.

    Parameters
    ----------
    count : int
        Stars on the ring (>= 1; with radius 0 they all sit on axis).
    radius : float
        Arcsec (>= 0).
    altitude : float
        Metres (inf: natural stars; ~90e3 for sodium laser stars).
    wavelength : float
        Metres.
    angle : float
        The first star's position angle, radians.
    centre : bool
        Put one more star on axis, first.
    flux : float, optional
        Photons per second per m² at the telescope.

    Returns
    -------
    tuple of Source
    """
    count = validation.integer(count, "count", 1, what="stars on the ring")
    radius = validation.number(radius, "radius", "a ring radius in arcsec", minimum=0.0)
    angle = validation.number(angle, "angle", "a position angle in radians")
    stars = [Source((0.0, 0.0), wavelength, altitude, flux)] if validation.boolean(centre, "centre") else []
    for k in range(count):
        a = angle + 2 * math.pi * k / count
        stars.append(Source((radius * math.cos(a), radius * math.sin(a)), wavelength, altitude, flux))
    return tuple(stars)
