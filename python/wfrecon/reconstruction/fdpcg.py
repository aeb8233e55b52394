"""Tomography without a factor: preconditioned conjugate gradients with a Fourier-domain
preconditioner (FDPCG, as MAOS's ``fdpcg.c`` and Yang, Vogel & Ellerbroek 2006), warm-started from
the previous frame.

Why: the direct factor of the layered normal matrix fills in as nodes^2.5 (measured: 234 M entries
at 31 k nodes), so an ELT-size system does not fit. Conjugate gradients need only products with the
normal matrix A = Mᵀ W M + C⁻¹ - U Uᵀ (two sparse products, the prior's, the low-rank term), and
converge in few iterations when preconditioned by an operator close to A⁻¹.

The preconditioner. Every layer's grid is placed in one P x P array in its own node units (the
layers' spacings are c_l s, s the pupil's, c_l the laser stars' cone factor: ``tomography``). A laser
star g sees layer l at the pupil point x as the node x / s + t_gl, t_gl = (h_l theta_g - o_l) /
(c_l s) (o_l the layer grid's origin): a pure shift, the cone absorbed in the spacing. With the pupil
taken as the whole plane,

    s_g(k) = D(k) sum_l exp(2 pi i k . t_gl) x_l(k),

D(k) the slope operator's symbol: the x slope a difference over one lenslet pitch h = q s along x,
averaged along the lenslet's side in y, |D|² = sum over the two axes of (2 sin(pi k_a q) / h)²
T(k_b)², T the side's mean (``edge_mean``: the trapezoid over the q node spacings, cos²(pi k) at
q = 2, what the geometric model's edge mean of the bilinear layers is; a continuous sinc(k q)
instead changed the convergence by under 1 %), times the slopes per node (1 / q²), the density
inside the sensors' footprints (averaging it over the whole array instead, by the fraction the
footprint covers, made the symbol 3-4x below the operator's diagonal there, measured, and the
iterations worse than none). Then,
per spatial frequency k, an L x L Hermitian matrix

    A_lm(k) = sum_g w_g |D(k)|² / q² exp(-2 pi i k . t_gl) exp(2 pi i k . t_gm) + delta_lm p_l(k),

with p_l(k) the prior's symbol, q² (2 cos 2 pi k_x + 2 cos 2 pi k_y - 4)² / V_l + eps_l (the same
LᵀL / V_l + eps_l the sparse prior holds). A(k)⁻¹ is made once for every k (real planes: the half
spectrum); applying the preconditioner is a real FFT per layer, the L x L products, an inverse FFT
per layer. The approximations (periodic plane, no pupil edge, the lenslets' sampling comb and the
laser stars' tip/tilt removal left out, natural stars' footprints taken as the laser stars'
grids) only make it a preconditioner; the iterations solve the true system.

Tried and left out (measured on the 8 m, 4-laser-star MCAO system of ``wfrecon tomography``, the
high-order on-axis phase against the factor's from zero): the laser stars' tip/tilt removal in the
preconditioner by Woodbury on the Fourier inverse (0.146 against 0.149 relative error after 40
iterations: no gain for 2 columns a star); the lenslets' sampling comb (frequencies k and
k + (a, b) / q alias onto the same slopes, so the data term couples them: (q² L)² blocks per
alias group; checked against the operator on a 32 x 32 lenslet natural-star system, its couplings
within 0.03-0.08 of the measured 1-3.5) converged slower (0.83 against 0.45 after 5 iterations,
0.155 against 0.145 after 40): the directions it makes exactly null (aliases whose slopes cancel on
the infinite comb) are not null in the real operator near the pupil's edges, and it amplifies them.
"""

from __future__ import annotations

import math

import numpy as np
import scipy.fft

#: FFT threads: every core (scipy's -1; two on the machines the numbers here were measured on).
WORKERS = -1


class FourierPreconditioner:
    """The FDPCG preconditioner of a ``Tomography`` (module notes).

    Parameters
    ----------
    grids : sequence of Grid
        The layers' grids (spacings c_l s).
    altitudes : sequence of float
        The layers' altitudes, metres.
    sensors : sequence
        The sensors (their sources, pitches, lattices).
    weights : sequence of float
        1 / sigma² per sensor, (rad/m)⁻².
    prior : sequence of (float, float)
        Per layer (q² / V_l, eps_l) of the sparse prior.
    spacing : float
        The layers' node spacing before the cone, metres (the pupil plane's).
    """

    def __init__(self, grids, altitudes, sensors, weights, prior, spacing):
        self.grids = list(grids)
        size = max(max(g.shape) for g in self.grids)
        self.size = scipy.fft.next_fast_len(size)
        # Real planes: the half spectrum of rfft2 (A(-k) is A(k)'s conjugate, so it holds all).
        kx, ky = np.meshgrid(scipy.fft.rfftfreq(self.size), scipy.fft.fftfreq(self.size))  # cycles per node, [y, x]
        n_layers = len(self.grids)
        a = np.zeros(kx.shape + (n_layers, n_layers), complex)
        for s, w in zip(sensors, weights, strict=True):
            if not getattr(s, "local", True):
                continue  # a tip/tilt (focus) sensor: a few global numbers, nothing a per-frequency model holds
            q = s.geometry.pitch / spacing
            # x slope: a difference across the lenslet along x, averaged along its side in y.
            n = int(round(q))
            d2 = (
                (2 * np.sin(np.pi * kx * q)) ** 2 * edge_mean(ky, n) ** 2
                + (2 * np.sin(np.pi * ky * q)) ** 2 * edge_mean(kx, n) ** 2
            ) / s.geometry.pitch**2
            data = w * d2 / q**2  # the density inside the footprint (module notes)
            phases = []
            for grid, h in zip(self.grids, altitudes, strict=True):
                dx, dy = s.source.shift(h)
                tx, ty = (dx - grid.x0) / grid.spacing, (dy - grid.y0) / grid.spacing
                phases.append(np.exp(2j * np.pi * (kx * tx + ky * ty)))
            p = np.stack(phases, axis=-1)  # (P, P, L)
            a += data[..., None, None] * np.conj(p)[..., :, None] * p[..., None, :]
        lap = (2 * np.cos(2 * np.pi * kx) + 2 * np.cos(2 * np.pi * ky) - 4) ** 2
        for layer, (strength, eps) in enumerate(prior):
            a[..., layer, layer] += strength * lap + eps
        self._inverse = np.linalg.inv(a)  # (P, P // 2 + 1, L, L)

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """The preconditioner applied to stacked layer nodes.

        Parameters
        ----------
        x : numpy.ndarray
            (n_nodes,).

        Returns
        -------
        numpy.ndarray
            (n_nodes,).
        """
        planes = np.zeros((len(self.grids), self.size, self.size))
        start = 0
        for layer, g in enumerate(self.grids):
            planes[layer, : g.shape[0], : g.shape[1]] = x[start : start + g.size].reshape(g.shape)
            start += g.size
        spectra = scipy.fft.rfft2(planes, workers=WORKERS)  # (L, P, P // 2 + 1)
        solved = np.matmul(self._inverse, np.moveaxis(spectra, 0, -1)[..., None])[..., 0]  # (P, P // 2 + 1, L)
        back = scipy.fft.irfft2(np.moveaxis(solved, -1, 0), s=(self.size, self.size), workers=WORKERS)
        return np.concatenate([back[layer, : g.shape[0], : g.shape[1]].ravel() for layer, g in enumerate(self.grids)])


def conjugate_gradients(apply, b: np.ndarray, x0: np.ndarray, precondition, iterations: int) -> np.ndarray:
    """``iterations`` steps of preconditioned conjugate gradients on A x = b from x0 (A symmetric
    positive definite, given by ``apply``; ``precondition`` approximates A⁻¹). Written here because
    scipy's ``cg`` has no fixed-iteration, warm-started mode without a tolerance test per step.

    Parameters
    ----------
    apply, precondition : callable
        x -> A x, and r -> M r.
    b, x0 : numpy.ndarray
        Right-hand side and start.
    iterations : int
        Steps.

    Returns
    -------
    numpy.ndarray
        The iterate.
    """
    x = x0.copy()
    r = b - apply(x)
    z = precondition(r)
    p = z.copy()
    rz = float(r @ z)
    for _ in range(iterations):
        if rz == 0 or not math.isfinite(rz):
            break
        ap = apply(p)
        curvature = float(p @ ap)
        if not curvature > 0:  # converged to rounding, or an operator that is not positive definite
            break
        alpha = rz / curvature
        x += alpha * p
        r -= alpha * ap
        z = precondition(r)
        rz_new = float(r @ z)
        p = z + (rz_new / rz) * p
        rz = rz_new
    return x


def edge_mean(k: np.ndarray, q: int) -> np.ndarray:
    """The transfer of a lenslet side's mean (the trapezoid over q node spacings, what the geometric
    model's edge mean of the bilinear layers is when the lattice holds the nodes): (1/q) [sin(pi k
    (q + 1)) / sin(pi k) - cos(pi k q)], cos²(pi k) at q = 2; k in cycles per node."""
    s = np.sin(np.pi * k)
    safe = np.where(np.abs(s) < 1e-12, 1.0, s)
    out = (np.sin(np.pi * k * (q + 1)) / safe - np.cos(np.pi * k * q)) / q
    return np.where(np.abs(s) < 1e-12, 1.0, out)
