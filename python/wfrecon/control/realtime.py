"""The real-time pipeline: one camera frame to the mirror's commands in one call into Rust.

``RealTime(sensor, reconstructor, dm, gain=0.5)`` is built once from a diffractive
Shack-Hartmann's calibration (its lenslet boxes, valid lenslets, centroider, pixel scale and
reference: the centroids of its flat-wavefront frame unless given), a reconstructor of its geometry
(a phase one, followed by the mirror's fit at its actuators, ``dm.fit(phase)`` without a sensor; or
an interaction-matrix one giving commands) and an integrator (gain, leak, clip). Then
``step(frame, out=commands)`` runs the chain of ``src/control/realtime.rs`` without the GIL, with
every buffer made at construction, and keeps each frame's time (``latency``, ``latency_summary``).

What a frame costs, and what a real-time engineer asks of it, is measured by
``benches/rtc.py`` (``wfrecon bench --only rtc``): medians, p99, maximum and jitter at 40 x 40,
64 x 64 and 80 x 80 lenslets of 16 x 16 pixels, against the float32 matrix-vector product.

Not here: modal gains (``ModalGains`` is a Python wrapper), the adaptive reconstructor, and thread
pinning (the pipeline runs on the calling thread and rayon's pool, which has no pinning).
"""

from __future__ import annotations

import warnings

import numpy as np

from .._core import RealTime as _RealTime
from .._core import Reconstructor
from ..correction.mirror import DeformableMirror
from ..sensing.centroiding import centroids
from ..sensing.shack_hartmann import ShackHartmann
from ..system import validation
from .stability import stable_gain

#: Frame times kept (a ring): ten minutes at 1 kHz.
DEFAULT_RECORD = 600_000
#: The centroiders the pipeline runs (the others are not in its Rust path).
PIPELINE_CENTROIDS = ("cog", "tcog")


class RealTime:
    """A camera frame to the mirror's commands in one call (module notes).

    Parameters
    ----------
    sensor : ShackHartmann
        A diffractive Shack-Hartmann (Fried or Southwell), centroider "cog" or "tcog": its frames'
        layout, valid lenslets, pixel scale and reference.
    reconstructor : Reconstructor
        A wfrecon reconstructor of the sensor's geometry: a phase one (then the mirror's fit), or
        one with ``output="commands"`` (``Linear.from_interaction_matrix``).
    dm : DeformableMirror
        The mirror of that geometry.
    gain : float
        The integrator's gain, stable at ``delay`` and ``leak`` (``stable_gain``).
    leak : float
        c <- leak c + gain delta, in (0, 1].
    delay : int
        Frames from an exposure to the mirror, for the stability check.
    clip : float, optional
        Largest absolute command, radians (default none).
    reference : array-like, optional
        (Ny, Nx, 2) reference centroids (x, y) in pixels from each box's centre (default: the
        sensor's noiseless flat-wavefront frame's).
    record : int
        Frame times kept.

    Raises
    ------
    TypeError
        A sensor, reconstructor or mirror of another kind.
    ValueError
        Parts of different geometries, a gain outside the stable range, values out of range.
    """

    def __init__(self, sensor, reconstructor, dm, *, gain: float = 0.5, leak: float = 1.0, delay: int = 2,
                 clip: float | None = None, reference=None, record: int = DEFAULT_RECORD):  # fmt: skip
        if not isinstance(sensor, ShackHartmann) or sensor.optics != "diffractive":
            raise TypeError(
                "sensor: expected a diffractive wfrecon.ShackHartmann (the pipeline reads camera frames of lenslet "
                f"boxes), got {sensor!r}"
            )
        if sensor.centroid not in PIPELINE_CENTROIDS:
            raise ValueError(
                f"sensor: its centroider {sensor.centroid!r} is not in the pipeline; expected one of "
                f"{', '.join(map(repr, PIPELINE_CENTROIDS))}"
            )
        if not isinstance(reconstructor, Reconstructor):
            raise TypeError(
                "reconstructor: expected a wfrecon reconstructor (LeastSquares, Fourier, CuReD, MAP, Linear...), "
                f"got {type(reconstructor).__name__}"
            )
        g = sensor.geometry
        if not validation.same_geometry(reconstructor.geometry, g):
            raise ValueError(f"reconstructor: made for {reconstructor.geometry!r}, the sensor's geometry is {g!r}")
        if not isinstance(dm, DeformableMirror):
            raise TypeError(f"dm: expected a wfrecon.DeformableMirror, got {type(dm).__name__}")
        dm.check_sensor(sensor)
        gain = validation.number(gain, "gain", "a loop gain", minimum=0.0)
        leak = validation.number(leak, "leak", "a leak factor", minimum=0.0, strict=True, maximum=1.0)
        delay = validation.integer(delay, "delay", 0, what="frames from exposure to correction")
        if not stable_gain(gain, leak, delay):
            raise ValueError(
                f"gain: {gain} with delay {delay} and leak {leak} is outside the integrator's stable range (a pole "
                "outside the unit circle)"
            )
        clip = np.inf if clip is None else validation.positive(clip, "clip", "the largest absolute command in radians")
        record = validation.integer(record, "record", 1, what="frame times kept")
        assert sensor.lenslet_pixels is not None, "a diffractive sensor has its pixels"
        p = int(sensor.lenslet_pixels)
        mask = np.asarray(g.slope_masks()[0])
        ny, nx = mask.shape
        if reference is None:
            flat = sensor.noiseless().images(np.zeros((sensor.lattice_size, sensor.lattice_size)))
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # the dark lenslets off the pupil: not read
                cx, cy = centroids(flat, p, method=sensor.centroid, threshold=sensor.centroid_options["threshold"])
            reference = np.stack([cx, cy], axis=-1)
        ref = validation.real_array(reference, "reference", "pixels")
        if ref.shape != (ny, nx, 2):
            raise ValueError(f"reference: expected ({ny}, {nx}, 2) centroids (x, y) in pixels, got {ref.shape}")
        valid = np.flatnonzero(mask.ravel()).astype(np.uint32)
        if not np.all(np.isfinite(ref.reshape(-1, 2)[valid])):
            raise ValueError("reference: expected finite centroids at every valid lenslet, got NaN or infinite ones")
        output = getattr(reconstructor, "output", "phase")
        influence = None
        if output == "phase" and dm.influence != "linear":
            a = dm.point_matrix().tocoo()
            influence = (a.row.tolist(), a.col.tolist(), a.data.tolist())
        threshold = sensor.centroid_options["threshold"] if sensor.centroid == "tcog" else None
        scale = 2 * np.pi / (g.pitch * sensor.sampling)
        self._rt = _RealTime(
            ny * p, nx * p, p, threshold, reconstructor, output == "commands", valid.tolist(), valid.tolist(),
            np.ascontiguousarray(ref.reshape(-1, 2)[valid]), scale, influence, gain, leak, float(clip), record,
        )  # fmt: skip
        self.sensor, self.reconstructor, self.dm = sensor, reconstructor, dm
        self.gain, self.leak, self.delay, self.clip = gain, leak, delay, clip
        self.frame_shape = (ny * p, nx * p)

    def __repr__(self) -> str:
        return (
            f"RealTime({self.frame_shape[0]} x {self.frame_shape[1]} px frames, {type(self.reconstructor).__name__}, "
            f"gain={self.gain}, leak={self.leak})"
        )

    def step(self, frame, out: np.ndarray | None = None) -> np.ndarray:
        """One camera frame to the commands (module notes).

        Parameters
        ----------
        frame : numpy.ndarray
            (rows, cols) float64, float32, uint16 or uint8 pixels, C-contiguous.
        out : numpy.ndarray, optional
            (N, N) float64 to write the commands into (no allocation).

        Returns
        -------
        numpy.ndarray
            (N, N) commands, radians, NaN off the actuators.

        Raises
        ------
        ValueError
            A frame of another shape or not C-contiguous, or whose valid lenslets have no
            finite centroid (a NaN pixel); the commands are then as they were.
        TypeError
            Pixels of another type.
        """
        n = self.sensor.geometry.n
        if out is None:
            out = np.empty((n, n))
        self._rt.step(frame, out)
        return out

    def commands(self) -> np.ndarray:
        """The commands at the actuators (valid phase points, C order), radians.

        Returns
        -------
        numpy.ndarray
            (n_actuators,) float64.
        """
        return self._rt.commands()

    @property
    def latency(self) -> np.ndarray:
        """Seconds per ``step``, oldest first (the last ``record``)."""
        return self._rt.latency()

    def latency_summary(self) -> dict:
        """Median, 99th percentile, maximum and jitter (p99 - median) of the kept frame times.

        Returns
        -------
        dict
            Seconds, and "frames".

        Raises
        ------
        ValueError
            No frame yet.
        """
        t = self.latency
        if t.size == 0:
            raise ValueError("latency: no frame has been stepped yet")
        median, p99 = (float(v) for v in np.percentile(t, [50, 99]))
        return {"frames": int(t.size), "median": median, "p99": p99, "max": float(t.max()), "jitter": p99 - median}

    def warm_up(self, frame, frames: int = 20) -> None:
        """Run ``frames`` steps on ``frame`` (page the buffers in, wake the threads), then reset:
        a flat mirror and an empty latency record.

        Parameters
        ----------
        frame : numpy.ndarray
            A frame, as ``step`` takes.
        frames : int
            Steps.
        """
        frames = validation.integer(frames, "frames", 1, what="warm-up steps")
        out = np.empty((self.sensor.geometry.n,) * 2)
        for _ in range(frames):
            self._rt.step(frame, out)
        self.reset()

    def reset(self) -> None:
        """A flat mirror and an empty latency record."""
        self._rt.reset()
