"""Fried Fourier reconstruction on the paper's bicubic screens with the ideal sensor: mean
correlation over 40 screens per (pupil, N, M) for least squares, the extension (both
filters), Gerchberg, and the simplest seam fill: the torus seam of the square set to the
mean of its two neighbours, no loop closed, then the least-squares Fried filter (numpy).

    python benches/fried_accuracy.py          (the README's table)
"""

import numpy as np

import wfrecon as wfr
from wfrecon import screens

# (pupil, N, M): the README's table.
SQUARE = [(8, 4), (12, 12), (16, 6), (16, 12), (16, 20), (20, 12), (30, 12), (32, 16)]
CIRCLE = [(12, 12), (16, 12), (16, 20), (30, 12)]
CASES = [("square", n, m) for n, m in SQUARE] + [("circle", n, m) for n, m in CIRCLE]


def seam_mean(sx, sy):
    """Fried slopes on the N-torus, the seam row and column the mean of their neighbours;
    the least-squares Fried filter; piston and waffle removed."""
    n = sx.shape[0] + 1
    fields = []
    for s in (sx, sy):
        t = np.zeros((n, n))
        t[: n - 1, : n - 1] = s
        t[n - 1, : n - 1] = 0.5 * (t[n - 2, : n - 1] + t[0, : n - 1])
        t[:, n - 1] = 0.5 * (t[:, n - 2] + t[:, 0])
        fields.append(np.fft.fft2(t))
    k = 2 * np.pi * np.fft.fftfreq(n)
    ex, ey = np.exp(1j * k)[None, :], np.exp(1j * k)[:, None]
    gx, gy = (ex - 1) * (1 + ey) / 2, (ey - 1) * (1 + ex) / 2
    den = np.abs(gx) ** 2 + np.abs(gy) ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        phase = np.where(den > 1e-12, (np.conj(gx) * fields[0] + np.conj(gy) * fields[1]) / den, 0)
    p = np.fft.ifft2(phase).real
    colour = np.indices(p.shape).sum(0) % 2
    for c in (0, 1):
        p[colour == c] -= p[colour == c].mean()
    return p


def main():
    print("| pupil | N | M | least squares | seam = mean | extension | + modified Hudgin | Gerchberg |")
    print("|---|---|---|---|---|---|---|---|")
    for pupil, n, m in CASES:
        g = wfr.Geometry("fried", n, mask=None if pupil == "square" else wfr.circular_mask(n))
        sensor = wfr.ShackHartmann(wfr.Geometry("fried", n), oversample=8)
        recs = {
            "lsq": wfr.LeastSquares(g),
            "ext": wfr.Fourier(g, boundary="extension"),
            "mh": wfr.Fourier(g, boundary="extension", filter="modified-hudgin"),
            "ger": wfr.Fourier(g, boundary="gerchberg"),
        }
        scores = {k: [] for k in [*recs, "seam"]}
        for t in range(40):
            screen = screens.phase_randomness(m, sensor.lattice_size, rng=1000 + t)
            sx, sy = sensor.slopes(screen)
            truth = sensor.truth(screen)
            for k, r in recs.items():
                scores[k].append(wfr.correlation(truth, r.reconstruct(sx, sy), mask=g.mask))
            if pupil == "square":
                scores["seam"].append(wfr.correlation(truth, seam_mean(sx, sy)))
        mean = {k: f"{np.mean(v):.3f}" if v else "–" for k, v in scores.items()}
        cells = " | ".join(mean[k] for k in ["lsq", "seam", "ext", "mh", "ger"])
        print(f"| {pupil} | {n} | {m} | {cells} |")


if __name__ == "__main__":
    main()
