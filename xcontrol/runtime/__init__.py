"""Layer 7: the deployment config, its validation and the supervisor of ``xcontrol up``.

* :mod:`~xcontrol.runtime.config`: load and validate a deployment YAML and its wiring.
* :mod:`~xcontrol.runtime.supervisor`: start every node in its own process, watch, restart,
  stop and summarize (``up``).
"""
