"""Zernike modes (Noll): the index table, orthonormality, exact fits, bounded high orders, masks that
cannot tell modes apart, and reports at any scale."""

import math
from fractions import Fraction

import numpy as np
import pytest

import wfrecon as wfr
from wfrecon import zernike


# Zernike modes stay within their bound at high order; the recurrence is exact.
def test_zernike_modes_are_bounded_at_high_order_and_the_recurrence_is_exact():
    mask = wfr.circular_mask(32)
    modes = wfr.zernike.basis(mask, 1500)
    bound = np.array([math.sqrt(2 * (wfr.zernike.noll_indices(j)[0] + 1)) for j in range(1, 1501)])
    assert np.all(np.nanmax(np.abs(modes), axis=(1, 2)) <= bound * (1 + 1e-9))

    def exact(n, m, rho):  # the explicit sum in rational arithmetic
        return sum(
            (-1) ** k * Fraction(math.factorial(n - k), math.factorial(k) * math.factorial((n + m) // 2 - k)
                                 * math.factorial((n - m) // 2 - k)) * rho ** (n - 2 * k)
            for k in range((n - m) // 2 + 1)
        )  # fmt: skip

    rho = np.array([0.1, 0.55, 0.9, 1.0])
    for n, m in [(40, 0), (41, 3), (60, 10), (80, 2)]:
        got = wfr.zernike._radial(n, m, rho, {})
        want = [float(exact(n, m, Fraction(v).limit_denominator(10**6))) for v in rho]
        np.testing.assert_allclose(got, want, atol=1e-11)
    with pytest.raises(ValueError, match="radius"):
        wfr.zernike.basis(mask, 10, radius=1e-300)


def test_noll_indices_follow_noll_1976():
    table = [(0, 0), (1, 1), (1, -1), (2, 0), (2, -2), (2, 2), (3, -1), (3, 1), (3, -3), (3, 3), (4, 0)]
    assert [zernike.noll_indices(j) for j in range(1, 12)] == table
    assert zernike.noll_indices(22) == (6, 0)
    with pytest.raises(ValueError, match="integer >= 1 \\(a Noll index\\)"):
        zernike.noll_indices(0)


def test_modes_are_orthonormal_on_the_unit_disk_and_x_is_columns():
    n = 300
    disk = wfr.circular_mask(n)
    z = zernike.basis(disk, 21)[:, disk]
    gram = z @ z.T / disk.sum()
    assert np.abs(gram - np.eye(21)).max() < 5e-3  # sampling of the disk's edge
    tilt_x = zernike.basis(np.ones((4, 4), bool), 3)[1]
    np.testing.assert_allclose(tilt_x[0], 2 * (np.arange(4) - 1.5) / 2)  # Z2 = 2 rho cos(theta) = 2 x
    np.testing.assert_allclose(zernike.basis(np.ones((4, 4), bool), 3)[2][:, 0], 2 * (np.arange(4) - 1.5) / 2)


def test_fit_recovers_the_coefficients_of_sampled_zernikes():
    mask = wfr.circular_mask(24)
    rng = np.random.default_rng(2)
    coef = rng.normal(size=(3, 21))
    z = zernike.basis(mask, 21)
    phase = np.einsum("fj,jyx->fyx", coef, np.nan_to_num(z))
    phase[:, ~mask] = np.nan
    np.testing.assert_allclose(zernike.fit(phase, mask, 21), coef, atol=1e-10)
    np.testing.assert_allclose(zernike.fit(phase[1], mask, 21), coef[1], atol=1e-10)
    with pytest.raises(ValueError, match="finite values inside the mask"):
        zernike.fit(np.full((24, 24), np.nan), mask, 3)
    with pytest.raises(ValueError, match="at most the 4 valid points"):
        zernike.fit(np.zeros((2, 2)), np.ones((2, 2), bool), 5)


def test_zernike_fits_refuse_a_mask_that_cannot_tell_the_modes_apart():
    """Three points in a row cannot tell tilt along y from piston: the fit said nothing and gave
    one of infinitely many answers; the report then lists only the modes the points determine."""
    from wfrecon.io.files import phase_report

    mask = np.zeros((5, 5), bool)
    mask[2, 1:4] = True
    with pytest.raises(ValueError, match="cannot tell Noll modes 1 .. 3 apart"):
        zernike.fit(np.zeros((5, 5)), mask, 3)
    np.testing.assert_allclose(zernike.fit(np.where(mask, 1.0, np.nan), mask, 2), [1.0, 0.0], atol=1e-12)
    report = phase_report(np.where(mask, np.arange(5.0)[None, :], np.nan), mask)
    assert len(report[0]["zernike"]) == 2


def test_phase_reports_hold_any_finite_scale():
    """rms, PV and Zernike coefficients of 1e200 and 1e-200 rad phases are the unit phase's times
    the scale (the rms was inf and 0)."""
    from wfrecon.io.files import phase_report

    mask = wfr.circular_mask(10)
    phase = np.where(mask, np.random.default_rng(2).normal(size=(10, 10)), np.nan)
    unit = phase_report(phase, mask)[0]
    for scale in (1e200, 1e-200):
        got = phase_report(phase * scale, mask)[0]
        assert got["rms"] == pytest.approx(unit["rms"] * scale, rel=1e-12)
        assert got["pv"] == pytest.approx(unit["pv"] * scale, rel=1e-12)
        np.testing.assert_allclose(np.array(got["zernike"]) / scale, unit["zernike"], rtol=1e-9, atol=1e-12)
    assert phase_report(np.zeros((0, 10, 10)), mask) == []
