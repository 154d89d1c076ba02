"""xcontrol: one learned model drives many robots."""
__version__ = "0.1.0"
