"""The `wfrecon` command: paper | noise | sweep | loop | adaptive | tomography | reconstruct | bench, one module
each (its arguments, its run); ``common`` holds what they share.

Exit codes: 0 done; 2 bad input (arguments, files, parameters that cannot work), with one
line on stderr saying what was expected and what came; 1 anything else (a failure that is
not the user's: the message, and the traceback with --debug); 130 interrupted.
"""

from __future__ import annotations

import argparse
import sys

from .._core import __version__
from . import adaptive, bench, loop, noise, paper, reconstruct, sweep, tomography
from .common import Parser, UsageError

#: The subcommands, in the order --help lists them: each module's add_parser and run.
COMMANDS = {
    "paper": paper,
    "noise": noise,
    "sweep": sweep,
    "loop": loop,
    "adaptive": adaptive,
    "tomography": tomography,
    "reconstruct": reconstruct,
    "bench": bench,
}


def build_parser() -> argparse.ArgumentParser:
    """The command's parser: the global options and every subcommand's."""
    parser = Parser(
        prog="wfrecon",
        description="Wavefront reconstruction from slopes: the paper's study, sweeps, reconstruction of real data.",
        epilog="Exit codes: 0 done, 2 bad input, 1 failure (--debug shows the traceback), 130 interrupted.",
    )
    parser.add_argument("--version", action="version", version=f"wfrecon {__version__}")
    parser.add_argument("--debug", action="store_true", help="on a failure, show the Python traceback")
    sub = parser.add_subparsers(dest="command", metavar="{" + ",".join(COMMANDS) + "}", parser_class=Parser)
    for command in COMMANDS.values():
        command.add_parser(sub)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    try:
        COMMANDS[args.command].run(args)
    except UsageError as e:
        sys.stderr.write(f"wfrecon {args.command}: error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("wfrecon: interrupted; rerun with --resume to complete the results\n")
        return 130
    except Exception as e:  # noqa: BLE001 - a real failure: say so, traceback on request
        if args.debug:
            raise
        sys.stderr.write(
            f"wfrecon {args.command}: failed: {type(e).__name__}: {e} (rerun with --debug for the traceback)\n"
        )
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
