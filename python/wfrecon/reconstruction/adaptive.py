"""A reconstructor that follows r0 and the noise as they change (the paper's closing point:
the coherence length fluctuates, so its real-time measurement becomes essential).

``Adaptive`` wraps any reconstructor that is built from (r0, noise) -- a Wiener filter, a
MAP -- with a ``TurbulenceTracker``: every slope frame goes to the tracker (O(slopes)); every
``every`` frames, once the tracker's window is full, the estimate is read and, if r0 or the
noise moved by more than ``tolerance`` (relative) from what the current reconstructor was
built with, a new one is built from the estimate. Frame by frame the tracker sees the slopes
it reconstructs; in a closed loop (``wfrecon.Loop``) it must see the turbulence, not the
residual, so the loop gives it pseudo-open-loop slopes, s + IM c (the closed-loop slopes plus
the interaction matrix times the commands on the mirror during the exposure): ``interaction=``.

What a re-tune costs is the build of the reconstructor (measured in docs/benchmarks.md): a
Wiener filter about a frame, a sparse MAP a sparse factorization.
"""

from __future__ import annotations

import math

import numpy as np

from .._core import Geometry
from ..atmosphere.estimation import TurbulenceTracker
from ..system import validation

#: Frames between looks at the tracker's estimate, and the relative change in r0 or the noise
#: that rebuilds the reconstructor.
RETUNE_EVERY, RETUNE_TOLERANCE = 100, 0.05


class Adaptive:
    """A reconstructor rebuilt from the tracked r0 and noise (module notes).

    Parameters
    ----------
    build : callable
        ``build(r0, noise)`` -> a reconstructor of ``geometry`` (r0 in metres, noise the slope
        noise standard deviation in rad per metre), e.g.
        ``lambda r0, noise: wfr.MAP(g, r0=r0, L0=25.0, noise=noise, method="sparse")``.
    geometry : Geometry
        The sensor's geometry (the tracker's and every built reconstructor's).
    r0 : float
        The first guess of r0, metres (what is built before the tracker knows).
    noise : float
        The first guess of the noise, rad per metre.
    tracker : TurbulenceTracker, optional
        Default ``TurbulenceTracker(geometry, L0=25.0)``.
    every : int
        Frames between looks at the estimate, >= 1.
    tolerance : float
        Relative change that rebuilds, >= 0.
    interaction : scipy.sparse array or array-like, optional
        The interaction matrix (n_slopes, n_actuators), for closed-loop use (pseudo-open-loop
        slopes); not needed frame by frame.

    Raises
    ------
    ValueError
        Parameters out of range, or a tracker or reconstructor of another geometry.
    """

    def __init__(
        self,
        build,
        geometry: Geometry,
        *,
        r0: float,
        noise: float,
        tracker: TurbulenceTracker | None = None,
        every: int = RETUNE_EVERY,
        tolerance: float = RETUNE_TOLERANCE,
        interaction=None,
    ):
        if not callable(build):
            raise TypeError(f"build: expected a callable build(r0, noise), got {type(build).__name__}")
        if not isinstance(geometry, Geometry):
            raise TypeError(f"geometry: expected a wfrecon.Geometry, got {type(geometry).__name__}")
        every = validation.integer(every, "every", 1, what="frames between looks at the estimate")
        tolerance = validation.number(tolerance, "tolerance", "a relative change", minimum=0.0)
        r0 = validation.positive(r0, "r0", "a Fried parameter in metres")
        noise = validation.number(noise, "noise", "a slope-noise standard deviation in rad/m", minimum=0.0)
        self.tracker = TurbulenceTracker(geometry, L0=25.0) if tracker is None else tracker
        if not isinstance(self.tracker, TurbulenceTracker):
            raise TypeError(f"tracker: expected a wfrecon.TurbulenceTracker, got {type(tracker).__name__}")
        if not validation.same_geometry(self.tracker.geometry, geometry):
            raise ValueError(f"tracker: made for {self.tracker.geometry!r}, expected {geometry!r}")
        self.build, self.geometry = build, geometry
        self.every, self.tolerance = int(every), float(tolerance)
        self.interaction = None
        if interaction is not None:
            import scipy.sparse

            im = (
                interaction
                if scipy.sparse.issparse(interaction)
                else validation.finite_array(interaction, "interaction", "slopes per radian of command")
            )
            if im.dtype.kind not in "fiu":
                raise TypeError(f"interaction: expected real numbers, got dtype {im.dtype}")
            if im.shape != (geometry.n_slopes, geometry.n_phase):
                raise ValueError(
                    f"interaction: expected shape ({geometry.n_slopes}, {geometry.n_phase}) (slopes x actuators), "
                    f"got {im.shape}"
                )
            self.interaction = scipy.sparse.csr_array(im, dtype=float)
        self.frames = 0
        #: (frame, r0 m, noise rad/m) of every rebuild, the first guess first.
        self.history: list[tuple[int, float, float]] = []
        self._rebuild(float(r0), float(noise))

    @property
    def output(self) -> str:
        """What ``reconstruct`` returns: the current reconstructor's output ("phase", or
        "commands" for a command matrix)."""
        return getattr(self.current, "output", "phase")

    def _rebuild(self, r0: float, noise: float) -> None:
        current = self.build(r0, noise)
        made = getattr(current, "geometry", None)
        if not (isinstance(made, Geometry) and validation.same_geometry(made, self.geometry)):
            raise ValueError(f"build: made a reconstructor of {made!r}, "
                             f"expected {self.geometry!r}")  # fmt: skip
        output = getattr(current, "output", "phase")
        if hasattr(self, "current") and output != self.output:
            raise ValueError(f"build: made a reconstructor of output {output!r}, the first one's was {self.output!r}")
        self.current, self.r0, self.noise = current, r0, noise
        self.history.append((self.frames, r0, noise))

    def observe(self, sx, sy) -> None:
        """Feeds one frame (or a stack, oldest first) of open-loop or pseudo-open-loop slopes
        (rad/m) to the tracker, and re-tunes when due.

        Parameters
        ----------
        sx, sy : array-like
            Slopes of the geometry's shapes (or stacks of them), rad per metre.
        """
        x = np.asarray(sx)
        count = x.shape[0] if x.ndim == 3 else 1
        self.tracker.update(sx, sy)
        before = self.frames
        self.frames += count
        if self.frames // self.every == before // self.every or self.tracker.frames < self.tracker.window:
            return
        try:
            est = self.tracker.estimate()
        except ValueError:
            return  # slopes without turbulence in them yet: keep what we have
        moved_r0 = abs(est.r0 / self.r0 - 1) > self.tolerance
        moved_noise = abs(est.noise - self.noise) > self.tolerance * max(est.noise, self.noise)
        if (moved_r0 or moved_noise) and math.isfinite(est.r0):
            self._rebuild(est.r0, est.noise)

    def reconstruct(self, sx, sy, out=None):
        """Observes the slopes (``observe``), then reconstructs them with the current
        reconstructor.

        Parameters
        ----------
        sx, sy : array-like
            Slopes (or stacks), rad per metre.
        out : numpy.ndarray, optional
            Where to write the phase.

        Returns
        -------
        numpy.ndarray
            The phase (radians), NaN outside the mask.
        """
        self.observe(sx, sy)
        return self.current.reconstruct(sx, sy, out=out)

    def __repr__(self) -> str:
        return (
            f"Adaptive({self.current!r}, r0={self.r0:.4g} m, noise={self.noise:.4g} rad/m, "
            f"rebuilt {len(self.history) - 1} times in {self.frames} frames)"
        )
