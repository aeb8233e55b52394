"""Turbulence profiles: layers in altitude, the angles and sizes that say what they do to a
field, and a profile compressed into a few reconstruction layers.

A ``Profile`` is a list of layers (altitude h_l in metres above the telescope, fraction f_l of
the integrated Cn², summing to 1, wind speed and direction) with the seeing of them all (r0 and
L0 in metres at ``wavelength``, at zenith). It gives ``FrozenFlow`` its layers (``layers()``)
and ``Tomography`` its prior (``fractions``, ``altitudes``).

Isoplanatic angle (Fried 1982, JOSA 72, 52). The phase difference between two directions
theta apart crosses layer l displaced by h_l theta, so (infinite aperture, piston included)

    sigma²(theta) = sum_l D_l(h_l theta) = 6.88 (theta / r0)^(5/3) sum_l f_l h_l^(5/3)
                  = (theta / theta0)^(5/3),  theta0 = 6.88^(-3/5) r0 / h̄ = 0.314 r0 / h̄,

with h̄ = (sum_l f_l h_l^(5/3))^(3/5) and Kolmogorov's D_l(r) = 6.88 (r / r0_l)^(5/3),
r0_l^(-5/3) = f_l r0^(-5/3).

Cone effect (focal anisoplanatism; Fried & Belsher 1994, Tyler 1994). A laser star at H sees
layer l at c_l x (c_l = 1 - h_l / H) where the science star sees x: the residual of a perfect
laser-star correction is e(x) = sum_l phi_l(x) - phi_l(c_l x). Its piston-removed variance over
the pupil W (Kolmogorov) scales as D^(5/3) and defines d0: sigma² = (D / d0)^(5/3). Computed
here by quadrature of the structure function, not from a fitted closed form: for one layer the
covariance of e between pupil points x, y is

    <e(x) e(y)> = -1/2 [D(x - y) + D(c x - c y) - D(x - c y) - D(c x - y)]

(the weights +1, -1 of e sum to zero, so the covariance's constant cancels), and the
piston-removed variance is mean_x <e(x)²> - mean_xy <e(x) e(y)> over a sampled disc
(``cone_variance``; ``tilt=True`` removes the best-fit tilt of e too, the LGS case whose tip/tilt
a natural star measures). Layers are independent: the variances add.

Compression (equivalent layers; Fusco et al. 1999, A&A Suppl. 134, 193; compared with other
methods by Saxenhuber et al. 2017, Appl. Opt. 56, 2621): contiguous groups of layers, each
replaced by one at h_eq = (sum f h^(5/3) / sum f)^(3/5) with the group's fraction, which keeps the
profile's theta0 exactly; speeds likewise with v^(5/3) (keeps tau0). The groups minimise the
f-weighted spread of h^(5/3) (optimal one-dimensional clustering by dynamic programming, exact
for a few dozen layers).

Named profiles (``PROFILES``): "mk13n50", the TMT site-testing Mauna Kea 13N median profile as
MAOS ships it (config/maos/atm_mk13n50p.conf: r0 = 0.186 m at 500 nm, L0 = 30 m, 7 layers);
"eso35", ESO's 35-layer median profile for the ELT as TIPTOP's MORFEO.ini gives it (seeing 0.65"
at 500 nm, so r0 = 0.98 λ / seeing = 0.155 m; L0 = 25 m; the sum of its weights is 1 - 3e-7, renormalised);
"ground" (one layer at 0 m); "two-layer" (0.6 at the ground, 0.4 at 10 km, a textbook case).
Zenith angle is not modelled: give r0 and altitudes along the line of sight.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..system import validation
from ..system.source import ARCSEC, DEFAULT_WAVELENGTH
from .screens import von_karman_structure_function

#: Kolmogorov's structure-function constant, 2 [(24/5) Gamma(6/5)]^(5/6).
KOLMOGOROV = 6.883877182293811
#: Pupil samples per diameter of the cone-effect quadrature (pairs: ~(0.785 n²)²): 1 % at 24.
CONE_QUADRATURE = 32


@dataclasses.dataclass(frozen=True)
class Profile:
    """A turbulence profile (module notes).

    Parameters
    ----------
    altitudes : sequence of float
        Layer altitudes, metres above the telescope (>= 0).
    fractions : sequence of float
        Fractions of the integrated Cn² (> 0, summing to 1 within 1e-6; renormalised).
    speeds : sequence of float, optional
        Wind speeds, m/s (default 10 each).
    directions : sequence of float, optional
        Wind directions, radians from +x towards +y (default 0 each).
    r0 : float
        Fried parameter of all layers together, metres, at ``wavelength``.
    L0 : float
        Outer scale, metres (inf: Kolmogorov).
    wavelength : float
        Where r0 is given, metres.
    name : str
        A label.

    Raises
    ------
    ValueError
        Lengths that differ, an altitude < 0, a fraction <= 0 or fractions that do not sum to 1,
        a negative speed, r0 or L0 out of range.
    """

    altitudes: tuple[float, ...]
    fractions: tuple[float, ...]
    speeds: tuple[float, ...] | None = None
    directions: tuple[float, ...] | None = None
    r0: float = 0.15
    L0: float = 25.0
    wavelength: float = DEFAULT_WAVELENGTH
    name: str = ""

    def __post_init__(self):
        h = _floats(self.altitudes, "altitudes", "altitudes in metres")
        f = _floats(self.fractions, "fractions", "fractions of Cn²")
        if len(f) != len(h):
            raise ValueError(f"fractions: expected one per altitude ({len(h)}), got {len(f)}")
        if any(v < 0 for v in h):
            raise ValueError(f"altitudes: expected altitudes >= 0 m, got {h}")
        if any(v <= 0 for v in f) or abs(sum(f) - 1) > 1e-6:
            raise ValueError(f"fractions: expected fractions > 0 of Cn² summing to 1, got {f} (sum {sum(f):g})")
        total = sum(f)
        f = tuple(v / total for v in f)
        speeds = (10.0,) * len(h) if self.speeds is None else _floats(self.speeds, "speeds", "wind speeds in m/s")
        directions = (0.0,) * len(h) if self.directions is None else _floats(
            self.directions, "directions", "wind directions in radians"
        )  # fmt: skip
        for name, values in (("speeds", speeds), ("directions", directions)):
            if len(values) != len(h):
                raise ValueError(f"{name}: expected one per altitude ({len(h)}), got {len(values)}")
        if any(v < 0 for v in speeds):
            raise ValueError(f"speeds: expected wind speeds >= 0 m/s, got {speeds}")
        object.__setattr__(self, "altitudes", h)
        object.__setattr__(self, "fractions", f)
        object.__setattr__(self, "speeds", speeds)
        object.__setattr__(self, "directions", directions)
        object.__setattr__(self, "r0", validation.positive(self.r0, "r0", "a Fried parameter in metres"))
        object.__setattr__(self, "L0", validation.positive(self.L0, "L0", "an outer scale in metres", allow_inf=True))
        object.__setattr__(self, "wavelength", validation.positive(self.wavelength, "wavelength", "metres"))

    def __len__(self) -> int:
        return len(self.altitudes)

    def layers(self) -> tuple[tuple[float, float, float, float], ...]:
        """The layers as ``FrozenFlow`` takes them: (fraction, speed m/s, direction rad, altitude m).

        Returns
        -------
        tuple of tuple of float
        """
        return tuple(zip(self.fractions, self.speeds, self.directions, self.altitudes, strict=True))  # type: ignore[arg-type]

    @property
    def mean_altitude(self) -> float:
        """h̄ = (sum f h^(5/3))^(3/5), metres: the altitude the isoplanatic angle sees."""
        return float(sum(f * h ** (5 / 3) for f, h in zip(self.fractions, self.altitudes, strict=True)) ** 0.6)

    # isoplanatic_angle and r0_at take the same optional wavelength, each documented in its own
    # numpydoc block (validated per method by the docs build): declared boilerplate.
    def isoplanatic_angle(self, wavelength: float | None = None) -> float:
        """theta0 = 0.314 r0 / h̄ (module notes), arcsec, at ``wavelength`` (r0 scales as λ^(6/5)).

        Parameters
        ----------
        wavelength : float, optional
            Metres (default the profile's).

        Returns
        -------
        float
            Arcsec (inf for a profile all at the ground).
        """
        r0 = self.r0_at(wavelength)
        hbar = self.mean_altitude
        if hbar == 0:
            return math.inf
        return KOLMOGOROV ** (-3 / 5) * r0 / hbar / ARCSEC

    def r0_at(self, wavelength: float | None = None) -> float:
        """r0 at ``wavelength`` (metres), r0 λ^(6/5) scaled from the profile's.

        Parameters
        ----------
        wavelength : float, optional
            Metres (default the profile's).

        Returns
        -------
        float
            Metres.
        """
        if wavelength is None:
            return self.r0
        wavelength = validation.positive(wavelength, "wavelength", "metres")
        return self.r0 * (wavelength / self.wavelength) ** 1.2

    def cone_variance(self, laser_altitude: float, diameter: float, *, tilt: bool = False,
                      wavelength: float | None = None, samples: int = CONE_QUADRATURE) -> float:  # fmt: skip
        """The residual variance (rad² at ``wavelength``) of a perfect correction measured on a
        laser star at ``laser_altitude`` over a circular pupil of ``diameter``, piston removed
        (and tip/tilt with ``tilt=True``), by quadrature of the structure function (module notes;
        von Kármán at the profile's L0).

        Parameters
        ----------
        laser_altitude : float
            H, metres (above every layer).
        diameter : float
            D, metres.
        tilt : bool
            Remove the residual's tip/tilt too.
        wavelength : float, optional
            Metres (default the profile's).
        samples : int
            Quadrature points per diameter.

        Returns
        -------
        float
            rad².

        Raises
        ------
        ValueError
            A laser star at or below a layer.
        """
        H = validation.positive(laser_altitude, "laser_altitude", "metres above the telescope")
        D = validation.positive(diameter, "diameter", "metres")
        n = validation.integer(samples, "samples", 4, 128, what="quadrature points per diameter")
        if max(self.altitudes) >= H:
            raise ValueError(
                f"laser_altitude: expected above every layer (highest {max(self.altitudes):g} m), got {H:g}"
            )
        r0 = self.r0_at(wavelength)
        c = (np.arange(n) + 0.5) / n * D - D / 2
        x, y = np.meshgrid(c, c)
        inside = np.hypot(x, y) <= D / 2
        p = np.stack([x[inside], y[inside]], axis=1)
        m = p.shape[0]
        # The projector removing piston (and tilt) from e over the sampled pupil: e - B (BᵀB)⁻¹ Bᵀ e.
        basis = np.ones((m, 1)) if not tilt else np.column_stack([np.ones(m), p])
        q, _ = np.linalg.qr(basis)
        total = 0.0
        for f, h in zip(self.fractions, self.altitudes, strict=True):
            if h == 0:
                continue
            cone = 1 - h / H
            r0_l = r0 * f ** (-3 / 5)

            def d(a, b, r0_l=r0_l):
                return von_karman_structure_function(
                    np.hypot(*(a[:, None, :] - b[None, :, :]).transpose(2, 0, 1)), r0_l, self.L0
                )

            cov = -0.5 * (d(p, p) + d(cone * p, cone * p) - d(p, cone * p) - d(cone * p, p))
            # Variance of (I - Q Qᵀ) e averaged over the pupil: tr[(I - QQᵀ) C (I - QQᵀ)] / m.
            cq = cov @ q
            total += float((np.trace(cov) - 2 * np.trace(q.T @ cq) + np.trace((q.T @ cq) @ (q.T @ q))) / m)
        return total

    def cone_diameter(self, laser_altitude: float, *, tilt: bool = False, wavelength: float | None = None,
                      diameter: float = 8.0) -> float:  # fmt: skip
        """d0 of the cone effect, metres: sigma² = (D / d0)^(5/3) (module notes), from
        ``cone_variance`` at ``diameter`` (d0 does not depend on D for Kolmogorov turbulence;
        with a finite L0 it grows slowly with D).

        Parameters
        ----------
        laser_altitude : float
            H, metres.
        tilt : bool
            Tip/tilt removed too.
        wavelength : float, optional
            Metres (default the profile's).
        diameter : float
            The aperture it is evaluated at, metres.

        Returns
        -------
        float
            Metres (inf for a profile all at the ground).
        """
        var = self.cone_variance(laser_altitude, diameter, tilt=tilt, wavelength=wavelength)
        return math.inf if var == 0 else diameter * var ** (-3 / 5)

    def compress(self, count: int) -> Profile:
        """The profile in ``count`` equivalent layers (module notes): theta0 and tau0 kept.

        Parameters
        ----------
        count : int
            Layers wanted (>= 1; at least the profile's gives it back).

        Returns
        -------
        Profile
        """
        count = validation.integer(count, "count", 1, what="layers")
        if count >= len(self):
            return self
        order = np.argsort(self.altitudes, kind="stable")
        f = np.asarray(self.fractions)[order]
        u = np.asarray(self.altitudes)[order] ** (5 / 3)
        groups = _cluster(u, f, count)
        h, w, v = [], [], []
        speeds = np.asarray(self.speeds)[order]
        directions = np.asarray(self.directions)[order]
        dirs = []
        for a, b in groups:
            fw = f[a:b]
            w.append(float(fw.sum()))
            h.append(float((fw @ u[a:b] / fw.sum()) ** 0.6))
            v.append(float((fw @ speeds[a:b] ** (5 / 3) / fw.sum()) ** 0.6))
            dirs.append(float(directions[a:b][np.argmax(fw)]))  # the strongest layer's wind
        return Profile(tuple(h), tuple(w), tuple(v), tuple(dirs), self.r0, self.L0, self.wavelength,
                       f"{self.name} in {count}".strip())  # fmt: skip


def _cluster(u: np.ndarray, f: np.ndarray, count: int) -> list[tuple[int, int]]:
    """Contiguous groups of sorted values u (weights f) minimising sum f (u - mean)²: dynamic
    programming over the split points, O(count n²)."""
    n = u.size
    cw = np.concatenate([[0.0], np.cumsum(f)])
    cu = np.concatenate([[0.0], np.cumsum(f * u)])
    cuu = np.concatenate([[0.0], np.cumsum(f * u * u)])

    def cost(a, b):
        w = cw[b] - cw[a]
        return cuu[b] - cuu[a] - (cu[b] - cu[a]) ** 2 / w

    best = np.full((count + 1, n + 1), np.inf)
    split = np.zeros((count + 1, n + 1), int)
    best[0, 0] = 0.0
    for k in range(1, count + 1):
        for b in range(k, n + 1):
            for a in range(k - 1, b):
                c = best[k - 1, a] + cost(a, b)
                if c < best[k, b]:
                    best[k, b], split[k, b] = c, a
    groups, b = [], n
    for k in range(count, 0, -1):
        a = split[k, b]
        groups.append((a, b))
        b = a
    return groups[::-1]


def _floats(values, name: str, what: str) -> tuple[float, ...]:
    try:
        out = tuple(float(v) for v in np.atleast_1d(np.asarray(values, dtype=float)))
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a sequence of {what}, got {values!r}") from None
    if not out or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{name}: expected a non-empty sequence of finite {what}, got {values!r}")
    return out


#: Named profiles (module notes for their sources).
PROFILES: dict[str, Profile] = {
    "mk13n50": Profile(
        (0.0, 500.0, 1000.0, 2000.0, 4000.0, 8000.0, 16000.0),
        (0.4557, 0.1295, 0.0442, 0.0506, 0.1167, 0.0926, 0.1107),
        (5.6, 5.77, 6.25, 7.57, 13.31, 19.06, 12.14),
        None,
        r0=0.186,
        L0=30.0,
        name="mk13n50",
    ),
    "eso35": Profile(
        (
            30.0,
            90.0,
            150.0,
            200.0,
            245.0,
            300.0,
            390.0,
            600.0,
            1130.0,
            1880.0,
            2630.0,
            3500.0,
            4500.0,
            5500.0,
            6500.0,
            7500.0,
            8500.0,
            9500.0,
            10500.0,
            11500.0,
            12500.0,
            13500.0,
            14500.0,
            15500.0,
            16500.0,
            17500.0,
            18500.0,
            19500.0,
            20500.0,
            21500.0,
            22500.0,
            23500.0,
            24500.0,
            25500.0,
            26500.0,
        ),
        (
            0.241954,
            0.119977,
            0.0968817,
            0.0589889,
            0.0472911,
            0.0472911,
            0.0472911,
            0.0472911,
            0.0398925,
            0.0323939,
            0.0161969,
            0.0260951,
            0.0155971,
            0.0103980,
            0.00999811,
            0.0119977,
            0.00400924,
            0.0139974,
            0.0129975,
            0.00700868,
            0.0159970,
            0.0258951,
            0.0190964,
            0.00986813,
            0.00616883,
            0.00400924,
            0.00246953,
            0.00215959,
            0.00184965,
            0.00135974,
            0.00110979,
            0.000616883,
            0.000925825,
            0.000493907,
            0.000431918,
        ),
        (
            5.5,
            5.5,
            5.1,
            5.5,
            5.6,
            5.7,
            5.8,
            6.0,
            6.5,
            7.0,
            7.5,
            8.5,
            9.5,
            11.5,
            17.5,
            23.0,
            26.0,
            29.0,
            32.0,
            27.0,
            22.0,
            14.5,
            9.5,
            6.3,
            5.5,
            6.0,
            6.5,
            7.0,
            7.5,
            8.0,
            8.5,
            9.0,
            9.5,
            10.0,
            10.0,
        ),
        tuple(
            math.radians(d)
            for d in (
                0,
                -10,
                0,
                0,
                10,
                20,
                0,
                0,
                0,
                -20,
                0,
                0,
                -10,
                0,
                10,
                -20,
                10,
                0,
                -20,
                -20,
                0,
                -20,
                0,
                0,
                80,
                80,
                70,
                60,
                90,
                80,
                80,
                100,
                70,
                80,
                70,
            )
        ),
        r0=0.98 * 500e-9 / (0.65 * ARCSEC),
        L0=25.0,
        name="eso35",
    ),  # fmt: skip
    "ground": Profile((0.0,), (1.0,), r0=0.15, L0=25.0, name="ground"),
    "two-layer": Profile((0.0, 10000.0), (0.6, 0.4), (10.0, 20.0), r0=0.15, L0=25.0, name="two-layer"),
}


def profile(name: str) -> Profile:
    """A named profile (``PROFILES``).

    Parameters
    ----------
    name : str
        One of ``PROFILES``.

    Returns
    -------
    Profile
    """
    if name not in PROFILES:
        raise ValueError(f"profile: expected one of {', '.join(map(repr, PROFILES))}, got {name!r}")
    return PROFILES[name]
