"""Workspace alignment: similarity transforms (SE(3) plus uniform scale) between named frames.

A :class:`Transform` maps points ``p`` to ``scale * R @ p + t`` [m]. A :class:`FrameGraph` holds
the transforms between named frames (``camera``, ``world``, ``<robot>/base``,
``<robot>/shoulder_RA`` ...) and resolves the transform between any two connected frames by
composing along the path. Goal commands use it to bring a goal given in the world frame (or in
another robot's frame) into a robot's base frame; robot-to-robot mirroring uses it to map, say,
``kinova_gen3/base`` onto ``tiago_dual/shoulder_RA`` as in the paper's hardware experiment.

Edges come from code (:meth:`FrameGraph.add`) or from calibration files written by
``xcontrol calibrate`` (:meth:`FrameGraph.load`, see :mod:`xcontrol.calibration.store`).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from xcontrol.errors import CalibrationError, ConfigError

#: Tolerance of the orthonormality check of a rotation matrix.
ROTATION_TOL = 1e-6


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation ``Rz(yaw) @ Ry(pitch) @ Rx(roll)`` (the URDF convention), shape ``(3, 3)``.

    Args:
        roll: Rotation about x [rad].
        pitch: Rotation about y [rad].
        yaw: Rotation about z [rad].
    """
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array([[cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
                     [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
                     [-sp, cp * sr, cp * cr]])


@dataclass(frozen=True)
class Transform:
    """A similarity transform ``p -> scale * R @ p + t``.

    Attributes:
        R: Rotation, shape ``(3, 3)``, orthonormal with determinant +1.
        t: Translation, shape ``(3,)`` [m].
        scale: Uniform scale, > 0 (1 for a rigid transform).
    """

    R: np.ndarray
    t: np.ndarray
    scale: float = 1.0

    def __post_init__(self) -> None:
        try:
            R = _frozen(self.R)
            t = _frozen(self.t)
        except (TypeError, ValueError) as e:
            raise CalibrationError(f"Transform: R and t must be numeric arrays: {e}") from e
        if R.shape != (3, 3) or t.shape != (3,):
            raise CalibrationError(f"Transform: R must be (3, 3) and t (3,), got {R.shape} and "
                                   f"{t.shape}")
        if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
            raise CalibrationError(f"Transform: non-finite values in R {R.tolist()} or t "
                                   f"{t.tolist()}")
        err = float(np.abs(R.T @ R - np.eye(3)).max())
        if err > ROTATION_TOL or np.linalg.det(R) <= 0.0:
            raise CalibrationError(f"Transform: R is not a rotation (|R^T R - I| = {err:.2e}, "
                                   f"det = {np.linalg.det(R):.6f}; need <= {ROTATION_TOL} and +1)")
        scale = float(self.scale)
        if not (math.isfinite(scale) and scale > 0.0):
            raise CalibrationError(f"Transform: scale must be a finite number > 0, got "
                                   f"{self.scale}")
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "scale", scale)

    @classmethod
    def identity(cls) -> Transform:
        """The identity transform."""
        return cls(np.eye(3), np.zeros(3), 1.0)

    @classmethod
    def from_rpy(cls, rpy: tuple[float, float, float], t: tuple[float, float, float],
                 scale: float = 1.0) -> Transform:
        """From roll-pitch-yaw [rad] (URDF convention), translation [m] and scale."""
        return cls(rpy_matrix(*rpy), np.asarray(t, dtype=np.float64), scale)

    @classmethod
    def from_matrix(cls, m: np.ndarray) -> Transform:
        """From a 4x4 homogeneous matrix ``[[s R, t], [0, 0, 0, 1]]``."""
        m = np.asarray(m, dtype=np.float64)
        if m.shape != (4, 4) or not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0)):
            raise CalibrationError(f"Transform.from_matrix needs a 4x4 homogeneous matrix, got "
                                   f"shape {m.shape}")
        sr = m[:3, :3]
        det = np.linalg.det(sr)
        if not det > 0.0:
            raise CalibrationError(f"Transform.from_matrix: the 3x3 block has determinant {det}")
        scale = det ** (1.0 / 3.0)
        return cls(sr / scale, m[:3, 3], scale)

    @property
    def matrix(self) -> np.ndarray:
        """The 4x4 homogeneous matrix ``[[s R, t], [0, 0, 0, 1]]``."""
        m = np.eye(4)
        m[:3, :3] = self.scale * self.R
        m[:3, 3] = self.t
        return m

    @property
    def rotation_angle(self) -> float:
        """The angle of ``R`` [rad], in [0, pi]."""
        c = (float(np.trace(self.R)) - 1.0) / 2.0
        return math.acos(min(1.0, max(-1.0, c)))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points.

        Args:
            points: Shape ``(3,)`` or ``(N, 3)`` [m].

        Returns:
            The transformed points, same shape [m].
        """
        p = np.asarray(points, dtype=np.float64)
        if p.shape[-1:] != (3,) or p.ndim > 2:
            raise CalibrationError(f"Transform.apply needs points of shape (3,) or (N, 3), got "
                                   f"{p.shape}")
        out: np.ndarray = self.scale * (p @ self.R.T) + self.t
        return out

    def compose(self, other: Transform) -> Transform:
        """``self ∘ other``: apply ``other`` first, then ``self``."""
        return Transform(self.R @ other.R, self.scale * (self.R @ other.t) + self.t,
                         self.scale * other.scale)

    __matmul__ = compose

    def inverse(self) -> Transform:
        """The inverse transform (``p -> R^T (p - t) / scale``)."""
        return Transform(self.R.T, -(self.R.T @ self.t) / self.scale, 1.0 / self.scale)

    def is_close(self, other: Transform, atol: float = 1e-9) -> bool:
        """Whether both transforms agree to ``atol`` in R, t [m] and scale."""
        return bool(np.allclose(self.R, other.R, atol=atol) and np.allclose(self.t, other.t,
                                                                            atol=atol)
                    and abs(self.scale - other.scale) <= atol)


def _check_frame(name: object) -> str:
    if not isinstance(name, str) or not name or any(c.isspace() for c in name):
        raise ConfigError(f"frame names must be non-empty strings without spaces (e.g. "
                          f"'world', 'tiago_dual/shoulder_RA'), got {name!r}")
    return name


class FrameGraph:
    """Named frames connected by transforms; resolves the transform between any two.

    An edge ``add("camera", "world", T)`` means ``T`` maps points in ``camera`` coordinates to
    ``world`` coordinates; its inverse is added for the opposite direction.
    """

    def __init__(self) -> None:
        self._edges: dict[str, dict[str, Transform]] = {}
        self._sources: dict[tuple[str, str], str] = {}

    def frames(self) -> tuple[str, ...]:
        """Every known frame, sorted."""
        return tuple(sorted(self._edges))

    def add(self, from_frame: str, to_frame: str, transform: Transform, *,
            source: str = "code", replace: bool = False) -> None:
        """Add the transform from ``from_frame`` to ``to_frame`` (and its inverse).

        Args:
            from_frame: Frame the transform takes points from.
            to_frame: Frame it takes them to.
            transform: The transform.
            source: Where it comes from (a file path, "code"), for error messages.
            replace: Replace an existing edge between the two frames instead of raising.
        """
        a, b = _check_frame(from_frame), _check_frame(to_frame)
        if a == b:
            raise ConfigError(f"a frame transform needs two different frames, got {a!r} twice")
        if not isinstance(transform, Transform):
            raise ConfigError(f"FrameGraph.add needs a Transform, got {type(transform).__name__}")
        key = (min(a, b), max(a, b))
        if key in self._sources and not replace:
            raise ConfigError(f"frames {a!r} and {b!r} are already connected (from "
                              f"{self._sources[key]}); pass replace=True to replace it")
        self._edges.setdefault(a, {})[b] = transform
        self._edges.setdefault(b, {})[a] = transform.inverse()
        self._sources[key] = source

    def load(self, path: str | Path, *, replace: bool = False) -> None:
        """Add the transform of a calibration file (see :mod:`xcontrol.calibration.store`)."""
        from xcontrol.calibration.store import load_calibration

        cal = load_calibration(path)
        self.add(cal.from_frame, cal.to_frame, Transform(cal.rotation, cal.translation,
                                                         cal.scale),
                 source=str(path), replace=replace)

    @classmethod
    def from_files(cls, paths: list[str | Path]) -> FrameGraph:
        """A graph with the transforms of every calibration file in ``paths``."""
        graph = cls()
        for p in paths:
            graph.load(p)
        return graph

    def _path(self, a: str, b: str) -> list[str]:
        for f in (a, b):
            if f not in self._edges:
                raise ConfigError(f"unknown frame {f!r}; known: "
                                  f"{', '.join(self.frames()) or '(none)'}")
        prev: dict[str, str | None] = {a: None}
        todo = deque([a])
        while todo:
            f = todo.popleft()
            if f == b:
                break
            for g in self._edges[f]:
                if g not in prev:
                    prev[g] = f
                    todo.append(g)
        if b not in prev:
            reach = sorted(prev)
            raise ConfigError(f"no chain of transforms from {a!r} to {b!r}; {a!r} connects to "
                              f"{', '.join(reach)} (add a calibration linking them)")
        path = [b]
        node: str | None = prev[b]
        while node is not None:  # only the start frame a has no predecessor
            path.append(node)
            node = prev[node]
        return path[::-1]

    def transform(self, from_frame: str, to_frame: str) -> Transform:
        """The transform taking points in ``from_frame`` to ``to_frame``."""
        path = self._path(_check_frame(from_frame), _check_frame(to_frame))
        out = Transform.identity()
        for f, g in zip(path, path[1:], strict=False):
            out = self._edges[f][g].compose(out)
        return out

    def apply(self, from_frame: str, to_frame: str, points: np.ndarray) -> np.ndarray:
        """Points ``(3,)`` or ``(N, 3)`` [m] in ``from_frame``, expressed in ``to_frame``."""
        return self.transform(from_frame, to_frame).apply(points)
