"""
Quickstart: slopes of a phase, reconstructed
============================================

A Hudgin geometry on a pupil with a central obstruction, the slopes of a random phase
through the geometry's own operator, and least squares and Fourier (Gerchberg) back.
"""

import matplotlib.pyplot as plt
import numpy as np

import wfrecon as wfr

g = wfr.Geometry("hudgin", 32, mask=wfr.circular_mask(32, obstruction=0.2), pitch=1.0)
a, _ = g.operators()
truth = np.random.default_rng(0).normal(size=g.n_phase)
sx, sy = g.split_slopes(a @ truth)
lsq = wfr.LeastSquares(g).reconstruct(sx, sy)
fourier = wfr.Fourier(g, boundary="gerchberg", iterations=20).reconstruct(sx, sy)
print("least squares, largest error:", np.nanmax(np.abs(lsq[g.mask] - (truth - truth.mean()))))

fig, axes = plt.subplots(1, 2, figsize=(8, 3.6))
for ax, phase, title in zip(axes, (lsq, fourier), ("least squares", "Fourier, Gerchberg"), strict=True):
    ax.imshow(phase, origin="lower")
    ax.set_title(title)
plt.show()
