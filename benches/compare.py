"""Side-by-side timings of wfrecon against the numpy/scipy way, in one process: the
numpy/scipy/pyfftw baselines and the plotting harness. Not part of the installed package
(it is a development tool, like `cargo bench`); `wfrecon bench` in a source checkout runs it.

    OPENBLAS_NUM_THREADS=1 python benches/compare.py [--quick] [--only lsq,fourier] [--plot PNG]
    wfrecon bench [--quick] [--only lsq,fourier] [--plot PNG]      (the same, from a checkout)

Prints medians and ratios (baseline time / wfrecon time: > 1 means wfrecon is faster).
BLAS is limited to one thread (threadpoolctl; benches/compare.py also sets
OPENBLAS_NUM_THREADS=1 before numpy loads): threaded OpenBLAS thrashes on these 2-core
machines, and a one-thread BLAS is the honest baseline for a per-frame loop.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import time
from pathlib import Path

import numpy as np

import wfrecon as wfr
from wfrecon import metrics


def median_time(fn, repeat: int, warmup: int = 1) -> float:
    for _ in range(warmup):
        fn()
    samples = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


def paired_medians(fa, fb, blocks: int, calls: int = 6) -> tuple[float, float]:
    """Median per-call times of two calls run in alternating blocks of `calls` (the
    machine's slow spells hit both), each block's first call left out: it finds the other
    call's data in the caches, where a real-time loop repeating one call does not."""
    ta: list[float] = []
    tb: list[float] = []
    for _ in range(blocks):
        for fn, samples in ((fa, ta), (fb, tb)):
            fn()
            for _ in range(calls - 1):
                t0 = time.perf_counter()
                fn()
                samples.append(time.perf_counter() - t0)
    return statistics.median(ta), statistics.median(tb)


def fmt(t: float) -> str:
    if t >= 1:
        return f"{t:.2f} s"
    if t >= 1e-3:
        return f"{t * 1e3:.2f} ms"
    return f"{t * 1e6:.1f} µs"


ROWS: list[tuple[str, str, float, float]] = []


def row(what: str, size: str, ours: float, theirs: float, baseline: str) -> None:
    ROWS.append((what, size, ours, theirs))
    ratio = theirs / ours
    shown = f"{ratio:.1f}x" if ratio >= 1 else f"{ratio:.2f}x"  # 0.13x, not 0.1x, for the slower rows
    print(f"| {what} | {size} | {fmt(ours)} | {baseline} {fmt(theirs)} | {shown} |", flush=True)


def slopes_for(g: wfr.Geometry, rng, frames: int | None = None):
    (xr, xc), (yr, yc) = g.slope_shapes
    lead = () if frames is None else (frames,)
    return rng.normal(size=lead + (xr, xc)), rng.normal(size=lead + (yr, yc))


def bench_lsq(quick: bool) -> None:
    rng = np.random.default_rng(0)
    sizes = [16, 32] if quick else [16, 32, 48]
    for n in sizes:
        g = wfr.Geometry("hudgin", n)
        A, D = g.operators()
        Ad, Dd = A.toarray(), D.toarray()
        reps = 3 if n >= 48 else 5
        ours = median_time(lambda: wfr.LeastSquares(g, method="dense"), reps)
        theirs = median_time(lambda: np.linalg.pinv(Ad) @ Dd, reps if n < 48 else 1, warmup=0 if n >= 48 else 1)
        row("dense build, hudgin", f"N={n}", ours, theirs, "numpy.linalg.pinv")
    if not quick:
        g = wfr.Geometry("hudgin", 64)
        ours = median_time(lambda: wfr.LeastSquares(g, method="dense"), 3)
        print(f"| dense build, hudgin | N=64 | {fmt(ours)} | (numpy pinv not run: minutes) | |", flush=True)
    for n in [16, 32] if quick else [16, 32, 48, 64]:
        g = wfr.Geometry("hudgin", n)
        lsq = wfr.LeastSquares(g, method="dense")
        R = np.ascontiguousarray(lsq.matrix())
        sx, sy = slopes_for(g, rng)
        s = np.concatenate([sx.ravel(), sy.ravel()])
        out = np.empty((n, n))
        reps = 50 if n <= 32 else 20
        ours = median_time(lambda: lsq.reconstruct(sx, sy, out=out), reps, warmup=3)
        theirs = median_time(lambda: R @ s, reps, warmup=3)
        row("per-frame R @ s, hudgin", f"N={n}", ours, theirs, "numpy R @ s")
        if n in (32, 64):
            single = wfr.LeastSquares(g, method="dense", dtype="float32")
            ours32 = median_time(lambda: single.reconstruct(sx, sy, out=out), reps, warmup=3)
            row("per-frame R @ s float32, hudgin", f"N={n}", ours32, theirs, "numpy float64 R @ s")


def hudgin_filters(ux: np.ndarray, uy: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """The periodic Hudgin least-squares filters (paper eq. 7) on the frequencies ux (along
    x, columns) and uy (along y, rows), radians per sample; 0 at (0, 0)."""
    ex = np.exp(1j * ux)[None, :] - 1
    ey = np.exp(1j * uy)[:, None] - 1
    den = np.abs(ex) ** 2 + np.abs(ey) ** 2
    den[0, 0] = 1.0
    fx, fy = h * np.conj(ex) / den, h * np.conj(ey) / den
    fx[0, 0] = fy[0, 0] = 0.0
    return fx, fy


def numpy_fourier_hudgin(n, h=1.0):
    """The periodic Hudgin filter (paper eq. 7) the numpy way, plans and filter precomputed."""
    u = 2 * np.pi * np.fft.fftfreq(n)
    fx, fy = hudgin_filters(u, u, h)
    pad_x = np.zeros((n, n))
    pad_y = np.zeros((n, n))

    def reconstruct(sx, sy):
        pad_x[:, : n - 1] = sx
        pad_y[: n - 1, :] = sy
        return np.fft.ifft2(fx * np.fft.fft2(pad_x) + fy * np.fft.fft2(pad_y)).real

    return reconstruct


def pyfftw_fourier_hudgin(n, threads: int, h=1.0, dtype=np.float64, transforms_only=False):
    """The same periodic Hudgin filter as a user would write it with pyfftw: FFTW plans
    (FFTW_MEASURE) for two real forward transforms and one real inverse, the filter applied
    in place with numpy. None when pyfftw is not installed (pip install 'wfrecon[fftw]').
    `transforms_only`: a function of no arguments running just the three planned transforms
    20 times (no copies, filter or normalisation; 20 so that Python's call cost is spread
    thin): FFTW's floor for this frame, to be divided by 20."""
    try:
        import pyfftw
    except ImportError:
        return None
    half = n // 2 + 1
    complex_dtype = np.complex64 if dtype == np.float32 else np.complex128
    fx, fy = (
        f.astype(complex_dtype)
        for f in hudgin_filters(2 * np.pi * np.fft.rfftfreq(n), 2 * np.pi * np.fft.fftfreq(n), h)
    )
    a, b = pyfftw.zeros_aligned((n, n), dtype), pyfftw.zeros_aligned((n, n), dtype)
    A, B = pyfftw.empty_aligned((n, half), complex_dtype), pyfftw.empty_aligned((n, half), complex_dtype)
    out = pyfftw.empty_aligned((n, n), dtype)
    flags = ("FFTW_MEASURE",)
    fa = pyfftw.FFTW(a, A, axes=(0, 1), flags=flags, threads=threads)
    fb = pyfftw.FFTW(b, B, axes=(0, 1), flags=flags, threads=threads)
    inv = pyfftw.FFTW(A, out, axes=(0, 1), direction="FFTW_BACKWARD", flags=flags, threads=threads)
    if transforms_only:

        def transforms():
            for _ in range(20):
                fa.execute()
                fb.execute()
                inv.execute()

        return transforms

    def reconstruct(sx, sy):
        a[:, : n - 1] = sx
        b[: n - 1, :] = sy
        fa()
        fb()
        np.multiply(A, fx, out=A)
        np.multiply(B, fy, out=B)
        np.add(A, B, out=A)
        return inv()

    return reconstruct


def bench_fourier(quick: bool) -> None:
    rng = np.random.default_rng(1)
    for n in [64, 128] if quick else [64, 128, 256, 512]:
        g = wfr.Geometry("hudgin", n)
        sx, sy = slopes_for(g, rng)
        out = np.empty((n, n))
        reps = 200 if n <= 128 else 30
        ref = numpy_fourier_hudgin(n)
        per = wfr.Fourier(g, boundary="periodic")
        assert np.allclose(per.reconstruct(sx, sy), ref(sx, sy) - ref(sx, sy).mean(), atol=1e-9)
        ours = median_time(lambda: per.reconstruct(sx, sy, out=out), reps, warmup=5)
        theirs = median_time(lambda: ref(sx, sy), reps, warmup=5)
        row("Fourier periodic, hudgin, per frame", f"N={n}", ours, theirs, "numpy.fft")
        fftw = [f for f in (pyfftw_fourier_hudgin(n, t) for t in (1, 2)) if f is not None]
        # float32 rows take float32 slopes (read as they are; pyfftw copies them into its plan's input).
        single = wfr.Fourier(g, boundary="periodic", dtype="float32")
        sx32, sy32 = sx.astype(np.float32), sy.astype(np.float32)
        ours32 = median_time(lambda: single.reconstruct(sx32, sy32, out=out), reps, warmup=5)
        row("Fourier periodic float32, hudgin, per frame", f"N={n}", ours32, ours, "wfrecon float64")
        if fftw:
            want = ref(sx, sy)
            assert np.allclose(fftw[0](sx, sy) - want.mean(), want - want.mean(), atol=1e-9)
            best = min(median_time(lambda: f(sx, sy), reps, warmup=5) for f in fftw)
            row("Fourier periodic, hudgin, per frame", f"N={n}", ours, best, "pyfftw (best of 1, 2 threads)")
            fftw32 = [pyfftw_fourier_hudgin(n, t, dtype=np.float32) for t in (1, 2)]
            best32 = min(median_time(lambda: f(sx32, sy32), reps, warmup=5) for f in fftw32)
            row("Fourier periodic float32, hudgin, per frame", f"N={n}", ours32, best32, "pyfftw float32")
            # FFTW's transforms alone: with the script's rows, how far any whole frame can go
            # (criterion's fourier-floor group gives rustfft's, docs/benchmarks.md "Real time").
            for name, frame, dt in (("", ours, np.float64), (" float32", ours32, np.float32)):
                bare = pyfftw_fourier_hudgin(n, 1, dtype=dt, transforms_only=True)
                t_bare = median_time(bare, max(reps // 20, 10), warmup=1) / 20
                row(
                    f"Fourier periodic{name}, hudgin, per frame",
                    f"N={n}",
                    frame,
                    t_bare,
                    f"FFTW{name}'s three transforms alone (1 thread)",
                )
        elif n == 64:
            print("| (pyfftw not installed: pip install 'wfrecon[fftw]' for its rows) | | | | |", flush=True)
        ext = wfr.Fourier(g, boundary="extension")
        t_ext = median_time(lambda: ext.reconstruct(sx, sy, out=out), reps, warmup=5)
        row("Fourier extension, hudgin, per frame", f"N={n}", t_ext, theirs, "numpy.fft periodic")
        paired_ext, paired_per = paired_medians(
            lambda: ext.reconstruct(sx, sy, out=out), lambda: per.reconstruct(sx, sy, out=out), max(reps // 6, 8)
        )
        row("Fourier extension against periodic (paired)", f"N={n}", paired_ext, paired_per, "wfrecon periodic")
        # The other geometries' boundary cost (the real-time issue asked <= 1.3x periodic for each).
        for kind in ("fried", "southwell"):
            gk = wfr.Geometry(kind, n)
            kx, ky = slopes_for(gk, rng)
            ext_k, per_k = wfr.Fourier(gk, boundary="extension"), wfr.Fourier(gk, boundary="periodic")
            pe, pp = paired_medians(
                lambda: ext_k.reconstruct(kx, ky, out=out),
                lambda: per_k.reconstruct(kx, ky, out=out),
                max(reps // 6, 8),
            )
            row(f"Fourier extension against periodic (paired), {kind}", f"N={n}", pe, pp, "wfrecon periodic")
        frames = 32 if n <= 128 else 8
        sxs, sys_ = slopes_for(g, rng, frames)
        outs = np.empty((frames, n, n))
        t_stack = median_time(lambda: ext.reconstruct(sxs, sys_, out=outs), max(reps // frames, 5), warmup=1) / frames
        row(f"Fourier extension, stack of {frames}, per frame", f"N={n}", t_stack, t_ext, "single frames")


def grounded_normal(g):
    """scipy's view of the same problem: the grounded normal matrix A_gᵀA_g (first point of
    each null-space group pinned) and the right-hand-side operator A_gᵀD."""
    A, D = g.operators()
    z = g.null_space()
    pinned = {int(np.flatnonzero(z[:, k])[0]) for k in range(z.shape[1])}
    keep = np.array([i for i in range(g.n_phase) if i not in pinned])
    Ag = A[:, keep]
    return (Ag.T @ Ag).tocsc(), (Ag.T @ D).tocsr(), keep


def bench_dense_vs_scipy(quick: bool) -> None:
    import scipy.linalg

    for n in [24, 40] if quick else [24, 40, 64]:
        g = wfr.Geometry("hudgin", n)
        M, B, _ = grounded_normal(g)
        Md, Bd = M.toarray(), B.toarray()

        def scipy_way():
            factor = scipy.linalg.cho_factor(Md, lower=True, check_finite=False)
            return scipy.linalg.cho_solve(factor, Bd, check_finite=False)

        ours = median_time(lambda: wfr.LeastSquares(g, method="dense"), 3)
        theirs = median_time(scipy_way, 3 if n < 64 else 1, warmup=1 if n < 64 else 0)
        row("dense build, hudgin", f"N={n}", ours, theirs, "scipy cho_factor+cho_solve")


def bench_sparse(quick: bool) -> None:
    import scipy.sparse.linalg

    rng = np.random.default_rng(2)
    sizes = [64, 128] if quick else [64, 128, 256]
    for kind in ["hudgin"] if quick else ["hudgin", "fried", "southwell"]:
        for n in sizes if kind == "hudgin" else sizes[1:]:
            g = wfr.Geometry(kind, n)
            t0 = time.perf_counter()
            lsq = wfr.LeastSquares(g, method="sparse")
            build = time.perf_counter() - t0
            M, B, _ = grounded_normal(g)
            t0 = time.perf_counter()
            lu = scipy.sparse.linalg.splu(M)
            build_lu = time.perf_counter() - t0
            label = "" if kind == "hudgin" else f", {kind}"
            if kind == "hudgin":
                row("sparse build (factorization)", f"N={n}", build, build_lu, "scipy splu")
            sx, sy = slopes_for(g, rng)
            s = np.concatenate([sx.ravel(), sy.ravel()])
            out = np.empty((n, n))
            reps = 30 if n <= 128 else 10
            ours = median_time(lambda: lsq.reconstruct(sx, sy, out=out), reps, warmup=2)
            theirs = median_time(lambda: lu.solve(B @ s), reps, warmup=2)
            row(f"sparse per-frame solve{label}", f"N={n}", ours, theirs, "scipy splu.solve")
            single = wfr.LeastSquares(g, method="sparse", dtype="float32")
            out32 = np.empty((n, n))
            t32, t64 = paired_medians(
                lambda: single.reconstruct(sx, sy, out=out32), lambda: lsq.reconstruct(sx, sy, out=out), reps
            )
            row(f"sparse per-frame solve float32{label}", f"N={n}", t32, t64, "wfrecon float64")
            if kind == "hudgin":
                frames = 16
                sxs, sys_ = slopes_for(g, rng, frames)
                stack_out = np.empty((frames, n, n))
                stack = median_time(lambda: lsq.reconstruct(sxs, sys_, out=stack_out), reps, warmup=5)
                row(f"sparse, stack of {frames}, per frame", f"N={n}", stack / frames, ours, "single frames")


def bench_cured(quick: bool) -> None:
    """CuReD per frame against sparse least squares and Fourier (extension), Fried; its
    residual on noiseless von Kármán slopes (pitch = r0) and its noise propagation."""
    from wfrecon.atmosphere.screens import von_karman

    rng = np.random.default_rng(3)
    for n in [64, 128] if quick else [64, 128, 256]:
        g = wfr.Geometry("fried", n)
        sx, sy = slopes_for(g, rng)
        out = np.empty((n, n))
        cured, lsq, fourier = wfr.CuReD(g), wfr.LeastSquares(g, method="sparse"), wfr.Fourier(g)
        reps = 200 if n <= 128 else 50
        ours = median_time(lambda: cured.reconstruct(sx, sy, out=out), reps, warmup=5)
        row(
            "CuReD per frame, fried, domain 8",
            f"N={n}",
            ours,
            median_time(lambda: lsq.reconstruct(sx, sy, out=out), reps, 3),
            "sparse least squares",
        )
        row(
            "CuReD per frame, fried, domain 8",
            f"N={n}",
            ours,
            median_time(lambda: fourier.reconstruct(sx, sy, out=out), reps, 3),
            "Fourier extension",
        )
    n, count = 64, 4 if quick else 12
    g = wfr.Geometry("fried", n, pitch=0.1)
    sensor = wfr.ShackHartmann(g)
    screens = np.stack(
        [von_karman(sensor.lattice_size, pixel_scale=0.1 / 8, r0=0.1, L0=20.0, rng=k) for k in range(count)]
    )
    sx, sy = sensor.slopes(screens)
    truth = sensor.truth(screens)
    noise = rng.normal(size=(2, 40, n - 1, n - 1))

    def scores(rec):
        est = rec.reconstruct(sx, sy)
        rms = np.sqrt(np.mean([metrics.residual_rms(t, e) ** 2 for t, e in zip(truth, est, strict=True)]))
        return rms, float(np.mean(np.var(rec.reconstruct(*noise).reshape(40, -1), axis=1)))

    lsq_rms, lsq_noise = scores(wfr.LeastSquares(g))
    fourier_rms, fourier_noise = scores(wfr.Fourier(g))
    for domain in (4, 8, 16, 63):
        rms, var = scores(wfr.CuReD(g, domain=domain))
        print(
            f"| CuReD domain {domain}: residual (rad); noise propagation (rad² per point for slope noise of "
            f"1 rad/m, pitch 0.1 m) | N={n}, pitch = r0, {count} screens | {rms:.3f}; {var:.4f} | least squares "
            f"{lsq_rms:.3f}; {lsq_noise:.4f}, Fourier {fourier_rms:.3f}; {fourier_noise:.4f} | "
            f"{rms / lsq_rms:.2f}x, {var / lsq_noise:.2f}x |",
            flush=True,
        )


def first_call_after(fn, pause: float, trials: int) -> float:
    """Median time of the first call after `pause` seconds of the caller spinning (not
    sleeping: the core stays busy, so only what the pause itself costs shows)."""
    samples = []
    for _ in range(trials):
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < pause:
            pass
        t0 = time.perf_counter()
        fn()
        samples.append(time.perf_counter() - t0)
    return statistics.median(samples)


def bench_jitter(quick: bool) -> None:
    """Per-frame time over a long run of single frames at N = 64 (Hudgin for Fourier and
    sparse, Fried for CuReD): median and 99th percentile, then the first call after pauses
    of 1, 10 and 100 ms, beside pyfftw's (the same penalty: not a thread waking up)."""
    frames = 1000 if quick else 10000
    rng = np.random.default_rng(4)
    hudgin = wfr.Geometry("hudgin", 64)
    hx, hy = slopes_for(hudgin, rng)
    fftw = pyfftw_fourier_hudgin(64, 1)
    cases = [
        ("Fourier extension", "hudgin", lambda g: wfr.Fourier(g)),
        ("sparse least squares", "hudgin", lambda g: wfr.LeastSquares(g, method="sparse")),
        ("CuReD", "fried", lambda g: wfr.CuReD(g)),
    ]
    for name, kind, make in cases:
        g = wfr.Geometry(kind, 64)
        rec = make(g)
        sx, sy = slopes_for(g, rng)
        out = np.empty((64, 64))
        samples = np.empty(frames)
        for k in range(frames):
            t0 = time.perf_counter()
            rec.reconstruct(sx, sy, out=out)
            samples[k] = time.perf_counter() - t0
        p50, p99, p999 = np.percentile(samples, [50, 99, 99.9])
        print(
            f"| jitter, {name}, {frames} frames | N=64 | median {fmt(p50)}, p99 {fmt(p99)}, p99.9 {fmt(p999)}, "
            f"max {fmt(samples.max())} | p99/median {p99 / p50:.2f} |",
            flush=True,
        )
    pauses = (1e-3, 1e-2, 1e-1)
    trials = 5 if quick else 15
    fourier, out = wfr.Fourier(hudgin), np.empty((64, 64))

    def after_pauses(fn) -> str:
        return ", ".join(f"{fmt(first_call_after(fn, p, trials))} after {p * 1e3:g} ms" for p in pauses)

    ours = after_pauses(lambda: fourier.reconstruct(hx, hy, out=out))
    theirs = "pyfftw not installed" if fftw is None else after_pauses(lambda: fftw(hx, hy))
    print(f"| first call after a pause, Fourier extension | N=64 | {ours} | pyfftw periodic: {theirs} |", flush=True)


def bench_screens(quick: bool) -> None:
    try:
        from aotools.turbulence.phasescreen import ft_sh_phase_screen
    except ImportError:
        print("| von Kármán screen | - | (aotools not installed: pip install aotools) | | |", flush=True)
        return
    from wfrecon import screens

    def accuracy(make, count):
        """Worst |D/D_theory - 1| over lags 2..32 px of `count` 64 x 64 screens, L0 = 10 m."""
        st = np.array([make(i) for i in range(count)])
        lags, d = screens.structure_function(st)
        return np.max(np.abs(d[1:] / screens.von_karman_structure_function(lags[1:] * 0.02, 0.1, 10.0) - 1))

    count = 200 if quick else 1000
    theirs_err = accuracy(lambda i: ft_sh_phase_screen(0.1, 64, 0.02, 10.0, 1e-6, seed=i), count)
    for n in [256] if quick else [256, 1024]:
        theirs = median_time(lambda: ft_sh_phase_screen(0.1, n, 0.01, 20.0, 0.001), 3)
        for pad in (1, 2):
            err = accuracy(lambda i: screens.von_karman(64, pixel_scale=0.02, r0=0.1, L0=10.0, rng=i, pad=pad), count)
            ours = median_time(lambda: screens.von_karman(n, pixel_scale=0.01, r0=0.1, L0=20.0, rng=1, pad=pad), 5)
            row(
                f"von Kármán screen, pad {pad} (worst D error {err:.1%}; aotools {theirs_err:.1%})",
                f"{n}²",
                ours,
                theirs,
                "aotools ft_sh_phase_screen",
            )


def _residuals(g, recs, pitch, r0, L0, noise_rad, screens_count, seed=0):
    """RMS residual (rad) of each reconstructor over von Kármán screens through the sensor
    (4 samples per pitch: enough to rank reconstructors, cheap at N = 256), with white slope
    noise of `noise_rad` rad per pitch."""
    from wfrecon import screens

    sensor = wfr.ShackHartmann(g, oversample=4)
    rng = np.random.default_rng(seed)
    out = {k: [] for k in recs}
    for _ in range(screens_count):
        screen = screens.von_karman(sensor.lattice_size, pixel_scale=pitch / 4, r0=r0, L0=L0, rng=rng, pad=1)
        sx, sy = sensor.slopes(screen)
        sx = sx + noise_rad / pitch * rng.standard_normal(sx.shape)
        sy = sy + noise_rad / pitch * rng.standard_normal(sy.shape)
        truth = sensor.truth(screen)
        for k, r in recs.items():
            out[k].append(wfr.residual_rms(truth, r.reconstruct(sx, sy)))
    return {k: float(np.sqrt(np.mean(np.square(v)))) for k, v in out.items()}


def bench_optimal(quick: bool) -> None:
    """MAP and Wiener beside least squares and Fourier: per-frame time and accuracy (pitch =
    r0 = 0.15 m, L0 = 25 m, 4 rad of slope noise per pitch), Hudgin."""
    rng = np.random.default_rng(3)
    pitch = r0 = 0.15
    L0, noise = 25.0, 4.0
    sigma = noise / pitch
    for n in [32] if quick else [32, 64]:
        g = wfr.Geometry("hudgin", n, pitch=pitch)
        t0 = time.perf_counter()
        wfr.MAP(g, r0=r0, L0=L0, noise=sigma, aliasing=True, method="dense")
        t_map = time.perf_counter() - t0
        t_lsq = median_time(lambda: wfr.LeastSquares(g, method="dense"), 1, warmup=0)
        row("dense lenslet MAP build (covariances + Cholesky)", f"N={n}", t_map, t_lsq, "dense least-squares build")
    for n in [64] if quick else [64, 128, 256]:
        g = wfr.Geometry("hudgin", n, pitch=pitch)
        sx, sy = slopes_for(g, rng)
        out = np.empty((n, n))
        reps = 30 if n <= 128 else 10
        lsq = wfr.LeastSquares(g, method="sparse")
        smap = wfr.MAP(g, r0=r0, L0=L0, noise=sigma, aliasing=False, method="sparse")
        t_lsq = median_time(lambda: lsq.reconstruct(sx, sy, out=out), reps, warmup=2)
        t_map = median_time(lambda: smap.reconstruct(sx, sy, out=out), reps, warmup=2)
        row("sparse MAP per frame (biharmonic prior)", f"N={n}", t_map, t_lsq, "sparse least squares")
        fourier = wfr.Fourier(g, boundary="mirror")
        wiener = wfr.Fourier(g, boundary="mirror", r0=r0, L0=L0, noise=sigma, aliasing=True)
        t_f = median_time(lambda: fourier.reconstruct(sx, sy, out=out), reps * 3, warmup=3)
        t_w = median_time(lambda: wiener.reconstruct(sx, sy, out=out), reps * 3, warmup=3)
        row("anti-aliasing Wiener per frame, mirror", f"N={n}", t_w, t_f, "Fourier mirror")
        count = {64: 8, 128: 4, 256: 2}[n]
        v = _residuals(g, {"lsq": lsq, "map": smap, "fourier": fourier, "wiener": wiener}, pitch, r0, L0, noise, count)
        print(
            f"| accuracy, {count} screens, 4 rad noise | N={n} | sparse MAP {v['map']:.3f} rad, Wiener "
            f"{v['wiener']:.3f} rad | least squares {v['lsq']:.3f} rad, Fourier {v['fourier']:.3f} rad "
            f"| {v['map'] / v['lsq'] - 1:+.0%}, {v['wiener'] / v['fourier'] - 1:+.0%} |",
            flush=True,
        )


def bench_lattice(quick: bool) -> None:
    """The sparse lenslet-aware MAP (fine lattice, q = 2) beside sparse least squares on the
    issue's pupil (circular, obstruction 0.14, pitch = r0 = 0.15 m, 1 rad of noise per
    pitch): build time, factor entries and per-frame time, float64 and float32 factors."""
    rng = np.random.default_rng(5)
    for kind in ["fried", "southwell"]:
        for n in [64] if quick else [128, 256]:
            g = wfr.Geometry(kind, n, mask=wfr.circular_mask(n, obstruction=0.14), pitch=0.15)
            sx, sy = slopes_for(g, rng)
            out = np.empty((n, n))
            t0 = time.perf_counter()
            lsq = wfr.LeastSquares(g, method="sparse")
            t_lsq_build = time.perf_counter() - t0
            t0 = time.perf_counter()
            lmap = wfr.MAP(g, r0=0.15, L0=25.0, noise=1.0 / 0.15, aliasing=True, method="sparse")
            t_map_build = time.perf_counter() - t0
            single = wfr.MAP(g, r0=0.15, L0=25.0, noise=1.0 / 0.15, aliasing=True, method="sparse", dtype="float32")
            size = f"{kind} N={n}"
            row("lattice MAP build (assembly + factorization)", size, t_map_build, t_lsq_build, "sparse least squares")
            print(
                f"| lattice MAP factor entries | {size} | {lmap._engine.factor_nnz} | {lsq.factor_nnz} | "
                f"{lmap._engine.factor_nnz / lsq.factor_nnz:.1f}x |",
                flush=True,
            )
            reps = 30 if n <= 128 else 10
            t_lsq, t_map = paired_medians(
                lambda: lsq.reconstruct(sx, sy, out=out), lambda: lmap.reconstruct(sx, sy, out=out), reps
            )
            row("lattice MAP per frame", size, t_map, t_lsq, "sparse least squares")
            t32 = median_time(lambda: single.reconstruct(sx, sy, out=out), reps, warmup=2)
            row("lattice MAP per frame, float32 factor", size, t32, t_lsq, "sparse least squares")


def numpy_spot_images(screen: np.ndarray, sensor: wfr.ShackHartmann, fft2=np.fft.fft2) -> np.ndarray:
    """The diffractive sensor's model (sensor.py, src/sensor/spots.rs) the straightforward numpy
    way, for one screen: every lenslet's field zero-padded to K x K, a full complex fft2,
    the box's bins cropped and summed 2 x 2 into pixels. The baseline of the spots rows, and
    the tests' reference."""
    q, p, k, origins = sensor.oversample, sensor.lenslet_pixels, sensor._fft_size, sensor._origins
    assert p is not None, "a diffractive sensor"
    b = wfr._core.SPOT_BINS_PER_PIXEL
    centres = 0.25 * (screen[:-1, :-1] + screen[:-1, 1:] + screen[1:, :-1] + screen[1:, 1:])
    idx = origins[:, None] + np.arange(q)[None, :]
    phase = centres[idx[:, None, :, None], idx[None, :, None, :]]  # (rows, cols, q, q)
    r = np.arange(q)
    field = np.zeros(phase.shape[:2] + (k, k), complex)
    field[..., :q, :q] = np.exp(1j * (phase - np.pi / k * (r[:, None] + r[None, :])))
    intensity = np.abs(fft2(field)) ** 2 / (k * k * q * q)
    bins = (np.arange(p * b) - p * b // 2) % k
    boxes = intensity[..., bins[:, None], bins[None, :]].reshape(*phase.shape[:2], p, b, p, b).sum(axis=(3, 5))
    boxes *= sensor._lit[:, :, None, None]
    m = len(origins)
    return boxes.transpose(0, 2, 1, 3).reshape(m * p, m * p).astype(np.float32)


def _scipy_fft2(a):
    import scipy.fft

    return scipy.fft.fft2(a, workers=-1)


def numpy_cog(frame: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised numpy CoG: reshape into boxes, sum, divide (the centroid rows' baseline)."""
    rows, cols = frame.shape[0] // p, frame.shape[1] // p
    boxes = frame.reshape(rows, p, cols, p)
    k = np.arange(p)
    flux = boxes.sum(axis=(1, 3))
    cx = (boxes.sum(axis=1) * k).sum(axis=-1) / flux - (p - 1) / 2
    cy = (boxes.sum(axis=3) * k[:, None]).sum(axis=1) / flux - (p - 1) / 2
    return cx, cy


def bench_spots(quick: bool) -> None:
    from wfrecon.atmosphere.screens import von_karman

    lenslets = 32 if quick else 64
    frame = None
    for p in (8, 16):
        g = wfr.Geometry("southwell", lenslets, pitch=0.1)
        sensor = wfr.ShackHartmann(g, oversample=8, optics="diffractive", lenslet_pixels=p, sampling=2)
        screen = von_karman(sensor.lattice_size, pixel_scale=0.1 / 8, r0=0.1, L0=20.0, rng=1)
        ours = median_time(lambda: sensor.images(screen), 7 if quick else 15)
        theirs = median_time(lambda: numpy_spot_images(screen, sensor), 3, warmup=0)
        size = f"{lenslets}² lenslets x {p}² px"
        row("diffractive frame, Nyquist, K=32", size, ours, theirs, "numpy fft2")
        threaded = median_time(lambda: numpy_spot_images(screen, sensor, fft2=_scipy_fft2), 3, warmup=1)
        row("diffractive frame, Nyquist, K=32", size, ours, threaded, "scipy.fft.fft2 (all cores)")
        frame = sensor.images(screen)  # spots of d/r0 = 1 for the centroid rows
    assert frame is not None
    p = 16
    for dtype in (np.float32, np.uint16, np.float64):
        f = (frame * (60000 / frame.max())).astype(dtype)
        ours = median_time(lambda: wfr.centroids(f, p), 50, warmup=5)
        theirs = median_time(lambda: numpy_cog(f, p), 20, warmup=2)
        size = f"{lenslets * p}² px, {p}² px boxes"
        row(f"centroids cog, {np.dtype(dtype).name}", size, ours, theirs, "numpy reshape-sum")
        # The read limit's yardstick: numpy's one-pass sum of the same bytes on one core.
        read = median_time(lambda: f.sum(), 20, warmup=2)
        print(
            f"|   read rate: wfrecon {f.nbytes / ours / 1e9:.1f} GB/s (2 threads); numpy f.sum() "
            f"{f.nbytes / read / 1e9:.1f} GB/s (1 core) | | | | |",
            flush=True,
        )
    f = frame.astype(np.float32)
    template = wfr.lenslet_boxes(f, p)[0, 0]
    for method, kw in (
        ("tcog", {"threshold": 0.2}),
        ("wcog", {"fwhm": 4.0}),
        ("brightest", {"window": 5}),
        ("correlation", {"template": template}),
    ):
        ours = median_time(lambda: wfr.centroids(f, p, method=method, **kw), 10, warmup=1)
        print(f"| centroids {method} | {lenslets * p}² px, {p}² px boxes | {fmt(ours)} | | |", flush=True)


def machine_limits() -> tuple[float, float]:
    """(memory bandwidth in bytes/s, float64 flop rate in flop/s), measured now: a numpy copy
    of 128 MB (read + write) on one core, and a float64 matrix product of 1024² on one BLAS
    thread, each the best of 5; both cores give twice these at most."""
    big = np.ones(16 << 20)
    dst = np.empty_like(big)
    copy = min(median_time(lambda: np.copyto(dst, big), 1, warmup=0) for _ in range(5))
    a = np.random.default_rng(0).random((1024, 1024))
    matmul = min(median_time(lambda: a @ a, 1, warmup=1) for _ in range(5))
    return 2 * big.nbytes / copy, 2 * 1024**3 / matmul


def bench_plot(path: str, quick: bool) -> None:
    """Per-frame time against N for every reconstructor and the numpy/pyfftw baselines, with
    this machine's bandwidth and flop limits (2 cores), log-log, into `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    bandwidth, flops = machine_limits()
    print(
        f"| machine limits (one core) | | copy {bandwidth / 1e9:.1f} GB/s | "
        f"float64 matmul {flops / 1e9:.1f} GFLOP/s | |"
    )
    sizes = [16, 32, 64, 128] if quick else [16, 32, 64, 128, 256, 512, 1024]
    rng = np.random.default_rng(5)
    curves: dict[str, list[tuple[int, float]]] = {}

    def add(name, n, fns, reps):
        """The best of the timings of `fns` (one callable, or a list: thread counts)."""
        t = min(median_time(fn, reps, warmup=2) for fn in (fns if isinstance(fns, list) else [fns]))
        curves.setdefault(name, []).append((n, t))
        print(f"| plot: {name} | N={n} | {fmt(t)} | | |", flush=True)

    for n in sizes:
        reps = 100 if n <= 64 else (20 if n <= 256 else 5)
        out = np.empty((n, n))
        hudgin, fried = wfr.Geometry("hudgin", n), wfr.Geometry("fried", n)
        hx, hy = slopes_for(hudgin, rng)
        fx, fy = slopes_for(fried, rng)
        for name, rec in (
            ("Fourier periodic (hudgin)", wfr.Fourier(hudgin, boundary="periodic")),
            ("Fourier periodic, float32 (hudgin)", wfr.Fourier(hudgin, boundary="periodic", dtype="float32")),
            ("Fourier extension (hudgin)", wfr.Fourier(hudgin)),
        ):
            add(name, n, lambda: rec.reconstruct(hx, hy, out=out), reps)
        if n <= 512:
            lsq = wfr.LeastSquares(hudgin, method="sparse")
            add("sparse least squares (hudgin)", n, lambda: lsq.reconstruct(hx, hy, out=out), reps)
        if n <= 64:
            dense = wfr.LeastSquares(hudgin, method="dense")
            add("dense least squares R @ s (hudgin)", n, lambda: dense.reconstruct(hx, hy, out=out), reps)
        cured = wfr.CuReD(fried)
        add("CuReD (fried)", n, lambda: cured.reconstruct(fx, fy, out=out), reps)
        ref = numpy_fourier_hudgin(n)
        add("numpy.fft, same filter", n, lambda: ref(hx, hy), reps)
        for name, dtype in (
            ("pyfftw, same filter (best of 1, 2 threads)", np.float64),
            ("pyfftw float32, same filter", np.float32),
        ):
            fftw = [f for f in (pyfftw_fourier_hudgin(n, t, dtype=dtype) for t in (1, 2)) if f is not None]
            if fftw:
                add(name, n, [lambda f=f: f(hx, hy) for f in fftw], reps)
    fig, ax = plt.subplots(figsize=(8.5, 6))
    for name, points in curves.items():
        ns, ts = zip(*points, strict=True)
        style = "--" if ("numpy" in name or "pyfftw" in name) else "-"
        ax.plot(ns, ts, style, marker="o", label=name)
    grid = np.array(sizes, dtype=float)
    # The two limit lines are two plot calls of the same shape (declared boilerplate).
    moved = 3 * 8 * grid**2  # two slope arrays in, one phase out (float64)
    ax.plot(
        grid,
        moved / (2 * bandwidth),
        ":",
        color="k",
        label=f"bandwidth limit: 24 N² bytes at 2 x {bandwidth / 1e9:.0f} GB/s",
    )
    fft_flops = 3 * 2.5 * grid**2 * np.log2(grid**2)  # two real forward FFTs and one inverse
    ax.plot(
        grid,
        fft_flops / (2 * flops),
        "-.",
        color="gray",
        label=f"flop limit of 3 real FFTs at 2 x {flops / 1e9:.0f} GFLOP/s",
    )
    ax.set_xscale("log", base=2)
    ax.set_yscale("log")
    ax.set_xlabel("N (phase points per side)")
    ax.set_ylabel("time per frame (s)")
    ax.set_title(f"wfrecon {wfr.__version__}: per-frame time, {os.cpu_count()} cores")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    print(f"wrote {path}")


def bench_rtc(quick: bool) -> None:
    """The real-time pipeline's latency (benches/rtc.py, which draws the figure with --plot)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("wfrecon_bench_rtc", Path(__file__).with_name("rtc.py"))
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.bench_rtc(quick)


SECTIONS = {
    "lsq": bench_lsq,
    "dense": bench_dense_vs_scipy,
    "sparse": bench_sparse,
    "fourier": bench_fourier,
    "screens": bench_screens,
    "optimal": bench_optimal,
    "lattice": bench_lattice,
    "spots": bench_spots,
    "cured": bench_cured,
    "jitter": bench_jitter,
    "rtc": bench_rtc,
}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(
        prog="wfrecon bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="small sizes only (a smoke run)")
    ap.add_argument("--only", default=",".join(SECTIONS), help=f"comma-separated sections: {','.join(SECTIONS)}")
    ap.add_argument("--plot", default=None, metavar="PNG", help="also time every reconstructor against N into PNG")
    args = ap.parse_args(argv)
    names = [s for s in args.only.split(",") if s]
    unknown = [s for s in names if s not in SECTIONS]
    if unknown or not names:
        ap.error(
            f"--only: unknown section {unknown[0]!r}: expected some of {', '.join(SECTIONS)}"
            if unknown
            else f"--only: expected some of {', '.join(SECTIONS)}"
        )
    blas = "BLAS threads: not limited (threadpoolctl missing)"
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)  # numpy may already be loaded (wfrecon bench): limit BLAS threads now
        blas = "BLAS threads: 1"
    except ImportError:
        pass
    print(
        f"wfrecon {wfr.__version__}, numpy {np.__version__}, {platform.processor() or platform.machine()}, "
        f"{os.cpu_count()} cores, {blas}\n"
    )
    print("| what | size | wfrecon | baseline | ratio |")
    print("|---|---|---|---|---|")
    for name in names:
        SECTIONS[name](args.quick)
    if args.plot:
        bench_plot(args.plot, args.quick)


if __name__ == "__main__":
    main()
