"""`wfrecon sweep`: a custom Monte Carlo sweep into OUT/results.csv."""

from __future__ import annotations

import math

from .._core import DEFAULT_ITERATIONS, MAX_N
from ..studies import sweep
from .common import (
    UsageError,
    add_run_options,
    check_writable,
    executor,
    float_list,
    int_at_least,
    int_range,
    n_range,
    name_list,
    noise_list,
    number,
    number_list,
    study_errors,
)


def add_parser(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="a custom Monte Carlo sweep into OUT/results.csv",
        description="Sweep methods x geometries x boundaries x N x (M or r0) x trials; one CSV row per trial.",
    )
    p.add_argument(
        "--method",
        type=name_list(sweep.METHODS),
        default=("lsq", "fourier"),
        help="lsq,fourier,map,map-sparse,wiener,cured (default lsq,fourier); map (dense), map-sparse (point "
        "model, biharmonic prior, any N) and wiener are built for the screens' r0, L0 and the row's noise "
        "and need --screen von-karman; cured (the cumulative reconstructor, domains of 8 lenslets) is for "
        "fried only",
    )
    p.add_argument(
        "--model",
        type=name_list(sweep.MODELS),
        default=("lenslet",),
        help="what map and wiener assume the slopes are: lenslet (lenslet means, aliasing modelled) or "
        "point (the geometry's model of eq. 4); default lenslet",
    )
    p.add_argument(
        "--geometry", type=name_list(sweep.GEOMETRIES), default=sweep.GEOMETRIES, help=",".join(sweep.GEOMETRIES)
    )
    p.add_argument(
        "--boundary",
        type=name_list(sweep.BOUNDARIES),
        default=("extension",),
        help=f"Fourier and Wiener boundaries: {','.join(sweep.BOUNDARIES)} (default extension)",
    )
    p.add_argument(
        "--n",
        type=n_range,
        default=tuple(range(2, 31)),
        help=f"phase points per side: 2:30[:step] or 8,16 (2 to {MAX_N}; default 2:30)",
    )
    p.add_argument(
        "--m", type=int_range, default=(12,), help="phase randomness M for phase-randomness screens (default 12)"
    )
    p.add_argument(
        "--screen", choices=sweep.SCREENS, default="phase-randomness", help="screen model (default phase-randomness)"
    )
    p.add_argument("--r0", type=float_list, default=(0.1,), help="von Karman r0 in metres, e.g. 0.05,0.1 (default 0.1)")
    # One add_argument per option, each a declaration of its type, default and help (the same
    # shape over and over: declared boilerplate, the way argparse is written).
    p.add_argument(
        "--L0",
        type=number(0, strict=True, allow_inf=True, what="an outer scale in metres"),
        default=math.inf,
        help="von Karman outer scale in metres (default inf: Kolmogorov)",
    )
    p.add_argument(
        "--aperture",
        type=number(0, strict=True, what="an aperture side in metres"),
        default=1.0,
        help="aperture side in metres for von Karman screens (default 1)",
    )
    p.add_argument(
        "--noise",
        type=noise_list,
        default=(0.0,),
        help="white slope-noise levels, e.g. 0,1,2,4,8: standard deviation in rad per pitch (slope noise "
        "in rad/m times the pitch in m: the phase error it implies across one lenslet); default 0",
    )
    p.add_argument(
        "--iterations",
        type=int_at_least(0),
        default=None,
        help=f"Gerchberg iterations, with --boundary gerchberg (default {DEFAULT_ITERATIONS})",
    )
    spots = p.add_argument_group("camera spots (--optics diffractive)")
    spots.add_argument(
        "--optics",
        choices=sweep.OPTICS,
        default="geometric",
        help="geometric (exact lenslet-mean slopes, default) or diffractive (camera spots of Fried and Southwell "
        "lenslets, centroided; writes photons.png when several --photons are given)",
    )
    spots.add_argument(
        "--photons",
        type=number_list("10,100,1000", allow_zero=False),
        default=None,
        help="photons per lenslet per frame, e.g. 10,100,1000 (default: noiseless)",
    )
    spots.add_argument(
        "--read-noise",
        type=number(0, strict=False, what="electrons rms"),
        default=0.0,
        help="electrons rms (default 0)",
    )
    spots.add_argument(
        "--centroid",
        type=name_list(sweep.CENTROIDS),
        default=("cog",),
        help=f"centroiders, e.g. cog,tcog ({','.join(sweep.CENTROIDS)}; default cog)",
    )
    spots.add_argument("--lenslet-pixels", type=int_at_least(2), default=8, help="pixels per lenslet side (default 8)")
    spots.add_argument(
        "--sampling",
        type=number(0, strict=True, what="pixels per lambda/d"),
        default=2.0,
        help="pixels per lambda/d (default 2: Nyquist)",
    )
    spots.add_argument(
        "--threshold", type=number(0, strict=False, what="a fraction of the peak"), default=None, help="tcog threshold"
    )
    spots.add_argument("--fwhm", type=number(0, strict=True, what="pixels"), default=None, help="wcog FWHM (pixels)")
    spots.add_argument("--window", type=int_at_least(1), default=None, help="brightest-pixel window (pixels)")
    add_run_options(p, "results/sweep")


def run(args) -> None:
    from ..studies.sweep import Sweep, run_study

    if args.iterations is not None and "gerchberg" not in args.boundary:
        raise UsageError("--iterations applies to the gerchberg boundary: add --boundary gerchberg or drop it")
    detector = [o for o in ("photons", "read_noise", "threshold", "fwhm", "window") if getattr(args, o)]
    if args.optics == "geometric" and (detector or args.centroid != ("cog",)):
        name = "--" + (detector[0] if detector else "centroid").replace("_", "-")
        raise UsageError(f"{name} applies to camera spots: add --optics diffractive or drop it")
    try:
        sweep = Sweep(
            methods=args.method,
            geometries=args.geometry,
            boundaries=args.boundary,
            n=args.n,
            m=args.m,
            r0=args.r0,
            screen=args.screen,
            trials=args.trials,
            noise=args.noise,
            models=args.model,
            L0=args.L0,
            aperture=args.aperture,
            gerchberg_iterations=DEFAULT_ITERATIONS if args.iterations is None else args.iterations,
            optics=args.optics,
            photons=args.photons or (math.inf,),
            read_noise=args.read_noise,
            centroids=args.centroid,
            lenslet_pixels=args.lenslet_pixels,
            sampling=args.sampling,
            threshold=args.threshold,
            fwhm=args.fwhm,
            window=args.window,
        )
    except ValueError as e:  # Sweep validates every parameter
        raise UsageError(str(e)) from None
    check_writable(args.out, folder=True)
    client, pool = executor(args)
    try:
        path = run_study(
            sweep,
            args.out,
            seed=args.seed,
            workers=args.workers,
            executor=pool,
            resume=args.resume,
            progress=not args.no_progress,
            label="sweep",
            outputs=("photons.png",),
        )
    except study_errors() as e:
        raise UsageError(str(e)) from None
    finally:
        if client is not None:
            client.close()
    print(f"wrote {path}")
    if args.optics == "diffractive" and len(sweep.photons) > 1:
        from ..studies.sweep import plot_photons, read_results

        figure = plot_photons(read_results(path), path.with_name("photons.png"))
        print(f"wrote {figure}")
