//! The CuReD reconstructor: domains, their chains and the coarse solve built once; a frame's
//! differences, the domains' chains (or the square's closed form), the pistons and the
//! output (step 4 of the module notes).

use crate::core::error::{Result, WfError, try_filled};
use crate::core::names::Kind;
use crate::core::par::{self, STACK_PARALLEL_MIN, Stop};
use crate::core::pool::Pool;
use crate::core::reconstructor::{FramesMut, Value};
use crate::cured::chains::Domain;
use crate::cured::coarse::Coarse;
use crate::cured::square::{self, LANES, Square, SquareWork};
use crate::geometry::Geometry;
use crate::geometry::null_space::NullSpace;
use faer::Par;
use faer::dyn_stack::MemBuffer;
use ndarray::{ArrayView3, Axis};

/// CuReD without a mask: one frame's domain rows are shared by the threads from this many
/// phase points (N ≈ 182), where the second thread starts to pay (docs/benchmarks.md,
/// "Thread cut-offs").
pub const CURED_SPLIT_MIN_PHASE: usize = 1 << 15;

/// CuReD's domain: lenslets per side (the trade-off in the module notes; measured in docs/benchmarks.md, "CuReD's domain").
pub const DEFAULT_CURED_DOMAIN: usize = 8;

pub struct CuReD {
    geometry: Geometry,
    domain: usize,
    domains: Vec<Domain>,
    /// The known x- and y-differences (x first) that are not the mean of the two lenslets
    /// beside them on the square (clamped on its edges): (d, i0, i1, w) with
    /// d = w (s[i0] + s[i1]) over the flat sx (sy), i1 = i0 for one lenslet inside the mask.
    fixups: Vec<(u32, u32, u32, f64)>,
    /// Node pairs sharing a point: (value index of A, node A, value index of B, node B).
    shared: Vec<(u32, u32, u32, u32)>,
    coarse: Option<Coarse>,
    values_len: usize,
    /// For each valid phase point (A's column order): the value index of each of its
    /// occurrences in the domains.
    occurrences: Vec<u32>,
    occurrence_start: Vec<u32>,
    null_space: NullSpace,
    scratch: Pool<Work>,
    /// Each valid point's first occurrence (value index), and the points in several domains.
    first_occurrence: Vec<u32>,
    shared_points: Vec<u32>,
    /// No mask: the closed-form path of square.rs instead of the chains.
    whole_square: Option<Square>,
}

impl CuReD {
    /// CuReD for a Fried geometry with domains of `domain` x `domain` lenslets (1 ..= N-1).
    pub fn new(g: &Geometry, domain: usize) -> Result<CuReD> {
        if g.kind() != Kind::Fried {
            return Err(WfError::invalid(
                "geometry",
                "a 'fried' geometry (CuReD integrates Fried slopes along the lenslets' corners)",
                format!("'{}'", g.kind().name()),
            ));
        }
        let n = g.n();
        if domain == 0 || domain > n - 1 {
            return Err(WfError::invalid(
                "domain",
                format!("lenslets per domain side from 1 to N - 1 = {}", n - 1),
                domain.to_string(),
            ));
        }
        let mask = g.mask();
        let m = n - 1;
        let mut lit = vec![false; m * m];
        for &k in g.sx_points() {
            lit[k as usize] = true;
        }
        let x_count = n * m;
        // Differences and the lenslets each averages.
        let mut diff_lenslets = try_filled(x_count + m * n, [u32::MAX; 2], "CuReD's differences")?;
        for k in 0..n {
            for i in 0..m {
                if mask[k * n + i] && mask[k * n + i + 1] {
                    let beside = [k.checked_sub(1), (k < m).then_some(k)];
                    let mut slot = 0;
                    for j in beside.into_iter().flatten() {
                        if lit[j * m + i] {
                            diff_lenslets[k * m + i][slot] = (j * m + i) as u32;
                            slot += 1;
                        }
                    }
                }
            }
        }
        for k in 0..m {
            for i in 0..n {
                if mask[k * n + i] && mask[(k + 1) * n + i] {
                    let beside = [i.checked_sub(1), (i < m).then_some(i)];
                    let mut slot = 0;
                    for j in beside.into_iter().flatten() {
                        if lit[k * m + j] {
                            diff_lenslets[x_count + k * n + i][slot] = (k * m + j) as u32;
                            slot += 1;
                        }
                    }
                }
            }
        }
        let known = |d: usize| diff_lenslets[d][0] != u32::MAX;
        // Domains.
        let per_side = m.div_ceil(domain);
        let mut domains = Vec::with_capacity(per_side * per_side);
        let (mut nodes, mut values_len) = (0, 0);
        for bi in 0..per_side {
            for bj in 0..per_side {
                let (r0, c0) = (bi * domain, bj * domain);
                let (rows, cols) = ((r0 + domain).min(m) - r0 + 1, (c0 + domain).min(m) - c0 + 1);
                let d = Domain::new(n, r0, c0, rows, cols, mask, &known, nodes, values_len);
                nodes += d.pieces;
                values_len += d.points.len();
                domains.push(d);
            }
        }
        // Occurrences of each valid point, and the pairs of nodes sharing points.
        let column = phase_columns(g);
        let n_phase = g.n_phase();
        let mut lists: Vec<Vec<(u32, u32)>> = vec![Vec::new(); n_phase];
        for (di, d) in domains.iter().enumerate() {
            for (li, &p) in d.points.iter().enumerate() {
                let c = column[p as usize];
                if c != u32::MAX {
                    lists[c as usize].push((di as u32, li as u32));
                }
            }
        }
        let mut shared = Vec::new();
        let mut occurrence_start = Vec::with_capacity(n_phase + 1);
        let mut occurrences = Vec::new();
        let at = |(d, l): (u32, u32)| {
            let d = &domains[d as usize];
            ((d.offset + l as usize) as u32, (d.first_node + d.piece[l as usize] as usize) as u32)
        };
        for list in &lists {
            occurrence_start.push(occurrences.len() as u32);
            occurrences.extend(list.iter().map(|&o| at(o).0));
            for (a, &oa) in list.iter().enumerate() {
                for &ob in &list[a + 1..] {
                    let ((va, na), (vb, nb)) = (at(oa), at(ob));
                    if na != nb {
                        shared.push((va, na, vb, nb));
                    }
                }
            }
        }
        occurrence_start.push(occurrences.len() as u32);
        let first_occurrence: Vec<u32> = (0..n_phase).map(|c| occurrences[occurrence_start[c] as usize]).collect();
        let shared_points: Vec<u32> =
            (0..n_phase).filter(|&c| occurrence_start[c + 1] - occurrence_start[c] > 1).map(|c| c as u32).collect();
        let coarse = Coarse::new(&shared, nodes)?;
        // The known differences whole rows of lenslets do not give (`differences`): those
        // with one lenslet beside them inside the mask, or two that are not the rows' pair.
        let h = g.pitch();
        let natural = |d: usize| -> [u32; 2] {
            let clamp = |j: usize| j.min(m - 1);
            let (k, i, on_x) =
                if d < x_count { (d / m, d % m, true) } else { ((d - x_count) / n, (d - x_count) % n, false) };
            let pair = if on_x {
                [clamp(k.saturating_sub(1)) * m + i, clamp(k) * m + i]
            } else {
                [k * m + clamp(i.saturating_sub(1)), k * m + clamp(i)]
            };
            pair.map(|p| p as u32)
        };
        let fixups = diff_lenslets
            .iter()
            .enumerate()
            .filter_map(|(d, &[a, b])| {
                let [na, nb] = natural(d);
                match (a, b) {
                    // Unknown: nothing reads it (a chain stops there, a full domain has
                    // none), so whatever the rows gave (NaN beside a lenslet outside the
                    // mask) stays; these were most fix-ups on a pupil (every difference
                    // outside it), 5 % of a frame at N = 256.
                    (u32::MAX, _) => None,
                    // One lenslet: the rows give it only where the square's edge clamps.
                    (a, u32::MAX) => (!(na == nb && a == na)).then_some((d as u32, a, a, 0.5 * h)),
                    (a, b) => (a != na || b != nb).then_some((d as u32, a, b, 0.5 * h)),
                }
            })
            .collect();
        let null_space = g.null_space_labels()?;
        let whole_square = Square::new(g, domain, &null_space);
        Ok(CuReD {
            geometry: g.clone(),
            domain,
            domains,
            fixups,
            shared,
            coarse,
            values_len,
            occurrences,
            occurrence_start,
            null_space,
            scratch: Pool::default(),
            first_occurrence,
            shared_points,
            whole_square,
        })
    }

    pub fn domain(&self) -> usize {
        self.domain
    }

    /// The point differences of one frame (h times averaged slopes; where unknown, whatever
    /// the rows gave, maybe NaN: never read) from its flat row-major slopes.
    fn differences<V: Value>(&self, fx: &[V], fy: &[V], work: &mut Work) {
        // Whole rows, each difference the mean of the lenslets beside it on the square, then
        // the fix-ups where the mask has fewer (a lenslet outside it may hold NaN: every
        // known difference reading one is fixed up).
        let n = self.geometry.n();
        let x_count = n * (n - 1);
        let (dx, dy) = work.diff.split_at_mut(x_count);
        square::difference_rows(fx, fy, n, self.geometry.pitch(), 0, dx, dy);
        for &(d, a, b, w) in &self.fixups {
            let s = if (d as usize) < x_count { fx } else { fy };
            work.diff[d as usize] = w * (s[a as usize].f() + s[b as usize].f());
        }
    }

    /// One frame into `phase` (valid points, A's column order).
    fn frame<V: Value>(&self, fx: &[V], fy: &[V], work: &mut Work, phase: &mut [f64]) {
        self.differences(fx, fy, work);
        let n = self.geometry.n();
        {
            // Full domains by the square path's kernel, LANES at a time where a band has that
            // many in a row, else alone; the others by their chains.
            let Work { diff, values, h, means, counts, lanes, lane, .. } = &mut *work;
            let d = self.domain;
            let mut i = 0;
            while i < self.domains.len() {
                let first = &self.domains[i];
                let run = self.domains.get(i..i + LANES).filter(|run| {
                    run.iter().enumerate().all(|(j, e)| {
                        e.full
                            && e.r0 == first.r0
                            && e.rows == first.rows
                            && e.cols == d + 1
                            && e.c0 == first.c0 + j * d
                    })
                });
                if let Some(run) = run {
                    solve_in_lanes(n, d, run, diff, values, lanes);
                    i += LANES;
                } else if first.full {
                    solve_in_lanes(n, d, std::slice::from_ref(first), diff, values, lane);
                    i += 1;
                } else {
                    first.solve(diff, &mut values[first.offset..][..first.points.len()], h, means, counts);
                    i += 1;
                }
            }
        }
        // Node pistons from the shared points, added to the domains' values.
        if let Some(coarse) = &self.coarse {
            let Work { values, rhs, pistons, stack, .. } = &mut *work;
            rhs.clear();
            rhs.resize(coarse.n_free, 0.0);
            for &(va, na, vb, nb) in &self.shared {
                let d = values[va as usize] - values[vb as usize];
                // x_B - x_A = d: the normal equations add -d to A's row and +d to B's.
                let (pa, pb) = (coarse.position[na as usize], coarse.position[nb as usize]);
                if pa != usize::MAX {
                    rhs[pa] -= d;
                }
                if pb != usize::MAX {
                    rhs[pb] += d;
                }
            }
            coarse.solve(rhs, stack);
            pistons.clear();
            pistons.extend(coarse.position.iter().map(|&p| if p == usize::MAX { 0.0 } else { rhs[p] }));
            for d in &self.domains {
                let v = &mut values[d.offset..][..d.points.len()];
                if d.pieces == 1 {
                    let x = pistons[d.first_node];
                    v.iter_mut().for_each(|v| *v += x);
                } else {
                    for (v, &p) in v.iter_mut().zip(&d.piece) {
                        if p != u32::MAX {
                            *v += pistons[d.first_node + p as usize];
                        }
                    }
                }
            }
        }
        // Each point from its first domain, shared points as the mean of their domains.
        let values = &work.values;
        for (out, &v) in phase.iter_mut().zip(&self.first_occurrence) {
            *out = values[v as usize];
        }
        for &c in &self.shared_points {
            let (s, e) = (self.occurrence_start[c as usize] as usize, self.occurrence_start[c as usize + 1] as usize);
            let sum: f64 = self.occurrences[s..e].iter().map(|&v| values[v as usize]).sum();
            phase[c as usize] = sum / (e - s) as f64;
        }
        // The unseen modes' means (subtracted while writing the output); a NaN or infinite
        // slope reaches every mean of its piece, so the means say whether all is finite.
        let phase = &*phase;
        self.null_space.means(|i| phase[i], &mut work.means);
    }

    /// Frame `k` of `out`: `phase` less its unseen modes (`means`), NaN outside the mask.
    fn write(&self, phase: &[f64], means: &[f64], out: &mut ndarray::ArrayViewMut3<f64>, k: usize) {
        let g = &self.geometry;
        let mut frame = out.index_axis_mut(Axis(0), k);
        match frame.as_slice_mut() {
            Some(flat) if !g.is_masked() => {
                for (i, (o, &v)) in flat.iter_mut().zip(phase).enumerate() {
                    *o = v - self.null_space.mean_of(means, i);
                }
            }
            Some(flat) => {
                flat.fill(f64::NAN);
                for (i, (&v, &p)) in phase.iter().zip(g.phase_points()).enumerate() {
                    flat[p as usize] = v - self.null_space.mean_of(means, i);
                }
            }
            None => {
                frame.fill(f64::NAN);
                let n = g.n();
                for (i, (&v, &p)) in phase.iter().zip(g.phase_points()).enumerate() {
                    frame[[p as usize / n, p as usize % n]] = v - self.null_space.mean_of(means, i);
                }
            }
        }
    }
}

/// One frame's buffers. A masked frame runs on one thread: splitting its stages over both
/// cores (three hand-offs per frame) measured slower at N = 128 and 256 (289 against 146 µs
/// and 808 against 676 µs); stacks are split over the threads by frames instead. The
/// square path shares a large frame's domain rows out (`CURED_SPLIT_MIN_PHASE`).
struct Work {
    slopes: Vec<f64>,
    diff: Vec<f64>,
    values: Vec<f64>,
    h: Vec<f64>,
    means: Vec<f64>,
    counts: Vec<f64>,
    rhs: Vec<f64>,
    pistons: Vec<f64>,
    phase: Vec<f64>,
    stack: MemBuffer,
    square: SquareWork,
    lanes: square::Lanes<LANES>,
    lane: square::Lanes<1>,
}

impl Work {
    fn new(c: &CuReD) -> Work {
        let stack = c.coarse.as_ref().map_or(MemBuffer::new(faer::dyn_stack::StackReq::EMPTY), |co| {
            MemBuffer::new(co.symbolic.solve_in_place_scratch::<f64>(1, Par::Seq))
        });
        Work {
            slopes: Vec::new(),
            diff: vec![0.0; 2 * c.geometry.n() * (c.geometry.n() - 1)],
            values: vec![0.0; c.values_len],
            h: Vec::new(),
            means: Vec::new(),
            counts: Vec::new(),
            rhs: Vec::new(),
            pistons: Vec::new(),
            phase: vec![0.0; c.geometry.n_phase()],
            stack,
            square: SquareWork::default(),
            lanes: square::Lanes::default(),
            lane: square::Lanes::default(),
        }
    }
}

/// Full domains of one band, `stride` columns apart, L = `run.len()` of them, solved side
/// by side by the square path's kernel from the differences `diff` (of an N x N grid) into
/// their places in `values`.
fn solve_in_lanes<const L: usize>(
    n: usize,
    stride: usize,
    run: &[Domain],
    diff: &[f64],
    values: &mut [f64],
    lanes: &mut square::Lanes<L>,
) {
    debug_assert_eq!(run.len(), L);
    let m = n - 1;
    let (r0, rows) = (run[0].r0, run[0].rows);
    let dx = &diff[r0 * m..][..rows * m];
    let dy = &diff[n * m + r0 * n..][..(rows - 1) * n];
    square::solve_lanes(n, stride, rows, (run[0].c0, run[0].cols), dx, dy, lanes);
    for (j, e) in run.iter().enumerate() {
        let v = &mut values[e.offset..][..e.points.len()];
        v.iter_mut().zip(&lanes.t).for_each(|(v, t)| *v = t[j]);
    }
}

/// A's column of every flat point index (u32::MAX outside the mask).
fn phase_columns(g: &Geometry) -> Vec<u32> {
    let mut column = vec![u32::MAX; g.n() * g.n()];
    for (c, &k) in g.phase_points().iter().enumerate() {
        column[k as usize] = c as u32;
    }
    column
}

crate::core::reconstructor::reconstructor_of_either_precision!(CuReD);

impl CuReD {
    /// Stacks of either precision.
    fn run<V: Value>(&self, sx: ArrayView3<V>, sy: ArrayView3<V>, out: FramesMut, stop: Stop) -> Result<()> {
        let g = &self.geometry;
        let frames = g.check_frames(&sx, &sy, &out)?;
        let n_phase = g.n_phase();
        let work_size = frames * n_phase;
        // One frame over both threads when it is large enough; stacks split by frames.
        let split = frames == 1 && n_phase >= CURED_SPLIT_MIN_PHASE && rayon::current_num_threads() > 1;
        par::for_each_run(out, work_size, STACK_PARALLEL_MIN, stop, |first, mut run| {
            self.scratch.with(
                || Work::new(self),
                |work| {
                    for k in 0..run.shape()[0] {
                        par::check(stop)?;
                        let f = first + k;
                        let (fx, fy) = (sx.index_axis(Axis(0), f), sy.index_axis(Axis(0), f));
                        match (fx.as_slice(), fy.as_slice()) {
                            // Contiguous frames are read in place; others copied once.
                            (Some(x), Some(y)) => self.one_frame(x, y, work, &mut run, k, split),
                            _ => {
                                let mut copy = std::mem::take(&mut work.slopes);
                                copy.clear();
                                copy.extend(fx.iter().chain(fy.iter()).map(|v| v.f()));
                                let (x, y) = copy.split_at(fx.len());
                                self.one_frame(x, y, work, &mut run, k, split);
                                work.slopes = copy;
                            }
                        }
                        if work.means.iter().any(|v| !v.is_finite()) {
                            // A NaN or infinite valid slope: the check names it.
                            let one = ndarray::s![f..f + 1, .., ..];
                            g.check_slopes(&sx.slice(one), &sy.slice(one))?;
                            return Err(WfError::Overflow("CuReD: slopes this large".into()));
                        }
                    }
                    Ok(())
                },
            )
        })
    }

    /// Frame `k` of `run` from its flat slopes, its unseen modes' means left in `work.means`
    /// (not finite if a slope is not; the frame is then not written, or not fully).
    fn one_frame<V: Value>(&self, fx: &[V], fy: &[V], work: &mut Work, run: &mut FramesMut, k: usize, split: bool) {
        let mut phase = std::mem::take(&mut work.phase);
        if let Some(square) = &self.whole_square {
            let mut frame = run.index_axis_mut(Axis(0), k);
            let in_place = frame.as_slice_mut().is_some();
            let Work { stack, square: square_work, means, .. } = &mut *work;
            let target = match frame.as_slice_mut() {
                Some(flat) => flat,
                None => &mut phase[..],
            };
            square.frame(fx, fy, self.coarse.as_ref(), target, square_work, stack, means, split);
            if !in_place && means.iter().all(|v| v.is_finite()) {
                frame.iter_mut().zip(&phase).for_each(|(o, &v)| *o = v);
            }
        } else {
            self.frame(fx, fy, work, &mut phase);
            if work.means.iter().all(|v| v.is_finite()) {
                self.write(&phase, &work.means, run, k);
            }
        }
        work.phase = phase;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::names::Method;
    use crate::core::reconstructor::Reconstructor;
    use crate::lstsq::LeastSquares;
    use ndarray::Array3;

    fn slopes(m: usize, seed: u64) -> (Array3<f64>, Array3<f64>) {
        let f = |i: usize, j: usize, k: u64| ((i * 31 + j * 17) as f64 * 0.1 + (seed + k) as f64).sin();
        (
            Array3::from_shape_fn((1, m, m), |(_, i, j)| f(i, j, 0)),
            Array3::from_shape_fn((1, m, m), |(_, i, j)| f(j, i, 7)),
        )
    }

    fn run(c: &CuReD, sx: &Array3<f64>, sy: &Array3<f64>) -> Array3<f64> {
        let n = c.geometry().n();
        let mut out = Array3::zeros((1, n, n));
        c.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap();
        out
    }

    #[test]
    fn the_fast_paths_equal_the_general_chains() {
        let n = 23;
        let g = Geometry::new(Kind::Fried, n, None, 0.7).unwrap();
        let (sx, sy) = slopes(n - 1, 3);
        for domain in [1, 4, 7, 22] {
            let fast = CuReD::new(&g, domain).unwrap();
            let mut general = CuReD::new(&g, domain).unwrap();
            general.whole_square = None;
            general.domains.iter_mut().for_each(|d| d.full = false);
            assert!(fast.whole_square.is_some());
            let (a, b) = (run(&fast, &sx, &sy), run(&general, &sx, &sy));
            let diff = (&a - &b).iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(diff < 1e-12, "domain {domain}: {diff}");
        }
    }

    #[test]
    fn a_pupils_full_domains_in_lanes_equal_their_chains() {
        // A masked geometry takes the general path; its full domains go through the square
        // path's lane kernel (four in a row, or alone): against the chains of every domain.
        let n = 61;
        let mask = crate::core::testing::circle(n, 0.25);
        let g = Geometry::new(Kind::Fried, n, Some(&mask), 0.4).unwrap();
        let (sx, sy) = slopes(n - 1, 5);
        for domain in [2, 4, 6] {
            let lanes = CuReD::new(&g, domain).unwrap();
            assert!(lanes.whole_square.is_none());
            let in_lanes = |c: &CuReD| {
                c.domains.windows(LANES).filter(|w| w.iter().all(|d| d.full && d.cols == domain + 1)).count()
            };
            assert!(in_lanes(&lanes) > 0, "domain {domain}: no run of full domains");
            let mut chains = CuReD::new(&g, domain).unwrap();
            chains.domains.iter_mut().for_each(|d| d.full = false);
            let (a, b) = (run(&lanes, &sx, &sy), run(&chains, &sx, &sy));
            let diff = a
                .iter()
                .zip(&b)
                .fold(0.0f64, |m, (x, y)| if x.is_nan() && y.is_nan() { m } else { m.max((x - y).abs()) });
            assert!(diff < 1e-12, "domain {domain}: {diff}");
            assert!(a.iter().filter(|v| v.is_nan()).count() == n * n - g.n_phase());
        }
    }

    #[test]
    fn the_square_path_split_over_two_threads_is_the_same_bit_for_bit() {
        // Bands pulled by two threads in any order write disjoint rows (their first row
        // into `side`), so the result cannot depend on the split; and it is the chains'.
        let n = 41;
        let g = Geometry::new(Kind::Fried, n, None, 0.3).unwrap();
        let (sx, sy) = slopes(n - 1, 11);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        for domain in [1, 3, 8, 13, 40] {
            let c = CuReD::new(&g, domain).unwrap();
            let square = c.whole_square.as_ref().expect("no mask: the square path");
            let frame = |split: bool| {
                let mut work = Work::new(&c);
                let (mut out, mut means) = (vec![0.0; n * n], Vec::new());
                let (x, y) = (sx.as_slice().unwrap(), sy.as_slice().unwrap());
                pool.install(|| {
                    let Work { square: w, stack, .. } = &mut work;
                    square.frame(x, y, c.coarse.as_ref(), &mut out, w, stack, &mut means, split)
                });
                out
            };
            assert_eq!(frame(true), frame(false), "domain {domain}");
            let mut general = CuReD::new(&g, domain).unwrap();
            general.whole_square = None;
            let want = run(&general, &sx, &sy);
            let diff = want.iter().zip(frame(true)).fold(0.0f64, |m, (a, b)| m.max((a - b).abs()));
            assert!(diff < 1e-12, "domain {domain}: {diff}");
        }
    }

    #[test]
    fn a_plane_comes_back_exactly_and_waffle_never() {
        // Fried slopes of a plane: every difference is exact, so every domain size returns
        // the plane (piston removed); slopes are blind to waffle, and so is the result.
        let n = 17;
        let g = Geometry::new(Kind::Fried, n, None, 1.0).unwrap();
        let (sx, sy) = (Array3::from_elem((1, n - 1, n - 1), 0.3), Array3::from_elem((1, n - 1, n - 1), -0.2));
        let lsq = LeastSquares::new(&g, Method::Sparse, u64::MAX).unwrap();
        let mut want = Array3::zeros((1, n, n));
        lsq.reconstruct(sx.view(), sy.view(), want.view_mut()).unwrap();
        for domain in [1, 3, 8, 16] {
            let got = run(&CuReD::new(&g, domain).unwrap(), &sx, &sy);
            let diff = (&got - &want).iter().fold(0.0f64, |m, v| m.max(v.abs()));
            assert!(diff < 1e-12, "domain {domain}: {diff}");
            let waffle: f64 =
                got.iter().enumerate().map(|(k, v)| if (k / n + k % n) % 2 == 0 { *v } else { -*v }).sum();
            assert!(waffle.abs() < 1e-9, "{waffle}");
        }
    }
}
