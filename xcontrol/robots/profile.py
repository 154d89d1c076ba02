"""Robot profiles: one YAML file per robot in ``configs/robots/<name>.yaml``.

A profile says where the robot's URDF comes from, which joints form each body segment, which
links stand for the body keypoints, the canonical body frame, a home pose and the limits
xcontrol enforces (each with its source). Adding a robot is a new YAML file and nothing else.
See ``configs/robots/README.md`` for the schema with an annotated example.

Units: [rad] for revolute joints, [m] for prismatic ones, per second for velocities.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import importlib.resources
import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from xcontrol.errors import RobotModelError
from xcontrol.representation.skeleton import KEYPOINTS, SEGMENTS, segment_keypoints
from xcontrol.robots.keepout import KeepOut, load_keep_out
from xcontrol.robots.limits import JointLimits
from xcontrol.robots.urdf import MOVABLE, UrdfModel, parse_urdf
from xcontrol.schema import safe_load

#: Environment variable with extra folders of robot profiles (``os.pathsep``-separated).
ROBOT_PATH_ENV = "XCONTROL_ROBOT_PATH"

_TOP_KEYS = {"name", "description", "urdf", "body_frame", "segments", "keypoints", "home",
             "fixed_joints", "limits", "workspace", "keep_out", "gripper", "notes"}
_LIMIT_KEYS = {"position_margin", "position_margin_source", "position_margin_per_joint",
               "continuous_range", "continuous_range_source", "velocity_scale", "velocity_source",
               "acceleration", "jerk", "overrides"}
_OVERRIDE_KEYS = {"lower", "upper", "velocity", "acceleration", "jerk", "source"}


@dataclass(frozen=True)
class WorkspaceBox:
    """Axis-aligned end-effector box in the body frame [m]."""

    lower: tuple[float, float, float]
    upper: tuple[float, float, float]


@dataclass(frozen=True)
class RobotProfile:
    """A validated robot profile (see the module docstring)."""

    name: str
    path: Path
    description: str
    urdf_path: Path
    origin_link: str
    body_rpy: tuple[float, float, float]
    segments: dict[str, tuple[str, ...]]
    keypoints: dict[str, str]
    home: dict[str, float]
    fixed_joints: dict[str, float]
    limits: JointLimits
    workspace: dict[str, WorkspaceBox] = field(default_factory=dict)
    keep_out: KeepOut = field(default_factory=KeepOut)
    gripper: dict[str, Any] | None = None
    notes: str = ""
    sha256: str = ""

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Commanded joints: the segment joints in ``LA, RA, TK, LL, RL`` order."""
        return tuple(j for s in SEGMENTS for j in self.segments.get(s, ()))

    @property
    def segment_names(self) -> tuple[str, ...]:
        """Segments the robot has, in ``LA, RA, TK, LL, RL`` order."""
        return tuple(s for s in SEGMENTS if s in self.segments)


def builtin_profile_dir() -> Path:
    """The folder of profiles shipped with xcontrol (``configs/robots``)."""
    return Path(str(importlib.resources.files("xcontrol.configs"))) / "robots"


def profile_dirs() -> list[Path]:
    """Folders searched for ``<name>.yaml``: the built-in one, then ``$XCONTROL_ROBOT_PATH``."""
    dirs = [builtin_profile_dir()]
    extra = os.environ.get(ROBOT_PATH_ENV, "")
    dirs += [Path(p) for p in extra.split(os.pathsep) if p]
    return dirs


def known_robots() -> list[str]:
    """Names of every profile found in :func:`profile_dirs`, sorted."""
    names = set()
    for d in profile_dirs():
        if d.is_dir():
            names.update(p.stem for p in d.glob("*.yaml"))
    return sorted(names)


def find_profile(name_or_path: str | Path) -> Path:
    """Path of a robot's profile, by name or by file path.

    Raises:
        RobotModelError: for an unknown robot, listing the known ones.
    """
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml"):
        if not p.is_file():
            raise RobotModelError(f"robot profile not found: {p}")
        return p
    for d in reversed(profile_dirs()):  # user folders override the built-in ones
        cand = d / f"{name_or_path}.yaml"
        if cand.is_file():
            return cand
    raise RobotModelError(f"unknown robot {str(name_or_path)!r}; known robots: "
                          f"{', '.join(known_robots()) or '(none)'}")


def _resolve_urdf(spec: Any, where: str) -> Path:
    if not isinstance(spec, dict):
        raise RobotModelError(f"{where}: 'urdf' must be a mapping with 'package'+'path' or 'file'")
    unknown = set(spec) - {"package", "path", "file"}
    if unknown:
        raise RobotModelError(f"{where}: unknown key(s) in 'urdf': {sorted(unknown)}")
    if "file" in spec:
        f = Path(str(spec["file"]))
        candidates = [f] if f.is_absolute() else [
            Path(str(importlib.resources.files("xcontrol"))) / "robots" / "descriptions" / f,
            Path(where.split(":")[0]).parent / f]
        for c in candidates:
            if c.is_file():
                return c
        raise RobotModelError(f"{where}: urdf.file {str(f)!r} not found (looked in "
                              f"{', '.join(str(c.parent) for c in candidates)})")
    package, rel = spec.get("package"), spec.get("path")
    if not package or not rel:
        raise RobotModelError(f"{where}: 'urdf' needs 'file', or both 'package' and 'path'")
    if package == "example-robot-data":
        try:
            dist = importlib.metadata.distribution("example-robot-data")
        except importlib.metadata.PackageNotFoundError:
            raise RobotModelError(f"{where}: package example-robot-data is not installed "
                                  "(pip install example-robot-data)") from None
        base = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data")))
    else:
        module = package.replace("-", "_")
        try:
            base = Path(str(importlib.resources.files(module)))
        except ModuleNotFoundError:
            raise RobotModelError(f"{where}: package {package!r} is not installed "
                                  f"(pip install {package})") from None
    path = base / str(rel)
    if not path.is_file():
        raise RobotModelError(f"{where}: urdf.path {rel!r} not found in package {package!r} "
                              f"(looked at {path})")
    return path


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise RobotModelError(f"{where}: expected a finite number, got {value!r}")
    return float(value)


def _limit_table(spec: Any, names: tuple[str, ...], where: str) -> tuple[np.ndarray, str]:
    if not isinstance(spec, dict) or "default" not in spec or "source" not in spec:
        raise RobotModelError(f"{where}: expected a mapping with 'default' and 'source' "
                              "(and optional 'per_joint')")
    unknown = set(spec) - {"default", "source", "per_joint"}
    if unknown:
        raise RobotModelError(f"{where}: unknown key(s) {sorted(unknown)}")
    out = np.full(len(names), _number(spec["default"], f"{where}.default"))
    for joint, value in (spec.get("per_joint") or {}).items():
        if joint not in names:
            raise RobotModelError(f"{where}.per_joint: unknown joint {joint!r}; "
                                  f"commanded joints: {', '.join(names)}")
        out[names.index(joint)] = _number(value, f"{where}.per_joint.{joint}")
    return out, str(spec["source"])


def load_profile(name_or_path: str | Path) -> RobotProfile:
    """Load and validate a robot profile against its URDF.

    Raises:
        RobotModelError: naming the file and the field (unknown key, a link or joint the URDF
            lacks, a keypoint a segment needs, a home pose outside the limits, ...).
    """
    path = find_profile(name_or_path)
    text = path.read_text()
    try:
        raw = safe_load(text)
    except yaml.YAMLError as e:
        raise RobotModelError(f"{path}: malformed YAML: {e}") from e
    where = str(path)
    if not isinstance(raw, dict):
        raise RobotModelError(f"{where}: expected a mapping at the top level")
    unknown = set(raw) - _TOP_KEYS
    if unknown:
        raise RobotModelError(f"{where}: unknown key(s) {sorted(unknown)}; "
                              f"allowed: {sorted(_TOP_KEYS)}")
    for key in ("name", "urdf", "body_frame", "segments", "keypoints", "limits"):
        if key not in raw:
            raise RobotModelError(f"{where}: missing required key {key!r}")
    name = str(raw["name"])
    if name != path.stem:
        raise RobotModelError(f"{where}: name {name!r} must equal the file name {path.stem!r}")
    urdf_path = _resolve_urdf(raw["urdf"], f"{where}:urdf")
    urdf = parse_urdf(urdf_path)

    body = raw["body_frame"]
    if not isinstance(body, dict) or "link" not in body:
        raise RobotModelError(f"{where}: body_frame needs 'link' (and optional 'rpy')")
    origin_link = str(body["link"])
    if origin_link not in urdf.links:
        raise RobotModelError(f"{where}: body_frame.link {origin_link!r} is not a link of "
                              f"{urdf_path}")
    rpy = body.get("rpy", [0.0, 0.0, 0.0])
    if not isinstance(rpy, list) or len(rpy) != 3:
        raise RobotModelError(f"{where}: body_frame.rpy must be a list of 3 angles [rad]")
    body_rpy = tuple(_number(v, f"{where}: body_frame.rpy") for v in rpy)

    segments_raw = raw["segments"]
    if not isinstance(segments_raw, dict) or not segments_raw:
        raise RobotModelError(f"{where}: 'segments' must map segment names to joint lists")
    segments: dict[str, tuple[str, ...]] = {}
    seen: set[str] = set()
    for seg, joints in segments_raw.items():
        if seg not in SEGMENTS:
            raise RobotModelError(f"{where}: unknown segment {seg!r}; known: {', '.join(SEGMENTS)}")
        if not isinstance(joints, list) or not joints:
            raise RobotModelError(f"{where}: segments.{seg} must be a non-empty list of joints")
        for j in joints:
            if j not in urdf.joints:
                raise RobotModelError(f"{where}: segments.{seg}: joint {j!r} is not in {urdf_path}")
            if urdf.joints[j].type not in MOVABLE:
                raise RobotModelError(f"{where}: segments.{seg}: joint {j!r} is "
                                      f"{urdf.joints[j].type}, not a movable joint")
            if j in seen:
                raise RobotModelError(f"{where}: joint {j!r} appears in two segments")
            seen.add(j)
        segments[seg] = tuple(str(j) for j in joints)

    kp_raw = raw["keypoints"]
    if not isinstance(kp_raw, dict):
        raise RobotModelError(f"{where}: 'keypoints' must map keypoint names to links")
    keypoints: dict[str, str] = {}
    for kp, link in kp_raw.items():
        if kp not in KEYPOINTS:
            raise RobotModelError(f"{where}: unknown keypoint {kp!r}; "
                                  f"known: {', '.join(KEYPOINTS)}")
        if link not in urdf.links:
            raise RobotModelError(f"{where}: keypoints.{kp}: link {link!r} is not in {urdf_path}")
        urdf.path_joints(origin_link, link)  # raises if not below the origin link
        keypoints[kp] = str(link)
    for seg in segments:
        missing = [k for k in segment_keypoints(seg) if k not in keypoints]
        if missing:
            raise RobotModelError(f"{where}: segment {seg} needs keypoint(s) {missing}")

    names = tuple(j for s in SEGMENTS for j in segments.get(s, ()))
    limits = _build_limits(raw["limits"], urdf, names, where)

    fixed_raw = raw.get("fixed_joints") or {}
    fixed = {}
    for j, v in fixed_raw.items():
        if j not in urdf.joints:
            raise RobotModelError(f"{where}: fixed_joints: joint {j!r} is not in {urdf_path}")
        if j in seen:
            raise RobotModelError(f"{where}: fixed_joints: {j!r} is a segment joint")
        fixed[str(j)] = _number(v, f"{where}: fixed_joints.{j}")

    home = {j: 0.0 for j in names}
    for j, v in (raw.get("home") or {}).items():
        if j not in names:
            raise RobotModelError(f"{where}: home: {j!r} is not a segment joint")
        home[j] = _number(v, f"{where}: home.{j}")
    for i, j in enumerate(names):
        if not limits.lower[i] <= home[j] <= limits.upper[i]:
            raise RobotModelError(
                f"{where}: home.{j} = {home[j]:.4f} is outside the limits "
                f"[{limits.lower[i]:.4f}, {limits.upper[i]:.4f}] (after the margin)")

    workspace = {}
    for seg, box in (raw.get("workspace") or {}).items():
        if seg not in segments or seg not in ("LA", "RA"):
            raise RobotModelError(f"{where}: workspace.{seg}: only arm segments the robot has")
        if not isinstance(box, dict) or set(box) != {"min", "max"}:
            raise RobotModelError(f"{where}: workspace.{seg} needs exactly 'min' and 'max'")
        lo = tuple(_number(v, f"{where}: workspace.{seg}.min") for v in box["min"])
        hi = tuple(_number(v, f"{where}: workspace.{seg}.max") for v in box["max"])
        if len(lo) != 3 or len(hi) != 3 or not all(a < b for a, b in zip(lo, hi, strict=True)):
            raise RobotModelError(f"{where}: workspace.{seg}: min and max must be 3 numbers [m] "
                                  "with min < max")
        workspace[seg] = WorkspaceBox(lo, hi)

    digest = hashlib.sha256(text.encode() + b"\0" + urdf_path.read_bytes()).hexdigest()
    return RobotProfile(
        name=name, path=path, description=str(raw.get("description", "")), urdf_path=urdf_path,
        origin_link=origin_link, body_rpy=body_rpy, segments=segments, keypoints=keypoints,
        home=home, fixed_joints=fixed, limits=limits, workspace=workspace,
        keep_out=load_keep_out(raw.get("keep_out"), f"{where}: keep_out"),
        gripper=raw.get("gripper"), notes=str(raw.get("notes", "")), sha256=digest)


def _build_limits(spec: Any, urdf: UrdfModel, names: tuple[str, ...], where: str) -> JointLimits:
    where = f"{where}: limits"
    if not isinstance(spec, dict):
        raise RobotModelError(f"{where} must be a mapping")
    unknown = set(spec) - _LIMIT_KEYS
    if unknown:
        raise RobotModelError(f"{where}: unknown key(s) {sorted(unknown)}; "
                              f"allowed: {sorted(_LIMIT_KEYS)}")
    for key in ("position_margin", "acceleration", "jerk"):
        if key not in spec:
            raise RobotModelError(f"{where}: missing required key {key!r}")
    margin = _number(spec["position_margin"], f"{where}.position_margin")
    if margin < 0:
        raise RobotModelError(f"{where}.position_margin must be >= 0 [rad], got {margin}")
    margins = np.full(len(names), margin)
    for jn, value in (spec.get("position_margin_per_joint") or {}).items():
        if jn not in names:
            raise RobotModelError(f"{where}.position_margin_per_joint: unknown joint {jn!r}; "
                                  f"commanded joints: {', '.join(names)}")
        margins[names.index(jn)] = _number(value, f"{where}.position_margin_per_joint.{jn}")
    if (margins < 0).any():
        raise RobotModelError(f"{where}: position margins must be >= 0 [rad]")
    cont = _number(spec.get("continuous_range", math.pi), f"{where}.continuous_range")
    vscale = _number(spec.get("velocity_scale", 1.0), f"{where}.velocity_scale")
    if not 0 < vscale <= 1:
        raise RobotModelError(f"{where}.velocity_scale must be in (0, 1], got {vscale}")
    n = len(names)
    hw_lo, hw_hi, hw_vel = np.zeros(n), np.zeros(n), np.zeros(n)
    for i, jn in enumerate(names):
        j = urdf.joints[jn]
        if j.type == "continuous" or j.lower is None or j.upper is None:
            hw_lo[i], hw_hi[i] = -cont, cont
        else:
            hw_lo[i], hw_hi[i] = j.lower, j.upper
        if j.velocity is None or j.velocity <= 0:
            raise RobotModelError(f"{where}: joint {jn!r} has no positive URDF velocity limit; "
                                  "give one in limits.overrides")
        hw_vel[i] = j.velocity
    acc, acc_src = _limit_table(spec["acceleration"], names, f"{where}.acceleration")
    jerk, jerk_src = _limit_table(spec["jerk"], names, f"{where}.jerk")
    overrides = spec.get("overrides") or {}
    override_sources = []
    for jn, ov in overrides.items():
        if jn not in names:
            raise RobotModelError(f"{where}.overrides: unknown joint {jn!r}; commanded joints: "
                                  f"{', '.join(names)}")
        if not isinstance(ov, dict) or "source" not in ov:
            raise RobotModelError(f"{where}.overrides.{jn} needs a 'source'")
        bad = set(ov) - _OVERRIDE_KEYS
        if bad:
            raise RobotModelError(f"{where}.overrides.{jn}: unknown key(s) {sorted(bad)}")
        i = names.index(jn)
        w = f"{where}.overrides.{jn}"
        if "lower" in ov:
            hw_lo[i] = _number(ov["lower"], f"{w}.lower")
        if "upper" in ov:
            hw_hi[i] = _number(ov["upper"], f"{w}.upper")
        if "velocity" in ov:
            hw_vel[i] = _number(ov["velocity"], f"{w}.velocity")
        if "acceleration" in ov:
            acc[i] = _number(ov["acceleration"], f"{w}.acceleration")
        if "jerk" in ov:
            jerk[i] = _number(ov["jerk"], f"{w}.jerk")
        override_sources.append(f"{jn}: {ov['source']}")
    sources = {
        "position": f"URDF {urdf.path} minus margin {margin} (per joint where listed) "
                    f"({spec.get('position_margin_source', 'no source given')})",
        "velocity": f"URDF x {vscale} ({spec.get('velocity_source', 'URDF velocity limits')})",
        "acceleration": acc_src,
        "jerk": jerk_src,
    }
    if override_sources:
        sources["overrides"] = "; ".join(override_sources)
    try:
        return JointLimits(names=names, lower=hw_lo + margins, upper=hw_hi - margins,
                           velocity=hw_vel * vscale, acceleration=acc, jerk=jerk,
                           hardware_lower=hw_lo, hardware_upper=hw_hi, hardware_velocity=hw_vel,
                           sources=sources)
    except RobotModelError as e:
        raise RobotModelError(f"{where}: {e}") from e
