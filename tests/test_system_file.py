"""System description files (TOML and P3/TIPTOP .ini): what they build, their errors, and
`wfrecon loop --system` end to end."""

import csv
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import wfrecon as wfr
from wfrecon.io.system_file import ARCSEC, SystemFileError, load_system, quantity

SYSTEMS = Path(__file__).resolve().parents[1] / "docs" / "systems"

SMALL = """
[telescope]
diameter = "4 m"

[atmosphere]
r0 = "15 cm"
L0 = "25 m"

[[atmosphere.layers]]
fraction = 1.0
speed = "10 m/s"

[sensor]
type = "shack-hartmann"
lenslets = 10
oversample = 4

[controller]
reconstructor = "lsq"
gain = 0.5
delay = 2
rate = "1 kHz"

[run]
steps = 150
seed = 3
"""


def write(tmp_path, text, name="system.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_a_toml_system_is_the_loop_built_by_hand(tmp_path):
    system = load_system(write(tmp_path, SMALL))
    tel = wfr.Telescope(4.0, lattice_size=11 * 4 + 1, pixel_scale=0.1)
    lit = wfr.lit_lenslets(tel, 10, 4, 2)
    g = wfr.Geometry("fried", 11, mask=wfr.phase_mask("fried", lit), pitch=0.4)
    assert wfr.system.validation.same_geometry(system.geometry, g)
    sensor = wfr.ShackHartmann(g, 4, telescope=tel)
    dm = wfr.DeformableMirror(g, influence="gaussian", coupling=0.35)
    atm = wfr.FrozenFlow(sensor, r0=0.15, L0=25.0, layers=[(1.0, 10.0, 0.0)], rate=1000.0, rng=3, steps=150)
    by_hand = wfr.Loop(atm, sensor, wfr.LeastSquares(g), dm, gain=0.5, delay=2).run(150)
    np.testing.assert_array_equal(system.run().residual, by_hand.residual)


@pytest.mark.parametrize("name", ["scao_shack_hartmann.toml", "scao_faint_star.toml", "eris_like.ini"])
def test_the_documented_examples_load_and_close_their_loop(name):
    system = load_system(SYSTEMS / name)
    result = system.run(steps=120, progress=False)
    assert result.diverged is None
    turbulence_nm = result.turbulence[100:] * result.wavelength / (2 * np.pi) * 1e9
    assert result.mean_residual_nm(100) < 0.6 * float(np.sqrt(np.mean(turbulence_nm**2)))


def test_the_pyramid_example_builds_a_pyramid_at_its_wavelength():
    system = load_system(SYSTEMS / "scao_pyramid.toml")
    assert isinstance(system.sensor, wfr.Pyramid)
    assert system.sensor.modulation == 3.0 and system.source.wavelength == pytest.approx(800e-9)
    assert system.controller == "im-tsvd" and system.controller_options["cutoff"] == 1e-3
    assert math.isclose(system.telescope.obstruction, 0.14)


def test_quantities_take_their_units_and_refuse_others():
    assert quantity("15 cm", "length", "x") == pytest.approx(0.15)
    assert quantity("1.65 um", "length", "x") == pytest.approx(1.65e-6)
    assert quantity("1 kHz", "frequency", "x") == 1000.0
    assert quantity("90 deg", "angle", "x") == pytest.approx(math.pi / 2)
    assert quantity("2 arcmin", "direction", "x") == 120.0
    assert quantity("inf", "length", "x") == math.inf
    for value, kind, needle in [(8, "length", "no unit"), ("8", "length", "no unit"), ("8 s", "length", "unit 's'"),
                                ("fast", "speed", "expected"), ("10 m", "speed", "unit 'm'"),
                                (True, "number", "plain number"), (2.5, "integer", "integer")]:  # fmt: skip
        with pytest.raises(SystemFileError, match=needle):
            quantity(value, kind, "the key")


@pytest.mark.parametrize(
    "change, needle",
    [
        (('diameter = "4 m"', "diameter = 4"), r"\[telescope\] diameter: .*no unit"),
        (('diameter = "4 m"', 'diameter = "4 m"\ncolour = "blue"'), r"\[telescope\] colour: not a key"),
        (('[sensor]\ntype = "shack-hartmann"', '[sensor]\ntype = "camera"'), r"\[sensor\] type: expected one of"),
        (('type = "shack-hartmann"', 'type = "shack-hartmann"\nmodulation = "3 lambda/D"'), "not a key of this sensor"),
        (("[run]", '[mirror]\naltitude = "10 km"\n\n[run]'), r"\[mirror\] altitude: this loop corrects in the pupil"),
        (("[run]", '[mirror]\naltitude = "-1 m"\n\n[run]'), r"\[mirror\] altitude: expected a height above"),
        (('reconstructor = "lsq"', 'reconstructor = "magic"'), r"\[controller\] reconstructor: expected one of"),
        (('[[atmosphere.layers]]\nfraction = 1.0\nspeed = "10 m/s"', ""), r"\[atmosphere\] layers: expected"),
        (('speed = "10 m/s"', 'speed = "10 m"'), r"\[layer\] speed: .*unit 'm'"),
        (("[run]", "[optics]\n[run]"), r"\[optics\]: not a section"),
        (("lenslets = 10", "lenslets = 10.5"), r"\[sensor\] lenslets: expected an integer"),
        (("gain = 0.5", "gain = -1.0"), r"\[controller\] gain: expected"),
        (("[telescope]", "[telescope\n"), "not a TOML file"),
    ],
)
def test_bad_toml_files_say_where_and_what(tmp_path, change, needle):
    old, new = change
    assert old in SMALL
    with pytest.raises(SystemFileError, match=needle) as e:
        load_system(write(tmp_path, SMALL.replace(old, new)))
    assert "system.toml" in str(e.value)


def test_a_missing_section_or_file_is_said(tmp_path):
    with pytest.raises(SystemFileError, match=r"no \[sensor\] section"):
        load_system(write(tmp_path, SMALL.split("[sensor]")[0]))
    with pytest.raises(SystemFileError, match="no such file"):
        load_system(tmp_path / "absent.toml")


def test_an_ini_file_is_read_with_its_units_and_says_what_it_ignored():
    system = load_system(SYSTEMS / "eris_like.ini")
    airmass = 1 / math.cos(math.radians(30.0))
    r0 = 0.976 * 500e-9 / (0.8 * ARCSEC) * airmass ** (-3 / 5)
    assert system.r0 == pytest.approx(r0, rel=1e-12)
    heights = [30, 140, 281, 562, 1125, 2250, 4500, 7750, 11000, 14000]
    assert [h for *_, h in system.layers] == pytest.approx([h * airmass for h in heights], rel=1e-12)
    assert sum(f for f, *_ in system.layers) == pytest.approx(1.0)
    assert system.layers[4][2] == pytest.approx(math.pi / 2)
    assert isinstance(system.sensor, wfr.Pyramid) and system.sensor.photons == 500.0
    assert system.sensor.read_noise == 0.2 and system.sensor.lenslets == 40 and system.sensor.oversample == 4
    assert (system.gain, system.delay, system.rate) == (0.5, 2, 1000.0)
    assert system.science_wavelength == pytest.approx(2.2e-6) and system.source.wavelength == pytest.approx(750e-9)
    assert "[telescope] TelescopeDiameter" in system.used and "[sensor_HO] Modulation" in system.used
    assert "[sensor_science] PixelScale" in system.ignored and "[DM] OptimizationWeight" in system.ignored


def test_ini_files_with_several_guide_stars_or_mirrors_are_refused(tmp_path):
    text = (SYSTEMS / "eris_like.ini").read_text()
    two_stars = text.replace("[sources_HO]\nWavelength = [750e-9]\nZenith = [0.0]", "[sources_HO]\nWavelength = "
                             "[750e-9]\nZenith = [0.0, 30.0]")  # fmt: skip
    with pytest.raises(SystemFileError, match="one high-order guide star"):
        load_system(write(tmp_path, two_stars, "two.ini"))
    with pytest.raises(SystemFileError, match="DmHeights: 2 mirrors"):
        load_system(write(tmp_path, text.replace("DmHeights = [0.0]", "DmHeights = [0.0, 8000.0]"), "mcao.ini"))
    with pytest.raises(SystemFileError, match="TelescopeDiameter: required"):
        load_system(write(tmp_path, text.replace("TelescopeDiameter = 8.0", ""), "no.ini"))


def test_wfrecon_loop_with_a_system_file_end_to_end(tmp_path):
    path = write(tmp_path, SMALL)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "wfrecon.cli", "loop", "--system", str(path), "--seeds", "2", "--out", str(out),
           "--no-progress"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert {p.name for p in out.iterdir()} >= {"results.csv", "timeseries.csv", "loop.png", "summary.md", "meta.json"}
    rows = list(csv.DictReader((out / "results.csv").open()))
    assert [int(r["seed"]) for r in rows] == [3, 4]
    series = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    for r in rows:  # the row's residual is its time series' after 100 frames
        s = series[f"seed_{r['seed']}"]
        assert float(r["residual_nm"]) == pytest.approx(math.sqrt(np.mean(s[100:] ** 2)), rel=1e-5)
        assert f"| {r['seed']} | {float(r['residual_nm']):.1f} |" in (out / "summary.md").read_text()
    again = subprocess.run(cmd[:-1] + ["--knobs", "gain"], capture_output=True, text=True, timeout=60)
    assert again.returncode == 2 and "--knobs" in again.stderr


# -- tomographic files ----------------------------------------------------------------------------

TOMOGRAPHIC = """
[telescope]
diameter = "4 m"

[atmosphere]
r0 = "15 cm"
L0 = "25 m"
[[atmosphere.layers]]
fraction = 0.6
speed = "10 m/s"
altitude = "0 m"
[[atmosphere.layers]]
fraction = 0.4
speed = "10 m/s"
direction = "57.29578 deg"
altitude = "8 km"

[sensor]
lenslets = 8
oversample = 4
noise = "0.3 rad/m"

[[guide_stars]]
direction = ["15 arcsec", "0 arcsec"]
altitude = "90 km"
[[guide_stars]]
direction = ["-7.5 arcsec", "12.990381 arcsec"]
altitude = "90 km"
[[guide_stars]]
direction = ["-7.5 arcsec", "-12.990381 arcsec"]
altitude = "90 km"

[[natural_stars]]
direction = ["10 arcsec", "0 arcsec"]
noise = "0.01 rad/m"

[[mirrors]]
altitude = "0 m"
actuators = 9
coupling = 0.3

[tomography]
method = "sparse"

[controller]
gain = 0.5
rate = "500 Hz"

[run]
steps = 150
seed = 5
science = [["0 arcsec", "0 arcsec"], ["8 arcsec", "0 arcsec"]]
"""


def test_a_tomographic_file_is_the_loop_built_by_hand(tmp_path):
    # The tests' LTAO system (three laser stars, a natural tip/tilt star, one ground mirror) from a
    # file and by hand: the same residuals, bit for bit.
    from wfrecon.reconstruction.tomography import Tomography

    system = load_system(write(tmp_path, TOMOGRAPHIC))
    assert "3 guide stars (3 laser)" in system.describe() and "tomography (sparse, polc)" in system.describe()
    g = system.sensors[0].geometry
    tel = system.telescope
    stars = wfr.asterism(3, 15.0, altitude=90e3)
    sensors = [wfr.ShackHartmann(g, 4, noise=0.3, rng=5 + k, source=s, telescope=tel) for k, s in enumerate(stars)]
    tip_tilt = wfr.TipTiltSensor(tel, wfr.Source((10.0, 0.0)), noise=0.01, rng=105)
    dm = wfr.DeformableMirror(wfr.Geometry("fried", 9, pitch=0.5), coupling=0.3)
    layers = [(0.6, 10.0, 0.0, 0.0), (0.4, 10.0, 1.0, 8000.0)]
    science = [wfr.Source(), wfr.Source((8.0, 0.0))]
    atm = wfr.FrozenFlow(sensors[0], r0=0.15, L0=25.0, layers=layers, rate=500.0, rng=5, steps=150, field=15.0 * 1.01)
    tomo = Tomography([*sensors, tip_tilt], [dm], r0=0.15, L0=25.0, profile=[(0.6, 0.0), (0.4, 8000.0)])
    by_hand = wfr.Loop(atm, [*sensors, tip_tilt], tomo, [dm], gain=0.5, delay=2, science=science).run(150)
    from_file = system.run(progress=False)
    np.testing.assert_allclose(from_file.residual, by_hand.residual, rtol=1e-6)
    assert from_file.mean_residual_nm(30)[0] < 130


def test_the_documented_tomographic_example_loads():
    system = load_system(SYSTEMS / "mcao_lasers.toml")
    assert len(system.sensors) == 4 and len(system.natural) == 3 and [m.altitude for m in system.mirrors] == [0, 11e3]
    assert system.natural[0].focus and not system.laser_focus and system.recon_layers == 4


@pytest.mark.parametrize(
    ("change", "needle"),
    [
        (('method = "sparse"', 'method = "lu"'), r"\[tomography\] method: expected one of"),
        (('method = "sparse"', 'method = "sparse"\nsplit = true\nlayers = 1'), None),
        (('method = "sparse"', 'method = "sparse"\nsplitting = true'), r"\[tomography\] splitting: not a key"),
        (
            ('r0 = "15 cm"', 'profile = "mk13n50"\nr0 = "15 cm"'),
            "a named profile .* or \\[\\[atmosphere.layers\\]\\], not both",
        ),
        (("[sensor]", '[sensor]\ntype = "pyramid"'), "Shack-Hartmann sensors"),
        (('altitude = "0 m"\nactuators = 9', 'altitude = "0 m"\nactuators = 1'), "actuators: expected at least 2"),
        (("[run]", "[science]\n[run]"), r"\[science\]: not a section of a tomographic file"),
    ],
)
def test_bad_tomographic_files_say_where_and_what(tmp_path, change, needle):
    old, new = change
    text = TOMOGRAPHIC.replace(old, new)
    if needle is None:  # these are fine
        load_system(write(tmp_path, text))
        return
    with pytest.raises(SystemFileError, match=needle):
        load_system(write(tmp_path, text))


def test_split_tomography_without_natural_stars_is_refused(tmp_path):
    no_natural = TOMOGRAPHIC.split("[[natural_stars]]")[0] + "[[mirrors]]" + TOMOGRAPHIC.split("[[mirrors]]")[1]
    with pytest.raises(SystemFileError, match="split tomography needs"):
        load_system(write(tmp_path, no_natural.replace('method = "sparse"', 'method = "sparse"\nsplit = true')))


def test_wfrecon_loop_with_a_tomographic_file_end_to_end(tmp_path):
    path = write(tmp_path, TOMOGRAPHIC.replace("steps = 150", "steps = 130"))
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "wfrecon.cli", "loop", "--system", str(path), "--out", str(out), "--no-progress"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = list(csv.DictReader((out / "results.csv").open()))
    series = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    s = series[f"seed_{rows[0]['seed']}"]
    assert float(rows[0]["residual_nm"]) == pytest.approx(math.sqrt(np.mean(s[100:] ** 2)), rel=1e-5)
    assert "tomography (sparse, polc)" in (out / "summary.md").read_text()
