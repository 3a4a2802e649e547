"""The `fastvg` command. Each sub-command lives in the interface module that owns it;
this file only assembles them and turns fastvg errors into one-line messages."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys
import traceback
from collections.abc import Sequence

from fastvg import __version__
from fastvg.errors import FastvgError

#: Modules that add sub-commands: each has register(subparsers) and sets args.func.
COMMAND_MODULES = (
    "fastvg.interfaces.chat",
    "fastvg.interfaces.memory_commands",
    "fastvg.interfaces.collect",
    "fastvg.interfaces.evaluate_commands",
    "fastvg.interfaces.scene_commands",
    "fastvg.interfaces.experiment_commands",
    "fastvg.interfaces.ros",
    "fastvg.interfaces.web.server",
    "fastvg.interfaces.bench",
    "fastvg.interfaces.data_commands",
)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser with every registered sub-command."""
    parser = argparse.ArgumentParser(
        prog="fastvg", description="Teach a camera-equipped agent the names of objects by showing them."
    )
    parser.add_argument("--version", action="version", version=f"fastvg {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log what happens to stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
        stream=sys.stderr,
    )
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except FastvgError as exc:
        from fastvg.memory.labels import printable  # a file name in the message must not drive the terminal

        print("fastvg: error: " + "\n".join(printable(line) for line in str(exc).splitlines()), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("fastvg: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as exc:  # a bug: one line and where to get more, never a bare traceback
        if args.verbose:
            traceback.print_exc()
        print(
            f"fastvg: internal error ({type(exc).__name__}: {exc}). Nothing stored is lost; run it again as "
            "`fastvg -v ...` for the details, and report them.",
            file=sys.stderr,
        )
        return 1


if __name__ == "__main__":
    sys.exit(main())
