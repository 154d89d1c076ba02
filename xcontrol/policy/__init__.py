"""Latent-space robot control (paper Sections II-E and IV-D): goal reaching with the c-VAE
policy (:mod:`~xcontrol.policy.runner`), goal sequences for pick-and-place
(:mod:`~xcontrol.policy.goals`) and latent motion editing (:mod:`~xcontrol.policy.edit`).

Names are imported lazily, so that ``xcontrol.policy.goals`` parses goal files without loading
torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "PolicyRunner": "runner", "PolicySpec": "runner", "RefineConfig": "runner",
    "ReachResult": "runner", "BatchReachResult": "runner", "load_policy": "runner",
    "default_policy_checkpoint": "runner", "arm_segment": "runner",
    "GoalSequence": "goals", "ReachStep": "goals", "GripperStep": "goals",
    "load_goal_sequence": "goals", "parse_goal_sequence": "goals", "run_sequence": "goals",
    "SequenceResult": "goals", "StepResult": "goals", "validate_sequence": "goals",
    "runners_for": "goals",
    "EditSource": "edit", "load_edit_source": "edit", "compose_latent": "edit",
    "compose_motion": "edit", "edit_files": "edit",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    if name in _EXPORTS:
        return getattr(importlib.import_module(f"xcontrol.policy.{_EXPORTS[name]}"), name)
    raise AttributeError(f"module 'xcontrol.policy' has no attribute {name!r}")
