"""Control: the loop (integrator or pseudo-open-loop control, any sensor, the mirror, the
residual, Strehl and PSF), the tomographic loop (many sensors and mirrors, science directions), its
stability, and optimised modal gains from its telemetry."""

from . import modal
from .loop import DIVERGENCE_FACTOR, LOOP_MODES, Loop, LoopResult
from .modal import ModalGains, optimize_modal_gains
from .optical_gains import OpticalGains
from .realtime import RealTime
from .stability import CONTROLS, stable_gain, transfer_functions
from .tomographic_loop import TomographicLoop, TomographyResult

__all__ = [
    "CONTROLS",
    "DIVERGENCE_FACTOR",
    "LOOP_MODES",
    "Loop",
    "LoopResult",
    "ModalGains",
    "OpticalGains",
    "RealTime",
    "TomographicLoop",
    "TomographyResult",
    "modal",
    "optimize_modal_gains",
    "stable_gain",
    "transfer_functions",
]
