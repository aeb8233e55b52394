"""
Camera frames to a phase map and a Zernike report
=================================================

Diffractive Shack-Hartmann frames of von Kármán turbulence, then the pipeline's two calls:
frames to slopes, slopes to a phase and its Zernike coefficients.
"""

import matplotlib.pyplot as plt
import numpy as np

import wfrecon as wfr

pitch, wavelength, sampling = 0.2, 600e-9, 2.0
g = wfr.Geometry("southwell", 12, mask=wfr.circular_mask(12), pitch=pitch)
sensor = wfr.ShackHartmann(g, optics="diffractive", lenslet_pixels=8, sampling=sampling, photons=2000.0, rng=1)
screens = np.stack(
    [wfr.screens.von_karman(sensor.lattice_size, pixel_scale=pitch / 8, r0=0.2, rng=k) for k in range(4)]
)
frames = sensor.images(screens)
reference = sensor.images(np.zeros((sensor.lattice_size,) * 2))
pixel_scale = wavelength / (pitch * sampling) / (np.pi / (180 * 3600))  # arcsec per pixel

slopes = wfr.pipeline.slopes_from_frames(
    frames, 8, "southwell", reference=reference, pitch=pitch, wavelength=wavelength, pixel_scale=pixel_scale
)
result = wfr.pipeline.reconstruct(slopes, "lsq")
print("valid lenslets:", slopes.valid_lenslets, "units:", result.units)
print("frame 0 Zernike 2-4 (rad):", np.round(result.report[0]["zernike"][1:4], 3))

plt.imshow(result.phase[0], origin="lower")
plt.title("frame 0, least squares (rad)")
plt.colorbar()
plt.show()
