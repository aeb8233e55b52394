"""Tomography: the turbulence on a few layers in altitude from many guide stars, and the mirrors'
commands that correct it over a field.

Model
-----
Reconstruction layer l (altitude h_l, share f_l of Cn²) is a phase on a square grid of nodes
``spacing`` c_l metres apart with a node on the axis, wide enough for every footprint (the layer's
meta-pupil); c_l = 1 - h_l / H with H the laser stars' altitude (the lowest, if they differ; 1
without laser stars). Sensor g (a
geometric Shack-Hartmann: its lattice of S x S samples p_g apart, its source at direction theta_g
and altitude H_g, wavelength λ_g) sees at lattice sample x

    phi_g(x) = (λ / λ_g) sum_l x_l(c_gl x + h_l theta_g),   c_gl = 1 - h_l / H_g (1 for a star),

the layers bilinear between their nodes (the ray-tracing matrix H_gl, sparse: four nodes per
sample). The nodes closer by c_l (MAOS's choice, ``recon_geom.c``) make a laser star's lattice land
on every layer as that layer's node grid shifted by a constant, c_gl x / (c_l spacing) = x / spacing:
the same bilinear weights at every sample, a shift-invariant model (what the Fourier
preconditioner of ``method="cg"`` assumes; with one spacing for all layers it failed, below).
The sensor measures s_g = G_g phi_g + n_g: G_g is its own geometric model (``slope_matrix``:
trapezoid edge means of the lattice), so the model is the simulated sensor's, not a second
approximation. A diffractive Shack-Hartmann (camera spots, centroids) is modelled by its geometric
twin (``geometric_model``), as MAOS models its physical-optics sensors: right while the spots stay
inside their pixels (on the tests' 4 m system a 4 lambda/d field saturated at the laser stars'
residual, gain 0.45, and the loop stalled at 835 nm; 16 lambda/d closed it at 135 nm); its noise
comes from photons, so the caller gives it (``noise=``). Stacking every sensor, s = M x + n with
M_g = G_g [H_g1 ... H_gL]. A laser star's tip/tilt is not measured (the uplink moves the spot):
P_g removes the mean of its x slopes and of its y slopes, from the data and from the model (and,
with ``laser_focus=False``, the slopes of a focus: the sodium layer's altitude drifts).

Minimum variance. With Gaussian turbulence x ~ N(0, C) and noise n ~ N(0, N) (white, sigma_g per
sensor), the estimate is x̂ = (Mᵀ P N⁻¹ P M + C⁻¹)⁻¹ Mᵀ P N⁻¹ s. The prior's inverse is sparse
(the biharmonic approximation, as the lattice MAP uses for one layer): C_l⁻¹ ≈ q² LᵀL / V_l
+ eps_l I, L the 5-point Laplacian on the layer's grid with free edges, V_l the variance of the
Laplacian of von Kármán turbulence of r0_l = r0 f_l^(-3/5) on a grid of the sensors' pitch h
(``laplacian_variance``: MAOS's scaling, derived) and q = h / spacing: the strength matched at the
pitch, the lattice MAP's rule (module ``lattice``; here at q = 2, 30 screens, 1.001 and 1.005 x the
dense estimate's residual at 0.5 and 2 rad/m of noise, against 1.004 and 1.003 with V at the node
spacing: the rule matters little once the diagonal term below is right), and eps_l =
1 / (n_l Var(x_l)), n_l the layer's nodes and Var(x_l) = D(grid's side) / 2 its phase's variance
over the grid (von Kármán). LᵀL does not see the piston, so something must pin it; on its own this
term gives the grid's mean the phase's variance and a tilt across it 12 Var / side² (rad/m)²,
above the turbulence's, so the slopes decide the tilt. Measured: eps_l = 1 / Var(x_l) (every node
an independent Var) shrank the estimate's tilt by a few per cent, which pseudo-open-loop control
leaves on the mirror: 65 nm of tip/tilt on MAOS's NGS SCAO case against MAOS's 19; with 1 / (n Var),
18 nm (and 1e-4 / Var the same: the tilt is then the data's). A layer's weight in the prior is
1 / f_l: a weak layer is held near zero.

Solving. For a natural star P = I and the normal matrix A = Mᵀ N⁻¹ M + C⁻¹ is sparse (each slope
touches ~16 nodes per layer). A laser star adds a rank-2 term: Mᵀ P N⁻¹ P M = Mᵀ N⁻¹ M - U_g U_gᵀ
with U_g's two columns Mᵀ t_a / (sigma_g sqrt(n_a)) (t_a the indicator of its slopes along axis
a). So A = S - U Uᵀ with S sparse and U of two columns per laser star: S is factorized once
(SuperLU with the COLAMD ordering: 11 M factor entries for 7.8 k unknowns on the 8 m, 4-star,
4-layer system of ``wfrecon tomography``, against 14 M with minimum degree on A + Aᵀ; the layers'
couplings at every star's shift make the fronts wide), Z = S⁻¹ U and K = (I - Uᵀ Z)⁻¹ made once,
and a frame costs one sparse solve: x̂ = y + Z K (Uᵀ y), y = S⁻¹ b (Woodbury). Why a factorization
and not conjugate gradients: at these sizes the factor builds in seconds and a solve is one pass
over it; conjugate gradients preconditioned by each layer's own block (measured on the same
system) were still 36 % off after 40 iterations, the layers being coupled more strongly than
they are each conditioned. At ELT scale the factor does not fit: its fill grows as nodes^2.5
(``SPARSE_MAX_NODES``).

``method="cg"``: no factor. Conjugate gradients on A x = b with A applied as Mᵀ W P (M x) + C⁻¹ x
(two sparse products, the laser stars' projection of M x and the prior's: W is uniform over each
sensor's slopes, so Mᵀ P W P M = Mᵀ W P M, no low-rank term), preconditioned in the Fourier domain (``fdpcg``:
per spatial frequency, the layers' L x L normal matrix of a periodic, edgeless, shift-invariant
model), each estimate started from the previous one (a loop's open-loop turbulence moves a few
centimetres a frame). Measured on the README's 8 m MCAO loop (``CG_WARM_ITERATIONS``): 20
iterations a frame give 111.6 nm on axis against the factor's 108.1; on MAOS's D = 5 m LTAO and
MCAO cases 103.5 / 140.3 nm of high order against the factor's 104.2 / 140.9 (three seeds). From zero it
converges to the factor's estimate (tested: the high-order phase within 2 % after 100
iterations). With one node spacing on every layer (the cone left to the bilinear weights) the
same preconditioner made the loop 4x worse than no preconditioner (425 against 167 nm at 6
iterations): a laser star's footprint on a layer at 16 km is 18 % smaller, so its shifts drift
across the pupil by up to 2.5 nodes and the model's cross-layer phases are wrong above ~0.2
cycles per node.

The dense reference (``method="dense"``) is the same estimate with the true covariance:
C_l[i, j] = f_l (B(0) - D(r_ij) / 2) at r0 (von Kármán, finite L0),
x̂ = C Mᵀ P (P M C Mᵀ P + N)⁻¹ P s. Used at small sizes to check the sparse one.

Fitting. Mirror m (a ``DeformableMirror`` at conjugation altitude a_m, actuators at its
geometry's phase points, centred on the axis, pitch from its geometry) makes the phase
sum_k c_k f((u - u_k) / pitch) at a point u of its plane; direction d sees it at x + a_m theta_d.
The commands minimise sum_d w_d |Π (F_d c - H_d x̂)|² + eps |c|² over the pupil samples of each
fit direction d (the telescope's pupil at ``fit_spacing``, a quarter pitch by default: coarser, the
mirror rings between the samples it is fit on), Π removing the piston of each
direction (a piston costs nothing; a mirror that spends its stroke on it fits the rest worse):
(sum_d w_d F_dᵀ Π F_d + eps I) c = sum_d w_d F_dᵀ Π H_d x̂. Π = I - 1 1ᵀ / n_d is again a rank-one
update per direction, solved by Woodbury on the sparse factor. The fit matrix
R = A_fit⁻¹ sum_d w_d F_dᵀ Π H_d is applied as a sparse product then a solve per frame.

The modes: SCAO, one on-axis star and fit on axis; GLAO, the fit directions the guide stars
(the average of their views, one ground mirror); LTAO, the stars around the target and the fit
on axis; MCAO, mirrors at several altitudes and the fit over a field. All are one estimator:
the sensors, mirrors and fit directions make the mode.

Units: layers and commands in radians at ``wavelength`` (where r0 is given); slopes in each
sensor's units (rad per metre at its source's wavelength); noise as the sensors' (rad/m).
"""

from __future__ import annotations

import math
import time

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..atmosphere.screens import von_karman_structure_function
from ..atmosphere.statistics import laplacian_variance
from ..system import validation
from ..system.source import DEFAULT_WAVELENGTH, Source
from ..system.telescope import Telescope
from .fdpcg import FourierPreconditioner, conjugate_gradients

METHODS = ("sparse", "cg", "dense")
#: Conjugate-gradient iterations of ``method="cg"``: from zero on the first frame, and from the
#: previous frame's estimate after it (a loop's open-loop turbulence moves little per frame). Measured
#: on the README's 8 m MCAO loop (4 laser stars, 4 layers, 500 Hz, 200 steps), high-order residual on
#: axis against the sparse factor's 108.1 nm: 3 warm iterations 142.8, 6 124.0, 10 116.9, 20 111.6,
#: 60 109.2.
CG_COLD_ITERATIONS, CG_WARM_ITERATIONS = 100, 20
#: The fit's pupil samples per sensor pitch: at 2 a Gaussian mirror (coupling 0.223, actuators at
#: the pitch) rings between the samples it is fit on, 151 nm of residual against 94 at 4 and 95 at 8
#: (measured on MAOS's D = 5 m NGS SCAO case, one frame of the estimate fit on axis; the best fit of the
#: truth itself is 81 nm).
FIT_SAMPLES = 4
#: Relative ridge of the mirrors' fit (keeps actuators no direction sees finite).
FIT_RIDGE = 1e-6
#: The sparse factor refuses systems above this many layer nodes, before factorizing (SuperLU cannot
#: be interrupted or bounded): its fill grows as nodes^2.5 (measured with 6 laser stars, 10 layers:
#: 31.5 M entries at 13.9 k nodes, 234 M and 5.6 GB peak at 30.7 k), so 60 k nodes would need ~15 GB.
SPARSE_MAX_NODES = 60000
#: The dense reference refuses systems above this many layer nodes (an n² covariance).
DENSE_MAX_NODES = 12000
#: An exact sensor (noise 0) is weighted as one of this slope noise, rad per metre: the data then
#: outweigh any prior by ~1e8 at a metre pitch, yet the normal matrix stays factorizable.
NOISE_FLOOR = 1e-4


class LowRankSolve:
    """Solves (S - U Uᵀ) x = b: S (sparse) factorized once by SuperLU, the rank-k term by Woodbury,
    x = y + Z (I - Uᵀ Z)⁻¹ Uᵀ y with y = S⁻¹ b and Z = S⁻¹ U made once. What the estimate (the laser
    stars' tip/tilt), the fit (each direction's piston) and split tomography's modes (``low_order``)
    all need.

    Parameters
    ----------
    s : scipy.sparse matrix
        (n, n), symmetric positive definite.
    u : numpy.ndarray or None
        (n, k) columns of the low-rank term (None or k = 0: S alone).
    permc_spec : str
        SuperLU's column ordering.
    """

    def __init__(self, s, u: np.ndarray | None, permc_spec: str):
        self._lu = spla.splu(sp.csc_array(s), permc_spec=permc_spec)
        self._woodbury: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        if u is not None and u.shape[1]:
            u = np.asarray(u)
            z = self._lu.solve(u)
            self._woodbury = (u, z, np.linalg.inv(np.eye(u.shape[1]) - u.T @ z))

    @property
    def nnz(self) -> int:
        """Entries of the factor (L and U)."""
        return int(self._lu.L.nnz + self._lu.U.nnz)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """x for a right-hand side b: (n,) or (n, m).

        Parameters
        ----------
        b : numpy.ndarray

        Returns
        -------
        numpy.ndarray
            The same shape.
        """
        y = self._lu.solve(b)
        if self._woodbury is not None:
            u, z, k = self._woodbury
            y = y + z @ (k @ (u.T @ y))
        return y


class Grid:
    """A layer's square grid: ``shape`` (rows, cols) nodes ``spacing`` metres apart, node [i, j]
    at x = x0 + j spacing, y = y0 + i spacing.

    Parameters
    ----------
    x0, y0 : float
        The first node, metres.
    spacing : float
        Metres between nodes.
    shape : tuple of int
        (rows, cols).
    """

    def __init__(self, x0: float, y0: float, spacing: float, shape: tuple[int, int]):
        self.x0, self.y0, self.spacing, self.shape = (
            float(x0),
            float(y0),
            float(spacing),
            (int(shape[0]), int(shape[1])),
        )

    @property
    def size(self) -> int:
        """Nodes, rows x cols."""
        return self.shape[0] * self.shape[1]

    @classmethod
    def covering(cls, xs: np.ndarray, ys: np.ndarray, spacing: float) -> Grid:
        """The smallest grid with a node on the axis and one cell of margin around the points.

        Parameters
        ----------
        xs, ys : numpy.ndarray
            Points, metres.
        spacing : float
            Metres.

        Returns
        -------
        Grid
        """
        lo_x, hi_x = math.floor(xs.min() / spacing) - 1, math.ceil(xs.max() / spacing) + 1
        lo_y, hi_y = math.floor(ys.min() / spacing) - 1, math.ceil(ys.max() / spacing) + 1
        return cls(lo_x * spacing, lo_y * spacing, spacing, (hi_y - lo_y + 1, hi_x - lo_x + 1))

    def nodes(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of every node, C order.

        Returns
        -------
        tuple of numpy.ndarray
            (size,) each, metres.
        """
        y, x = np.meshgrid(self.y0 + self.spacing * np.arange(self.shape[0]),
                           self.x0 + self.spacing * np.arange(self.shape[1]), indexing="ij")  # fmt: skip
        return x.ravel(), y.ravel()

    def bilinear(self, xs: np.ndarray, ys: np.ndarray) -> sp.csr_array:
        """The bilinear interpolation from the nodes to points: (points, nodes), four entries a row.

        Parameters
        ----------
        xs, ys : numpy.ndarray
            Points, metres, inside the grid.

        Returns
        -------
        scipy.sparse.csr_array

        Raises
        ------
        ValueError
            A point outside the grid.
        """
        u = (np.ravel(xs) - self.x0) / self.spacing
        v = (np.ravel(ys) - self.y0) / self.spacing
        rows, cols = self.shape
        eps = 1e-9
        if u.min() < -eps or v.min() < -eps or u.max() > cols - 1 + eps or v.max() > rows - 1 + eps:
            raise ValueError(
                "a footprint falls outside its layer's grid (a direction outside the field it was made for)"
            )
        j = np.clip(np.floor(u).astype(np.int64), 0, cols - 2)
        i = np.clip(np.floor(v).astype(np.int64), 0, rows - 2)
        fu, fv = u - j, v - i
        point = np.arange(u.size)
        r = np.repeat(point, 4)
        c = np.stack([i * cols + j, i * cols + j + 1, (i + 1) * cols + j, (i + 1) * cols + j + 1], axis=1).ravel()
        w = np.stack([(1 - fv) * (1 - fu), (1 - fv) * fu, fv * (1 - fu), fv * fu], axis=1).ravel()
        return sp.csr_array((w, (r, c)), shape=(u.size, self.size))

    def laplacian(self) -> sp.csr_array:
        """The 5-point Laplacian with free edges (a node's missing neighbours dropped, its
        centre weight minus the count of the others): constants are its only null space.

        Returns
        -------
        scipy.sparse.csr_array
            (nodes, nodes), per spacing² omitted (the prior's scale carries it).
        """
        rows, cols = self.shape
        index = np.arange(self.size).reshape(rows, cols)
        r, c, w = [], [], []
        count = np.zeros((rows, cols))
        for di, dj in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            a = index[max(0, -di) : rows - max(0, di), max(0, -dj) : cols - max(0, dj)]
            b = index[max(0, di) : rows + min(0, di), max(0, dj) : cols + min(0, dj)]
            r.append(a.ravel())
            c.append(b.ravel())
            w.append(np.ones(a.size))
            count[max(0, -di) : rows - max(0, di), max(0, -dj) : cols - max(0, dj)] += 1
        r.append(index.ravel())
        c.append(index.ravel())
        w.append(-count.ravel())
        return sp.csr_array((np.concatenate(w), (np.concatenate(r), np.concatenate(c))), shape=(self.size, self.size))


def lattice_points(telescope: Telescope) -> tuple[np.ndarray, np.ndarray]:
    """(x, y) of every sample of a telescope's lattice, C order, metres from the axis.

    Parameters
    ----------
    telescope : Telescope

    Returns
    -------
    tuple of numpy.ndarray
        (S², ) each.
    """
    s = telescope.lattice_size
    c = (np.arange(s) - (s - 1) / 2) * telescope.pixel_scale
    y, x = np.meshgrid(c, c, indexing="ij")
    return x.ravel(), y.ravel()


def footprint(source: Source, altitude: float, xs: np.ndarray, ys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where the light from pupil points (xs, ys) towards ``source`` crosses ``altitude``:
    c x + h theta (module notes).

    Parameters
    ----------
    source : Source
    altitude : float
        Metres.
    xs, ys : numpy.ndarray
        Pupil points, metres.

    Returns
    -------
    tuple of numpy.ndarray
        Metres on the layer.
    """
    cone = source.cone(altitude)
    dx, dy = source.shift(altitude)
    return cone * xs + dx, cone * ys + dy


def geometric_model(sensor, name: str = "sensor"):
    """The sensor whose ``slope_matrix`` is the tomography's model of ``sensor``: itself for a
    geometric Shack-Hartmann or a tip/tilt sensor, its geometric twin (the same lenslets, lattice and
    star) for a diffractive one (module notes: the spots' centroids follow the mean gradient, slope
    for slope, while the spot stays inside its lenslet's pixels).

    Parameters
    ----------
    sensor : ShackHartmann or TipTiltSensor
    name : str
        How errors name it.

    Returns
    -------
    ShackHartmann or TipTiltSensor

    Raises
    ------
    ValueError
        A pyramid (its signals are not slopes: no linear model here yet).
    """
    optics = getattr(sensor, "optics", None)
    if optics == "diffractive":
        from ..sensing.shack_hartmann import ShackHartmann

        return ShackHartmann(sensor.geometry, sensor.oversample, source=sensor.source, telescope=sensor.telescope)
    if optics != "geometric":
        raise ValueError(
            f"{name}: tomography models Shack-Hartmann (geometric or diffractive) and tip/tilt sensors, not a "
            f"{type(sensor).__name__} (a pyramid's signals are not slopes)"
        )
    return sensor


def mirror_matrix(mirror, source: Source, xs: np.ndarray, ys: np.ndarray) -> sp.csr_array:
    """A mirror's phase at pupil points (xs, ys) seen towards ``source``: (points, valid
    actuators), radians per unit command (module notes: separable influence, the actuators
    centred on the axis at the mirror's pitch, its plane at its altitude).

    Parameters
    ----------
    mirror : DeformableMirror
    source : Source
    xs, ys : numpy.ndarray
        Metres.

    Returns
    -------
    scipy.sparse.csr_array
    """
    g = mirror.geometry
    n, h = g.n, g.pitch
    u, v = footprint(source, mirror.altitude, np.ravel(xs), np.ravel(ys))
    cu, cv = u / h + (n - 1) / 2, v / h + (n - 1) / 2  # actuator coordinates
    reach = int(math.ceil(mirror.support))
    offsets = np.arange(-reach, reach + 1)
    cols = np.floor(cu).astype(np.int64)[:, None] + offsets[None, :]
    rows = np.floor(cv).astype(np.int64)[:, None] + offsets[None, :]
    fx = mirror.profile(cu[:, None] - cols)
    fy = mirror.profile(cv[:, None] - rows)
    inside_x = (cols >= 0) & (cols < n)
    inside_y = (rows >= 0) & (rows < n)
    fx = np.where(inside_x, fx, 0.0)
    fy = np.where(inside_y, fy, 0.0)
    k = offsets.size
    w = (fy[:, :, None] * fx[:, None, :]).reshape(u.size, k * k)
    act = (np.clip(rows, 0, n - 1)[:, :, None] * n + np.clip(cols, 0, n - 1)[:, None, :]).reshape(u.size, k * k)
    point = np.repeat(np.arange(u.size), k * k)
    full = sp.csr_array((w.ravel(), (point, act.ravel())), shape=(u.size, n * n))
    full.eliminate_zeros()
    return sp.csr_array(full[:, np.flatnonzero(g.mask.ravel())])


def mirrors_matrix(mirrors, source: Source, xs: np.ndarray, ys: np.ndarray) -> sp.csr_array:
    """Every mirror's phase at pupil points seen towards ``source``, side by side: (points, all valid
    actuators in the mirrors' order), what the stacked commands multiply.

    Parameters
    ----------
    mirrors : sequence of DeformableMirror
    source : Source
    xs, ys : numpy.ndarray
        Metres.

    Returns
    -------
    scipy.sparse.csr_array
    """
    return sp.csr_array(sp.hstack([mirror_matrix(m, source, xs, ys) for m in mirrors], format="csr"))


def _covers(mirror, sources, xs, ys) -> None:
    """Refuse a mirror whose actuators do not reach every fit footprint (half a pitch of slack)."""
    g = mirror.geometry
    half = (g.n - 1) / 2 * g.pitch + 0.5 * g.pitch
    for s in sources:
        u, v = footprint(s, mirror.altitude, xs, ys)
        if np.abs(u).max() > half or np.abs(v).max() > half:
            raise ValueError(
                f"mirrors: the mirror at {mirror.altitude:g} m spans +-{half:g} m but the direction {s.direction} "
                f"arcsec needs +-{max(np.abs(u).max(), np.abs(v).max()):.3g} m there: more actuators or a smaller "
                "field"
            )


class Tomography:
    """Layered minimum-variance tomography and the mirrors' fit over a field (module notes).

    Parameters
    ----------
    sensors : sequence of ShackHartmann or TipTiltSensor
        Shack-Hartmann sensors (geometric, or diffractive: modelled by their geometric twin), each
        with its source (``sensor.source``; laser stars' tip/tilt is removed), and natural stars'
        ``TipTiltSensor`` on the same lattice.
    mirrors : sequence of DeformableMirror, optional
        Mirrors at their altitudes (none: only the layers are estimated).
    r0 : float
        Fried parameter of the whole profile, metres at ``wavelength``.
    L0 : float
        Outer scale, metres (finite for ``method="dense"``).
    profile : sequence of (fraction, altitude) or Profile
        The reconstruction layers: Cn² shares (summing to 1) and altitudes (metres).
    fit : sequence of Source, optional
        The fit's directions (default: on axis).
    fit_weights : sequence of float, optional
        Their weights (default equal).
    noise : float or sequence of float, optional
        Slope noise per sensor, rad per metre (default each sensor's ``noise``; required with a
        diffractive sensor that has photons).
    spacing : float, optional
        The layers' node spacing, metres (default the sensors' smallest pitch / 2).
    fit_spacing : float, optional
        The fit's pupil sampling, metres (default the sensors' smallest pitch / ``FIT_SAMPLES``).
    telescope : Telescope, optional
        The aperture the fit is scored on (default the first sensor's).
    method : {"sparse", "cg", "dense"}
        The solver (module notes): the sparse factor; conjugate gradients with the Fourier-domain
        preconditioner (``fdpcg``), each estimate started from the previous one (``reset`` forgets
        it): no factor, for systems the factor does not fit; the dense covariance reference.
    iterations : int, optional
        ``method="cg"``: iterations per estimate after the first (default ``CG_WARM_ITERATIONS``;
        the first, from zero, takes at least ``CG_COLD_ITERATIONS``).
    laser_focus : bool
        Whether the laser stars' focus is used (default True). False removes it from their slopes
        as their tip/tilt is (the sodium layer's altitude drifts: what real laser systems and MAOS
        do), so a natural star must measure it: ``TipTiltSensor(..., focus=True)``.
    wavelength : float
        Where r0 is given and the layers are in radians, metres.

    Raises
    ------
    ValueError
        No sensor, a pyramid, a diffractive sensor without ``noise=``, a laser star below a layer,
        a mirror that does not cover the field, fractions that do not sum to 1, a dense system too
        large.
    TypeError
        Arguments of the wrong kind.
    """

    def __init__(self, sensors, mirrors=(), *, r0: float, L0: float = 25.0, profile, fit=None, fit_weights=None,
                 noise=None, spacing: float | None = None, fit_spacing: float | None = None, telescope=None,
                 method: str = "sparse", iterations: int | None = None, laser_focus: bool = True,
                 wavelength: float = DEFAULT_WAVELENGTH):  # fmt: skip
        t0 = time.perf_counter()
        self.sensors = tuple(sensors)
        if not self.sensors:
            raise ValueError("sensors: expected at least one sensor")
        for k, s in enumerate(self.sensors):
            if not isinstance(getattr(s, "source", None), Source) or not hasattr(s, "slope_matrix"):
                raise TypeError(f"sensors[{k}]: expected a wfrecon sensor with a source, got {type(s).__name__}")
            geometric_model(s, f"sensors[{k}]")  # refuses what it cannot model
            if noise is None and getattr(s, "optics", "geometric") == "diffractive" and s.photons is not None:
                raise ValueError(
                    f"noise: sensors[{k}] is a diffractive sensor with {s.photons:g} photons a lenslet, whose slope "
                    "noise the tomography cannot know from its attributes: give noise= (rad/m, per sensor)"
                )
        self.mirrors = tuple(mirrors)
        self.method = validation.choice(method, "method", METHODS)
        warm = CG_WARM_ITERATIONS if iterations is None else validation.integer(iterations, "iterations", minimum=1)
        #: (first frame, later frames) conjugate-gradient iterations of ``method="cg"``.
        self.iterations = (max(CG_COLD_ITERATIONS, warm), warm)
        self.wavelength = validation.positive(wavelength, "wavelength", "metres (where r0 is given)")
        self.r0 = validation.positive(r0, "r0", "a Fried parameter in metres")
        self.L0 = validation.positive(L0, "L0", "an outer scale in metres", allow_inf=True)
        if self.method == "dense" and math.isinf(self.L0):
            raise ValueError("L0: the dense reference needs a finite outer scale (its covariance is B(0) - D/2)")
        self.fractions, self.altitudes = _profile(profile)
        for k, s in enumerate(self.sensors):
            if s.source.laser and max(self.altitudes) >= s.source.altitude:
                raise ValueError(
                    f"sensors[{k}]: its laser star at {s.source.altitude:g} m is at or below the layer at "
                    f"{max(self.altitudes):g} m"
                )
        first = self.sensors[0]
        pitch = min(s.geometry.pitch for s in self.sensors)  # the high-order sensors' (a tip/tilt one's is D)
        self._pitch = pitch
        self.spacing = validation.positive(pitch / 2 if spacing is None else spacing, "spacing", "metres")
        fit_spacing = validation.positive(
            pitch / FIT_SAMPLES if fit_spacing is None else fit_spacing, "fit_spacing", "metres"
        )
        self.telescope = first.telescope if telescope is None else telescope
        if not isinstance(self.telescope, Telescope):
            raise TypeError(f"telescope: expected a wfrecon.Telescope, got {type(self.telescope).__name__}")
        self.fit = (Source(),) if fit is None else tuple(fit)
        for k, s in enumerate(self.fit):
            if not isinstance(s, Source):
                raise TypeError(f"fit[{k}]: expected a wfrecon.Source, got {type(s).__name__}")
        weights = np.ones(len(self.fit)) if fit_weights is None else validation.real_array(fit_weights, "fit_weights")
        if weights.shape != (len(self.fit),) or not np.all(np.isfinite(weights) & (weights >= 0)) or weights.sum() <= 0:
            raise ValueError(f"fit_weights: expected {len(self.fit)} finite weights >= 0, not all 0, got {weights}")
        self.fit_weights = weights / weights.sum()
        self.noise = _noise(noise, self.sensors)

        # The fit's pupil points: the telescope's lattice at (about) fit_spacing.
        step = max(1, int(round(fit_spacing / self.telescope.pixel_scale)))
        px, py = lattice_points(self.telescope)
        keep = np.zeros(self.telescope.pupil.shape, bool)
        keep[::step, ::step] = True
        keep &= self.telescope.pupil
        self._fit_points = (px[keep.ravel()], py[keep.ravel()])

        # The layers' grids: every sensor's lattice and every fit point, seen from its direction; a
        # layer's nodes closer by the laser stars' cone factor (module notes).
        sensor_points = [lattice_points(s.telescope) for s in self.sensors]
        lasers = [s.source.altitude for s in self.sensors if s.source.laser]
        self.cone_altitude = min(lasers) if lasers else math.inf
        self.grids = []
        for h in self.altitudes:
            xs, ys = [], []
            for s, (x, y) in zip(self.sensors, sensor_points, strict=True):
                u, v = footprint(s.source, h, x, y)
                xs.append(u)
                ys.append(v)
            for s in self.fit:
                u, v = footprint(s, h, *self._fit_points)
                xs.append(u)
                ys.append(v)
            scale = 1.0 - h / self.cone_altitude
            self.grids.append(Grid.covering(np.concatenate(xs), np.concatenate(ys), self.spacing * scale))
        self.n_nodes = sum(g.size for g in self.grids)
        self._offsets = np.cumsum([0] + [g.size for g in self.grids])

        # The measurement model M (stacked slopes x nodes) and the laser stars' unmeasured modes.
        self.laser_focus = validation.boolean(laser_focus, "laser_focus")
        blocks, self._slices, unmeasured = [], [], []
        row = 0
        for s, (x, y) in zip(self.sensors, sensor_points, strict=True):
            g_matrix = sp.csr_array(geometric_model(s).slope_matrix()) * (self.wavelength / s.source.wavelength)
            m = sp.csr_array(g_matrix @ self.ray_matrix(s.source, x, y))
            blocks.append(m)
            self._slices.append(slice(row, row + m.shape[0]))
            if s.source.laser:
                unmeasured.append((slice(row, row + m.shape[0]), self._laser_modes(s, g_matrix, x, y)))
            row += m.shape[0]
        self.model = sp.csr_array(sp.vstack(blocks, format="csr"))
        self.n_slopes = row
        sigma = np.concatenate(
            [np.full(b.shape[0], max(n, NOISE_FLOOR)) for b, n in zip(blocks, self.noise, strict=True)]
        )
        self._weights = 1.0 / sigma**2
        self._tilt = unmeasured  # per laser star: (its rows, orthonormal columns of the slopes it loses)
        self._previous: np.ndarray | None = None  # method="cg": the last estimate, the next one's start
        if self.method == "sparse":
            self._build_sparse()
        elif self.method == "cg":
            self._build_cg()
        else:
            self._build_dense()
        self.mirror_slices: list[slice] = []
        if self.mirrors:
            self._build_fit()
        self.build_seconds = time.perf_counter() - t0

    # -- the estimate -------------------------------------------------------------------------

    def _laser_modes(self, sensor, g_matrix, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Orthonormal columns of the slopes a laser star does not measure: its mean x and mean y
        slope (tip/tilt: the uplink moves the spot) and, with ``laser_focus=False``, the slopes of
        a focus on its lattice (the sodium layer's altitude drifts), orthogonal to those."""
        n = g_matrix.shape[0]
        n_x = int(sensor.geometry.slope_masks()[0].sum())
        columns = np.zeros((n, 2))
        columns[:n_x, 0] = 1.0
        columns[n_x:, 1] = 1.0
        if not self.laser_focus:
            columns = np.column_stack([columns, g_matrix @ (x**2 + y**2)])
        return np.linalg.qr(columns)[0]

    def _projector_columns(self) -> np.ndarray:
        """The columns T of every laser star's unmeasured slopes (``_laser_modes``), stacked as a
        dense (slopes, columns) array: P = I - T Tᵀ."""
        t = np.zeros((self.n_slopes, sum(q.shape[1] for _, q in self._tilt)))
        k = 0
        for rows, q in self._tilt:
            t[rows, k : k + q.shape[1]] = q
            k += q.shape[1]
        return t

    def _project(self, s: np.ndarray) -> np.ndarray:
        """P s: each laser star's unmeasured slopes removed (s: (slopes,) or (slopes, k))."""
        s = s.copy()
        for rows, q in self._tilt:
            s[rows] -= q @ (q.T @ s[rows])
        return s

    def _prior(self) -> sp.csr_array:
        """C⁻¹ ≈ blockdiag(q² LᵀL / V_l + eps_l I) (module notes)."""
        blocks = []
        self._prior_terms: list[tuple[float, float]] = []
        for grid, f in zip(self.grids, self.fractions, strict=True):
            r0_l = self.r0 * f ** (-3 / 5)
            lap = grid.laplacian()
            # The strength matched at the sensors' pitch, q² / Var(L x; pitch) for q nodes per pitch
            # (the lattice MAP's rule, derived there from the continuum limit).
            q = self._pitch / grid.spacing
            var_lap = laplacian_variance(self._pitch, r0_l, self.L0) / q**2
            extent = grid.spacing * max(grid.shape)
            var_phase = 0.5 * float(von_karman_structure_function(extent, r0_l, self.L0))
            eps = 1.0 / (grid.size * var_phase)  # module notes: pins the piston, leaves the tilt to the data
            blocks.append(sp.csr_array(lap.T @ lap) / var_lap + eps * sp.eye_array(grid.size))
            self._prior_terms.append((1.0 / var_lap, eps))
        return sp.csr_array(sp.block_diag(blocks, format="csr"))

    def _build_sparse(self) -> None:
        if self.n_nodes > SPARSE_MAX_NODES:
            raise ValueError(
                f"method: {self.n_nodes} layer nodes, more than the sparse factor's {SPARSE_MAX_NODES} (its fill grows "
                "as nodes^2.5: tens of GB beyond): method='cg' (conjugate gradients, no factor), fewer layers, a "
                "coarser spacing= or a smaller field"
            )
        m, w = self.model, self._weights
        s = m.T @ (m * w[:, None]) + self._prior()
        u = m.T @ (self._projector_columns() * np.sqrt(w)[:, None]) if self._tilt else None
        self._solver = LowRankSolve(s, u, "COLAMD")
        self.factor_nnz = self._solver.nnz

    def _build_cg(self) -> None:
        """The operator and the Fourier-domain preconditioner of ``method="cg"`` (``fdpcg``): no factor."""
        prior = self._prior()
        m, w = self.model, self._weights
        m_t = sp.csr_array(m.T)  # rows of Mᵀ: a gather per node, not a scatter per slope

        def apply(x: np.ndarray) -> np.ndarray:
            # Mᵀ P W P M x = Mᵀ W P M x (w uniform over each sensor's slopes): the laser stars' tip/tilt
            # removed from M x itself, not as the low-rank U Uᵀ the factor needs.
            return m_t @ (w * self._project(m @ x)) + prior @ x

        self._apply = apply
        weights = [1.0 / max(n, NOISE_FLOOR) ** 2 for n in self.noise]
        self._precondition = FourierPreconditioner(
            self.grids, self.altitudes, self.sensors, weights, self._prior_terms, self.spacing
        )
        self.factor_nnz = 0

    def reset(self) -> None:
        """Forget the previous frame's estimate: ``method="cg"`` starts the next one from zero, with
        ``iterations[0]`` iterations (the other methods keep no state)."""
        self._previous = None

    def _build_dense(self) -> None:
        if self.n_nodes > DENSE_MAX_NODES:
            raise ValueError(
                f"method: the dense reference holds a {self.n_nodes}² covariance (at most {DENSE_MAX_NODES} nodes); "
                "use method='sparse'"
            )
        blocks = []
        for grid, f in zip(self.grids, self.fractions, strict=True):
            x, y = grid.nodes()
            r0_l = self.r0 * f ** (-3 / 5)
            d = von_karman_structure_function(np.hypot(x[:, None] - x[None, :], y[:, None] - y[None, :]), r0_l, self.L0)
            b0 = 0.5 * float(von_karman_structure_function(1e3 * self.L0, r0_l, self.L0))
            blocks.append(b0 - 0.5 * d)
        c = scipy.linalg.block_diag(*blocks)
        pm = self._project(self.model.toarray())
        cm = c @ pm.T
        css = pm @ cm + np.diag(1.0 / self._weights)
        self._dense = scipy.linalg.solve(css, cm.T, assume_a="pos").T  # C Mᵀ P (P M C Mᵀ P + N)⁻¹
        self.factor_nnz = int(self._dense.size)

    def layers(self, slopes) -> list[np.ndarray]:
        """The estimated layers from every sensor's slopes (module notes).

        Parameters
        ----------
        slopes : sequence of array-like
            Per sensor, its stacked valid slopes (``Geometry.stack_slopes``), rad per metre;
            or the concatenation of them all.

        Returns
        -------
        list of numpy.ndarray
            Per layer, its grid's (rows, cols) phase, radians at ``wavelength``.
        """
        x = self.estimate(slopes)
        return [
            x[a:b].reshape(g.shape) for g, a, b in zip(self.grids, self._offsets[:-1], self._offsets[1:], strict=True)
        ]

    def estimate(self, slopes) -> np.ndarray:
        """The stacked layer nodes x̂ (``layers`` flattened and concatenated), radians.

        Parameters
        ----------
        slopes : sequence of array-like or array-like
            As ``layers``.

        Returns
        -------
        numpy.ndarray
            (n_nodes,).
        """
        s = self._stack(slopes)
        if self.method == "dense":
            return self._dense @ self._project(s)
        b = self.model.T @ (self._project(s) * self._weights)
        if self.method == "cg":
            cold = self._previous is None
            start = np.zeros(self.n_nodes) if self._previous is None else self._previous
            x = conjugate_gradients(self._apply, b, start, self._precondition, self.iterations[0 if cold else 1])
            self._previous = x
            return x.copy()
        return self._solver.solve(b)

    def _stack(self, slopes) -> np.ndarray:
        if isinstance(slopes, np.ndarray) and slopes.ndim == 1:
            s = np.asarray(slopes, dtype=float)
        else:
            parts = [np.asarray(v, dtype=float).ravel() for v in slopes]
            if len(parts) != len(self.sensors):
                raise ValueError(f"slopes: expected one vector per sensor ({len(self.sensors)}), got {len(parts)}")
            for k, (p, sl) in enumerate(zip(parts, self._slices, strict=True)):
                if p.size != sl.stop - sl.start:
                    raise ValueError(f"slopes[{k}]: expected {sl.stop - sl.start} stacked valid slopes, got {p.size}")
            s = np.concatenate(parts)
        if s.shape != (self.n_slopes,):
            raise ValueError(f"slopes: expected {self.n_slopes} stacked slopes, got {s.shape}")
        if not np.all(np.isfinite(s)):
            raise ValueError("slopes: expected finite values")
        return s

    # phase and correction document the same (source, telescope) in their own numpydoc blocks, validated
    # per method by the docs build: declared boilerplate.
    def phase(self, layers, source: Source, telescope: Telescope | None = None) -> np.ndarray:
        """What ``source`` sees of estimated layers on a telescope's lattice: sum_l x_l(c x + h theta).

        Parameters
        ----------
        layers : list of numpy.ndarray or numpy.ndarray
            ``layers()`` output or ``estimate()`` output.
        source : Source
        telescope : Telescope, optional
            Default the tomography's.

        Returns
        -------
        numpy.ndarray
            (S, S), radians at ``wavelength``.
        """
        tel = self.telescope if telescope is None else telescope
        x = np.concatenate([np.ravel(v) for v in layers]) if isinstance(layers, list) else np.asarray(layers)
        return (self.ray_matrix(source, *lattice_points(tel)) @ x).reshape(tel.lattice_size, tel.lattice_size)

    def ray_matrix(self, source: Source, xs: np.ndarray, ys: np.ndarray) -> sp.csr_array:
        """The layers seen towards ``source`` at pupil points: (points, n_nodes).

        Parameters
        ----------
        source : Source
        xs, ys : numpy.ndarray
            Metres.

        Returns
        -------
        scipy.sparse.csr_array
        """
        views = [
            grid.bilinear(*footprint(source, h, xs, ys)) for grid, h in zip(self.grids, self.altitudes, strict=True)
        ]
        return sp.csr_array(sp.hstack(views, format="csr"))

    # -- the fit ------------------------------------------------------------------------------

    def _build_fit(self) -> None:
        xs, ys = self._fit_points
        for m in self.mirrors:
            _covers(m, self.fit, xs, ys)
        sizes = [m.n_actuators for m in self.mirrors]
        edges = np.cumsum([0] + sizes)
        self.mirror_slices = [slice(a, b) for a, b in zip(edges[:-1], edges[1:], strict=True)]
        normal, rhs, piston = [], [], []
        n = xs.size
        for s, w in zip(self.fit, self.fit_weights, strict=True):
            if w == 0:
                continue
            f = mirrors_matrix(self.mirrors, s, xs, ys)
            h = self.ray_matrix(s, xs, ys)
            normal.append(w * (f.T @ f))
            rhs.append(w * (f.T @ h))
            scale = math.sqrt(w / n)
            piston.append((np.asarray(f.sum(axis=0)).ravel() * scale, np.asarray(h.sum(axis=0)).ravel() * scale))
        normal, rhs = sum(normal[1:], normal[0]), sum(rhs[1:], rhs[0])
        ridge = FIT_RIDGE * float(normal.diagonal().mean())
        self._fit_rhs = sp.csr_array(rhs)
        # The piston terms: normal - Uf Ufᵀ and rhs - Uf Uhᵀ (a rank-one update per direction).
        uf = np.column_stack([p[0] for p in piston])
        self._fit_piston = (uf, np.column_stack([p[1] for p in piston]))
        self._fit_normal = sp.csr_array(normal)
        self._fit_solver = LowRankSolve(normal + ridge * sp.eye_array(normal.shape[0]), uf, "MMD_AT_PLUS_A")

    def commands(self, estimate) -> list[np.ndarray]:
        """The mirrors' commands that best fit an estimate over the fit directions (module notes).

        Parameters
        ----------
        estimate : numpy.ndarray or list of numpy.ndarray
            ``estimate()`` or ``layers()`` output.

        Returns
        -------
        list of numpy.ndarray
            Per mirror, (N, N) commands in radians at ``wavelength``, NaN outside its mask.

        Raises
        ------
        ValueError
            A tomography made without mirrors.
        """
        if not self.mirrors:
            raise ValueError("commands: this Tomography was made without mirrors")
        x = np.concatenate([np.ravel(v) for v in estimate]) if isinstance(estimate, list) else np.asarray(estimate)
        uf, uh = self._fit_piston
        b = self._fit_rhs @ x - uf @ (uh.T @ x)
        c = self._fit_solver.solve(b)
        out = []
        for m, sl in zip(self.mirrors, self.mirror_slices, strict=True):
            a = np.full((m.geometry.n, m.geometry.n), np.nan)
            a[m.geometry.mask] = c[sl]
            out.append(a)
        return out

    @property
    def fit_points(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of the fit's pupil samples, metres from the axis (``fit_spacing`` apart)."""
        return self._fit_points

    def fit_metric(self, commands: np.ndarray) -> np.ndarray:
        """W c: the fit's quadratic form on stacked commands, sum_d w_d F_dᵀ Π F_d c (module notes):
        the residual it leaves over the fit directions is cᵀ W c. What split tomography removes its
        low-order modes in (``LowOrder``).

        Parameters
        ----------
        commands : numpy.ndarray
            (n_actuators,) or (n_actuators, k) stacked valid commands, radians.

        Returns
        -------
        numpy.ndarray
            The same shape, radians per radian of command.

        Raises
        ------
        ValueError
            A tomography made without mirrors.
        """
        if not self.mirrors:
            raise ValueError("fit_metric: this Tomography was made without mirrors")
        uf, _ = self._fit_piston
        return self._fit_normal @ commands - uf @ (uf.T @ commands)

    def reconstruct(self, slopes) -> list[np.ndarray]:
        """Slopes to the mirrors' commands: ``commands(estimate(slopes))``.

        Parameters
        ----------
        slopes : sequence of array-like or array-like
            As ``layers``.

        Returns
        -------
        list of numpy.ndarray
            As ``commands``.
        """
        return self.commands(self.estimate(slopes))

    def correction(self, commands, source: Source, telescope: Telescope | None = None) -> np.ndarray:
        """The mirrors' phase seen towards ``source`` on a telescope's lattice.

        Parameters
        ----------
        commands : list of numpy.ndarray
            ``commands()`` output.
        source : Source
        telescope : Telescope, optional
            Default the tomography's.

        Returns
        -------
        numpy.ndarray
            (S, S), radians at ``wavelength``.
        """
        tel = self.telescope if telescope is None else telescope
        stacked = np.concatenate([np.asarray(c)[m.geometry.mask] for m, c in zip(self.mirrors, commands, strict=True)])
        return (mirrors_matrix(self.mirrors, source, *lattice_points(tel)) @ stacked).reshape(
            tel.lattice_size, tel.lattice_size
        )

    def __repr__(self) -> str:
        lasers = sum(s.source.laser for s in self.sensors)
        return (
            f"Tomography({len(self.sensors)} sensors ({lasers} laser), {len(self.altitudes)} layers at "
            f"{[round(h) for h in self.altitudes]} m, {self.n_nodes} nodes, {len(self.mirrors)} mirrors, "
            f"{len(self.fit)} fit directions, method={self.method!r})"
        )


def _profile(profile) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(fractions, altitudes) of a Profile or of (fraction, altitude) pairs, checked."""
    if hasattr(profile, "fractions") and hasattr(profile, "altitudes"):
        return tuple(profile.fractions), tuple(profile.altitudes)
    try:
        rows = [tuple(float(v) for v in row) for row in profile]
    except (TypeError, ValueError):
        raise ValueError(f"profile: expected (fraction, altitude m) pairs or a Profile, got {profile!r}") from None
    if not rows or any(len(r) != 2 for r in rows):
        raise ValueError(f"profile: expected (fraction, altitude m) pairs, got {profile!r}")
    f = tuple(r[0] for r in rows)
    h = tuple(r[1] for r in rows)
    if any(not (math.isfinite(v) and v > 0) for v in f) or abs(sum(f) - 1) > 1e-6:
        raise ValueError(f"profile: the fractions must be > 0 and sum to 1, got {f} (sum {sum(f):g})")
    if any(not (math.isfinite(v) and v >= 0) for v in h):
        raise ValueError(f"profile: expected altitudes >= 0 m, got {h}")
    return f, h


def _noise(noise, sensors) -> tuple[float, ...]:
    if noise is None:
        return tuple(float(getattr(s, "noise", 0.0)) for s in sensors)
    values = np.broadcast_to(np.asarray(noise, dtype=float), (len(sensors),)) if np.ndim(noise) == 0 else np.asarray(
        noise, dtype=float
    )  # fmt: skip
    if values.shape != (len(sensors),) or not np.all(np.isfinite(values) & (values >= 0)):
        raise ValueError(
            f"noise: expected a slope noise >= 0 (rad/m) or one per sensor ({len(sensors)}), got {noise!r}"
        )
    return tuple(float(v) for v in values)


__all__ = [
    "FIT_SAMPLES",
    "METHODS",
    "SPARSE_MAX_NODES",
    "Grid",
    "LowRankSolve",
    "Tomography",
    "footprint",
    "geometric_model",
    "lattice_points",
    "mirror_matrix",
    "mirrors_matrix",
]
