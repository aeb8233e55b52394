"""The modulated pyramid wavefront sensor.

Optics (``src/sensor/pyramid.rs`` derives them). The pupil field exp(i phi) is sampled on the
cells of the sensor's lattice that cover its lenslets: n = L q cells per side for L lenslets of
q lattice samples (Fried: the (N - 1) lenslets between the phase points, from sample q/2;
Southwell: N from sample 0), phi the mean of each cell's four corner samples, the amplitude 1
where the telescope lets the cell's light in (``Telescope.cell_pupil``). A four-faced glass
pyramid at the focal plane, its apex on the axis, splits the focal plane into quadrants and
forms four pupil images on the camera, ``separation`` pixels apart, ``edge`` pixels from the
camera's border; the transforms are R = (2 L + separation + 2 edge) q cells on a side (OOPAO's
layout: 2.1 samples per lambda/D at q = 4). The tip-tilt modulation moves the focal spot on a
circle of ``modulation`` lambda/D through ``points`` positions (default 4 ceil(2 pi r / 4), as
OOPAO; one, unmodulated, at r = 0), whose images add incoherently: one forward transform per
frame and a shifted mask per point (the equivalence is exact; the Rust notes derive it).

Detector. ``binning`` camera pixels per lenslet side (q divisible by it): photon noise (Poisson,
``photons`` photo-electrons per fully lit lenslet per frame, ``background`` per pixel) and
``read_noise`` (electrons rms, Gaussian) per camera pixel; each lenslet's signal sums its
binning x binning pixels (software binning: the read noise adds binning² times in variance).
``photons=None``: noiseless, unit flux per fully lit lenslet.

Signals. With I1..I4 the binned images (top-left, top-right, bottom-left, bottom-right; a
quadrant's light goes to the image on its side: x > 0 of the focal plane to the right images,
y > 0 below):

* slopes maps (``signals``): Sx = (I2 + I4 - I1 - I3) / norm, Sy = (I3 + I4 - I1 - I2) / norm,
  minus those of a flat wavefront (the reference), norm the mean over the valid lenslets of
  I1 + I2 + I3 + I4 (``normalization="mean"``, OOPAO's) or each lenslet's own sum ("local");
* full-frame pixels (``pixels``): the four images' valid pixels over their sum, minus the
  reference's.

Slopes (the protocol's ``slopes``: the geometry's lenslets, rad per metre). A modulated pyramid
in the geometric-optics limit sees a local wavefront tilt of angle delta on a circle of radius
r lambda/D: the light falls on the right-hand faces for the fraction arccos(-u)/pi of the circle,
u = delta / (r lambda/D), so Sx = (2/pi) arcsin(u), linear for |u| << 1 and saturated at +-1 beyond
u = 1. A phase gradient g (rad/m) is the angle g lambda / (2 pi), so u = g D / (2 pi r) and
Sx ~ g D / (pi² r): ``slopes = signals x pi² r / D`` (``slope_gain``, D the lenslet array's side).
Unmodulated (r = 0) the pyramid is a phase sensor with no geometric gain: ``slope_gain`` is then
measured, the ratio of a small tilt's gradient to its mean signal. Diffraction lowers the response
at high spatial frequencies and a residual phase lowers it everywhere (optical gains,
``optical_gains``): interaction matrices take it as it is; phase reconstructors see it as an
optical gain below 1.

Geometry: Fried (phase points at the lenslets' corners: the mirror's actuators, as in OOPAO's
pyramid systems) or Southwell (points at the lenslets' centres); the valid lenslets are the
geometry's (``phase_mask("fried", lit)`` from a flux selection, ``lit_lenslets``).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from .._core import Geometry, PyramidOptics
from ..system import validation
from ..system.source import Source
from ..system.telescope import Telescope
from .protocol import LatticeSensor, sensor_system

NORMALIZATIONS = ("mean", "local")
#: Push-pull amplitude of an interaction matrix, radians of command: inside the linear range of
#: a modulated pyramid (a tilt of 0.1 rad per lenslet is 1/(2 pi) of lambda/D per L lenslets)
#: and far above the float32 transforms' rounding.
CALIBRATION_AMPLITUDE = 0.1
#: The tilt that measures the unmodulated pyramid's slope gain: radians of phase over the pupil
#: (0.1 lambda/D: inside its linear range, which ends near lambda/(2 D)).
GAIN_TILT = 0.2 * math.pi


def modulation_points(radius: float) -> int:
    """OOPAO's number of modulation points for a radius in lambda/D: 4 ceil(2 pi r / 4), so that
    neighbouring points are about lambda/D apart along the circle; 1 without modulation.

    Parameters
    ----------
    radius : float
        Modulation radius, lambda/D, >= 0.

    Returns
    -------
    int
    """
    r = validation.number(radius, "modulation", "a modulation radius in lambda/D", minimum=0.0)
    return 1 if r == 0 else 4 * math.ceil(2 * math.pi * r / 4)


class Pyramid(LatticeSensor):
    """A modulated pyramid wavefront sensor on the lenslets of ``geometry`` (module notes).

    Parameters
    ----------
    geometry : Geometry
        Fried or Southwell; pitch in metres. Its valid lenslets are the sensor's.
    oversample : int
        Lattice samples (pupil cells) per lenslet, even.
    noise : float
        Extra white slope noise, rad per metre (0: only the detector's).
    rng : int, numpy.random.Generator or None
        Seed or generator of the noise.
    modulation : float
        Modulation radius, lambda/D (D the lenslet array's side), >= 0.
    points : int, optional
        Modulation points (default ``modulation_points(modulation)``).
    separation, edge : int
        Pixels between the pupil images and around them (default 2 and separation // 2, OOPAO's).
    binning : int
        Camera pixels per lenslet side (oversample divisible by it).
    normalization : {"mean", "local"}
        The slopes maps' normalisation.
    photons : float, optional
        Photo-electrons per fully lit lenslet per frame (None: noiseless).
    read_noise : float
        Electrons rms per camera pixel.
    background : float
        Photo-electrons per camera pixel per frame.
    dtype : {"float32", "float64"}
        The transforms' precision (float32: twice as fast; intensities within 3e-7 of float64's).
    source : Source, optional
        The star (default on axis at 500 nm).
    telescope : Telescope, optional
        The lattice and aperture (default ``Telescope.for_geometry(geometry, oversample)``).

    Raises
    ------
    ValueError
        Options out of range or that do not go together.
    TypeError
        Arguments of the wrong kind.

    Attributes
    ----------
    geometry, telescope, source, oversample, lattice_size, noise, modulation, points, separation,
    edge, binning, normalization, photons, read_noise, background, dtype
        As given (``lattice_size`` = N oversample + 1).
    lenslets : int
        Lenslets per side, L.
    transform_size : int
        R, cells per side of the transforms.
    slope_gain : float
        rad per metre per unit of normalised signal.
    reference_signals : numpy.ndarray
        (2, L, L): the flat wavefront's slopes maps, taken off every measurement.
    """

    # The attributes the protocol names are annotated again on the class that keeps them (mypy
    # reads each class's own): declared boilerplate.
    geometry: Geometry
    telescope: Telescope
    source: Source
    oversample: int
    lattice_size: int
    noise: float
    modulation: float
    points: int
    separation: int
    edge: int
    binning: int
    normalization: str
    photons: float | None
    read_noise: float
    background: float
    dtype: str
    lenslets: int
    transform_size: int
    slope_gain: float
    reference_signals: np.ndarray
    _rng: np.random.Generator
    _truth_index: np.ndarray
    _valid: np.ndarray
    _optics: PyramidOptics
    _reference_pixels: np.ndarray | float

    def __init__(
        self,
        geometry: Geometry,
        oversample: int = 4,
        noise: float = 0.0,
        rng=None,
        *,
        modulation: float = 3.0,
        points: int | None = None,
        separation: int = 2,
        edge: int | None = None,
        binning: int = 1,
        normalization: str = "mean",
        photons: float | None = None,
        read_noise: float = 0.0,
        background: float = 0.0,
        dtype: str = "float32",
        source: Source | None = None,
        telescope: Telescope | None = None,
    ):
        if not isinstance(geometry, Geometry):
            raise TypeError(f"geometry: expected a wfrecon.Geometry, got {type(geometry).__name__}")
        if geometry.kind == "hudgin":
            raise ValueError(
                "geometry: expected 'fried' or 'southwell' (a pyramid's pixels are lenslets with x and y signals at "
                "one place; Hudgin's come from different points), got 'hudgin'"
            )
        q = validation.integer(oversample, "oversample", 2, what="lattice samples per lenslet, even")
        if q % 2:
            raise ValueError(f"oversample: expected an even integer >= 2, got {oversample!r}")
        noise = validation.number(noise, "noise", "a slope-noise standard deviation in rad/m", minimum=0.0)
        r = validation.number(modulation, "modulation", "a modulation radius in lambda/D", minimum=0.0)
        k = modulation_points(r) if points is None else validation.integer(points, "points", 1, 4096)
        sep = validation.integer(separation, "separation", 0, what="pixels between the pupil images")
        rim = sep // 2 if edge is None else validation.integer(edge, "edge", 0, what="pixels around the images")
        b = validation.integer(binning, "binning", 1, what="camera pixels per lenslet side")
        if q % b:
            raise ValueError(f"binning: expected a divisor of oversample ({q}: cells per camera pixel), got {b}")
        validation.choice(normalization, "normalization", NORMALIZATIONS)
        validation.choice(dtype, "dtype", ("float32", "float64"))
        if photons is None and (read_noise or background):
            raise ValueError("read_noise and background are in photo-electrons: give photons= (per lenslet per frame)")
        photons = (
            None if photons is None else validation.electrons(photons, "photons", "photons per lenslet", strict=True)
        )
        read_noise = validation.electrons(read_noise, "read_noise", "electrons rms")
        background = validation.electrons(background, "background", "photo-electrons per pixel")
        source, telescope = sensor_system(geometry, q, source, telescope)
        lenslets = geometry.n - 1 if geometry.kind == "fried" else geometry.n
        cells = lenslets * q
        if r > 0 and r >= cells / 2:
            raise ValueError(
                f"modulation: expected a radius below {cells / 2:g} lambda/D (half the pupil's cells: the focal "
                f"plane's edge), got {modulation!r}"
            )
        size = (2 * lenslets + sep + 2 * rim) * q
        origin = q // 2 if geometry.kind == "fried" else 0
        amplitude = telescope.cell_pupil(origin, cells).astype(float)
        if not amplitude.any():
            raise ValueError("telescope: no pupil cell under the lenslets lets light in")
        radius = r * size / cells  # bins
        theta = 2 * np.pi * np.arange(k) / k
        shifts = np.stack([radius * np.cos(theta), radius * np.sin(theta)], axis=1)
        fixed = {
            "geometry": geometry, "oversample": q, "noise": float(noise), "lattice_size": geometry.n * q + 1,
            "telescope": telescope, "source": source, "modulation": r, "points": k,
            "separation": sep, "edge": rim, "binning": b, "normalization": normalization, "photons": photons,
            "read_noise": read_noise, "background": background, "dtype": dtype, "lenslets": lenslets,
            "transform_size": size, "_rng": validation.generator(rng),
            "_truth_index": np.arange(geometry.n) * q + q // 2,
            "_valid": np.ascontiguousarray(geometry.slope_masks()[0]),
        }  # fmt: skip
        for name, value in fixed.items():
            object.__setattr__(self, name, value)
        # Flux per unit-amplitude cell: `photons` per fully lit lenslet of q x q cells.
        flux = (1.0 if photons is None else photons) / (q * q)
        optics = PyramidOptics(
            cells, size, (cells + sep * q) // 2, q // b, self.lattice_size, origin, amplitude, shifts, flux,
            dtype == "float32",
        )  # fmt: skip
        object.__setattr__(self, "_optics", optics)
        object.__setattr__(self, "reference_signals", np.zeros((2, lenslets, lenslets)))
        object.__setattr__(self, "_reference_pixels", 0.0)
        flat = self._images(np.zeros((1, self.lattice_size, self.lattice_size)))
        object.__setattr__(self, "reference_signals", self._slopes_maps(self._bin(flat))[0])
        object.__setattr__(self, "_reference_pixels", self._pixel_signals(self._bin(flat))[0])
        if r > 0:
            gain = math.pi**2 * r / (lenslets * geometry.pitch)
        else:  # measured: a small tilt's gradient over its mean signal
            ramp = (np.arange(self.lattice_size) - (self.lattice_size - 1) / 2) * (GAIN_TILT / cells)
            tilt = np.broadcast_to(ramp[None, :], (self.lattice_size, self.lattice_size))
            sx = self._slopes_maps(self._bin(self._images(tilt[None])))[0, 0]
            gain = (GAIN_TILT / (cells * telescope.pixel_scale)) / float(np.mean(sx[self._valid]))
        object.__setattr__(self, "slope_gain", float(gain))

    def __setattr__(self, name, value):
        raise AttributeError(f"Pyramid is immutable: make a new sensor to change {name!r}")

    def __repr__(self) -> str:
        return (
            f"Pyramid({self.geometry!r}, oversample={self.oversample}, modulation={self.modulation:g} lambda/D "
            f"({self.points} points), separation={self.separation}, binning={self.binning}, "
            f"normalization={self.normalization!r}, photons={self.photons}, read_noise={self.read_noise}, "
            f"dtype={self.dtype!r})"
        )

    # --- the protocol's fixed members --------------------------------------------------
    @property
    def linear(self) -> bool:
        """False: the pyramid's signals are not linear in the phase (they saturate, and their
        gains depend on the residual)."""
        return False

    @property
    def local(self) -> bool:
        """False: a lenslet's signal depends on the phase everywhere (Fourier filtering), so an
        interaction matrix is measured one actuator at a time."""
        return False

    @property
    def calibration_amplitude(self) -> float:
        """Push-pull amplitude of its interaction matrix, radians (``CALIBRATION_AMPLITUDE``)."""
        return CALIBRATION_AMPLITUDE

    def noiseless(self) -> Pyramid:
        """The same sensor without noise (slope noise, photons, read noise, background): what a
        calibration measures with.

        Returns
        -------
        Pyramid
        """
        return Pyramid(
            self.geometry, self.oversample, modulation=self.modulation, points=self.points,
            separation=self.separation, edge=self.edge, binning=self.binning, normalization=self.normalization,
            dtype=self.dtype, source=self.source, telescope=self.telescope,
        )  # fmt: skip

    def slope_matrix(self):
        """Not available: the pyramid is not linear in the phase.

        Raises
        ------
        ValueError
            Always.
        """
        raise ValueError("slope_matrix: a pyramid's signals are not linear in the screen; use slopes()")

    # --- frames -------------------------------------------------------------------------
    def _images(self, stack: np.ndarray) -> np.ndarray:
        """Noiseless camera frames (F, 2 L b, 2 L b) of a stack of screens, photo-electrons."""
        stack = np.ascontiguousarray(stack, dtype=float)
        side = 2 * self.lenslets * self.binning
        out = np.empty((stack.shape[0], side, side))
        self._optics.frames(stack, out)
        return out

    def frame(self, screen) -> np.ndarray:
        """The camera frame of one screen (or a stack): the four pupil images side by side,
        ``2 L binning`` pixels per side (the pixels between and around the images are not
        read), photo-electrons, with the detector's noise.

        Parameters
        ----------
        screen : array-like
            (S, S) or (F, S, S) lattice phase, radians at the sensing wavelength.

        Returns
        -------
        numpy.ndarray
            (2 L b, 2 L b) or (F, 2 L b, 2 L b) float64.
        """
        s = self._check(screen)
        frames = self._images(s.reshape(-1, *s.shape[-2:]))
        if self.photons is not None:
            frames = self._rng.poisson(frames + self.background).astype(float)
            if self.read_noise > 0:
                frames += self.read_noise * self._rng.standard_normal(frames.shape)
        return frames.reshape(*s.shape[:-2], *frames.shape[-2:])

    def _bin(self, frames: np.ndarray) -> np.ndarray:
        """(F, 2 L b, 2 L b) camera frames -> (F, 4, L, L) lenslet images I1..I4."""
        f, side = frames.shape[0], frames.shape[-1]
        b, m = self.binning, self.lenslets
        binned = frames.reshape(f, side // b, b, side // b, b).sum(axis=(2, 4))
        return binned.reshape(f, 2, m, 2, m).transpose(0, 1, 3, 2, 4).reshape(f, 4, m, m)

    def _slopes_maps(self, quads: np.ndarray) -> np.ndarray:
        """(F, 4, L, L) images -> (F, 2, L, L) normalised slopes maps, reference removed, NaN
        outside the valid lenslets (and where a local normalisation has no light)."""
        i1, i2, i3, i4 = (quads[:, k] for k in range(4))
        total = i1 + i2 + i3 + i4
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.normalization == "mean":
                norm = total[:, self._valid].mean(axis=1)[:, None, None]
            else:
                norm = np.where(total > 0, total, np.nan)
            maps = np.stack([(i2 + i4 - i1 - i3) / norm, (i3 + i4 - i1 - i2) / norm], axis=1)
        maps = maps - self.reference_signals
        maps[:, :, ~self._valid] = np.nan
        return maps

    def _pixel_signals(self, quads: np.ndarray) -> np.ndarray:
        """(F, 4, L, L) images -> (F, 4 n_valid) valid pixels over their sum, reference removed."""
        pixels = quads[:, :, self._valid].reshape(quads.shape[0], -1)
        with np.errstate(divide="ignore", invalid="ignore"):
            return pixels / pixels.sum(axis=1, keepdims=True) - self._reference_pixels

    def signals(self, frame) -> np.ndarray:
        """The slopes maps of camera frame(s) (module notes): (2, L, L) or (F, 2, L, L),
        dimensionless, NaN outside the valid lenslets.

        Parameters
        ----------
        frame : array-like
            (2 L b, 2 L b) or (F, 2 L b, 2 L b), as ``frame`` gives.

        Returns
        -------
        numpy.ndarray
        """
        frames, single = self._frames(frame)
        maps = self._slopes_maps(self._bin(frames))
        return maps[0] if single else maps

    def pixels(self, frame) -> np.ndarray:
        """The full-frame signals of camera frame(s): the four images' valid pixels (image by
        image, each in C order) over their sum, minus the flat wavefront's.

        Parameters
        ----------
        frame : array-like
            (2 L b, 2 L b) or (F, 2 L b, 2 L b).

        Returns
        -------
        numpy.ndarray
            (4 n_valid,) or (F, 4 n_valid), dimensionless.
        """
        frames, single = self._frames(frame)
        values = self._pixel_signals(self._bin(frames))
        return values[0] if single else values

    def _frames(self, frame) -> tuple[np.ndarray, bool]:
        f = validation.finite_array(frame, "frame", "photo-electrons")
        side = 2 * self.lenslets * self.binning
        if f.ndim not in (2, 3) or f.shape[-2:] != (side, side):
            raise ValueError(f"frame: expected shape ({side}, {side}) or (F, {side}, {side}), got {f.shape}")
        return f.reshape(-1, side, side), f.ndim == 2

    # --- the protocol's measurements (``truth`` is the lattice's, LatticeSensor's) ---------------
    # The public functions below document their shared parameters (the screen) each in its own
    # numpydoc block, which the docs build validates per function: declared boilerplate.
    def slopes(self, screen) -> tuple[np.ndarray, np.ndarray]:
        """(sx, sy) of the geometry's shapes, rad per metre: the slopes maps times
        ``slope_gain``, the sensor's noise included; NaN outside the valid lenslets.

        Parameters
        ----------
        screen : array-like
            (S, S) or (F, S, S), radians.

        Returns
        -------
        sx, sy : numpy.ndarray
            The geometry's slope shapes (with the frame axis).
        """
        s = self._check(screen)
        frames = self.frame(s).reshape(-1, *(2 * [2 * self.lenslets * self.binning]))
        maps = self._slopes_maps(self._bin(frames)) * self.slope_gain
        if self.noise > 0:
            maps = maps + self.noise * self._rng.standard_normal(maps.shape)
        maps = maps.reshape(*s.shape[:-2], *maps.shape[1:])
        return maps[..., 0, :, :], maps[..., 1, :, :]

    def measure(self, screen) -> np.ndarray:
        """The measurement vector of one screen: the stacked valid slopes
        (``Geometry.stack_slopes``), rad per metre, noise included (NaN where a lenslet had no
        light under a local normalisation).

        Parameters
        ----------
        screen : array-like
            (S, S), radians.

        Returns
        -------
        numpy.ndarray
            (n_slopes,) float64.
        """
        s = self._check(screen)
        if s.ndim != 2:
            raise ValueError(f"screen: expected one screen ({self.lattice_size}, {self.lattice_size}), got {s.shape}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            sx, sy = self.slopes(s)
        return self.geometry.stack_slopes(sx, sy)


def lit_lenslets(telescope: Telescope, lenslets: int, oversample: int, origin: int, fraction: float = 0.5):
    """Lenslets whose share of open pupil cells is at least ``fraction`` (OOPAO's light ratio):
    a pyramid's (or a Shack-Hartmann's) valid lenslets on ``telescope``.

    Parameters
    ----------
    telescope : Telescope
        The aperture and its lattice.
    lenslets : int
        Lenslets per side, L.
    oversample : int
        Lattice samples (cells) per lenslet, q.
    origin : int
        The lattice sample at the first lenslet's corner (q // 2 for Fried, 0 for Southwell).
    fraction : float
        Least open share, in (0, 1].

    Returns
    -------
    numpy.ndarray
        Boolean (L, L).
    """
    f = validation.number(fraction, "fraction", "a share of open cells", minimum=0.0, strict=True, maximum=1.0)
    cells = telescope.cell_pupil(origin, lenslets * oversample)
    share = cells.reshape(lenslets, oversample, lenslets, oversample).mean(axis=(1, 3))
    return share >= f - 1e-12
