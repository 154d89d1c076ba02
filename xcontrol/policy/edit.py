"""Motion editing in the latent space: one target motion composed of segments of several source
motions (paper Section IV-D, Figs. 9 and 10).

    xcontrol edit --target g1 --segment RA=tiago.npz --segment TK=walk.bvh --out g1_edit.npz

Each source, a human motion file (BVH, HumanML3D ``.npy``, xcontrol recording ``.npz``) or a
robot joint trajectory (``.npz`` written by ``xcontrol retarget``/``edit``/``goals run``), is
encoded frame by frame into the latent space (E_h for humans, E_X(E_r) for robots). The composed
latent takes each named segment's 16-D subspace from its source and every other subspace from
the *base* source (``--base FILE``, or the first ``--segment`` source when omitted); the result
is decoded to the target robot. Subspaces a source does not have (a robot source without that
segment, or a human source without its keypoints) are the latent of a neutral standing human.

Timing: sources are resampled onto one uniform grid at ``fps`` (the base source's rate unless
given) by linear interpolation of their latents. With ``length="shortest"`` (default) the result
lasts as long as the shortest source used; with ``length="pad"`` as long as the longest, shorter
sources holding their last frame.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from xcontrol.errors import MotionFormatError, RobotModelError
from xcontrol.model.latent import LatentSpaceModel
from xcontrol.representation.skeleton import SEGMENTS
from xcontrol.retarget.trajectory import FORMAT_TAG as TRAJECTORY_FORMAT
from xcontrol.retarget.trajectory import JointTrajectory
from xcontrol.robots.catalog import load_robot

log = logging.getLogger(__name__)

#: How sources of different lengths are combined.
LENGTH_MODES: tuple[str, ...] = ("shortest", "pad")
#: Frame rate assumed for a one-frame source [Hz].
_SINGLE_FRAME_FPS = 30.0


@dataclass(frozen=True)
class EditSource:
    """One encoded source motion.

    Attributes:
        path: The file (for messages and the result's ``source``).
        kind: ``human`` or the source robot's name.
        t: (T,) frame times [s] from 0.
        z: (T, latent_dim) latents, read-only.
        segments: Segments the source really has (the others are standing-pose latents).
        fps: Its frame rate [Hz].
    """

    path: str
    kind: str
    t: np.ndarray
    z: np.ndarray
    segments: tuple[str, ...]
    fps: float

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def at(self, times: np.ndarray) -> np.ndarray:
        """Latents (N, latent_dim) at ``times`` [s] (linear interpolation; held after the
        end)."""
        if self.t.shape[0] == 1:
            return np.repeat(self.z, len(times), axis=0)
        tc = np.clip(times, 0.0, self.duration_s)
        hi = np.clip(np.searchsorted(self.t, tc, side="right"), 1, self.t.shape[0] - 1)
        lo = hi - 1
        w = ((tc - self.t[lo]) / (self.t[hi] - self.t[lo]))[:, None]
        return (1.0 - w) * self.z[lo] + w * self.z[hi]


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.ascontiguousarray(a)
    a.setflags(write=False)
    return a


def _file_kind(path: Path) -> str:
    """``trajectory`` for a joint trajectory .npz, ``human`` for anything else."""
    if path.suffix.lower() != ".npz":
        return "human"
    try:
        with np.load(path, allow_pickle=False) as data:
            tag = str(data["format"]) if "format" in data.files else ""
    except FileNotFoundError:
        raise MotionFormatError(f"{path}: no such file") from None
    except (OSError, ValueError) as e:
        raise MotionFormatError(f"{path}: cannot read .npz: {e}") from e
    return "trajectory" if tag == TRAJECTORY_FORMAT else "human"


@torch.no_grad()
def load_edit_source(path: str | Path, latent: LatentSpaceModel,
                     need: Sequence[str] = ()) -> EditSource:
    """Read and encode one source.

    Args:
        path: Human motion file or robot joint trajectory ``.npz``.
        latent: The latent space.
        need: Segments that will be taken from this source: it must really have them.

    Returns:
        The :class:`EditSource`.

    Raises:
        MotionFormatError: Unreadable file, a robot the latent space lacks, joint names that do
            not match the robot's profile, or a needed segment the source does not have.
    """
    path = Path(path)
    need = tuple(need)
    if _file_kind(path) == "trajectory":
        traj = JointTrajectory.load(path)
        if traj.robot not in latent.robot_names:
            raise MotionFormatError(f"{path}: source robot {traj.robot!r} is not in the latent "
                                    f"checkpoint; it has {', '.join(latent.robot_names)}")
        robot = load_robot(traj.robot)
        if tuple(traj.joint_names) != robot.joint_names:
            raise MotionFormatError(f"{path}: joint names do not match robot {traj.robot}'s "
                                    f"profile ({', '.join(robot.joint_names)})")
        lacking = [s for s in need if s not in robot.segment_names]
        if lacking:
            raise MotionFormatError(f"{path}: robot {traj.robot} has no segment(s) "
                                    f"{', '.join(lacking)}; it has "
                                    f"{', '.join(robot.segment_names)}")
        from xcontrol.retarget.latent import neutral_latent

        # The segments the robot lacks take a standing human's latent.
        z = latent.encode_robot(traj.robot, torch.as_tensor(traj.q, dtype=torch.float32))
        z = latent.fill_absent(traj.robot, z, neutral_latent(latent)).double().numpy()
        t = traj.t - traj.t[0]
        fps = (traj.frames - 1) / t[-1] if traj.frames > 1 else _SINGLE_FRAME_FPS
        return EditSource(str(path), traj.robot, _readonly(t), _readonly(z),
                          robot.segment_names, float(fps))
    from xcontrol.human.io import load_motion
    from xcontrol.retarget.latent import human_motion_features

    motion = load_motion(path)
    flat, feats = human_motion_features(motion.keypoints, motion.names, need, str(path))
    bad = ~torch.isfinite(flat).all(dim=1)
    if bool(bad.any()):
        frames = torch.nonzero(bad)[:5, 0].tolist()
        raise MotionFormatError(f"{path}: keypoints missing (NaN) in {int(bad.sum())} frame(s), "
                                f"first {frames}; fill or cut them before editing")
    z = latent.encode_human(flat).double().numpy()
    t = motion.timestamps - motion.timestamps[0]
    present = tuple(s for s in SEGMENTS if s in feats)
    return EditSource(str(path), "human", _readonly(t), _readonly(z), present, motion.fps)


def compose_latent(latent: LatentSpaceModel, target: str, parts: Mapping[str, EditSource],
                   base: EditSource, *, length: str = "shortest", fps: float | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The composed latent trajectory of an edit (see :func:`compose_motion`).

    Returns:
        ``(times (N,) [s], z (N, latent_dim))``.

    Raises:
        MotionFormatError: A segment the target (or its source) lacks, a bad length mode or
            rate, or a coupled latent space.
        RobotModelError: The latent space has no embedding for the target.
    """
    if latent.coupled:
        raise MotionFormatError("motion editing needs the decoupled latent space (the coupled "
                                "variant has no segment subspaces)")
    if length not in LENGTH_MODES:
        raise MotionFormatError(f"unknown length mode {length!r}; valid: "
                                f"{', '.join(LENGTH_MODES)}")
    if target not in latent.robot_names:
        raise RobotModelError(f"target robot {target!r} is not in the latent checkpoint; it has "
                              f"{', '.join(latent.robot_names)}")
    robot = load_robot(target)
    if not parts:
        raise MotionFormatError("compose_motion needs at least one segment source")
    for seg, src in parts.items():
        if seg not in SEGMENTS:
            raise MotionFormatError(f"unknown segment {seg!r}; valid: {', '.join(SEGMENTS)}")
        if seg not in robot.segment_names:
            raise MotionFormatError(f"target {target} has no segment {seg}; it has "
                                    f"{', '.join(robot.segment_names)}")
        if seg not in src.segments:
            raise MotionFormatError(f"{src.path} has no {seg} motion (it has "
                                    f"{', '.join(src.segments) or 'none'})")
    from_base = [s for s in robot.segment_names if s not in parts]
    for s in from_base:
        if s not in base.segments:
            log.warning("base %s has no %s motion; %s stays in the standing pose", base.path,
                        s, s)
    used = list(parts.values()) + ([base] if from_base else [])
    rate = float(fps) if fps is not None else base.fps
    if not (math.isfinite(rate) and rate > 0):
        raise MotionFormatError(f"output fps must be finite and > 0 [Hz], got {fps}")
    durations = [s.duration_s for s in used]
    total = min(durations) if length == "shortest" else max(durations)
    times = np.arange(int(math.floor(total * rate + 1e-9)) + 1, dtype=np.float64) / rate
    z = base.at(times)
    for seg, src in parts.items():
        sl = latent.segment_slice(seg)
        z[:, sl] = src.at(times)[:, sl]
    return times, z


def compose_motion(latent: LatentSpaceModel, target: str, parts: Mapping[str, EditSource],
                   base: EditSource, *, length: str = "shortest",
                   fps: float | None = None) -> JointTrajectory:
    """Compose and decode one target motion.

    Args:
        latent: The latent space (decoupled).
        target: Target robot name (in the latent checkpoint).
        parts: Segment (``LA``, ``RA``, ``TK``, ``LL``, ``RL``) -> the source it comes from.
        base: The source of every other segment.
        length: ``shortest`` or ``pad`` (module docstring).
        fps: Output frame rate [Hz]; the base source's when omitted.

    Returns:
        The target's :class:`JointTrajectory` (method ``edit``).

    Raises:
        MotionFormatError: A segment the target (or its source) lacks, a bad length mode or
            rate, or a coupled latent space.
        RobotModelError: The latent space has no embedding for the target.
    """
    times, z = compose_latent(latent, target, parts, base, length=length, fps=fps)
    robot = load_robot(target)
    with torch.no_grad():
        q = latent.decode_robot(target, torch.as_tensor(z, dtype=torch.float32)).double().numpy()
    desc = ", ".join(f"{s}={src.path}" for s, src in parts.items())
    if any(s not in parts for s in robot.segment_names):
        desc += f", base={base.path}"
    return JointTrajectory(robot=target, joint_names=robot.joint_names, t=times, q=q,
                           source=f"edit: {desc} ({length})", method="edit")


def parse_segment_specs(specs: Sequence[str]) -> dict[str, Path]:
    """``["RA=a.bvh", "TK=b.npz"]`` -> ``{"RA": Path("a.bvh"), "TK": Path("b.npz")}``.

    Raises:
        MotionFormatError: A spec without ``=``, an unknown or repeated segment.
    """
    out: dict[str, Path] = {}
    for spec in specs:
        seg, sep, file = spec.partition("=")
        seg = seg.strip().upper()
        if not sep or not file:
            raise MotionFormatError(f"--segment {spec!r}: expected SEGMENT=FILE, e.g. RA=a.bvh")
        if seg not in SEGMENTS:
            raise MotionFormatError(f"--segment {spec!r}: unknown segment {seg!r}; valid: "
                                    f"{', '.join(SEGMENTS)}")
        if seg in out:
            raise MotionFormatError(f"--segment {seg} given twice")
        out[seg] = Path(file)
    return out


def edit_files(latent: LatentSpaceModel, target: str, segments: Mapping[str, Path],
               base: Path | None = None, *, length: str = "shortest",
               fps: float | None = None) -> JointTrajectory:
    """Load the files of an edit and compose it (what ``xcontrol edit`` runs).

    Args:
        latent: The latent space.
        target: Target robot.
        segments: Segment -> source file.
        base: Source of the other segments (default: the first segment's file).
        length: ``shortest`` or ``pad``.
        fps: Output rate [Hz] (default: the base source's).

    Returns:
        The composed trajectory.
    """
    if not segments:
        raise MotionFormatError("edit needs at least one --segment SEG=FILE")
    need: dict[Path, list[str]] = {}
    for seg, file in segments.items():
        need.setdefault(Path(file), []).append(seg)
    base_path = Path(base) if base is not None else Path(next(iter(segments.values())))
    need.setdefault(base_path, [])
    loaded = {p: load_edit_source(p, latent, segs) for p, segs in need.items()}
    parts = {seg: loaded[Path(file)] for seg, file in segments.items()}
    return compose_motion(latent, target, parts, loaded[base_path], length=length, fps=fps)
