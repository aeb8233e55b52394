//! Laying one frame's slopes on the torus by its plan: the measured slopes (by segments
//! where the plan has them), the extended entries and the loop-closing corrections.

use crate::core::reconstructor::Value;
use crate::fourier::engine::Real;
use crate::fourier::plan::{NONE, Plan, Segment};
use rustfft::num_complex::Complex;

/// Writes the measured slopes, extended entries and loop corrections of `plan` into
/// `buf`. Returns false if a measured slope is not finite or not below `limit` in size.
pub(super) fn lay_slopes<T: Real, S: Value>(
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
pub(super) fn lay_measured<T: Real, S: Value>(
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
