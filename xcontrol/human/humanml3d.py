"""HumanML3D ``new_joints`` arrays: reading them into xcontrol keypoints.

A HumanML3D ``new_joints/<id>.npy`` file is a float array of shape (T, 22, 3): the 22 SMPL body
joint positions [m] at 20 fps, Y up, with the first frame's root facing +Z and the subject's
left along +X (SMPL "left" is the subject's own left). The keypoints are rotated into xcontrol's
world frame (z up) by the cyclic permutation ``(x, y, z)_world = (z, x, y)_hml``, a proper
rotation, so the first frame faces +x with the left hip at larger y than the right hip.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from xcontrol.errors import MotionFormatError
from xcontrol.human.motion import Motion
from xcontrol.representation.skeleton import KEYPOINTS

logger = logging.getLogger(__name__)

#: HumanML3D's frame rate [1/s].
HUMANML3D_FPS = 20.0
#: SMPL body joints in HumanML3D ``new_joints`` order.
SMPL_JOINTS: tuple[str, ...] = (
    "pelvis", "l_hip", "r_hip", "spine1", "l_knee", "r_knee", "spine2", "l_ankle", "r_ankle",
    "spine3", "l_foot", "r_foot", "neck", "l_collar", "r_collar", "head", "l_shoulder",
    "r_shoulder", "l_elbow", "r_elbow", "l_wrist", "r_wrist",
)
_SMPL_INDEX = {n: i for i, n in enumerate(SMPL_JOINTS)}
#: For each of KEYPOINTS, its SMPL joint index (every keypoint has an SMPL joint of that name).
KEYPOINT_TO_SMPL: tuple[int, ...] = tuple(_SMPL_INDEX[k] for k in KEYPOINTS)
#: HumanML3D (Y up, faces +Z, left +X) -> world (z up, faces +x, left +y).
_PERM = (2, 0, 1)


def humanml3d_to_keypoints(joints: np.ndarray, source: str = "array") -> np.ndarray:
    """Convert HumanML3D joint positions to keypoints in world z-up metres.

    Args:
        joints: SMPL joint positions [m], shape (T, 22, 3) (or (B, T, 22, 3)), Y up.
        source: Name used in error messages.

    Returns:
        Keypoints [m], shape (..., 14, 3), float64, in ``KEYPOINTS`` order, z up.

    Raises:
        MotionFormatError: If the shape is not (..., 22, 3), the dtype is not floating point
            or a value is NaN or infinite.
    """
    arr = np.asarray(joints)
    if arr.ndim < 2 or arr.shape[-2:] != (len(SMPL_JOINTS), 3):
        raise MotionFormatError(
            f"{source}: HumanML3D joints have shape {arr.shape}, expected (T, 22, 3)")
    if not np.issubdtype(arr.dtype, np.floating):
        raise MotionFormatError(
            f"{source}: HumanML3D joints have dtype {arr.dtype}, expected a float type")
    finite = np.isfinite(arr)
    if not finite.all():
        bad = np.argwhere(~finite)[0]
        raise MotionFormatError(
            f"{source}: HumanML3D joints contain NaN or infinite values (first at index "
            f"{tuple(int(i) for i in bad)}, shape {arr.shape})")
    kp = arr[..., list(KEYPOINT_TO_SMPL), :].astype(np.float64)
    return kp[..., list(_PERM)]


def load_humanml3d(path: str | os.PathLike[str], *, fps: float = HUMANML3D_FPS) -> Motion:
    """Read one HumanML3D ``new_joints`` ``.npy`` file.

    Args:
        path: The ``.npy`` file, shape (T, 22, 3) float.
        fps: Frame rate [1/s]; HumanML3D is 20.

    Returns:
        The motion with all 14 keypoints.

    Raises:
        MotionFormatError: If the file is missing or unreadable, or holds an array of the wrong
            shape, dtype or with NaN; the message names the file and the shape found.
    """
    p = Path(path)
    if not p.is_file():
        raise MotionFormatError(f"{p}: no such file")
    try:
        arr = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise MotionFormatError(f"{p}: not a readable .npy array: {e}") from e
    if isinstance(arr, np.lib.npyio.NpzFile):  # .npy suffix on an npz archive
        arr.close()
        raise MotionFormatError(f"{p}: is an npz archive, expected a HumanML3D .npy array")
    if arr.ndim != 3:
        raise MotionFormatError(
            f"{p}: HumanML3D new_joints array has shape {arr.shape}, expected (T, 22, 3)"
            + (" (this looks like new_joint_vecs features, not new_joints)"
               if arr.ndim == 2 and arr.shape[-1] == 263 else ""))
    if arr.shape[0] < 1:
        raise MotionFormatError(f"{p}: HumanML3D array has no frames (shape {arr.shape})")
    keypoints = humanml3d_to_keypoints(arr, str(p))
    return Motion(keypoints, KEYPOINTS, fps, str(p))


def load_humanml3d_folder(path: str | os.PathLike[str], limit: int | None = None, *,
                          fps: float = HUMANML3D_FPS, skip_invalid: bool = False
                          ) -> list[Motion]:
    """Read every ``.npy`` file of a HumanML3D ``new_joints`` folder, in sorted name order.

    Args:
        path: The folder.
        limit: Read at most this many files (the first in sorted order); ``None`` for all.
        fps: Frame rate [1/s].
        skip_invalid: Log and skip files that fail to load (HumanML3D has a few clips with
            NaN) instead of raising.

    Returns:
        The motions, in file name order.

    Raises:
        MotionFormatError: If the folder is missing or has no ``.npy`` file, ``limit`` is
            negative, or (unless ``skip_invalid``) a file is invalid.
    """
    folder = Path(path)
    if not folder.is_dir():
        raise MotionFormatError(f"{folder}: no such folder")
    if limit is not None and limit < 0:
        raise MotionFormatError(f"{folder}: limit {limit} must be >= 0 or None")
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() == ".npy" and p.is_file())
    if not files:
        raise MotionFormatError(f"{folder}: no .npy files (expected HumanML3D new_joints)")
    motions: list[Motion] = []
    for f in files:
        if limit is not None and len(motions) >= limit:
            break
        try:
            motions.append(load_humanml3d(f, fps=fps))
        except MotionFormatError as e:
            if not skip_invalid:
                raise
            logger.warning("skipping %s", e)
    return motions
