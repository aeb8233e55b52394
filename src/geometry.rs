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

use crate::error::{Result, WfError};
use ndarray::{ArrayView3, ArrayViewMut3};
use std::str::FromStr;

#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    Fried,
    Hudgin,
    Southwell,
}

impl Kind {
    pub fn name(self) -> &'static str {
        match self {
            Kind::Fried => "fried",
            Kind::Hudgin => "hudgin",
            Kind::Southwell => "southwell",
        }
    }
}

impl FromStr for Kind {
    type Err = WfError;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "fried" => Ok(Kind::Fried),
            "hudgin" => Ok(Kind::Hudgin),
            "southwell" | "shack-hartmann" => Ok(Kind::Southwell),
            _ => Err(WfError::UnknownName {
                what: "geometry kind",
                expected: "'fried', 'hudgin', 'southwell'",
                got: s.to_string(),
            }),
        }
    }
}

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
    fn with_cols(ncols: usize) -> Self {
        Csr { nrows: 0, ncols, indptr: vec![0], indices: Vec::new(), data: Vec::new() }
    }

    fn push_row(&mut self, entries: &[(usize, f64)]) {
        for &(j, v) in entries {
            self.indices.push(j);
            self.data.push(v);
        }
        self.indptr.push(self.indices.len());
        self.nrows += 1;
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

/// One of the three geometries on an N x N phase grid with an optional mask.
#[derive(Clone, Debug)]
pub struct Geometry {
    pub kind: Kind,
    pub n: usize,
    pub pitch: f64,
    /// Valid phase points, N*N in C order.
    mask: Vec<bool>,
    /// Flat indices of the valid phase points (C order).
    phase_points: Vec<usize>,
    /// For each of the N*N phase points its column in A, or NONE.
    phase_column: Vec<usize>,
    /// Flat indices (into sx, sy of shapes `slope_shapes()`) of the valid slopes.
    sx_points: Vec<usize>,
    sy_points: Vec<usize>,
    /// Southwell only: valid x-equations (flat into (N, N-1)) and y-equations (into (N-1, N)).
    ex_points: Vec<usize>,
    ey_points: Vec<usize>,
    /// True when the mask excludes at least one phase point.
    masked: bool,
    /// (row, col) of the valid phase points, sx and sy, for the per-frame loops.
    phase_rc: Vec<(u32, u32)>,
    sx_rc: Vec<(u32, u32)>,
    sy_rc: Vec<(u32, u32)>,
}

pub const NONE: usize = usize::MAX;

/// Largest N accepted: 16384² phase points already take gigabytes in any reconstructor;
/// beyond, allocations would fail (and abort) rather than raise.
pub const MAX_N: usize = 16384;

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
            Some(m) => {
                if m.len() != n * n {
                    return Err(WfError::shape("mask", format!("({n}, {n})"), format!("{} elements", m.len())));
                }
                m.to_vec()
            }
            None => vec![true; n * n],
        };
        let masked = mask.iter().any(|v| !v);
        let phase_points: Vec<usize> = (0..n * n).filter(|&i| mask[i]).collect();
        let mut phase_column = vec![NONE; n * n];
        for (col, &p) in phase_points.iter().enumerate() {
            phase_column[p] = col;
        }
        let ok = |r: usize, c: usize| mask[r * n + c];
        let (mut sx_points, mut sy_points, mut ex_points, mut ey_points) = (vec![], vec![], vec![], vec![]);
        match kind {
            Kind::Fried => {
                for r in 0..n - 1 {
                    for c in 0..n - 1 {
                        if ok(r, c) && ok(r, c + 1) && ok(r + 1, c) && ok(r + 1, c + 1) {
                            sx_points.push(r * (n - 1) + c);
                        }
                    }
                }
                sy_points = sx_points.clone();
            }
            Kind::Hudgin => {
                for r in 0..n {
                    for c in 0..n - 1 {
                        if ok(r, c) && ok(r, c + 1) {
                            sx_points.push(r * (n - 1) + c);
                        }
                    }
                }
                for r in 0..n - 1 {
                    for c in 0..n {
                        if ok(r, c) && ok(r + 1, c) {
                            sy_points.push(r * n + c);
                        }
                    }
                }
            }
            Kind::Southwell => {
                sx_points = phase_points.clone();
                sy_points = phase_points.clone();
                for r in 0..n {
                    for c in 0..n - 1 {
                        if ok(r, c) && ok(r, c + 1) {
                            ex_points.push(r * (n - 1) + c);
                        }
                    }
                }
                for r in 0..n - 1 {
                    for c in 0..n {
                        if ok(r, c) && ok(r + 1, c) {
                            ey_points.push(r * n + c);
                        }
                    }
                }
            }
        }
        let ((_, xc), (_, yc)) = match kind {
            Kind::Fried => ((0, n - 1), (0, n - 1)),
            Kind::Hudgin => ((0, n - 1), (0, n)),
            Kind::Southwell => ((0, n), (0, n)),
        };
        let g = Geometry {
            kind,
            n,
            pitch,
            phase_rc: row_col(&phase_points, n),
            sx_rc: row_col(&sx_points, xc),
            sy_rc: row_col(&sy_points, yc),
            mask,
            phase_points,
            phase_column,
            sx_points,
            sy_points,
            ex_points,
            ey_points,
            masked,
        };
        if g.n_equations() == 0 {
            return Err(WfError::invalid(
                "mask",
                format!("a mask leaving at least one valid {} slope", kind.name()),
                format!("a mask with {} valid phase point(s) and no valid slope", g.phase_points.len()),
            ));
        }
        Ok(g)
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
    pub fn phase_points(&self) -> &[usize] {
        &self.phase_points
    }
    pub fn sx_points(&self) -> &[usize] {
        &self.sx_points
    }
    pub fn sy_points(&self) -> &[usize] {
        &self.sy_points
    }
    /// Southwell: valid x-edges (flat into (N, N-1)) and y-edges (into (N-1, N)).
    pub fn edge_points(&self) -> (&[usize], &[usize]) {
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

    /// The sparse operators (A, D) of eq. 4: A phase = D slopes.
    pub fn operators(&self) -> (Csr, Csr) {
        let n = self.n;
        let h = self.pitch;
        let col = |r: usize, c: usize| self.phase_column[r * n + c];
        let mut a = Csr::with_cols(self.n_phase());
        let mut d = Csr::with_cols(self.n_slopes());
        match self.kind {
            Kind::Fried => {
                let w = 0.5 / h;
                for &k in &self.sx_points {
                    let (r, c) = (k / (n - 1), k % (n - 1));
                    a.push_row(&[(col(r, c), -w), (col(r, c + 1), w), (col(r + 1, c), -w), (col(r + 1, c + 1), w)]);
                }
                for &k in &self.sy_points {
                    let (r, c) = (k / (n - 1), k % (n - 1));
                    a.push_row(&[(col(r, c), -w), (col(r, c + 1), -w), (col(r + 1, c), w), (col(r + 1, c + 1), w)]);
                }
            }
            Kind::Hudgin => {
                for &k in &self.sx_points {
                    let (r, c) = (k / (n - 1), k % (n - 1));
                    a.push_row(&[(col(r, c), -1.0 / h), (col(r, c + 1), 1.0 / h)]);
                }
                for &k in &self.sy_points {
                    let (r, c) = (k / n, k % n);
                    a.push_row(&[(col(r, c), -1.0 / h), (col(r + 1, c), 1.0 / h)]);
                }
            }
            Kind::Southwell => {
                // Slope columns of D: sx at valid point p is column phase_column[p]; sy is
                // offset by the number of valid sx.
                let off = self.sx_points.len();
                for &k in &self.ex_points {
                    let (r, c) = (k / (n - 1), k % (n - 1));
                    a.push_row(&[(col(r, c), -1.0 / h), (col(r, c + 1), 1.0 / h)]);
                    d.push_row(&[(col(r, c), 0.5), (col(r, c + 1), 0.5)]);
                }
                for &k in &self.ey_points {
                    let (r, c) = (k / n, k % n);
                    a.push_row(&[(col(r, c), -1.0 / h), (col(r + 1, c), 1.0 / h)]);
                    d.push_row(&[(off + col(r, c), 0.5), (off + col(r + 1, c), 0.5)]);
                }
            }
        }
        if self.kind != Kind::Southwell {
            for i in 0..self.n_slopes() {
                d.push_row(&[(i, 1.0)]);
            }
        }
        (a, d)
    }

    /// The null space of A as groups of A's columns: the null space is spanned by the
    /// indicator vectors of these groups (disjoint, so they are orthogonal). Piston per
    /// connected piece of the mask for Hudgin and Southwell; for Fried a cell only sees
    /// differences across its diagonals, so the groups are the pieces of the graph joining
    /// diagonal corners of valid cells: piston and waffle on the full square.
    /// Valid phase points no slope sees form groups of one.
    pub fn null_space_groups(&self) -> Vec<Vec<usize>> {
        let n = self.n;
        let mut uf = UnionFind::new(self.n_phase());
        let col = |r: usize, c: usize| self.phase_column[r * n + c];
        match self.kind {
            Kind::Fried => {
                for &k in &self.sx_points {
                    let (r, c) = (k / (n - 1), k % (n - 1));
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
                    let (r, c) = (k / (n - 1), k % (n - 1));
                    uf.union(col(r, c), col(r, c + 1));
                }
                for &k in ys {
                    let (r, c) = (k / n, k % n);
                    uf.union(col(r, c), col(r + 1, c));
                }
            }
        }
        let mut root_group = vec![NONE; self.n_phase()];
        let mut groups: Vec<Vec<usize>> = Vec::new();
        for i in 0..self.n_phase() {
            let r = uf.find(i);
            if root_group[r] == NONE {
                root_group[r] = groups.len();
                groups.push(Vec::new());
            }
            groups[root_group[r]].push(i);
        }
        groups
    }

    /// The null space as a label per valid phase point (see `null_space_groups`).
    pub fn null_space(&self) -> NullSpace {
        let groups = self.null_space_groups();
        let mut label = vec![0u32; self.n_phase()];
        let mut inv_count = Vec::with_capacity(groups.len());
        for (g, group) in groups.iter().enumerate() {
            for &i in group {
                label[i] = g as u32;
            }
            inv_count.push(1.0 / group.len() as f64);
        }
        NullSpace { label, inv_count }
    }

    /// Checks the shapes of a stack of slope frames (F, rows, cols) and returns F.
    pub fn check_slope_shapes(&self, sx: &ArrayView3<f64>, sy: &ArrayView3<f64>) -> Result<usize> {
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
    pub fn check_slopes(&self, sx: &ArrayView3<f64>, sy: &ArrayView3<f64>) -> Result<usize> {
        let frames = self.check_slope_shapes(sx, sy)?;
        for (name, arr, points) in [("sx", sx, &self.sx_rc), ("sy", sy, &self.sy_rc)] {
            let mut bad = 0usize;
            for frame in arr.outer_iter() {
                bad += points.iter().filter(|&&(r, c)| !frame[[r as usize, c as usize]].is_finite()).count();
            }
            if bad > 0 {
                return Err(non_finite(name, bad));
            }
        }
        Ok(frames)
    }

    /// Checks an output stack (F, N, N).
    pub fn check_out(&self, out: &ArrayViewMut3<f64>, frames: usize) -> Result<()> {
        let n = self.n;
        if out.shape() != [frames, n, n] {
            return Err(WfError::shape("out", format!("({frames}, {n}, {n})"), fmt_shape(out.shape())));
        }
        Ok(())
    }

    /// Copies the valid slopes of frame `f` into `s` (valid sx then valid sy), checking
    /// that they are finite.
    pub fn gather_slopes(&self, sx: &ArrayView3<f64>, sy: &ArrayView3<f64>, f: usize, s: &mut [f64]) -> Result<()> {
        let nx = self.sx_rc.len();
        let (fx, fy) = (sx.index_axis(ndarray::Axis(0), f), sy.index_axis(ndarray::Axis(0), f));
        let (sx_dst, sy_dst) = s.split_at_mut(nx);
        gather(&fx, &self.sx_points, &self.sx_rc, sx_dst);
        gather(&fy, &self.sy_points, &self.sy_rc, sy_dst);
        if !all_finite(s) {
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
        let mut frame = out.index_axis_mut(ndarray::Axis(0), f);
        if self.masked {
            frame.fill(f64::NAN);
        }
        match frame.as_slice_mut() {
            // Contiguous output (the usual case): flat offsets, or one copy if all valid.
            Some(flat) if flat.len() == p.len() => flat.copy_from_slice(p),
            Some(flat) => {
                for (&v, &k) in p.iter().zip(&self.phase_points) {
                    flat[k] = v;
                }
            }
            None => {
                for (&v, &(r, c)) in p.iter().zip(&self.phase_rc) {
                    frame[[r as usize, c as usize]] = v;
                }
            }
        }
    }
}

/// dst[k] = frame at valid point k (`points` flat, ascending; `rc` the same as (row, col)).
fn gather(frame: &ndarray::ArrayView2<f64>, points: &[usize], rc: &[(u32, u32)], dst: &mut [f64]) {
    match frame.as_slice() {
        Some(flat) if flat.len() == dst.len() => dst.copy_from_slice(flat),
        Some(flat) => {
            for (d, &k) in dst.iter_mut().zip(points) {
                *d = flat[k];
            }
        }
        None => {
            for (d, &(r, c)) in dst.iter_mut().zip(rc) {
                *d = frame[[r as usize, c as usize]];
            }
        }
    }
}

/// True if no value is NaN or infinite: v - v is 0 for finite v and NaN otherwise, and
/// four running sums (no early exit) let the loop vectorize.
fn all_finite(s: &[f64]) -> bool {
    let mut acc = [0.0f64; 4];
    let chunks = s.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..4 {
            acc[k] += c[k] - c[k];
        }
    }
    let tail: f64 = rest.iter().map(|v| v - v).sum();
    (acc[0] + acc[1] + acc[2] + acc[3] + tail) == 0.0
}

fn non_finite(name: &str, count: usize) -> WfError {
    WfError::NonFinite { what: format!("{name} (inside the mask)"), count }
}

fn row_col(points: &[usize], cols: usize) -> Vec<(u32, u32)> {
    points.iter().map(|&k| ((k / cols) as u32, (k % cols) as u32)).collect()
}

/// Null-space groups as labels, for removing the unseen modes from a phase in two passes.
#[derive(Clone, Debug)]
pub struct NullSpace {
    label: Vec<u32>,
    inv_count: Vec<f64>,
}

impl NullSpace {
    pub fn groups(&self) -> usize {
        self.inv_count.len()
    }

    /// Means of `value(i)` over each group, into `means` (resized to the group count).
    pub fn means(&self, value: impl Fn(usize) -> f64, means: &mut Vec<f64>) {
        means.clear();
        means.resize(self.inv_count.len(), 0.0);
        if self.inv_count.len() <= 2 {
            // Piston, or piston and waffle: sums in registers (not a loop-carried store),
            // four partial sums each so that the adds do not wait on one another.
            let (mut a, mut b) = ([0.0f64; 4], [0.0f64; 4]);
            let chunks = self.label.len() / 4;
            for c in 0..chunks {
                for k in 0..4 {
                    let i = 4 * c + k;
                    let v = value(i);
                    let in_second = if self.label[i] == 0 { 0.0 } else { 1.0 };
                    b[k] += v * in_second;
                    a[k] += v - v * in_second;
                }
            }
            for i in 4 * chunks..self.label.len() {
                let v = value(i);
                if self.label[i] == 0 { a[0] += v } else { b[0] += v }
            }
            means[0] = a.iter().sum();
            if let Some(m) = means.get_mut(1) {
                *m = b.iter().sum();
            }
        } else {
            for (i, &l) in self.label.iter().enumerate() {
                means[l as usize] += value(i);
            }
        }
        for (m, w) in means.iter_mut().zip(&self.inv_count) {
            *m *= w;
        }
    }

    /// The same groups over a subset of the points, reordered: entry k is point
    /// `points[k]` (the group sizes, and so the means' weights, stay those of all points).
    pub fn permuted(&self, points: &[usize]) -> NullSpace {
        NullSpace { label: points.iter().map(|&p| self.label[p]).collect(), inv_count: self.inv_count.clone() }
    }

    /// Group mean to subtract from valid phase point `i`.
    #[inline]
    pub fn mean_of(&self, means: &[f64], i: usize) -> f64 {
        means[self.label[i] as usize]
    }

    /// Projects `phase` (valid points) onto the complement of the null space: the
    /// minimum-norm representative.
    pub fn remove(&self, phase: &mut [f64], means: &mut Vec<f64>) {
        self.means(|i| phase[i], means);
        for (v, &l) in phase.iter_mut().zip(&self.label) {
            *v -= means[l as usize];
        }
    }
}

pub fn fmt_shape(shape: &[usize]) -> String {
    let parts: Vec<String> = shape.iter().map(|s| s.to_string()).collect();
    if parts.len() == 1 { format!("({},)", parts[0]) } else { format!("({})", parts.join(", ")) }
}

struct UnionFind {
    parent: Vec<usize>,
}

impl UnionFind {
    fn new(n: usize) -> Self {
        UnionFind { parent: (0..n).collect() }
    }
    fn find(&mut self, mut i: usize) -> usize {
        while self.parent[i] != i {
            self.parent[i] = self.parent[self.parent[i]];
            i = self.parent[i];
        }
        i
    }
    fn union(&mut self, a: usize, b: usize) {
        let (ra, rb) = (self.find(a), self.find(b));
        if ra != rb {
            self.parent[ra.max(rb)] = ra.min(rb);
        }
    }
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
            let (a, d) = g.operators();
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
            let (a, _) = g.operators();
            let mut y = vec![1.0; a.nrows];
            a.matvec(&vec![3.0; 36], &mut y);
            assert!(y.iter().all(|v| v.abs() < 1e-14));
            let groups = g.null_space_groups();
            assert_eq!(groups.len(), if kind == Kind::Fried { 2 } else { 1 });
        }
        let g = Geometry::new(Kind::Fried, 6, None, 1.0).unwrap();
        let (a, _) = g.operators();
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
        let (a, d) = g.operators();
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
        assert_eq!(h.null_space_groups().len(), 2);
        let f = Geometry::new(Kind::Fried, 5, Some(&mask), 1.0).unwrap();
        assert_eq!(f.n_slopes(), 4);
        assert_eq!(f.null_space_groups().len(), 4);
        let (a, _) = f.operators();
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
        assert!("zernike".parse::<Kind>().is_err());
        assert_eq!("Fried".parse::<Kind>().unwrap(), Kind::Fried);
    }
}
