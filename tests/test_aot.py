"""AO telemetry files: a loop's telemetry written in the AOT standard and read by aotpy, AOT
files read back as slopes (whatever the order their subaperture mask gives), a loop on ERIS's
real subaperture mask, and `wfrecon reconstruct --aot` on disk."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import wfrecon as wfr

aotpy = pytest.importorskip("aotpy")
from wfrecon.aot import index_map, read_aot, write_aot  # noqa: E402


def small_run(g, steps=40):
    sensor = wfr.ShackHartmann(g, oversample=4)
    dm = wfr.DeformableMirror(g)
    im = wfr.interaction_matrix(sensor, dm)
    rec = wfr.Linear.from_interaction_matrix(im, g)
    atm = wfr.FrozenFlow(sensor, r0=0.2, L0=25.0, layers=[(1.0, 10.0, 0.0)], rate=500.0, rng=1, steps=steps)
    loop = wfr.Loop(atm, sensor, rec, dm, gain=0.5, delay=2)
    return loop, loop.run(steps, telemetry=True), im


def test_loop_telemetry_round_trips_through_aotpy(tmp_path):
    g = wfr.Geometry("fried", 13, mask=wfr.circular_mask(13), pitch=0.5)
    loop, result, im = small_run(g)
    path = tmp_path / "loop.fits"
    write_aot(path, result, loop, im)
    system = aotpy.AOSystem.read_from_file(path)  # aotpy's own reader
    wfs, control = system.wavefront_sensors[0], system.loops[0]
    mask = np.asarray(wfs.subaperture_mask.data)
    n_sub = int((mask >= 0).sum())
    assert wfs.n_valid_subapertures == n_sub == g.n_slopes // 2
    np.testing.assert_array_equal(mask, index_map(g))
    metres = 500e-9 / (2 * np.pi)
    np.testing.assert_allclose(np.asarray(control.commands.data), result.commands * metres, rtol=1e-12)
    assert np.asarray(control.interaction_matrix.data).shape == (n_sub, 2, g.n_phase)
    assert control.framerate == 500.0 and control.delay == 2.0
    sx, sy, geometry, units = read_aot(path)
    assert units == "rad/m" and geometry.n == 13 and geometry.pitch == 0.5
    np.testing.assert_array_equal(geometry.mask, g.mask)
    back = np.stack([geometry.stack_slopes(a, b) for a, b in zip(sx, sy, strict=True)])
    np.testing.assert_array_equal(back, result.slopes)


def test_the_subaperture_mask_fixes_the_order(tmp_path):
    """Measurements numbered in any order by the file's mask land on their lenslets."""
    rng = np.random.default_rng(0)
    lenslets = wfr.circular_mask(8)
    order = rng.permutation(int(lenslets.sum()))
    mask = np.full((8, 8), -1, np.int32)
    mask[lenslets] = order
    truth_x, truth_y = rng.normal(size=(2, 8, 8))
    data = np.zeros((1, 2, order.size))
    data[0, 0, mask[lenslets]] = truth_x[lenslets]
    data[0, 1, mask[lenslets]] = truth_y[lenslets]
    star = aotpy.NaturalGuideStar(uid="NGS")
    wfs = aotpy.ShackHartmann(
        uid="WFS", source=star, n_valid_subapertures=order.size, measurements=aotpy.Image("m", data),
        subaperture_mask=aotpy.Image("mask", mask), subaperture_size=0.25,
    )  # fmt: skip
    system = aotpy.AOSystem(
        ao_mode="SCAO", main_telescope=aotpy.MainTelescope(uid="T"), sources=[star], wavefront_sensors=[wfs]
    )
    system.write_to_file(tmp_path / "s.fits")
    sx, sy, g, _ = read_aot(tmp_path / "s.fits", kind="southwell")
    np.testing.assert_array_equal(sx[0][lenslets], truth_x[lenslets])
    np.testing.assert_array_equal(sy[0][lenslets], truth_y[lenslets])
    assert np.isnan(sx[0][~lenslets]).all() and g.kind == "southwell" and g.pitch == 0.25


def test_a_loop_on_the_eris_subaperture_mask(tmp_path):
    """ERIS's high-order sensor: 40 x 40 lenslets, 1240 valid (aotpy ships the mask)."""
    eris = Path(aotpy.__file__).parent / "data" / "ERIS" / "ho_subap.fits"
    from astropy.io import fits

    mask = fits.getdata(eris)
    lenslets = mask >= 0
    assert lenslets.shape == (40, 40) and lenslets.sum() == 1240
    g = wfr.Geometry("fried", 41, mask=wfr.phase_mask("fried", lenslets), pitch=8.0 / 40)
    loop, result, im = small_run(g, steps=60)
    assert result.mean_residual_nm(30) < 0.5 * wfr.Loop(loop.atmosphere, loop.sensor, None, loop.dm, mode="open").run(
        60
    ).mean_residual_nm(30)
    write_aot(tmp_path / "eris.fits", result, loop)
    sx, sy, back, _ = read_aot(tmp_path / "eris.fits")
    assert back.n == 41 and np.array_equal(back.mask, g.mask) and sx.shape == (60, 40, 40)


def test_reconstruct_reads_an_aot_file(tmp_path):
    g = wfr.Geometry("fried", 13, mask=wfr.circular_mask(13), pitch=0.5)
    loop, result, _ = small_run(g, steps=10)
    path = tmp_path / "loop.fits"
    write_aot(path, result, loop)
    out = tmp_path / "phase.fits"

    def run(*args):
        return subprocess.run(
            [sys.executable, "-m", "wfrecon.tools.cli", "reconstruct", *map(str, args)], capture_output=True, text=True
        )

    done = run(path, "--aot", "--geometry", "fried", "--out", out)
    assert done.returncode == 0, done.stderr
    from astropy.io import fits

    phase = fits.getdata(out)
    assert phase.shape == (10, 13, 13)
    want = wfr.LeastSquares(g).reconstruct(*g.split_slopes(result.slopes))
    np.testing.assert_allclose(phase, want, atol=1e-10, equal_nan=True)
    for args, needle in (
        (["--aot", "--geometry", "hudgin"], "expected --geometry fried or southwell"),
        (["--aot", "--geometry", "fried", "--n", "13"], "drop --n"),
    ):
        bad = run(path, *args, "--out", tmp_path / "x.fits")
        assert bad.returncode == 2 and needle in bad.stderr, bad.stderr
    junk = tmp_path / "junk.fits"
    fits.PrimaryHDU(np.zeros((3, 3))).writeto(junk)
    bad = run(junk, "--aot", "--geometry", "fried", "--out", tmp_path / "y.fits")
    assert bad.returncode == 2 and "not a readable AOT file" in bad.stderr, bad.stderr
