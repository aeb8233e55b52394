"""Real-time latency: camera frames to mirror commands with `wfr.RealTime`, as a real-time
engineer measures it, against the float32 matrix-vector product in the same run.

    OPENBLAS_NUM_THREADS=1 python benches/rtc.py [--quick] [--plot PNG] [--steps 2000]
    wfrecon bench --only rtc                   (the table, from a checkout)

For 40 x 40, 64 x 64 and 80 x 80 Fried lenslets of 16 x 16 pixels (a circular pupil; Nyquist
spots; 1000 photo-electrons per lenslet and 1 e- read noise, uint16 frames) a sequence of
``FRAMES`` diffractive frames of a residual-like turbulence (r0 0.5 m on an 8 m pupil) is made
first; each pipeline then streams through it ``--steps`` times (warmed up first). Per frame: the
time inside Rust (``RealTime.latency``: centroids, slopes, reconstruction, the mirror's fit, the
integrator) and the time of the Python call around it; median, p99, maximum and jitter (p99 -
median). Pipelines: CuReD, Fourier (extension), sparse least squares (float64 and float32), each
with the mirror's fit at the actuators; and the same pipeline with a float32 command matrix
(``Linear``, commands out). Baselines in the same run: numpy's float32 matrix-vector product of a
command matrix of that size alone (one BLAS thread), and the memory-bandwidth floor of reading
that matrix once (its bytes over this machine's copy bandwidth, both cores).
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings

import numpy as np

import wfrecon as wfr

PIXELS, SAMPLING, OVERSAMPLE = 16, 2.0, 8
DIAMETER = 8.0
FRAMES = 40  # distinct frames streamed (cycled)
PHOTONS, READ_NOISE = 1000.0, 1.0
SIZES = (40, 64, 80)


def machine_bandwidth() -> float:
    """Bytes/s of a numpy copy of 128 MB (read + write) on one core, best of 5."""
    big = np.ones(16 << 20)
    dst = np.empty_like(big)
    best = np.inf
    for _ in range(5):
        t0 = time.perf_counter()
        np.copyto(dst, big)
        best = min(best, time.perf_counter() - t0)
    return 2 * big.nbytes / best


def system(lenslets: int):
    lit = wfr.circular_mask(lenslets, diameter=lenslets)
    g = wfr.Geometry("fried", lenslets + 1, mask=wfr.phase_mask("fried", lit), pitch=DIAMETER / lenslets)
    sensor = wfr.ShackHartmann(g, OVERSAMPLE, optics="diffractive", lenslet_pixels=PIXELS, sampling=SAMPLING,
                               photons=PHOTONS, read_noise=READ_NOISE, rng=1)  # fmt: skip
    dm = wfr.DeformableMirror(g, influence="gaussian", coupling=0.35)
    atm = wfr.FrozenFlow(sensor, r0=0.5, L0=25.0, layers=[(1.0, 10.0, 0.0)], rate=1000.0, rng=2, steps=FRAMES)
    screens = np.stack([atm.screen(k) for k in range(FRAMES)])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        frames = np.clip(np.round(sensor.images(screens)), 0, 65535).astype(np.uint16)
    return g, sensor, dm, frames


def stream(rt, frames: np.ndarray, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(Rust times, Python call times) of ``steps`` frames cycled through ``frames``, after a warm-up."""
    out = np.empty((rt.sensor.geometry.n,) * 2)
    rt.warm_up(frames[0], 50)
    wall = np.empty(steps)
    clock = time.perf_counter
    for k in range(steps):
        t0 = clock()
        rt._rt.step(frames[k % frames.shape[0]], out)
        wall[k] = clock() - t0
    return rt.latency, wall


def stats(t: np.ndarray) -> tuple[float, float, float, float]:
    median, p99 = np.percentile(t, [50, 99])
    return float(median), float(p99), float(t.max()), float(p99 - median)


def us(t: float) -> str:
    return f"{t * 1e6:.0f}"


def bench_rtc(quick: bool, steps: int = 2000, plot: str | None = None) -> dict:
    """The latency table (module notes); returns {lenslets: {pipeline: (median, p99, max, jitter)}}."""
    bandwidth = machine_bandwidth()
    sizes = SIZES[:1] if quick else SIZES
    steps = min(steps, 200) if quick else steps
    print(f"\nreal time: {PIXELS} x {PIXELS} px lenslets, uint16 frames, {steps} frames per pipeline, copy bandwidth "
          f"{bandwidth / 1e9:.1f} GB/s per core\n")  # fmt: skip
    print("| lenslets | pipeline | median (µs) | p99 | max | jitter (p99 - median) | Python call median | "
          "/ float32 MVM |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    results: dict = {}
    for lenslets in sizes:
        g, sensor, dm, frames = system(lenslets)
        rng = np.random.default_rng(0)
        matrix = rng.standard_normal((g.n_phase, g.n_slopes)).astype(np.float32) * 1e-3
        v = rng.standard_normal(g.n_slopes).astype(np.float32)
        reps = 20 if quick else 60
        mvm = np.empty(reps)
        for k in range(reps + 3):
            t0 = time.perf_counter()
            matrix @ v
            if k >= 3:
                mvm[k - 3] = time.perf_counter() - t0
        mvm_median = float(np.median(mvm))
        floor = matrix.nbytes / (2 * bandwidth)
        pipelines = {
            "CuReD + fit": wfr.CuReD(g),
            "Fourier + fit": wfr.Fourier(g),
            "sparse least squares + fit": wfr.LeastSquares(g, method="sparse"),
            "sparse least squares float32 + fit": wfr.LeastSquares(g, method="sparse", dtype="float32"),
            "float32 command matrix (Linear)": wfr.Linear(
                g, matrix.astype(np.float64), dtype="float32", output="commands"
            ),  # fmt: skip
        }
        row = {}
        for name, rec in pipelines.items():
            rt = wfr.RealTime(sensor, rec, dm, gain=0.5)
            inside, wall = stream(rt, frames, steps if "matrix" not in name else max(steps // 20, 30))
            m, p99, mx, jitter = stats(inside)
            row[name] = (m, p99, mx, jitter)
            print(f"| {lenslets} x {lenslets} | {name} | {us(m)} | {us(p99)} | {us(mx)} | {us(jitter)} | "
                  f"{us(float(np.median(wall)))} | {mvm_median / m:.1f}x |", flush=True)  # fmt: skip
        print(f"| {lenslets} x {lenslets} | numpy float32 MVM alone ({g.n_phase} x {g.n_slopes}, "
              f"{matrix.nbytes / 1e6:.0f} MB) | {us(mvm_median)} | {us(float(np.percentile(mvm, 99)))} | "
              f"{us(float(mvm.max()))} | | | 1 |")  # fmt: skip
        print(
            f"| {lenslets} x {lenslets} | the MVM's bandwidth floor (both cores) | {us(floor)} | | | | | |", flush=True
        )
        row["numpy float32 MVM"] = stats(mvm)
        row["bandwidth floor"] = (floor, floor, floor, 0.0)
        results[lenslets] = row
        del matrix, pipelines
    if plot:
        figure(results, plot)
    return results


def figure(results: dict, path: str) -> None:
    """Median latency (bars: p99) against lenslets per side, per pipeline and baseline."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5))
    sizes = sorted(results)
    names = list(results[sizes[0]])
    for name in names:
        m = np.array([results[s][name][0] for s in sizes]) * 1e3
        p = np.array([results[s][name][1] for s in sizes]) * 1e3
        style = ":" if "floor" in name else ("--" if "numpy" in name else "-")
        ax.errorbar(sizes, m, yerr=[np.zeros_like(m), p - m], fmt=style, marker="o", capsize=3, label=name)
    ax.axhline(1.0, color="grey", lw=0.6)
    ax.set_yscale("log")
    ax.set_xlabel("lenslets per side (Fried, 16 x 16 px each)")
    ax.set_ylabel("frame to commands (ms): median, bar to p99")
    ax.set_title(f"wfrecon {wfr.__version__} RealTime, {os.cpu_count()} cores ({platform.processor() or 'cpu'})",
                 fontsize=10)  # fmt: skip
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    print(f"wrote {path}")


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="40 x 40 only, 200 frames")
    ap.add_argument("--steps", type=int, default=2000, help="frames per pipeline (default 2000)")
    ap.add_argument("--plot", default=None, metavar="PNG", help="the latency figure")
    args = ap.parse_args(argv)
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:
        pass
    bench_rtc(args.quick, args.steps, args.plot)


if __name__ == "__main__":
    main()
