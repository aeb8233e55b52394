"""wfrecon on another simulator's slopes: OOPAO's geometric Shack-Hartmann.

    pip install oopao        (not a wfrecon dependency; a separate venv is kindest)
    python benches/peer_oopao.py [--screens 100] [--seed 0]

32 x 32 lenslets on an 8 m square pupil (pitch 0.25 m, 8 pixels per lenslet), one von
Kármán layer with r0 = pitch / 1.67 at the source's wavelength and L0 = 25 m, no noise.
Per screen, OOPAO gives the lenslets' signal (its geometric sensor: pixel gradients by
central differences, averaged over each lenslet, in its calibrated units); this script
turns it back into rad per metre (times OOPAO's slopes_units, which it divided by) and
into wfrecon's Fried layout (sx along columns, sy along rows, as OOPAO orders them). The
truth: the phase at the lenslet corners (the mean of the 2 x 2 pixels around each corner).

Compared at the interior corners (31 x 31; the outer ring has no pixels on both sides),
residual rms in rad, piston removed, rms over screens:

* OOPAO's own calibrated reconstruction: a zonal Fried DM (33 x 33 Gaussian actuators,
  mechanical coupling 0.35), its interaction matrix by OOPAO's InteractionMatrix, the
  pseudo-inverse (CalibrationVault, piston and waffle truncated), the DM surface it commands;
* wfrecon least squares, Fried N = 33, on the converted slopes;
* wfrecon's lenslet MAP (r0 and L0 known; "noise" 0.05 of the slope rms to absorb the
  difference between OOPAO's pixel gradients and the exact lenslet mean it models) and the
  same with r0, L0 and noise from ``wfrecon.estimate_turbulence`` on the slopes.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import math

import numpy as np

import wfrecon as wfr

N_SUBAP = 32
PIXELS_PER_LENSLET = 8
DIAMETER = 8.0  # metres
PITCH_OVER_R0 = 1.67
L0 = 25.0


def quiet(fn, *args, **kwargs):
    """OOPAO prints a lot; keep the table readable."""
    with contextlib.redirect_stdout(io.StringIO()):
        return fn(*args, **kwargs)


def corners(phase: np.ndarray) -> np.ndarray:
    """(N_SUBAP + 1)² values at the lenslet corners: mean of the 2 x 2 pixels around each
    (NaN on the outer ring, which has pixels on one side only)."""
    q = PIXELS_PER_LENSLET
    out = np.full((N_SUBAP + 1, N_SUBAP + 1), np.nan)
    for r in range(1, N_SUBAP):
        for c in range(1, N_SUBAP):
            out[r, c] = phase[r * q - 1 : r * q + 1, c * q - 1 : c * q + 1].mean()
    return out


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--screens", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    from OOPAO.Atmosphere import Atmosphere
    from OOPAO.calibration.CalibrationVault import CalibrationVault
    from OOPAO.calibration.InteractionMatrix import InteractionMatrix
    from OOPAO.DeformableMirror import DeformableMirror
    from OOPAO.ShackHartmann import ShackHartmann
    from OOPAO.Source import Source
    from OOPAO.Telescope import Telescope

    res = N_SUBAP * PIXELS_PER_LENSLET
    pitch = DIAMETER / N_SUBAP
    tel = quiet(Telescope, resolution=res, diameter=DIAMETER, pupil=np.ones((res, res), bool))
    ngs = quiet(Source, optBand="I", magnitude=0)
    quiet(ngs.__mul__, tel)
    r0_source = pitch / PITCH_OVER_R0  # at the source's wavelength
    r0_500 = r0_source * (500e-9 / ngs.wavelength) ** (6 / 5)  # OOPAO takes r0 at 500 nm
    atm = quiet(Atmosphere, telescope=tel, r0=r0_500, L0=L0, windSpeed=[10], fractionalR0=[1],
                windDirection=[0], altitude=[0])  # fmt: skip
    quiet(atm.initializeAtmosphere, tel)
    wfs = quiet(ShackHartmann, nSubap=N_SUBAP, telescope=tel, lightRatio=0.5, is_geometric=True)
    quiet(lambda: ngs * tel * wfs)
    xs = (np.arange(N_SUBAP + 1) - N_SUBAP / 2) * pitch
    gx, gy = np.meshgrid(xs, xs)
    dm = quiet(DeformableMirror, telescope=tel, nSubap=N_SUBAP, mechCoupling=0.35,
               coordinates=np.stack([gx.ravel(), gy.ravel()], 1), pitch=pitch)  # fmt: skip
    calib = quiet(InteractionMatrix, ngs=ngs, tel=tel, dm=dm, wfs=wfs, M2C=np.eye(dm.nValidAct), stroke=1e-8,
                  nMeasurements=50, noise="off", invert=False)  # fmt: skip
    vault = quiet(CalibrationVault, calib.D, nTrunc=2)  # piston and waffle: no slope sees them
    reconstructor = vault.Mtrunc

    g = wfr.Geometry("fried", N_SUBAP + 1, pitch=pitch)
    lsq = wfr.LeastSquares(g)
    k = 2 * np.pi / ngs.wavelength
    frames, truths, peer = [], [], []
    for i in range(args.screens):
        quiet(atm.generateNewPhaseScreen, seed=args.seed + i)
        quiet(lambda: ngs**atm * tel * wfs)
        truth = atm.OPD * k  # rad
        signal = np.asarray(wfs.signal_2D) * wfs.slopes_units  # rad/m (OOPAO measures the OPD's phase)
        sx, sy = signal[:N_SUBAP], signal[N_SUBAP:]
        frames.append((sx, sy))
        truths.append(corners(truth))
        commands = reconstructor @ wfs.signal
        surface = (dm.modes @ commands).reshape(res, res) * k
        peer.append(corners(surface))
    sx = np.stack([f[0] for f in frames])
    sy = np.stack([f[1] for f in frames])
    truth = np.stack(truths)
    interior = ~np.isnan(truth[0])

    def score(estimates) -> float:
        rms = wfr.residual_rms(truth, np.where(interior, estimates, np.nan), mask=interior)
        return float(np.sqrt(np.mean(np.square(rms))))

    slope_rms = float(np.sqrt(np.mean(np.concatenate([sx.ravel(), sy.ravel()]) ** 2)))
    noise = 0.05 * slope_rms
    est = wfr.estimate_turbulence(sx, sy, g)
    recs = {
        "wfrecon least squares": lsq,
        "wfrecon lenslet MAP (r0, L0 known)": wfr.MAP(g, r0=r0_source, L0=L0, noise=noise),
        "wfrecon lenslet MAP (estimate_turbulence)": wfr.MAP(g, r0=est.r0, L0=est.L0, noise=est.noise),
    }
    # OOPAO's sign: its signal of a positive tilt is positive iff wfrecon's is (checked here).
    ramp = np.sign(np.corrcoef(lsq.reconstruct(sx[0], sy[0])[interior], truth[0][interior])[0, 1])
    print(f"OOPAO geometric SH, {N_SUBAP} x {N_SUBAP} lenslets, pitch {pitch} m = {PITCH_OVER_R0} r0, "
          f"L0 {L0} m, {args.screens} screens, no noise; slope sign check {ramp:+.0f}")  # fmt: skip
    print(f"estimate_turbulence: {est}  (true r0 {r0_source:.4f} m, L0 {L0} m)\n")
    print("| reconstruction | residual rms at the interior corners (rad) |")
    print("|---|---|")
    print(f"| OOPAO calibrated interaction matrix (zonal DM, pinv) | {score(np.stack(peer)):.3f} |")
    for name, rec in recs.items():
        print(f"| {name} | {score(ramp * rec.reconstruct(sx, sy)):.3f} |")
    if not math.isfinite(est.r0):
        raise SystemExit("estimate_turbulence failed")


if __name__ == "__main__":
    main()
