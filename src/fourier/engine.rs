//! Fourier reconstructors (rustfft): O(N² log N) per frame.
//!
//! The slopes are laid on a P x P periodic grid (P = N, or 2N for `Mirror`), one complex
//! buffer holding `x-slopes + i y-slopes`, transformed once, filtered, and transformed back.
//! With u = 2π kx/P, v = 2π ky/P and the periodic model Ŝx = Gx Φ̂ / h, Ŝy = Gy Φ̂ / h,
//! the least-squares estimate is
//!
//! ```text
//! Φ̂ = h (conj(Gx) Ŝx + conj(Gy) Ŝy) / (|Gx|² + |Gy|²),   0 where the denominator is 0.
//! ```
//!
//! * Hudgin (eq. 2): Gx = e^{iu} - 1, Gy = e^{iv} - 1; |G|² = 4 sin²(u/2) + 4 sin²(v/2):
//!   the paper's eq. 7.
//! * Fried (eq. 1): a cell slope averages two edge differences, so
//!   Gx = (e^{iu} - 1)(1 + e^{iv}) / 2 and Gy = (e^{iv} - 1)(1 + e^{iu}) / 2, giving
//!   |Gx|² + |Gy|² = 4 [sin²(u/2) cos²(v/2) + sin²(v/2) cos²(u/2)], zero at (0, 0) and at the
//!   waffle frequency (P/2, P/2). This is the filter of Poyneer, Gavel & Brase, JOSA A 19,
//!   2100 (2002). The paper's printed eq. 8 pairs conj(e^{iu} - 1) with (e^{iv} + 1) instead
//!   of its conjugate and has 2 where 4 belongs, so it does not invert eq. 1 (a test shows it).
//! * Fried with `Filter::ModifiedHudgin` (Poyneer, Gavel & Brase 2002; FTR's `mod_hud`):
//!   a Fried x-slope is taken as the Hudgin difference half a pitch below the cell's top
//!   row, Gx = e^{iv/2} (e^{iu} - 1), Gy = e^{iu/2} (e^{iv} - 1), with u, v taken in
//!   [-π, π) and Gx zeroed on the row v = -π, Gy on the column u = -π (there e^{iv/2} has
//!   no Hermitian partner; zeroing keeps the phase real). |Gx|² + |Gy|² is Hudgin's: it
//!   vanishes only at (0, 0) and, through the zeroing, at waffle, so near-waffle noise is
//!   not amplified as the least-squares Fried filter's 1/|G| does. The price is a model
//!   error (the half-pitch shift is exact only for band-limited phase), measured in the
//!   tests and docs/guide.md.
//! * Southwell (eq. 3, `Periodic`): the averaged relation (Ŝx (1 + e^{iu}) / 2 = (e^{iu} - 1) Φ̂ / h)
//!   is a least-squares problem with a = e^{iu} - 1 and d = (1 + e^{iu}) / 2; its normal
//!   equations give Φ̂ = h (conj(ax) dx Ŝx + conj(ay) dy Ŝy) / (|ax|² + |ay|²), i.e.
//!   Φ̂ = -i h (sin u Ŝx + sin v Ŝy) / (4 sin²(u/2) + 4 sin²(v/2)).
//!   For the other boundaries Southwell slopes are first averaged into the edge differences
//!   of eq. 3's left side, (s[c] + s[c+1]) / 2, and solved as Hudgin: exactly the least-squares
//!   problem `LeastSquares` solves.
//!
//! Boundaries (how the unknown wrap-around and out-of-mask slopes are filled):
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
//! Output: the phase at the valid points with the modes no slope sees removed (piston per
//! piece, for Fried also waffle), as `LeastSquares` does, and NaN outside the mask.

use crate::core::error::{Result, WfError, try_collect, try_filled, try_reserve};
use crate::core::names::Kind;
pub use crate::core::names::{Boundary, Filter};
use crate::core::par::{self, Stop};
use crate::core::pool::Pool;
use crate::core::reconstructor::{FramesMut, Value};
use crate::core::tuning::{
    DEFAULT_ITERATIONS, DEFAULT_MEMORY_LIMIT, FOURIER_SPLIT_MIN, MAX_ITERATIONS, STACK_PARALLEL_MIN,
};
use crate::fourier::wiener::{self, SlopeLayout, Wiener};
use crate::geometry::null_space::NullSpace;
use crate::geometry::{Geometry, fmt_shape};
use ndarray::{ArrayView3, Axis};
use realfft::{ComplexToReal, RealFftPlanner};
use rustfft::num_complex::{Complex, Complex64};
use rustfft::num_traits::Float;
use rustfft::{Fft, FftNum, FftPlanner};
use std::f64::consts::PI;
use std::sync::Arc;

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

/// One measured slope: flat C-order index in its input frame -> torus index, with a sign.
#[derive(Clone, Copy)]
struct Known {
    src: u32,
    dst: u32,
    sign: f64,
}

/// Measured slopes `src..src+len` of the input frame going to torus entries
/// `dst, dst+step, ...` (step ±1): runs make the per-frame copy a straight loop.
#[derive(Clone, Copy, Debug)]
struct Run {
    src: u32,
    dst: u32,
    len: u32,
    step: i32,
    sign: f64,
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
struct Term {
    src: u32,
    other: bool,
    weight: f64,
}

/// How to lay one slope field (x into the real part, or y into the imaginary part) on the
/// torus: measured entries, then extended entries, then loop-closing corrections.
#[derive(Default)]
struct FieldPlan {
    known: Vec<Known>,
    /// `known` as runs (built by `Plan::new`).
    runs: Vec<Run>,
    /// Extended entries: (dst, range of `terms`): dst := Σ weight * src, applied after
    /// `known` (the terms read measured entries only).
    copies: Vec<(u32, std::ops::Range<u32>)>,
    terms: Vec<Term>,
    /// For each loop (row of x-slopes, column of y-slopes: a whole line of the torus): the
    /// line and the entries that take the correction (each gets -line sum / receivers.len()).
    loops: Vec<(u32, Vec<u32>)>,
    /// The loops are columns of the torus (y-slopes), not rows.
    column_loops: bool,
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

struct Plan {
    x: FieldPlan,
    y: FieldPlan,
    /// The measured slopes of both fields as segments that cover the torus in memory order,
    /// when every measured slope keeps its sign and no entry is measured twice (all but
    /// `Mirror`). One pass writes whole complex entries, x and y side by side; laying the fields one
    /// after the other into a zeroed buffer wrote every entry three times (zero, real part,
    /// imaginary part), 12-14 % of a periodic frame at N = 64.
    segments: Option<Vec<Segment>>,
}

/// `len` torus entries in a row from x-slopes `x..` and y-slopes `y..` (`NONE`: not
/// measured there).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Segment {
    len: u32,
    x: u32,
    y: u32,
}

const NONE: u32 = u32::MAX;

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
const PLAN: &str = "the Fourier slope plan";

/// Transfer functions on the torus: the geometry's forward model (the plan's extension,
/// Gerchberg's model slopes), or the model the filter inverts.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Model {
    Hudgin,
    Fried,
    /// Southwell's averaged relation solved directly (periodic boundary only).
    Southwell,
    /// Fried slopes as half-pitch-shifted Hudgin differences (filter only).
    ModifiedHudgin,
}

/// The float type of the transforms and filters: f64, or f32 (`dtype="float32"`: half the
/// bytes and twice the SIMD lanes per pass; phases out stay float64). Read back as float64
/// with `Value::f`; `of` rounds a float64 into it.
pub trait Real: FftNum + Float + Value {
    fn of(v: f64) -> Self;
    /// The largest slope magnitude (at unit pitch) a frame takes directly: the transforms
    /// grow values by at most P² (P <= 2 MAX_N = 2^15) and the filters by about P, so 2^60
    /// of headroom below the type's range. Larger finite slopes are `WfError::Overflow`,
    /// which the caller answers by reconstructing them scaled (`reconstructor::scaled`).
    const SAFE_SLOPE: f64;
}

impl Real for f64 {
    const SAFE_SLOPE: f64 = 8.98846567431158e288; // 2^(1024 - 64)
    #[inline(always)]
    fn of(v: f64) -> f64 {
        v
    }
}

impl Real for f32 {
    const SAFE_SLOPE: f64 = 2.9514790517935283e20; // 2^68 = 2^(128 - 60)
    #[inline(always)]
    fn of(v: f64) -> f32 {
        v as f32
    }
}

fn complex_of<T: Real>(z: Complex64) -> Complex<T> {
    Complex::new(T::of(z.re), T::of(z.im))
}

struct Scratch<T> {
    buf: Vec<Complex<T>>,
    tmp: Vec<Complex<T>>,
    fft: Vec<Complex<T>>,
    /// The second thread's FFT and real-inverse scratch when one frame's work is split.
    fft2: Vec<Complex<T>>,
    c2r2: Vec<Complex<T>>,
    /// Split this call's frame over two threads (one large frame, a second core free).
    two: bool,
    /// Half spectrum, P rows of P/2 + 1, for the real-output inverse along x.
    half: Vec<Complex<T>>,
    /// The phase on the torus, P x P.
    grid: Vec<T>,
    c2r: Vec<Complex<T>>,
    /// C-order copies of strided input frames; Southwell edge averages.
    sx: Vec<f64>,
    sy: Vec<f64>,
    ex: Vec<f64>,
    ey: Vec<f64>,
    means: Vec<f64>,
    /// The extension's loop sums, one per line of the torus.
    line_sums: Vec<f64>,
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

/// The transforms, filters and scratch in one float type.
struct Engine<T> {
    fwd: Arc<dyn Fft<T>>,
    inv: Arc<dyn Fft<T>>,
    /// Real-output inverse along x (half the work of a complex one).
    inv_real: Arc<dyn ComplexToReal<T>>,
    /// Filters in the transposed spectrum layout (index kx * P + ky), 1/P² included:
    /// Φ̂(k) = Ẑ(k) fa(k) + conj(Ẑ(-k)) fb(k) with Ẑ the transform of sx + i sy.
    fa: Vec<Complex<T>>,
    fb: Vec<Complex<T>>,
    /// Gerchberg: the filters of its iterations, which give the spectrum of the estimate's
    /// model slopes, (Gx + i Gy) / h · Φ̂, in one pass: the least-squares filters times
    /// (Gx + i Gy) / h, multiplied once here instead of over the spectrum every iteration.
    /// Least-squares with a Wiener filter too (a Wiener filter does not invert the model, so
    /// its model slopes would not converge to the measured ones); `fa`, `fb` make the final
    /// pass.
    iteration_filters: Option<FilterPair<T>>,
    /// Scratch for each thread that reconstructed at once (a pool: after warm-up a call
    /// allocates nothing).
    scratch: Pool<Scratch<T>>,
}

/// The two filters (fa, fb) of one pass.
type FilterPair<T> = (Vec<Complex<T>>, Vec<Complex<T>>);

enum Precision {
    Double(Engine<f64>),
    Single(Engine<f32>),
}

impl<T: Real> Engine<T> {
    /// The engine of filters computed in float64 (converted once), planned for P.
    fn new(
        p: usize,
        fa: &[Complex64],
        fb: &[Complex64],
        iteration: Option<&(Vec<Complex64>, Vec<Complex64>)>,
    ) -> Result<Engine<T>> {
        let what = "the Fourier filters";
        let convert = |v: &[Complex64]| try_collect(v.iter().map(|&z| complex_of::<T>(z)), what);
        let mut planner = FftPlanner::<T>::new();
        Ok(Engine {
            fwd: planner.plan_fft_forward(p),
            inv: planner.plan_fft_inverse(p),
            inv_real: RealFftPlanner::<T>::new().plan_fft_inverse(p),
            fa: convert(fa)?,
            fb: convert(fb)?,
            iteration_filters: match iteration {
                Some((a, b)) => Some((convert(a)?, convert(b)?)),
                None => None,
            },
            scratch: Pool::default(),
        })
    }
}

/// e^{it}
/// `fft` over the rows (P long) of `buf`, on two threads with `two` (each half of the rows
/// with its own scratch: rustfft's plans are shared, read-only).
fn rows_fft<T: FftNum>(
    fft: &dyn Fft<T>,
    buf: &mut [Complex<T>],
    p: usize,
    scratch: &mut [Complex<T>],
    spare: &mut [Complex<T>],
    two: bool,
) {
    let rows = buf.len() / p;
    if two && rows >= 2 {
        let (lo, hi) = buf.split_at_mut(rows / 2 * p);
        par::both(|| fft.process_with_scratch(lo, scratch), || fft.process_with_scratch(hi, spare));
    } else {
        fft.process_with_scratch(buf, scratch);
    }
}

/// `input` (rows x cols, row-major) transposed into `out` (cols x rows), the transpose
/// crate's; with `two`, each thread writes half of `out`'s rows, reading the columns it
/// needs in tiles (the crate transposes whole matrices only, not a range of output rows).
fn transpose_split<T: Copy + Send + Sync>(input: &[T], out: &mut [T], cols: usize, rows: usize, two: bool) {
    if !two {
        transpose::transpose(input, out, cols, rows);
        return;
    }
    const TILE: usize = 32;
    let part = |first: usize, out: &mut [T]| {
        let count = out.len() / rows;
        for c0 in (0..count).step_by(TILE) {
            for r0 in (0..rows).step_by(TILE) {
                for c in c0..(c0 + TILE).min(count) {
                    let column = first + c;
                    let dst = &mut out[c * rows..(c + 1) * rows];
                    for r in r0..(r0 + TILE).min(rows) {
                        dst[r] = input[r * cols + column];
                    }
                }
            }
        }
    };
    let mid = cols / 2;
    let (lo, hi) = out.split_at_mut(mid * rows);
    par::both(|| part(0, lo), || part(mid, hi));
}

fn cis(t: f64) -> Complex64 {
    Complex64::new(t.cos(), t.sin())
}

/// The frequency 2π k / P in [-π, π) (numpy's fftfreq times 2π).
fn centred(k: usize, p: usize) -> f64 {
    let k = if 2 * k >= p { k as f64 - p as f64 } else { k as f64 };
    2.0 * PI * k / p as f64
}

/// Gx, Gy of a torus model at grid frequency (kx, ky) on a P-torus.
fn transfer(model: Model, kx: usize, ky: usize, p: usize) -> (Complex64, Complex64) {
    let (u, v) = (2.0 * PI * kx as f64 / p as f64, 2.0 * PI * ky as f64 / p as f64);
    let one = Complex64::new(1.0, 0.0);
    match model {
        Model::Hudgin | Model::Southwell => (cis(u) - one, cis(v) - one),
        Model::Fried => ((cis(u) - one) * (one + cis(v)) * 0.5, (cis(v) - one) * (one + cis(u)) * 0.5),
        Model::ModifiedHudgin => {
            let (u, v) = (centred(kx, p), centred(ky, p));
            let nyquist = |k: usize| p.is_multiple_of(2) && 2 * k == p;
            let zero = Complex64::new(0.0, 0.0);
            let gx = if nyquist(ky) { zero } else { cis(v / 2.0) * (cis(u) - one) };
            let gy = if nyquist(kx) { zero } else { cis(u / 2.0) * (cis(v) - one) };
            (gx, gy)
        }
    }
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

/// The spectrum's filters (Fa, Fb) = ((Fx - i Fy), (Fx + i Fy)) / (2 P²) on the P x P grid,
/// `[kx][ky]`: the least-squares inverse of `inverted`, or the Wiener filter (made exactly
/// Hermitian, as a real phase needs).
fn spectrum_filters(
    inverted: Model,
    wiener: Option<&Wiener>,
    layout: SlopeLayout,
    p: usize,
    h: f64,
) -> Result<(Vec<Complex64>, Vec<Complex64>)> {
    let scale = 1.0 / (p * p) as f64;
    let zero = Complex64::default();
    let i = Complex64::new(0.0, 1.0);
    let mut f = try_filled(p * p, [zero; 2], "the Fourier filters")?;
    for kx in 0..p {
        for ky in 0..p {
            f[kx * p + ky] = match wiener {
                None => filters(inverted, kx, ky, p, h).into(),
                Some(w) => {
                    let (fx, fy) = (centred(kx, p) / (2.0 * PI * h), centred(ky, p) / (2.0 * PI * h));
                    let (gx, gy) = transfer(inverted, kx, ky, p);
                    wiener::filter(w, layout, fx, fy, h, [gx, gy])
                }
            };
        }
    }
    if wiener.is_some() {
        for kx in 0..p {
            for ky in 0..p {
                let (a, b) = (kx * p + ky, ((p - kx) % p) * p + (p - ky) % p);
                if a < b {
                    let sym = |u: Complex64, v: Complex64| (u + v.conj()) * 0.5;
                    let fa_ = [sym(f[a][0], f[b][0]), sym(f[a][1], f[b][1])];
                    f[b] = [fa_[0].conj(), fa_[1].conj()];
                    f[a] = fa_;
                } else if a == b {
                    f[a] = [Complex64::new(f[a][0].re, 0.0), Complex64::new(f[a][1].re, 0.0)];
                }
            }
        }
    }
    let mut fa = try_filled(p * p, zero, "the Fourier filters")?;
    let mut fb = try_filled(p * p, zero, "the Fourier filters")?;
    for (idx, [fx, fy]) in f.into_iter().enumerate() {
        fa[idx] = (fx - i * fy) * (0.5 * scale);
        fb[idx] = (fx + i * fy) * (0.5 * scale);
    }
    Ok((fa, fb))
}

/// Gerchberg's iteration filters: the least-squares filters (those of the spectrum, or the
/// least-squares inverse when the last pass is Wiener's) times the model slopes
/// (Gx + i Gy) / h, multiplied once here instead of over the spectrum every iteration.
fn gerchberg_filters(
    model: Model,
    inverted: Model,
    wiener: bool,
    fa: &[Complex64],
    fb: &[Complex64],
    p: usize,
    h: f64,
) -> Result<(Vec<Complex64>, Vec<Complex64>)> {
    let (scale, zero, i) = (1.0 / (p * p) as f64, Complex64::default(), Complex64::new(0.0, 1.0));
    let (mut la, mut lb) =
        (try_filled(p * p, zero, "the Fourier filters")?, try_filled(p * p, zero, "the Fourier filters")?);
    for kx in 0..p {
        for ky in 0..p {
            let idx = kx * p + ky;
            let (a, b) = if wiener {
                let (fx, fy) = filters(inverted, kx, ky, p, h);
                ((fx - i * fy) * (0.5 * scale), (fx + i * fy) * (0.5 * scale))
            } else {
                (fa[idx], fb[idx])
            };
            let (gx, gy) = transfer(model, kx, ky, p);
            let model_slopes = (gx + i * gy) / h;
            (la[idx], lb[idx]) = (a * model_slopes, b * model_slopes);
        }
    }
    Ok((la, lb))
}

/// |G|² below this is a mode no slope sees (piston, Fried's waffle): its filter is 0. A seen
/// mode next to an unseen one has |G|² of about (2π/P)² (3.7e-8 at the largest P, 2 MAX_N);
/// an unseen one is 0 up to rounding.
const UNSEEN_DENOMINATOR: f64 = 1e-12;

/// The filters Fx, Fy with Φ̂ = Fx Ŝx + Fy Ŝy (pitch h, no 1/P²) of the model the filter
/// inverts.
fn filters(model: Model, kx: usize, ky: usize, p: usize, h: f64) -> (Complex64, Complex64) {
    let (gx, gy) = transfer(model, kx, ky, p);
    let den = gx.norm_sqr() + gy.norm_sqr();
    if den < UNSEEN_DENOMINATOR {
        return (Complex64::new(0.0, 0.0), Complex64::new(0.0, 0.0));
    }
    match model {
        Model::Southwell => {
            let (u, v) = (2.0 * PI * kx as f64 / p as f64, 2.0 * PI * ky as f64 / p as f64);
            let one = Complex64::new(1.0, 0.0);
            let (dx, dy) = ((one + cis(u)) * 0.5, (one + cis(v)) * 0.5);
            (gx.conj() * dx * (h / den), gy.conj() * dy * (h / den))
        }
        _ => (gx.conj() * (h / den), gy.conj() * (h / den)),
    }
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
            self.phase_spectrum(e, s, self.p, fa, fb);
            self.inverse_complex(e, s);
            // The measured slopes over the model's; every other entry keeps the model's.
            lay_measured(plan, sx, sy, &mut s.buf, false, limit);
        }
        self.phase_spectrum(e, s, self.p / 2 + 1, &e.fa, &e.fb);
        self.inverse_real(e, s);
        Ok(true)
    }

    /// s.buf (torus slopes, row-major) -> s.tmp (phase spectrum, or with Gerchberg's
    /// iteration filters its model slopes' spectrum; transposed layout [kx][ky]), for the
    /// first `rows` values of kx.
    fn phase_spectrum<T: Real>(
        &self,
        e: &Engine<T>,
        s: &mut Scratch<T>,
        rows: usize,
        fa: &[Complex<T>],
        fb: &[Complex<T>],
    ) {
        let p = self.p;
        rows_fft(&*e.fwd, &mut s.buf, p, &mut s.fft, &mut s.fft2, s.two);
        transpose_split(&s.buf, &mut s.tmp, p, p, s.two);
        rows_fft(&*e.fwd, &mut s.tmp, p, &mut s.fft, &mut s.fft2, s.two);
        // Φ̂(k) = Ẑ(k) fa(k) + conj(Ẑ(-k)) fb(k); -k = ((p - kx) % p, (p - ky) % p).
        let spectrum = &s.tmp;
        let filter = |first: usize, out: &mut [Complex<T>]| {
            for (i, o) in out.chunks_exact_mut(p).enumerate() {
                let kx = first + i;
                let nkx = (p - kx) % p;
                let (z, zn) = (&spectrum[kx * p..(kx + 1) * p], &spectrum[nkx * p..(nkx + 1) * p]);
                let (fa, fb) = (&fa[kx * p..(kx + 1) * p], &fb[kx * p..(kx + 1) * p]);
                o[0] = z[0] * fa[0] + zn[0].conj() * fb[0];
                for ky in 1..p {
                    o[ky] = z[ky] * fa[ky] + zn[p - ky].conj() * fb[ky];
                }
            }
        };
        let out = &mut s.buf[..rows * p];
        if s.two {
            let (lo, hi) = out.split_at_mut(rows / 2 * p);
            par::both(|| filter(0, lo), || filter(rows / 2, hi));
        } else {
            filter(0, out);
        }
        std::mem::swap(&mut s.buf, &mut s.tmp);
    }

    /// s.tmp (spectrum, transposed layout) -> s.buf (complex field, row-major).
    fn inverse_complex<T: Real>(&self, e: &Engine<T>, s: &mut Scratch<T>) {
        let p = self.p;
        rows_fft(&*e.inv, &mut s.tmp, p, &mut s.fft, &mut s.fft2, s.two);
        transpose_split(&s.tmp, &mut s.buf, p, p, s.two);
        rows_fft(&*e.inv, &mut s.buf, p, &mut s.fft, &mut s.fft2, s.two);
    }

    /// s.tmp (Hermitian spectrum, transposed layout, rows kx = 0..=P/2 used) -> s.grid
    /// (real phase, row-major): complex inverse along y on the half spectrum, then a
    /// real-output inverse along x.
    fn inverse_real<T: Real>(&self, e: &Engine<T>, s: &mut Scratch<T>) {
        let p = self.p;
        let h = p / 2 + 1;
        rows_fft(&*e.inv, &mut s.tmp[..h * p], p, &mut s.fft, &mut s.fft2, s.two);
        transpose_split(&s.tmp[..h * p], &mut s.half, p, h, s.two);
        let inverse = |half: &mut [Complex<T>], grid: &mut [T], c2r: &mut [Complex<T>]| {
            for (row, out) in half.chunks_exact_mut(h).zip(grid.chunks_exact_mut(p)) {
                // Exactly real in theory at kx = 0 (and P/2 for even P); drop the rounding.
                row[0].im = T::zero();
                if p.is_multiple_of(2) {
                    row[h - 1].im = T::zero();
                }
                e.inv_real.process_with_scratch(row, out, c2r).expect("buffer sizes fixed at construction");
            }
        };
        if s.two {
            let mid = p / 2;
            let (half_lo, half_hi) = s.half.split_at_mut(mid * h);
            let (grid_lo, grid_hi) = s.grid.split_at_mut(mid * p);
            let (c2r, c2r2) = (&mut s.c2r, &mut s.c2r2);
            par::both(|| inverse(half_lo, grid_lo, c2r), || inverse(half_hi, grid_hi, c2r2));
        } else {
            inverse(&mut s.half, &mut s.grid, &mut s.c2r);
        }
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

/// Writes the measured slopes, extended entries and loop corrections of `plan` into
/// `buf`. Returns false if a measured slope is not finite or not below `limit` in size.
fn lay_slopes<T: Real, S: Value>(
    plan: &Plan,
    sx: &[S],
    sy: &[S],
    buf: &mut [Complex<T>],
    line_sums: &mut [f64],
    limit: f64,
) -> bool {
    let finite = lay_measured(plan, sx, sy, buf, true, limit);
    for (field, imag) in [(&plan.x, false), (&plan.y, true)] {
        for (dst, terms) in &field.copies {
            let value: f64 = field.terms[terms.start as usize..terms.end as usize]
                .iter()
                .map(|t| {
                    t.weight * if t.other != imag { buf[t.src as usize].im.f() } else { buf[t.src as usize].re.f() }
                })
                .sum();
            *part(&mut buf[*dst as usize], imag) = T::of(value);
        }
    }
    for (field, imag) in [(&plan.x, false), (&plan.y, true)] {
        if field.loops.is_empty() {
            continue;
        }
        // Every line's sum in one pass in memory order: columns as a vector of running
        // sums added row by row (summing each column down its stride was, at N = 512,
        // most of the extension's cost over periodic), rows in eight partial sums.
        let p = line_sums.len();
        line_sums.fill(0.0);
        for (r, row) in buf.chunks_exact_mut(p).enumerate() {
            if field.column_loops {
                for (sum, z) in line_sums.iter_mut().zip(row.iter_mut()) {
                    *sum += part(z, imag).f();
                }
            } else {
                let mut acc = [0.0f64; 8];
                for (k, z) in row.iter_mut().enumerate() {
                    acc[k % 8] += part(z, imag).f();
                }
                line_sums[r] = acc.iter().sum();
            }
        }
        for (line, receivers) in &field.loops {
            let share = T::of(-line_sums[*line as usize] / receivers.len() as f64);
            for &r in receivers {
                let z = part(&mut buf[r as usize], imag);
                *z = *z + share;
            }
        }
    }
    finite
}

/// Writes the measured slopes of `plan` into `buf`, by its segments where it has them,
/// else field by field; with `fresh`, zeros everywhere else, without, every entry part not
/// measured keeps its value (Gerchberg's model slopes). Returns false if a measured slope
/// is not finite.
fn lay_measured<T: Real, S: Value>(
    plan: &Plan,
    sx: &[S],
    sy: &[S],
    buf: &mut [Complex<T>],
    fresh: bool,
    limit: f64,
) -> bool {
    match (&plan.segments, fresh) {
        (Some(segments), true) => lay_segments::<T, S, true>(segments, sx, sy, buf, limit),
        (Some(segments), false) => lay_segments::<T, S, false>(segments, sx, sy, buf, limit),
        (None, _) => {
            if fresh {
                buf.fill(Complex::new(T::zero(), T::zero()));
            }
            lay_fields(plan, sx, sy, buf, limit)
        }
    }
}

/// True for a slope the transforms cannot take directly: NaN (which fails every
/// comparison, hence the negated one), an infinity, or a finite value above `limit`.
#[inline(always)]
#[allow(clippy::neg_cmp_op_on_partial_ord)]
fn unusable(v: f64, limit: f64) -> bool {
    !(v.abs() <= limit)
}

/// `lay_measured` by segments, `FRESH` its `fresh` (the same values as `lay_fields`).
fn lay_segments<T: Real, S: Value, const FRESH: bool>(
    segments: &[Segment],
    sx: &[S],
    sy: &[S],
    buf: &mut [Complex<T>],
    limit: f64,
) -> bool {
    // The check rides in the copy loops (a boolean OR, no latency chain): !(|v| <= limit)
    // is true for NaN, infinities and the finite slopes too large to transform directly.
    let mut bad = false;
    let mut at = 0;
    for seg in segments {
        let (len, zero) = (seg.len as usize, T::zero());
        let out = &mut buf[at..at + len];
        at += len;
        match (seg.x != NONE, seg.y != NONE) {
            (true, true) => {
                let (xs, ys) = (&sx[seg.x as usize..][..len], &sy[seg.y as usize..][..len]);
                for ((z, a), b) in out.iter_mut().zip(xs).zip(ys) {
                    let (a, b) = (a.f(), b.f());
                    bad |= unusable(a, limit) | unusable(b, limit);
                    *z = Complex::new(T::of(a), T::of(b));
                }
            }
            (true, false) => {
                for (z, a) in out.iter_mut().zip(&sx[seg.x as usize..][..len]) {
                    let a = a.f();
                    bad |= unusable(a, limit);
                    *z = Complex::new(T::of(a), if FRESH { zero } else { z.im });
                }
            }
            (false, true) => {
                for (z, b) in out.iter_mut().zip(&sy[seg.y as usize..][..len]) {
                    let b = b.f();
                    bad |= unusable(b, limit);
                    *z = Complex::new(if FRESH { zero } else { z.re }, T::of(b));
                }
            }
            (false, false) => {
                if FRESH {
                    out.fill(Complex::new(zero, zero))
                }
            }
        }
    }
    !bad
}

/// `lay_measured` field by field: each run of measured slopes into its part of the entries
/// (the mirror plan, whose runs flip signs and run backwards). Returns false if a measured
/// slope is not finite.
fn lay_fields<T: Real, S: Value>(plan: &Plan, sx: &[S], sy: &[S], buf: &mut [Complex<T>], limit: f64) -> bool {
    // A boolean OR has no latency chain (a float sum would), so this check is ~free.
    let mut bad = false;
    for (runs, src, imag) in [(&plan.x.runs, sx, false), (&plan.y.runs, sy, true)] {
        for run in runs {
            let values = &src[run.src as usize..(run.src + run.len) as usize];
            bad |= values.iter().fold(false, |b, v| b | unusable(v.f(), limit));
            if run.step == 1 {
                let d = run.dst as usize;
                for (z, &v) in buf[d..d + values.len()].iter_mut().zip(values) {
                    *part(z, imag) = T::of(run.sign * v.f());
                }
            } else {
                let mut d = run.dst as isize;
                for &v in values {
                    *part(&mut buf[d as usize], imag) = T::of(run.sign * v.f());
                    d += run.step as isize;
                }
            }
        }
    }
    !bad
}

#[inline(always)]
fn part<T>(z: &mut Complex<T>, imag: bool) -> &mut T {
    if imag { &mut z.im } else { &mut z.re }
}

/// Full periodic input (N, N): every torus slope measured.
fn full_periodic_plan(n: usize) -> Result<Plan> {
    let field = || -> Result<FieldPlan> {
        let known = try_collect((0..n * n).map(|k| Known { src: k as u32, dst: k as u32, sign: 1.0 }), PLAN)?;
        Ok(FieldPlan { known, ..Default::default() })
    };
    Plan::new(field()?, field()?, n)
}

/// P = N torus. Measured slopes (the geometry's valid ones; Southwell+Hudgin model: the
/// valid edges of the averaged slopes) sit at the torus index of their (row, col); with
/// `extend`, the extension method fills the rest.
fn torus_plan(g: &Geometry, model: Model, extend: bool) -> Result<Plan> {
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
fn mirror_plan(g: &Geometry) -> Result<Plan> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::reconstructor::Reconstructor;
    use crate::core::testing::{circle, frames, lcg, least_squares, max_diff, slopes_of};
    use ndarray::{Array2, Array3};

    /// Band-limited periodic phase on an n-torus: (amplitude, kx, ky, phase) modes.
    const MODES: [(f64, f64, f64, f64); 3] = [(1.0, 1.0, 0.0, 0.3), (0.5, -1.0, 2.0, 1.9), (0.25, 3.0, 1.0, 1.0)];

    fn periodic_phase(n: usize) -> Array2<f64> {
        Array2::from_shape_fn((n, n), |(r, c)| {
            let (y, x) = (2.0 * PI * r as f64 / n as f64, 2.0 * PI * c as f64 / n as f64);
            MODES.iter().map(|&(a, kx, ky, ph)| a * (kx * x + ky * y + ph).sin()).sum()
        })
    }

    fn reconstruct(f: &Fourier, sx: &Array3<f64>, sy: &Array3<f64>) -> Array3<f64> {
        let n = f.geometry().n();
        let mut out = Array3::zeros((sx.shape()[0], n, n));
        f.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap();
        out
    }

    /// `p` at the valid points with the unseen modes removed (piston; for Fried the two
    /// checkerboard sublattices' means), NaN elsewhere: what an exact reconstructor returns.
    fn expected(g: &Geometry, p: &Array2<f64>) -> Array3<f64> {
        let labels = g.null_space_labels().unwrap();
        let mut v: Vec<f64> = g.phase_points().iter().map(|&k| p.as_slice().unwrap()[k as usize]).collect();
        labels.remove(&mut v, &mut Vec::new());
        let mut out = Array3::from_elem((1, g.n(), g.n()), f64::NAN);
        g.scatter_phase(&v, &mut out.view_mut(), 0);
        out
    }

    fn assert_close(got: &Array3<f64>, want: &Array3<f64>, tol: f64, what: &str) {
        let (diff, scale) = max_diff(got, want);
        assert!(diff <= tol * scale.max(1.0), "{what}: max error {diff:.3e} (scale {scale:.3e})");
    }

    #[test]
    fn periodic_is_exact_on_a_band_limited_periodic_phase_in_every_geometry() {
        let (n, h) = (16, 0.7);
        let p = periodic_phase(n);
        let at = |r: usize, c: usize| p[[r % n, c % n]];
        for kind in [Kind::Fried, Kind::Hudgin, Kind::Southwell] {
            let g = Geometry::new(kind, n, None, h).unwrap();
            // Full-torus slopes of each periodic model (eqs. 1-3 with wrap-around).
            let (sx, sy) = match kind {
                Kind::Hudgin => (
                    Array3::from_shape_fn((1, n, n), |(_, r, c)| (at(r, c + 1) - at(r, c)) / h),
                    Array3::from_shape_fn((1, n, n), |(_, r, c)| (at(r + 1, c) - at(r, c)) / h),
                ),
                Kind::Fried => (
                    Array3::from_shape_fn((1, n, n), |(_, r, c)| {
                        (at(r, c + 1) + at(r + 1, c + 1) - at(r, c) - at(r + 1, c)) / (2.0 * h)
                    }),
                    Array3::from_shape_fn((1, n, n), |(_, r, c)| {
                        (at(r + 1, c) + at(r + 1, c + 1) - at(r, c) - at(r, c + 1)) / (2.0 * h)
                    }),
                ),
                // Southwell: per mode, (s[c] + s[c+1]) / 2 = (p[c+1] - p[c]) / h gives
                // s = 2 tan(u/2) cos(...) a / h for p = a sin(...), u = 2π kx / n.
                Kind::Southwell => {
                    let slope = |along_x: bool| {
                        Array3::from_shape_fn((1, n, n), |(_, r, c)| {
                            let (y, x) = (2.0 * PI * r as f64 / n as f64, 2.0 * PI * c as f64 / n as f64);
                            MODES
                                .iter()
                                .map(|&(a, kx, ky, ph)| {
                                    let k = if along_x { kx } else { ky };
                                    2.0 * (PI * k / n as f64).tan() * a * (kx * x + ky * y + ph).cos() / h
                                })
                                .sum()
                        })
                    };
                    (slope(true), slope(false))
                }
            };
            let f = Fourier::new(&g, Boundary::Periodic, None).unwrap();
            assert_close(&reconstruct(&f, &sx, &sy), &expected(&g, &p), 1e-10, kind.name());
        }
    }

    #[test]
    fn extension_is_exact_on_the_square() {
        // Hudgin: any phase; Fried: polynomials (the boundary-row estimate; plain copies
        // were not); Southwell: where eq. 3 holds exactly (a quadratic's gradients).
        let n = 11;
        let h = 0.6;
        let rough =
            Array2::from_shape_fn((n, n), |(r, c)| ((r * 7 + c * 3) as f64 * 0.61).sin() + 0.02 * (r * c) as f64);
        let quartic = Array2::from_shape_fn((n, n), |(r, c)| {
            let (y, x) = (r as f64 * h, c as f64 * h);
            0.01 * x.powi(4) + 0.02 * y.powi(4) - 0.05 * x * y * y + x
        });
        for (kind, p) in [(Kind::Hudgin, &rough), (Kind::Fried, &quartic)] {
            let g = Geometry::new(kind, n, None, h).unwrap();
            let (sx, sy) = slopes_of(&g, p);
            let f = Fourier::new(&g, Boundary::Extension, None).unwrap();
            assert_close(&reconstruct(&f, &sx, &sy), &expected(&g, p), 1e-10, kind.name());
        }
        let g = Geometry::new(Kind::Southwell, n, None, h).unwrap();
        let q = |r: usize, c: usize| {
            let (y, x) = (r as f64 * h, c as f64 * h);
            (0.3 * x * x - 1.1 * x * y + 0.7 * y * y + 2.0 * x, 0.6 * x - 1.1 * y + 2.0, -1.1 * x + 1.4 * y)
        };
        let p = Array2::from_shape_fn((n, n), |(r, c)| q(r, c).0);
        let sx = Array3::from_shape_fn((1, n, n), |(_, r, c)| q(r, c).1);
        let sy = Array3::from_shape_fn((1, n, n), |(_, r, c)| q(r, c).2);
        let f = Fourier::new(&g, Boundary::Extension, None).unwrap();
        assert_close(&reconstruct(&f, &sx, &sy), &expected(&g, &p), 1e-10, "southwell");
    }

    #[test]
    fn extension_is_exact_for_a_quadratic_on_a_circular_pupil() {
        for n in [6, 11, 16] {
            let mask = circle(n, 0.0);
            let p = Array2::from_shape_fn((n, n), |(r, c)| {
                let (y, x) = (r as f64 * 0.7, c as f64 * 0.7);
                0.3 * x * x - 1.1 * x * y + 0.7 * y * y + 2.0 * x - y
            });
            for kind in [Kind::Fried, Kind::Hudgin] {
                let g = Geometry::new(kind, n, Some(&mask), 0.7).unwrap();
                let (sx, sy) = slopes_of(&g, &p);
                let f = Fourier::new(&g, Boundary::Extension, None).unwrap();
                assert_close(&reconstruct(&f, &sx, &sy), &expected(&g, &p), 1e-10, kind.name());
            }
        }
    }

    #[test]
    fn mirror_equals_least_squares_for_hudgin_and_southwell_and_is_close_for_fried() {
        // Any slopes for Hudgin and Southwell (the even extension is the least-squares
        // problem); Fried's seam cells are approximate: slopes of a smooth phase.
        for kind in [Kind::Hudgin, Kind::Southwell] {
            let g = Geometry::new(kind, 9, None, 1.3).unwrap();
            let (sx, sy) = frames(&g, &lcg(kind as u64, g.n_slopes()));
            let f = Fourier::new(&g, Boundary::Mirror, None).unwrap();
            assert_close(&reconstruct(&f, &sx, &sy), &least_squares(&g, &sx, &sy), 1e-9, kind.name());
        }
        let g = Geometry::new(Kind::Fried, 16, None, 1.0).unwrap();
        let p = Array2::from_shape_fn((16, 16), |(r, c)| {
            (0.21 * c as f64 + 0.1).sin() + (0.17 * r as f64 - 0.13 * c as f64).cos()
        });
        let (sx, sy) = slopes_of(&g, &p);
        let f = Fourier::new(&g, Boundary::Mirror, None).unwrap();
        assert_close(&reconstruct(&f, &sx, &sy), &least_squares(&g, &sx, &sy), 0.05, "fried");
    }

    #[test]
    fn gerchberg_approaches_least_squares_on_a_pupil() {
        // Inconsistent (random) slopes on an annulus: the error to least squares falls as
        // the iterations grow, in every geometry.
        let n = 12;
        let mask = circle(n, 0.3);
        for kind in [Kind::Fried, Kind::Hudgin, Kind::Southwell] {
            let g = Geometry::new(kind, n, Some(&mask), 1.0).unwrap();
            let (sx, sy) = frames(&g, &lcg(7, g.n_slopes()));
            let lsq = least_squares(&g, &sx, &sy);
            let errors: Vec<f64> = [0, 10, 200]
                .iter()
                .map(|&it| {
                    let f = Fourier::new(&g, Boundary::Gerchberg, Some(it)).unwrap();
                    max_diff(&reconstruct(&f, &sx, &sy), &lsq).0
                })
                .collect();
            assert!(errors[2] < 0.5 * errors[1] && errors[1] < errors[0], "{kind:?}: {errors:?}");
        }
    }

    /// trace(R Rᵀ) / N² of a periodic filter on full-torus input, from unit slopes.
    fn periodic_noise(f: &Fourier) -> f64 {
        let n = f.geometry().n();
        let m = 2 * n * n;
        let sx = Array3::from_shape_fn((m, n, n), |(q, r, c)| if q == r * n + c { 1.0 } else { 0.0 });
        let sy = Array3::from_shape_fn((m, n, n), |(q, r, c)| if q == n * n + r * n + c { 1.0 } else { 0.0 });
        reconstruct(f, &sx, &sy).iter().map(|v| v * v).sum::<f64>() / (n * n) as f64
    }

    #[test]
    fn fried_filters_noise_propagation_matches_theory() {
        // A periodic filter F = h conj(G) / |G|² is circulant: unit white noise on all 2N²
        // torus slopes gives trace(R Rᵀ) = h² Σ_{|G|² > 0} 1 / |G|² (Parseval); waffle and
        // piston, where |G|² = 0, are removed. The modified-Hudgin |G|² is Hudgin's with the
        // zeroed row and column: it never comes near 0 at waffle, so it propagates less.
        let (n, h) = (8, 0.9);
        let g = Geometry::new(Kind::Fried, n, None, h).unwrap();
        let mut theory = [0.0; 2];
        for kx in 0..n {
            for ky in 0..n {
                for (t, model) in theory.iter_mut().zip([Model::Fried, Model::ModifiedHudgin]) {
                    let (gx, gy) = transfer(model, kx, ky, n);
                    let den = gx.norm_sqr() + gy.norm_sqr();
                    if den > 1e-12 {
                        *t += h * h / den / (n * n) as f64;
                    }
                }
            }
        }
        for (filter, want) in [(Filter::LeastSquares, theory[0]), (Filter::ModifiedHudgin, theory[1])] {
            let opts = Options { boundary: Boundary::Periodic, filter, ..Default::default() };
            let got = periodic_noise(&Fourier::build(&g, &opts).unwrap());
            assert!((got - want).abs() < 1e-12 * want, "{filter:?}: {got} vs {want}");
        }
        assert!(theory[1] < 0.7 * theory[0], "modified Hudgin {} vs least squares {}", theory[1], theory[0]);
    }

    #[test]
    fn modified_hudgin_is_exact_for_a_phase_along_one_axis() {
        // p(x) only: v = 0, where the half-pitch shift e^{iv/2} is 1 and the Fried cell
        // average of two equal rows is the row's difference: the filter is exact.
        let (n, h) = (12, 0.5);
        let g = Geometry::new(Kind::Fried, n, None, h).unwrap();
        let opts = Options { boundary: Boundary::Periodic, filter: Filter::ModifiedHudgin, ..Default::default() };
        let f = Fourier::build(&g, &opts).unwrap();
        for along_x in [true, false] {
            let p = Array2::from_shape_fn((n, n), |(r, c)| {
                let t = 2.0 * PI * (if along_x { c } else { r }) as f64 / n as f64;
                t.sin() + 0.3 * (2.0 * t + 0.4).cos()
            });
            let at = |r: usize, c: usize| p[[r % n, c % n]];
            let sx = Array3::from_shape_fn((1, n, n), |(_, r, c)| {
                (at(r, c + 1) + at(r + 1, c + 1) - at(r, c) - at(r + 1, c)) / (2.0 * h)
            });
            let sy = Array3::from_shape_fn((1, n, n), |(_, r, c)| {
                (at(r + 1, c) + at(r + 1, c + 1) - at(r, c) - at(r, c + 1)) / (2.0 * h)
            });
            assert_close(&reconstruct(&f, &sx, &sy), &expected(&g, &p), 1e-10, "modified Hudgin");
        }
    }

    #[test]
    fn iterations_zero_frames_and_stop() {
        let g = Geometry::new(Kind::Hudgin, 8, None, 1.0).unwrap();
        assert!(Fourier::new(&g, Boundary::Extension, Some(3)).is_err());
        assert!(Fourier::new(&g, Boundary::Gerchberg, Some(MAX_ITERATIONS + 1)).is_err());
        assert_eq!(Fourier::new(&g, Boundary::Gerchberg, None).unwrap().iterations(), DEFAULT_ITERATIONS);
        let f = Fourier::new(&g, Boundary::Gerchberg, Some(MAX_ITERATIONS)).unwrap();
        let (sx, sy) = (Array3::zeros((0, 8, 7)), Array3::zeros((0, 7, 8)));
        f.reconstruct(sx.view(), sy.view(), Array3::zeros((0, 8, 8)).view_mut()).unwrap();
        let (sx, sy) = frames(&g, &lcg(1, g.n_slopes()));
        let mut out = Array3::zeros((1, 8, 8));
        let stop = || true;
        assert_eq!(f.reconstruct_until(sx.view(), sy.view(), out.view_mut(), &stop), Err(WfError::Interrupted));
    }
}
