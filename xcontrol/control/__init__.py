"""The control layer: everything between a target and a robot, with no bus and no hardware.

* :mod:`~xcontrol.control.types`: JointState, JointTarget, AppliedCommand, HostStatus, LimitHit.
* :mod:`~xcontrol.control.timing`: clocks (real and fake), rate limiter, cycle timer.
* :mod:`~xcontrol.control.validation`: target validation (finite, DoF, names, sequence, age).
* :mod:`~xcontrol.control.safety`: the pure, table-tested shield functions.
* :mod:`~xcontrol.control.smoothing`: Ruckig smoothing with a verified braking plan.
* :mod:`~xcontrol.control.driver`: the Driver interface, DriverConfig base and type registry.
* :mod:`~xcontrol.control.host`: the driver host loop (validate, shield, smooth, send).
* :mod:`~xcontrol.control.alignment`: SE(3) + scale transforms between named frames.
"""
