"""Evaluation: retargeting quality (the paper Table I metrics) and goal reaching."""
