//! The Fourier reconstructor: options checked in one place, filters, plan and engine built
//! once, frames laid, filtered and written out.
//!
//! Output: the phase at the valid points with the modes no slope sees removed (piston per
//! piece, for Fried also waffle), as `LeastSquares` does, and NaN outside the mask.

use crate::core::error::{Result, WfError, try_collect, try_filled};
use crate::core::names::Kind;
pub use crate::core::names::{Boundary, Filter};
use crate::core::par::STACK_PARALLEL_MIN;
use crate::core::par::{self, Stop};
use crate::core::reconstructor::{DEFAULT_MEMORY_LIMIT, FramesMut, Value};
use crate::fourier::engine::{Engine, Precision, Real, Scratch};
use crate::fourier::filters::{Model, gerchberg_filters, spectrum_filters};
use crate::fourier::lay::{lay_measured, lay_slopes};
use crate::fourier::plan::{PLAN, Plan, full_periodic_plan, mirror_plan, torus_plan};
use crate::fourier::wiener::{SlopeLayout, Wiener};
use crate::geometry::null_space::NullSpace;
use crate::geometry::{Geometry, fmt_shape};
use ndarray::{ArrayView3, Axis};
use rustfft::num_complex::Complex;

/// Gerchberg iterations when none are given, and the most accepted (each costs two FFT
/// passes; the bound keeps a typo from running for days).
pub const DEFAULT_ITERATIONS: usize = 10;
pub const MAX_ITERATIONS: usize = 10_000;

/// Torus points (P²) from which one Fourier frame's transforms, transposes and filter run on
/// two threads (each half of the rows): at P = 256 the split made float32 frames slower
/// (0.62-0.76 ms against 0.43-0.50) and float64 no faster; from P = 512 it pays
/// (docs/benchmarks.md, "Fourier on two cores").
pub const FOURIER_SPLIT_MIN: usize = 1 << 18;

impl Boundary {
    pub fn accepts_mask(self) -> bool {
        matches!(self, Boundary::Extension | Boundary::Gerchberg)
    }
}

/// How to build a `Fourier`.
#[derive(Clone, Copy, Debug)]
pub struct Options {
    pub boundary: Boundary,
    /// Gerchberg iterations (None: the default); refused with any other boundary.
    pub iterations: Option<usize>,
    pub filter: Filter,
    /// Bytes the filters, plan and FFT buffers may take; refused before allocating.
    pub memory_limit: u64,
    /// The Wiener filter's turbulence and noise (None: the least-squares filters).
    pub wiener: Option<Wiener>,
    /// Transforms and filters in float32 (`Real`).
    pub single: bool,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            boundary: Boundary::Extension,
            iterations: None,
            filter: Filter::LeastSquares,
            memory_limit: DEFAULT_MEMORY_LIMIT,
            wiener: None,
            single: false,
        }
    }
}

pub struct Fourier {
    geometry: Geometry,
    boundary: Boundary,
    filter: Filter,
    iterations: usize,
    /// The Wiener filter's knowledge (None: the least-squares filters).
    wiener: Option<Wiener>,
    /// The geometry's forward model on the torus (what the plan extends).
    model: Model,
    p: usize,
    engine: Precision,
    plan: Plan,
    /// Plan for periodic input of full shape (N, N) (Fried and Hudgin, periodic only).
    full_plan: Option<Plan>,
    null_space: NullSpace,
    /// Torus index of each valid phase point.
    torus_index: Vec<u32>,
}

/// The options' domains and combinations (the one place they are checked): the Gerchberg
/// iterations in use (0 for the other boundaries).
fn check_options(g: &Geometry, options: &Options) -> Result<usize> {
    let Options { boundary, filter, wiener, .. } = *options;
    if let Some(w) = &wiener {
        check_wiener(w)?;
    }
    if g.is_masked() && !boundary.accepts_mask() {
        return Err(WfError::invalid(
            "mask",
            format!("no mask with boundary '{}' (masks need boundary 'extension' or 'gerchberg')", boundary.name()),
            format!("a mask with {} of {} valid points", g.n_phase(), g.n() * g.n()),
        ));
    }
    let iterations = match (boundary, options.iterations) {
        (Boundary::Gerchberg, None) => DEFAULT_ITERATIONS,
        (Boundary::Gerchberg, Some(it)) if it <= MAX_ITERATIONS => it,
        (Boundary::Gerchberg, Some(it)) => {
            return Err(WfError::invalid(
                "iterations",
                format!("an integer from 0 to {MAX_ITERATIONS} (Gerchberg iterations)"),
                it.to_string(),
            ));
        }
        (_, None) => 0,
        (_, Some(it)) => {
            return Err(WfError::invalid(
                "iterations",
                "no iterations with this boundary (they apply to boundary='gerchberg' only)",
                format!("iterations={it} with boundary '{}'", boundary.name()),
            ));
        }
    };
    if filter == Filter::ModifiedHudgin && g.kind() != Kind::Fried {
        return Err(WfError::invalid(
            "filter",
            format!("'least-squares' for {} slopes ('modified-hudgin' is for Fried slopes)", g.kind().name()),
            "'modified-hudgin'",
        ));
    }
    Ok(iterations)
}

/// `InvalidValue` unless the Wiener parameters are physical.
fn check_wiener(w: &Wiener) -> Result<()> {
    if !(w.r0.is_finite() && w.r0 > 0.0) {
        return Err(WfError::invalid("r0", "a finite number > 0 (metres)", w.r0.to_string()));
    }
    if w.l0.is_nan() || w.l0 <= 0.0 {
        return Err(WfError::invalid("L0", "a number > 0 (metres) or inf", w.l0.to_string()));
    }
    if !(w.noise.is_finite() && w.noise >= 0.0) {
        return Err(WfError::invalid("noise", "a finite standard deviation >= 0 (rad per metre)", w.noise.to_string()));
    }
    Ok(())
}

/// Bytes of a Fourier reconstructor on a P-torus: filters (and Gerchberg's two), the plans,
/// and one scratch per thread (the pool grows to the number of threads calling at once).
fn fourier_bytes(g: &Geometry, p: usize, gerchberg: bool) -> u64 {
    let (p2, n2) = ((p * p) as u64, (g.n() * g.n()) as u64);
    let filters = 16 * p2 * if gerchberg { 4 } else { 2 };
    // Known slopes and runs per field, the torus index; building the segments takes two
    // u32 per torus entry for a moment.
    let plans = 2 * 24 * n2 + 4 * n2 + 8 * p2;
    let scratch = 16 * p2 * 2 + 8 * p2 + 8 * p2 + 32 * n2;
    filters + plans + scratch * rayon::current_num_threads().max(1) as u64
}

impl Fourier {
    pub fn new(g: &Geometry, boundary: Boundary, iterations: Option<usize>) -> Result<Self> {
        Self::build(g, &Options { boundary, iterations, ..Default::default() })
    }

    pub fn build(g: &Geometry, options: &Options) -> Result<Self> {
        let Options { boundary, filter, memory_limit, wiener, .. } = *options;
        let iterations = check_options(g, options)?;
        let n = g.n();
        let model = match (g.kind(), boundary) {
            (Kind::Fried, _) => Model::Fried,
            (Kind::Southwell, Boundary::Periodic) => Model::Southwell,
            _ => Model::Hudgin,
        };
        let inverted = if filter == Filter::ModifiedHudgin { Model::ModifiedHudgin } else { model };
        let p = if boundary == Boundary::Mirror { 2 * n } else { n };
        let needed = fourier_bytes(g, p, boundary == Boundary::Gerchberg);
        if needed > memory_limit {
            return Err(WfError::MemoryLimit {
                what: format!("a Fourier reconstructor on a {p} x {p} grid (filters, plan and FFT buffers)"),
                needed,
                limit: memory_limit,
                alternative: "a smaller N".into(),
            });
        }
        let layout = match (g.kind(), model) {
            (Kind::Southwell, Model::Hudgin) => SlopeLayout::SouthwellEdges,
            (kind, _) => SlopeLayout::Raw(kind),
        };
        let (fa, fb) = spectrum_filters(inverted, wiener.as_ref(), layout, p, g.pitch())?;
        let iteration_filters = if boundary == Boundary::Gerchberg {
            Some(gerchberg_filters(model, inverted, wiener.is_some(), &fa, &fb, p, g.pitch())?)
        } else {
            None
        };
        let plan = match boundary {
            Boundary::Mirror => mirror_plan(g)?,
            _ => torus_plan(g, model, boundary != Boundary::Periodic)?,
        };
        let full_plan = if boundary == Boundary::Periodic && g.kind() != Kind::Southwell {
            Some(full_periodic_plan(n)?)
        } else {
            None
        };
        let engine = if options.single {
            Precision::Single(Engine::new(p, &fa, &fb, iteration_filters.as_ref())?)
        } else {
            Precision::Double(Engine::new(p, &fa, &fb, iteration_filters.as_ref())?)
        };
        drop((fa, fb, iteration_filters));
        let torus_index =
            try_collect(g.phase_points().iter().map(|&k| ((k as usize / n) * p + k as usize % n) as u32), PLAN)?;
        Ok(Fourier {
            geometry: g.clone(),
            boundary,
            filter,
            iterations,
            wiener,
            model,
            p,
            engine,
            plan,
            full_plan,
            null_space: g.null_space_labels()?,
            torus_index,
        })
    }

    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }
    pub fn boundary(&self) -> Boundary {
        self.boundary
    }
    pub fn filter(&self) -> Filter {
        self.filter
    }
    /// Gerchberg iterations (0 for the other boundaries).
    pub fn iterations(&self) -> usize {
        self.iterations
    }
    /// Side of the periodic grid the FFTs run on.
    pub fn grid(&self) -> usize {
        self.p
    }
    pub fn wiener(&self) -> Option<&Wiener> {
        self.wiener.as_ref()
    }

    /// True when the transforms run in float32.
    pub fn single_precision(&self) -> bool {
        matches!(self.engine, Precision::Single(_))
    }

    fn new_scratch<T: Real>(&self, e: &Engine<T>) -> Result<Scratch<T>> {
        let (n, p) = (self.geometry.n(), self.p);
        let what = "the Fourier scratch buffers";
        let zeros = |len: usize| try_filled(len, Complex::<T>::new(T::zero(), T::zero()), what);
        let scratch_len = e.fwd.get_inplace_scratch_len().max(e.inv.get_inplace_scratch_len());
        Ok(Scratch {
            buf: zeros(p * p)?,
            tmp: zeros(p * p)?,
            fft: zeros(scratch_len)?,
            fft2: zeros(scratch_len)?,
            c2r2: zeros(e.inv_real.get_scratch_len())?,
            two: false,
            half: zeros(p * (p / 2 + 1))?,
            grid: try_filled(p * p, T::zero(), what)?,
            c2r: zeros(e.inv_real.get_scratch_len())?,
            sx: Vec::new(),
            sy: Vec::new(),
            ex: try_filled(n * (n - 1), 0.0, what)?,
            ey: try_filled(n * (n - 1), 0.0, what)?,
            means: Vec::new(),
            line_sums: try_filled(p, 0.0, what)?,
        })
    }

    /// Frames `first ..` into `out` (as many as `out` holds), sequentially.
    #[allow(clippy::too_many_arguments)]
    fn frames<T: Real, S: Value>(
        &self,
        e: &Engine<T>,
        plan: &Plan,
        full: bool,
        sx: &ArrayView3<S>,
        sy: &ArrayView3<S>,
        mut out: FramesMut,
        first: usize,
        s: &mut Scratch<T>,
        stop: Stop,
    ) -> Result<()> {
        let g = &self.geometry;
        let n = g.n();
        for (f, out_frame) in (first..).zip(out.outer_iter_mut()) {
            par::check(stop)?;
            let (fx, fy) = (sx.index_axis(Axis(0), f), sy.index_axis(Axis(0), f));
            let done = match (fx.to_slice(), fy.to_slice()) {
                (Some(xs), Some(ys)) => self.frame_from(e, plan, xs, ys, s, stop),
                _ => {
                    // Strided frames: copied once, in float64, into the pooled buffers.
                    let (mut x, mut y) = (std::mem::take(&mut s.sx), std::mem::take(&mut s.sy));
                    for (buf, frame) in [(&mut x, &fx), (&mut y, &fy)] {
                        buf.clear();
                        buf.extend(frame.iter().map(|v| v.f()));
                    }
                    let done = self.frame_from(e, plan, &x, &y, s, stop);
                    (s.sx, s.sy) = (x, y);
                    done
                }
            };
            if !done? {
                // Slow path for the message: which array, how many values.
                if full {
                    check_full_finite(sx, sy, n)?;
                } else {
                    g.check_slopes(sx, sy)?;
                }
                return Err(WfError::Overflow("Fourier: slopes this large".into()));
            }
            self.write_phase(s, out_frame);
        }
        Ok(())
    }

    /// One contiguous frame (C order) into `s.grid`: Southwell slopes averaged onto the
    /// edges first when the filter is Hudgin's (eq. 3's left side), else laid as they are.
    fn frame_from<T: Real, S: Value>(
        &self,
        e: &Engine<T>,
        plan: &Plan,
        xs: &[S],
        ys: &[S],
        s: &mut Scratch<T>,
        stop: Stop,
    ) -> Result<bool> {
        let n = self.geometry.n();
        if !(self.geometry.kind() == Kind::Southwell && self.model == Model::Hudgin) {
            return self.frame(e, plan, xs, ys, s, stop);
        }
        let (mut ex, mut ey) = (std::mem::take(&mut s.ex), std::mem::take(&mut s.ey));
        for r in 0..n {
            for c in 0..n - 1 {
                ex[r * (n - 1) + c] = 0.5 * (xs[r * n + c].f() + xs[r * n + c + 1].f());
            }
        }
        for r in 0..n - 1 {
            for c in 0..n {
                ey[r * n + c] = 0.5 * (ys[r * n + c].f() + ys[(r + 1) * n + c].f());
            }
        }
        let done = self.frame(e, plan, &ex, &ey, s, stop);
        (s.ex, s.ey) = (ex, ey);
        done
    }

    /// The phase at the valid points of the torus grid, unseen modes removed, into `out`
    /// (N, N), NaN outside the mask.
    fn write_phase<T: Real>(&self, s: &mut Scratch<T>, mut out: ndarray::ArrayViewMut2<f64>) {
        let g = &self.geometry;
        let grid = &s.grid;
        if !g.is_masked()
            && self.p == g.n()
            && self.null_space.groups() == 1
            && let Some(o) = out.as_slice_mut()
        {
            // The full square with piston only (Hudgin, Southwell): grid and output
            // coincide point for point; two vectorised passes.
            let mut lanes = [0.0f64; 8];
            let chunks = grid.chunks_exact(8);
            let tail: f64 = chunks.remainder().iter().map(|v| v.f()).sum();
            for c in chunks {
                for k in 0..8 {
                    lanes[k] += c[k].f();
                }
            }
            let mean = (lanes.iter().sum::<f64>() + tail) / grid.len() as f64;
            for (dst, &v) in o.iter_mut().zip(grid) {
                *dst = v.f() - mean;
            }
            return;
        }
        let ti = &self.torus_index;
        self.null_space.means(|i| grid[ti[i] as usize].f(), &mut s.means);
        if g.is_masked() {
            out.fill(f64::NAN);
        }
        let value = |i: usize| grid[ti[i] as usize].f() - self.null_space.mean_of(&s.means, i);
        match out.as_slice_mut() {
            Some(o) => {
                for (i, &k) in g.phase_points().iter().enumerate() {
                    o[k as usize] = value(i);
                }
            }
            None => {
                let n = g.n();
                for (i, &k) in g.phase_points().iter().enumerate() {
                    out[[k as usize / n, k as usize % n]] = value(i);
                }
            }
        }
    }

    /// One frame: lay the slopes on the torus, filter, and leave the phase in `s.grid`.
    /// Ok(false) when a measured slope is not finite.
    fn frame<T: Real, S: Value>(
        &self,
        e: &Engine<T>,
        plan: &Plan,
        sx: &[S],
        sy: &[S],
        s: &mut Scratch<T>,
        stop: Stop,
    ) -> Result<bool> {
        let limit = T::SAFE_SLOPE / self.geometry.pitch().max(1.0);
        if !lay_slopes(plan, sx, sy, &mut s.buf, &mut s.line_sums, limit) {
            return Ok(false);
        }
        for _ in 0..self.iterations {
            par::check(stop)?;
            let (fa, fb) = e.iteration_filters.as_ref().expect("Gerchberg's iteration filters");
            // The spectrum of the estimate's model slopes, back in space: they replace the
            // unmeasured ones.
            e.phase_spectrum(s, self.p, fa, fb);
            e.inverse_complex(s);
            // The measured slopes over the model's; every other entry keeps the model's.
            lay_measured(plan, sx, sy, &mut s.buf, false, limit);
        }
        e.phase_spectrum(s, self.p / 2 + 1, &e.fa, &e.fb);
        e.inverse_real(s);
        Ok(true)
    }
}

// Stacks are split into one run of frames per thread, each with its own scratch; `stop` is
// asked between frames and Gerchberg iterations; float32 slopes go straight into the
// transforms' buffers.
crate::core::reconstructor::reconstructor_of_either_precision!(Fourier);

impl Fourier {
    /// Stacks of either precision: one run of frames per thread, each with its own scratch.
    fn run<S: Value>(&self, sx: ArrayView3<S>, sy: ArrayView3<S>, out: FramesMut, stop: Stop) -> Result<()> {
        let g = &self.geometry;
        let n = g.n();
        let full = self.full_plan.is_some() && sx.shape()[1..] == [n, n] && sy.shape()[1..] == [n, n];
        let frames = if full { check_full_shapes(&sx, &sy)? } else { g.check_slope_shapes(&sx, &sy)? };
        g.check_out(&out, frames)?;
        let plan = if full { self.full_plan.as_ref().expect("full plan") } else { &self.plan };
        // One large frame: its transforms and filter on two threads (a stack keeps one run
        // of frames per thread instead).
        let two = frames == 1 && self.p * self.p >= FOURIER_SPLIT_MIN && rayon::current_num_threads() > 1;
        par::for_each_run(out, frames * self.p * self.p, STACK_PARALLEL_MIN, stop, |first, part| match &self.engine {
            Precision::Double(e) => e.scratch.try_with(
                || self.new_scratch(e),
                |s| {
                    s.two = two;
                    self.frames(e, plan, full, &sx, &sy, part, first, s, stop)
                },
            ),
            Precision::Single(e) => e.scratch.try_with(
                || self.new_scratch(e),
                |s| {
                    s.two = two;
                    self.frames(e, plan, full, &sx, &sy, part, first, s, stop)
                },
            ),
        })
    }
}

fn check_full_shapes<S>(sx: &ArrayView3<S>, sy: &ArrayView3<S>) -> Result<usize> {
    let frames = sx.shape()[0];
    if sy.shape()[0] != frames {
        return Err(WfError::invalid(
            "sy",
            format!("the same number of frames as sx ({frames})"),
            format!("{} frames ({})", sy.shape()[0], fmt_shape(sy.shape())),
        ));
    }
    Ok(frames)
}

fn check_full_finite<S: Value>(sx: &ArrayView3<S>, sy: &ArrayView3<S>, n: usize) -> Result<()> {
    for (name, a) in [("sx", sx), ("sy", sy)] {
        let bad = a.iter().filter(|v| !v.f().is_finite()).count();
        if bad > 0 {
            return Err(WfError::NonFinite { what: format!("{name} (periodic, {n}x{n})"), count: bad });
        }
    }
    Ok(())
}

#[cfg(test)]
#[path = "tests.rs"]
mod tests;
