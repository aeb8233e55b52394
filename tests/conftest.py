import numpy as np
import pytest


@pytest.fixture
def rng():
    return np.random.default_rng(20261212)


def split_slopes(g, s):
    """Stacked valid-slope vector -> (sx, sy) arrays (zeros where invalid)."""
    (xr, xc), (yr, yc) = g.slope_shapes
    mx, my = g.slope_masks()
    sx = np.zeros((xr, xc))
    sy = np.zeros((yr, yc))
    nx = int(mx.sum())
    sx[mx] = s[:nx]
    sy[my] = s[nx:]
    return sx, sy


def stack_slopes(g, sx, sy):
    mx, my = g.slope_masks()
    return np.concatenate([sx[mx], sy[my]])
