"""``xcontrol bench <target>``: benchmarks that check the speed and memory targets.

Each target is a module ``xcontrol/bench/<target>.py`` exposing ``HELP`` (one line),
``add_arguments(parser)`` and ``run(args) -> int``. Benchmarks print medians and percentiles
measured in one run; ``--json`` prints one JSON object.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="run a benchmark (fk, driver, retarget, pipeline, ...)")
    targets = p.add_subparsers(dest="target", metavar="TARGET", required=True)
    import xcontrol.bench as pkg

    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"xcontrol.bench.{info.name}")
        tp = targets.add_parser(info.name, help=module.HELP)
        module.add_arguments(tp)
        tp.set_defaults(func=module.run)
