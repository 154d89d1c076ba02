"""calibration (installed as xcontrol.calibration)."""
