"""``xcontrol eval retarget``: the paper's Table I metrics per source/target pair.

For a human source, each motion's keypoints give the reference features; for a robot source,
the source motion is the latent retargeting of the human clip to that robot (as in the paper),
and its FK gives the reference. A robot source enters the latent space through its embedding
E_r (``via="embedding"``, the paper) or through its FK keypoints and E_h (``via="keypoints"``,
the retarget node's mirroring path when an alignment connects the two robots). The target's
joints (latent model or IK baseline) go through FK and the metrics compare the two feature sets
over the segments both have: RS (Eq. 1), mean limb angle [deg], NDS [arm lengths], NVS [arm
lengths/s at the motion's frame rate] and the retargeting time per frame [ms].
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from xcontrol.errors import XControlError
from xcontrol.human.motion import Motion
from xcontrol.representation import metrics
from xcontrol.representation.features import SegmentFeatures
from xcontrol.retarget import METHODS, ROBOT_PATHS
from xcontrol.retarget.consistency import follow_sequence
from xcontrol.retarget.ik import IKRetargeter, method_omega
from xcontrol.retarget.latent import LatentRetargeter, human_motion_features
from xcontrol.robots.catalog import load_robot


@dataclass
class RetargetRow:
    motion: str
    source: str
    target: str
    method: str
    frames: int
    fps: float
    segments: tuple[str, ...]
    via: str    # into the latent space: "human", a robot source's ROBOT_PATHS entry; IK: ""
    rs: float
    limb_deg: float
    nds: float
    nvs: float
    ms_per_frame: float

    def to_dict(self) -> dict:
        d = asdict(self)
        d["segments"] = list(self.segments)
        for k in ("rs", "limb_deg", "nds", "nvs", "ms_per_frame"):
            d[k] = round(float(d[k]), 5)
        return d


def _robot_features(name: str, q: np.ndarray) -> dict[str, SegmentFeatures]:
    model = load_robot(name, dtype=torch.float64)
    with torch.no_grad():
        return model.features(torch.as_tensor(q, dtype=torch.float64))


def _subset(feats: dict[str, SegmentFeatures], segments) -> dict[str, SegmentFeatures]:
    return {s: f for s, f in feats.items() if s in segments}


def evaluate_pair(motion: Motion, source: str, target: str, method: str,
                  latent: LatentRetargeter | None, ik_iters: int = 20,
                  segments: tuple[str, ...] | None = None, ik_omega: float | None = None,
                  via: str = "embedding") -> RetargetRow:
    """One row of the table: ``motion`` from ``source`` (``human`` or a robot) to ``target``.

    The target's whole pose is retargeted (and, for IK, solved) over every segment both have;
    ``segments`` (default: all of those) picks the segments the metrics average over;
    ``ik_omega`` is the weight of the EE term in the IK objective (default:
    :func:`~xcontrol.retarget.ik.method_omega`); ``via`` is how a robot source enters the
    latent space (:data:`~xcontrol.retarget.ROBOT_PATHS`).

    Raises:
        XControlError: A requested segment is not shared by source and target, or an unknown
            ``via``.
    """
    if via not in ROBOT_PATHS:
        raise XControlError(f"unknown robot source path {via!r}; use {', '.join(ROBOT_PATHS)}")
    tgt = load_robot(target, dtype=torch.float64)
    if source == "human":
        flat, ref = human_motion_features(motion.keypoints, motion.names, tgt.segment_names,
                                          motion.source)
        src_q = None
    else:
        if latent is None:
            raise XControlError("a robot source needs a latent checkpoint for its source motion")
        src_model = load_robot(source, dtype=torch.float64)
        flat, _ = human_motion_features(motion.keypoints, motion.names, src_model.segment_names,
                                        motion.source)
        src_q = latent.human_to(flat, [source])[source]
        ref = _robot_features(source, src_q)
    ref = _subset(ref, tgt.segment_names)
    if not ref:
        raise XControlError(f"{source} and {target} share no segment")
    scored = tuple(ref) if segments is None else tuple(segments)
    unknown = [s for s in scored if s not in ref]
    if unknown:
        raise XControlError(f"--segments: {source} and {target} do not share segment(s) "
                            f"{', '.join(unknown)}; they share {', '.join(ref)}")
    frames = motion.frames
    omega = method_omega(method) if ik_omega is None else ik_omega
    t0 = time.perf_counter()
    if method not in METHODS:
        raise XControlError(f"unknown method {method!r}; use {', '.join(METHODS)}")
    if method in ("latent", "latent+ik", "latent+consistency"):
        if latent is None:
            raise XControlError(f"method {method} needs a checkpoint")
        # Per-frame calls, as the real-time path runs them.
        q = np.empty((frames, tgt.dof))
        for i in range(frames):
            if src_q is None:
                q[i] = latent.human_to(flat[i:i + 1], [target])[target][0]
            else:
                q[i] = latent.robot_to(source, src_q[i:i + 1], [target], via=via)[target][0]
        if method == "latent+ik":
            q = IKRetargeter(tgt, omega=omega, iters=ik_iters).solve_sequence(ref, seeds=q)
        elif method == "latent+consistency":
            q = follow_sequence(tgt, q, motion.fps)
    else:
        q = IKRetargeter(tgt, omega=omega, iters=ik_iters).solve_sequence(ref)
    elapsed = time.perf_counter() - t0
    out = _subset(_robot_features(target, q), scored)
    ref = _subset(ref, scored)
    return RetargetRow(
        motion=motion.source, source=source, target=target, method=method, frames=frames,
        fps=motion.fps, segments=scored,
        via="" if method == "ik" else "human" if source == "human" else via,
        rs=metrics.rs(ref, out), limb_deg=metrics.limb_angle_deg(ref, out),
        nds=metrics.nds(ref, out), nvs=metrics.nvs(ref, out, motion.fps),
        ms_per_frame=1e3 * elapsed / frames)


def aggregate(rows: list[RetargetRow]) -> list[dict]:
    """Frame-weighted mean of the rows of each (source, target, method, segments) over the
    motions."""
    groups: dict[tuple[str, str, str, tuple[str, ...], str], list[RetargetRow]] = {}
    for r in rows:
        groups.setdefault((r.source, r.target, r.method, r.segments, r.via), []).append(r)
    out = []
    for (source, target, method, segments, via), rs in groups.items():
        w = np.array([r.frames for r in rs], dtype=np.float64)
        avg = {k: float(np.average([getattr(r, k) for r in rs], weights=w))
               for k in ("rs", "limb_deg", "nds", "nvs", "ms_per_frame")}
        out.append({"source": source, "target": target, "method": method,
                    "segments": list(segments), "via": via, "motions": [r.motion for r in rs],
                    "frames": int(w.sum()),
                    **{k: round(v, 5) for k, v in avg.items()}})
    return out


def format_table(results: list[dict]) -> str:
    """Table I layout: one line per (source, target, method); a robot source's method is
    marked ``/kp`` when it entered through its keypoints."""
    head = (f"{'source':<12} {'target':<12} {'method':<9} {'segments':<14} {'frames':>6} "
            f"{'RS':>8} "
            f"{'limb deg':>9} {'NDS':>8} {'NVS (1/s)':>10} {'ms/frame':>9}")
    lines = [head, "-" * len(head)]
    for r in results:
        segs = "+".join(r["segments"])
        method = r["method"] + ("/kp" if r.get("via") == "keypoints" else "")
        lines.append(f"{r['source']:<12} {r['target']:<12} {method:<9} {segs:<14} "
                     f"{r['frames']:>6} "
                     f"{r['rs']:>8.4f} {r['limb_deg']:>9.3f} {r['nds']:>8.4f} "
                     f"{r['nvs']:>10.4f} {r['ms_per_frame']:>9.3f}")
    return "\n".join(lines)
