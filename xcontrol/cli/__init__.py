"""The ``xcontrol`` command line.

Each subcommand lives in its own module ``xcontrol/cli/cmd_<name>.py`` exposing
``register(subparsers) -> None``; it adds one subparser with a one-line ``help`` and sets
``func`` to a handler ``handler(args) -> int``. Handlers import heavy modules (torch, zenoh) lazily
so that ``xcontrol --help`` stays fast. Errors derived from :class:`~xcontrol.errors.XControlError`
are printed as one line on stderr with exit status 2.
"""

from __future__ import annotations

import argparse
import importlib
import logging
import pkgutil
import sys
from collections.abc import Sequence

from xcontrol import __version__
from xcontrol.errors import XControlError


def positive_seconds(text: str) -> float:
    """argparse ``type`` for a duration: a number > 0 [s]."""
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0 [s], got {value}")
    return value


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every ``cmd_*`` module registered, in alphabetical order."""
    parser = argparse.ArgumentParser(
        prog="xcontrol",
        description="Cross-embodiment robot control through a unified latent space.")
    parser.add_argument("--version", action="version", version=f"xcontrol {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    import xcontrol.cli as pkg

    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("cmd_"):
            module = importlib.import_module(f"xcontrol.cli.{info.name}")
            module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``xcontrol`` console script."""
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.DEBUG if args.verbose else logging.INFO,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        return int(args.func(args) or 0)
    except XControlError as e:
        sys.stderr.write(f"xcontrol {args.command}: error: {e}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
