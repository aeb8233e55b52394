"""Correction: the deformable mirror (influence, surface, fits, conjugation altitude) and its
calibration with a sensor (interaction matrices, command matrices)."""

from .interaction import (
    COMMAND_METHODS,
    DEFAULT_ALPHA,
    DEFAULT_CUTOFF,
    command_matrix,
    interaction_matrix,
    slope_centres,
)
from .mirror import FIT_MEMORY_LIMIT, FIT_RIDGE, INFLUENCE_FLOOR, INFLUENCES, DeformableMirror

__all__ = [
    "COMMAND_METHODS",
    "DEFAULT_ALPHA",
    "DEFAULT_CUTOFF",
    "DeformableMirror",
    "FIT_MEMORY_LIMIT",
    "FIT_RIDGE",
    "INFLUENCES",
    "INFLUENCE_FLOOR",
    "command_matrix",
    "interaction_matrix",
    "slope_centres",
]
