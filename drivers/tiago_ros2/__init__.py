"""The TIAGo(-SEA) arms over ROS 2 (registered type ``tiago_ros2``, CDR over Zenoh).

Only the config (:class:`TiagoRos2Config`) exists so far, so ``xcontrol check`` validates a
TIAGo driver section today; the driver itself comes with the hardware issue, and until then
``xcontrol up`` runs a TIAGo only with ``--mock``.
"""

from __future__ import annotations

from xcontrol.drivers.tiago_ros2.config_tiago_ros2 import TiagoRos2Config

__all__ = ["TiagoRos2Config"]
