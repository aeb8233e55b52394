"""`wfrecon reconstruct`: a phase, its Zernike report and a figure from measured slopes or camera frames."""

from __future__ import annotations

from pathlib import Path

from .._core import BOUNDARIES, GEOMETRIES
from ..pipeline import DEFAULT_VALID_FRACTION
from ..sensing.centroiding import CENTROID_METHODS
from .common import (
    UsageError,
    check_out,
    check_outputs_are_not_inputs,
    check_writable,
    int_at_least,
    number,
    report_paths,
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "reconstruct",
        help="reconstruct a phase from measured slopes or camera frames (FITS, .npy, .npz)",
        description="SLOPES is a .npz with arrays sx and sy (2-D, or 3-D stacks of frames), and optionally "
        "mask (N x N booleans) and pitch; a FITS file with image HDUs SX and SY (optionally MASK; PITCH in the "
        "header); or a .npy (or FITS primary image) holding the stacked valid-slope vector "
        "[valid sx, valid sy] (1-D, or 2-D frames x slopes). Shapes follow the geometry: "
        "Fried sx, sy (N-1, N-1); Hudgin sx (N, N-1), sy (N-1, N); Southwell (N, N). "
        "With --images, SLOPES is camera frames instead (a 2-D frame or a 3-D cube, FITS/.npy/.npz): "
        "each lenslet a box of --lenslet-pixels pixels, centroided, the --reference frame's centroids "
        "subtracted, lenslets with at least --valid-fraction of the brightest one's flux used. "
        "Writes the phase (--out, .fits with the parameters in its header, or .npy) and beside it "
        "OUT.json (rms, PV and Noll Zernike coefficients 1-21 per frame, over the valid points, unit "
        "radius N/2 pitches) and OUT.png.",
    )
    p.add_argument("slopes", type=Path, metavar="SLOPES")
    p.add_argument("--geometry", required=True, choices=GEOMETRIES)
    p.add_argument("--n", type=int_at_least(2), default=None, help="phase points per side (needed for .npy input)")
    p.add_argument(
        "--method",
        choices=("lsq", "fourier", "map", "cured"),
        default="lsq",
        help="lsq (default), fourier (--boundary), cured (fried only: the cumulative reconstructor), or map: "
        "minimum variance with r0, L0 and noise estimated from "
        "the frames (estimate_turbulence; needs a stack of frames and slopes in rad/m: --pitch in metres, and "
        "with --images --wavelength and --pixel-scale)",
    )
    p.add_argument(
        "--boundary",
        choices=BOUNDARIES,
        default=None,
        help="Fourier boundary, with --method fourier (default extension)",
    )
    p.add_argument(
        "--pitch",
        type=number(0, strict=True, what="a pitch"),
        default=None,
        help="lenslet pitch in metres (slopes: default the file's pitch, else 1)",
    )
    p.add_argument("--out", type=Path, default=Path("phase.npy"), help="output .fits or .npy file (default phase.npy)")
    p.add_argument(
        "--aot",
        action="store_true",
        help="SLOPES is an AO Telemetry (AOT) FITS file: its Shack-Hartmann's measurements, in the order its "
        "subaperture mask gives, on --geometry fried (or southwell) lenslets (needs wfrecon[aot])",
    )
    images = p.add_argument_group("camera frames (--images)")
    images.add_argument("--images", action="store_true", help="SLOPES is camera frames: centroid them first")
    images.add_argument("--lenslet-pixels", type=int_at_least(2), default=None, help="pixels per lenslet side")
    images.add_argument("--reference", type=Path, default=None, help="reference frame(s) of a flat wavefront")
    images.add_argument("--centroid", choices=CENTROID_METHODS, default="cog", help="centroiding method (default cog)")
    images.add_argument(
        "--threshold",
        type=number(0, strict=False, what="a fraction of each lenslet's peak"),
        default=None,
        help="tcog: the threshold, a fraction of each lenslet's peak (0 <= T < 1)",
    )
    images.add_argument(
        "--fwhm", type=number(0, strict=True, what="a width in pixels"), default=None, help="wcog weight FWHM in pixels"
    )
    images.add_argument("--window", type=int_at_least(1), default=None, help="brightest-pixel window in pixels")
    images.add_argument(
        "--valid-fraction",
        type=number(0, strict=False, what="a fraction of the brightest lenslet's flux"),
        default=DEFAULT_VALID_FRACTION,
        help="lenslets used: flux (of the reference, else of the frames) at least this fraction of the brightest "
        f"lenslet's (default {DEFAULT_VALID_FRACTION})",
    )
    images.add_argument(
        "--wavelength", type=number(0, strict=True, what="a wavelength in metres"), default=None, help="metres"
    )
    images.add_argument(
        "--pixel-scale",
        type=number(0, strict=True, what="arcseconds per pixel"),
        default=None,
        help="arcseconds of angle per camera pixel; with --pitch and --wavelength the phase is in radians, "
        "without all three it is in centroid pixels x pitches",
    )


def _slopes_from_frames(args):
    """The frames pipeline's slopes (``pipeline.slopes_from_frames``) for --images, after
    the checks of the options' combinations."""
    from ..pipeline import slopes_from_frames

    if args.geometry == "hudgin":
        raise UsageError("--images: expected --geometry southwell or fried (a lenslet array), got hudgin")
    if args.lenslet_pixels is None:
        raise UsageError("--images needs --lenslet-pixels (pixels per lenslet side)")
    optical = {"--pitch": args.pitch, "--wavelength": args.wavelength, "--pixel-scale": args.pixel_scale}
    missing = [k for k, v in optical.items() if v is None]
    if 0 < len(missing) < 3:
        raise UsageError(f"--pitch, --wavelength and --pixel-scale go together: missing {', '.join(missing)}")
    needs = {
        "tcog": ("--threshold", args.threshold),
        "wcog": ("--fwhm", args.fwhm),
        "brightest": ("--window", args.window),
    }
    if args.centroid in needs and needs[args.centroid][1] is None:
        raise UsageError(f"--centroid {args.centroid} needs {needs[args.centroid][0]}")
    for method, (option, value) in needs.items():
        if value is not None and args.centroid != method:
            raise UsageError(f"{option} applies to --centroid {method}: drop it or add --centroid {method}")
    if args.window is not None and args.window > args.lenslet_pixels:
        raise UsageError(
            f"--window: expected at most --lenslet-pixels = {args.lenslet_pixels} pixels per side, got {args.window}"
        )
    if args.threshold is not None and not args.threshold < 1:
        raise UsageError(f"--threshold: expected a fraction of each lenslet's peak below 1, got {args.threshold}")
    if args.valid_fraction > 1:
        raise UsageError(f"--valid-fraction: expected a fraction in [0, 1], got {args.valid_fraction}")
    try:
        return slopes_from_frames(
            args.slopes, args.lenslet_pixels, args.geometry, reference=args.reference, centroid=args.centroid,
            threshold=args.threshold, fwhm=args.fwhm, window=args.window, valid_fraction=args.valid_fraction,
            pitch=args.pitch, wavelength=args.wavelength, pixel_scale=args.pixel_scale,
        )  # fmt: skip
    except ValueError as e:  # the files (FileProblem) and what the frames hold
        raise UsageError(str(e)) from None


def run(args) -> None:
    from ..io.files import FileProblem, plot_phase, write_phase, write_report

    out = args.out
    check_out(out)
    outputs = report_paths(out)
    check_outputs_are_not_inputs(outputs, [("SLOPES", args.slopes), ("--reference", args.reference)])
    for path in outputs:
        check_writable(path)
    if args.boundary is not None and args.method != "fourier":
        raise UsageError(f"--boundary applies to --method fourier: drop it or add --method fourier (got {args.method})")
    args.boundary = args.boundary or "extension"
    if args.images and args.n is not None:
        raise UsageError("--n applies to stacked slopes; with --images the frames give N (drop --n)")
    if args.aot and (args.images or args.n is not None):
        raise UsageError(
            f"--aot: the file's subaperture mask gives N and the slopes; drop {'--images' if args.images else '--n'}"
        )
    if args.aot and args.geometry not in ("fried", "southwell"):
        raise UsageError(f"--aot: expected --geometry fried or southwell (a lenslet array), got {args.geometry}")
    frame_options = {
        "--lenslet-pixels": args.lenslet_pixels, "--reference": args.reference, "--threshold": args.threshold,
        "--fwhm": args.fwhm, "--window": args.window, "--wavelength": args.wavelength,
        "--pixel-scale": args.pixel_scale, "--centroid": None if args.centroid == "cog" else args.centroid,
        "--valid-fraction": None if args.valid_fraction == DEFAULT_VALID_FRACTION else args.valid_fraction,
    }  # fmt: skip
    given = [k for k, v in frame_options.items() if v is not None]
    if given and not args.images:
        raise UsageError(f"{given[0]} applies to camera frames: add --images or drop it")
    from ..io.slopes import read_slopes
    from ..pipeline import reconstruct

    try:
        if args.images:
            slopes = _slopes_from_frames(args)
        else:
            slopes = read_slopes(args.slopes, args.geometry, n=args.n, pitch=args.pitch, aot=args.aot)
    except ImportError as e:  # an AOT file without aotpy
        raise UsageError(str(e)) from None
    except FileProblem as e:
        raise UsageError(str(e)) from None
    g, units = slopes.geometry, slopes.units
    if args.method == "cured" and g.kind != "fried":
        raise UsageError(f"--method cured: expected --geometry fried, got {g.kind}")
    if slopes.sx.ndim == 3 and slopes.sx.shape[0] == 0:
        raise UsageError(f"{args.slopes}: holds no frame (a stack of 0): nothing to reconstruct")
    if args.method == "map" and (slopes.sx.ndim != 3 or slopes.sx.shape[0] < 2):
        raise UsageError("--method map estimates r0, L0 and the noise from the frames: expected a stack of frames")
    if args.method == "map" and args.pitch is None and g.pitch == 1.0:
        raise UsageError("--method map needs slopes in rad/m: give --pitch in metres (and with --images the optics)")
    try:
        result = reconstruct(slopes, args.method, boundary=args.boundary if args.method == "fourier" else None)
    except (ValueError, TypeError) as e:  # estimate_turbulence, MAP or the reconstructor refusing these slopes
        raise UsageError(f"{args.slopes}: --method {args.method}: {e}") from None
    phase, turbulence = result.phase, result.turbulence
    # A FITS card holds 80 characters: BUNIT gets a short unit, the full sentence goes in a
    # long-string card (astropy writes CONTINUE cards for it).
    unit_code = "rad" if units == "rad" else ("pixel pitch" if args.images else "slope unit pitch")
    header = {
        "UNITS": (units, None),
        "GEOMETRY": (g.kind, "sampling geometry"),
        "N": (g.n, "phase points per side"),
        "PITCH": (g.pitch, "lenslet pitch (m when the optics are given)"),
        "METHOD": (args.method, "reconstructor"),
        "BUNIT": (unit_code, "phase units (UNITS below says more)"),
        "INPUT": (args.slopes.name[:68], "slopes or frames file"),
        "NFRAMES": (1 if phase.ndim == 2 else phase.shape[0], "frames"),
    }
    if args.method == "fourier":
        header["BOUNDARY"] = (args.boundary, "Fourier boundary")
    if args.images:
        header.update(
            LENSPIX=(args.lenslet_pixels, "pixels per lenslet side"),
            CENTROID=(args.centroid, "centroiding method"),
            VALIDFR=(args.valid_fraction, "valid lenslets: flux fraction of the brightest"),
            NVALID=(slopes.valid_lenslets, "valid lenslets used"),
        )
        for key, value, comment in (
            ("THRESH", args.threshold, "tcog threshold (fraction of peak)"),
            ("FWHM", args.fwhm, "wcog weight FWHM (pixels)"),
            ("WINDOW", args.window, "brightest-pixel window (pixels)"),
            ("WAVELEN", args.wavelength, "wavelength (m)"),
            ("PIXSCALE", args.pixel_scale, "pixel scale (arcsec per pixel)"),
            ("REFFILE", args.reference.name[:68] if args.reference else None, "reference frames"),
        ):
            if value is not None:
                header[key] = (value, comment)
    if turbulence:
        header.update(
            R0=(turbulence["r0"], "estimated r0 (m)"),
            L0=(turbulence["L0"], "estimated L0 (m)"),
            NOISE=(turbulence["noise"], "estimated slope noise (rad/m)"),
        )
    write_phase(out, phase, header)
    mask = g.mask
    _, report_path, figure_path = outputs
    report = {
        "frames": result.report,
        "units": units,
        "zernike": "Noll 1..21 (unit rms on the unit disk), x = column, y = row, unit radius N/2 pitches "
        "centred at ((N-1)/2, (N-1)/2), fitted over the valid points",
        "valid_points": int(mask.sum()),
        "valid_lenslets": slopes.valid_lenslets if args.images else None,
        "geometry": g.kind,
        "n": g.n,
        "pitch": g.pitch,
        "method": args.method,
        "input": str(args.slopes),
        "output": str(out),
        **({"turbulence": turbulence} if turbulence else {}),
    }
    if args.images:
        report.update(
            centroid=args.centroid,
            lenslet_pixels=args.lenslet_pixels,
            reference=None if args.reference is None else str(args.reference),
            wavelength=args.wavelength,
            pixel_scale_arcsec=args.pixel_scale,
        )
    write_report(report_path, report)
    title = f"{args.method} {g.kind} N={g.n}"
    plot_phase(figure_path, phase, units if len(units) < 12 else "see json", title)
    print(
        f"wrote {out}: phase {phase.shape}, {args.method} {g.kind} N={g.n}, pitch {g.pitch}, units {units}; "
        f"{report_path.name} and {figure_path.name} beside it"
    )
