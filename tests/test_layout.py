"""Layout and packaging lint: the folder layout shows the architecture and stays that way."""

from __future__ import annotations

import importlib
import subprocess
import sys
from pathlib import Path

import pytest

from xcontrol.cli import build_parser

REPO = Path(__file__).resolve().parents[1]
DRIVERS = REPO / "drivers"


def _driver_dirs() -> list[Path]:
    return sorted(p for p in DRIVERS.iterdir() if p.is_dir() and (p / "__init__.py").exists())


@pytest.mark.parametrize("folder", _driver_dirs(), ids=lambda p: p.name)
def test_every_driver_folder_has_config_module_and_readme(folder):
    name = folder.name
    assert (folder / "README.md").is_file(), f"drivers/{name}/README.md is missing"
    assert (folder / f"config_{name}.py").is_file(), f"drivers/{name}/config_{name}.py is missing"
    importlib.import_module(f"xcontrol.drivers.{name}.config_{name}")


def test_registered_drivers_have_config_classes():
    from xcontrol.drivers import load_builtin_drivers

    from xcontrol.control.driver import DriverConfig, driver_class, registered_drivers

    load_builtin_drivers()
    names = registered_drivers()
    assert "mock" in names
    for name in names:
        cls = driver_class(name)
        assert cls.name == name
        assert issubclass(cls.config_class, DriverConfig), name


def test_drivers_and_calibration_install_inside_the_xcontrol_namespace():
    import xcontrol.calibration
    import xcontrol.drivers

    assert Path(xcontrol.drivers.__file__).parent == DRIVERS
    assert Path(xcontrol.calibration.__file__).parent == REPO / "calibration"
    code = "import importlib.util, sys; " \
           "sys.exit(0 if importlib.util.find_spec('drivers') is None " \
           "and importlib.util.find_spec('calibration') is None else 1)"
    assert subprocess.run([sys.executable, "-c", code], cwd="/").returncode == 0, \
        "a generic top-level 'drivers' or 'calibration' module is importable"


def test_cli_help_lists_every_subcommand_with_one_line():
    parser = build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    helps = {a.dest: a.help for a in sub._choices_actions}
    for cmd in ("robots", "motion", "train", "add-robot", "retarget", "eval", "bench", "render",
                "calibrate"):
        assert cmd in helps, f"xcontrol {cmd} is missing"
    for cmd, text in helps.items():
        assert text and "\n" not in text, f"xcontrol {cmd} needs a one-line help"


def test_every_subcommand_help_renders():
    """``xcontrol CMD --help`` (and each nested subcommand's) prints instead of crashing."""
    import argparse
    import contextlib
    import io

    def parsers(p: argparse.ArgumentParser):
        yield p
        for action in p._actions:
            if isinstance(action, argparse._SubParsersAction):
                for child in action.choices.values():
                    yield from parsers(child)

    for p in parsers(build_parser()):
        with contextlib.redirect_stdout(io.StringIO()) as out:
            p.print_help()
        assert p.prog in out.getvalue()
