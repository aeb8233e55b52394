"""Scores: correlation, residual rms and Strehl of any finite values, and what they refuse."""

import numpy as np
import pytest

import wfrecon as wfr


def test_metrics_refuse_what_they_cannot_score():
    t = np.random.default_rng(0).normal(size=(6, 6))
    bad = t.copy()
    bad[2, 3] = np.inf
    with pytest.raises(ValueError, match=r"estimate: expected finite values \(NaN outside a mask\), got 1 infinite"):
        wfr.correlation(t, bad)
    with pytest.raises(TypeError, match=r"truth: expected a real array.*complex128"):
        wfr.residual_rms(t + 1j, t)
    with pytest.raises(TypeError, match=r"mask: expected a boolean array"):
        wfr.correlation(t, t, mask=np.ones((6, 6)))
    # 1-D: one set of points, one score (not one NaN per point)
    a, b = t.ravel(), 2 * t.ravel() + 1
    assert wfr.correlation(a, b) == pytest.approx(1.0)
    assert isinstance(wfr.residual_rms(a, a + 3), float)
    # Stacks with any leading axes give one score per frame.
    stack = np.stack([t, -t, t]).reshape(3, 1, 6, 6)
    np.testing.assert_allclose(wfr.correlation(stack, np.broadcast_to(t, stack.shape)), [[1.0], [-1.0], [1.0]])


# Scores of finite values, however large.
def test_scores_of_any_finite_values():
    assert wfr.correlation([1.0, 2.0, 3.0], [1e200, -1e200, 3e200]) == pytest.approx(0.5, rel=1e-12)
    a, b = np.array([1.0, 2.0, 4.0]), np.array([0.5, 2.5, 3.0])
    for k in (1e200, 1e-200, 1e307, 4e307):  # 4e307: values above 2^1023, whose next power of two overflows
        assert wfr.residual_rms(a * k, b * k) == pytest.approx(wfr.residual_rms(a, b) * k, rel=1e-12)
