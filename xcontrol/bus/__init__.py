"""Layer 5, the bus: key expressions, typed versioned messages, session config and QoS presets.

Import the submodules directly (``from xcontrol.bus.messages import JointTarget``);
:mod:`xcontrol.bus.keys` and :mod:`xcontrol.bus.messages` do not import zenoh,
:mod:`xcontrol.bus.session` and :mod:`xcontrol.bus.qos` do.
"""
