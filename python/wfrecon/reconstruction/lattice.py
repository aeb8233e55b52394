"""The sparse lenslet-aware (aliasing-aware) MAP: lenslet-mean slopes made exact on a finer
phase lattice, a sparse turbulence prior on that lattice, and the normal equations that stay
sparse (``MAP(g, ..., aliasing=True, method="sparse")``; the engine is ``_core.LatticeMap``).

Derivation (lengths in pitches h, slopes times h, so that every operator is dimensionless).

* **The lattice.** q samples per pitch: fine points at (x0 + a/q, y0 + b/q), with x0 = y0 = 0
  for Fried (the phase points are the lenslets' corners, fine point (q r, q c)) and -1/2 for
  Southwell (the phase points are the lenslets' centres, fine point (q r + q/2, q c + q/2):
  q even). Between the fine points the phase is taken bilinear in each fine cell.
* **The measurement is exact for that phase.** A lenslet with lower-left corner (x0, y0)
  measures sx = ∫₀¹ [φ(x0 + 1, y0 + t) - φ(x0, y0 + t)] dt (the mean x-gradient over the
  square, ``turbulence``'s model). With φ bilinear in each fine cell, φ(x0 + 1, ·) and
  φ(x0, ·) are piecewise linear along the lenslet's right and left edges, and the integral
  is the trapezoid rule over the q + 1 fine points of each edge:

      sx = (1/2q) Σ_{j=0..q} t_j [φ(a0 + q, b0 + j) - φ(a0, b0 + j)],  t = (1, 2, ..., 2, 1),

  (a0, b0) = q (x0, y0) fine indices; sy likewise with x and y exchanged. (It is also the
  mean of the q² fine cells' Fried slopes: the sum over cells telescopes.) So s = B φ_f + n
  holds with no approximation but the bilinear one, B of 2 (q + 1) entries per slope; at
  q = 1 on Fried, B is Fried's own slope operator.
* **The prior.** The biharmonic approximation of the von Kármán prior on the fine lattice,
  C_f⁻¹ ≈ LᵀL q² / V(h): L the 5-point Laplacian on the fine lattice's points (zero flux at
  its edge, as ``LeastSquares(biharmonic=)``), V(h) = Var(Lφ) = 16 D(h) - 4 D(√2 h) - 2 D(2h)
  at the pitch (``statistics.laplacian_variance``). Why q² / V(h) and not 1 / V(h/q): with
  L φ ≈ δ² ∇²φ at spacing δ, φᵀLᵀLφ / V(δ) → (δ² / V(δ)) ∫ (∇²φ)² dA, a strength that falls
  as δ^(1/3) (V ∝ δ^(5/3)) as the lattice is refined, whereas the slopes resolve scales of a
  pitch: the strength is matched there, δ² / V → h² / V(h), which is q² / V(h) on L. At
  q = 1 this is the point-model sparse MAP's prior. (Measured against 1 / V(h/q): 0-1.7 %
  closer to the dense lenslet MAP on every case of the tests, e.g. Southwell N = 20 at 8 rad
  per pitch 1.075 -> 1.058 x the dense residual.)
* **The estimate.** With white noise Cn = diag(σ²), the MAP of φ_f minimises
  (Bφ - hs)ᵀ (h² Cn)⁻¹ (Bφ - hs) + q² φᵀ LᵀL φ / V(h):

      (Bᵀ Λ⁻¹ B + q² LᵀL / V₁) ψ = Bᵀ Λ⁻¹ s,   φ = h ψ,

  scale-free as the dense MAP: dividing the phase by the turbulence's scale
  s₀^(1/2) = (h/r0)^(5/6) leaves λ = σ² h² (r0/h)^(5/3) (``noise_ratio``) and V₁ = V(h) at
  r0 = 1 pitch (L0 in pitches), and the scale comes back in h ψ. The phase is read at the fine
  points under the phase points; the piston of each connected piece of the lattice (LᵀL
  and B both miss it) is removed, as the sparse point-model MAP does.
* **Exact slopes.** λ = 0 (no noise) would make the data term infinite; an exact slope is
  weighted as one whose noise variance is ``EXACT_NOISE_RATIO`` of the turbulence's slope
  scale (the estimate then fits it to that fraction; the bilinear model's own error is far
  larger). An infinitely noisy slope (λ = inf) gets weight 0.
* **Sparsity.** Bᵀ Λ⁻¹ B couples fine points within one lenslet (a (2q + 1)² stencil), LᵀL
  within two fine spacings (13 points): the normal matrix stays sparse with q² times the
  unknowns of least squares, and is factorized once by the grounded sparse Cholesky (one
  fine point per piece grounded, chosen under a phase point, so the means are taken over
  the phase points as the least-squares solve takes them).
"""

from __future__ import annotations

import numpy as np
import scipy.ndimage
import scipy.sparse

from .._core import Geometry
from ..atmosphere import statistics

#: Fine samples per pitch the sparse lenslet-aware MAP uses unless told (q = 2: the smallest
#: lattice on which Southwell's phase points, the lenslet centres, are samples).
DEFAULT_LATTICE = 2
#: The build's memory, checked before assembling (``build_bytes_lower_bound``): factor entries
#: per unknown measured (Fried, circular pupil, obstruction 0.14, q = 2) 94, 132, 171, 219 at
#: N = 64, 128, 256, 512 (log2 n = 13.6 to 19.6), above 12 log2 n - 75 at every one; the
#: assembly's peak besides the factor 2.4 kB per unknown at N = 512 (3.38 GB peak RSS less the
#: 1.41 GB factor over 0.81 M unknowns).
LATTICE_FILL_SLOPE, LATTICE_FILL_OFFSET = 12, 75
LATTICE_BUILD_BYTES_PER_UNKNOWN = 2500
#: The noise-to-turbulence ratio λ an exact (noise-free) slope is weighted with. Measured on
#: the N = 33 pupils (30 screens, no noise, the prior then taken at the fine spacing): the
#: residual is the same within 0.2 % from 1e-8 to 1e-3 (0.2-0.6 % worse at 1e-2); below 1e-6
#: the float32 factor loses it (2.2 rad instead of 0.39 at 1e-8, +0.3 % at 1e-6, equal at
#: 1e-4): 1e-4 keeps the system well conditioned.
EXACT_NOISE_RATIO = 1e-4


def check_lattice(lattice, geometry: Geometry) -> int:
    """q, checked: an integer >= 1, even for Southwell."""
    if isinstance(lattice, (bool, np.bool_)) or not isinstance(lattice, (int, np.integer)):
        raise TypeError(f"lattice: expected an integer >= 1 (fine samples per pitch), got {type(lattice).__name__}")
    q = int(lattice)
    if q < 1:
        raise ValueError(f"lattice: expected an integer >= 1 (fine samples per pitch), got {q}")
    if geometry.kind == "southwell" and q % 2:
        raise ValueError(
            f"lattice: expected an even number for Southwell (its phase points, the lenslet centres, "
            f"are fine samples only then), got {q}"
        )
    return q


class FineLattice:
    """The fine lattice of a Fried or Southwell geometry: its points, the lenslet-mean slope
    operator B on them, the Laplacian and the fine points under the phase points.

    Attributes: ``shape`` (rows, cols) of the full lattice; ``points`` flat indices of the
    lattice points inside some valid lenslet (the unknowns, in this order); ``b`` (n_slopes,
    n_points) CSR, slopes times h (rad) per fine phase (rad); ``read`` (n_phase,) the unknown
    under each valid phase point; ``pieces`` (n_points,) the connected piece of each unknown.

    Parameters
    ----------
    geometry : Geometry
        Fried or Southwell.
    q : int
        Fine samples per pitch (checked by ``check_lattice``).
    """

    def __init__(self, geometry: Geometry, q: int):
        if geometry.kind == "hudgin":
            raise ValueError("geometry: expected Fried or Southwell (Shack-Hartmann lenslets), got Hudgin")
        self.q = q
        origin = 0.0 if geometry.kind == "fried" else -0.5
        corners = np.concatenate(statistics.lenslet_corners(geometry))
        side = q * geometry.n + 1  # covers either geometry's lenslets
        self.shape = (side, side)
        a0 = np.rint(q * (corners[:, 0] - origin)).astype(np.int64)
        b0 = np.rint(q * (corners[:, 1] - origin)).astype(np.int64)
        n_sx = int(geometry.slope_masks()[0].sum())
        m = len(a0)
        # The valid lenslets' closed squares: the unknowns.
        used = np.zeros(self.shape, bool)
        for j in range(q + 1):
            for i in range(q + 1):
                used[b0 + j, a0 + i] = True
        self.points = np.flatnonzero(used)
        index = np.full(side * side, -1, np.int64)
        index[self.points] = np.arange(len(self.points))
        # B: the trapezoid rule along the two edges a slope differences.
        t = np.full(q + 1, 2.0)
        t[[0, -1]] = 1.0
        t /= 2 * q
        rows, cols, vals = [], [], []
        is_x = np.arange(m) < n_sx
        for j in range(q + 1):
            # x-slopes: right edge (a0 + q, b0 + j) minus left edge (a0, b0 + j);
            # y-slopes: top edge (a0 + j, b0 + q) minus bottom edge (a0 + j, b0).
            far_r = np.where(is_x, b0 + j, b0 + q)
            far_c = np.where(is_x, a0 + q, a0 + j)
            near_r = np.where(is_x, b0 + j, b0)
            near_c = np.where(is_x, a0, a0 + j)
            for r, c, sign in [(far_r, far_c, 1.0), (near_r, near_c, -1.0)]:
                rows.append(np.arange(m))
                cols.append(index[r * side + c])
                vals.append(np.full(m, sign * t[j]))
        self.b = scipy.sparse.csr_array(
            (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(m, len(self.points))
        )
        # The phase points' fine samples.
        pr, pc = np.nonzero(geometry.mask)
        shift = 0 if geometry.kind == "fried" else q // 2
        self.read = index[(q * pr + shift) * side + q * pc + shift]
        labels, _ = scipy.ndimage.label(used)  # 4-connected, as the Laplacian couples
        self.pieces = labels.ravel()[self.points] - 1
        self._index = index

    def laplacian(self) -> scipy.sparse.csr_array:
        """The 5-point Laplacian on the unknowns, zero flux at the lattice's edge
        (Σ neighbours - their count times the centre), dimensionless.

        Returns
        -------
        scipy.sparse.csr_array
            (n_points, n_points).
        """
        side = self.shape[1]
        r, c = np.divmod(self.points, side)
        row_parts, col_parts = [], []
        for dr, dc in [(-1, 0), (1, 0), (0, -1), (0, 1)]:
            rr, cc = r + dr, c + dc
            inside = (rr >= 0) & (rr < self.shape[0]) & (cc >= 0) & (cc < side)
            nb = np.full(len(r), -1, np.int64)
            nb[inside] = self._index[rr[inside] * side + cc[inside]]
            ok = nb >= 0
            row_parts.append(np.flatnonzero(ok))
            col_parts.append(nb[ok])
        rows, cols = np.concatenate(row_parts), np.concatenate(col_parts)
        n = len(self.points)
        off = scipy.sparse.csr_array((np.ones(len(rows)), (rows, cols)), shape=(n, n))
        degree = np.asarray(off.sum(axis=1)).ravel()
        return (off - scipy.sparse.diags_array(degree)).tocsr()


def normal_equations(geometry: Geometry, r0: float, L0: float, lam: np.ndarray, q: int):
    """The scale-free normal equations of the lattice MAP (see the module notes).

    Parameters
    ----------
    geometry : Geometry
        Fried or Southwell, pitch in metres.
    r0 : float
        Fried parameter, metres (it enters through ``lam``).
    L0 : float
        Outer scale, metres.
    lam : numpy.ndarray
        λ per valid slope: the noise variance over the turbulence's slope scale
        (``reconstructors.noise_ratio``); inf for a slope to leave out.
    q : int
        Fine samples per pitch.

    Returns
    -------
    lattice : FineLattice
        The lattice.
    m : scipy.sparse.csc_array
        M = Bᵀ Λ⁻¹ B + q² LᵀL / V₁ (n_points, n_points).
    btw : scipy.sparse.csr_array
        Bᵀ Λ⁻¹ (n_points, n_slopes).
    """
    lattice = FineLattice(geometry, q)
    weights = np.where(np.isfinite(lam), 1.0 / np.maximum(lam, EXACT_NOISE_RATIO), 0.0)
    btw = (lattice.b.T @ scipy.sparse.diags_array(weights)).tocsr()
    laplacian = lattice.laplacian()
    v1 = statistics.laplacian_variance(1.0, 1.0, L0 / geometry.pitch) / q**2
    m = (btw @ lattice.b + (laplacian.T @ laplacian) / v1).tocsc()
    return lattice, m, btw


def build_bytes_lower_bound(n_unknowns: int) -> int:
    """Bytes a lattice MAP's build takes at least: its factor at LATTICE_FILL_SLOPE log2 n -
    LATTICE_FILL_OFFSET entries per unknown (below every fill measured) and the assembly's
    LATTICE_BUILD_BYTES_PER_UNKNOWN."""
    log2 = max(int(n_unknowns).bit_length() - 1, 1)
    per_unknown = max(LATTICE_FILL_SLOPE * log2 - LATTICE_FILL_OFFSET, 8)
    return n_unknowns * (8 * per_unknown + LATTICE_BUILD_BYTES_PER_UNKNOWN)


def engine(geometry: Geometry, r0: float, L0: float, lam: np.ndarray, q: int, memory_limit: int, dtype="float64"):
    """The ``_core.LatticeMap`` of the lattice MAP: assembled here, factorized in Rust.
    The factor's size is checked against ``memory_limit`` before anything is assembled (a
    lower bound) and again, exactly, before the factorization."""
    from .._core import LatticeMap, MemoryLimitError

    unknowns = q * q * int(geometry.slope_masks()[0].sum())  # about one q x q block per lenslet
    estimate = build_bytes_lower_bound(unknowns)
    if estimate > memory_limit:
        raise MemoryLimitError(
            f"the lattice MAP's sparse factor and its assembly (q = {q}, about {unknowns} unknowns) would need at "
            f"least {estimate} bytes, above the memory limit of {memory_limit} bytes; raise memory_limit=, "
            "or use aliasing=False (the point model) or wfrecon.Fourier"
        )
    lat, m, btw = normal_equations(geometry, r0, L0, lam, q)
    n = m.shape[0]
    # One unknown grounded per connected piece, under a phase point where the piece has one.
    grounded = np.zeros(n, bool)
    for piece in np.unique(lat.pieces):
        under = lat.read[lat.pieces[lat.read] == piece]
        grounded[under[0] if len(under) else np.flatnonzero(lat.pieces == piece)[0]] = True
    free = np.flatnonzero(~grounded)
    new = np.full(n, -1, np.int64)
    new[free] = np.arange(len(free))
    lower = scipy.sparse.tril(m[free][:, free]).tocoo()
    rhs = btw[free].tocoo()
    pieces = lat.pieces[lat.read]
    _, pieces = np.unique(pieces, return_inverse=True)
    return LatticeMap(
        geometry,
        (_int64(lower.row), _int64(lower.col), np.ascontiguousarray(lower.data, dtype=np.float64)),
        (_int64(rhs.row), _int64(rhs.col), np.ascontiguousarray(rhs.data, dtype=np.float64)),
        _int64(new[lat.read]),
        _int64(pieces),
        int(memory_limit),
        dtype,
    )


def _int64(a) -> np.ndarray:
    return np.ascontiguousarray(a, dtype=np.int64)
