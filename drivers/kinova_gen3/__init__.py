"""The Kinova Gen3 backend (registered type ``kinova_gen3``, Kortex API).

Only the config (:class:`KinovaGen3Config`) exists so far, so ``xcontrol check`` validates a
Gen3 driver section today; the Kortex driver itself comes with the hardware issue, and until then
``xcontrol up`` runs a Gen3 only with ``--mock``.
"""

from __future__ import annotations

from xcontrol.drivers.kinova_gen3.config_kinova_gen3 import KinovaGen3Config

__all__ = ["KinovaGen3Config"]
