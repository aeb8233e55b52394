"""`wfrecon reconstruct --images` end to end: a synthetic cube of diffractive spot frames
and a reference written to disk as FITS, reconstructed by the command, its FITS, JSON and
PNG read back and checked against the Python pipeline and the screens' truth."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from astropy.io import fits
from test_cli import one_line_exit_2, wfrecon

import wfrecon as wfr
from wfrecon.atmosphere.screens import von_karman

N, Q, P, PITCH, WAVELENGTH = 10, 8, 8, 0.1, 500e-9
SAMPLING = 2.0
ARCSEC = math.pi / (180 * 3600)
PIXEL_SCALE = WAVELENGTH / (PITCH * SAMPLING) / ARCSEC  # lambda/d per 2 pixels, in arcsec
OPTICS = ["--pitch", PITCH, "--wavelength", WAVELENGTH, "--pixel-scale", repr(PIXEL_SCALE)]


@pytest.fixture(scope="module")
def cube(tmp_path_factory):
    """Frames of (static aberration + turbulence) and a reference of the static aberration
    alone, through a circular pupil; FITS files on disk."""
    tmp = tmp_path_factory.mktemp("frames")
    g = wfr.Geometry("southwell", N, mask=wfr.circular_mask(N), pitch=PITCH)
    sensor = wfr.ShackHartmann(g, oversample=Q, optics="diffractive", lenslet_pixels=P, sampling=SAMPLING)
    s = sensor.lattice_size
    x = (np.arange(s) - s // 2) / (s // 2)
    static = 1.5 * (x[None, :] ** 2 - x[:, None] ** 2)  # astigmatism, radians
    turbulence = np.stack([von_karman(s, pixel_scale=PITCH / Q, r0=0.3, L0=20.0, rng=k) for k in range(3)])
    frames = sensor.images(static + turbulence)
    reference = sensor.images(static)
    fits.writeto(tmp / "cube.fits", frames)
    fits.writeto(tmp / "ref.fits", reference)
    np.save(tmp / "frame.npy", frames[0])
    return tmp, g, sensor, static, turbulence


def run(tmp, *args):
    done = wfrecon("reconstruct", *args, cwd=tmp)
    assert done.returncode == 0, done.stderr
    return done


def test_a_fits_cube_to_a_phase_map_and_a_zernike_report(cube):
    tmp, g, sensor, static, turbulence = cube
    done = run(
        tmp, "cube.fits", "--images", "--lenslet-pixels", P, "--geometry", "southwell", "--reference", "ref.fits",
        *OPTICS, "--out", "phase.fits",
    )  # fmt: skip
    assert "wrote phase.fits" in done.stdout and "units rad" in done.stdout
    with fits.open(tmp / "phase.fits") as hdus:
        phase, header = hdus[0].data, hdus[0].header
    assert phase.shape == (3, N, N)
    mask = wfr.circular_mask(N)
    assert np.isnan(phase[:, ~mask]).all() and np.isfinite(phase[:, mask]).all()
    expected = {"GEOMETRY": "southwell", "N": N, "METHOD": "lsq", "LENSPIX": P, "CENTROID": "cog", "BUNIT": "rad"}
    assert {k: header[k] for k in expected} == expected
    assert header["NVALID"] == mask.sum() and header["REFFILE"] == "ref.fits" and header["NFRAMES"] == 3
    assert math.isclose(header["PIXSCALE"], PIXEL_SCALE) and header["WAVELEN"] == WAVELENGTH

    # The same pipeline in Python: reference subtracted as centroids, pixels to rad/m.
    scale = 2 * np.pi * PIXEL_SCALE * ARCSEC / WAVELENGTH
    with pytest.warns(RuntimeWarning, match="60 lenslet box"):  # the corners outside the pupil
        cx, cy = wfr.centroids(fits.getdata(tmp / "cube.fits"), P)
    with pytest.warns(RuntimeWarning, match="20 lenslet box"):
        rx, ry = wfr.centroids(fits.getdata(tmp / "ref.fits"), P)
    with np.errstate(invalid="ignore"):
        ours = wfr.LeastSquares(g).reconstruct((cx - rx) * scale, (cy - ry) * scale)
    np.testing.assert_allclose(phase[:, mask], ours[:, mask], atol=1e-9)

    # And against the truth: the turbulence alone (the reference took the astigmatism out).
    truth = sensor.truth(turbulence)
    for k in range(3):
        t = truth[k][mask] - truth[k][mask].mean()
        assert np.corrcoef(t, phase[k][mask])[0, 1] > 0.97
        assert np.std(phase[k][mask] - t) < 0.35 * np.std(t)

    report = json.loads((tmp / "phase.json").read_text())
    assert report["units"] == "rad" and report["valid_lenslets"] == mask.sum() and len(report["frames"]) == 3
    coef = wfr.zernike.fit(phase, mask, 21)
    for k, frame in enumerate(report["frames"]):
        v = phase[k][mask]
        assert math.isclose(frame["rms"], np.std(v), rel_tol=1e-12)
        assert math.isclose(frame["pv"], v.max() - v.min(), rel_tol=1e-12)
        np.testing.assert_allclose(frame["zernike"], coef[k], atol=1e-12)
    assert (tmp / "phase.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_without_the_reference_the_static_aberration_stays(cube):
    tmp, g, sensor, static, turbulence = cube
    args = ["cube.fits", "--images", "--lenslet-pixels", P, "--geometry", "southwell", *OPTICS]
    run(tmp, *args, "--out", "raw.fits")
    run(tmp, *args, "--reference", "ref.fits", "--out", "ref_subtracted.fits")
    raw, subtracted = fits.getdata(tmp / "raw.fits"), fits.getdata(tmp / "ref_subtracted.fits")
    mask = wfr.circular_mask(N)
    difference = (raw - subtracted)[:, mask]
    truth = sensor.truth(static[None])[0][mask]
    truth = truth - truth.mean()
    for d in difference:  # the same static phase in every frame
        assert np.corrcoef(d, truth)[0, 1] > 0.99


def test_without_the_optics_the_phase_is_in_centroid_pixels_times_pitches(cube):
    tmp, *_ = cube
    args = ["cube.fits", "--images", "--lenslet-pixels", P, "--geometry", "southwell", "--reference", "ref.fits"]
    done = run(tmp, *args, "--out", "px.fits")
    assert "centroid px x pitch" in done.stdout
    run(tmp, *args, *OPTICS, "--out", "rad.fits")
    px, rad = fits.getdata(tmp / "px.fits"), fits.getdata(tmp / "rad.fits")
    factor = 2 * np.pi * PIXEL_SCALE * ARCSEC * PITCH / WAVELENGTH
    np.testing.assert_allclose(rad, px * factor, rtol=1e-10)
    assert "centroid px" in json.loads((tmp / "px.json").read_text())["units"]


@pytest.mark.parametrize("centroid", [["--centroid", "tcog", "--threshold", "0.1"], ["--centroid", "correlation"]])
def test_other_centroiders_and_a_single_npy_frame(cube, centroid):
    tmp, *_ = cube
    run(tmp, "frame.npy", "--images", "--lenslet-pixels", P, "--geometry", "southwell", *centroid, "--out", "one.npy")
    phase = np.load(tmp / "one.npy")
    assert phase.shape == (N, N) and np.isfinite(phase[wfr.circular_mask(N)]).all()


def test_fried_frames_and_map_from_the_frames_statistics(tmp_path):
    g = wfr.Geometry("fried", 9, pitch=PITCH)
    sensor = wfr.ShackHartmann(g, oversample=Q, optics="diffractive", lenslet_pixels=P, photons=2000.0, rng=1)
    s = sensor.lattice_size
    screens = np.stack([von_karman(s, pixel_scale=PITCH / Q, r0=0.2, L0=20.0, rng=k) for k in range(12)])
    fits.writeto(tmp_path / "fried.fits", sensor.images(screens))
    run(tmp_path, "fried.fits", "--images", "--lenslet-pixels", P, "--geometry", "fried", *OPTICS, "--method", "map",
        "--out", "map.fits")  # fmt: skip
    header = fits.getheader(tmp_path / "map.fits")
    assert fits.getdata(tmp_path / "map.fits").shape == (12, 9, 9) and header["METHOD"] == "map"
    assert 0.05 < header["R0"] < 0.8  # estimated from 12 frames of r0 = 0.2 m


def test_a_fits_slope_file(slope_files_fits):
    tmp, p = slope_files_fits
    run(tmp, "s.fits", "--geometry", "hudgin", "--out", "phase.npy")
    np.testing.assert_allclose(np.load(tmp / "phase.npy"), 0.5 * (p - p.mean()), atol=1e-10)


@pytest.fixture
def slope_files_fits(tmp_path):
    g = wfr.Geometry("hudgin", 6)
    A, _ = g.operators()
    p = np.random.default_rng(0).normal(size=(6, 6))
    sx, sy = g.split_slopes(A @ p.ravel())
    hdus = fits.HDUList([fits.PrimaryHDU(), fits.ImageHDU(sx, name="SX"), fits.ImageHDU(sy, name="SY")])
    hdus[0].header["PITCH"] = 0.5
    hdus.writeto(tmp_path / "s.fits")
    return tmp_path, p


@pytest.mark.parametrize(
    "make,args,needles",
    [
        (None, ["--lenslet-pixels", "7"], ["not a whole number of 7 x 7-pixel lenslets"]),
        (None, [], ["--images needs --lenslet-pixels"]),
        (None, ["--lenslet-pixels", "8", "--geometry", "hudgin"], ["expected --geometry southwell or fried"]),
        (None, ["--lenslet-pixels", "8", "--pitch", "0.1"], ["go together: missing --wavelength, --pixel-scale"]),
        (None, ["--lenslet-pixels", "8", "--centroid", "tcog"], ["--centroid tcog needs --threshold"]),
        (None, ["--lenslet-pixels", "8", "--reference", "nothing.fits"], ["nothing.fits: no such file"]),
        (
            lambda t: fits.PrimaryHDU().writeto(t / "x.fits", overwrite=True),
            ["--lenslet-pixels", "8"],
            ["holds no image data"],
        ),
        (
            lambda t: (t / "x.fits").write_bytes(b"SIMPLE = nonsense" * 40),
            ["--lenslet-pixels", "8"],
            ["not a readable FITS file"],
        ),
        (
            lambda t: np.save(t / "x.npy", np.ones((16, 16), complex)),
            ["--lenslet-pixels", "8"],
            ["expected real pixel values"],
        ),
        (lambda t: np.save(t / "x.npy", np.ones((16, 24))), ["--lenslet-pixels", "8"], ["square lenslet array"]),
        (lambda t: np.save(t / "x.npy", np.zeros((16, 16))), ["--lenslet-pixels", "8"], ["no lenslet has flux"]),
        (lambda t: np.save(t / "x.npy", np.ones(16)), ["--lenslet-pixels", "8"], ["expected a frame (rows, cols)"]),
        (
            lambda t: np.save(t / "ref.npy", np.ones((8, 8))),
            ["--lenslet-pixels", "8", "--reference", "ref.npy"],
            ["expected frames of 16 x 16"],
        ),
    ],
)
def test_bad_frames_and_options_exit_2_with_one_line(tmp_path, make, args, needles):
    name = "x.npy"
    np.save(tmp_path / "x.npy", np.ones((16, 16)))
    if make is not None:
        make(tmp_path)
        name = "x.fits" if (tmp_path / "x.fits").exists() else "x.npy"
    geometry = [] if "--geometry" in args else ["--geometry", "southwell"]
    one_line_exit_2(wfrecon("reconstruct", name, "--images", *geometry, *args, cwd=tmp_path), *needles)


def test_a_missing_frames_file(tmp_path):
    one_line_exit_2(
        wfrecon("reconstruct", "none.fits", "--images", "--lenslet-pixels", "8", "--geometry", "fried", cwd=tmp_path),
        "none.fits: no such file",
    )


def test_a_sweep_on_diffractive_spots_against_photons(tmp_path):
    args = ["sweep", "--optics", "diffractive", "--photons", "10,1000", "--centroid", "cog,tcog", "--threshold", "0.1",
            "--geometry", "fried,southwell", "--screen", "von-karman", "--r0", "0.1", "--n", "12", "--trials", "3",
            "--method", "lsq,fourier", "--out", tmp_path / "sw", "--no-progress", "--workers", "1"]  # fmt: skip
    done = wfrecon(*args)
    assert done.returncode == 0, done.stderr
    assert "photons.png" in done.stdout and (tmp_path / "sw" / "photons.png").read_bytes()[:4] == b"\x89PNG"
    from wfrecon.studies.sweep import read_results

    rows = read_results(tmp_path / "sw" / "results.csv")
    assert len(rows) == 2 * 2 * 2 * 2 * 3  # photons x centroids x methods x geometries x trials
    assert {r["optics"] for r in rows} == {"diffractive"} and {r["photons"] for r in rows} == {"10.0", "1000.0"}

    def rms(method, geometry, photons):
        sel = [
            float(r["rms"]) for r in rows if (r["method"], r["geometry"], r["photons"]) == (method, geometry, photons)
        ]
        return np.sqrt(np.mean(np.square(sel)))

    for method in ("lsq", "fourier"):
        for geometry in ("fried", "southwell"):
            assert rms(method, geometry, "1000.0") < 0.8 * rms(
                method, geometry, "10.0"
            )  # photon noise dominates at 10 photons


@pytest.mark.parametrize(
    "args,needles",
    [
        (["--optics", "diffractive", "--geometry", "hudgin"], ["expected fried and southwell geometries"]),
        (["--photons", "100"], ["--photons applies to camera spots"]),
        (["--centroid", "tcog"], ["--centroid applies to camera spots"]),
        (["--optics", "diffractive", "--geometry", "fried", "--centroid", "wcog"], ["method 'wcog' needs it"]),
        (
            ["--optics", "diffractive", "--geometry", "fried", "--lenslet-pixels", "32"],
            ["at most oversample x sampling"],
        ),
    ],
)
def test_bad_sweep_detector_options_exit_2(tmp_path, args, needles):
    one_line_exit_2(wfrecon("sweep", "--n", "8", "--out", tmp_path / "x", "--no-progress", *args), *needles)


def test_a_valid_lenslet_gone_dark_in_a_frame_exits_2(tmp_path):
    sensor = wfr.ShackHartmann(wfr.Geometry("southwell", 4), optics="diffractive", lenslet_pixels=8)
    flat = sensor.images(np.zeros((sensor.lattice_size,) * 2))
    frames = np.stack([flat, flat])
    frames[1, 8:16, 16:24] = 0  # lenslet [1, 2] of frame 1
    np.save(tmp_path / "ref.npy", flat)
    np.save(tmp_path / "frames.npy", frames)
    one_line_exit_2(
        wfrecon("reconstruct", "frames.npy", "--images", "--lenslet-pixels", "8", "--geometry", "southwell",
                "--reference", "ref.npy", cwd=tmp_path),
        "1 centroid(s) of valid lenslets have no flux (first: frame 1)",
    )  # fmt: skip


def test_frame_options_without_images_exit_2(tmp_path):
    np.savez(tmp_path / "s.npz", sx=np.zeros((5, 5)), sy=np.zeros((5, 5)))
    one_line_exit_2(
        wfrecon("reconstruct", "s.npz", "--geometry", "fried", "--lenslet-pixels", "8", cwd=tmp_path),
        "--lenslet-pixels applies to camera frames: add --images",
    )


@pytest.mark.parametrize("method", ["lsq", "map"])
def test_the_pipeline_in_two_calls_is_what_the_command_writes(cube, method):
    """A FITS cube to a phase map and a Zernike report in two library calls: the same
    phase, bit for bit, and the same report as `wfrecon reconstruct --images`."""
    import json

    tmp, *_ = cube
    out = f"pipe-{method}.fits"
    run(
        tmp, "cube.fits", "--images", "--lenslet-pixels", P, "--geometry", "southwell", "--reference", "ref.fits",
        *OPTICS, "--method", method, "--out", out,
    )  # fmt: skip
    slopes = wfr.pipeline.slopes_from_frames(
        tmp / "cube.fits", int(P), "southwell", reference=tmp / "ref.fits", pitch=float(PITCH),
        wavelength=float(WAVELENGTH), pixel_scale=PIXEL_SCALE,
    )  # fmt: skip
    result = wfr.pipeline.reconstruct(slopes, method)
    assert (
        result.units == "rad"
        and slopes.valid_lenslets == json.loads((tmp / f"pipe-{method}.json").read_text())["valid_lenslets"]
    )
    np.testing.assert_array_equal(result.phase, fits.getdata(tmp / out))
    assert result.report == json.loads((tmp / f"pipe-{method}.json").read_text())["frames"]
    assert (result.turbulence is not None) == (method == "map")


def test_the_pipeline_refuses_what_it_cannot_do(cube):
    tmp, *_ = cube
    frames = fits.getdata(tmp / "cube.fits")
    with pytest.raises(ValueError, match="go together"):
        wfr.pipeline.slopes_from_frames(frames, int(P), "southwell", pitch=0.2)
    with pytest.raises(ValueError, match="needs threshold"):
        wfr.pipeline.slopes_from_frames(frames, int(P), "southwell", centroid="tcog")
    slopes = wfr.pipeline.slopes_from_frames(frames, int(P), "southwell")  # no optics: pixels
    assert slopes.units == wfr.pipeline.PIXEL_UNITS
    with pytest.raises(ValueError, match="rad/m"):
        wfr.pipeline.reconstruct(slopes, "map")
    with pytest.raises(ValueError, match="method: expected one of"):
        wfr.pipeline.reconstruct(slopes, "wiener")


# --images without optics: a short BUNIT, the full units in UNITS, no astropy warning.
def test_fits_units_fit_their_cards(tmp_path):
    from astropy.io import fits

    frames = tmp_path / "f.npy"
    spots = np.zeros((32, 32))
    spots[3::8, 3::8] = spots[4::8, 4::8] = 1.0
    np.save(frames, spots)
    out = tmp_path / "p.fits"
    done = subprocess.run(
        [sys.executable, "-W", "error::astropy.io.fits.verify.VerifyWarning", "-m", "wfrecon.cli", "reconstruct",
         str(frames), "--images", "--lenslet-pixels", "8", "--geometry", "southwell", "--out", str(out)],
        capture_output=True, text=True, env={**os.environ, "PYTHONWARNINGS": ""},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    header = fits.getheader(out)
    assert header["BUNIT"] == "pixel pitch" and header["UNITS"].startswith("centroid px x pitch")
    assert "wavelength" in header["UNITS"]
