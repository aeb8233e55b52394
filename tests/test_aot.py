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
from wfrecon.io.aot import index_map, read_aot, write_aot  # noqa: E402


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
        subaperture_mask=aotpy.Image("mask", mask), subaperture_size=6,
    )  # fmt: skip
    system = aotpy.AOSystem(
        ao_mode="SCAO", main_telescope=aotpy.MainTelescope(uid="T", enclosing_diameter=2.0), sources=[star],
        wavefront_sensors=[wfs],
    )  # fmt: skip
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
            [sys.executable, "-m", "wfrecon.cli", "reconstruct", *map(str, args)], capture_output=True, text=True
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


def _instrument_file(path, mask, data, *, unit, pixel_scale=None, wavelength=None, diameter=8.0, n_valid=None):
    """An AOT file made by aotpy alone, as an instrument's translator makes one: subaperture size
    in detector pixels (6), the telescope's diameter in metres, measurements in ``unit``."""
    star = aotpy.NaturalGuideStar(uid="NGS")
    detector = None if pixel_scale is None else aotpy.Detector(uid="DET", pixel_scale=pixel_scale)
    wfs = aotpy.ShackHartmann(
        uid="WFS", source=star, n_valid_subapertures=int((mask >= 0).sum()) if n_valid is None else n_valid,
        measurements=aotpy.Image("gradients", data, unit=unit), subaperture_mask=aotpy.Image("mask", mask),
        subaperture_size=6, wavelength=wavelength, detector=detector,
    )  # fmt: skip
    telescope = aotpy.MainTelescope(uid="VLT", enclosing_diameter=diameter)
    aotpy.AOSystem(ao_mode="SCAO", main_telescope=telescope, sources=[star], wavefront_sensors=[wfs]).write_to_file(
        path
    )


def test_an_instrument_file_gives_the_pitch_from_the_telescope_and_slopes_from_pixels(tmp_path):
    """AOT units as the standard gives them, on a file aotpy alone wrote: the subaperture size is
    6 detector pixels (not a 6 m pitch), the pitch is the 8 m telescope over ERIS's 40 subapertures,
    and measurements in pixels become rad/m through the detector's pixel scale and the wavelength.
    The phase of a known tilt comes back at its true size (it was 30x too large with a 6 m pitch)."""
    from astropy.io import fits

    mask = fits.getdata(Path(aotpy.__file__).parent / "data" / "ERIS" / "ho_subap.fits").astype(np.int64)
    lenslets = mask >= 0
    n_sub = int(lenslets.sum())
    pixel_scale, wavelength = 1e-6, 0.6e-6  # rad per pixel, metres
    tilt = 0.5  # pixels of spot shift along x in every subaperture
    data = np.zeros((3, 2, n_sub))
    data[:, 0] = tilt
    _instrument_file(tmp_path / "eris.fits", mask, data, unit="pix", pixel_scale=pixel_scale, wavelength=wavelength)
    sx, sy, g, units = read_aot(tmp_path / "eris.fits")
    assert units == "rad/m" and g.pitch == pytest.approx(0.2) and g.n == 41
    slope = 2 * np.pi * tilt * pixel_scale / wavelength  # rad/m
    np.testing.assert_allclose(sx[:, lenslets], slope, rtol=1e-12)
    phase = wfr.LeastSquares(g).reconstruct(sx[0], sy[0])
    cols = np.arange(g.n) * g.pitch
    ramp = np.broadcast_to(cols * slope, (g.n, g.n))
    expected = np.where(g.mask, ramp - ramp[g.mask].mean(), np.nan)
    np.testing.assert_allclose(phase[g.mask], expected[g.mask], rtol=1e-9, atol=1e-9)
    # without the optics the pixels stay pixels, and the file says so
    _instrument_file(tmp_path / "raw.fits", mask, data, unit="pix")
    sx, _, g, units = read_aot(tmp_path / "raw.fits")
    assert units == "pix" and sx[0][lenslets][0] == tilt and g.pitch == pytest.approx(0.2)


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        (lambda m: np.where(m == 1, 0, m), "index 0 used twice"),
        (lambda m: np.where(m == 3, 99, m), "indices outside"),
        (lambda m: np.where(m == 2, -5, m), "expected -1 or an index >= 0"),
        (lambda m: m.astype(float) + 0.5 * (m >= 0), "expected integer indices"),
    ],
)
def test_index_maps_are_checked(tmp_path, change, needle):
    """A repeated index would read one measurement twice and drop another; an out-of-range or
    fractional one was a raw IndexError."""
    lenslets = wfr.circular_mask(6)
    mask = np.full((6, 6), -1, np.int64)
    mask[lenslets] = np.arange(int(lenslets.sum()))
    bad = change(mask)
    with pytest.raises(ValueError, match=needle):
        wfr.aot.check_index_map(bad)
    data = np.zeros((1, 2, int(lenslets.sum())))
    if bad.dtype.kind == "i":  # aotpy itself stores an integer map
        _instrument_file(tmp_path / "m.fits", bad, data, unit="rad/m", n_valid=int(lenslets.sum()))
        with pytest.raises(ValueError, match=needle):
            read_aot(tmp_path / "m.fits")


def test_write_aot_refuses_what_it_would_write_wrong(tmp_path):
    g = wfr.Geometry("fried", 9, mask=wfr.circular_mask(9), pitch=0.5)
    loop, result, im = small_run(g, steps=5)
    path = tmp_path / "t.fits"
    with pytest.raises(ValueError, match="transposed"):
        write_aot(path, result, loop, im.T)
    with pytest.raises(TypeError, match="complex"):
        write_aot(path, result, loop, im.toarray() * (1 + 1j))
    assert not path.exists()
    write_aot(path, result, loop, im)
    stamp = path.read_bytes()
    with pytest.raises(ValueError, match="exists"):
        write_aot(path, result, loop)
    assert path.read_bytes() == stamp  # the user's file is kept
    write_aot(path, result, loop, overwrite=True)
    system = aotpy.AOSystem.read_from_file(path)
    coords = np.array([(c.x, c.y) for c in system.wavefront_correctors[0].actuator_coordinates])
    np.testing.assert_allclose(coords.mean(axis=0), 0.0, atol=1e-12)  # measured from the pupil's centre
    assert system.wavefront_sensors[0].subaperture_size is None  # a geometric sensor has no pixels
