"""Joint trajectories: the output of retargeting, editing and goal execution (``.npz``).

A file holds ``t`` (T,) [s], ``q`` (T, dof) [rad]/[m], ``joint_names``, ``robot``, ``source``,
``method`` and a format tag and version. Files are written atomically and never over an existing
file unless ``overwrite=True``.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from xcontrol.errors import MotionFormatError

FORMAT_TAG = "xcontrol-joint-trajectory"
FORMAT_VERSION = 1


@dataclass(frozen=True)
class JointTrajectory:
    """A robot joint trajectory.

    Attributes:
        robot: Robot name.
        joint_names: (dof,) joint names.
        t: (T,) timestamps [s], increasing.
        q: (T, dof) joint positions [rad]/[m].
        source: What it was made from (a file, a generator, a goal sequence).
        method: How (``latent``, ``ik``, ``latent+ik``, ``policy``, ``edit``; from a robot
            source ``latent/keypoints`` or ``latent/embedding``).
        extra: Extra arrays saved alongside (e.g. ``gripper`` (T,)), name -> array.
    """

    robot: str
    joint_names: tuple[str, ...]
    t: np.ndarray
    q: np.ndarray
    source: str = ""
    method: str = ""
    extra: dict[str, np.ndarray] = field(default_factory=dict)

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64)
        q = np.asarray(self.q, dtype=np.float64)
        if t.ndim != 1 or q.ndim != 2 or q.shape != (t.shape[0], len(self.joint_names)):
            raise MotionFormatError(f"trajectory of {self.robot}: t {t.shape} and q {q.shape} "
                                    f"do not match {len(self.joint_names)} joints")
        if t.size > 1 and not np.all(np.diff(t) > 0):
            raise MotionFormatError(f"trajectory of {self.robot}: timestamps must increase")
        if not np.all(np.isfinite(q)):
            raise MotionFormatError(f"trajectory of {self.robot}: non-finite joint values")
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "q", q)

    @property
    def frames(self) -> int:
        return int(self.t.shape[0])

    def save(self, path: str | Path, overwrite: bool = False) -> Path:
        """Write ``path`` (.npz) atomically; refuses to replace a file unless ``overwrite``."""
        path = Path(path)
        if path.suffix != ".npz":
            raise MotionFormatError(f"{path}: trajectories are written as .npz")
        if path.exists() and not overwrite:
            raise MotionFormatError(f"{path} already exists; pass --force to overwrite it")
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.stem}.tmp{os.getpid()}.npz")
        arrays = {f"extra_{k}": np.asarray(v) for k, v in self.extra.items()}
        np.savez(tmp, format=FORMAT_TAG, version=FORMAT_VERSION, robot=self.robot,
                 joint_names=np.array(self.joint_names), t=self.t, q=self.q,
                 source=self.source, method=self.method, **arrays)
        os.replace(tmp, path)
        return path

    @classmethod
    def load(cls, path: str | Path) -> JointTrajectory:
        """Read a trajectory written by :meth:`save`; errors name the file and the problem."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                if str(data.get("format", "")) != FORMAT_TAG:
                    raise MotionFormatError(f"{path}: not an xcontrol joint trajectory")
                if int(data["version"]) > FORMAT_VERSION:
                    raise MotionFormatError(f"{path}: format version {int(data['version'])} is "
                                            f"newer than this xcontrol ({FORMAT_VERSION})")
                extra = {k[6:]: data[k] for k in data.files if k.startswith("extra_")}
                return cls(robot=str(data["robot"]),
                           joint_names=tuple(str(n) for n in data["joint_names"]),
                           t=data["t"], q=data["q"], source=str(data["source"]),
                           method=str(data["method"]), extra=extra)
        except FileNotFoundError:
            raise MotionFormatError(f"trajectory file not found: {path}") from None
        except (OSError, ValueError, KeyError) as e:
            raise MotionFormatError(f"{path}: cannot read trajectory: {e}") from e
