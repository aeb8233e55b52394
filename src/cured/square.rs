//! CuReD on the whole square (no mask: every domain full, one piece each, Fried's unseen
//! modes piston and waffle): the chains of a full domain (chains.rs, step 2) in closed form, the domains
//! written straight into the output, no index lists. Same result as the general path (to
//! rounding; tested against it), a third of its passes over the points.
//!
//! A domain of rows x cols points. With H⁰ the rows' cumulative sums of the x-differences
//! (H⁰(r, 0) = 0) and V⁰ the columns' of the y-differences (V⁰(0, c) = 0), the chains
//! place row r at H⁰(r, ·) + o_r and column c at V⁰(·, c) + q_c, each from the mean over
//! the previous line, and those conditions telescope into sums the passes already make:
//!   o_0 = 0,  o_r = o_{r-1} + [ΣH⁰(r-1, ·) + Σdy(r-1, ·) - ΣH⁰(r, ·)] / cols,
//!   q_0 = 0,  q_c = q_{c-1} + [ΣV⁰(·, c-1) + Σdx(·, c-1) - ΣV⁰(·, c)] / rows;
//! the vertical result is shifted by s = mean(H⁰ + o - V⁰ - q) and the two averaged:
//!   φ(r, c) = ½ [H⁰ + V⁰](r, c) + ½ o_r + ½ (q_c + s).
//! Since Σdy(r-1, ·) = ΣV⁰(r, ·) - ΣV⁰(r-1, ·) and Σdx(·, c-1) = ΣH⁰(·, c) - ΣH⁰(·, c-1),
//! with G = H⁰ - V⁰ the offsets are o_r = [ΣG(0, ·) - ΣG(r, ·)] / cols and
//! q_c = [ΣG(·, c) - ΣG(·, 0)] / rows: only the row and column sums of H⁰ and V⁰ are
//! needed. So one pass builds H⁰ with its sums, a second adds V⁰ with its sums, a third
//! makes φ (the band's differences are formed once per domain row, whole rows at a time).
//!
//! The domains' pistons x. A point p in the k_p domains S_p (2 on a domain boundary, 4 at
//! a corner) gives the pairs of S_p; domain A's right-hand side in the normal equations is
//! Σ over its shared points of Σ_{B ∈ S_p, B ≠ A} (φ_B(p) - φ_A(p)). Along an edge that is
//! (the neighbour's sum over the edge) - (A's own), and at a corner the diagonal neighbour's
//! value - A's: so each domain keeps its four edge sums and four corner values.
//!
//! The output. φ(p) = Σ_{B ∋ p} (φ_B(p) + x_B) / k_p: the domains write their φ into the
//! output, adding where a point is already written (so a shared point holds Σ_B φ_B(p)), and
//! a last pass adds the pistons and divides by k_p. Piston and waffle are the means of the
//! two checkerboard classes; a class's sum is Σ_B [Σ_{p ∈ B, class} φ_B(p) / k_p + x_B
//! Σ_{p ∈ B, class} 1 / k_p]: the first sum each domain keeps, the second is fixed
//! (`weights`), so the last pass also subtracts them.
//!
//! Each domain row (band) writes only the output rows it owns (all but its first, which
//! band b - 1 owns; band 0 all of its own) and its first row into its row of `side`, added
//! after all bands; so the bands of one frame can be pulled by two threads in any order
//! (`split`), then the last pass likewise, and the result does not depend on it.

use crate::core::par;
use crate::core::pool::Pool;
use crate::core::reconstructor::Value;
use crate::cured::coarse::Coarse;
use crate::geometry::Geometry;
use crate::geometry::null_space::NullSpace;
use faer::dyn_stack::MemBuffer;

pub(super) struct Square {
    n: usize,
    pitch: f64,
    /// Lenslets per domain side (the columns from one domain to the next).
    domain: usize,
    /// Per band (a row of domains, or a column: the square's are the same): its first
    /// point and its points (domain + 1; fewer in the last).
    bands: Vec<(usize, usize)>,
    /// Per band, per point in it: 1 / k along this axis (½ where the next or previous band
    /// shares it, else 1).
    inv_k: Vec<Vec<f64>>,
    /// Σ 1 / k_p over each domain's points of either class ((row + column) even, odd).
    weights: Vec<[f64; 2]>,
    /// The null-space group of each class, and 1 / its size.
    group: [usize; 2],
    inv_size: [f64; 2],
}

/// Domains of a band solved side by side, one per lane: the chains' sums run along the
/// lines, so within one domain every step waits on the last; across domains they do not.
pub(super) const LANES: usize = 4;

/// `solve_lanes`' buffers for L domains: per point, per row and per column, [f64; L] each.
pub(super) struct Lanes<const L: usize> {
    pub(super) t: Vec<[f64; L]>,
    v: Vec<[f64; L]>,
    h_row: Vec<[f64; L]>,
    v_row: Vec<[f64; L]>,
    h_col: Vec<[f64; L]>,
    v_col: Vec<[f64; L]>,
}

impl<const L: usize> Default for Lanes<L> {
    fn default() -> Self {
        Lanes {
            t: Vec::new(),
            v: Vec::new(),
            h_row: Vec::new(),
            v_row: Vec::new(),
            h_col: Vec::new(),
            v_col: Vec::new(),
        }
    }
}

/// One thread's buffers for the domains.
#[derive(Default)]
struct Local {
    four: Lanes<LANES>,
    one: Lanes<1>,
    /// The band's differences.
    dx: Vec<f64>,
    dy: Vec<f64>,
    /// `finish`'s per-column vectors (inner rows, the shared row) and whether made.
    scale: Vec<f64>,
    offset: Vec<f64>,
    made: [bool; 3],
}

/// What a domain keeps for the pistons and the unseen modes.
#[derive(Clone, Copy, Default)]
struct Kept {
    /// Σφ over the top, bottom, left and right edges; φ at the top-left, top-right,
    /// bottom-left and bottom-right corners.
    edges: [f64; 4],
    corners: [f64; 4],
    /// Σ φ / k_p over either class.
    class: [f64; 2],
}

/// One frame's buffers.
#[derive(Default)]
pub(super) struct SquareWork {
    /// One per thread working on the frame.
    locals: Pool<Local>,
    kept: Vec<Kept>,
    /// Each band's first row (row b for band b; row 0 unused).
    side: Vec<f64>,
    rhs: Vec<f64>,
    pistons: Vec<f64>,
}

impl Square {
    /// The square path, when `g` (Fried) has no mask and its unseen modes are the two
    /// checkerboard classes in row-major order; None otherwise.
    pub(super) fn new(g: &Geometry, domain: usize, null_space: &NullSpace) -> Option<Square> {
        let n = g.n();
        let m = n - 1;
        let row_major = g.phase_points().iter().enumerate().all(|(i, &p)| p as usize == i);
        if g.is_masked() || !row_major || g.sx_points().len() != m * m || null_space.groups() != 2 {
            return None;
        }
        let group = [null_space.label(0), null_space.label(1)];
        let classes_are_groups = (0..n * n).all(|p| null_space.label(p) == group[(p / n + p % n) % 2]);
        if group[0] == group[1] || !classes_are_groups {
            return None;
        }
        let per_side = m.div_ceil(domain);
        let bands: Vec<(usize, usize)> =
            (0..per_side).map(|b| (b * domain, (b * domain + domain).min(m) - b * domain + 1)).collect();
        let inv_k: Vec<Vec<f64>> = (0..per_side)
            .map(|b| {
                let len = bands[b].1;
                (0..len)
                    .map(|i| if (i == 0 && b > 0) || (i + 1 == len && b + 1 < per_side) { 0.5 } else { 1.0 })
                    .collect()
            })
            .collect();
        let mut weights = vec![[0.0; 2]; per_side * per_side];
        for bi in 0..per_side {
            for bj in 0..per_side {
                let ((r0, rows), (c0, cols)) = (bands[bi], bands[bj]);
                for r in 0..rows {
                    for c in 0..cols {
                        weights[bi * per_side + bj][(r0 + r + c0 + c) % 2] += inv_k[bi][r] * inv_k[bj][c];
                    }
                }
            }
        }
        let inv_size = [null_space.weight(group[0]), null_space.weight(group[1])];
        Some(Square { n, pitch: g.pitch(), domain, bands, inv_k, weights, group, inv_size })
    }

    fn per_side(&self) -> usize {
        self.bands.len()
    }

    /// One frame from the flat slopes `fx`, `fy` ((N-1)², row-major, either precision)
    /// into `out` (N², the unseen modes removed) and `means` (the groups' means that came
    /// off: non-finite iff a slope is). `split`: over two threads.
    #[allow(clippy::too_many_arguments)]
    pub(super) fn frame<V: Value>(
        &self,
        fx: &[V],
        fy: &[V],
        coarse: Option<&Coarse>,
        out: &mut [f64],
        work: &mut SquareWork,
        stack: &mut MemBuffer,
        means: &mut Vec<f64>,
        split: bool,
    ) {
        let (n, ps, domain) = (self.n, self.per_side(), self.domain);
        let threads = if split && ps >= 2 { 2 } else { 1 };
        let SquareWork { locals, kept, side, rhs, pistons } = work;
        kept.resize(ps * ps, Kept::default());
        side.resize(ps * n, 0.0);
        // The domain rows (bands) one item each, pulled by the threads in turn (a worker that
        // wakes late takes fewer). Band b owns its rows after the first (band 0 all of
        // its own); its first row, band b - 1's last, goes to its row of `side`, added after.
        {
            let (first, rest) = out.split_at_mut((domain + 1).min(n) * n);
            let owned = std::iter::once(first).chain(rest.chunks_mut(domain * n));
            let items = owned.zip(side.chunks_exact_mut(n)).zip(kept.chunks_exact_mut(ps)).enumerate();
            let _ = par::for_each(items, threads, par::NEVER, |(bi, ((out, side), kept))| {
                locals.with(Local::default, |local| self.band(fx, fy, bi, out, side, local, kept));
                Ok(())
            });
        }
        for bi in 1..ps {
            let row = self.bands[bi].0;
            out[row * n..][..n].iter_mut().zip(&side[bi * n..][..n]).for_each(|(o, &s)| *o += s);
        }
        // The pistons.
        pistons.clear();
        pistons.resize(ps * ps, 0.0);
        if let Some(coarse) = coarse {
            rhs.clear();
            rhs.resize(coarse.n_free, 0.0);
            for bi in 0..ps {
                for bj in 0..ps {
                    let p = coarse.position[bi * ps + bj];
                    if p != usize::MAX {
                        rhs[p] = self.right_hand_side(kept, bi, bj);
                    }
                }
            }
            coarse.solve(rhs, stack);
            for (x, &p) in pistons.iter_mut().zip(&coarse.position) {
                if p != usize::MAX {
                    *x = rhs[p];
                }
            }
        }
        // The unseen modes' means.
        let mut class = [0.0; 2];
        for ((k, w), &x) in kept.iter().zip(&self.weights).zip(pistons.iter()) {
            class[0] += k.class[0] + x * w[0];
            class[1] += k.class[1] + x * w[1];
        }
        means.clear();
        means.resize(2, 0.0);
        means[self.group[0]] = class[0] * self.inv_size[0];
        means[self.group[1]] = class[1] * self.inv_size[1];
        if means.iter().any(|v| !v.is_finite()) {
            return; // a non-finite slope: the caller names it
        }
        let by_class = [means[self.group[0]], means[self.group[1]]];
        let pistons = &*pistons;
        let (first, rest) = out.split_at_mut((domain + 1).min(n) * n);
        let owned = std::iter::once(first).chain(rest.chunks_mut(domain * n));
        // (Neither loop can fail: no stop is asked and every item returns Ok.)
        let _ = par::for_each(owned.enumerate(), threads, par::NEVER, |(bi, out)| {
            locals.with(Local::default, |local| self.finish(bi, out, pistons, by_class, local));
            Ok(())
        });
    }

    /// Domain A's right-hand side: over its edges, the neighbour's sum less its own; over
    /// its corners shared by four domains, the diagonal neighbour's value less its own.
    fn right_hand_side(&self, kept: &[Kept], bi: usize, bj: usize) -> f64 {
        let ps = self.per_side();
        let at = |i: usize, j: usize| &kept[i * ps + j];
        let a = at(bi, bj);
        let (up, down, left, right) = (bi > 0, bi + 1 < ps, bj > 0, bj + 1 < ps);
        let mut sum = 0.0;
        // Edges: top, bottom, left, right; the neighbour's matching edge is the opposite one.
        if up {
            sum += at(bi - 1, bj).edges[1] - a.edges[0];
        }
        if down {
            sum += at(bi + 1, bj).edges[0] - a.edges[1];
        }
        if left {
            sum += at(bi, bj - 1).edges[3] - a.edges[2];
        }
        if right {
            sum += at(bi, bj + 1).edges[2] - a.edges[3];
        }
        // Corners: top-left, top-right, bottom-left, bottom-right; the diagonal
        // neighbour's matching corner is the opposite one.
        if up && left {
            sum += at(bi - 1, bj - 1).corners[3] - a.corners[0];
        }
        if up && right {
            sum += at(bi - 1, bj + 1).corners[2] - a.corners[1];
        }
        if down && left {
            sum += at(bi + 1, bj - 1).corners[1] - a.corners[2];
        }
        if down && right {
            sum += at(bi + 1, bj + 1).corners[0] - a.corners[3];
        }
        sum
    }

    /// One band's domains, `LANES` at a time where they have the same size (all but
    /// perhaps the last), the rest one by one.
    #[allow(clippy::too_many_arguments)]
    fn band<V: Value>(
        &self,
        fx: &[V],
        fy: &[V],
        bi: usize,
        out: &mut [f64],
        side: &mut [f64],
        local: &mut Local,
        kept: &mut [Kept],
    ) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, the one feature this copy was compiled for.
            return unsafe { self.band_avx2(fx, fy, bi, out, side, local, kept) };
        }
        self.band_any(fx, fy, bi, out, side, local, kept)
    }

    /// `band` compiled for AVX2 (the same operations in the same order).
    /// (Its signature repeats `band`'s: a `target_feature` function must be its own item;
    /// declared boilerplate, the body is the one `band_any`.)
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[allow(clippy::too_many_arguments)]
    fn band_avx2<V: Value>(
        &self,
        fx: &[V],
        fy: &[V],
        bi: usize,
        out: &mut [f64],
        side: &mut [f64],
        local: &mut Local,
        kept: &mut [Kept],
    ) {
        self.band_any(fx, fy, bi, out, side, local, kept)
    }

    /// Band `bi`'s domains: `out` holds the rows it owns, `side` its first row if it
    /// does not own it.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    fn band_any<V: Value>(
        &self,
        fx: &[V],
        fy: &[V],
        bi: usize,
        out: &mut [f64],
        side: &mut [f64],
        local: &mut Local,
        kept: &mut [Kept],
    ) {
        let (n, m, ps) = (self.n, self.n - 1, self.per_side());
        let (r0, rows) = self.bands[bi];
        let Local { dx, dy, .. } = local;
        dx.resize(rows * m, 0.0);
        dy.resize((rows - 1) * n, 0.0);
        difference_rows(fx, fy, n, self.pitch, r0, dx, dy);
        // Domains of the full size LANES at a time (the last group overlapping the one
        // before when fewer are left: recomputed, written once), then any smaller last one.
        let full = self.bands[0].1;
        let same_size = self.bands.iter().take_while(|b| b.1 == full).count();
        let mut bj = 0;
        while bj < same_size {
            if same_size >= LANES {
                let first = bj.min(same_size - LANES);
                solve_lanes(n, self.domain, rows, self.bands[first], &local.dx, &local.dy, &mut local.four);
                write_lanes(self, &local.four, bi, first, bj - first.., out, side, kept);
                bj = first + LANES;
            } else {
                solve_lanes(n, self.domain, rows, self.bands[bj], &local.dx, &local.dy, &mut local.one);
                write_lanes(self, &local.one, bi, bj, 0.., out, side, kept);
                bj += 1;
            }
        }
        if same_size < ps {
            solve_lanes(n, self.domain, rows, self.bands[ps - 1], &local.dx, &local.dy, &mut local.one);
            write_lanes(self, &local.one, bi, ps - 1, 0.., out, side, kept);
        }
    }

    /// The last pass over the rows band `bi` owns (`out`, as in `band`): pistons added,
    /// shared points divided by their count, the classes' means (`by_class`) subtracted,
    /// as out = out s + b with per-column vectors s and b made once per kind of row (the
    /// band's inner rows of either parity, and the row it shares with the next band).
    fn finish(&self, bi: usize, out: &mut [f64], pistons: &[f64], by_class: [f64; 2], local: &mut Local) {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, the one feature this copy was compiled for.
            return unsafe { self.finish_avx2(bi, out, pistons, by_class, local) };
        }
        self.finish_any(bi, out, pistons, by_class, local)
    }

    /// `finish` compiled for AVX2 (the same operations in the same order).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn finish_avx2(&self, bi: usize, out: &mut [f64], pistons: &[f64], by_class: [f64; 2], local: &mut Local) {
        self.finish_any(bi, out, pistons, by_class, local)
    }

    #[inline(always)]
    fn finish_any(&self, bi: usize, out: &mut [f64], pistons: &[f64], by_class: [f64; 2], local: &mut Local) {
        let (n, ps) = (self.n, self.per_side());
        let (r0, rows) = self.bands[bi];
        let first_owned = if bi == 0 { r0 } else { r0 + 1 };
        let Local { scale, offset, made, .. } = local;
        scale.resize(2 * n, 0.0);
        offset.resize(3 * n, 0.0);
        *made = [false; 3];
        for (k, out_row) in out.chunks_exact_mut(n).enumerate() {
            let row = first_owned + k;
            let shared = bi + 1 < ps && row == r0 + rows - 1;
            // Kind of row: 0, 1 inner (by parity), 2 shared with band bi + 1.
            let kind = if shared { 2 } else { row % 2 };
            if !made[kind] {
                let x = |bj: usize| {
                    let p = pistons[bi * ps + bj];
                    if shared { p + pistons[(bi + 1) * ps + bj] } else { p }
                };
                let inv_kr = if shared { 0.5 } else { 1.0 };
                let s = &mut scale[usize::from(shared) * n..][..n];
                let b = &mut offset[kind * n..][..n];
                let mean = [by_class[row % 2], by_class[(row + 1) % 2]];
                let mut before = 0.0;
                for bj in 0..ps {
                    let (c0, cols) = self.bands[bj];
                    let xb = x(bj);
                    if bj > 0 {
                        s[c0] = 0.5 * inv_kr;
                        b[c0] = (before + xb) * s[c0] - mean[c0 % 2];
                    }
                    before = xb;
                    let start = c0 + usize::from(bj > 0);
                    let end = c0 + cols - usize::from(bj + 1 < ps);
                    for c in start..end {
                        s[c] = inv_kr;
                        b[c] = xb * inv_kr - mean[c % 2];
                    }
                }
                made[kind] = true;
            }
            let s = &scale[usize::from(shared) * n..][..n];
            let b = &offset[kind * n..][..n];
            out_row.iter_mut().zip(s.iter().zip(b)).for_each(|(o, (&s, &b))| *o = *o * s + b);
        }
    }
}

/// The point differences of `dx.len() / (N-1)` point rows from `first` on (x-differences,
/// N-1 per row, into `dx`) and of the lenslet rows between them (y-differences, N per row,
/// into `dy`), from the flat slopes of an N x N grid with lenslet pitch `h`. The
/// x-difference of points (row, c)-(row, c+1) is the mean of the lenslets above and below it
/// (the one beside it on the square's top and bottom rows); the y-difference of
/// (k, col)-(k+1, col) that of the lenslets left and right (the one beside it on the left
/// and right columns). A mask's edges are left to the caller.
pub(super) fn difference_rows<V: Value>(
    fx: &[V],
    fy: &[V],
    n: usize,
    h: f64,
    first: usize,
    dx: &mut [f64],
    dy: &mut [f64],
) {
    let m = n - 1;
    let half_h = 0.5 * h;
    for (r, dx) in dx.chunks_exact_mut(m).enumerate() {
        let row = first + r;
        let above = &fx[(row.max(1) - 1) * m..][..m];
        let below = &fx[row.min(m - 1) * m..][..m];
        dx.iter_mut().zip(above.iter().zip(below)).for_each(|(d, (&a, &b))| *d = half_h * (a.f() + b.f()));
    }
    for (r, dy) in dy.chunks_exact_mut(n).enumerate() {
        let lenslets = &fy[(first + r) * m..][..m];
        dy[0] = half_h * (lenslets[0].f() + lenslets[0].f());
        dy[m] = half_h * (lenslets[m - 1].f() + lenslets[m - 1].f());
        dy[1..m].iter_mut().zip(lenslets.windows(2)).for_each(|(d, w)| *d = half_h * (w[0].f() + w[1].f()));
    }
}

/// L full domains of rows x cols points, one band's, from point column c0 on, `stride`
/// columns apart, solved side by side: φ into `s.t` (row-major, lane j the j-th domain;
/// see the module notes for the sums), from the band's differences `dx` (rows x (N-1))
/// and `dy` ((rows-1) x N) on an N x N grid.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(super) fn solve_lanes<const L: usize>(
    n: usize,
    stride: usize,
    rows: usize,
    (c0, cols): (usize, usize),
    dx: &[f64],
    dy: &[f64],
    s: &mut Lanes<L>,
) {
    let m = n - 1;
    let zero = [0.0; L];
    let zeros = |b: &mut Vec<[f64; L]>, len: usize| {
        b.clear();
        b.resize(len, zero);
    };
    s.t.resize(rows * cols, zero);
    zeros(&mut s.h_col, cols);
    zeros(&mut s.v_col, cols);
    zeros(&mut s.v, cols);
    s.h_row.resize(rows, zero);
    zeros(&mut s.v_row, rows);
    // Lane j's part of a row: `len` values from column c0 + j stride. The lanes' values
    // are gathered into local arrays first so that the arithmetic is on whole [f64; L]
    // (which the compiler turns into SIMD).
    fn lanes<const L: usize>(row: &[f64], first: usize, stride: usize, len: usize) -> [&[f64]; L] {
        std::array::from_fn(|j| &row[first + j * stride..][..len])
    }
    // H⁰ and its row and column sums.
    for r in 0..rows {
        let dx: [&[f64]; L] = lanes(&dx[r * m..][..m], c0, stride, cols - 1);
        let t = &mut s.t[r * cols..][..cols];
        t[0] = zero;
        let (mut x, mut sum) = (zero, zero);
        for (c, (t, h_col)) in t[1..].iter_mut().zip(&mut s.h_col[1..]).enumerate() {
            x = add(x, std::array::from_fn(|j| dx[j][c]));
            sum = add(sum, x);
            *h_col = add(*h_col, x);
            *t = x;
        }
        s.h_row[r] = sum;
    }
    // + V⁰ and its sums.
    for r in 1..rows {
        let dy: [&[f64]; L] = lanes(&dy[(r - 1) * n..][..n], c0, stride, cols);
        let t = &mut s.t[r * cols..][..cols];
        let mut sum = zero;
        for (c, ((t, v), v_col)) in t.iter_mut().zip(&mut s.v).zip(&mut s.v_col).enumerate() {
            let vc = add(*v, std::array::from_fn(|j| dy[j][c]));
            *v = vc;
            *v_col = add(*v_col, vc);
            sum = add(sum, vc);
            *t = add(*t, vc);
        }
        s.v_row[r] = sum;
    }
    // With G = H⁰ - V⁰: o_r = (ΣG(0, ·) - ΣG(r, ·)) / cols, q_c = (ΣG(·, c) - ΣG(·, 0)) /
    // rows, s = [ΣG + cols Σo - rows Σq] / (rows cols); φ = ½ t + ½ o_r + ½ (q_c + s).
    let (rows_f, cols_f) = (rows as f64, cols as f64);
    let g_row0: [f64; L] = std::array::from_fn(|j| s.h_row[0][j] - s.v_row[0][j]);
    let g_col0: [f64; L] = std::array::from_fn(|j| s.h_col[0][j] - s.v_col[0][j]);
    let (mut g_total, mut o_total, mut q_total) = (zero, zero, zero);
    for (h, v) in s.h_row.iter_mut().zip(&s.v_row) {
        for j in 0..L {
            let g = h[j] - v[j];
            g_total[j] += g;
            h[j] = (g_row0[j] - g) / cols_f; // o_r
            o_total[j] += h[j];
        }
    }
    for (h, v) in s.h_col.iter_mut().zip(&s.v_col) {
        for j in 0..L {
            h[j] = (h[j] - v[j] - g_col0[j]) / rows_f; // q_c
            q_total[j] += h[j];
        }
    }
    let shift: [f64; L] =
        std::array::from_fn(|j| (g_total[j] + cols_f * o_total[j] - rows_f * q_total[j]) / (rows_f * cols_f));
    for q in s.h_col.iter_mut() {
        *q = add(*q, shift);
    }
    for (t, &o) in s.t.chunks_exact_mut(cols).zip(&s.h_row) {
        for (t, &q) in t.iter_mut().zip(&s.h_col) {
            let sum = add(add(*t, o), q);
            *t = std::array::from_fn(|j| 0.5 * sum[j]);
        }
    }
}

/// Lane-wise a + b: arrays by value, so that the compiler sees no aliasing and keeps
/// them in SIMD registers.
#[inline(always)]
fn add<const L: usize>(a: [f64; L], b: [f64; L]) -> [f64; L] {
    std::array::from_fn(|j| a[j] + b[j])
}

/// Lanes `write` (from `first`) of the domains (bi, bj ..) solved in `s`: φ into `out`
/// (the first domain to reach a point writes it, the others add; `out`'s first row is
/// point row `row0`, the row above it goes to `side`), and each domain's sums into
/// `kept[bj + j]`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn write_lanes<const L: usize>(
    sq: &Square,
    s: &Lanes<L>,
    bi: usize,
    bj: usize,
    write: std::ops::RangeFrom<usize>,
    out: &mut [f64],
    side: &mut [f64],
    kept: &mut [Kept],
) {
    let n = sq.n;
    let stride = sq.domain;
    let ((r0, rows), (c0, cols)) = (sq.bands[bi], sq.bands[bj]);
    let zero = [0.0; L];
    // Per column, each lane's 1 / k along the row (the domains' first and last columns
    // may or may not be shared).
    let inv_kc = |c: usize| -> [f64; L] { std::array::from_fn(|j| sq.inv_k[bj + j][c]) };
    let (inv_first, inv_last) = (inv_kc(0), inv_kc(cols - 1));
    // Σ φ / k by the parities of (r, c); edges and corners as in `Kept`.
    let mut class = [[zero; 2]; 2];
    let (mut left, mut right, mut top, mut bottom) = (zero, zero, zero, zero);
    for (r, phi) in s.t.chunks_exact(cols).enumerate() {
        // Each band writes only its own rows (and `side`): the first domain to reach a
        // point in them is the one on its left or none.
        let target: &mut [f64] = match (r, bi) {
            (0, 1..) => &mut *side,
            (r, 0) => &mut out[r * n..][..n],
            (r, _) => &mut out[(r - 1) * n..][..n],
        };
        let inv_kr = sq.inv_k[bi][r];
        // Lane j's column 0 is lane j - 1's last column: written after it, added to it.
        for j in write.start..L {
            let row = &mut target[c0 + j * stride..][..cols];
            row[0] = if bj + j == 0 { phi[0][j] } else { row[0] + phi[0][j] };
            row[1..].iter_mut().zip(&phi[1..]).for_each(|(o, v)| *o = v[j]);
        }
        // Σ φ / k over the row's even and odd columns (k = 1 but perhaps at either end).
        let mut even: [f64; L] = std::array::from_fn(|j| phi[0][j] * inv_first[j]);
        let mut odd = zero;
        let inner = &phi[1..cols - 1];
        let mut pairs = inner.chunks_exact(2);
        for p in &mut pairs {
            for j in 0..L {
                odd[j] += p[0][j];
                even[j] += p[1][j];
            }
        }
        if let [v] = pairs.remainder() {
            for j in 0..L {
                odd[j] += v[j];
            }
        }
        let end = if cols % 2 == 1 { &mut even } else { &mut odd };
        for j in 0..L {
            end[j] += phi[cols - 1][j] * inv_last[j];
        }
        let sums = [even, odd];
        for j in 0..L {
            class[r % 2][0][j] += sums[0][j] * inv_kr;
            class[r % 2][1][j] += sums[1][j] * inv_kr;
            left[j] += phi[0][j];
            right[j] += phi[cols - 1][j];
        }
        if r == 0 || r + 1 == rows {
            let edge = if r == 0 { &mut top } else { &mut bottom };
            for v in phi {
                for j in 0..L {
                    edge[j] += v[j];
                }
            }
        }
    }
    let last = &s.t[(rows - 1) * cols..];
    for j in write.start..L {
        let k = &mut kept[bj + j];
        k.edges = [top[j], bottom[j], left[j], right[j]];
        k.corners = [s.t[0][j], s.t[cols - 1][j], last[0][j], last[cols - 1][j]];
        k.class = [0.0; 2];
        for (rp, class) in class.iter().enumerate() {
            for (cp, sum) in class.iter().enumerate() {
                k.class[(r0 + rp + c0 + j * stride + cp) % 2] += sum[j];
            }
        }
    }
}
