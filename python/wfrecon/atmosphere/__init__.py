"""The turbulence: random phase screens, von Kármán layers at altitudes carried by the wind
(frozen flow) and the seeing that changes, turbulence profiles (theta0, the cone's d0,
compression), the statistics minimum-variance reconstructors need, and r0, L0 and the noise
estimated from the slopes (once, or tracked over a stream)."""

from . import profiles, screens, statistics
from .estimation import (
    JACKKNIFE_BLOCKS,
    MIN_ERROR_FRAMES,
    TRACKER_WINDOW,
    TurbulenceEstimate,
    TurbulenceTracker,
    estimate_turbulence,
)
from .frozen_flow import (
    DEFAULT_FLOW_STEPS,
    MAX_SCREEN_SIDE,
    SEEING_HIGH,
    SEEING_LOW,
    SEEING_TIME,
    FrozenFlow,
    SeeingWalk,
    screen_side,
)
from .profiles import PROFILES, Profile, profile
from .statistics import (
    QUADRATURE_NODES,
    laplacian_variance,
    lenslet_corners,
    phase_slope_covariance,
    point_structure,
    slope_covariance,
    structure_function,
)

__all__ = [
    "PROFILES",
    "Profile",
    "profile",
    "profiles",
    "DEFAULT_FLOW_STEPS",
    "JACKKNIFE_BLOCKS",
    "MIN_ERROR_FRAMES",
    "QUADRATURE_NODES",
    "TRACKER_WINDOW",
    "laplacian_variance",
    "lenslet_corners",
    "phase_slope_covariance",
    "point_structure",
    "slope_covariance",
    "statistics",
    "structure_function",
    "FrozenFlow",
    "MAX_SCREEN_SIDE",
    "SEEING_HIGH",
    "SEEING_LOW",
    "SEEING_TIME",
    "SeeingWalk",
    "TurbulenceEstimate",
    "TurbulenceTracker",
    "estimate_turbulence",
    "screen_side",
    "screens",
]
