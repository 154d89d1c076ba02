"""Minimal URDF reading: the kinematic tree (links, joints, origins, axes, limits).

Only kinematics are read; meshes, inertias and collision geometry are ignored. Also selects the
*pruned* tree that xcontrol's FK uses: only the joints on the paths from an origin link to the
keypoint links, rooted at the origin link, with non-commanded movable joints frozen into fixed
ones. That keeps FK to the serial chains the keypoints need instead of the whole robot tree
(the full TIAGo++ tree is ~100x slower than one arm chain).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from xcontrol.errors import RobotModelError

MOVABLE = ("revolute", "continuous", "prismatic")


@dataclass(frozen=True)
class UrdfJoint:
    """One URDF joint. Angles [rad], lengths [m]."""

    name: str
    type: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower: float | None
    upper: float | None
    velocity: float | None


@dataclass(frozen=True)
class UrdfModel:
    """The kinematic tree of a URDF file."""

    path: str
    name: str
    links: tuple[str, ...]
    joints: dict[str, UrdfJoint]

    @property
    def parent_joint(self) -> dict[str, UrdfJoint]:
        """Child link name -> the joint that carries it."""
        return {j.child: j for j in self.joints.values()}

    def path_joints(self, ancestor: str, link: str) -> list[UrdfJoint]:
        """Joints from ``ancestor`` down to ``link``, root first.

        Raises:
            RobotModelError: if ``ancestor`` is not an ancestor of ``link``.
        """
        by_child = self.parent_joint
        chain: list[UrdfJoint] = []
        cur = link
        while cur != ancestor:
            joint = by_child.get(cur)
            if joint is None:
                raise RobotModelError(
                    f"{self.path}: link {ancestor!r} is not an ancestor of link {link!r}")
            chain.append(joint)
            cur = joint.parent
        return chain[::-1]


def _floats(text: str | None, default: tuple[float, ...], where: str) -> tuple[float, ...]:
    if text is None:
        return default
    try:
        vals = tuple(float(v) for v in text.split())
    except ValueError:
        raise RobotModelError(f"{where}: cannot read numbers from {text!r}") from None
    if len(vals) != len(default):
        raise RobotModelError(f"{where}: expected {len(default)} numbers, got {text!r}")
    return vals


def parse_urdf(path: str | Path) -> UrdfModel:
    """Read the kinematic tree of a URDF file.

    Raises:
        RobotModelError: naming the file when it is missing or malformed.
    """
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise RobotModelError(f"URDF file not found: {path}") from None
    except ET.ParseError as e:
        raise RobotModelError(f"{path}: malformed URDF XML: {e}") from e
    if root.tag != "robot":
        raise RobotModelError(f"{path}: root element is <{root.tag}>, expected <robot>")
    links = tuple(link.get("name", "") for link in root.findall("link"))
    joints: dict[str, UrdfJoint] = {}
    for el in root.findall("joint"):
        name = el.get("name", "")
        where = f"{path}: joint {name!r}"
        jtype = el.get("type", "")
        parent, child = el.find("parent"), el.find("child")
        if parent is None or child is None:
            raise RobotModelError(f"{where}: missing <parent> or <child>")
        origin = el.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else None, (0.0, 0.0, 0.0), where)
        rpy = _floats(origin.get("rpy") if origin is not None else None, (0.0, 0.0, 0.0), where)
        axis_el = el.find("axis")
        axis = _floats(axis_el.get("xyz") if axis_el is not None else None, (1.0, 0.0, 0.0), where)
        limit = el.find("limit")

        def _lim(key: str, limit=limit, where=where) -> float | None:
            if limit is None or limit.get(key) is None:
                return None
            return _floats(limit.get(key), (0.0,), where)[0]

        joints[name] = UrdfJoint(
            name=name, type=jtype, parent=parent.get("link", ""), child=child.get("link", ""),
            xyz=xyz, rpy=rpy, axis=axis, lower=_lim("lower"), upper=_lim("upper"),
            velocity=_lim("velocity"))
    return UrdfModel(path=str(path), name=root.get("name", ""), links=links, joints=joints)


def rpy_matrix(rpy: tuple[float, float, float] | np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes X, Y, Z) to a (3, 3) rotation: Rz(y) Ry(p) Rx(r)."""
    r, p, y = (float(v) for v in rpy)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), \
        math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def matrix_rpy(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rpy_matrix`."""
    sp = -float(R[2, 0])
    sp = max(-1.0, min(1.0, sp))
    p = math.asin(sp)
    if abs(sp) < 1.0 - 1e-12:
        r = math.atan2(R[2, 1], R[2, 2])
        y = math.atan2(R[1, 0], R[0, 0])
    else:  # gimbal lock: put everything in yaw
        r = 0.0
        y = math.atan2(-R[0, 1], R[1, 1])
    return r, p, y


def joint_origin(j: UrdfJoint) -> np.ndarray:
    """(4, 4) fixed transform parent link -> joint frame."""
    T = np.eye(4)
    T[:3, :3] = rpy_matrix(j.rpy)
    T[:3, 3] = j.xyz
    return T


def joint_motion(j: UrdfJoint, q: float) -> np.ndarray:
    """(4, 4) motion of joint ``j`` at position ``q`` [rad] or [m]."""
    T = np.eye(4)
    axis = np.asarray(j.axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    if j.type in ("revolute", "continuous"):
        K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
        T[:3, :3] = np.eye(3) + math.sin(q) * K + (1 - math.cos(q)) * (K @ K)
    elif j.type == "prismatic":
        T[:3, 3] = axis * q
    return T


def pruned_joints(model: UrdfModel, root_link: str, leaf_links: list[str],
                  movable: set[str], frozen: dict[str, float]) -> list[UrdfJoint]:
    """The joints on the paths ``root_link`` -> each leaf, in topological order.

    Args:
        model: The full URDF.
        root_link: New root (the body frame's origin link).
        leaf_links: Links whose poses are needed.
        movable: Joint names that stay movable (the commanded joints).
        frozen: Value [rad]/[m] of movable URDF joints that are frozen (default 0); they are
            returned as ``fixed`` joints with the motion folded into their origin.
    """
    keep: dict[str, UrdfJoint] = {}
    for leaf in leaf_links:
        for j in model.path_joints(root_link, leaf):
            keep[j.name] = j
    depth = {root_link: 0}
    ordered: list[UrdfJoint] = []
    pending = list(keep.values())
    while pending:
        ready = [j for j in pending if j.parent in depth]
        for j in ready:
            depth[j.child] = depth[j.parent] + 1
            ordered.append(j)
            pending.remove(j)
    out: list[UrdfJoint] = []
    for j in ordered:
        if j.type in MOVABLE and j.name not in movable:
            T = joint_origin(j) @ joint_motion(j, frozen.get(j.name, 0.0))
            j = UrdfJoint(name=j.name, type="fixed", parent=j.parent, child=j.child,
                          xyz=tuple(float(v) for v in T[:3, 3]), rpy=matrix_rpy(T[:3, :3]),
                          axis=j.axis, lower=None, upper=None, velocity=None)
        elif j.type not in MOVABLE and j.type != "fixed":
            raise RobotModelError(f"{model.path}: joint {j.name!r} has unsupported type "
                                  f"{j.type!r} on a keypoint path")
        out.append(j)
    return out
