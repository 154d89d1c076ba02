"""The CiA 402 driver (registered type ``cia402``): CANopen servo drives in Cyclic Synchronous
Position mode over python-can and canopen, with a shipped simulated drive
(:mod:`xcontrol.drivers.cia402.simulated`) for running without a bus.

Importing this package registers the driver; python-can and canopen are imported only when a
driver connects (or the simulated drives start), so the config validates without them.
"""

from __future__ import annotations

from xcontrol.drivers.cia402.cia402 import Cia402Driver
from xcontrol.drivers.cia402.config_cia402 import Cia402Config, Cia402JointConfig, PdoConfig

__all__ = ["Cia402Config", "Cia402Driver", "Cia402JointConfig", "PdoConfig"]
