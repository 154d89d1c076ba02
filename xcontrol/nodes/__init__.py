"""Layer 6: nodes, each `run(cfg, session, stop)` in its own process."""
