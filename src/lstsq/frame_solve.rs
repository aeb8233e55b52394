//! The sparse method's per-frame solve: slopes -> right-hand side A_gᵀ D s -> forward and
//! back substitution with the supernodal kernels of `supernodal.rs` -> null space removed
//! -> phase, for one frame (its solve split over two threads when large) or blocks of
//! frames sharing each pass over the factor.
//!
//! Everything is at unit pitch (see grounded.rs, beside this file) and the phase is scaled by h at the end.

use crate::core::error::{Result, WfError, try_filled, try_reserve};
use crate::core::par::{self, STACK_PARALLEL_MIN, Stop};
use crate::core::pool::Pool;
use crate::core::reconstructor::Value;
use crate::core::reconstructor::{Frames, FramesMut};
use crate::geometry::Geometry;
use crate::geometry::null_space::NullSpace;
use crate::lstsq::grounded::{GroundedNormal, RidgeCorrection};
use crate::lstsq::supernodal::SupernodalFactor;
use faer::sparse::linalg::cholesky::SymbolicCholesky;
use ndarray::{ArrayView2, ArrayView3, Axis, CowArray, Ix2};
use std::ops::Range;

/// Sparse per-frame solve: one frame's substitution is split over two threads from this
/// many phase points (N ≈ 91): below it the hand-off costs more than it saves
/// (measured: docs/benchmarks.md, "Thread cut-offs").
pub const SPLIT_SOLVE_MIN_PHASE: usize = 1 << 13;

/// A sparse matrix by rows, every row padded to the same length with zero weights (the
/// rows of A_gᵀ D have 2 to 8 entries): no row pointers to read, 32-bit column indices.
struct PaddedRows {
    width: usize,
    indices: Vec<u32>,
    data: Vec<f64>,
}

impl PaddedRows {
    /// Padding repeats a column of the row, or else `valid` (a column the caller's data is
    /// finite at), with weight 0: so a NaN shows only where it is read for real.
    fn new(rows: &[&[(usize, f64)]], valid: usize) -> Result<Self> {
        let width = rows.iter().map(|r| r.len()).max().unwrap_or(0);
        let what = "the per-frame solve's right-hand side";
        let (mut indices, mut data) = (Vec::new(), Vec::new());
        try_reserve(&mut indices, width * rows.len(), what)?;
        try_reserve(&mut data, width * rows.len(), what)?;
        for row in rows {
            let pad = (row.first().map_or(valid, |e| e.0), 0.0);
            for k in 0..width {
                let (j, v) = row.get(k).copied().unwrap_or(pad);
                indices.push(j as u32);
                data.push(v);
            }
        }
        Ok(PaddedRows { width, indices, data })
    }

    /// y += selfᵀ @ x, x given by row index.
    fn add_transpose_times(&self, x: impl Fn(usize) -> f64, y: &mut [f64]) {
        if self.width == 0 {
            return;
        }
        for (i, (idx, val)) in self.indices.chunks_exact(self.width).zip(self.data.chunks_exact(self.width)).enumerate()
        {
            let xi = x(i);
            for (&j, &v) in idx.iter().zip(val) {
                y[j as usize] += v * xi;
            }
        }
    }

    /// y = (self @ x)[rows], or y += that with `add`.
    fn matvec_rows(&self, x: &[f64], rows: std::ops::Range<usize>, y: &mut [f64], add: bool) {
        if self.width == 0 {
            if !add {
                y.fill(0.0);
            }
            return;
        }
        let span = rows.start * self.width..rows.end * self.width;
        let entries = self.indices[span.clone()].chunks_exact(self.width).zip(self.data[span].chunks_exact(self.width));
        for (yi, (idx, val)) in y.iter_mut().zip(entries) {
            let v: f64 = idx.iter().zip(val).map(|(&j, v)| v * x[j as usize]).sum();
            *yi = if add { *yi + v } else { v };
        }
    }
}

/// A_gᵀ D split by the slope array each column comes from, with columns addressed by
/// flat position in the (contiguous) sx and sy frames: the per-frame right-hand side is
/// assembled from the caller's arrays without gathering the valid slopes first.
struct SlopeRows {
    x: PaddedRows,
    y: PaddedRows,
}

impl SlopeRows {
    fn new(g: &Geometry, rows: &[&[(usize, f64)]]) -> Result<Self> {
        let nx = g.sx_points().len();
        let part = |keep: &dyn Fn(usize) -> Option<usize>| -> Vec<Vec<(usize, f64)>> {
            rows.iter().map(|row| row.iter().filter_map(|&(j, v)| keep(j).map(|flat| (flat, v))).collect()).collect()
        };
        let x = part(&|j| (j < nx).then(|| g.sx_points()[j] as usize));
        let y = part(&|j| (j >= nx).then(|| g.sy_points()[j - nx] as usize));
        fn refs(p: &[Vec<(usize, f64)>]) -> Vec<&[(usize, f64)]> {
            p.iter().map(|r| &r[..]).collect()
        }
        let (vx, vy) =
            (g.sx_points().first().map_or(0, |&k| k as usize), g.sy_points().first().map_or(0, |&k| k as usize));
        Ok(SlopeRows { x: PaddedRows::new(&refs(&x), vx)?, y: PaddedRows::new(&refs(&y), vy)? })
    }

    /// dst = (A_gᵀ D s)[rows] for the frames `sx`, `sy` (flat, row-major).
    fn rows(&self, sx: &[f64], sy: &[f64], rows: std::ops::Range<usize>, dst: &mut [f64]) {
        self.x.matvec_rows(sx, rows.clone(), dst, false);
        self.y.matvec_rows(sy, rows, dst, true);
    }
}

/// A factorized system as the per-frame solve reads it, by system unknown: its right-hand
/// side's row (entries over the valid slopes, stacked order) and the phase point it is, if
/// any.
pub struct System<'a> {
    pub symbolic: &'a SymbolicCholesky<usize>,
    pub values: &'a [f64],
    pub rows: &'a [&'a [(usize, f64)]],
    pub points: &'a [Option<usize>],
}

/// Per-thread scratch of the per-frame solve.
pub struct SolverScratch {
    /// The right-hand side, then the solution, in factor order (plus a 0 for the grounded
    /// points to read).
    x: Vec<f64>,
    /// The second thread's copy of x in a split solve.
    spare: Vec<f64>,
    /// Each thread's gathered rows of one supernode.
    rows: [Vec<f64>; 2],
    /// A block of right-hand sides, interleaved.
    block: Vec<f64>,
    means: Vec<f64>,
    /// The phase at the valid points before it is written out (the caller's to use).
    pub phase: Vec<f64>,
}

/// The factor laid out for one right-hand side, and what turns slopes into its right-hand
/// side and its solution into a phase.
pub struct FrameSolve {
    factor: SupernodalFactor,
    /// A_gᵀ D, row k for factor column k, read straight from the slope frames.
    rhs: SlopeRows,
    /// Phase point i is factor column `column_of[i]`; grounded points point past the end,
    /// at a 0 kept there.
    column_of: Vec<u32>,
    /// The null-space groups in factor order (grounded points, which are 0, left out), when
    /// every unknown is a phase point; else the means are taken in phase order.
    factor_null_space: Option<NullSpace>,
    /// The same groups in phase order.
    null_space: NullSpace,
    n_free: usize,
    pitch: f64,
    /// A ridge's exact correction (see `RidgeCorrection`), shared with the normal equations.
    ridge: Option<std::sync::Arc<RidgeCorrection>>,
    /// One per thread that solved at once.
    scratch: Pool<SolverScratch>,
}

impl FrameSolve {
    /// None when every point is grounded (nothing to solve: the phase is 0).
    pub fn new(g: &Geometry, normal: &GroundedNormal) -> Result<Option<Self>> {
        let nf = normal.n_free;
        if nf == 0 {
            return Ok(None);
        }
        let rows_by_point = normal.d.transpose_times(&normal.aw);
        let rows: Vec<&[(usize, f64)]> = normal.order[..nf].iter().map(|&p| &rows_by_point[p][..]).collect();
        let points: Vec<Option<usize>> = normal.order[..nf].iter().map(|&p| Some(p)).collect();
        let system = System { symbolic: &normal.symbolic, values: &normal.values, rows: &rows, points: &points };
        Self::from_system(g, system, &normal.null_space, normal.ridge.clone()).map(Some)
    }

    /// The per-frame solve of any factorized system whose unknowns include the valid phase
    /// points (least squares: exactly them, less the grounded; the lattice MAP: the fine
    /// lattice, some of whose points lie under phase points). `null_space`: the groups
    /// whose means come off the phase (over the valid phase points; a grounded point,
    /// which is no unknown, counts as 0).
    pub fn from_system(
        g: &Geometry,
        system: System<'_>,
        null_space: &NullSpace,
        ridge: Option<std::sync::Arc<RidgeCorrection>>,
    ) -> Result<Self> {
        let nf = system.rows.len();
        let factor = SupernodalFactor::new(system.symbolic, system.values)?;
        // Factor column k is system unknown fwd[k] (faer: x_perm[k] = x[fwd[k]]).
        let fwd = system.symbolic.perm().map(|p| p.arrays().0.to_vec()).unwrap_or_else(|| (0..nf).collect());
        let rhs = SlopeRows::new(g, &fwd.iter().map(|&k| system.rows[k]).collect::<Vec<_>>())?;
        let points: Vec<Option<usize>> = fwd.iter().map(|&k| system.points[k]).collect();
        let factor_null_space = points.iter().copied().collect::<Option<Vec<usize>>>().map(|p| null_space.permuted(&p));
        let mut column_of = try_filled(g.n_phase(), nf as u32, "the per-frame solve's layout")?;
        for (k, p) in points.iter().enumerate() {
            if let Some(p) = p {
                column_of[*p] = k as u32;
            }
        }
        Ok(FrameSolve {
            factor,
            rhs,
            column_of,
            factor_null_space,
            null_space: null_space.clone(),
            n_free: nf,
            pitch: g.pitch(),
            ridge,
            scratch: Pool::default(),
        })
    }

    /// Reconstructs the frames of `sx`, `sy` into `out`, reading the factor entries
    /// `values` (float64, or a float32 copy): one frame on the calling thread, its solve
    /// split over two threads when large; a stack in one run of frames per thread (when
    /// each gets a few: a solve at N = 32 is ~40 µs), each run solved in blocks of 8, then
    /// 4 (one pass over the factor per block), then one by one. `non_finite` makes the
    /// error for frames whose solution was not finite.
    #[allow(clippy::too_many_arguments)]
    pub fn reconstruct<V: Value>(
        &self,
        g: &Geometry,
        values: &[V],
        sx: &Frames,
        sy: &Frames,
        mut out: FramesMut,
        stop: Stop,
        non_finite: &(dyn Fn(Range<usize>) -> WfError + Sync),
    ) -> Result<()> {
        let n = g.n_phase();
        if sx.shape()[0] == 1 {
            let two_threads = self.n_free >= SPLIT_SOLVE_MIN_PHASE && rayon::current_num_threads() > 1;
            let (fx, fy) = frame_pair(sx, sy, 0);
            let (fx, fy) = (fx.as_slice().expect("standard layout"), fy.as_slice().expect("standard layout"));
            return self.with_scratch(|ws| {
                let mut phase = std::mem::take(&mut ws.phase);
                phase.resize(n, 0.0);
                let finite = self.solve_frame(values, fx, fy, &mut phase, ws, two_threads);
                if finite {
                    g.scatter_phase(&phase, &mut out, 0);
                }
                ws.phase = phase;
                if finite { Ok(()) } else { Err(non_finite(0..1)) }
            });
        }
        let work = sx.shape()[0] * self.n_free;
        par::for_each_run(out, work, STACK_PARALLEL_MIN, stop, |first, mut out_run| {
            let count = out_run.shape()[0];
            self.with_scratch(|ws| {
                let mut phases = std::mem::take(&mut ws.phase);
                let mut solve_run = || -> Result<()> {
                    let mut done = 0;
                    while done < count {
                        par::check(stop)?;
                        let block = [8, 4, 1].into_iter().find(|&b| count - done >= b).expect("1 fits");
                        phases.resize(block * n, 0.0);
                        let f0 = first + done;
                        let finite = match block {
                            8 => self.solve_frames::<_, 8>(values, sx, sy, f0, &mut phases, ws),
                            4 => self.solve_frames::<_, 4>(values, sx, sy, f0, &mut phases, ws),
                            _ => {
                                let (fx, fy) = frame_pair(sx, sy, f0);
                                let (fx, fy) = (fx.as_slice().expect("standard"), fy.as_slice().expect("standard"));
                                self.solve_frame(values, fx, fy, &mut phases, ws, false)
                            }
                        };
                        if !finite {
                            return Err(non_finite(f0..f0 + block));
                        }
                        for (q, p) in phases.chunks_exact(n).enumerate() {
                            g.scatter_phase(p, &mut out_run, done + q);
                        }
                        done += block;
                    }
                    Ok(())
                };
                let result = solve_run();
                ws.phase = phases;
                result
            })
        })
    }

    /// Frames f0..f0 + K of the stacks, solved as one block into `phases`.
    fn solve_frames<V: Value, const K: usize>(
        &self,
        values: &[V],
        sx: &Frames,
        sy: &Frames,
        f0: usize,
        phases: &mut [f64],
        ws: &mut SolverScratch,
    ) -> bool {
        let views: [_; K] = std::array::from_fn(|q| frame_pair(sx, sy, f0 + q));
        let flat = std::array::from_fn(|q| {
            (views[q].0.as_slice().expect("standard"), views[q].1.as_slice().expect("standard"))
        });
        self.solve_block::<_, K>(values, &flat, phases, ws)
    }

    /// Entries (work) of the two threads and of the sequential ancestors when one frame's
    /// solve is split over two threads.
    pub fn split_work(&self) -> Option<[usize; 3]> {
        self.factor.split_work()
    }

    /// Runs `work` with a scratch of this thread's (pooled: no allocation once warm).
    pub fn with_scratch<T>(&self, work: impl FnOnce(&mut SolverScratch) -> T) -> T {
        let make = || SolverScratch {
            x: vec![0.0; self.n_free + 1],
            spare: vec![0.0; self.n_free],
            rows: [Vec::new(), Vec::new()],
            block: Vec::new(),
            means: Vec::new(),
            phase: Vec::new(),
        };
        self.scratch.with(make, work)
    }

    /// One frame: slope frames `sx`, `sy` (flat, row-major, all points) -> minimum-norm
    /// phase on the valid points `phase`. `two_threads`: split the solve over two cores
    /// (worth it for one large frame). False if the result is not finite (see `finish`).
    pub fn solve_frame<V: Value>(
        &self,
        values: &[V],
        sx: &[f64],
        sy: &[f64],
        phase: &mut [f64],
        ws: &mut SolverScratch,
        two_threads: bool,
    ) -> bool {
        let nf = self.n_free;
        let assemble = |rows: std::ops::Range<usize>, dst: &mut [f64]| self.rhs.rows(sx, sy, rows, dst);
        self.factor.solve(values, assemble, &mut ws.x[..nf], &mut ws.spare, &mut ws.rows, two_threads);
        self.finish(&mut ws.x, phase, &mut ws.means, two_threads)
    }

    /// K frames at once (`frames[q]` = (sx, sy) flat), into `phases` (one frame after
    /// another): one pass over the factor for all of them.
    pub fn solve_block<V: Value, const K: usize>(
        &self,
        values: &[V],
        frames: &[(&[f64], &[f64]); K],
        phases: &mut [f64],
        ws: &mut SolverScratch,
    ) -> bool {
        let nf = self.n_free;
        ws.block.resize(nf * K, 0.0);
        for (q, &(sx, sy)) in frames.iter().enumerate() {
            self.rhs.rows(sx, sy, 0..nf, &mut ws.x[..nf]);
            for (i, &v) in ws.x[..nf].iter().enumerate() {
                ws.block[i * K + q] = v;
            }
        }
        self.factor.solve_block::<_, K>(values, &mut ws.block[..nf * K], &mut ws.rows[0]);
        for (q, phase) in phases.chunks_exact_mut(self.column_of.len()).enumerate() {
            for (i, v) in ws.x[..nf].iter_mut().enumerate() {
                *v = ws.block[i * K + q];
            }
            if !self.finish(&mut ws.x, phase, &mut ws.means, false) {
                return false;
            }
        }
        true
    }

    /// ‖R‖²_F without R. Row q of Y = E M⁻¹ B is Y_q = Bᵀ M⁻¹ e_q (zero for grounded
    /// points) and R = P Y subtracts each group's mean row, so with
    /// S_g = Σ_{q in g} Y_q = Bᵀ M⁻¹ 1_g:  ‖R‖² = Σ_q ‖Y_q‖² − Σ_g ‖S_g‖² / |g|.
    /// One solve per free point (blocks of 8, over the threads) and one per group; the
    /// partial sums are added in block order (the same answer whatever the threads).
    pub fn sum_of_squares(&self, g: &Geometry, normal: &GroundedNormal, stop: Stop) -> Result<f64> {
        let values = &normal.values[..];
        const K: usize = 8;
        let nf = self.n_free;
        let ((xr, xc), (yr, yc)) = g.slope_shapes();
        let (nx, ny) = (xr * xc, yr * yc);
        // ‖Bᵀ x‖² for the K interleaved columns of `x`, through `y` (left zero).
        let norms = |x: &[f64], y: &mut [f64]| -> [f64; K] {
            std::array::from_fn(|q| {
                let column = |i: usize| x[i * K + q];
                let (yx, yy) = y.split_at_mut(nx);
                self.rhs.x.add_transpose_times(column, yx);
                self.rhs.y.add_transpose_times(column, yy);
                y.iter_mut().map(|v| std::mem::take(v).powi(2)).sum()
            })
        };
        let mut partial = try_filled(nf.div_ceil(K), 0.0, "the noise propagation's partial sums")?;
        let buffers: Pool<(Vec<f64>, Vec<f64>, Vec<f64>)> = Pool::default();
        let threads = par::threads_for(nf, crate::core::par::STACK_PARALLEL_MIN, partial.len());
        par::for_each(partial.iter_mut().enumerate(), threads, stop, |(b, sum)| {
            buffers.with(
                || (vec![0.0; nf * K], vec![0.0; nx + ny], Vec::new()),
                |(x, y, scratch)| {
                    x.fill(0.0);
                    let cols = b * K..((b + 1) * K).min(nf);
                    for (q, k) in cols.clone().enumerate() {
                        x[k * K + q] = 1.0;
                    }
                    self.factor.solve_block::<_, K>(values, x, scratch);
                    *sum = norms(x, y)[..cols.len()].iter().sum::<f64>();
                },
            );
            Ok(())
        })?;
        let total: f64 = partial.iter().sum();
        // Group sums, K groups per solve.
        let groups: Vec<&Vec<usize>> = normal.groups.iter().filter(|grp| grp.len() > 1).collect();
        let mut correction = 0.0;
        let (mut x, mut y, mut scratch) = (vec![0.0; nf * K], vec![0.0; nx + ny], Vec::new());
        for chunk in groups.chunks(K) {
            par::check(stop)?;
            x.fill(0.0);
            for (q, grp) in chunk.iter().enumerate() {
                for &p in grp.iter() {
                    if let Some(&k) = self.column_of.get(p).filter(|&&k| (k as usize) < nf) {
                        x[k as usize * K + q] = 1.0;
                    }
                }
            }
            self.factor.solve_block::<_, K>(values, &mut x, &mut scratch);
            let sq = norms(&x, &mut y);
            correction += chunk.iter().zip(sq).map(|(grp, s)| s / grp.len() as f64).sum::<f64>();
        }
        Ok((total - correction) * self.pitch * self.pitch)
    }

    /// The grounded solution `x` (factor order, n_free + 1 long) -> the minimum-norm phase
    /// at pitch h: each null-space group loses its mean (grounded points are 0 and count),
    /// then the unit-pitch solution is scaled by h. False if not finite, which is how a
    /// NaN or infinite valid slope shows (every slope reaches some group's mean).
    fn finish(&self, x: &mut [f64], phase: &mut [f64], means: &mut Vec<f64>, two_threads: bool) -> bool {
        let nf = self.n_free;
        x[nf] = 0.0;
        match &self.factor_null_space {
            Some(groups) => groups.means(|k| x[k], means),
            None => self.null_space.means(|i| x[self.column_of[i] as usize], means),
        }
        let finite = if means.is_empty() {
            !x[..nf].iter().fold(false, |bad, v| bad | !v.is_finite()) // no group to carry a NaN
        } else {
            means.iter().all(|m| m.is_finite())
        };
        if !finite {
            return false;
        }
        // Gathered in phase order (not scattered in factor order), so that two threads can
        // take a half each.
        let (x, means, labels, h) = (&x[..], &means[..], &self.null_space, self.pitch);
        let mut t = Vec::new();
        let ridge = self.ridge.as_ref().inspect(|r| r.coefficients(labels, means, &mut t));
        let t = &t[..];
        let fill = |part: &mut [f64], first: usize| {
            for (i, (v, &k)) in part.iter_mut().zip(&self.column_of[first..]).enumerate() {
                *v = (x[k as usize] - labels.mean_of(means, first + i)) * h;
            }
            if let Some(r) = ridge {
                for (i, v) in part.iter_mut().enumerate() {
                    *v += r.at(first + i, t) * h;
                }
            }
        };
        let half = phase.len() / 2;
        let (lo, hi) = phase.split_at_mut(half);
        if two_threads {
            par::both(|| fill(lo, 0), || fill(hi, half));
        } else {
            fill(lo, 0);
            fill(hi, half);
        }
        true
    }
}

/// Frame `f` of both slope stacks as contiguous row-major arrays: borrowed when they are
/// (the usual case), else copied once.
fn frame_pair<'a>(
    sx: &ArrayView3<'a, f64>,
    sy: &ArrayView3<'a, f64>,
    f: usize,
) -> (CowArray<'a, f64, Ix2>, CowArray<'a, f64, Ix2>) {
    let standard = |frame: ArrayView2<'a, f64>| {
        if frame.is_standard_layout() {
            CowArray::from(frame)
        } else {
            CowArray::from(frame.as_standard_layout().into_owned())
        }
    };
    (standard(sx.index_axis_move(Axis(0), f)), standard(sy.index_axis_move(Axis(0), f)))
}
