"""The Kinova Gen3 backend (registered type ``kinova_gen3``, Kinova's Kortex API).

Importing this package registers :class:`KinovaGen3Driver` (``kinova_gen3.py``); its config is
:class:`KinovaGen3Config` (``config_kinova_gen3.py``). The driver talks to a narrow
:class:`~xcontrol.drivers.kinova_gen3.kortex.KortexArm` surface: Kinova's ``kortex_api`` wheel
(``sdk: kortex_api``, an optional install imported only when connecting) or the shipped
in-process simulation of that surface (``sdk: simulated``,
:class:`~xcontrol.drivers.kinova_gen3.simulated.SimulatedKortexArm`), which lets a Gen3 config
run end to end without an arm. See README.md for installation, network, modes and what was
verified.
"""

from __future__ import annotations

from xcontrol.drivers.kinova_gen3.config_kinova_gen3 import KinovaGen3Config
from xcontrol.drivers.kinova_gen3.kinova_gen3 import KinovaGen3Driver

__all__ = ["KinovaGen3Config", "KinovaGen3Driver"]
