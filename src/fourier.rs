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
//! * `Extension` (default): Poyneer's extension method. x-slopes are copied along y (down
//!   their column) from the nearest measured one, y-slopes along x; then in each row of
//!   x-slopes (column of y-slopes) the slopes in the gap, where a whole column (row) has no
//!   measurement, share the value that makes the row (column) sum zero, so every loop
//!   around the torus closes. Exact on the full square for Hudgin and Southwell, for any
//!   phase. Accepts masks.
//! * `Mirror`: even extension of the phase to a 2N x 2N grid (a cosine-transform solve).
//!   For Hudgin and Southwell on the full square this is exactly the least-squares
//!   solution. For Fried the seam cells' slopes along the seam are not measured and are
//!   copied from the neighbouring cell (approximate). No mask.
//! * `Gerchberg`: start from `Extension`, then `iterations` times replace every unmeasured
//!   slope by the slope of the current estimate and reconstruct again. Accepts masks.
//!
//! Output: the phase at the valid points with the modes no slope sees removed (piston per
//! piece, for Fried also waffle), as `LeastSquares` does, and NaN outside the mask.

use crate::error::{Result, WfError};
use crate::geometry::{Geometry, Kind, fmt_shape};
use crate::lstsq::remove_group_means;
use ndarray::{Array2, ArrayView2, ArrayView3, ArrayViewMut3, Axis};
use rustfft::num_complex::Complex64;
use rustfft::{Fft, FftPlanner};
use std::f64::consts::PI;
use std::str::FromStr;
use std::sync::{Arc, Mutex};

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Boundary {
    Periodic,
    Extension,
    Mirror,
    Gerchberg,
}

impl Boundary {
    pub fn name(self) -> &'static str {
        match self {
            Boundary::Periodic => "periodic",
            Boundary::Extension => "extension",
            Boundary::Mirror => "mirror",
            Boundary::Gerchberg => "gerchberg",
        }
    }
    pub fn accepts_mask(self) -> bool {
        matches!(self, Boundary::Extension | Boundary::Gerchberg)
    }
}

impl FromStr for Boundary {
    type Err = WfError;
    fn from_str(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "periodic" => Ok(Boundary::Periodic),
            "extension" => Ok(Boundary::Extension),
            "mirror" => Ok(Boundary::Mirror),
            "gerchberg" => Ok(Boundary::Gerchberg),
            _ => Err(WfError::UnknownName {
                what: "Fourier boundary",
                expected: "'periodic', 'extension', 'mirror', 'gerchberg'",
                got: s.to_string(),
            }),
        }
    }
}

/// One measured slope: input position (row, col) -> torus index, with a sign.
#[derive(Clone, Copy)]
struct Known {
    r: u32,
    c: u32,
    dst: u32,
    sign: f64,
}

/// How to lay one slope field (x into the real part, or y into the imaginary part) on the
/// torus: measured entries, then copies, then loop-closing corrections.
#[derive(Default)]
struct FieldPlan {
    known: Vec<Known>,
    /// (dst, src, sign): dst := sign * src, applied after `known`, in order.
    copies: Vec<(u32, u32, f64)>,
    /// For each loop (row of x-slopes, column of y-slopes): its members and the entries
    /// that take the correction (each gets -sum / receivers.len()).
    loops: Vec<(Vec<u32>, Vec<u32>)>,
    /// Torus entries not measured (Gerchberg replaces them).
    unknown: Vec<u32>,
}

struct Plan {
    x: FieldPlan,
    y: FieldPlan,
}

/// Model used on the torus: which transfer functions Gx, Gy.
#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Model {
    Hudgin,
    Fried,
    /// Southwell's averaged relation solved directly (periodic boundary only).
    Southwell,
}

struct Scratch {
    buf: Vec<Complex64>,
    tmp: Vec<Complex64>,
    /// Gerchberg: model slopes of the current estimate.
    model: Vec<Complex64>,
    fft: Vec<Complex64>,
    /// Southwell edge averages, (N, N-1) and (N-1, N).
    ex: Array2<f64>,
    ey: Array2<f64>,
    phase: Vec<f64>,
}

pub struct Fourier {
    geometry: Geometry,
    boundary: Boundary,
    iterations: usize,
    model: Model,
    p: usize,
    fwd: Arc<dyn Fft<f64>>,
    inv: Arc<dyn Fft<f64>>,
    /// Filters in the transposed spectrum layout (index kx * P + ky), 1/P² included:
    /// Φ̂(k) = Ẑ(k) fa(k) + conj(Ẑ(-k)) fb(k) with Ẑ the transform of sx + i sy.
    fa: Vec<Complex64>,
    fb: Vec<Complex64>,
    /// Model slopes from the phase spectrum, (Gx + i Gy) / h (Gerchberg only).
    model_slopes: Vec<Complex64>,
    /// -k index in the transposed layout.
    neg: Vec<u32>,
    plan: Plan,
    /// Plan for periodic input of full shape (N, N) (Fried and Hudgin, periodic only).
    full_plan: Option<Plan>,
    groups: Vec<Vec<usize>>,
    scratch: Mutex<Scratch>,
}

/// Gx, Gy of the torus model at (u, v).
fn transfer(model: Model, u: f64, v: f64) -> (Complex64, Complex64) {
    let e = |t: f64| Complex64::new(t.cos(), t.sin());
    let one = Complex64::new(1.0, 0.0);
    match model {
        Model::Hudgin | Model::Southwell => (e(u) - one, e(v) - one),
        Model::Fried => ((e(u) - one) * (one + e(v)) * 0.5, (e(v) - one) * (one + e(u)) * 0.5),
    }
}

/// The filters Fx, Fy with Φ̂ = Fx Ŝx + Fy Ŝy (pitch h, no 1/P²).
fn filters(model: Model, u: f64, v: f64, h: f64) -> (Complex64, Complex64) {
    let (gx, gy) = transfer(model, u, v);
    let den = gx.norm_sqr() + gy.norm_sqr();
    if den < 1e-12 {
        return (Complex64::new(0.0, 0.0), Complex64::new(0.0, 0.0));
    }
    match model {
        Model::Southwell => {
            let one = Complex64::new(1.0, 0.0);
            let e = |t: f64| Complex64::new(t.cos(), t.sin());
            let (dx, dy) = ((one + e(u)) * 0.5, (one + e(v)) * 0.5);
            (gx.conj() * dx * (h / den), gy.conj() * dy * (h / den))
        }
        _ => (gx.conj() * (h / den), gy.conj() * (h / den)),
    }
}

impl Fourier {
    pub fn new(g: &Geometry, boundary: Boundary, iterations: usize) -> Result<Self> {
        if g.is_masked() && !boundary.accepts_mask() {
            return Err(WfError::invalid(
                "mask",
                format!(
                    "no mask with boundary '{}' (masks need boundary 'extension' or 'gerchberg')",
                    boundary.name()
                ),
                format!("a mask with {} of {} valid points", g.n_phase(), g.n * g.n),
            ));
        }
        let n = g.n;
        let model = match (g.kind, boundary) {
            (Kind::Fried, _) => Model::Fried,
            (Kind::Southwell, Boundary::Periodic) => Model::Southwell,
            _ => Model::Hudgin,
        };
        let p = if boundary == Boundary::Mirror { 2 * n } else { n };
        let mut planner = FftPlanner::new();
        let fwd = planner.plan_fft_forward(p);
        let inv = planner.plan_fft_inverse(p);
        let scale = 1.0 / (p * p) as f64;
        let mut fa = vec![Complex64::default(); p * p];
        let mut fb = vec![Complex64::default(); p * p];
        let mut model_slopes = vec![Complex64::default(); p * p];
        let mut neg = vec![0u32; p * p];
        let i = Complex64::new(0.0, 1.0);
        for kx in 0..p {
            for ky in 0..p {
                let idx = kx * p + ky;
                let (u, v) = (2.0 * PI * kx as f64 / p as f64, 2.0 * PI * ky as f64 / p as f64);
                let (fx, fy) = filters(model, u, v, g.pitch);
                fa[idx] = (fx - i * fy) * (0.5 * scale);
                fb[idx] = (fx + i * fy) * (0.5 * scale);
                let (gx, gy) = transfer(model, u, v);
                model_slopes[idx] = (gx + i * gy) / g.pitch;
                neg[idx] = (((p - kx) % p) * p + (p - ky) % p) as u32;
            }
        }
        let plan = match boundary {
            Boundary::Mirror => mirror_plan(g),
            _ => torus_plan(g, model, boundary != Boundary::Periodic),
        };
        let full_plan = (boundary == Boundary::Periodic && g.kind != Kind::Southwell).then(|| full_periodic_plan(n));
        let scratch_len = fwd.get_inplace_scratch_len().max(inv.get_inplace_scratch_len());
        let scratch = Scratch {
            buf: vec![Complex64::default(); p * p],
            tmp: vec![Complex64::default(); p * p],
            model: if boundary == Boundary::Gerchberg { vec![Complex64::default(); p * p] } else { Vec::new() },
            fft: vec![Complex64::default(); scratch_len],
            ex: Array2::zeros((n, n - 1)),
            ey: Array2::zeros((n - 1, n)),
            phase: vec![0.0; g.n_phase()],
        };
        Ok(Fourier {
            geometry: g.clone(),
            boundary,
            iterations,
            model,
            p,
            fwd,
            inv,
            fa,
            fb,
            model_slopes,
            neg,
            plan,
            full_plan,
            groups: g.null_space_groups(),
            scratch: Mutex::new(scratch),
        })
    }

    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }
    pub fn boundary(&self) -> Boundary {
        self.boundary
    }
    pub fn iterations(&self) -> usize {
        self.iterations
    }
    /// Side of the periodic grid the FFTs run on.
    pub fn grid(&self) -> usize {
        self.p
    }

    /// Reconstructs each frame of (F, ...) slope stacks into `out` (F, N, N).
    pub fn reconstruct(&self, sx: ArrayView3<f64>, sy: ArrayView3<f64>, mut out: ArrayViewMut3<f64>) -> Result<()> {
        let g = &self.geometry;
        let n = g.n;
        let full = self.full_plan.is_some() && sx.shape()[1..] == [n, n] && sy.shape()[1..] == [n, n];
        let frames = if full { check_full(&sx, &sy, n)? } else { g.check_slopes(&sx, &sy)? };
        g.check_out(&out, frames)?;
        let plan = if full { self.full_plan.as_ref().expect("full plan") } else { &self.plan };
        let mut guard = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let s = &mut *guard;
        let averaged = g.kind == Kind::Southwell && self.model == Model::Hudgin;
        for f in 0..frames {
            let (fx, fy) = (sx.index_axis(Axis(0), f), sy.index_axis(Axis(0), f));
            if averaged {
                for ((r, c), v) in s.ex.indexed_iter_mut() {
                    *v = 0.5 * (fx[[r, c]] + fx[[r, c + 1]]);
                }
                for ((r, c), v) in s.ey.indexed_iter_mut() {
                    *v = 0.5 * (fy[[r, c]] + fy[[r + 1, c]]);
                }
                // Move the edge arrays out so `frame` can borrow the rest of the scratch.
                let ex = std::mem::replace(&mut s.ex, Array2::zeros((0, 0)));
                let ey = std::mem::replace(&mut s.ey, Array2::zeros((0, 0)));
                self.frame(plan, ex.view(), ey.view(), s);
                s.ex = ex;
                s.ey = ey;
            } else {
                self.frame(plan, fx, fy, s);
            }
            let frame_phase = &mut s.phase;
            for (dst, &k) in frame_phase.iter_mut().zip(g.phase_points()) {
                *dst = s.buf[(k / n) * self.p + k % n].re;
            }
            remove_group_means(&self.groups, frame_phase);
            g.scatter_phase(frame_phase, &mut out, f);
        }
        Ok(())
    }

    /// One frame: lay the slopes on the torus, filter, and leave the phase in `s.buf`.
    fn frame(&self, plan: &Plan, sx: ArrayView2<f64>, sy: ArrayView2<f64>, s: &mut Scratch) {
        lay_slopes(plan, sx, sy, &mut s.buf);
        let iterations = if self.boundary == Boundary::Gerchberg { self.iterations } else { 0 };
        for _ in 0..iterations {
            self.phase_spectrum(s);
            // Model slopes of the estimate, back in space, replace the unmeasured ones.
            for (t, m) in s.tmp.iter_mut().zip(&self.model_slopes) {
                *t *= m;
            }
            self.inverse(s);
            s.model.copy_from_slice(&s.buf);
            lay_slopes(plan, sx, sy, &mut s.buf);
            for &k in &plan.x.unknown {
                s.buf[k as usize].re = s.model[k as usize].re;
            }
            for &k in &plan.y.unknown {
                s.buf[k as usize].im = s.model[k as usize].im;
            }
        }
        self.phase_spectrum(s);
        self.inverse(s);
    }

    /// s.buf (torus slopes, row-major) -> s.tmp (phase spectrum, transposed layout).
    fn phase_spectrum(&self, s: &mut Scratch) {
        let p = self.p;
        self.fwd.process_with_scratch(&mut s.buf, &mut s.fft);
        transpose::transpose(&s.buf, &mut s.tmp, p, p);
        self.fwd.process_with_scratch(&mut s.tmp, &mut s.fft);
        for (k, dst) in s.buf.iter_mut().enumerate() {
            *dst = s.tmp[k] * self.fa[k] + s.tmp[self.neg[k] as usize].conj() * self.fb[k];
        }
        std::mem::swap(&mut s.buf, &mut s.tmp);
    }

    /// s.tmp (spectrum, transposed layout) -> s.buf (space, row-major).
    fn inverse(&self, s: &mut Scratch) {
        let p = self.p;
        self.inv.process_with_scratch(&mut s.tmp, &mut s.fft);
        transpose::transpose(&s.tmp, &mut s.buf, p, p);
        self.inv.process_with_scratch(&mut s.buf, &mut s.fft);
    }
}

fn check_full(sx: &ArrayView3<f64>, sy: &ArrayView3<f64>, n: usize) -> Result<usize> {
    let frames = sx.shape()[0];
    if sy.shape()[0] != frames {
        return Err(WfError::invalid(
            "sy",
            format!("the same number of frames as sx ({frames})"),
            format!("{} frames ({})", sy.shape()[0], fmt_shape(sy.shape())),
        ));
    }
    for (name, a) in [("sx", sx), ("sy", sy)] {
        let bad = a.iter().filter(|v| !v.is_finite()).count();
        if bad > 0 {
            return Err(WfError::NonFinite {
                what: format!("{name} (periodic, {n}x{n})"),
                count: bad,
            });
        }
    }
    Ok(frames)
}

/// Writes the measured slopes, copies and loop corrections of `plan` into `buf`.
fn lay_slopes(plan: &Plan, sx: ArrayView2<f64>, sy: ArrayView2<f64>, buf: &mut [Complex64]) {
    buf.iter_mut().for_each(|z| *z = Complex64::default());
    for k in &plan.x.known {
        buf[k.dst as usize].re = k.sign * sx[[k.r as usize, k.c as usize]];
    }
    for k in &plan.y.known {
        buf[k.dst as usize].im = k.sign * sy[[k.r as usize, k.c as usize]];
    }
    for &(d, src, sign) in &plan.x.copies {
        buf[d as usize].re = sign * buf[src as usize].re;
    }
    for &(d, src, sign) in &plan.y.copies {
        buf[d as usize].im = sign * buf[src as usize].im;
    }
    for (members, receivers) in &plan.x.loops {
        let sum: f64 = members.iter().map(|&m| buf[m as usize].re).sum();
        let share = -sum / receivers.len() as f64;
        for &r in receivers {
            buf[r as usize].re += share;
        }
    }
    for (members, receivers) in &plan.y.loops {
        let sum: f64 = members.iter().map(|&m| buf[m as usize].im).sum();
        let share = -sum / receivers.len() as f64;
        for &r in receivers {
            buf[r as usize].im += share;
        }
    }
}

/// Full periodic input (N, N): every torus slope measured.
fn full_periodic_plan(n: usize) -> Plan {
    let field = || FieldPlan {
        known: (0..n * n)
            .map(|k| Known {
                r: (k / n) as u32,
                c: (k % n) as u32,
                dst: k as u32,
                sign: 1.0,
            })
            .collect(),
        ..Default::default()
    };
    Plan { x: field(), y: field() }
}

/// P = N torus. Measured slopes (the geometry's valid ones; Southwell+Hudgin model: the
/// valid edges of the averaged slopes) sit at the torus index of their (row, col); with
/// `extend`, the extension method fills the rest.
fn torus_plan(g: &Geometry, model: Model, extend: bool) -> Plan {
    let n = g.n;
    let ((_, xc), (_, yc)) = match (g.kind, model) {
        (Kind::Southwell, Model::Hudgin) => ((n, n - 1), (n - 1, n)),
        _ => g.slope_shapes(),
    };
    let (xs, ys) = match (g.kind, model) {
        (Kind::Southwell, Model::Hudgin) => g.edge_points(),
        _ => (g.sx_points(), g.sy_points()),
    };
    let known = |pts: &[usize], cols: usize| -> Vec<Known> {
        pts.iter()
            .map(|&k| {
                let (r, c) = (k / cols, k % cols);
                Known {
                    r: r as u32,
                    c: c as u32,
                    dst: (r * n + c) as u32,
                    sign: 1.0,
                }
            })
            .collect()
    };
    let mut x = FieldPlan {
        known: known(xs, xc),
        ..Default::default()
    };
    let mut y = FieldPlan {
        known: known(ys, yc),
        ..Default::default()
    };
    extension_fill(&mut x, n, false, extend);
    extension_fill(&mut y, n, true, extend);
    Plan { x, y }
}

/// The extension method on one field of an n x n torus. For x-slopes (`transposed` false)
/// loops are rows and the extension runs along columns; for y-slopes the other way round.
fn extension_fill(field: &mut FieldPlan, n: usize, transposed: bool, extend: bool) {
    // idx(line, along): torus index of entry `along` of loop `line`.
    let idx = |line: usize, along: usize| if transposed { along * n + line } else { line * n + along };
    let mut measured = vec![false; n * n];
    for k in &field.known {
        measured[k.dst as usize] = true;
    }
    field.unknown = (0..n * n).filter(|&k| !measured[k]).map(|k| k as u32).collect();
    if !extend {
        return;
    }
    // Extension across loops: entry (line, along) copies the nearest measured entry of the
    // same `along` (a column of x-slopes), searching the other lines.
    let mut gap = vec![false; n * n];
    for along in 0..n {
        let have: Vec<usize> = (0..n).filter(|&line| measured[idx(line, along)]).collect();
        for line in 0..n {
            let d = idx(line, along);
            if measured[d] {
                continue;
            }
            match have.iter().min_by_key(|&&l| (l as isize - line as isize).unsigned_abs()) {
                Some(&src_line) => field.copies.push((d as u32, idx(src_line, along) as u32, 1.0)),
                None => gap[d] = true,
            }
        }
    }
    for line in 0..n {
        let members: Vec<u32> = (0..n).map(|a| idx(line, a) as u32).collect();
        let gaps: Vec<u32> = members.iter().copied().filter(|&k| gap[k as usize]).collect();
        let receivers = if gaps.is_empty() {
            members.iter().copied().filter(|&k| !measured[k as usize]).collect()
        } else {
            gaps
        };
        if !receivers.is_empty() {
            field.loops.push((members, receivers));
        }
    }
}

/// P = 2N torus holding the even extension of the phase. Hudgin (and Southwell through its
/// averaged edges): edge differences mirror with a sign flip along their own direction;
/// the seam differences are zero. Fried: cells mirror likewise; the seam cells' slope
/// across the seam is zero and the one along it is copied from the adjacent cell.
fn mirror_plan(g: &Geometry) -> Plan {
    let n = g.n;
    let p = 2 * n;
    let at = |r: usize, c: usize| (r * p + c) as u32;
    let mut x = FieldPlan::default();
    let mut y = FieldPlan::default();
    let push = |f: &mut FieldPlan, r: usize, c: usize, dst: u32, sign: f64| {
        f.known.push(Known {
            r: r as u32,
            c: c as u32,
            dst,
            sign,
        })
    };
    match g.kind {
        Kind::Fried => {
            let m = n - 1; // cells per side
            for r in 0..m {
                for c in 0..m {
                    let (rr, cc) = (p - 2 - r, p - 2 - c);
                    for (dr, dc, sxs, sys) in [(r, c, 1.0, 1.0), (r, cc, -1.0, 1.0), (rr, c, 1.0, -1.0), (rr, cc, -1.0, -1.0)] {
                        push(&mut x, r, c, at(dr, dc), sxs);
                        push(&mut y, r, c, at(dr, dc), sys);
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
                        (false, true) => y.copies.push((at(r, c), at(r, neighbour(c)), 1.0)),
                        (true, false) => x.copies.push((at(r, c), at(neighbour(r), c), 1.0)),
                        _ => {}
                    }
                }
            }
        }
        Kind::Hudgin | Kind::Southwell => {
            // x-edges (N, N-1) and y-edges (N-1, N) of the (averaged, for Southwell) slopes.
            for r in 0..n {
                for c in 0..n - 1 {
                    let (rr, cc) = (p - 1 - r, p - 2 - c);
                    for (dr, dc, sign) in [(r, c, 1.0), (r, cc, -1.0), (rr, c, 1.0), (rr, cc, -1.0)] {
                        push(&mut x, r, c, at(dr, dc), sign);
                    }
                }
            }
            for r in 0..n - 1 {
                for c in 0..n {
                    let (rr, cc) = (p - 2 - r, p - 1 - c);
                    for (dr, dc, sign) in [(r, c, 1.0), (rr, c, -1.0), (r, cc, 1.0), (rr, cc, -1.0)] {
                        push(&mut y, r, c, at(dr, dc), sign);
                    }
                }
            }
        }
    }
    Plan { x, y }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::Array3;

    /// Band-limited periodic phase on an n-torus.
    fn periodic_phase(n: usize) -> Array2<f64> {
        Array2::from_shape_fn((n, n), |(r, c)| {
            let (y, x) = (2.0 * PI * r as f64 / n as f64, 2.0 * PI * c as f64 / n as f64);
            (x + 0.3).sin() + 0.5 * (2.0 * y - x).cos() + 0.25 * (3.0 * x + y + 1.0).sin()
        })
    }

    #[test]
    fn hudgin_periodic_full_differences_are_exact() {
        let n = 16;
        let p = periodic_phase(n);
        let sx = Array3::from_shape_fn((1, n, n), |(_, r, c)| p[[r, (c + 1) % n]] - p[[r, c]]);
        let sy = Array3::from_shape_fn((1, n, n), |(_, r, c)| p[[(r + 1) % n, c]] - p[[r, c]]);
        let g = Geometry::new(Kind::Hudgin, n, None, 1.0).unwrap();
        let f = Fourier::new(&g, Boundary::Periodic, 0).unwrap();
        let mut out = Array3::zeros((1, n, n));
        f.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap();
        let mean = p.mean().unwrap();
        for ((_, r, c), v) in out.indexed_iter() {
            assert!((v - (p[[r, c]] - mean)).abs() < 1e-10);
        }
    }

    #[test]
    fn hudgin_extension_is_exact_on_the_square_for_any_phase() {
        let n = 11;
        let p = Array2::from_shape_fn((n, n), |(r, c)| ((r * 7 + c * 3) as f64 * 0.61).sin() + 0.02 * (r * c) as f64);
        let sx = Array3::from_shape_fn((1, n, n - 1), |(_, r, c)| p[[r, c + 1]] - p[[r, c]]);
        let sy = Array3::from_shape_fn((1, n - 1, n), |(_, r, c)| p[[r + 1, c]] - p[[r, c]]);
        let g = Geometry::new(Kind::Hudgin, n, None, 1.0).unwrap();
        let f = Fourier::new(&g, Boundary::Extension, 0).unwrap();
        let mut out = Array3::zeros((1, n, n));
        f.reconstruct(sx.view(), sy.view(), out.view_mut()).unwrap();
        let mean = p.mean().unwrap();
        for ((_, r, c), v) in out.indexed_iter() {
            assert!((v - (p[[r, c]] - mean)).abs() < 1e-10);
        }
    }
}
