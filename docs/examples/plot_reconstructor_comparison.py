"""
Reconstructors compared on one screen
=====================================

Every family on the same noiseless von Kármán slopes (Fried, circular pupil): the residual
each leaves.
"""

import matplotlib.pyplot as plt

import wfrecon as wfr

g = wfr.Geometry("fried", 17, mask=wfr.circular_mask(17), pitch=0.15)
sensor = wfr.ShackHartmann(g, rng=4)
screen = wfr.screens.von_karman(sensor.lattice_size, pixel_scale=0.15 / 8, r0=0.15, L0=25.0, rng=5)
sx, sy = sensor.slopes(screen)
truth = sensor.truth(screen)
families = {
    "least squares": wfr.LeastSquares(g),
    "Fourier (Gerchberg)": wfr.Fourier(g, boundary="gerchberg"),
    "MAP (lenslets)": wfr.MAP(g, r0=0.15, L0=25.0, noise=1e-3),
    "CuReD": wfr.CuReD(g),
}
names, values = [], []
for name, rec in families.items():
    names.append(name)
    values.append(wfr.residual_rms(truth, rec.reconstruct(sx, sy)))
    print(f"{name}: {values[-1]:.3f} rad")
plt.barh(names, values)
plt.xlabel("residual rms (rad)")
plt.tight_layout()
plt.show()
