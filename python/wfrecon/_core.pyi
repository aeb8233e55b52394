"""Type stubs for the Rust extension module wfrecon._core (checked by mypy.stubtest)."""

from collections.abc import Sequence
from typing import Any, Final, Literal, final

import numpy as np
import numpy.typing as npt
import scipy.sparse
from typing_extensions import Self, disjoint_base

__all__ = [
    "BOUNDARIES",
    "CENTROID_METHODS",
    "CuReD",
    "DEFAULT_CURED_DOMAIN",
    "DEFAULT_ITERATIONS",
    "DEFAULT_MEMORY_LIMIT",
    "FILTERS",
    "Fourier",
    "GEOMETRIES",
    "Geometry",
    "LatticeMap",
    "LeastSquares",
    "Linear",
    "MAX_ITERATIONS",
    "MAX_N",
    "METHODS",
    "MemoryLimitError",
    "PyramidOptics",
    "RealTime",
    "Reconstructor",
    "SPOT_BINS_PER_PIXEL",
    "MAX_SPOT_TRANSFORM",
    "FOURIER_SPLIT_MIN",
    "__version__",
    "centroid_boxes",
    "mirror_project",
    "mirror_residual",
    "spot_images",
]

__version__: Final[str]
DEFAULT_MEMORY_LIMIT: Final[int]
MAX_N: Final[int]
DEFAULT_ITERATIONS: Final[int]
MAX_ITERATIONS: Final[int]
GEOMETRIES: Final[tuple[str, ...]]
METHODS: Final[tuple[str, ...]]
BOUNDARIES: Final[tuple[str, ...]]
FILTERS: Final[tuple[str, ...]]
CENTROID_METHODS: Final[tuple[str, ...]]
SPOT_BINS_PER_PIXEL: Final[int]
MAX_SPOT_TRANSFORM: Final[int]
DEFAULT_CURED_DOMAIN: Final[int]
FOURIER_SPLIT_MIN: Final[int]

def centroid_boxes(
    frames: npt.NDArray[Any],
    lenslet_pixels: int,
    method: str,
    threshold: float | None = None,
    fwhm: float | None = None,
    template: _Array | None = None,
    window: int | None = None,
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], int]: ...
def spot_images(
    screens: npt.NDArray[np.float64],
    q: int,
    p: int,
    k: int,
    row_origins: Sequence[int],
    col_origins: Sequence[int],
    lit: npt.NDArray[np.bool_],
    flux: float,
) -> npt.NDArray[np.float32]: ...

class MemoryLimitError(ValueError): ...

_Kind = Literal["fried", "hudgin", "southwell"]
_Boundary = Literal["periodic", "extension", "mirror", "gerchberg"]
_Filter = Literal["least-squares", "modified-hudgin"]
# Names are taken in any case (and "shack-hartmann" for "southwell"): arguments are str,
# properties give the canonical names (GEOMETRIES, METHODS, BOUNDARIES, FILTERS).
_Array = npt.ArrayLike
_Phase = npt.NDArray[np.float64]

@final
class Geometry:
    def __new__(cls, kind: str, n: int, mask: _Array | None = None, pitch: float = 1.0) -> Self: ...
    @property
    def kind(self) -> _Kind: ...
    @property
    def n(self) -> int: ...
    @property
    def pitch(self) -> float: ...
    @property
    def phase_shape(self) -> tuple[int, int]: ...
    @property
    def slope_shapes(self) -> tuple[tuple[int, int], tuple[int, int]]: ...
    @property
    def mask(self) -> npt.NDArray[np.bool_]: ...
    @property
    def n_phase(self) -> int: ...
    @property
    def n_slopes(self) -> int: ...
    def slope_masks(self) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]: ...
    def stack_slopes(self, sx: _Array, sy: _Array) -> npt.NDArray[np.float64]: ...
    def split_slopes(self, slopes: _Array) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]: ...
    def operators(self) -> tuple[scipy.sparse.csr_array, scipy.sparse.csr_array]: ...
    def null_space(self) -> npt.NDArray[np.float64]: ...

@disjoint_base
class Reconstructor:
    # Each class below mirrors the extension's signatures and properties (stubtest checks
    # them), so their declarations repeat in shape by design.
    def __new__(cls, engine: Reconstructor, /) -> Self: ...
    @property
    def geometry(self) -> Geometry: ...
    def reconstruct(self, sx: _Array, sy: _Array, out: _Phase | None = None) -> _Phase: ...

@final
class LeastSquares(Reconstructor):
    def __new__(
        cls,
        geometry: Geometry,
        method: str = "auto",
        memory_limit: int | float = 2147483648,
        dtype: object = "float64",
        *,
        noise: float | tuple[_Array, _Array] | None = None,
        regularization: float | None = None,
        biharmonic: float | None = None,
    ) -> Self: ...
    @property
    def method(self) -> Literal["dense", "sparse"]: ...
    @property
    def dtype(self) -> Literal["float64", "float32"]: ...
    @property
    def factor_nnz(self) -> int: ...
    def matrix(self) -> npt.NDArray[np.float64]: ...
    def noise_propagation(self) -> float: ...

@final
class Fourier(Reconstructor):
    def __new__(
        cls,
        geometry: Geometry,
        boundary: str = "extension",
        iterations: int | None = None,
        filter: str = "least-squares",
        memory_limit: int | float = 2147483648,
        *,
        r0: float | None = None,
        L0: float = ...,
        noise: float = 0.0,
        aliasing: bool = False,
        dtype: object = "float64",
    ) -> Self: ...
    @property
    def boundary(self) -> _Boundary: ...
    @property
    def filter(self) -> _Filter: ...
    @property
    def iterations(self) -> int: ...
    @property
    def grid(self) -> int: ...
    @property
    def r0(self) -> float | None: ...
    @property
    def L0(self) -> float | None: ...
    @property
    def noise(self) -> float | None: ...
    @property
    def aliasing(self) -> bool: ...
    @property
    def dtype(self) -> Literal["float64", "float32"]: ...

@final
class Linear(Reconstructor):
    def __new__(
        cls,
        geometry: Geometry,
        matrix: _Array,
        dtype: object = "float64",
        *,
        output: Literal["phase", "commands"] = "phase",
    ) -> Self: ...
    @classmethod
    def from_interaction_matrix(
        cls,
        im: object,
        geometry: Geometry,
        *,
        method: Literal["tsvd", "tikhonov"] = "tsvd",
        cutoff: float | None = None,
        alpha: float | None = None,
        dtype: object = "float64",
        memory_limit: int | None = None,
    ) -> Linear: ...
    @property
    def output(self) -> Literal["phase", "commands"]: ...
    @property
    def dtype(self) -> Literal["float64", "float32"]: ...
    def matrix(self) -> npt.NDArray[np.float64]: ...

@final
class CuReD(Reconstructor):
    def __new__(cls, geometry: Geometry, domain: int | None = None) -> Self: ...
    @property
    def domain(self) -> int: ...

@final
class PyramidOptics:
    def __new__(
        cls,
        cells: int,
        size: int,
        offset: int,
        pixel: int,
        samples: int,
        origin: int,
        amplitude: npt.NDArray[np.float64],
        shifts: npt.NDArray[np.float64],
        flux: float,
        single: bool,
    ) -> Self: ...
    @property
    def pixels(self) -> int: ...
    @property
    def points(self) -> int: ...
    def frames(self, screens: npt.NDArray[np.float64], out: npt.NDArray[np.float64]) -> None: ...

@final
class RealTime:
    def __new__(
        cls,
        height: int,
        width: int,
        p: int,
        threshold: float | None,
        reconstructor: Reconstructor,
        commands_out: bool,
        boxes: Sequence[int],
        slopes: Sequence[int],
        reference: npt.NDArray[np.float64],
        scale: float,
        influence: tuple[Sequence[int], Sequence[int], Sequence[float]] | None,
        gain: float,
        leak: float,
        clip: float,
        record: int,
    ) -> Self: ...
    def step(self, frame: npt.NDArray[Any], out: npt.NDArray[np.float64]) -> None: ...
    def commands(self) -> npt.NDArray[np.float64]: ...
    def latency(self) -> npt.NDArray[np.float64]: ...
    def reset(self) -> None: ...

@final
class LatticeMap(Reconstructor):
    def __new__(
        cls,
        geometry: Geometry,
        normal: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]],
        rhs: tuple[npt.NDArray[np.int64], npt.NDArray[np.int64], npt.NDArray[np.float64]],
        read: npt.NDArray[np.int64],
        pieces: npt.NDArray[np.int64],
        memory_limit: int | float | None = None,
        dtype: object = None,
    ) -> Self: ...
    @property
    def factor_nnz(self) -> int: ...
    @property
    def dtype(self) -> Literal["float64", "float32"]: ...

def mirror_residual(
    profile: npt.NDArray[np.float64],
    commands: npt.NDArray[np.float64],
    screen: npt.NDArray[np.float64],
    pupil: npt.NDArray[np.float64],
    out: npt.NDArray[np.float64],
) -> tuple[float, float]: ...
def mirror_project(
    profile: npt.NDArray[np.float64], screen: npt.NDArray[np.float64], out: npt.NDArray[np.float64]
) -> None: ...
