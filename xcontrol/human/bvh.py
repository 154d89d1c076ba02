"""BVH motion files: parsing, forward kinematics and mapping to xcontrol keypoints.

A BVH file has a ``HIERARCHY`` (``ROOT``/``JOINT``/``End Site`` blocks with ``OFFSET`` and
``CHANNELS``) and a ``MOTION`` section (``Frames:``, ``Frame Time:`` and one line of channel
values per frame). This module parses any such file (any order of the six ``X/Y/Z position`` and
``X/Y/Z rotation`` channels, per joint), runs forward kinematics over all frames at once, and maps
the skeleton's joints to :data:`~xcontrol.representation.skeleton.KEYPOINTS`.

Conventions:

* Rotation channels are applied as written, intrinsically: ``Zrotation Yrotation Xrotation``
  gives the local rotation ``R = Rz @ Ry @ Rx``; angles are degrees in the file.
* Position channels give the joint's local translation on their axis, replacing the ``OFFSET``
  component on that axis (the root normally has a zero offset and six channels).
* BVH is Y up, right-handed; a subject in the rest pose faces +Z with its left along +X. The
  keypoints are rotated into xcontrol's world frame (z up) by the cyclic axis permutation
  ``(x, y, z)_world = (z, x, y)_bvh``, a proper rotation, so handedness is kept: the rest-pose
  subject faces +x with its left along +y.
* Units: ``scale`` is metres per file unit. When it is not given, the rest-pose height from the
  neck to the ankles (``h``, in file units; a typical adult has 1.4 m) decides: ``h <= 5`` means
  metres (scale 1); otherwise the file is in centimetres (0.01) or inches (0.0254), whichever puts
  ``h`` closer to 1.4 m on a log scale (the two meet at ``h`` ~ 88 units). When the neck or
  ankles are missing, the rest pose's whole extent is used with a typical 1.7 m instead.

Known namings (decided by which joints exist, see :data:`NAMINGS`): the MotionBuilder-friendly
CMU release and Mixamo (``LeftArm``/``LeftForeArm``/``LeftHand``, any ``prefix:`` namespace
dropped), the CMU release with ``LeftShoulder``/``LeftElbow``/``LeftWrist`` (as in the shared
131_01 file), Poser/DAZ lowercase (``lShldr``/``lForeArm``/``lHand``), 3ds Max Biped
(``Bip01 L UpperArm``) and SMPL-style (``L_Shoulder``). The pelvis is the root's position (the
named hips/pelvis joint); the neck is the ``Neck`` joint (lower neck where there is one but no
``Neck``).
"""

from __future__ import annotations

import itertools
import logging
import math
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from xcontrol.errors import MotionFormatError
from xcontrol.human.motion import Motion
from xcontrol.representation.skeleton import KEYPOINTS

logger = logging.getLogger(__name__)

_CHANNEL_NAMES = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_CHANNEL_CANON = {c.lower(): c for c in _CHANNEL_NAMES}
_AXIS = {"X": 0, "Y": 1, "Z": 2}
#: Neck-to-ankle rest height of a typical adult [m], used to guess the file's unit.
_TYPICAL_NECK_TO_ANKLE_M = 1.4
#: Whole rest-pose extent of a typical adult [m], used when the neck or ankles are missing.
_TYPICAL_EXTENT_M = 1.7
#: Heights above this many file units are taken as centimetres or inches.
_METRE_MAX_UNITS = 5.0
_UNIT_CANDIDATES = (("centimetres", 0.01), ("inches", 0.0254))
#: BVH (Y up, facing +Z, left +X) -> world (z up, facing +x, left +y): world[i] = bvh[_PERM[i]].
_PERM = (2, 0, 1)


@dataclass(frozen=True)
class BvhJoint:
    """One node of a BVH hierarchy.

    Attributes:
        name: Joint name as written (``End Site`` nodes are named ``<parent>/End Site``).
        parent: Index of the parent joint, -1 for a root.
        offset: Offset from the parent in file units, shape (3,), BVH axes.
        channels: Channel names in file order (canonical spelling, e.g. ``"Zrotation"``).
        channel_start: Index of this joint's first channel in a frame's values.
        end_site: Whether this is an ``End Site`` (no channels).
        line: 1-based line number of its declaration.
    """

    name: str
    parent: int
    offset: tuple[float, float, float]
    channels: tuple[str, ...]
    channel_start: int
    end_site: bool
    line: int


@dataclass(frozen=True)
class BvhData:
    """A parsed BVH file.

    Attributes:
        path: The file read.
        joints: Every joint and end site, parents before children.
        frame_time: Seconds per frame [s].
        values: Channel values, shape (F, C), degrees for rotations and file units for
            positions, read-only.
    """

    path: str
    joints: tuple[BvhJoint, ...]
    frame_time: float
    values: np.ndarray

    @property
    def frames(self) -> int:
        """Number of frames F."""
        return int(self.values.shape[0])

    @property
    def fps(self) -> float:
        """Frame rate [1/s]; snapped to the nearest integer when the frame time is that rate
        printed with finite precision (relative difference below 1e-4, e.g. 0.008333 -> 120)."""
        fps = 1.0 / self.frame_time
        nearest = round(fps)
        if nearest > 0 and abs(fps - nearest) / fps < 1e-4:
            return float(nearest)
        return fps

    def joint_index(self, name: str) -> int:
        """Index of the joint called ``name`` (exact spelling).

        Raises:
            MotionFormatError: If there is no such joint; the message lists the joints.
        """
        for i, j in enumerate(self.joints):
            if j.name == name:
                return i
        raise MotionFormatError(
            f"{self.path}: no joint {name!r}; joints: {[j.name for j in self.joints]}")

    def rest_positions(self) -> np.ndarray:
        """Joint positions of the rest pose (offsets only, no channels) [file units], (J, 3)."""
        pos = np.zeros((len(self.joints), 3))
        for i, j in enumerate(self.joints):
            base = pos[j.parent] if j.parent >= 0 else np.zeros(3)
            pos[i] = base + np.asarray(j.offset)
        return pos

    def positions(self) -> np.ndarray:
        """Global joint positions of every frame, by forward kinematics over all frames at once.

        Returns:
            Positions [file units], shape (F, J, 3), BVH axes (Y up).
        """
        f_count = self.frames
        n = len(self.joints)
        rot = np.empty((n, f_count, 3, 3))
        pos = np.empty((n, f_count, 3))
        vals = self.values
        for i, j in enumerate(self.joints):
            offset = np.asarray(j.offset, dtype=np.float64)
            local_t: np.ndarray | None = None
            local_r: np.ndarray | None = None
            for k, ch in enumerate(j.channels):
                v = vals[:, j.channel_start + k]
                axis = _AXIS[ch[0]]
                if ch.endswith("position"):
                    if local_t is None:
                        local_t = np.tile(offset, (f_count, 1))
                    local_t[:, axis] = v
                else:
                    r = _axis_rotation(axis, np.deg2rad(v))
                    local_r = r if local_r is None else local_r @ r
            if j.parent < 0:
                pos[i] = offset if local_t is None else local_t
                rot[i] = np.eye(3) if local_r is None else local_r
            else:
                pr = rot[j.parent]
                step = pr @ offset if local_t is None else np.einsum("fij,fj->fi", pr, local_t)
                pos[i] = pos[j.parent] + step
                rot[i] = pr if local_r is None else pr @ local_r
        return np.ascontiguousarray(pos.transpose(1, 0, 2))


def _axis_rotation(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about a coordinate axis, shape (F, 3, 3), angles [rad] shape (F,)."""
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros(angle.shape + (3, 3))
    a, b = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., a, a] = c
    r[..., a, b] = -s
    r[..., b, a] = s
    r[..., b, b] = c
    return r


# ---------------------------------------------------------------------------------- parsing
class _Tokens:
    """Hierarchy tokens with their line numbers; ROOT/JOINT lines carry their whole name."""

    def __init__(self, path: str, items: list[tuple[str, str, int]], end_line: int) -> None:
        self.path = path
        self.items = items
        self.i = 0
        self.end_line = end_line

    def peek(self) -> tuple[str, str, int] | None:
        return self.items[self.i] if self.i < len(self.items) else None

    def next(self, what: str) -> tuple[str, str, int]:
        item = self.peek()
        if item is None:
            raise MotionFormatError(
                f"{self.path}:{self.end_line}: expected {what}, found end of HIERARCHY")
        self.i += 1
        return item

    def number(self, what: str) -> float:
        _, tok, line = self.next(what)
        try:
            value = float(tok)
        except ValueError as e:
            raise MotionFormatError(
                f"{self.path}:{line}: expected a number for {what}, found {tok!r}") from e
        if not math.isfinite(value):
            raise MotionFormatError(f"{self.path}:{line}: {what} is {tok!r}, must be finite")
        return value

    def expect(self, word: str, context: str) -> int:
        kind, tok, line = self.next(f"{word!r} {context}")
        if kind != "tok" or tok != word:
            found = f"{kind} {tok}" if kind != "tok" else tok
            raise MotionFormatError(
                f"{self.path}:{line}: expected {word!r} {context}, found {found!r}")
        return line


def _tokenize_hierarchy(path: str, lines: list[str], start: int, stop: int) -> _Tokens:
    items: list[tuple[str, str, int]] = []
    for ln in range(start, stop):
        toks = lines[ln].split()
        if not toks:
            continue
        if toks[0] in ("ROOT", "JOINT"):
            rest = toks[1:]
            brace = bool(rest) and rest[-1] == "{"
            if brace:
                rest = rest[:-1]
            if not rest:
                raise MotionFormatError(f"{path}:{ln + 1}: {toks[0]} without a joint name")
            items.append((toks[0], " ".join(rest), ln + 1))
            if brace:
                items.append(("tok", "{", ln + 1))
        else:
            items.extend(("tok", t, ln + 1) for t in toks)
    return _Tokens(path, items, stop + 1)  # errors at the end point at the MOTION line


def _parse_joint(tk: _Tokens, name: str, line: int, parent: int, joints: list[BvhJoint],
                 n_channels: list[int]) -> None:
    """Parse one ROOT/JOINT block (its name already read) and its children into ``joints``."""
    path = tk.path
    tk.expect("{", f"after joint {name!r} (line {line})")
    index = len(joints)
    joints.append(BvhJoint(name, parent, (0.0, 0.0, 0.0), (), 0, False, line))
    offset: tuple[float, float, float] | None = None
    channels: tuple[str, ...] | None = None
    start = 0
    while True:
        item = tk.peek()
        if item is None:
            raise MotionFormatError(
                f"{path}:{tk.end_line}: missing '}}' closing joint {name!r} opened at line "
                f"{line} (reached MOTION)")
        kind, tok, ln = tk.next("joint body")
        if kind in ("ROOT", "JOINT"):
            if kind == "ROOT":
                raise MotionFormatError(
                    f"{path}:{ln}: ROOT {tok!r} inside joint {name!r}; missing '}}' before it?")
            _parse_joint(tk, tok, ln, index, joints, n_channels)
        elif tok == "OFFSET":
            if offset is not None:
                raise MotionFormatError(f"{path}:{ln}: second OFFSET in joint {name!r}")
            offset = (tk.number(f"OFFSET x of {name!r}"), tk.number(f"OFFSET y of {name!r}"),
                      tk.number(f"OFFSET z of {name!r}"))
        elif tok == "CHANNELS":
            if channels is not None:
                raise MotionFormatError(f"{path}:{ln}: second CHANNELS in joint {name!r}")
            _, count_tok, cl = tk.next("channel count")
            if not count_tok.isdigit() or int(count_tok) > 6:
                raise MotionFormatError(
                    f"{path}:{cl}: bad channel count {count_tok!r} for joint {name!r}; "
                    "expected an integer 0..6")
            chans: list[str] = []
            for _ in range(int(count_tok)):
                ckind, ctok, cln = tk.next(f"channel name of {name!r}")
                canon = _CHANNEL_CANON.get(ctok.lower()) if ckind == "tok" else None
                if canon is None:
                    raise MotionFormatError(
                        f"{path}:{cln}: bad channel {ctok!r} in joint {name!r}; valid channels: "
                        f"{list(_CHANNEL_NAMES)} (CHANNELS {count_tok} declares "
                        f"{count_tok} of them)")
                if canon in chans:
                    raise MotionFormatError(
                        f"{path}:{cln}: channel {canon} repeated in joint {name!r}")
                chans.append(canon)
            channels = tuple(chans)
            start = sum(n_channels)
            n_channels.append(len(chans))
        elif tok == "End":
            tk.expect("Site", f"after 'End' in joint {name!r}")
            tk.expect("{", f"after 'End Site' in joint {name!r}")
            tk.expect("OFFSET", f"in End Site of joint {name!r}")
            end_off = (tk.number("End Site OFFSET x"), tk.number("End Site OFFSET y"),
                       tk.number("End Site OFFSET z"))
            tk.expect("}", f"closing End Site of joint {name!r} (opened at line {ln})")
            joints.append(BvhJoint(f"{name}/End Site", index, end_off, (), 0, True, ln))
        elif tok == "}":
            break
        else:
            raise MotionFormatError(
                f"{path}:{ln}: unexpected {tok!r} in joint {name!r}; expected OFFSET, CHANNELS, "
                "JOINT, End Site or '}'")
    if offset is None:
        raise MotionFormatError(f"{path}:{line}: joint {name!r} has no OFFSET")
    joints[index] = BvhJoint(name, parent, offset, channels or (), start, False, line)


_FRAMES_RE = re.compile(r"^\s*Frames\s*:\s*(\S*)\s*$")
_FRAME_TIME_RE = re.compile(r"^\s*Frame\s+Time\s*:\s*(\S*)\s*$")


def read_bvh(path: str | os.PathLike[str]) -> BvhData:
    """Parse a BVH file.

    Args:
        path: The ``.bvh`` file.

    Returns:
        The hierarchy and the channel values of every frame.

    Raises:
        MotionFormatError: If the file is missing or malformed; the message names the file, the
            line number and what is wrong (missing brace, bad channel, bad ``Frames`` count, a
            frame with the wrong number of values, ...).
    """
    p = Path(path)
    src = str(p)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError as e:
        raise MotionFormatError(f"{src}: no such file") from e
    except OSError as e:
        raise MotionFormatError(f"{src}: cannot read: {e}") from e
    lines = text.splitlines()
    first = next((i for i, ln in enumerate(lines) if ln.strip()), None)
    if first is None or lines[first].split()[0] != "HIERARCHY":
        ln = 1 if first is None else first + 1
        raise MotionFormatError(f"{src}:{ln}: expected 'HIERARCHY' at the start of a BVH file")
    motion_ln = next((i for i in range(first + 1, len(lines))
                      if lines[i].split()[:1] == ["MOTION"]), None)
    if motion_ln is None:
        raise MotionFormatError(f"{src}:{len(lines)}: no MOTION section")
    tk = _tokenize_hierarchy(src, lines, first + 1, motion_ln)
    joints: list[BvhJoint] = []
    n_channels: list[int] = []
    while tk.peek() is not None:
        kind, tok, ln = tk.next("ROOT")
        if kind != "ROOT":
            raise MotionFormatError(
                f"{src}:{ln}: expected ROOT, found {tok!r}"
                + (" (unbalanced '}')" if tok == "}" else ""))
        _parse_joint(tk, tok, ln, -1, joints, n_channels)
    if not joints:
        raise MotionFormatError(f"{src}:{motion_ln + 1}: HIERARCHY has no ROOT joint")
    total_channels = sum(n_channels)

    # MOTION header.
    rest = [i for i in range(motion_ln + 1, len(lines)) if lines[i].strip()]
    if not rest:
        raise MotionFormatError(f"{src}:{motion_ln + 1}: MOTION has no 'Frames:' line")
    fl = rest[0]
    m = _FRAMES_RE.match(lines[fl])
    if m is None:
        raise MotionFormatError(
            f"{src}:{fl + 1}: expected 'Frames: <count>', found {lines[fl].strip()!r}")
    if not m.group(1).isdigit():
        raise MotionFormatError(
            f"{src}:{fl + 1}: bad Frames count {m.group(1)!r}; expected an integer >= 1")
    n_frames = int(m.group(1))
    if n_frames < 1:
        raise MotionFormatError(f"{src}:{fl + 1}: bad Frames count 0; expected >= 1")
    if len(rest) < 2:
        raise MotionFormatError(f"{src}:{fl + 1}: missing 'Frame Time:' line after Frames")
    tl = rest[1]
    m = _FRAME_TIME_RE.match(lines[tl])
    if m is None:
        raise MotionFormatError(
            f"{src}:{tl + 1}: expected 'Frame Time: <seconds>', found {lines[tl].strip()!r}")
    try:
        frame_time = float(m.group(1))
    except ValueError as e:
        raise MotionFormatError(
            f"{src}:{tl + 1}: bad Frame Time {m.group(1)!r}; expected seconds > 0") from e
    if not math.isfinite(frame_time) or frame_time <= 0.0:
        raise MotionFormatError(
            f"{src}:{tl + 1}: bad Frame Time {m.group(1)!r}; expected seconds > 0")

    # Frame lines.
    data_idx = rest[2:]
    if len(data_idx) != n_frames:
        if len(data_idx) > n_frames:
            extra = data_idx[n_frames]
            raise MotionFormatError(
                f"{src}:{extra + 1}: more frame lines than 'Frames: {n_frames}' "
                f"(line {fl + 1}) declares ({len(data_idx)} found)")
        raise MotionFormatError(
            f"{src}:{fl + 1}: 'Frames: {n_frames}' but the file has only {len(data_idx)} "
            f"frame lines (ending at line {len(lines)})")
    toks = [lines[i].split() for i in data_idx]
    counts = np.fromiter((len(t) for t in toks), dtype=np.int64, count=len(toks))
    bad = np.flatnonzero(counts != total_channels)
    if bad.size:
        k = int(bad[0])
        raise MotionFormatError(
            f"{src}:{data_idx[k] + 1}: frame {k} has {counts[k]} values, expected "
            f"{total_channels} (one per channel declared in HIERARCHY)")
    try:
        flat = np.array(list(itertools.chain.from_iterable(toks)), dtype=np.float64)
    except ValueError:
        for k, t in enumerate(toks):
            for v in t:
                try:
                    float(v)
                except ValueError as e:
                    raise MotionFormatError(
                        f"{src}:{data_idx[k] + 1}: frame {k} has a non-numeric value {v!r}"
                    ) from e
        raise
    values = flat.reshape(n_frames, total_channels)
    finite = np.isfinite(values).all(axis=1)
    if not finite.all():
        k = int(np.argmin(finite))
        raise MotionFormatError(
            f"{src}:{data_idx[k] + 1}: frame {k} has a NaN or infinite value")
    values.setflags(write=False)
    return BvhData(src, tuple(joints), frame_time, values)


# ---------------------------------------------------------------------------------- naming
@dataclass(frozen=True)
class BvhNaming:
    """A skeleton naming convention: candidate joint names for each keypoint.

    Attributes:
        name: Short name of the convention (``"motionbuilder"``, ``"cmu"``, ...).
        description: Where it is used.
        joints: For each keypoint, joint names to look for, first found wins. Matching ignores
            case and any ``namespace:`` prefix (Mixamo's ``mixamorig:``).
    """

    name: str
    description: str
    joints: dict[str, tuple[str, ...]]


def _sided(left: tuple[str | tuple[str, ...], ...], right: tuple[str | tuple[str, ...], ...],
           **center: tuple[str, ...]) -> dict[str, tuple[str, ...]]:
    """Keypoint -> candidates from per-side (shoulder, elbow, wrist, hip, knee, ankle) names."""
    parts = ("shoulder", "elbow", "wrist", "hip", "knee", "ankle")
    out: dict[str, tuple[str, ...]] = dict(center)
    for i, part in enumerate(parts):
        for side, names in (("l", left[i]), ("r", right[i])):
            out[f"{side}_{part}"] = (names,) if isinstance(names, str) else names
    return {k: out[k] for k in KEYPOINTS}


#: Known namings, in the order ties are broken.
NAMINGS: tuple[BvhNaming, ...] = (
    BvhNaming(
        "motionbuilder",
        "CMU MotionBuilder-friendly release and Mixamo: LeftShoulder is the clavicle, "
        "LeftArm/LeftForeArm/LeftHand are shoulder/elbow/wrist, LeftUpLeg/LeftLeg/LeftFoot are "
        "hip/knee/ankle",
        _sided(("LeftArm", "LeftForeArm", "LeftHand", "LeftUpLeg", "LeftLeg", "LeftFoot"),
               ("RightArm", "RightForeArm", "RightHand", "RightUpLeg", "RightLeg", "RightFoot"),
               pelvis=("Hips",), neck=("Neck",))),
    BvhNaming(
        "cmu",
        "CMU release with LeftCollar and LeftShoulder/LeftElbow/LeftWrist, "
        "LeftHip/LeftKnee/LeftAnkle (LeftShoulder is the shoulder joint)",
        _sided(("LeftShoulder", "LeftElbow", "LeftWrist", "LeftHip", "LeftKnee", "LeftAnkle"),
               ("RightShoulder", "RightElbow", "RightWrist", "RightHip", "RightKnee",
                "RightAnkle"),
               pelvis=("Hips",), neck=("Neck", "LowerNeck"))),
    BvhNaming(
        "poser",
        "Poser/DAZ lowercase: hip, neck, lShldr/lForeArm/lHand, lThigh/lShin/lFoot "
        "(Genesis 3+ ...Bend joints too)",
        _sided((("lShldr", "lShldrBend", "lShoulder"), ("lForeArm", "lForearmBend"), "lHand",
                ("lThigh", "lThighBend"), "lShin", "lFoot"),
               (("rShldr", "rShldrBend", "rShoulder"), ("rForeArm", "rForearmBend"), "rHand",
                ("rThigh", "rThighBend"), "rShin", "rFoot"),
               pelvis=("hip", "hips", "pelvis"), neck=("neck", "neckLower"))),
    BvhNaming(
        "biped",
        "3ds Max Biped: Bip01 Pelvis, Bip01 Neck, Bip01 L UpperArm/Forearm/Hand, "
        "Bip01 L Thigh/Calf/Foot",
        _sided(tuple((f"Bip01 L {p}", f"Bip001 L {p}") for p in
                     ("UpperArm", "Forearm", "Hand", "Thigh", "Calf", "Foot")),
               tuple((f"Bip01 R {p}", f"Bip001 R {p}") for p in
                     ("UpperArm", "Forearm", "Hand", "Thigh", "Calf", "Foot")),
               pelvis=("Bip01 Pelvis", "Bip001 Pelvis", "Bip01", "Bip001"),
               neck=("Bip01 Neck", "Bip001 Neck"))),
    BvhNaming(
        "smpl",
        "SMPL-style: Pelvis, Neck, L_Shoulder/L_Elbow/L_Wrist, L_Hip/L_Knee/L_Ankle",
        _sided((("L_Shoulder", "left_shoulder"), ("L_Elbow", "left_elbow"),
                ("L_Wrist", "left_wrist"), ("L_Hip", "left_hip"), ("L_Knee", "left_knee"),
                ("L_Ankle", "left_ankle")),
               (("R_Shoulder", "right_shoulder"), ("R_Elbow", "right_elbow"),
                ("R_Wrist", "right_wrist"), ("R_Hip", "right_hip"), ("R_Knee", "right_knee"),
                ("R_Ankle", "right_ankle")),
               pelvis=("Pelvis", "Hips"), neck=("Neck",))),
)
_NAMING_BY_NAME = {n.name: n for n in NAMINGS}


def _normalize(name: str) -> str:
    return name.rsplit(":", 1)[-1].strip().lower()


def _resolve(data: BvhData, naming: BvhNaming) -> tuple[dict[str, int], list[str]]:
    """Joint index per found keypoint, and the keypoints not found."""
    index: dict[str, int] = {}
    for i, j in enumerate(data.joints):
        if not j.end_site:
            index.setdefault(_normalize(j.name), i)
    found: dict[str, int] = {}
    missing: list[str] = []
    for kp, candidates in naming.joints.items():
        hit = next((index[_normalize(c)] for c in candidates if _normalize(c) in index), None)
        if hit is None:
            missing.append(kp)
        else:
            found[kp] = hit
    # The pelvis is the root's position when the naming's hips joint has another name.
    if "pelvis" in missing:
        found["pelvis"] = 0
        missing.remove("pelvis")
    return found, missing


def detect_naming(data: BvhData) -> tuple[BvhNaming, dict[str, int], list[str]]:
    """The naming that finds the most keypoints in ``data`` (ties: order of :data:`NAMINGS`).

    Returns:
        The naming, the joint index per found keypoint and the keypoints not found.
    """
    found, missing = _resolve(data, NAMINGS[0])
    best = (NAMINGS[0], found, missing)
    for naming in NAMINGS[1:]:
        found, missing = _resolve(data, naming)
        if len(found) > len(best[1]):
            best = (naming, found, missing)
    return best


def _naming_error(data: BvhData, naming: BvhNaming, missing: list[str]) -> MotionFormatError:
    known = "; ".join(f"{n.name} ({n.description})" for n in NAMINGS)
    tried = ", ".join(f"{k} (tried {'/'.join(naming.joints[k])})" for k in missing)
    names = [j.name for j in data.joints if not j.end_site]
    return MotionFormatError(
        f"{data.path}: unknown BVH skeleton naming: best match {naming.name!r} could not find "
        f"keypoints {tried}. Known namings: {known}. Joints in the file: {names}")


def guess_scale(height_units: float, typical_m: float = _TYPICAL_NECK_TO_ANKLE_M) -> float:
    """Metres per file unit for a skeleton measuring ``height_units`` (see the module docstring).

    Args:
        height_units: Rest-pose neck-to-ankle height in file units.
        typical_m: The height it has in a typical adult [m].

    Returns:
        1.0 (metres), 0.01 (centimetres) or 0.0254 (inches).
    """
    if height_units <= _METRE_MAX_UNITS * typical_m / _TYPICAL_NECK_TO_ANKLE_M:
        return 1.0
    return min((abs(math.log(height_units * s / typical_m)), s) for _, s in _UNIT_CANDIDATES)[1]


def _auto_scale(data: BvhData, found: dict[str, int]) -> float:
    rest = data.rest_positions()
    ankles = [found[k] for k in ("l_ankle", "r_ankle") if k in found]
    if "neck" in found and ankles:
        height = float(np.linalg.norm(rest[found["neck"]] - rest[ankles].mean(axis=0)))
        scale = guess_scale(height)
    else:
        height = float(np.ptp(rest, axis=0).max())
        scale = guess_scale(height, _TYPICAL_EXTENT_M)
    logger.debug("%s: rest height %.3f units -> scale %g m/unit", data.path, height, scale)
    return scale


def load_bvh(path: str | os.PathLike[str], *, scale: float | None = None,
             naming: str | None = None, allow_missing: bool = False) -> Motion:
    """Read a BVH file into a :class:`Motion` of keypoints in world z-up metres.

    Args:
        path: The ``.bvh`` file.
        scale: Metres per file unit; ``None`` guesses it from the skeleton's height (see the
            module docstring).
        naming: Force a naming from :data:`NAMINGS` by name; ``None`` picks the one that finds
            the most keypoints.
        allow_missing: Keep a motion that lacks some keypoints (they are left out of
            ``names``) instead of failing.

    Returns:
        The motion at the file's frame rate.

    Raises:
        MotionFormatError: If the file is malformed (see :func:`read_bvh`), the naming is
            unknown or keypoints are missing (listing the known namings and the keypoints not
            found), or ``scale`` is not finite and > 0.
    """
    data = read_bvh(path)
    if naming is None:
        chosen, found, missing = detect_naming(data)
    else:
        if naming not in _NAMING_BY_NAME:
            raise MotionFormatError(
                f"{data.path}: unknown naming {naming!r}; known: {sorted(_NAMING_BY_NAME)}")
        chosen = _NAMING_BY_NAME[naming]
        found, missing = _resolve(data, chosen)
    if missing and (not allow_missing or not found):
        raise _naming_error(data, chosen, missing)
    if scale is None:
        scale = _auto_scale(data, found)
    elif not (math.isfinite(scale) and scale > 0.0):
        raise MotionFormatError(f"{data.path}: scale {scale} must be finite and > 0 [m/unit]")
    names = tuple(k for k in KEYPOINTS if k in found)
    pos = data.positions()[:, [found[k] for k in names]] * scale
    keypoints = pos[..., list(_PERM)]
    logger.debug("%s: naming %s, %d frames, scale %g", data.path, chosen.name, data.frames, scale)
    return Motion(keypoints, names, data.fps, data.path)
