"""Tomography: profiles (theta0, the cone's d0, compression), the ray tracing, the layered
minimum-variance estimate (sparse against the dense covariance one), the fit, and the laws of
anisoplanatism and of the cone effect on simulated turbulence."""

import math

import numpy as np
import pytest

import wfrecon as wfr
from wfrecon.atmosphere.profiles import PROFILES, Profile
from wfrecon.reconstruction.tomography import Grid, Tomography, lattice_points, mirror_matrix
from wfrecon.system.pupil import circular_mask
from wfrecon.system.source import ARCSEC, Source, asterism

N, PITCH, Q = 9, 0.5, 4  # a 4 m aperture of 8 x 8 Fried lenslets
TWO_LAYERS = [(0.6, 0.0), (0.4, 8000.0)]
FLOW_LAYERS = [(0.6, 10.0, 0.0, 0.0), (0.4, 10.0, 1.0, 8000.0)]


def geometry(n=N):
    return wfr.Geometry("fried", n, mask=circular_mask(n), pitch=PITCH)


def sensors(stars, noise=0.0, n=N):
    g = geometry(n)
    return [wfr.ShackHartmann(g, oversample=Q, source=s, noise=noise) for s in stars]


def pupil_residual(e, pupil, tilt=False):
    e = e[pupil]
    yy, xx = np.nonzero(pupil)
    basis = np.column_stack([np.ones(e.size), xx, yy]) if tilt else np.ones((e.size, 1))
    e = e - basis @ np.linalg.lstsq(basis, e, rcond=None)[0]
    return float(np.mean(e**2))


def mean_residual(tomo, ss, seeds, *, science=None, field=21.0, layers=FLOW_LAYERS, tilt=False,
                  mirrors=False, L0=25.0):  # fmt: skip
    """The tomography's residual in ``science`` (rad², piston or tip/tilt removed) over frozen
    screens, each sensor's noise (the one the tomography knows) drawn from a fixed seed."""
    science = Source() if science is None else science
    out = []
    pupil = ss[0].telescope.pupil
    for seed in range(seeds):
        atm = wfr.FrozenFlow(ss[0], r0=0.15, L0=L0, layers=layers, rng=100 + seed, steps=1, field=field)
        rng = np.random.default_rng(seed)
        slopes = []
        for s, noise in zip(ss, tomo.noise, strict=True):
            clean = s.noiseless().measure(atm.screen(0, source=s.source))
            slopes.append(clean + noise * rng.standard_normal(clean.size))
        if mirrors:
            correction = tomo.correction(tomo.reconstruct(slopes), science)
        else:
            correction = tomo.phase(tomo.estimate(slopes), science)
        out.append(pupil_residual(atm.screen(0, source=science) - correction, pupil, tilt))
    return float(np.mean(out))


# -- profiles ---------------------------------------------------------------------------------


def test_isoplanatic_angle_is_fried_formula():
    # One layer: theta0 = 6.88^(-3/5) r0 / h exactly; the mean altitude of two is the 5/3 moment.
    p = Profile((5000.0,), (1.0,), r0=0.1)
    assert p.isoplanatic_angle() == pytest.approx(6.88387718**-0.6 * 0.1 / 5000 / ARCSEC, rel=1e-8)
    two = Profile((0.0, 10000.0), (0.6, 0.4))
    assert two.mean_altitude == pytest.approx((0.4 * 10000 ** (5 / 3)) ** 0.6, rel=1e-12)
    # r0 grows as wavelength^(6/5), and theta0 with it.
    assert two.isoplanatic_angle(1e-6) / two.isoplanatic_angle() == pytest.approx(2**1.2, rel=1e-12)
    assert Profile((0.0,), (1.0,)).isoplanatic_angle() == math.inf


def test_compression_keeps_theta0_and_the_fractions():
    mk = PROFILES["mk13n50"]
    assert sum(mk.fractions) == pytest.approx(1.0, abs=1e-12)
    for count in (1, 2, 3, 6):
        c = mk.compress(count)
        assert len(c) == count
        assert sum(c.fractions) == pytest.approx(1.0, abs=1e-12)
        assert c.isoplanatic_angle() == pytest.approx(mk.isoplanatic_angle(), rel=1e-12)
        assert list(c.altitudes) == sorted(c.altitudes)
    assert mk.compress(7) is mk
    # Two layers far apart and two close together: the close ones are merged.
    p = Profile((0.0, 100.0, 10000.0), (0.5, 0.2, 0.3)).compress(2)
    assert p.fractions == pytest.approx((0.7, 0.3))
    assert p.altitudes[0] == pytest.approx((0.2 * 100 ** (5 / 3) / 0.7) ** 0.6)


def test_cone_variance_scales_as_five_thirds_and_vanishes_at_the_ground():
    p = Profile((0.0, 8000.0), (0.7, 0.3), L0=math.inf)
    v4, v8 = p.cone_variance(90e3, 4.0), p.cone_variance(90e3, 8.0)
    assert v8 / v4 == pytest.approx(2 ** (5 / 3), rel=1e-9)  # Kolmogorov: d0 independent of D
    assert p.cone_diameter(90e3, diameter=4.0) == pytest.approx(p.cone_diameter(90e3, diameter=8.0), rel=1e-9)
    assert Profile((0.0,), (1.0,)).cone_variance(90e3, 8.0) == 0.0
    # Removing the tilt too leaves less; a higher laser star leaves less.
    assert p.cone_variance(90e3, 8.0, tilt=True) < v8
    assert p.cone_variance(180e3, 8.0) < v8
    with pytest.raises(ValueError, match="above every layer"):
        p.cone_variance(5000.0, 8.0)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"altitudes": (0.0, 1e3), "fractions": (0.5, 0.4)}, "summing to 1"),
        ({"altitudes": (0.0,), "fractions": (0.5, 0.5)}, "one per altitude"),
        ({"altitudes": (-1.0,), "fractions": (1.0,)}, ">= 0"),
        ({"altitudes": (0.0,), "fractions": (1.0,), "speeds": (-1.0,)}, "speeds"),
    ],
)
def test_profile_refuses_bad_layers(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Profile(**kwargs)


def test_asterism_ring():
    stars = asterism(4, 30.0, altitude=90e3, centre=True)
    assert len(stars) == 5 and stars[0].direction == (0.0, 0.0)
    assert all(s.laser for s in stars)
    radii = [math.hypot(*s.direction) for s in stars[1:]]
    assert radii == pytest.approx([30.0] * 4)
    assert stars[2].direction == pytest.approx((0.0, 30.0), abs=1e-12)


# -- ray tracing and the mirrors ------------------------------------------------------------------


def test_bilinear_is_exact_on_planes_and_the_laplacian_kills_constants():
    grid = Grid(-2.0, -1.5, 0.25, (15, 17))
    x, y = grid.nodes()
    plane = 0.3 + 1.7 * x - 0.4 * y
    rng = np.random.default_rng(0)
    px, py = rng.uniform(-2, 2, 200), rng.uniform(-1.5, 2, 200)
    assert np.max(np.abs(grid.bilinear(px, py) @ plane - (0.3 + 1.7 * px - 0.4 * py))) < 1e-12
    assert np.max(np.abs(grid.laplacian() @ np.ones(grid.size))) < 1e-12
    # Inside, the Laplacian of x² + y² is 4 spacing² at every node.
    inner = grid.laplacian() @ (x**2 + y**2)
    assert np.allclose(inner.reshape(grid.shape)[1:-1, 1:-1], 4 * 0.25**2, atol=1e-12)
    with pytest.raises(ValueError, match="outside its layer's grid"):
        grid.bilinear(np.array([5.0]), np.array([0.0]))


def test_mirror_matrix_is_the_mirrors_own_surface_on_axis():
    ss = sensors([Source()])
    dm = wfr.DeformableMirror(geometry(), coupling=0.3)
    commands = np.where(dm.geometry.mask, np.random.default_rng(1).standard_normal((N, N)), 0.0)
    xs, ys = lattice_points(ss[0].telescope)
    mine = (mirror_matrix(dm, Source(), xs, ys) @ commands[dm.geometry.mask]).reshape(ss[0].lattice_size, -1)
    theirs = dm.lattice_surface(commands, Q)
    assert np.max(np.abs(mine - theirs)) < 1e-12


def test_a_mirror_below_the_telescope_is_seen_shifted_against_the_direction():
    # An adaptive secondary conjugated 280 m below (TMT's AM2, MAOS's GLAO case): a star theta away
    # sees its surface at x - 280 theta, the ground mirror's at those points, exactly.
    g = wfr.Geometry("fried", N + 2, pitch=PITCH)
    below = wfr.DeformableMirror(g, coupling=0.3, altitude=-280.0)
    ground = wfr.DeformableMirror(g, coupling=0.3)
    xs, ys = lattice_points(sensors([Source()])[0].telescope)
    star = Source((150.0, -90.0), altitude=90e3)
    cone = 1 + 280.0 / 90e3
    shifted = mirror_matrix(ground, Source(), cone * xs - 280.0 * 150.0 * ARCSEC, cone * ys + 280.0 * 90.0 * ARCSEC)
    assert abs(mirror_matrix(below, star, xs, ys) - shifted).max() < 1e-12
    with pytest.raises(ValueError, match="altitude"):
        wfr.DeformableMirror(g, altitude=float("nan"))


def test_layers_seen_through_the_cone_and_the_shift():
    # A plane on a layer at h seen by a laser star at H towards theta: slope scaled by 1 - h/H,
    # offset by the plane at h theta.
    ss = sensors([Source()])
    src = Source((10.0, -5.0), altitude=90e3)
    tomo = Tomography(ss, r0=0.15, profile=[(1.0, 9000.0)], fit=[src])
    x, y = tomo.grids[0].nodes()
    seen = tomo.phase([(2.0 * x + 3.0 * y).reshape(tomo.grids[0].shape)], src)
    px, py = lattice_points(ss[0].telescope)
    c = 1 - 9000 / 90e3
    dx, dy = 9000 * 10 * ARCSEC, -9000 * 5 * ARCSEC
    assert np.max(np.abs(seen.ravel() - (2 * (c * px + dx) + 3 * (c * py + dy)))) < 1e-12


# -- the estimate -----------------------------------------------------------------------------------


def test_sparse_tomography_within_three_percent_of_the_dense_one():
    ss = sensors(asterism(3, 20.0), noise=0.5)
    sparse = Tomography(ss, r0=0.15, L0=25.0, profile=TWO_LAYERS)
    dense = Tomography(ss, r0=0.15, L0=25.0, profile=TWO_LAYERS, method="dense")
    a = mean_residual(sparse, ss, 12)
    b = mean_residual(dense, ss, 12)
    assert abs(a / b - 1) < 0.03, (a, b)  # measured 1.001 over 30 screens (docs/guide.md)
    # ... and both far below the turbulence (74 rad² on this pupil, piston removed).
    assert a < 0.05 * 74


def test_laser_stars_tip_tilt_is_not_used():
    # Adding any tip/tilt to a laser star's slopes changes nothing.
    ss = sensors(asterism(3, 20.0, altitude=90e3), noise=0.5)
    tomo = Tomography(ss, r0=0.15, profile=TWO_LAYERS)
    rng = np.random.default_rng(3)
    slopes = [rng.standard_normal(s.geometry.n_slopes) for s in ss]
    nx = int(ss[0].geometry.slope_masks()[0].sum())
    moved = [v.copy() for v in slopes]
    moved[1][:nx] += 5.0
    moved[2][nx:] -= 3.0
    assert np.max(np.abs(tomo.estimate(slopes) - tomo.estimate(moved))) < 1e-10 * np.max(np.abs(tomo.estimate(slopes)))


def test_one_ground_layer_reduces_every_mode_to_scao():
    ground = [(1.0, 10.0, 0.0, 0.0)]
    scao_sensors = sensors([Source()], noise=0.05)
    dm = wfr.DeformableMirror(geometry(), coupling=0.3)
    scao = Tomography(scao_sensors, [dm], r0=0.15, profile=[(1.0, 0.0)])
    ref = mean_residual(scao, scao_sensors, 6, layers=ground, mirrors=True)
    ring = sensors(asterism(4, 20.0), noise=0.05)
    high = wfr.DeformableMirror(wfr.Geometry("fried", 13, pitch=PITCH), coupling=0.3, altitude=6000.0)
    for mirrors, fit in (
        ([dm], list(asterism(4, 20.0))),
        ([dm], None),
        ([dm, high], list(asterism(4, 15.0, centre=True))),
    ):
        tomo = Tomography(ring, mirrors, r0=0.15, profile=[(1.0, 0.0)], fit=fit)
        got = mean_residual(tomo, ring, 6, layers=ground, mirrors=True)
        assert got == pytest.approx(ref, rel=0.05), (len(mirrors), fit is None, got, ref)


def test_tomographic_error_falls_with_the_number_of_guide_stars():
    errors = []
    for count in (1, 3, 6):
        ss = sensors(asterism(count, 20.0), noise=0.3)
        tomo = Tomography(ss, r0=0.15, profile=TWO_LAYERS)
        errors.append(mean_residual(tomo, ss, 6))
    assert errors[0] > 2 * errors[1] and errors[1] > 1.1 * errors[2], errors


def test_mcao_corrects_the_field_where_ltao_does_not():
    ss = sensors(asterism(4, 25.0), noise=0.3)
    dm0 = wfr.DeformableMirror(geometry(), coupling=0.3)
    high = wfr.DeformableMirror(wfr.Geometry("fried", 15, pitch=PITCH), coupling=0.3, altitude=8000.0)
    ltao = Tomography(ss, [dm0], r0=0.15, profile=TWO_LAYERS)
    mcao = Tomography(ss, [dm0, high], r0=0.15, profile=TWO_LAYERS, fit=list(asterism(4, 15.0, centre=True)))
    edge = Source((15.0, 0.0))
    on_l = mean_residual(ltao, ss, 4, mirrors=True, field=26.0)
    edge_l = mean_residual(ltao, ss, 4, mirrors=True, field=26.0, science=edge)
    edge_m = mean_residual(mcao, ss, 4, mirrors=True, field=26.0, science=edge)
    assert edge_m < 0.5 * edge_l, (edge_m, edge_l)
    assert on_l < edge_l


# -- the laws ---------------------------------------------------------------------------------


def test_anisoplanatism_follows_fried_law():
    # An ideal on-axis correction seen theta away: <(phi_theta - phi_0)²> = sum_l D_l(h_l theta)
    # (piston included), (theta / theta0)^(5/3) in Kolmogorov's limit (test_isoplanatic_angle...).
    # With L0 = 25 m (Kolmogorov's increments are correlated over the whole screen: 40 % scatter per
    # 30 m screen, measured) on a 30 m lattice; theta chosen so that h theta is a whole number of
    # samples on each layer (no interpolation).
    tel = wfr.Telescope(30.0, lattice_size=241)
    profile = Profile((5000.0, 10000.0), (0.5, 0.5), r0=0.15, L0=25.0)
    theta = 4 * tel.pixel_scale / 5000.0 / ARCSEC  # 4 samples at 5 km, 8 at 10 km
    law = sum(
        wfr.screens.von_karman_structure_function(h * theta * ARCSEC, 0.15 * f**-0.6, 25.0)
        for f, h in zip(profile.fractions, profile.altitudes, strict=True)
    )
    values = []
    for seed in range(40):
        atm = wfr.FrozenFlow(tel, r0=0.15, L0=25.0, layers=profile.layers(), rng=seed, steps=1, field=theta)
        d = atm.screen(0, source=Source((theta, 0.0))) - atm.screen(0)
        values.append(np.mean(d[tel.pupil] ** 2))
    assert np.mean(values) == pytest.approx(law, rel=0.05), (np.mean(values), law)


def test_cone_effect_follows_the_quadrature_law():
    # One layer at 10 km, a laser star at 90 km: the residual of its ideal correction on axis,
    # tip/tilt removed, against (D / d0)^(5/3) with d0 from the profile. Oversample 8: the laser
    # star's compressed view is bilinear between samples, which lowers it 5 % at 4 samples per
    # pitch (computed from D with the interpolation's weights) and ~2 % at 8.
    g = wfr.Geometry("fried", 17, pitch=0.5)
    s = wfr.ShackHartmann(g, oversample=8)
    profile = Profile((10000.0,), (1.0,), r0=0.15, L0=25.0)
    laser = Source(altitude=90e3)
    xs, ys = lattice_points(s.telescope)
    pupil = (np.hypot(xs, ys) <= 4.0).reshape(s.telescope.pupil.shape)  # the 8 m disc
    expected = (8.0 / profile.cone_diameter(90e3, tilt=True, diameter=8.0)) ** (5 / 3)
    values = []
    for seed in range(20):
        atm = wfr.FrozenFlow(s, r0=0.15, L0=25.0, layers=profile.layers(), rng=seed, steps=1)
        values.append(pupil_residual(atm.screen(0) - atm.screen(0, source=laser), pupil, tilt=True))
    assert np.mean(values) == pytest.approx(expected, rel=0.10), (np.mean(values), expected)


# -- bad input ----------------------------------------------------------------------------------------


def test_bad_input_gets_clear_errors():
    ss = sensors(asterism(2, 10.0, altitude=90e3))
    with pytest.raises(ValueError, match="at or below the layer"):
        Tomography(ss, r0=0.15, profile=[(0.5, 0.0), (0.5, 95e3)])
    with pytest.raises(ValueError, match="sum to 1"):
        Tomography(ss, r0=0.15, profile=[(0.5, 0.0), (0.4, 8e3)])
    small = wfr.DeformableMirror(wfr.Geometry("fried", 9, pitch=PITCH), altitude=8000.0)
    with pytest.raises(ValueError, match="spans"):
        Tomography(ss, [small], r0=0.15, profile=TWO_LAYERS, fit=[Source((60.0, 0.0))])
    tomo = Tomography(ss, r0=0.15, profile=TWO_LAYERS)
    with pytest.raises(ValueError, match="one vector per sensor"):
        tomo.estimate([np.zeros(ss[0].geometry.n_slopes)])
    with pytest.raises(ValueError, match="stacked valid slopes"):
        tomo.estimate([np.zeros(3), np.zeros(3)])
    with pytest.raises(ValueError, match="finite"):
        tomo.estimate([np.full(ss[0].geometry.n_slopes, np.nan)] * 2)
    with pytest.raises(ValueError, match="outside its layer's grid"):
        tomo.phase(tomo.estimate([np.zeros(ss[0].geometry.n_slopes)] * 2), Source((300.0, 0.0)))
    with pytest.raises(ValueError, match="without mirrors"):
        tomo.reconstruct([np.zeros(ss[0].geometry.n_slopes)] * 2)
    with pytest.raises(ValueError, match="layer nodes, more than the sparse factor"):
        Tomography(ss, r0=0.15, profile=TWO_LAYERS, spacing=0.02)
    with pytest.raises(ValueError, match="finite outer scale"):
        Tomography(ss, r0=0.15, L0=math.inf, profile=TWO_LAYERS, method="dense")
    # A diffractive sensor is modelled by its geometric twin, exactly (a noiseless one needs no noise=).
    diffractive = wfr.ShackHartmann(geometry(), oversample=Q, optics="diffractive", lenslet_pixels=8)
    twin = wfr.ShackHartmann(geometry(), oversample=Q)
    a, b = (Tomography([s], r0=0.15, profile=TWO_LAYERS).model for s in (diffractive, twin))
    assert abs(a - b).max() == 0


# -- the study --------------------------------------------------------------------------------------


def test_tomography_study_end_to_end(tmp_path):
    """`wfrecon tomography` on disk: the files, the summary's numbers from results.csv, resume, a
    foreign folder kept, bad modes refused."""
    import csv
    import subprocess
    import sys

    out = tmp_path / "tomo"
    cmd = [sys.executable, "-m", "wfrecon.cli", "tomography", "--trials", "1", "--modes", "scao,ltao", "--no-sweep",
           "--out", str(out), "--no-progress", "--workers", "1"]  # fmt: skip
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    for name in ["results.csv", "strehl_maps.png", "sweep.png", "summary.md", "meta.json"]:
        assert (out / name).exists(), name
    rows = list(csv.DictReader(open(out / "results.csv")))
    assert len(rows) == 2 * 49 and {r["mode"] for r in rows} == {"SCAO", "LTAO"}
    summary = (out / "summary.md").read_text()
    for mode in ("SCAO", "LTAO"):
        centre = [float(r["residual_nm"]) for r in rows if r["mode"] == mode and float(r["x"]) == 0 == float(r["y"])]
        assert f"| {mode} |" in summary and f"{math.sqrt(np.mean(np.square(centre))):.1f}" in summary
    scao = {(float(r["x"]), float(r["y"])): float(r["residual_nm"]) for r in rows if r["mode"] == "SCAO"}
    ltao = {(float(r["x"]), float(r["y"])): float(r["residual_nm"]) for r in rows if r["mode"] == "LTAO"}
    # SCAO is best on its star and degrades off axis; LTAO's laser stars (cone, 4 of them) do worse
    # on axis than the natural star but no worse at the field's edge.
    assert scao[(0.0, 0.0)] < ltao[(0.0, 0.0)] and scao[(0.0, 0.0)] < 0.5 * scao[(30.0, 30.0)]
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert again.returncode == 2 and "--resume" in again.stderr
    before = (out / "results.csv").read_text()
    resumed = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=600)
    assert resumed.returncode == 0, resumed.stderr
    assert (out / "results.csv").read_text() == before  # complete cases are not computed again
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "summary.md").write_text("mine")
    kept = subprocess.run([*cmd[:-5], "--out", str(foreign), "--no-progress"], capture_output=True, text=True)
    assert kept.returncode == 2 and (foreign / "summary.md").read_text() == "mine"
    bad = subprocess.run([*cmd[:4], "--modes", "scao,xao"], capture_output=True, text=True)
    assert bad.returncode == 2 and "--modes" in bad.stderr


# -- the loop ---------------------------------------------------------------------------------------


def _loop_system(noise=0.0, stars=None):
    ss = sensors(asterism(3, 15.0) if stars is None else stars, noise=noise)
    dm = wfr.DeformableMirror(geometry(), coupling=0.3)
    high = wfr.DeformableMirror(wfr.Geometry("fried", 13, pitch=PITCH), coupling=0.3, altitude=8000.0)
    return ss, [dm, high]


def test_polc_at_zero_delay_and_unit_gain_is_the_snapshot_tomography():
    # Each step's commands are then the tomography of that step's open-loop slopes (s + IM c is
    # the turbulence's slopes exactly for geometric sensors): the science residual equals the
    # one of fitting the snapshot, to rounding.
    ss, mirrors = _loop_system()
    tomo = Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, noise=0.3, fit=list(asterism(3, 8.0, centre=True)))
    atm = wfr.FrozenFlow(ss[0], r0=0.15, L0=25.0, layers=FLOW_LAYERS, rng=4, steps=5, field=16.0)
    science = [Source(), Source((10.0, 5.0))]
    loop = wfr.Loop(atm, ss, tomo, mirrors, gain=1.0, delay=0, science=science)
    assert isinstance(loop, wfr.TomographicLoop)
    result = loop.run(5)
    pupil = ss[0].telescope.pupil
    for k in range(5):
        commands = tomo.reconstruct([s.measure(atm.screen(k, source=s.source)) for s in ss])
        for j, src in enumerate(science):
            e = (atm.screen(k, source=src) - tomo.correction(commands, src))[pupil]
            assert result.residual[k, j] == pytest.approx(np.std(e), rel=1e-9, abs=1e-12)


def test_tomographic_loop_converges_and_polc_beats_the_integrator():
    # LTAO (one ground mirror): both laws converge, pseudo-open-loop control lower. MCAO (two
    # mirrors fit on four directions): the tomography and fit give up to 3.06 x the commands back
    # for some mirror modes (the eigenvalues of R IM, measured: 99 of them above 1), so the
    # integrator at gain 0.5 and delay 2 diverges, while polc, whose slopes are the turbulence's
    # whatever the mirrors do, does not (why MAOS's tomography uses it).
    ss, mirrors = _loop_system(noise=0.3)
    atm = wfr.FrozenFlow(ss[0], r0=0.15, L0=25.0, layers=FLOW_LAYERS, rng=5, steps=120, rate=500.0, field=16.0)
    science = [Source(), Source((8.0, 0.0))]
    ltao = Tomography(ss, mirrors[:1], r0=0.15, profile=TWO_LAYERS)
    polc = wfr.Loop(atm, ss, ltao, mirrors[:1], gain=0.5, delay=2, science=science).run(120)
    inte = wfr.Loop(atm, ss, ltao, mirrors[:1], gain=0.5, delay=2, science=science, control="integrator").run(120)
    turbulence = np.sqrt(np.mean(polc.turbulence[20:] ** 2, axis=0)) * 500 / (2 * np.pi)
    assert polc.diverged is None and inte.diverged is None
    assert np.all(polc.mean_residual_nm(20) < [0.25, 0.5] * turbulence), (polc.mean_residual_nm(20), turbulence)
    assert polc.mean_residual_nm(20)[0] < inte.mean_residual_nm(20)[0], (polc.mean_residual_nm(20),
                                                                          inte.mean_residual_nm(20))  # fmt: skip
    assert polc.residual.shape == (120, 2) and np.all(polc.residual_ho <= polc.residual + 1e-12)
    assert np.all((0 < polc.strehl(1.65e-6, 20)) & (polc.strehl(1.65e-6, 20) < 1))
    mcao = Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, fit=list(asterism(3, 8.0, centre=True)))
    steady = wfr.Loop(atm, ss, mcao, mirrors, gain=0.5, delay=2, science=science).run(120)
    assert steady.diverged is None and steady.mean_residual_nm(20)[1] < polc.mean_residual_nm(20)[1]
    with pytest.warns(RuntimeWarning, match="diverged"):
        runaway = wfr.Loop(atm, ss, mcao, mirrors, gain=0.5, delay=2, science=science, control="integrator").run(120)
    assert runaway.diverged is not None and runaway.residual.shape[0] == runaway.diverged + 1


def test_tomographic_loop_refuses_what_does_not_fit():
    ss, mirrors = _loop_system()
    tomo = Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, fit=[Source()])
    atm = wfr.FrozenFlow(ss[0], r0=0.15, L0=25.0, layers=FLOW_LAYERS, rng=4, steps=5, field=16.0)
    with pytest.raises(ValueError, match="tomography's own sensors"):
        wfr.Loop(atm, sensors(asterism(3, 15.0)), tomo, mirrors)
    with pytest.raises(ValueError, match="tomography's own mirrors"):
        wfr.Loop(atm, ss, tomo, mirrors[:1])
    with pytest.raises(ValueError, match="outside the atmosphere's field"):
        wfr.Loop(atm, ss, tomo, mirrors, science=[Source((30.0, 0.0))])
    with pytest.raises(ValueError, match="gain"):
        wfr.Loop(atm, ss, tomo, mirrors, gain=1.5)
    with pytest.raises(ValueError, match="steps"):
        wfr.Loop(atm, ss, tomo, mirrors).run(6)
    with pytest.raises(TypeError, match="by keyword"):
        wfr.Loop(atm, ss, tomo, mirrors, 0.5, 2)


def test_tip_tilt_sensor_measures_planes_and_completes_laser_tomography():
    ss, mirrors = _loop_system(stars=asterism(3, 15.0, altitude=90e3))
    tel = ss[0].telescope
    tt = wfr.TipTiltSensor(tel, Source((10.0, 0.0)))
    xs, ys = lattice_points(tel)
    plane = (0.4 + 1.5 * xs - 0.7 * ys).reshape(tel.lattice_size, -1)
    assert np.allclose(tt.measure(plane), [1.5, -0.7], atol=1e-12)
    with pytest.raises(ValueError, match="natural star"):
        wfr.TipTiltSensor(tel, Source(altitude=90e3))
    # Laser stars alone leave the turbulence's tip/tilt; one natural tip/tilt star takes it out.
    atm = wfr.FrozenFlow(ss[0], r0=0.15, L0=25.0, layers=FLOW_LAYERS, rng=6, steps=100, rate=500.0, field=16.0)
    lasers = Tomography(ss, mirrors[:1], r0=0.15, profile=TWO_LAYERS, noise=0.3)
    alone = wfr.Loop(atm, ss, lasers, mirrors[:1], gain=0.5, delay=2).run(100)
    both = Tomography([*ss, tt], mirrors[:1], r0=0.15, profile=TWO_LAYERS, noise=[0.3] * 3 + [0.01])
    completed = wfr.Loop(atm, [*ss, tt], both, mirrors[:1], gain=0.5, delay=2).run(100)
    assert completed.mean_residual_nm(20)[0] < 0.5 * alone.mean_residual_nm(20)[0], (
        completed.mean_residual_nm(20), alone.mean_residual_nm(20))  # fmt: skip
    ho = completed.mean_residual_nm(20, high_order=True)[0]
    assert ho < completed.mean_residual_nm(20)[0] < 1.3 * ho


@pytest.mark.parametrize("method", ["sparse", "cg", "dense"])
def test_without_laser_focus_a_laser_stars_focus_changes_nothing(method):
    # laser_focus=False: a focus (and tip/tilt) added to a laser star's slopes is not used; the
    # natural star's focus is (a tip/tilt/focus sensor measures a R for a r², R the radius).
    ss = sensors(asterism(3, 20.0, altitude=90e3), noise=0.5)
    tel = ss[0].telescope
    ttf = wfr.TipTiltSensor(tel, Source((10.0, 0.0)), noise=0.01, focus=True)
    xs, ys = lattice_points(tel)
    focus = (0.4 + 1.5 * xs - 0.7 * ys + 0.3 * (xs**2 + ys**2)).reshape(tel.lattice_size, -1)
    assert np.allclose(ttf.noiseless().measure(focus), [1.5, -0.7, 0.3 * tel.diameter / 2], atol=1e-12)
    assert wfr.TipTiltSensor(tel).measure(focus).shape == (2,)
    tomo = Tomography([*ss, ttf], r0=0.15, profile=TWO_LAYERS, laser_focus=False, method=method)
    keeps = Tomography([*ss, ttf], r0=0.15, profile=TWO_LAYERS, method=method)
    rng = np.random.default_rng(3)
    slopes = [rng.standard_normal(s.geometry.n_slopes) for s in ss] + [rng.standard_normal(3)]
    moved = [v.copy() for v in slopes]
    moved[1] = moved[1] + 4.0 * ss[1].noiseless().measure(focus)
    natural = [v.copy() for v in slopes]
    natural[3][2] += 1.0

    def change(t, other):  # each estimate from zero (cg: the same iterations on the same right-hand side)
        t.reset()
        first = t.estimate(slopes)
        t.reset()
        return np.max(np.abs(first - t.estimate(other))) / np.max(np.abs(first))

    # cg: the right-hand sides differ by rounding (the focus removed to 1e-15 of itself), which
    # iterations on a system this ill-conditioned (the layers' pistons and tilts pinned only by the
    # prior's diagonal) amplify: to 2e-4-7e-3 of the estimate after 100 (measured), 2e-10 after 10.
    tomo.iterations = keeps.iterations = (10, 10)
    assert change(tomo, moved) < (1e-8 if method == "cg" else 1e-9)
    assert change(keeps, moved) > 1e-3 and change(tomo, natural) > 1e-3


# -- conjugate gradients (method="cg") --------------------------------------------------------


def _cg_system():
    ss = [s.noiseless() for s in sensors(asterism(3, 15.0, altitude=90e3))]
    dm = wfr.DeformableMirror(geometry(), coupling=0.3)
    high = wfr.DeformableMirror(wfr.Geometry("fried", 13, pitch=PITCH), coupling=0.3, altitude=8000.0)
    return ss, [dm, high], list(asterism(3, 8.0, centre=True))


def test_laser_rays_fall_on_each_layers_lattice_shifted():
    # The layers' nodes are closer by the cone factor (MAOS's choice): a laser star's lattice then
    # lands on every layer as the node grid shifted by a constant, so the bilinear weights are the
    # same at every sample (a shift-invariant model, what the Fourier preconditioner assumes).
    ss, mirrors, fit = _cg_system()
    tomo = Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, fit=fit, noise=0.3)
    x, y = lattice_points(ss[0].telescope)
    for grid, h in zip(tomo.grids, tomo.altitudes, strict=True):
        assert grid.spacing == pytest.approx(tomo.spacing * (1 - h / 90e3), rel=1e-12)
        for s in ss:
            u, v = wfr.reconstruction.tomography.footprint(s.source, h, x, y)
            fu = (u - grid.x0) / grid.spacing - x / tomo.spacing
            fv = (v - grid.y0) / grid.spacing - y / tomo.spacing
            assert np.ptp(fu) < 1e-9 and np.ptp(fv) < 1e-9


def test_fourier_preconditioner_is_symmetric_and_positive():
    ss, mirrors, fit = _cg_system()
    tomo = Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, fit=fit, noise=0.3, method="cg")
    rng = np.random.default_rng(3)
    u, v = rng.standard_normal((2, tomo.n_nodes))
    pu, pv = tomo._precondition(u), tomo._precondition(v)
    assert u @ pv == pytest.approx(v @ pu, rel=1e-10)
    assert u @ pu > 0 and v @ pv > 0


def test_cg_converges_to_the_sparse_estimate():
    # From zero on noiseless slopes of a frozen screen: the on-axis and off-axis high-order phase
    # (tip/tilt removed: laser stars do not see it) of the iterate against the factor's solution.
    # Measured: 0.135 / 0.149 after 20 iterations, 0.019 / 0.021 after 100, 0.008 / 0.010 after 200.
    ss, mirrors, fit = _cg_system()
    atm = wfr.FrozenFlow(ss[0], r0=0.15, L0=25.0, layers=FLOW_LAYERS, rng=5, steps=1, field=16.0)
    slopes = [s.measure(atm.screen(0, source=s.source)) for s in ss]
    direct = Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, fit=fit, noise=0.3)
    exact = direct.estimate(slopes)
    pupil = ss[0].telescope.pupil
    errors = []
    for iterations in (20, 100):
        cg = Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, fit=fit, noise=0.3, method="cg",
                        iterations=iterations)  # fmt: skip
        assert cg.iterations == (max(100, iterations), iterations)
        cg.iterations = (iterations, iterations)
        x = cg.estimate(slopes)
        errors.append([
            math.sqrt(pupil_residual(direct.phase(exact, s) - cg.phase(x, s), pupil, True)
                      / pupil_residual(direct.phase(exact, s), pupil, True))
            for s in (Source(), Source((8.0, 0.0)))
        ])  # fmt: skip
    assert np.all(np.array(errors[1]) < 0.03), errors
    assert np.all(np.array(errors[1]) < 0.5 * np.array(errors[0])), errors


def test_cg_loop_matches_the_factor_and_repeats():
    # Warm-started from the previous frame, 20 iterations a frame close the loop within 3 % of the
    # factor (measured 0.9 %); 5 do not (measured +24 %); a second run repeats the first bit for bit
    # (run() forgets the last estimate).
    ss, mirrors, fit = _cg_system()
    atm = wfr.FrozenFlow(ss[0], r0=0.15, L0=25.0, layers=FLOW_LAYERS, rng=5, steps=150, rate=500.0, field=16.0)
    science = [Source(), Source((8.0, 0.0))]
    results = {}
    for method, iterations in (("sparse", None), ("cg", 20), ("cg", 5)):
        tomo = Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, fit=fit, noise=0.3, method=method,
                          iterations=iterations)  # fmt: skip
        loop = wfr.Loop(atm, ss, tomo, mirrors, gain=0.5, delay=2, science=science)
        first = loop.run(150)
        results[method, iterations] = first.mean_residual_nm(30, high_order=True)
        if method == "cg" and iterations == 20:
            assert np.array_equal(loop.run(150).residual, first.residual)
    assert np.all(np.abs(results["cg", 20] / results["sparse", None] - 1) < 0.03), results
    assert np.all(results["cg", 5] > 1.1 * results["sparse", None]), results


def test_cg_refuses_bad_iterations():
    ss, mirrors, fit = _cg_system()
    for bad in (0, 2.5, "many"):
        with pytest.raises((ValueError, TypeError), match="iterations"):
            Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, fit=fit, noise=0.3, method="cg", iterations=bad)


# -- split tomography ---------------------------------------------------------------------------


def _split_system():
    ss = sensors(asterism(3, 15.0, altitude=90e3), noise=0.3)
    tel = ss[0].telescope
    natural = [wfr.TipTiltSensor(tel, Source(d), noise=0.01, rng=k, focus=k == 0)
               for k, d in enumerate([(12.0, 0.0), (-10.0, 10.0), (-10.0, -10.0)])]  # fmt: skip
    dm = wfr.DeformableMirror(geometry(), coupling=0.3)
    high = wfr.DeformableMirror(wfr.Geometry("fried", 13, pitch=PITCH), coupling=0.3, altitude=8000.0)
    return ss, natural, [dm, high], list(asterism(3, 8.0, centre=True))


def test_low_order_modes_and_their_removal():
    from wfrecon.reconstruction.low_order import LowOrder

    ss, natural, mirrors, fit = _split_system()
    tomo = Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, fit=fit, noise=0.3, laser_focus=False)
    lo = LowOrder(natural, tomo)
    assert lo.names == ("tip", "tilt", "focus", "plate scale r²", "plate scale x²-y²", "plate scale 2xy")
    c = np.random.default_rng(2).standard_normal(lo.modes.shape[0])
    cleared = lo.remove(c)
    # Removed in the fit's metric: nothing of the modes is left there, and removing again does nothing.
    assert np.max(np.abs(lo.modes.T @ tomo.fit_metric(cleared))) < 1e-10 * np.max(
        np.abs(lo.modes.T @ tomo.fit_metric(c))
    )
    assert np.max(np.abs(lo.remove(cleared) - cleared)) < 1e-12 * np.max(np.abs(c))
    # The natural stars see the modes they are made for: the reconstructor inverts its interaction.
    assert np.allclose(lo.reconstructor @ lo.interaction, np.eye(len(lo.names)), atol=1e-6)
    # A plate-scale mode is (nearly) nothing on axis and a tip/tilt growing with the field.
    xs, ys = lattice_points(ss[0].telescope)
    pupil = ss[0].telescope.pupil
    views = [(wfr.reconstruction.tomography.mirrors_matrix(mirrors, s, xs, ys) @ lo.modes[:, 3]).reshape(pupil.shape)
             for s in (Source(), Source((8.0, 0.0)))]  # fmt: skip
    assert pupil_residual(views[0], pupil) < 0.02 * pupil_residual(views[1], pupil)
    assert pupil_residual(views[1], pupil, tilt=True) < 0.05 * pupil_residual(views[1], pupil)
    with pytest.raises(ValueError, match="3 measurements see 3 of the 6"):
        LowOrder(natural[:1], tomo)
    with pytest.raises(ValueError, match="laser star"):
        LowOrder(ss[:1], tomo)


def test_split_tomography_closes_the_loop_near_the_integrated_one():
    # MCAO, 3 laser stars without tip/tilt and focus, 3 natural stars (one measuring focus): the
    # integrated tomography uses all six; split uses the lasers for the high orders and the natural
    # stars for the six low-order modes. Measured: 105.3 / 102.4 nm against 101.9 / 101.3 (on axis, 8"
    # out); the lasers alone leave their tip/tilt (242 nm over these 150 steps).
    ss, natural, mirrors, fit = _split_system()
    atm = wfr.FrozenFlow(ss[0], r0=0.15, L0=25.0, layers=FLOW_LAYERS, rng=5, steps=150, rate=500.0, field=16.0)
    science = [Source(), Source((8.0, 0.0))]
    both = Tomography([*ss, *natural], mirrors, r0=0.15, profile=TWO_LAYERS, fit=fit, noise=[0.3] * 3 + [0.01] * 3,
                      laser_focus=False)  # fmt: skip
    integrated = wfr.Loop(atm, [*ss, *natural], both, mirrors, gain=0.5, delay=2, science=science).run(150)
    lasers = Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, fit=fit, noise=0.3, laser_focus=False)
    loop = wfr.Loop(atm, ss, lasers, mirrors, gain=0.5, delay=2, science=science, natural=natural)
    split = loop.run(150)
    alone = wfr.Loop(atm, ss, lasers, mirrors, gain=0.5, delay=2, science=science).run(150)
    ratio = split.mean_residual_nm(30) / integrated.mean_residual_nm(30)
    assert np.all((0.95 < ratio) & (ratio < 1.06)), ratio
    assert np.all(alone.mean_residual_nm(30) > 2 * split.mean_residual_nm(30))
    with pytest.raises(ValueError, match="already one of the tomography's sensors"):
        wfr.Loop(atm, [*ss, *natural], both, mirrors, natural=natural[:1])


def test_diffractive_laser_sensors_close_the_loop_through_their_geometric_model():
    # Camera spots (16 lambda/d of field, 500 photons and 1 e- a lenslet): the tomography models each
    # by its geometric twin, the loop senses with the spots. Measured: 134.7 nm on axis against the
    # geometric sensors' 127.8 (their noise 0.3 rad/m, the spots' 1.96, measured on a flat screen).
    g = geometry()
    stars = asterism(3, 15.0, altitude=90e3)
    spots = [wfr.ShackHartmann(g, oversample=16, source=s, optics="diffractive", lenslet_pixels=16, sampling=1.0,
                               photons=500.0, read_noise=1.0, rng=k) for k, s in enumerate(stars)]  # fmt: skip
    plain = [wfr.ShackHartmann(g, oversample=16, source=s, noise=0.3, rng=k) for k, s in enumerate(stars)]
    tel = plain[0].telescope
    tip_tilt = [wfr.TipTiltSensor(tel, Source((12.0, 0.0)), noise=0.01, rng=9)]
    dm = wfr.DeformableMirror(g, coupling=0.3)
    atm = wfr.FrozenFlow(plain[0], r0=0.15, L0=25.0, layers=FLOW_LAYERS, rng=5, steps=150, rate=500.0, field=16.0)
    flat = np.zeros((tel.lattice_size, tel.lattice_size))
    noise = float(np.std(np.concatenate([spots[0].measure(flat) for _ in range(20)])))
    results = []
    for ss, sigma in ((plain, 0.3), (spots, noise)):
        tomo = Tomography([*ss, *tip_tilt], [dm], r0=0.15, profile=TWO_LAYERS, noise=[sigma] * 3 + [0.01])
        results.append(wfr.Loop(atm, [*ss, *tip_tilt], tomo, [dm], gain=0.5, delay=2).run(150).mean_residual_nm(30)[0])
    assert results[1] < 1.2 * results[0], results
    with pytest.raises(ValueError, match="give noise="):
        Tomography(spots, [dm], r0=0.15, profile=TWO_LAYERS)
    pyramid = wfr.Pyramid(g, 4, source=Source())
    with pytest.raises(ValueError, match="not a Pyramid"):
        Tomography([pyramid], r0=0.15, profile=TWO_LAYERS)


def test_tomographic_loop_psf_per_science_direction():
    # The long-exposure PSF of each science direction: a flat residual is the diffraction-limited
    # PSF (peak 1); every PSF sums to P² / n_pupil (Parseval); a closed loop's long-exposure Strehl
    # is near Maréchal's (exp(-sigma²) over the same kept steps) where the residual is small.
    ss, mirrors = _loop_system(noise=0.3)
    atm = wfr.FrozenFlow(ss[0], r0=0.15, L0=25.0, layers=FLOW_LAYERS, rng=5, steps=120, rate=500.0, field=16.0)
    science = [Source(), Source((8.0, 0.0))]
    tomo = Tomography(ss, mirrors, r0=0.15, profile=TWO_LAYERS, fit=list(asterism(3, 8.0, centre=True)))
    result = wfr.Loop(atm, ss, tomo, mirrors, gain=0.5, delay=2, science=science, psf_every=5).run(120)
    assert result.kept.shape[:2] == (2, 24) and np.array_equal(result.kept_steps, np.arange(0, 120, 5))
    n_pupil = int(result.pupil_box.sum())
    for j in range(2):
        psf = result.psf(2.2e-6, 40, j)
        assert psf.sum() == pytest.approx(psf.shape[0] ** 2 / n_pupil, rel=1e-10)
        kept = result.kept_steps >= 40
        marechal = np.mean(np.exp(-((result.residual[result.kept_steps[kept], j] * 500e-9 / 2.2e-6) ** 2)))
        assert psf.max() == pytest.approx(marechal, rel=0.08), (psf.max(), marechal)
    flat = wfr.TomographyResult(result.residual, result.residual_ho, result.turbulence, result.science, 500e-9,
                                kept=np.zeros_like(result.kept), kept_steps=result.kept_steps,
                                pupil_box=result.pupil_box)  # fmt: skip
    assert flat.long_exposure_strehl(1.65e-6) == pytest.approx([1.0, 1.0], abs=1e-12)
    with pytest.raises(ValueError, match="direction"):
        result.psf(2.2e-6, 0, 2)
