"""Files in and out: FITS (astropy), .npy and .npz arrays, the phase and its report, interaction
matrices, AO telemetry in the AOT standard (aotpy), measured slopes (``read_slopes``) and system
description files (``load_system``: wfrecon's TOML, and P3 / TIPTOP's .ini)."""

from .aot import read_aot, write_aot
from .files import FileProblem, read_fits, read_frames, read_interaction_matrix, write_interaction_matrix
from .slopes import Slopes, read_slopes
from .system_file import System, SystemFileError, load_system

__all__ = [
    "FileProblem",
    "Slopes",
    "System",
    "SystemFileError",
    "load_system",
    "read_aot",
    "read_fits",
    "read_frames",
    "read_interaction_matrix",
    "read_slopes",
    "write_aot",
    "write_interaction_matrix",
]
