"""Split tomography's low-order part: the modes laser stars cannot see, measured by natural stars.

Why split. Laser stars lose tip/tilt (the uplink moves the spot) and, usually, focus (the sodium
layer's altitude drifts). In MCAO they also cannot see the plate-scale modes: a quadratic q on a
mirror at altitude h with -q on the ground mirror is zero on axis and, seen theta away, q(x + h
theta) - q(x) = h theta . grad q(x) + const: a tip/tilt that grows across the field, invisible to a
tip/tilt-blind star. Split tomography (Gilles & Ellerbroek; MAOS's ``recon.split=1``, "ahst")
reconstructs the high orders from the laser stars alone, removes these modes from the result, and
drives them from the natural stars with a small reconstructor of their own: the two loops do not
fight over the modes, and the natural stars' few numbers decide only what they measure.

The modes Psi (stacked commands, one column each): tip x / R and tilt y / R, focus r² / R² when a
natural sensor measures focus, and with two or more mirrors the three plate-scale modes (r², x² -
y², 2 x y) / R² on the highest mirror minus the same on the lowest one, R the telescope's radius;
each is the mirrors' best fit of the mode's phase over the fit directions and the natural stars'
(piston removed per direction, the fit's ridge), not the polynomial at the actuators: a ramp of
commands on a Gaussian mirror droops at the pupil's edge (1.2 % of its variance high order,
measured on the tests' 4 m mirror); with the modes at the actuators the tests' one-mirror (LTAO)
split loop left 121.3 nm of high-order residual on axis, with the fitted modes 104.7 (the
integrated tomography 103.5).

The low-order reconstructor. Natural sensor k measures m_k = D_k a + n_k for mode amplitudes a,
D_k its geometric model of the mirrors' phase along its star (``mirrors_matrix``) times Psi:
a-hat = (Dᵀ N⁻¹ D + eps I)⁻¹ Dᵀ N⁻¹ m, least squares weighted by each sensor's noise (an exact
sensor weighted as one of ``NOISE_FLOOR``), eps = ``RIDGE`` x the normal matrix's mean diagonal
(modes no star sees stay at zero). Fewer independent measurements than modes is refused.

Removing the modes from the high orders: c <- c - Psi (Psiᵀ W Psi)⁻¹ Psiᵀ W c with W the fit's
quadratic form (``Tomography.fit_metric``: the residual over the fit directions): the part of c
that looks like the modes where the science is scored, as MAOS does with its fit's metric.

Units: mode amplitudes in radians at the tomography's wavelength per unit of the mode (at the
pupil's edge); measurements in the sensors' units.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from ..system.source import Source
from .tomography import (
    FIT_RIDGE,
    NOISE_FLOOR,
    LowRankSolve,
    Tomography,
    geometric_model,
    lattice_points,
    mirrors_matrix,
)

#: Relative ridge of the low-order reconstructor (keeps a mode no natural star sees at zero).
RIDGE = 1e-9
#: The natural stars' interaction with the modes is refused above this condition number (a mode
#: they barely see would be driven by noise and anisoplanatism; measured 1.6-1.8 on the tests' and
#: the docs' systems).
MAX_CONDITION = 1e4


class LowOrder:
    """The natural stars' low-order modes of split tomography (module notes).

    Parameters
    ----------
    sensors : sequence of TipTiltSensor (or other natural-star sensors)
        The natural stars' sensors, on the tomography's lattice.
    tomography : Tomography
        The high-order tomography (its mirrors, wavelength and fit metric).

    Raises
    ------
    ValueError
        No sensor, a laser star, a tomography without mirrors, a mode the natural stars do not or
        barely see (``MAX_CONDITION``).
    TypeError
        Arguments of the wrong kind.
    """

    def __init__(self, sensors, tomography: Tomography):
        if not isinstance(tomography, Tomography):
            raise TypeError(f"tomography: expected a wfrecon.Tomography, got {type(tomography).__name__}")
        self.sensors = tuple(sensors)
        if not self.sensors:
            raise ValueError("sensors: split tomography needs at least one natural star's sensor")
        for k, s in enumerate(self.sensors):
            if not hasattr(s, "slope_matrix") or not hasattr(s, "source"):
                raise TypeError(f"sensors[{k}]: expected a wfrecon sensor with a source, got {type(s).__name__}")
            if s.source.laser:
                raise ValueError(f"sensors[{k}]: a laser star; the low-order modes are the natural stars'")
        if not tomography.mirrors:
            raise ValueError("tomography: split tomography needs a Tomography made with mirrors")
        self.tomography = tomography
        self.names, self.modes = self._modes(any(getattr(s, "focus", False) for s in self.sensors))
        xs, ys = lattice_points(self.sensors[0].telescope)
        blocks, sigma = [], []
        #: Per natural sensor, the mirrors' phase on its lattice along its star (radians at its
        #: wavelength per command): its interaction, and what a loop subtracts from its screen.
        self.seen = [
            mirrors_matrix(tomography.mirrors, s.source, xs, ys) * (tomography.wavelength / s.source.wavelength)
            for s in self.sensors
        ]
        for s, seen in zip(self.sensors, self.seen, strict=True):
            d = np.asarray(geometric_model(s).slope_matrix() @ (seen @ self.modes))
            blocks.append(d)
            sigma.append(np.full(d.shape[0], max(float(getattr(s, "noise", 0.0)), NOISE_FLOOR)))
        self.interaction = np.vstack(blocks)  # (measurements, modes)
        n_meas, n_modes = self.interaction.shape
        singular = np.linalg.svd(self.interaction, compute_uv=False)
        seen_modes = int(np.sum(singular > singular[0] / MAX_CONDITION))
        if seen_modes < n_modes:
            raise ValueError(
                f"sensors: their {n_meas} measurements see {seen_modes} of the {n_modes} low-order modes "
                f"({', '.join(self.names)}; condition number {MAX_CONDITION:g} at most): more natural stars, spread "
                "across the field (plate scale needs at least two off axis), or a focus-measuring one"
            )
        w = 1.0 / np.concatenate(sigma) ** 2
        normal = self.interaction.T @ (self.interaction * w[:, None])
        ridge = RIDGE * float(np.mean(np.diag(normal)))
        self.reconstructor = np.linalg.solve(normal + ridge * np.eye(n_modes), self.interaction.T * w[None, :])
        self._sizes = [d.shape[0] for d in blocks]
        metric = tomography.fit_metric(self.modes)
        self._removal = (metric, np.linalg.inv(self.modes.T @ metric))

    def _modes(self, focus: bool) -> tuple[tuple[str, ...], np.ndarray]:
        """(names, Psi): the modes as stacked commands, each the mirrors' best fit of it over the fit
        directions and the natural stars' (module notes)."""
        tomo = self.tomography
        radius = self.sensors[0].telescope.diameter / 2
        top = max(m.altitude for m in tomo.mirrors)
        ground = min(m.altitude for m in tomo.mirrors)

        def plane(f):  # the same phase in every direction
            return lambda src, x, y: f(x / radius, y / radius)

        def plate_scale(f):  # f on the top mirror minus f on the ground one, as each direction sees them
            def view(src, x, y):
                (ux, uy), (gx, gy) = src.shift(top), src.shift(ground)
                return f((x + ux) / radius, (y + uy) / radius) - f((x + gx) / radius, (y + gy) / radius)

            return view

        modes = [("tip", plane(lambda x, y: x)), ("tilt", plane(lambda x, y: y))]
        if focus:
            modes.append(("focus", plane(lambda x, y: x**2 + y**2)))
        if len(tomo.mirrors) > 1:
            modes += [("plate scale r²", plate_scale(lambda x, y: x**2 + y**2)),
                      ("plate scale x²-y²", plate_scale(lambda x, y: x**2 - y**2)),
                      ("plate scale 2xy", plate_scale(lambda x, y: 2 * x * y))]  # fmt: skip
        # Fitted where the modes are scored and where they are measured: fitted over the fit
        # directions alone (three on a line, the natural stars around it: the docs' 8 m MCAO file
        # with its stars moved 30" out), the stars' interaction with the six modes had a condition number of
        # 7.8e9 (one mode they did not see) and the loop diverged at its second step; with their
        # directions in the fit, 1.76.
        directions = list(tomo.fit) + [Source(s.source.direction) for s in self.sensors]
        # sum_d F_dᵀ Π F_d + ridge = S - U Uᵀ (Π: each direction's piston removed; U's columns
        # F_dᵀ 1 / sqrt(n)), as the tomography's own fit.
        xs, ys = tomo.fit_points
        seen = [mirrors_matrix(tomo.mirrors, d, xs, ys) for d in directions]
        normal = sp.csr_array(seen[0].T @ seen[0])
        for f in seen[1:]:
            normal = normal + sp.csr_array(f.T @ f)
        normal = normal + FIT_RIDGE * float(normal.diagonal().mean()) * sp.eye_array(normal.shape[0])
        u = np.column_stack([np.asarray(f.sum(axis=0)).ravel() / np.sqrt(xs.size) for f in seen])
        rhs = np.zeros((normal.shape[0], len(modes)))
        for f, d in zip(seen, directions, strict=True):
            for k, (_, target) in enumerate(modes):
                t = target(d, xs, ys)
                rhs[:, k] += f.T @ (t - t.mean())
        return tuple(name for name, _ in modes), LowRankSolve(normal, u, "MMD_AT_PLUS_A").solve(rhs)

    def estimate(self, measurements) -> np.ndarray:
        """The modes' amplitudes from every natural sensor's measurement.

        Parameters
        ----------
        measurements : sequence of array-like
            Per sensor, its measurement (rad per metre).

        Returns
        -------
        numpy.ndarray
            (modes,), radians per unit mode.

        Raises
        ------
        ValueError
            A measurement of another size, or not finite.
        """
        parts = [np.asarray(m, dtype=float).ravel() for m in measurements]
        if len(parts) != len(self.sensors) or any(p.size != n for p, n in zip(parts, self._sizes, strict=False)):
            raise ValueError(f"measurements: expected one per natural sensor of sizes {self._sizes}")
        m = np.concatenate(parts)
        if not np.all(np.isfinite(m)):
            raise ValueError("measurements: expected finite values")
        return self.reconstructor @ m

    def remove(self, commands: np.ndarray) -> np.ndarray:
        """The commands without the modes, in the fit's metric (module notes).

        Parameters
        ----------
        commands : numpy.ndarray
            (n_actuators,) stacked valid commands, radians.

        Returns
        -------
        numpy.ndarray
            The same shape.
        """
        metric, inverse = self._removal
        return commands - self.modes @ (inverse @ (metric.T @ commands))

    def __repr__(self) -> str:
        return f"LowOrder({len(self.sensors)} natural sensors, modes {', '.join(self.names)})"


__all__ = ["MAX_CONDITION", "RIDGE", "LowOrder"]
