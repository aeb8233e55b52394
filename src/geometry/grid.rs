//! Sampling geometries of the paper (Roopashree, Vyas & Prasad, eqs. 1-3) on an N x N phase
//! grid, and the sparse operators A and D of its eq. 4 (A phase = D slopes).
//!
//! Arrays are indexed `[row, col] = [y, x]` in C order. The paper's index i runs along x
//! (our column), j along y (our row). With pitch h:
//!
//! * Fried, sx and sy of shape (N-1, N-1), one per cell with corners (r, c)..(r+1, c+1):
//!   `sx[r,c] = ((p[r,c+1] + p[r+1,c+1]) - (p[r,c] + p[r+1,c])) / 2h`,
//!   `sy[r,c] = ((p[r+1,c] + p[r+1,c+1]) - (p[r,c] + p[r,c+1])) / 2h`.
//! * Hudgin, sx (N, N-1) on horizontal edges, sy (N-1, N) on vertical edges:
//!   `sx[r,c] = (p[r,c+1] - p[r,c]) / h`, `sy[r,c] = (p[r+1,c] - p[r,c]) / h`.
//! * Southwell, sx and sy (N, N) at the phase points, related to the phase by the averaged
//!   equations `(sx[r,c] + sx[r,c+1]) / 2 = (p[r,c+1] - p[r,c]) / h` and
//!   `(sy[r,c] + sy[r+1,c]) / 2 = (p[r+1,c] - p[r,c]) / h`.
//!
//! Rows of A and D: Fried and Hudgin have one row per valid slope (valid sx then valid sy,
//! each in C order) and D is the identity. Southwell has one row per valid equation: the
//! x-equations on the (N, N-1) grid of horizontal edges, then the y-equations on the
//! (N-1, N) grid of vertical edges, each in C order; D averages the two slopes of an edge.
//! Columns of A are the valid phase points in C order; columns of D the valid slopes
//! (valid sx then valid sy).
//!
//! The geometry keeps only the mask and the flat indices of what is valid (32-bit: N² <
//! 2³²), allocated fallibly: at N = 16384 it holds 3.25 GiB (Hudgin; Southwell 5.25 GiB,
//! before 14 GiB and more) and a refused allocation is an error, not an abort.

use crate::core::error::{Result, WfError, try_collect, try_filled, try_reserve};
pub use crate::core::names::Kind;
use crate::core::reconstructor::Value;
use crate::geometry::null_space::{NullSpace, UnionFind};
use ndarray::{ArrayView2, ArrayView3, ArrayViewMut2, ArrayViewMut3, Axis};

/// Largest N accepted (phase points per side): 16384² points already take gigabytes in
/// the geometry alone, and every reconstructor checks its own memory before allocating.
pub const MAX_N: usize = 16384;

/// A sparse matrix in compressed sparse row form (the layout of scipy's csr_array).
#[derive(Clone, Debug, Default)]
pub struct Csr {
    pub nrows: usize,
    pub ncols: usize,
    pub indptr: Vec<usize>,
    pub indices: Vec<usize>,
    pub data: Vec<f64>,
}

impl Csr {
    /// An empty matrix with room for `rows` rows of `per_row` entries, reserved fallibly.
    fn with_capacity(ncols: usize, rows: usize, per_row: usize, what: &str) -> Result<Self> {
        let mut m = Csr { nrows: 0, ncols, indptr: Vec::new(), indices: Vec::new(), data: Vec::new() };
        try_reserve(&mut m.indptr, rows + 1, what)?;
        try_reserve(&mut m.indices, rows * per_row, what)?;
        try_reserve(&mut m.data, rows * per_row, what)?;
        m.indptr.push(0);
        Ok(m)
    }

    fn push_row(&mut self, entries: &[(usize, f64)]) {
        for &(j, v) in entries {
            self.indices.push(j);
            self.data.push(v);
        }
        self.indptr.push(self.indices.len());
        self.nrows += 1;
    }

    /// Each row times its weight.
    pub fn scale_rows(&mut self, weights: &[f64]) {
        for (i, &w) in weights.iter().enumerate().take(self.nrows) {
            self.data[self.indptr[i]..self.indptr[i + 1]].iter_mut().for_each(|v| *v *= w);
        }
    }

    /// `value` times the n x n identity.
    pub fn identity_scaled(n: usize, value: f64, what: &str) -> Result<Self> {
        let mut m = Csr::with_capacity(n, n, 1, what)?;
        for i in 0..n {
            m.push_row(&[(i, value)]);
        }
        Ok(m)
    }

    /// `scale` selfᵀ self, by rows (for a square self with a few entries per row), with
    /// duplicates summed.
    pub fn gram(&self, scale: f64) -> Csr {
        let mut rows: Vec<Vec<(usize, f64)>> = vec![Vec::new(); self.ncols];
        for k in 0..self.nrows {
            for (i, a) in self.row(k) {
                for (j, b) in self.row(k) {
                    rows[i].push((j, scale * a * b));
                }
            }
        }
        let mut out = Csr { nrows: 0, ncols: self.ncols, indptr: vec![0], indices: Vec::new(), data: Vec::new() };
        for mut row in rows {
            row.sort_by_key(|e| e.0);
            row.dedup_by(|b, a| {
                if a.0 == b.0 {
                    a.1 += b.1;
                    true
                } else {
                    false
                }
            });
            out.push_row(&row);
        }
        out
    }

    /// Entries of row `i` as (column, value) pairs.
    pub fn row(&self, i: usize) -> impl Iterator<Item = (usize, f64)> + '_ {
        let (a, b) = (self.indptr[i], self.indptr[i + 1]);
        self.indices[a..b].iter().copied().zip(self.data[a..b].iter().copied())
    }

    /// y = self @ x
    pub fn matvec(&self, x: &[f64], y: &mut [f64]) {
        for (i, yi) in y.iter_mut().enumerate().take(self.nrows) {
            *yi = self.row(i).map(|(j, v)| v * x[j]).sum();
        }
    }

    /// y = self.T @ x
    pub fn rmatvec(&self, x: &[f64], y: &mut [f64]) {
        y.iter_mut().for_each(|v| *v = 0.0);
        for (i, &xi) in x.iter().enumerate().take(self.nrows) {
            for (j, v) in self.row(i) {
                y[j] += v * xi;
            }
        }
    }

    /// self.T @ other as a list of sparse columns: column j of the product lists the
    /// (row, value) pairs of `self.T @ other[:, j]` (duplicates summed).
    pub fn transpose_times(&self, other: &Csr) -> Vec<Vec<(usize, f64)>> {
        assert_eq!(self.nrows, other.nrows);
        let mut cols: Vec<Vec<(usize, f64)>> = vec![Vec::new(); other.ncols];
        for k in 0..self.nrows {
            for (j, d) in other.row(k) {
                for (i, a) in self.row(k) {
                    cols[j].push((i, a * d));
                }
            }
        }
        for col in cols.iter_mut() {
            col.sort_by_key(|e| e.0);
            col.dedup_by(|b, a| {
                if a.0 == b.0 {
                    a.1 += b.1;
                    true
                } else {
                    false
                }
            });
        }
        cols
    }
}

/// One of the three geometries on an N x N phase grid with an optional mask. Immutable:
/// everything derived from the kind, N, the mask and the pitch is made in `new`.
#[derive(Clone, Debug)]
pub struct Geometry {
    kind: Kind,
    n: usize,
    pitch: f64,
    /// Valid phase points, N*N in C order.
    mask: Vec<bool>,
    /// True when the mask excludes at least one phase point.
    masked: bool,
    /// Flat indices of the valid phase points (C order): column k of A is phase_points[k].
    phase_points: Vec<u32>,
    /// Flat indices (into sx, sy of shapes `slope_shapes()`) of the valid slopes.
    sx_points: Vec<u32>,
    sy_points: Vec<u32>,
    /// Southwell only: valid x-equations (flat into (N, N-1)) and y-equations (into (N-1, N)).
    ex_points: Vec<u32>,
    ey_points: Vec<u32>,
}

/// Flat indices k < `len` with `keep(k)`, counted first so that the vector is allocated
/// once, exactly and fallibly.
fn indices_where(len: usize, keep: impl Fn(usize) -> bool, what: &str) -> Result<Vec<u32>> {
    let count = (0..len).filter(|&k| keep(k)).count();
    let mut v = Vec::new();
    try_reserve(&mut v, count, what)?;
    v.extend((0..len).filter(|&k| keep(k)).map(|k| k as u32));
    Ok(v)
}

impl Geometry {
    /// `mask`: N*N booleans in C order (valid phase points), or None for the full square.
    pub fn new(kind: Kind, n: usize, mask: Option<&[bool]>, pitch: f64) -> Result<Self> {
        if !(2..=MAX_N).contains(&n) {
            return Err(WfError::invalid(
                "n",
                format!("an integer from 2 to {MAX_N} (phase points per side)"),
                n.to_string(),
            ));
        }
        if !(pitch.is_finite() && pitch > 0.0) {
            return Err(WfError::invalid("pitch", "a finite number > 0", pitch.to_string()));
        }
        let mask: Vec<bool> = match mask {
            Some(m) if m.len() != n * n => {
                return Err(WfError::shape("mask", format!("({n}, {n})"), format!("{} elements", m.len())));
            }
            Some(m) => try_collect(m.iter().copied(), "the geometry's mask")?,
            None => try_filled(n * n, true, "the geometry's mask")?,
        };
        let ok = |r: usize, c: usize| mask[r * n + c];
        let what = "the geometry's valid points";
        // Edges between horizontal neighbours (flat into (N, N-1)) and vertical ones (into
        // (N-1, N)) whose two ends are valid: Hudgin's slopes, Southwell's equations.
        let horizontal =
            || indices_where(n * (n - 1), |k| ok(k / (n - 1), k % (n - 1)) && ok(k / (n - 1), k % (n - 1) + 1), what);
        let vertical = || indices_where((n - 1) * n, |k| ok(k / n, k % n) && ok(k / n + 1, k % n), what);
        let phase_points = indices_where(n * n, |k| mask[k], what)?;
        let (sx_points, sy_points, ex_points, ey_points) = match kind {
            Kind::Fried => {
                let m = n - 1;
                let cells = indices_where(
                    m * m,
                    |k| {
                        let (r, c) = (k / m, k % m);
                        ok(r, c) && ok(r, c + 1) && ok(r + 1, c) && ok(r + 1, c + 1)
                    },
                    what,
                )?;
                let copy = try_collect(cells.iter().copied(), what)?;
                (cells, copy, Vec::new(), Vec::new())
            }
            Kind::Hudgin => (horizontal()?, vertical()?, Vec::new(), Vec::new()),
            Kind::Southwell => {
                let (sx, sy) = (
                    try_collect(phase_points.iter().copied(), what)?,
                    try_collect(phase_points.iter().copied(), what)?,
                );
                (sx, sy, horizontal()?, vertical()?)
            }
        };
        let masked = phase_points.len() < n * n;
        let g = Geometry { kind, n, pitch, mask, masked, phase_points, sx_points, sy_points, ex_points, ey_points };
        if g.n_equations() == 0 {
            return Err(WfError::invalid(
                "mask",
                format!("a mask leaving at least one valid {} slope", kind.name()),
                format!("a mask with {} valid phase point(s) and no valid slope", g.phase_points.len()),
            ));
        }
        Ok(g)
    }

    pub fn kind(&self) -> Kind {
        self.kind
    }
    /// Phase points per side.
    pub fn n(&self) -> usize {
        self.n
    }
    /// The pitch h: slopes are phase per unit length, h times a slope a phase difference.
    pub fn pitch(&self) -> f64 {
        self.pitch
    }
    pub fn phase_shape(&self) -> (usize, usize) {
        (self.n, self.n)
    }

    /// Shapes of sx and sy.
    pub fn slope_shapes(&self) -> ((usize, usize), (usize, usize)) {
        let n = self.n;
        match self.kind {
            Kind::Fried => ((n - 1, n - 1), (n - 1, n - 1)),
            Kind::Hudgin => ((n, n - 1), (n - 1, n)),
            Kind::Southwell => ((n, n), (n, n)),
        }
    }

    pub fn mask(&self) -> &[bool] {
        &self.mask
    }
    pub fn is_masked(&self) -> bool {
        self.masked
    }
    /// Flat indices of the valid phase points, C order.
    pub fn phase_points(&self) -> &[u32] {
        &self.phase_points
    }
    /// Flat indices of the valid sx (into `slope_shapes().0`).
    pub fn sx_points(&self) -> &[u32] {
        &self.sx_points
    }
    /// Flat indices of the valid sy (into `slope_shapes().1`).
    pub fn sy_points(&self) -> &[u32] {
        &self.sy_points
    }
    /// Southwell: valid x-edges (flat into (N, N-1)) and y-edges (into (N-1, N)).
    pub fn edge_points(&self) -> (&[u32], &[u32]) {
        (&self.ex_points, &self.ey_points)
    }
    pub fn n_phase(&self) -> usize {
        self.phase_points.len()
    }
    pub fn n_slopes(&self) -> usize {
        self.sx_points.len() + self.sy_points.len()
    }
    /// Number of rows of A and D.
    pub fn n_equations(&self) -> usize {
        match self.kind {
            Kind::Southwell => self.ex_points.len() + self.ey_points.len(),
            _ => self.n_slopes(),
        }
    }

    /// For each of the N*N phase points its column in A, or u32::MAX if not valid.
    fn phase_columns(&self) -> Result<Vec<u32>> {
        let mut column = try_filled(self.n * self.n, u32::MAX, "the geometry's phase columns")?;
        for (col, &p) in self.phase_points.iter().enumerate() {
            column[p as usize] = col as u32;
        }
        Ok(column)
    }

    /// The sparse operators (A, D) of eq. 4 at the geometry's pitch: A phase = D slopes.
    pub fn operators(&self) -> Result<(Csr, Csr)> {
        self.operators_at(self.pitch)
    }

    /// A and D as if the pitch were `h` (least squares builds at h = 1 and scales the
    /// result, so that extreme pitches do not reach the factorization).
    pub fn operators_at(&self, h: f64) -> Result<(Csr, Csr)> {
        let n = self.n;
        let column = self.phase_columns()?;
        let col = |r: usize, c: usize| column[r * n + c] as usize;
        let rows = self.n_equations();
        let what = "the operators A and D";
        let per_row = if self.kind == Kind::Fried { 4 } else { 2 };
        let mut a = Csr::with_capacity(self.n_phase(), rows, per_row, what)?;
        let d_per_row = if self.kind == Kind::Southwell { 2 } else { 1 };
        let mut d = Csr::with_capacity(self.n_slopes(), rows, d_per_row, what)?;
        let (w, m) = (1.0 / h, n - 1);
        match self.kind {
            Kind::Fried => {
                let w = 0.5 * w;
                for &k in &self.sx_points {
                    let (r, c) = (k as usize / m, k as usize % m);
                    a.push_row(&[(col(r, c), -w), (col(r, c + 1), w), (col(r + 1, c), -w), (col(r + 1, c + 1), w)]);
                }
                for &k in &self.sy_points {
                    let (r, c) = (k as usize / m, k as usize % m);
                    a.push_row(&[(col(r, c), -w), (col(r, c + 1), -w), (col(r + 1, c), w), (col(r + 1, c + 1), w)]);
                }
            }
            Kind::Hudgin | Kind::Southwell => {
                let (xs, ys) = if self.kind == Kind::Hudgin {
                    (&self.sx_points, &self.sy_points)
                } else {
                    (&self.ex_points, &self.ey_points)
                };
                // Southwell: sx at valid point p is column col(p) of D; sy is offset by the
                // number of valid sx.
                let off = self.sx_points.len();
                for &k in xs {
                    let (r, c) = (k as usize / m, k as usize % m);
                    a.push_row(&[(col(r, c), -w), (col(r, c + 1), w)]);
                    if self.kind == Kind::Southwell {
                        d.push_row(&[(col(r, c), 0.5), (col(r, c + 1), 0.5)]);
                    }
                }
                for &k in ys {
                    let (r, c) = (k as usize / n, k as usize % n);
                    a.push_row(&[(col(r, c), -w), (col(r + 1, c), w)]);
                    if self.kind == Kind::Southwell {
                        d.push_row(&[(off + col(r, c), 0.5), (off + col(r + 1, c), 0.5)]);
                    }
                }
            }
        }
        if self.kind != Kind::Southwell {
            for i in 0..self.n_slopes() {
                d.push_row(&[(i, 1.0)]);
            }
        }
        Ok((a, d))
    }

    /// The null space of A as groups of A's columns: the null space is spanned by the
    /// indicator vectors of these groups (disjoint, so they are orthogonal). Piston per
    /// connected piece of the mask for Hudgin and Southwell; for Fried a cell only sees
    /// differences across its diagonals, so the groups are the pieces of the graph joining
    /// diagonal corners of valid cells: piston and waffle on the full square.
    /// Valid phase points no slope sees form groups of one.
    pub fn null_space_groups(&self) -> Result<Vec<Vec<usize>>> {
        let n = self.n;
        let mut uf = UnionFind::new(self.n_phase());
        let column = self.phase_columns()?;
        let col = |r: usize, c: usize| column[r * n + c] as usize;
        match self.kind {
            Kind::Fried => {
                for &k in &self.sx_points {
                    let (r, c) = (k as usize / (n - 1), k as usize % (n - 1));
                    uf.union(col(r, c), col(r + 1, c + 1));
                    uf.union(col(r, c + 1), col(r + 1, c));
                }
            }
            Kind::Hudgin | Kind::Southwell => {
                let (xs, ys) = match self.kind {
                    Kind::Hudgin => (&self.sx_points, &self.sy_points),
                    _ => (&self.ex_points, &self.ey_points),
                };
                for &k in xs {
                    let (r, c) = (k as usize / (n - 1), k as usize % (n - 1));
                    uf.union(col(r, c), col(r, c + 1));
                }
                for &k in ys {
                    let (r, c) = (k as usize / n, k as usize % n);
                    uf.union(col(r, c), col(r + 1, c));
                }
            }
        }
        let groups = uf.groups();
        Ok(groups)
    }

    /// Weights of the rows of A (D's equations) for slope noise of standard deviation
    /// `sigma` (stacked valid slopes, rad per length unit): 1/σ² for Fried and Hudgin (D = I);
    /// for Southwell an equation averages two slopes, (σ_a² + σ_b²)/4 its variance, and the
    /// weight is its inverse (the diagonal of (D Cn Dᵀ)⁻¹: neighbouring equations share a
    /// slope, a correlation this leaves out).
    pub fn equation_weights(&self, sigma: &[f64]) -> Result<Vec<f64>> {
        if sigma.len() != self.n_slopes() || sigma.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
            return Err(WfError::invalid(
                "noise",
                format!("{} finite standard deviations > 0 (one per valid slope)", self.n_slopes()),
                format!(
                    "{} values, {} not finite and > 0",
                    sigma.len(),
                    sigma.iter().filter(|s| !(s.is_finite() && **s > 0.0)).count()
                ),
            ));
        }
        if self.kind != Kind::Southwell {
            return Ok(sigma.iter().map(|s| 1.0 / (s * s)).collect());
        }
        let (_, d) = self.operators_at(1.0)?;
        Ok((0..d.nrows).map(|e| 1.0 / d.row(e).map(|(j, w)| w * w * sigma[j] * sigma[j]).sum::<f64>()).collect())
    }

    /// The 5-point Laplacian on the valid points, unnormalised (Σ valid neighbours - their
    /// count times the centre: a point's missing neighbours drop out, as with a zero-flux
    /// boundary), n_phase x n_phase. Dimensionless: divide by h² for the derivative.
    pub fn laplacian(&self) -> Result<Csr> {
        let n = self.n;
        let column = self.phase_columns()?;
        let mut l = Csr::with_capacity(self.n_phase(), self.n_phase(), 5, "the Laplacian")?;
        let mut row = Vec::with_capacity(5);
        for &k in &self.phase_points {
            let (r, c) = (k as usize / n, k as usize % n);
            row.clear();
            let neighbours = [(r.wrapping_sub(1), c), (r + 1, c), (r, c.wrapping_sub(1)), (r, c + 1)];
            for (rr, cc) in neighbours {
                if rr < n && cc < n && self.mask[rr * n + cc] {
                    row.push((column[rr * n + cc] as usize, 1.0));
                }
            }
            row.push((column[k as usize] as usize, -(row.len() as f64)));
            row.sort_by_key(|e| e.0);
            l.push_row(&row);
        }
        Ok(l)
    }

    /// The connected pieces of the mask (valid points joined to their valid 4-neighbours),
    /// as groups of A's columns: a prior that couples neighbours leaves a piston per piece.
    pub fn pieces(&self) -> Result<Vec<Vec<usize>>> {
        let l = self.laplacian()?;
        let mut uf = UnionFind::new(self.n_phase());
        for i in 0..l.nrows {
            for (j, _) in l.row(i) {
                uf.union(i, j);
            }
        }
        Ok(uf.groups())
    }

    /// The null space as a group label per valid phase point (see `null_space_groups`).
    pub fn null_space_labels(&self) -> Result<NullSpace> {
        Ok(NullSpace::from_groups(&self.null_space_groups()?, self.n_phase()))
    }

    /// Checks the shapes of a stack of slope frames (F, rows, cols) and returns F.
    pub fn check_slope_shapes<S>(&self, sx: &ArrayView3<S>, sy: &ArrayView3<S>) -> Result<usize> {
        let ((xr, xc), (yr, yc)) = self.slope_shapes();
        let kind = self.kind.name();
        let frames = sx.shape()[0];
        if sx.shape()[1..] != [xr, xc] {
            return Err(WfError::shape(
                format!("sx ({kind}, N={})", self.n),
                format!("({xr}, {xc}) or (frames, {xr}, {xc})"),
                fmt_shape(&sx.shape()[1..]),
            ));
        }
        if sy.shape()[1..] != [yr, yc] {
            return Err(WfError::shape(
                format!("sy ({kind}, N={})", self.n),
                format!("({yr}, {yc}) or (frames, {yr}, {yc})"),
                fmt_shape(&sy.shape()[1..]),
            ));
        }
        if sy.shape()[0] != frames {
            return Err(WfError::invalid(
                "sy",
                format!("the same number of frames as sx ({frames})"),
                format!("{} frames", sy.shape()[0]),
            ));
        }
        Ok(frames)
    }

    /// Checks shapes, and that every valid slope is finite (slopes outside the mask are
    /// ignored, so they may be anything); returns the number of frames.
    pub fn check_slopes<S: Value>(&self, sx: &ArrayView3<S>, sy: &ArrayView3<S>) -> Result<usize> {
        let frames = self.check_slope_shapes(sx, sy)?;
        let ((_, xc), (_, yc)) = self.slope_shapes();
        for (name, arr, points, cols) in [("sx", sx, &self.sx_points, xc), ("sy", sy, &self.sy_points, yc)] {
            let mut bad = 0usize;
            for frame in arr.outer_iter() {
                bad +=
                    points.iter().filter(|&&k| !frame[[k as usize / cols, k as usize % cols]].f().is_finite()).count();
            }
            if bad > 0 {
                return Err(non_finite(name, bad));
            }
        }
        Ok(frames)
    }

    /// Checks an output stack (F, N, N).
    /// `check_slope_shapes` and `check_out` together, as every reconstructor starts: the
    /// frame count.
    pub fn check_frames<S>(&self, sx: &ArrayView3<S>, sy: &ArrayView3<S>, out: &ArrayViewMut3<f64>) -> Result<usize> {
        let frames = self.check_slope_shapes(sx, sy)?;
        self.check_out(out, frames)?;
        Ok(frames)
    }

    pub fn check_out(&self, out: &ArrayViewMut3<f64>, frames: usize) -> Result<()> {
        let n = self.n;
        if out.shape() != [frames, n, n] {
            return Err(WfError::shape("out", format!("({frames}, {n}, {n})"), fmt_shape(out.shape())));
        }
        Ok(())
    }

    /// The stacked valid-slope vector of frame `f`: valid sx then valid sy, each in C
    /// order, into `s` (n_slopes long). Values are copied as they are.
    pub fn stack_frame(&self, sx: &ArrayView3<f64>, sy: &ArrayView3<f64>, f: usize, s: &mut [f64]) {
        let ((_, xc), (_, yc)) = self.slope_shapes();
        let (sx_dst, sy_dst) = s.split_at_mut(self.sx_points.len());
        gather(&sx.index_axis(Axis(0), f), &self.sx_points, xc, sx_dst);
        gather(&sy.index_axis(Axis(0), f), &self.sy_points, yc, sy_dst);
    }

    /// The inverse of `stack_frame`: the valid slopes of `s` into the frames `sx`, `sy`,
    /// NaN where a slope is not valid.
    pub fn split_frame(&self, s: &[f64], mut sx: ArrayViewMut2<f64>, mut sy: ArrayViewMut2<f64>) {
        let ((_, xc), (_, yc)) = self.slope_shapes();
        let (s_x, s_y) = s.split_at(self.sx_points.len());
        let place = |frame: &mut ArrayViewMut2<f64>, values: &[f64], points: &[u32], cols: usize| {
            frame.fill(f64::NAN);
            for (&v, &k) in values.iter().zip(points) {
                frame[[k as usize / cols, k as usize % cols]] = v;
            }
        };
        place(&mut sx, s_x, &self.sx_points, xc);
        place(&mut sy, s_y, &self.sy_points, yc);
    }

    /// `stack_frame`, checking that every valid slope is finite.
    pub fn gather_slopes(&self, sx: &ArrayView3<f64>, sy: &ArrayView3<f64>, f: usize, s: &mut [f64]) -> Result<()> {
        self.stack_frame(sx, sy, f, s);
        if !all_finite(s) {
            let nx = self.sx_points.len();
            let bad_x = s[..nx].iter().filter(|v| !v.is_finite()).count();
            return Err(if bad_x > 0 {
                non_finite("sx", bad_x)
            } else {
                non_finite("sy", s[nx..].iter().filter(|v| !v.is_finite()).count())
            });
        }
        Ok(())
    }

    /// Writes the valid phase values `p` of frame `f` into `out`, NaN outside the mask.
    pub fn scatter_phase(&self, p: &[f64], out: &mut ArrayViewMut3<f64>, f: usize) {
        let mut frame = out.index_axis_mut(Axis(0), f);
        if self.masked {
            frame.fill(f64::NAN);
        }
        let n = self.n;
        match frame.as_slice_mut() {
            // Contiguous output (the usual case): flat offsets, or one copy if all valid.
            Some(flat) if flat.len() == p.len() => flat.copy_from_slice(p),
            Some(flat) => {
                for (&v, &k) in p.iter().zip(&self.phase_points) {
                    flat[k as usize] = v;
                }
            }
            None => {
                for (&v, &k) in p.iter().zip(&self.phase_points) {
                    frame[[k as usize / n, k as usize % n]] = v;
                }
            }
        }
    }
}

/// dst[i] = frame at valid point i (`points` flat indices into a frame of `cols` columns).
fn gather(frame: &ArrayView2<f64>, points: &[u32], cols: usize, dst: &mut [f64]) {
    match frame.as_slice() {
        Some(flat) if flat.len() == dst.len() => dst.copy_from_slice(flat),
        Some(flat) => {
            for (d, &k) in dst.iter_mut().zip(points) {
                *d = flat[k as usize];
            }
        }
        None => {
            for (d, &k) in dst.iter_mut().zip(points) {
                *d = frame[[k as usize / cols, k as usize % cols]];
            }
        }
    }
}

/// True if no value is NaN or infinite. A boolean OR has no latency chain (an early exit
/// or a float sum would), so the loop vectorizes.
fn all_finite(s: &[f64]) -> bool {
    !s.iter().fold(false, |bad, v| bad | !v.is_finite())
}

fn non_finite(name: &str, count: usize) -> WfError {
    WfError::NonFinite { what: format!("{name} (inside the mask)"), count }
}

pub fn fmt_shape(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
    if parts.len() == 1 { format!("({},)", parts[0]) } else { format!("({})", parts.join(", ")) }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dense(m: &Csr) -> Vec<Vec<f64>> {
        let mut out = vec![vec![0.0; m.ncols]; m.nrows];
        for (i, row) in out.iter_mut().enumerate() {
            for (j, v) in m.row(i) {
                row[j] += v;
            }
        }
        out
    }

    #[test]
    fn shapes_and_counts() {
        for (kind, rows) in [(Kind::Fried, 2 * 16), (Kind::Hudgin, 2 * 20), (Kind::Southwell, 2 * 20)] {
            let g = Geometry::new(kind, 5, None, 1.0).unwrap();
            let (a, d) = g.operators().unwrap();
            assert_eq!(a.nrows, rows);
            assert_eq!(a.ncols, 25);
            assert_eq!(d.nrows, rows);
            assert_eq!(d.ncols, g.n_slopes());
        }
    }

    #[test]
    fn piston_has_zero_slopes_and_fried_waffle_is_unseen() {
        for kind in [Kind::Fried, Kind::Hudgin, Kind::Southwell] {
            let g = Geometry::new(kind, 6, None, 0.5).unwrap();
            let (a, _) = g.operators().unwrap();
            let mut y = vec![1.0; a.nrows];
            a.matvec(&vec![3.0; 36], &mut y);
            assert!(y.iter().all(|v| v.abs() < 1e-14));
            let groups = g.null_space_groups().unwrap();
            assert_eq!(groups.len(), if kind == Kind::Fried { 2 } else { 1 });
        }
        let g = Geometry::new(Kind::Fried, 6, None, 1.0).unwrap();
        let (a, _) = g.operators().unwrap();
        let waffle: Vec<f64> = (0..36).map(|k| if (k / 6 + k % 6) % 2 == 0 { 1.0 } else { -1.0 }).collect();
        let mut y = vec![1.0; a.nrows];
        a.matvec(&waffle, &mut y);
        assert!(y.iter().all(|v| v.abs() < 1e-14));
    }

    #[test]
    fn southwell_equations_hold_for_a_quadratic() {
        // p = x^2 + 3xy - y^2 has exact central slopes at the points and
        // (s(x) + s(x+1))/2 = p(x+1) - p(x) holds exactly for quadratics.
        let n = 5;
        let g = Geometry::new(Kind::Southwell, n, None, 1.0).unwrap();
        let (a, d) = g.operators().unwrap();
        let p: Vec<f64> = (0..n * n)
            .map(|k| {
                let (y, x) = ((k / n) as f64, (k % n) as f64);
                x * x + 3.0 * x * y - y * y
            })
            .collect();
        let mut s: Vec<f64> = (0..n * n).map(|k| 2.0 * (k % n) as f64 + 3.0 * (k / n) as f64).collect();
        s.extend((0..n * n).map(|k| 3.0 * (k % n) as f64 - 2.0 * (k / n) as f64));
        let (mut lhs, mut rhs) = (vec![0.0; a.nrows], vec![0.0; a.nrows]);
        a.matvec(&p, &mut lhs);
        d.matvec(&s, &mut rhs);
        for (l, r) in lhs.iter().zip(&rhs) {
            assert!((l - r).abs() < 1e-12, "{l} vs {r}");
        }
    }

    #[test]
    fn masked_slope_validity_and_groups() {
        // Two separate 2x2 blocks in a 5x5 grid: two pistons for Hudgin, four modes for Fried.
        let mut mask = vec![false; 25];
        for &(r, c) in &[(0, 0), (0, 1), (1, 0), (1, 1), (3, 3), (3, 4), (4, 3), (4, 4)] {
            mask[r * 5 + c] = true;
        }
        let h = Geometry::new(Kind::Hudgin, 5, Some(&mask), 1.0).unwrap();
        assert_eq!(h.n_slopes(), 8);
        assert_eq!(h.null_space_groups().unwrap().len(), 2);
        let f = Geometry::new(Kind::Fried, 5, Some(&mask), 1.0).unwrap();
        assert_eq!(f.n_slopes(), 4);
        assert_eq!(f.null_space_groups().unwrap().len(), 4);
        let (a, _) = f.operators().unwrap();
        assert_eq!(dense(&a)[0], vec![-0.5, 0.5, -0.5, 0.5, 0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn bad_arguments() {
        assert!(matches!(Geometry::new(Kind::Hudgin, 1, None, 1.0), Err(WfError::InvalidValue { .. })));
        assert!(Geometry::new(Kind::Hudgin, 4, None, 0.0).is_err());
        assert!(Geometry::new(Kind::Hudgin, 4, None, f64::NAN).is_err());
        assert!(Geometry::new(Kind::Hudgin, 4, Some(&[true; 15]), 1.0).is_err());
        let mut lonely = vec![false; 16];
        lonely[5] = true;
        assert!(Geometry::new(Kind::Fried, 4, Some(&lonely), 1.0).is_err());
    }
}
