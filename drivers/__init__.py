"""drivers (installed as xcontrol.drivers)."""
