//! The slope plans: where each measured slope goes on the torus, and how the boundary fills
//! the rest. Boundaries (how the unknown wrap-around and out-of-mask slopes are filled):
//! * `Periodic`: as the paper did, missing slopes are zero. Also accepts slopes of the full
//!   periodic shape (N, N) for Fried and Hudgin, wrap-around included. No mask.
//! * `Extension` (default): Poyneer's extension method. x-slopes are extended along y
//!   (down their column) from the nearest measured one, y-slopes along x; then in each row
//!   of x-slopes (column of y-slopes) the slopes in the gap, where a whole column (row) has
//!   no measurement, share the value that makes the row (column) sum zero, so every loop
//!   around the torus closes. Exact on the full square for Hudgin and Southwell, for any
//!   phase. Accepts masks.
//!   - Hudgin (and Southwell's edge differences): an extended slope is a copy of the
//!     nearest measured one in its column (row); the copies are curl-free.
//!   - Fried: a cell slope averages the Hudgin differences of its two rows (columns), so a
//!     plain copy puts the last measured cell's average where the boundary row's own
//!     difference belongs (a first-order error, amplified near waffle by the Fried
//!     filter). Fried copies are instead the boundary row's difference itself, estimated
//!     with the curl-free relation dx[r+1] - dx[r] = dy[c+1] - dy[c]:
//!     `dx_edge = sx[r', c] ± ∂x sy[r', c] / 2` (+ below the last measured row r', - above
//!     the first), ∂x sy the central difference of the measured neighbours (one-sided at an
//!     end, 0 without one), and y-slopes likewise with ∂y sx. Where the torus wraps, an
//!     entry equally far from measured rows on both sides (the seam row of the full square)
//!     takes the mean of both estimates. Measured on bicubic screens and the ideal sensor
//!     (mean correlation, 40 screens each; docs/guide.md has the table): N = 16, M = 12:
//!     0.968 against 0.937 for plain copies, 0.748 for the seam filled with the mean of its
//!     neighbours without closing the loops, 0.981 for least squares; N = 30, M = 12:
//!     0.998 against 0.979 (least squares 0.999).
//! * `Mirror`: even extension of the phase to a 2N x 2N grid (a cosine-transform solve).
//!   For Hudgin and Southwell on the full square this is exactly the least-squares
//!   solution. For Fried the seam cells' slopes along the seam are not measured and are
//!   copied from the neighbouring cell (approximate). No mask.
//! * `Gerchberg`: start from `Extension`, then `iterations` times replace every unmeasured
//!   slope by the slope of the current estimate (the geometry's own model, whatever the
//!   filter) and reconstruct again. Accepts masks.
//!

use crate::core::error::{Result, try_collect, try_filled, try_reserve};
use crate::core::names::Kind;
use crate::fourier::filters::Model;
use crate::geometry::Geometry;

/// One measured slope: flat C-order index in its input frame -> torus index, with a sign.
#[derive(Clone, Copy)]
pub(super) struct Known {
    pub(super) src: u32,
    pub(super) dst: u32,
    pub(super) sign: f64,
}

/// Measured slopes `src..src+len` of the input frame going to torus entries
/// `dst, dst+step, ...` (step ±1): runs make the per-frame copy a straight loop.
#[derive(Clone, Copy, Debug)]
pub(super) struct Run {
    pub(super) src: u32,
    pub(super) dst: u32,
    pub(super) len: u32,
    pub(super) step: i32,
    pub(super) sign: f64,
}

fn runs(known: &[Known]) -> Result<Vec<Run>> {
    let mut out: Vec<Run> = Vec::new();
    try_reserve(&mut out, known.len(), PLAN)?;
    for k in known {
        if let Some(last) = out.last_mut() {
            let next_dst = last.dst as i64 + last.step as i64 * last.len as i64;
            let step_ok = last.len == 1 || next_dst == k.dst as i64;
            let step = if last.len == 1 { k.dst as i64 - last.dst as i64 } else { last.step as i64 };
            if k.src == last.src + last.len && k.sign == last.sign && step_ok && step.abs() == 1 {
                last.step = step as i32;
                last.len += 1;
                continue;
            }
        }
        out.push(Run { src: k.src, dst: k.dst, len: 1, step: 1, sign: k.sign });
    }
    Ok(out)
}

/// One term of an extended slope: `weight` times torus entry `src` of the x field (real
/// part) or, with `other`, of the other field.
#[derive(Clone, Copy, Debug)]
pub(super) struct Term {
    pub(super) src: u32,
    pub(super) other: bool,
    pub(super) weight: f64,
}

/// How to lay one slope field (x into the real part, or y into the imaginary part) on the
/// torus: measured entries, then extended entries, then loop-closing corrections.
#[derive(Default)]
pub(super) struct FieldPlan {
    pub(super) known: Vec<Known>,
    /// `known` as runs (built by `Plan::new`).
    pub(super) runs: Vec<Run>,
    /// Extended entries: (dst, range of `terms`): dst := Σ weight * src, applied after
    /// `known` (the terms read measured entries only).
    pub(super) copies: Vec<(u32, std::ops::Range<u32>)>,
    pub(super) terms: Vec<Term>,
    /// For each loop (row of x-slopes, column of y-slopes: a whole line of the torus): the
    /// line and the entries that take the correction (each gets -line sum / receivers.len()).
    pub(super) loops: Vec<(u32, Vec<u32>)>,
    /// The loops are columns of the torus (y-slopes), not rows.
    pub(super) column_loops: bool,
}

impl FieldPlan {
    /// dst := Σ terms.
    fn extend(&mut self, dst: u32, terms: impl IntoIterator<Item = Term>) {
        let start = self.terms.len() as u32;
        self.terms.extend(terms);
        self.copies.push((dst, start..self.terms.len() as u32));
    }

    /// dst := src of the same field.
    fn copy(&mut self, dst: u32, src: u32) {
        self.extend(dst, [Term { src, other: false, weight: 1.0 }]);
    }
}

pub(super) struct Plan {
    pub(super) x: FieldPlan,
    pub(super) y: FieldPlan,
    /// The measured slopes of both fields as segments that cover the torus in memory order,
    /// when every measured slope keeps its sign and no entry is measured twice (all but
    /// `Mirror`). One pass writes whole complex entries, x and y side by side; laying the fields one
    /// after the other into a zeroed buffer wrote every entry three times (zero, real part,
    /// imaginary part), 12-14 % of a periodic frame at N = 64.
    pub(super) segments: Option<Vec<Segment>>,
}

/// `len` torus entries in a row from x-slopes `x..` and y-slopes `y..` (`NONE`: not
/// measured there).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(super) struct Segment {
    pub(super) len: u32,
    pub(super) x: u32,
    pub(super) y: u32,
}

pub(super) const NONE: u32 = u32::MAX;

impl Plan {
    /// The plan of fields x and y on a torus of `p` x `p` entries.
    fn new(mut x: FieldPlan, mut y: FieldPlan, p: usize) -> Result<Plan> {
        x.runs = runs(&x.known)?;
        y.runs = runs(&y.known)?;
        let segments = segments(&x, &y, p)?;
        Ok(Plan { x, y, segments })
    }
}

/// The segments of `Plan::segments`: each entry's x and y source (or `NONE`), then runs of
/// entries whose sources both continue by one (or both stay `NONE`), cut at row ends.
fn segments(x: &FieldPlan, y: &FieldPlan, p: usize) -> Result<Option<Vec<Segment>>> {
    if x.known.iter().chain(&y.known).any(|k| k.sign != 1.0) {
        return Ok(None);
    }
    let mut source = [try_filled(p * p, NONE, PLAN)?, try_filled(p * p, NONE, PLAN)?];
    for (field, src) in [x, y].into_iter().zip(source.iter_mut()) {
        for k in &field.known {
            if src[k.dst as usize] != NONE {
                return Ok(None);
            }
            src[k.dst as usize] = k.src;
        }
    }
    let mut out: Vec<Segment> = Vec::new();
    for (i, (&xs, &ys)) in source[0].iter().zip(&source[1]).enumerate() {
        let extends = match out.last() {
            Some(last) if i % p != 0 => {
                let end = |start: u32| if start == NONE { NONE } else { start + last.len };
                end(last.x) == xs && end(last.y) == ys
            }
            _ => false,
        };
        if extends {
            out.last_mut().expect("a segment").len += 1;
        } else {
            try_reserve(&mut out, 1, PLAN)?;
            out.push(Segment { len: 1, x: xs, y: ys });
        }
    }
    Ok(Some(out))
}

/// What a plan's allocations are called when the system refuses one.
pub(super) const PLAN: &str = "the Fourier slope plan";

/// Full periodic input (N, N): every torus slope measured.
pub(super) fn full_periodic_plan(n: usize) -> Result<Plan> {
    let field = || -> Result<FieldPlan> {
        let known = try_collect((0..n * n).map(|k| Known { src: k as u32, dst: k as u32, sign: 1.0 }), PLAN)?;
        Ok(FieldPlan { known, ..Default::default() })
    };
    Plan::new(field()?, field()?, n)
}

/// P = N torus. Measured slopes (the geometry's valid ones; Southwell+Hudgin model: the
/// valid edges of the averaged slopes) sit at the torus index of their (row, col); with
/// `extend`, the extension method fills the rest.
pub(super) fn torus_plan(g: &Geometry, model: Model, extend: bool) -> Result<Plan> {
    let n = g.n();
    let ((_, xc), (_, yc)) = match (g.kind(), model) {
        (Kind::Southwell, Model::Hudgin) => ((n, n - 1), (n - 1, n)),
        _ => g.slope_shapes(),
    };
    let (xs, ys) = match (g.kind(), model) {
        (Kind::Southwell, Model::Hudgin) => g.edge_points(),
        _ => (g.sx_points(), g.sy_points()),
    };
    let known = |pts: &[u32], cols: usize| -> Result<Vec<Known>> {
        let to_torus =
            |&k: &u32| Known { src: k, dst: ((k as usize / cols) * n + k as usize % cols) as u32, sign: 1.0 };
        try_collect(pts.iter().map(to_torus), PLAN)
    };
    let mut x = FieldPlan { known: known(xs, xc)?, ..Default::default() };
    let mut y = FieldPlan { known: known(ys, yc)?, ..Default::default() };
    let measured = |field: &FieldPlan| -> Result<Vec<bool>> {
        let mut m = try_filled(n * n, false, PLAN)?;
        field.known.iter().for_each(|k| m[k.dst as usize] = true);
        Ok(m)
    };
    let (mx, my) = (measured(&x)?, measured(&y)?);
    let fried = model == Model::Fried;
    extension_fill(&mut x, n, false, extend, &mx, fried.then_some(&my[..]))?;
    extension_fill(&mut y, n, true, extend, &my, fried.then_some(&mx[..]))?;
    Plan::new(x, y, n)
}

/// The extension method on one field of an n x n torus (see the module notes). For
/// x-slopes (`transposed` false) loops are rows and the extension runs along columns; for
/// y-slopes the other way round. `measured` marks this field's measured entries; `cross`,
/// for Fried, the other field's, whose differences along a line turn a cell average into
/// the boundary row's own difference.
fn extension_fill(
    field: &mut FieldPlan,
    n: usize,
    transposed: bool,
    extend: bool,
    measured: &[bool],
    cross: Option<&[bool]>,
) -> Result<()> {
    // idx(line, along): torus index of entry `along` of loop `line`.
    let idx = |line: usize, along: usize| (if transposed { along * n + line } else { line * n + along }) as u32;
    let unmeasured = measured.iter().filter(|&&m| !m).count();
    if !extend {
        return Ok(());
    }
    // Room for every extended entry (a Fried one has up to two sources of three terms).
    try_reserve(&mut field.copies, unmeasured, PLAN)?;
    try_reserve(&mut field.terms, unmeasured * if cross.is_some() { 6 } else { 1 }, PLAN)?;
    try_reserve(&mut field.loops, n, PLAN)?;
    // Extension across loops: entry (line, along) takes the nearest measured entry of the
    // same `along` on the other lines (around the torus; both when equally near).
    let mut gap = try_filled(n * n, false, PLAN)?;
    for along in 0..n {
        let have: Vec<usize> = (0..n).filter(|&line| measured[idx(line, along) as usize]).collect();
        for line in 0..n {
            let d = idx(line, along);
            if measured[d as usize] {
                continue;
            }
            let Some(cross) = cross else {
                // Hudgin-like: a plain copy of the nearest measured entry of the column.
                match have.iter().min_by_key(|&&l| (l as isize - line as isize).unsigned_abs()) {
                    Some(&l) => field.copy(d, idx(l, along)),
                    None => gap[d as usize] = true,
                }
                continue;
            };
            // Fried: the nearest measured lines around the torus (both when equally near),
            // each with +1 if `line` lies after it, -1 if before.
            let after = |l: usize| (line + n - l) % n;
            let before = |l: usize| (l + n - line) % n;
            let Some(near) = have.iter().map(|&l| after(l).min(before(l))).min() else {
                gap[d as usize] = true;
                continue;
            };
            let mut sources: Vec<(usize, f64)> = Vec::new();
            for &l in &have {
                if after(l) == near {
                    sources.push((l, 1.0));
                } else if before(l) == near {
                    sources.push((l, -1.0));
                }
            }
            let w = 1.0 / sources.len() as f64;
            let mut terms = Vec::new();
            for &(l, side) in &sources {
                terms.push(Term { src: idx(l, along), other: false, weight: w });
                // ± half the other field's difference along `along`, on line l.
                let neighbour = |a: Option<usize>| a.filter(|&a| a < n && cross[idx(l, a) as usize]);
                let (lo, hi) = (neighbour(along.checked_sub(1)), neighbour(Some(along + 1)));
                let (scale, a, b) = match (lo, hi) {
                    (Some(lo), Some(hi)) => (0.5, lo, hi),
                    (None, Some(hi)) if cross[idx(l, along) as usize] => (1.0, along, hi),
                    (Some(lo), None) if cross[idx(l, along) as usize] => (1.0, lo, along),
                    _ => continue,
                };
                let half = 0.5 * side * w * scale;
                terms.push(Term { src: idx(l, b), other: true, weight: half });
                terms.push(Term { src: idx(l, a), other: true, weight: -half });
            }
            field.extend(d, terms);
        }
    }
    field.column_loops = transposed;
    for line in 0..n {
        let members = || (0..n).map(|a| idx(line, a));
        let gaps: Vec<u32> = members().filter(|&k| gap[k as usize]).collect();
        let receivers = if gaps.is_empty() { members().filter(|&k| !measured[k as usize]).collect() } else { gaps };
        if !receivers.is_empty() {
            field.loops.push((line as u32, receivers));
        }
    }
    Ok(())
}

/// P = 2N torus holding the even extension of the phase. Hudgin (and Southwell through its
/// averaged edges): edge differences mirror with a sign flip along their own direction;
/// the seam differences are zero. Fried: cells mirror likewise; the seam cells' slope
/// across the seam is zero and the one along it is copied from the adjacent cell.
pub(super) fn mirror_plan(g: &Geometry) -> Result<Plan> {
    let n = g.n();
    let p = 2 * n;
    let at = |r: usize, c: usize| (r * p + c) as u32;
    let mut x = FieldPlan::default();
    let mut y = FieldPlan::default();
    // Four mirrored copies of every slope, and (Fried) the seam copies.
    for f in [&mut x, &mut y] {
        try_reserve(&mut f.known, 4 * n * n, PLAN)?;
        try_reserve(&mut f.copies, 2 * p, PLAN)?;
        try_reserve(&mut f.terms, 2 * p, PLAN)?;
    }
    // (r, c) of an input field with `cols` columns.
    let push = |f: &mut FieldPlan, r: usize, c: usize, cols: usize, dst: u32, sign: f64| {
        f.known.push(Known { src: (r * cols + c) as u32, dst, sign })
    };
    match g.kind() {
        Kind::Fried => {
            let m = n - 1; // cells per side
            // One image at a time: consecutive cells then make runs of a whole row.
            for image in 0..4 {
                for r in 0..m {
                    for c in 0..m {
                        let (rr, cc) = (p - 2 - r, p - 2 - c);
                        let (dr, dc, sxs, sys) =
                            [(r, c, 1.0, 1.0), (r, cc, -1.0, 1.0), (rr, c, 1.0, -1.0), (rr, cc, -1.0, -1.0)][image];
                        push(&mut x, r, c, m, at(dr, dc), sxs);
                        push(&mut y, r, c, m, at(dr, dc), sys);
                    }
                }
            }
            // Seams: column seams n-1 and p-1 (sx = 0, sy copied from the neighbour cell
            // column), row seams likewise; corner seam cells stay zero.
            let seam = |k: usize| k == n - 1 || k == p - 1;
            let neighbour = |k: usize| if k == n - 1 { n - 2 } else { 0 };
            for r in 0..p {
                for c in 0..p {
                    match (seam(r), seam(c)) {
                        (false, true) => y.copy(at(r, c), at(r, neighbour(c))),
                        (true, false) => x.copy(at(r, c), at(neighbour(r), c)),
                        _ => {}
                    }
                }
            }
        }
        Kind::Hudgin | Kind::Southwell => {
            // x-edges (N, N-1) and y-edges (N-1, N) of the (averaged, for Southwell) slopes,
            // one image at a time (runs of a whole row; interleaving the four images made
            // every run one slope long, 40 % of a mirror frame's time at N = 64).
            for image in 0..4 {
                for r in 0..n {
                    for c in 0..n - 1 {
                        let (rr, cc) = (p - 1 - r, p - 2 - c);
                        let (dr, dc, sign) = [(r, c, 1.0), (r, cc, -1.0), (rr, c, 1.0), (rr, cc, -1.0)][image];
                        push(&mut x, r, c, n - 1, at(dr, dc), sign);
                    }
                }
                for r in 0..n - 1 {
                    for c in 0..n {
                        let (rr, cc) = (p - 2 - r, p - 1 - c);
                        let (dr, dc, sign) = [(r, c, 1.0), (rr, c, -1.0), (r, cc, 1.0), (rr, cc, -1.0)][image];
                        push(&mut y, r, c, n, at(dr, dc), sign);
                    }
                }
            }
        }
    }
    Plan::new(x, y, p)
}
