"""
Closing the loop
================

A 20 x 20 Shack-Hartmann on an 8 m pupil, a Gaussian deformable mirror, its interaction
matrix and a truncated-SVD command matrix, one frozen-flow layer at 10 m/s: the residual
against time, for the interaction-matrix controller, least squares followed by the mirror
fit, the open loop and the mirror's fit alone, and the long-exposure PSF in H band.
"""

import matplotlib.pyplot as plt
import numpy as np

import wfrecon as wfr

g = wfr.Geometry("fried", 21, mask=wfr.circular_mask(21), pitch=0.4)
sensor = wfr.ShackHartmann(g, oversample=8)
dm = wfr.DeformableMirror(g, influence="gaussian", coupling=0.35)
rec = wfr.Linear.from_interaction_matrix(wfr.interaction_matrix(sensor, dm), g, method="tsvd", cutoff=1e-2)
atm = wfr.FrozenFlow(sensor, r0=0.15, L0=25.0, layers=[(1.0, 10.0, 0.0)], rate=1000.0, rng=1, steps=500)

runs = {
    "interaction-matrix TSVD": wfr.Loop(atm, sensor, rec, dm, gain=0.5, delay=2).run(500),
    "least squares, then the mirror fit": wfr.Loop(atm, sensor, wfr.LeastSquares(g), dm, gain=0.5).run(500),
    "open loop": wfr.Loop(atm, sensor, None, dm, mode="open").run(500),
    "the mirror's fit alone": wfr.Loop(atm, sensor, None, dm, mode="fitting").run(500),
}
fig, (ax, ax_psf) = plt.subplots(1, 2, figsize=(11, 4.2))
for name, result in runs.items():
    label = f"{name}: {result.mean_residual_nm(100):.0f} nm"
    ax.semilogy(np.arange(result.steps) / 1000.0, result.residual_nm, label=label)
ax.set_xlabel("time (s)")
ax.set_ylabel("residual rms (nm)")
ax.legend(fontsize="small")
closed = runs["interaction-matrix TSVD"]
psf = closed.psf(1.65e-6, skip=100)
centre = psf.shape[0] // 2
image = ax_psf.imshow(np.log10(psf[centre - 40 : centre + 40, centre - 40 : centre + 40]), vmin=-5, cmap="magma")
ax_psf.set_title(f"long-exposure PSF at 1.65 µm: Strehl {closed.long_exposure_strehl(1.65e-6, skip=100):.2f}")
ax_psf.set_xlabel("λ / 2D per pixel")
fig.colorbar(image, ax=ax_psf, label="log10 (peak of the perfect PSF = 0)")
fig.tight_layout()
