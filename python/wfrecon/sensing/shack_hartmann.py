"""An ideal Shack-Hartmann sensor: slopes from a finely sampled screen.

Model (the same aperture for every geometry, so geometries can be compared on one screen):

* The aperture is a square of side ``N h``. The N x N phase points sit at the centres of an
  N x N grid of ``h x h`` cells: point ``[r, c]`` at ``((c + 1/2) h, (r + 1/2) h)`` from the
  aperture's corner. ``truth(screen)`` is the screen at these points.
* The screen is sampled on a lattice of ``S = N * oversample + 1`` points per side that
  includes both aperture edges: sample ``k`` at ``k h / oversample`` (``oversample`` even, so
  phase points, cell edges and half-cells all fall on samples).
* Each slope is the spot shift of one lenslet of side h: the mean gradient over the
  lenslet square, computed exactly from its edges as (mean of the screen on the far edge -
  mean on the near edge) / h, the edge means by the trapezoid rule.

  - Southwell: N x N lenslets, one on each cell; sx, sy at the phase points.
  - Fried: (N-1) x (N-1) lenslets centred on the corners shared by four phase points
    (the cell ``[(c+1/2)h, (c+3/2)h] x [(r+1/2)h, (r+3/2)h]``).
  - Hudgin: sx from lenslets centred between horizontal neighbours
    (``[(c+1/2)h, (c+3/2)h] x [r h, (r+1) h]``), sy between vertical neighbours.

For a quadratic phase every geometry's equations (paper eqs. 1-3) hold exactly.

Diffractive optics (``optics="diffractive"``, Fried and Southwell: Hudgin has no physical
lenslet array). The same lenslets form spots on a camera: each lenslet's image is the
Fraunhofer pattern of ``exp(i screen)`` over its ``oversample x oversample`` screen cells
(phase at each cell's centre, the mean of its four corner samples), computed by a
zero-padded FFT with ``sampling`` detector pixels per lambda/d, summed 2 x 2 FFT samples
per pixel, on ``lenslet_pixels`` x ``lenslet_pixels`` pixels per lenslet (``src/sensor/spots.rs``
derives it). A wavefront slope g (rad/m) moves a spot by ``g d sampling / (2 pi)`` pixels
(d the pitch), so slopes are centroids x ``2 pi / (d sampling)``. Screens are in radians at
the sensing wavelength. Detector: ``photons`` per lenslet per frame (Poisson), a
``background`` (photo-electrons per pixel, added before the Poisson draw), ``read_noise``
(electrons rms, Gaussian), all drawn from ``rng``; ``photons=None`` is noiseless, unit flux
per lenslet. Lenslets outside the geometry's mask are dark (their slopes NaN).
"""

from __future__ import annotations

import numpy as np

from .._core import MAX_SPOT_TRANSFORM, SPOT_BINS_PER_PIXEL, Geometry, spot_images
from ..system import validation
from ..system.source import Source
from ..system.telescope import Telescope
from .centroiding import CENTROID_METHODS, centroids, lenslet_boxes
from .protocol import LatticeSensor, sensor_system

OPTICS = ("geometric", "diffractive")
#: Push-pull amplitude of an interaction matrix, radians of command, per optics: any value is
#: exact for the geometric sensor (linear); for the diffractive one, small enough to keep every
#: spot within its linear range and large against rounding.
CALIBRATION_AMPLITUDE = {"geometric": 1.0, "diffractive": 0.1}


class ShackHartmann(LatticeSensor):
    """Slopes of ``geometry`` from screens sampled on ``lattice_size`` x ``lattice_size``
    points over the aperture, with optional white Gaussian slope noise of standard
    deviation ``noise`` (phase per unit length, rad per pitch unit), drawn from ``rng``.

    ``optics="geometric"`` (default): exact mean gradients over each lenslet.
    ``optics="diffractive"`` (Fried, Southwell): camera images of the spots (``images``),
    centroided by ``centroid`` (a ``wfrecon.centroids`` method, with ``threshold``,
    ``fwhm``, ``window``; ``"correlation"`` takes each lenslet's flat-wavefront spot as its
    template) and
    turned into slopes; keywords ``lenslet_pixels`` (p, pixels per lenslet side, at most
    ``oversample x sampling``), ``sampling`` (pixels per lambda/d; 2 = Nyquist; ``oversample
    x sampling x 2`` must be a whole number), ``photons`` (per lenslet per frame, None =
    noiseless), ``read_noise`` (e- rms), ``background`` (e- per pixel) as in the module notes.

    Attributes: ``geometry``; ``oversample``, screen samples per pitch (even); ``noise``;
    ``lattice_size`` = N * oversample + 1, the samples per side of the screens it takes;
    ``optics`` and the detector's parameters.
    Immutable: these and what derives from them (the lenslet boxes) are fixed at
    construction; make a new sensor to change one.

    Parameters
    ----------
    geometry : Geometry
        The lenslet geometry, pitch in metres for diffractive optics.
    oversample : int
        Screen samples per pitch (even).
    noise : float
        White slope-noise standard deviation, rad per pitch unit (geometric optics).
    rng : int, numpy.random.Generator or None
        Seed or generator of the noise.
    optics : {"geometric", "diffractive"}
        Mean gradients, or camera images of the spots.
    lenslet_pixels : int, optional
        Pixels per lenslet side (diffractive).
    sampling : float
        Pixels per λ/d (diffractive; 2 = Nyquist).
    photons : float, optional
        Photo-electrons per lenslet per frame (None: noiseless).
    read_noise : float
        Read noise, e- rms per pixel.
    background : float
        Background, e- per pixel.
    centroid : str
        The centroider (diffractive).
    threshold, fwhm, window : optional
        The centroider's parameter (see ``wfrecon.centroids``).
    source : Source, optional
        The star it looks at (default an on-axis natural star at 500 nm).
    telescope : Telescope, optional
        The lattice it reads and the pupil (default ``Telescope.for_geometry(geometry,
        oversample)``; a given one must have that lattice).

    Raises
    ------
    ValueError
        Options out of range or that do not go together, or a telescope of another lattice.
    """

    geometry: Geometry
    oversample: int
    noise: float
    lattice_size: int
    telescope: Telescope
    source: Source
    _rng: np.random.Generator
    _truth_index: np.ndarray
    _x_boxes: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    _y_boxes: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]

    optics: str
    lenslet_pixels: int | None
    sampling: float
    photons: float | None
    read_noise: float
    background: float
    centroid: str
    _centroid_options: dict
    _origins: np.ndarray  # first screen sample of each lenslet row (= column), diffractive
    _fft_size: int
    _lit: np.ndarray
    _template: np.ndarray | None

    def __init__(
        self,
        geometry: Geometry,
        oversample: int = 8,
        noise: float = 0.0,
        rng=None,
        *,
        optics: str = "geometric",
        lenslet_pixels: int | None = None,
        sampling: float = 2.0,
        photons: float | None = None,
        read_noise: float = 0.0,
        background: float = 0.0,
        centroid: str = "cog",
        threshold: float | None = None,
        fwhm: float | None = None,
        window: int | None = None,
        source: Source | None = None,
        telescope: Telescope | None = None,
    ):
        if not isinstance(geometry, Geometry):
            raise TypeError(f"geometry: expected a wfrecon.Geometry, got {type(geometry).__name__}")
        oversample = validation.integer(oversample, "oversample", 2, what="screen samples per pitch, even")
        if oversample % 2:
            raise ValueError(f"oversample: expected an even integer >= 2, got {oversample!r}")
        noise = validation.number(noise, "noise", "a slope-noise standard deviation", minimum=0.0)
        n, q = geometry.n, int(oversample)
        half = q // 2
        # Lenslet boxes (sample-index ranges) for x- and y-slopes, per geometry: (x0, x1)
        # per column, (y0, y1) per row.
        if geometry.kind == "southwell":
            lo = np.arange(n) * q
            x_boxes = y_boxes = (lo, lo + q, lo, lo + q)
        elif geometry.kind == "fried":
            lo = np.arange(n - 1) * q + half
            x_boxes = y_boxes = (lo, lo + q, lo, lo + q)
        else:  # hudgin: sx (N, N-1), sy (N-1, N)
            between, on = np.arange(n - 1) * q + half, np.arange(n) * q
            x_boxes = (between, between + q, on, on + q)
            y_boxes = (on, on + q, between, between + q)
        source, telescope = sensor_system(geometry, q, source, telescope)
        fixed = {
            "geometry": geometry, "oversample": q, "noise": float(noise), "lattice_size": n * q + 1,
            "telescope": telescope, "source": source,
            "_rng": validation.generator(rng), "_truth_index": np.arange(n) * q + half,  # sample of phase point c
            "_x_boxes": x_boxes, "_y_boxes": y_boxes,
        }  # fmt: skip
        fixed.update(
            _detector(geometry, q, optics, lenslet_pixels, sampling, photons, read_noise, background, centroid)
        )
        options = {"threshold": threshold, "fwhm": fwhm, "window": window}
        fixed["_centroid_options"] = options
        if optics == "geometric":
            given = [k for k, v in options.items() if v is not None]
            if centroid != "cog" or given:
                name = given[0] if given else f"centroid={centroid!r}"
                raise ValueError(f"{name}: centroiding applies to camera spots; add optics='diffractive' or drop it")
        for name, value in fixed.items():
            object.__setattr__(self, name, value)
        if optics == "diffractive" and centroid == "correlation":
            # One template per lenslet: its own flat-wavefront spot (dark lenslets: zeros).
            flat = self._spots(np.zeros((self.lattice_size, self.lattice_size)))
            object.__setattr__(self, "_template", lenslet_boxes(flat, int(lenslet_pixels)))  # type: ignore[arg-type]
        if optics == "diffractive":  # parameters the centroider checks: fail here, not at the first frame
            p = int(lenslet_pixels)  # type: ignore[arg-type]
            box = None if self._template is None else self._template[self._lit][0]  # a lit lenslet's
            centroids(np.ones((p, p)), p, method=centroid, template=box, **self._centroid_options)

    def __setattr__(self, name, value):
        raise AttributeError(f"ShackHartmann is immutable: make a new sensor to change {name!r}")

    def __repr__(self) -> str:
        text = f"ShackHartmann({self.geometry!r}, oversample={self.oversample}, noise={self.noise}"
        if self.optics == "diffractive":
            text += (
                f", optics='diffractive', lenslet_pixels={self.lenslet_pixels}, sampling={self.sampling}, "
                f"photons={self.photons}, read_noise={self.read_noise}, background={self.background}, "
                f"centroid={self.centroid!r}"
            )
        return text + ")"

    # The public functions below document their shared parameters (the screen) each in its own
    # numpydoc block, which the docs build validates per function: declared boilerplate.
    def _spots(self, s: np.ndarray) -> np.ndarray:
        """Noiseless spot images of unit flux per lit lenslet, float32 (..., Ny p, Nx p)."""
        p = self.lenslet_pixels
        assert p is not None, "a diffractive sensor"
        origins = [int(o) for o in self._origins]
        stack = np.ascontiguousarray(s.reshape(-1, *s.shape[-2:]), dtype=float)
        images = spot_images(stack, self.oversample, p, self._fft_size, origins, origins, self._lit, 1.0)
        return images.reshape(*s.shape[:-2], *images.shape[-2:])

    def images(self, screen) -> np.ndarray:
        """Camera frame(s) of the spots, float32: (Ny p, Nx p) for one screen (radians at the
        sensing wavelength, ``lattice_size`` square), (F, Ny p, Nx p) for a stack; in
        photo-electrons (unit flux per lenslet when ``photons`` is None). Lenslet [j, i] is
        the box of rows j p .. j p + p - 1, columns i p .. i p + p - 1.

        Parameters
        ----------
        screen : array-like
            (lattice_size, lattice_size) or (F, lattice_size, lattice_size), radians.

        Returns
        -------
        numpy.ndarray
            The frame(s), float32, photo-electrons.
        """
        if self.optics != "diffractive":
            raise ValueError("images: this sensor has optics='geometric' (no spots); make it with optics='diffractive'")
        s = self._check(screen)
        spots = self._spots(s)
        if self.photons is None:
            return spots
        expected = spots * np.float32(self.photons) + np.float32(self.background)
        counts = self._rng.poisson(expected).astype(np.float32)
        if self.read_noise > 0:
            counts += (self.read_noise * self._rng.standard_normal(counts.shape)).astype(np.float32)
        return counts

    def slopes(self, screen) -> tuple[np.ndarray, np.ndarray]:
        """(sx, sy) of the geometry's shapes for one screen or a stack (F, S, S); diffractive
        slopes are NaN where a lenslet is dark.

        Parameters
        ----------
        screen : array-like
            (lattice_size, lattice_size) or (F, lattice_size, lattice_size), radians.

        Returns
        -------
        sx, sy : numpy.ndarray
            The geometry's slope shapes (with the frame axis), rad per pitch unit.
        """
        s = self._check(screen)
        h = self.geometry.pitch
        if self.optics == "diffractive":
            assert self.lenslet_pixels is not None, "a diffractive sensor"
            cx, cy = centroids(
                self.images(s),
                self.lenslet_pixels,
                method=self.centroid,
                template=self._template,
                **self._centroid_options,
            )
            scale = 2 * np.pi / (h * self.sampling)
            sx, sy = cx * scale, cy * scale
            if self.noise > 0:
                sx = sx + self.noise * self._rng.standard_normal(sx.shape)
                sy = sy + self.noise * self._rng.standard_normal(sy.shape)
            return sx, sy
        sx = _box_mean_gradient(s, *self._x_boxes, self.oversample) / h
        # y-slopes are x-slopes of the transposed screen, with the boxes' roles swapped.
        x0, x1, y0, y1 = self._y_boxes
        sy = np.swapaxes(_box_mean_gradient(np.swapaxes(s, -1, -2), y0, y1, x0, x1, self.oversample), -1, -2) / h
        if self.noise > 0:
            sx = sx + self.noise * self._rng.standard_normal(sx.shape)
            sy = sy + self.noise * self._rng.standard_normal(sy.shape)
        return sx, sy

    @property
    def linear(self) -> bool:
        """Whether the slopes are linear in the screen (the geometric optics)."""
        return self.optics == "geometric"

    @property
    def centroid_options(self) -> dict:
        """The centroider's parameters (threshold, fwhm, window), a copy."""
        return dict(self._centroid_options)

    @property
    def local(self) -> bool:
        """True: each slope sees only the screen over its own lenslet."""
        return True

    @property
    def calibration_amplitude(self) -> float:
        """Push-pull amplitude of its interaction matrix, radians of command (``CALIBRATION_AMPLITUDE``)."""
        return CALIBRATION_AMPLITUDE[self.optics]

    def noiseless(self) -> ShackHartmann:
        """The same sensor without noise (slope noise, photons, read noise, background): what a
        calibration measures with.

        Returns
        -------
        ShackHartmann
        """
        if self.optics == "geometric":
            return ShackHartmann(self.geometry, self.oversample, source=self.source, telescope=self.telescope)
        options = self._centroid_options
        return ShackHartmann(
            self.geometry, self.oversample, optics="diffractive", lenslet_pixels=self.lenslet_pixels,
            sampling=self.sampling, centroid=self.centroid, threshold=options["threshold"], fwhm=options["fwhm"],
            window=options["window"], source=self.source, telescope=self.telescope,
        )  # fmt: skip

    def measure(self, screen) -> np.ndarray:
        """The measurement vector of one screen: the stacked valid slopes
        (``Geometry.stack_slopes``) with the sensor's noise, NaN where a lenslet has no centroid
        (a dark spot of the diffractive sensor). The geometric sensor measures through
        ``slope_matrix`` (one sparse product: the loop's fast path).

        Parameters
        ----------
        screen : array-like
            (lattice_size, lattice_size), radians.

        Returns
        -------
        numpy.ndarray
            (n_slopes,) float64, rad per pitch unit.
        """
        s = self._check(screen)
        if s.ndim != 2:
            raise ValueError(f"screen: expected one screen ({self.lattice_size}, {self.lattice_size}), got {s.shape}")
        if self.optics == "geometric":
            v = self.slope_matrix() @ s.ravel()
            if self.noise > 0:
                v += self.noise * self._rng.standard_normal(v.size)
            return v
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # dark lenslets: NaN, the caller decides
            sx, sy = self.slopes(s)
        return self.geometry.stack_slopes(sx, sy)

    def slope_matrix(self):
        """The geometric sensor as a matrix: the stacked valid slopes
        (``Geometry.stack_slopes``) are ``slope_matrix() @ screen.ravel()`` (noise aside),
        the same trapezoid edge means ``slopes`` computes (2 (q + 1) entries per slope). Made
        once per sensor; the loop senses through it.

        Returns
        -------
        scipy.sparse.csr_array
            (n_slopes, lattice_size²), rad per pitch unit per radian of screen.

        Raises
        ------
        ValueError
            A diffractive sensor (its slopes are not linear in the screen).
        """
        if self.optics != "geometric":
            raise ValueError("slope_matrix: a diffractive sensor's slopes are not linear in the screen; use slopes()")
        cached = self.__dict__.get("_slope_matrix")
        if cached is not None:
            return cached
        import scipy.sparse as sp

        q, size, h = self.oversample, self.lattice_size, self.geometry.pitch
        w = np.ones(q + 1)
        w[0] = w[-1] = 0.5
        w /= q * h
        k = np.arange(q + 1)
        mx, my = self.geometry.slope_masks()
        rows, cols, vals = [], [], []
        offset = 0
        for mask, (x0, x1, y0, y1), along_x in ((mx, self._x_boxes, True), (my, self._y_boxes, False)):
            r, c = np.nonzero(mask)
            slope = offset + np.arange(r.size)
            if along_x:  # mean over rows y0 + k of s[., x1] - s[., x0]
                lines = y0[r][:, None] + k[None, :]
                far, near = lines * size + x1[c][:, None], lines * size + x0[c][:, None]
            else:  # mean over columns x0 + k of s[y1, .] - s[y0, .]
                lines = x0[c][:, None] + k[None, :]
                far, near = y1[r][:, None] * size + lines, y0[r][:, None] * size + lines
            for points, sign in ((far, 1.0), (near, -1.0)):
                rows.append(np.repeat(slope, q + 1))
                cols.append(points.ravel())
                vals.append(np.tile(sign * w, r.size))
            offset += r.size
        shape = (self.geometry.n_slopes, size * size)
        matrix = sp.csr_array((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape)
        matrix.sum_duplicates()
        self.__dict__["_slope_matrix"] = matrix
        return matrix


def _detector(geometry, q, optics, lenslet_pixels, sampling, photons, read_noise, background, centroid) -> dict:
    """The validated detector attributes of a sensor."""
    if optics not in OPTICS:
        raise ValueError(f"optics: expected one of {', '.join(map(repr, OPTICS))}, got {optics!r}")
    if centroid not in CENTROID_METHODS:
        raise ValueError(f"centroid: expected one of {', '.join(map(repr, CENTROID_METHODS))}, got {centroid!r}")
    fixed = {
        "optics": optics, "lenslet_pixels": None, "sampling": 2.0, "photons": None, "read_noise": 0.0,
        "background": 0.0, "centroid": centroid, "_fft_size": 0, "_lit": np.zeros((0, 0), bool), "_template": None,
        "_origins": np.zeros(0, int),
    }  # fmt: skip
    if optics == "geometric":
        given = [k for k, v in (("lenslet_pixels", lenslet_pixels), ("photons", photons)) if v is not None]
        if given or read_noise or background:
            raise ValueError(
                f"{', '.join(given) or 'read_noise/background'}: detector parameters need optics='diffractive'"
            )
        return fixed
    if geometry.kind == "hudgin":
        raise ValueError(
            "optics='diffractive': expected a 'fried' or 'southwell' geometry (Hudgin's x and y slopes come from "
            "different points, no lenslet array measures them), got 'hudgin'"
        )
    lenslet_pixels = validation.integer(lenslet_pixels, "lenslet_pixels", 2, what="pixels per lenslet side")
    s = validation.positive(sampling, "sampling", "detector pixels per lambda/d")
    bins = SPOT_BINS_PER_PIXEL
    k = q * s * bins
    if abs(k - round(k)) > 1e-9:
        raise ValueError(
            f"sampling: expected oversample x sampling x {bins} to be a whole number (the FFT size), "
            f"got {q} x {s} x {bins} = {k}"
        )
    if k > MAX_SPOT_TRANSFORM:
        raise ValueError(
            f"sampling: expected oversample x sampling x {bins} (each lenslet's spot transform) at most "
            f"{MAX_SPOT_TRANSFORM} (beyond it a frame takes minutes and gigabytes; 2 pixels per lambda/d is "
            f"Nyquist), got {q} x {s:g} x {bins} = {k:g}"
        )
    if lenslet_pixels > q * s + 1e-9:
        raise ValueError(
            f"lenslet_pixels: expected at most oversample x sampling = {q * s:g} (the field of view {q} screen samples "
            f"per lenslet give), got {lenslet_pixels}; raise oversample"
        )
    if photons is None and (read_noise or background):
        raise ValueError("read_noise and background are in photo-electrons: give photons= (per lenslet per frame)")
    fixed.update(
        lenslet_pixels=int(lenslet_pixels),
        sampling=s,
        photons=None
        if photons is None
        else validation.electrons(photons, "photons", "photons per lenslet per frame", strict=True),
        read_noise=validation.electrons(read_noise, "read_noise", "electrons rms"),
        background=validation.electrons(background, "background", "photo-electrons per pixel"),
        _fft_size=int(round(k)),
        _origins=np.arange(geometry.n) * q if geometry.kind == "southwell" else np.arange(geometry.n - 1) * q + q // 2,
        _lit=np.ascontiguousarray(geometry.slope_masks()[0]),
    )
    return fixed


def _edge_means(s: np.ndarray, y0: np.ndarray, q: int) -> np.ndarray:
    """Trapezoid means over rows y0 .. y0 + q of every column: (..., len(y0), S)."""
    w = np.ones(q + 1)
    w[0] = w[-1] = 0.5
    w /= q
    rows = y0[:, None] + np.arange(q + 1)[None, :]  # (boxes, q+1)
    return np.einsum("...bks,k->...bs", s[..., rows, :], w)


def _box_mean_gradient(s, x0, x1, y0, y1, q):
    """h times the mean x-derivative over the boxes [x0, x1] x [y0, y1] (sample indices,
    x1 - x0 = y1 - y0 = q): the mean of s on each box's far edge minus that on its near
    edge. Returns (..., len(y0), len(x0))."""
    means = _edge_means(s, y0, q)  # (..., rows, S)
    return means[..., x1] - means[..., x0]
