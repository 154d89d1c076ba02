"""Keep-out volumes: where a robot's arms must not go, from the robot's own geometry.

A robot profile lists, under ``keep_out:``, axis-aligned boxes in its body frame [m] (the base,
the torso column, the head, the floor or a table plane: a box may be unbounded on a side with
``.inf``), each with the URDF collision geometry it bounds as its ``source``, plus one ``margin``
[m] by which every box is inflated and the ``hand`` length [m] beyond the wrist keypoint that
the check also covers::

    keep_out:
      margin: 0.03
      hand: 0.13
      volumes:
        - {name: base, min: [-0.19, -0.25, -1.02], max: [0.32, 0.25, -0.74],
           source: "base_link collision mesh (pmb2 base_collision.stl), bounding box"}

The checked points of an arm segment (:func:`arm_points`) are its elbow, the middle of the
forearm, the wrist keypoint and the hand tip (the wrist moved ``hand`` further along the
forearm): the upper arm hangs from a shoulder that is mounted on the body, so it is left out.
Everything here is pure numpy on one pose and table-tested; the safety shield
(:mod:`xcontrol.control.safety`) and the retarget node's temporal consistency use the same
functions, so what the node publishes is what the shield accepts.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xcontrol.errors import RobotModelError

#: Fractions along elbow -> wrist of the checked forearm points (then the hand tip).
_FOREARM_FRACTIONS = (0.0, 0.5, 1.0)
#: What each checked point of an arm is, in :func:`arm_points` order.
POINT_NAMES = ("elbow", "mid-forearm", "wrist", "hand tip")
#: Upper bound of the inflation margin and the hand length [m] (beyond: a unit slip).
_MAX_MARGIN_M = 0.5
_MAX_HAND_M = 0.5


@dataclass(frozen=True)
class KeepOutBox:
    """One keep-out box in the body frame.

    Attributes:
        name: What it is (``base``, ``torso_column``, ``head``, ``floor``, ``table``).
        lower: Lower corner ``(x, y, z)`` [m]; ``-inf`` for a side without bound.
        upper: Upper corner ``(x, y, z)`` [m]; ``+inf`` for a side without bound.
        source: The URDF geometry (or the mounting) it bounds.
    """

    name: str
    lower: tuple[float, float, float]
    upper: tuple[float, float, float]
    source: str = ""


@dataclass(frozen=True)
class KeepOut:
    """A robot's keep-out volumes (see the module docstring).

    Attributes:
        boxes: The boxes, before inflation.
        margin_m: Every box is inflated by this much on each side [m].
        hand_m: Length of the hand beyond the wrist keypoint, along the forearm [m].
    """

    boxes: tuple[KeepOutBox, ...] = ()
    margin_m: float = 0.0
    hand_m: float = 0.0
    lower: np.ndarray = field(init=False, repr=False, compare=False)
    upper: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        lo = np.array([b.lower for b in self.boxes], dtype=np.float64).reshape(-1, 3)
        hi = np.array([b.upper for b in self.boxes], dtype=np.float64).reshape(-1, 3)
        lo = lo - self.margin_m
        hi = hi + self.margin_m
        lo.setflags(write=False)
        hi.setflags(write=False)
        object.__setattr__(self, "lower", lo)
        object.__setattr__(self, "upper", hi)

    def __bool__(self) -> bool:
        return bool(self.boxes)

    @property
    def names(self) -> tuple[str, ...]:
        """The boxes' names, in order."""
        return tuple(b.name for b in self.boxes)


def penetration(points: np.ndarray, lower: np.ndarray, upper: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How deep each point is inside the (inflated) boxes, and the way out.

    Args:
        points: Shape ``(P, 3)`` [m], body frame.
        lower: Box lower corners, shape ``(V, 3)`` [m] (``-inf`` allowed).
        upper: Box upper corners, shape ``(V, 3)`` [m] (``+inf`` allowed).

    Returns:
        ``(depth, normal, box)``: per point the depth inside its deepest box [m] (0 when it is
        outside every box; ``inf`` for a non-finite point), shape ``(P,)``; the unit direction
        of the shortest way out of that box, shape ``(P, 3)`` (0 when outside); the box index,
        shape ``(P,)`` (-1 when outside).
    """
    p = np.asarray(points, dtype=np.float64)
    n_pts = p.shape[0]
    depth = np.zeros(n_pts)
    normal = np.zeros((n_pts, 3))
    box = np.full(n_pts, -1, dtype=np.int64)
    bad = ~np.isfinite(p).all(axis=1)
    if lower.shape[0] == 0:
        depth[bad] = math.inf
        return depth, normal, box
    # Distance to each face from inside: (P, V, 3) for the lower and the upper faces (inf - inf
    # for a non-finite point next to an unbounded side is NaN, and that point is set below).
    with np.errstate(invalid="ignore"):
        d_lo = p[:, None, :] - lower[None]
        d_hi = upper[None] - p[:, None, :]
    inside = (d_lo > 0.0).all(axis=2) & (d_hi > 0.0).all(axis=2)       # (P, V)
    if inside.any():
        faces = np.concatenate([d_lo, d_hi], axis=2)                     # (P, V, 6)
        exit_face = faces.argmin(axis=2)                                 # (P, V)
        exit_depth = np.where(inside, faces.min(axis=2), 0.0)            # (P, V)
        best = exit_depth.argmax(axis=1)                                 # (P,)
        rows = np.arange(n_pts)
        depth = exit_depth[rows, best]
        hit = depth > 0.0
        face = exit_face[rows, best]
        axis = face % 3
        sign = np.where(face < 3, -1.0, 1.0)
        normal[rows[hit], axis[hit]] = sign[hit]
        box[hit] = best[hit]
    depth[bad] = math.inf
    box[bad] = -1
    normal[bad] = 0.0
    return depth, normal, box


def arm_points(keypoints: np.ndarray, arm_index: Sequence[tuple[int, int, int]], hand_m: float
               ) -> np.ndarray:
    """The checked points of each arm: elbow, mid-forearm, wrist, hand tip.

    Args:
        keypoints: One pose's keypoints, shape ``(K, 3)`` [m], body frame.
        arm_index: Per arm, the (shoulder, elbow, wrist) rows of ``keypoints``.
        hand_m: Hand length beyond the wrist along the forearm [m].

    Returns:
        Shape ``(len(arm_index) * 4, 3)`` [m], arm after arm.
    """
    out = np.empty((len(arm_index) * (len(_FOREARM_FRACTIONS) + 1), 3))
    i = 0
    for _, e, w in arm_index:
        pe, pw = keypoints[e], keypoints[w]
        for f in _FOREARM_FRACTIONS:
            out[i] = pe + f * (pw - pe)
            i += 1
        fore = pw - pe
        length = float(np.linalg.norm(fore))
        out[i] = pw + (hand_m / length) * fore if length > 1e-9 else pw
        i += 1
    return out


def arm_point_jacobian(keypoints: np.ndarray, jac: np.ndarray,
                       arm_index: Sequence[tuple[int, int, int]], hand_m: float) -> np.ndarray:
    """The Jacobian of :func:`arm_points` from the keypoint Jacobian.

    Args:
        keypoints: Shape ``(K, 3)`` [m].
        jac: d keypoints / d q, shape ``(K, 3, n)``.
        arm_index: As for :func:`arm_points`.
        hand_m: As for :func:`arm_points`.

    Returns:
        Shape ``(len(arm_index) * 4, 3, n)``.
    """
    n = jac.shape[2]
    out = np.empty((len(arm_index) * (len(_FOREARM_FRACTIONS) + 1), 3, n))
    i = 0
    for _, e, w in arm_index:
        je, jw = jac[e], jac[w]
        for f in _FOREARM_FRACTIONS:
            out[i] = je + f * (jw - je)
            i += 1
        fore = keypoints[w] - keypoints[e]
        length = float(np.linalg.norm(fore))
        if length > 1e-9:
            u = fore / length
            proj = np.eye(3) - np.outer(u, u)
            out[i] = jw + (hand_m / length) * (proj @ (jw - je))
        else:
            out[i] = jw
        i += 1
    return out


def arm_rows(keypoint_names: Sequence[str], segments: Sequence[str]
             ) -> tuple[tuple[tuple[int, int, int], ...], tuple[str, ...]]:
    """The (shoulder, elbow, wrist) keypoint rows of each arm segment in ``segments``, and the
    label of every point :func:`arm_points` returns for them (``"RA elbow"``, ...)."""
    from xcontrol.representation.skeleton import ARM_KEYPOINTS

    rows, labels = [], []
    for seg in segments:
        if seg not in ARM_KEYPOINTS:
            continue
        rows.append(tuple(keypoint_names.index(k) for k in ARM_KEYPOINTS[seg]))
        labels += [f"{seg} {what}" for what in POINT_NAMES]
    return tuple(rows), tuple(labels)  # type: ignore[return-value]


def load_keep_out(spec: Any, where: str) -> KeepOut:
    """Parse a profile's ``keep_out:`` section (see the module docstring).

    Raises:
        RobotModelError: Naming ``where`` and the key, for a missing or malformed field.
    """
    if spec is None:
        return KeepOut()
    if not isinstance(spec, Mapping):
        raise RobotModelError(f"{where}: expected a mapping with margin, hand and volumes")
    unknown = set(spec) - {"margin", "hand", "volumes", "source"}
    if unknown:
        raise RobotModelError(f"{where}: unknown key(s) {sorted(unknown)}; known: margin, hand, "
                              "volumes, source")
    margin = _length(spec.get("margin", 0.0), f"{where}.margin", _MAX_MARGIN_M)
    hand = _length(spec.get("hand", 0.0), f"{where}.hand", _MAX_HAND_M)
    vols = spec.get("volumes", [])
    if not isinstance(vols, list):
        raise RobotModelError(f"{where}.volumes: expected a list of boxes")
    boxes = []
    for i, v in enumerate(vols):
        at = f"{where}.volumes[{i}]"
        if not isinstance(v, Mapping) or not {"name", "min", "max"} <= set(v):
            raise RobotModelError(f"{at}: needs name, min, max (and source)")
        extra = set(v) - {"name", "min", "max", "source"}
        if extra:
            raise RobotModelError(f"{at}: unknown key(s) {sorted(extra)}")
        corners = []
        for key in ("min", "max"):
            try:
                c = tuple(float(x) for x in v[key])
            except (TypeError, ValueError) as e:
                raise RobotModelError(f"{at}.{key}: expected three numbers [m], got "
                                      f"{v[key]!r}") from e
            if len(c) != 3 or any(math.isnan(x) for x in c):
                raise RobotModelError(f"{at}.{key}: expected three numbers [m], got {v[key]!r}")
            corners.append(c)
        lo, hi = corners
        if not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise RobotModelError(f"{at}: min {list(lo)} must be below max {list(hi)} on every "
                                  "axis")
        boxes.append(KeepOutBox(str(v["name"]), lo, hi, str(v.get("source", ""))))
    return KeepOut(tuple(boxes), margin, hand)


def _length(value: Any, where: str, upper: float) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError) as e:
        raise RobotModelError(f"{where}: expected a length [m], got {value!r}") from e
    if not (math.isfinite(x) and 0.0 <= x <= upper):
        raise RobotModelError(f"{where}: must be in [0, {upper}] [m], got {value!r}")
    return x
