"""
Noise and aliasing: least squares against minimum variance
==========================================================

Residual rms against slope noise on von Kármán screens, pitch = r0: least squares
amplifies noise; MAP (lenslet model) knows the noise and the lenslets.
"""

import matplotlib.pyplot as plt
import numpy as np

import wfrecon as wfr

g = wfr.Geometry("fried", 12, pitch=0.15)
sensor = wfr.ShackHartmann(g, rng=2)
screens = np.stack(
    [wfr.screens.von_karman(sensor.lattice_size, pixel_scale=0.15 / 8, r0=0.15, L0=25.0, rng=k) for k in range(20)]
)
sx, sy = sensor.slopes(screens)
truth = sensor.truth(screens)
rng = np.random.default_rng(3)
levels = [0.0, 1.0, 2.0, 4.0]  # rad per pitch
rms = {"least squares": [], "MAP": []}
for level in levels:
    sigma = level / 0.15
    nx, ny = (sigma * rng.standard_normal(s.shape) for s in (sx, sy))
    for name, rec in (
        ("least squares", wfr.LeastSquares(g)),
        ("MAP", wfr.MAP(g, r0=0.15, L0=25.0, noise=max(sigma, 1e-3))),
    ):
        rms[name].append(float(np.mean(wfr.residual_rms(truth, rec.reconstruct(sx + nx, sy + ny)))))
for name, values in rms.items():
    plt.plot(levels, values, "o-", label=name)
plt.xlabel("slope noise (rad per pitch)")
plt.ylabel("residual rms (rad)")
plt.legend()
plt.show()
