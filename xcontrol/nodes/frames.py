"""The named frames nodes resolve goals and robot-to-robot mirroring in.

Every robot of a deployment brings its own frames, derived from its profile and model:

* ``<robot>/base``: the profile's ``body_frame.link`` frame (for kinova_gen3 the table-mounted
  ``base_link``, z up);
* ``<robot>/body``: the canonical body frame (x forward, y left, z up) at the same origin,
  ``p_base = R(body_frame.rpy) p_body``;
* ``<robot>/shoulder_LA`` / ``<robot>/shoulder_RA``: body-frame axes with the origin at the
  arm's shoulder keypoint in the home pose.

The deployment adds edges between them (and ``world``, ``camera`` ...) in the config's
``alignment:`` section, either inline::

    alignment:
      frames:
        - {from: kinova_gen3/base, to: tiago_dual/shoulder_RA, rpy: [0.0, 1.5708, 0.0]}
      files: [calibration/kinova_to_tiago.yaml]   # written by xcontrol calibrate

or from calibration files. An edge ``from A to B`` maps points in A coordinates to B
(``p_B = scale * R(rpy) p_A + xyz``). :func:`frame_graph` builds the
:class:`~xcontrol.control.alignment.FrameGraph` of all of them.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from xcontrol.errors import ConfigError
from xcontrol.representation.skeleton import ARM_KEYPOINTS, ARM_SEGMENTS

if TYPE_CHECKING:
    from xcontrol.control.alignment import FrameGraph
    from xcontrol.robots.model import RobotModel

#: Frame suffixes every robot has (``<robot>/<suffix>``); shoulders only for its arms.
ROBOT_FRAMES: tuple[str, ...] = ("base", "body", "shoulder_LA", "shoulder_RA")
_EDGE_KEYS = ("from", "to", "rpy", "xyz", "scale")
#: A rotation angle beyond this is only plausible in degrees [rad].
_MAX_ANGLE_RAD = 2.0 * math.pi


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ConfigError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _triple(value: Any, where: str, unit: str) -> tuple[float, float, float]:
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError(f"{where}: expected 3 numbers {unit}, got {value!r}")
    x, y, z = (_number(v, f"{where}[{i}]") for i, v in enumerate(value))
    return x, y, z


@dataclass(frozen=True, kw_only=True)
class FrameEdge:
    """One inline alignment: ``p_to = scale * R(rpy) p_from + xyz``.

    Attributes:
        from_frame: The frame the transform takes points from (YAML key ``from``).
        to_frame: The frame it takes them to (YAML key ``to``).
        rpy: Roll, pitch, yaw [rad] (URDF convention, ``Rz @ Ry @ Rx``).
        xyz: Translation [m].
        scale: Uniform scale [-], > 0.
    """

    from_frame: str
    to_frame: str
    rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    xyz: tuple[float, float, float] = (0.0, 0.0, 0.0)
    scale: float = 1.0

    def __post_init__(self) -> None:
        for key, value in (("from", self.from_frame), ("to", self.to_frame)):
            if not isinstance(value, str) or not value or any(c.isspace() for c in value):
                raise ConfigError(f"{key}: a frame name without spaces (e.g. 'world', "
                                  f"'tiago_dual/shoulder_RA'), got {value!r}")
        if self.from_frame == self.to_frame:
            raise ConfigError(f"from and to are the same frame {self.from_frame!r}")
        for i, angle in enumerate(self.rpy):
            if abs(angle) > _MAX_ANGLE_RAD:
                raise ConfigError(f"rpy[{i}]: {angle} rad is beyond 2 pi; rpy is in radians (a "
                                  f"value this large looks like degrees: {angle} deg = "
                                  f"{math.radians(angle):.6f} rad)")
        if not (math.isfinite(self.scale) and 0.01 <= self.scale <= 100.0):
            raise ConfigError(f"scale: must be in [0.01, 100], got {self.scale}")

    @classmethod
    def from_mapping(cls, data: Any, where: str) -> FrameEdge:
        """Parse one ``alignment.frames`` entry, naming ``where`` in errors."""
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: expected a mapping with keys {', '.join(_EDGE_KEYS)}, "
                              f"got {data!r}")
        unknown = sorted(str(k) for k in data if k not in _EDGE_KEYS)
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; "
                              f"allowed: {', '.join(_EDGE_KEYS)}")
        for key in ("from", "to"):
            if key not in data:
                raise ConfigError(f"{where}: missing required key {key!r}")
        try:
            return cls(from_frame=data["from"], to_frame=data["to"],
                       rpy=_triple(data.get("rpy", (0.0, 0.0, 0.0)), f"{where}.rpy", "[rad]"),
                       xyz=_triple(data.get("xyz", (0.0, 0.0, 0.0)), f"{where}.xyz", "[m]"),
                       scale=_number(data.get("scale", 1.0), f"{where}.scale"))
        except ConfigError as e:
            text = str(e)
            raise ConfigError(text if text.startswith(where) else f"{where}.{text}") from e


@dataclass(frozen=True, kw_only=True)
class AlignmentConfig:
    """The ``alignment:`` section: inline frame edges and calibration files.

    Attributes:
        frames: Inline edges.
        files: Calibration files (``xcontrol calibrate`` output), each one edge.
    """

    frames: tuple[FrameEdge, ...] = ()
    files: tuple[Path, ...] = ()

    @classmethod
    def from_mapping(cls, data: Any, where: str) -> AlignmentConfig:
        """Parse the ``alignment:`` section, naming ``where`` (file and key) in errors.

        Raises:
            ConfigError: Unknown keys, a malformed edge or a missing calibration file.
        """
        if data is None:
            return cls()
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: expected a mapping with keys frames, files, got "
                              f"{data!r}")
        unknown = sorted(str(k) for k in data if k not in ("frames", "files"))
        if unknown:
            raise ConfigError(f"{where}: unknown key(s) {', '.join(map(repr, unknown))}; "
                              "allowed: files, frames")
        raw_frames = data.get("frames") or ()
        raw_files = data.get("files") or ()
        for key, value in (("frames", raw_frames), ("files", raw_files)):
            if not isinstance(value, (list, tuple)):
                raise ConfigError(f"{where}.{key}: expected a list, got {value!r}")
        frames = tuple(FrameEdge.from_mapping(e, f"{where}.frames[{i}]")
                       for i, e in enumerate(raw_frames))
        files = []
        for i, f in enumerate(raw_files):
            if not isinstance(f, (str, Path)):
                raise ConfigError(f"{where}.files[{i}]: expected a path, got {f!r}")
            path = Path(f)
            if not path.is_file():
                raise ConfigError(f"{where}.files[{i}]: calibration file not found: {path}")
            files.append(path)
        return cls(frames=frames, files=tuple(files))

    def frame_names(self) -> set[str]:
        """Every frame the inline edges name (calibration files are read by :func:`frame_graph`)."""
        return {n for e in self.frames for n in (e.from_frame, e.to_frame)}


def robot_frame_edges(model: RobotModel, name: str | None = None
                      ) -> list[tuple[str, str, Any]]:
    """The intrinsic frames of one robot as ``(from, to, Transform)`` edges.

    ``<robot>/body -> <robot>/base`` (the profile's body rotation) and, for each arm,
    ``<robot>/shoulder_<arm> -> <robot>/body`` (the home shoulder keypoint) [m]. ``<robot>`` is
    ``name``, the robot's name in the deployment (default: its profile's name).
    """
    from xcontrol.control.alignment import Transform, rpy_matrix

    name = model.name if name is None else name
    edges: list[tuple[str, str, Any]] = [
        (f"{name}/body", f"{name}/base", Transform(rpy_matrix(*model.profile.body_rpy),
                                                   np.zeros(3)))]
    kp = model.keypoints_single(np.asarray(model.home, dtype=np.float64))
    for seg in ARM_SEGMENTS:
        if seg in model.segment_names:
            shoulder = kp[model.keypoint_names.index(ARM_KEYPOINTS[seg][0])]
            edges.append((f"{name}/shoulder_{seg}", f"{name}/body",
                          Transform(np.eye(3), shoulder)))
    return edges


def frame_graph(alignment: AlignmentConfig,
                models: Mapping[str, RobotModel] | Iterable[RobotModel]) -> FrameGraph:
    """The frame graph of a deployment: every robot's own frames plus the alignment edges.

    Args:
        alignment: The config's ``alignment:`` section.
        models: The robots of the deployment, ``{name in the deployment: model}`` (a robot
            whose ``profile:`` differs from its name), or models named by their profiles.

    Raises:
        ConfigError: Two edges connect the same pair of frames, or a calibration file is
            invalid.
    """
    from xcontrol.control.alignment import FrameGraph, Transform

    graph = FrameGraph()
    named = (models.items() if isinstance(models, Mapping)
             else ((m.name, m) for m in models))
    for name, model in named:
        for a, b, tf in robot_frame_edges(model, name):
            graph.add(a, b, tf, source=f"robot profile {model.profile.path}")
    for edge in alignment.frames:
        graph.add(edge.from_frame, edge.to_frame,
                  Transform.from_rpy(edge.rpy, edge.xyz, edge.scale), source="alignment.frames")
    for path in alignment.files:
        graph.load(path)
    return graph
