"""Benchmarks behind ``xcontrol bench``: one module per target."""
