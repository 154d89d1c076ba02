"""The robot catalog: every profile in ``configs/robots`` (plus ``$XCONTROL_ROBOT_PATH``).

``load_robot(name)`` returns a cached :class:`~xcontrol.robots.model.RobotModel`; an unknown name
raises listing the known robots.
"""

from __future__ import annotations

from functools import lru_cache

import torch

from xcontrol.robots.model import RobotModel
from xcontrol.robots.profile import find_profile, known_robots, load_profile

__all__ = ["known_robots", "load_robot", "robot_summary"]


@lru_cache(maxsize=64)
def _load(path: str, dtype: torch.dtype) -> RobotModel:
    return RobotModel(load_profile(path), dtype=dtype)


def load_robot(name: str, dtype: torch.dtype = torch.float32) -> RobotModel:
    """The model of robot ``name`` (a profile name or a path to a profile YAML)."""
    return _load(str(find_profile(name)), dtype)


def robot_summary(model: RobotModel) -> dict:
    """A JSON-friendly summary: name, DoF per segment, segments and their joints, arm ratio."""
    return {
        "name": model.name,
        "description": model.profile.description,
        "dof": model.dof,
        "dof_per_segment": {s: len(j) for s, j in model.segments.items()},
        "segments": {s: list(j) for s, j in model.segments.items()},
        "keypoints": dict(model.profile.keypoints),
        "arm_ratio": {s: round(r, 4) for s, r in model.arm_ratio.items()},
        "arm_lengths_m": {s: [round(u, 4), round(f, 4)] for s, (u, f) in
                          model.arm_lengths.items()},
        "urdf": str(model.profile.urdf_path),
        "profile": str(model.profile.path),
    }
