"""Synthetic human poses and reaching motions: a seeded, vectorised skeleton generator.

The generator feeds training with thousands of poses per step, so everything here works on
batches with numpy and no Python loop over samples.

The skeleton (all in the body frame: pelvis at the origin, x forward, y left, z up):

* Per-subject lengths (:data:`LENGTH_NAMES`, metres, uniform within anthropometric ranges and
  correlated through a shared stature factor): upper arm 0.26-0.34, forearm (elbow to wrist)
  0.22-0.30, thigh 0.38-0.48, shin 0.36-0.46, half shoulder width 0.15-0.21, half hip width
  0.075-0.125, trunk (pelvis to neck) 0.45-0.60, shoulder drop below the neck 0-0.06 and hip
  drop below the pelvis keypoint 0-0.10 (0 is MediaPipe's mid-hip pelvis, ~0.08 SMPL's root).
* Joint angles (:data:`ANGLE_NAMES`, radians; ranges in :data:`ANGLE_LOWER`/:data:`ANGLE_UPPER`,
  normal ranges of motion): the trunk rotates about the pelvis by ``Rz(twist) Ry(flexion)
  Rx(-lateral_bend)`` (flexion bends forward, lateral bend and twist are positive to the left).
  A shoulder is ``Ry(-flexion) Rx(abduction) Rz(-internal_rotation)`` applied to an arm hanging
  straight down in the trunk frame; the elbow flexes about the upper arm's lateral axis
  (``Ry(-flexion)``, 0 = straight, forearm swinging forward). A hip is the same with the leg
  hanging down; the knee flexes backwards (``Ry(+flexion)``). Right limbs are the mirror images
  of left limbs (reflection y -> -y), so the same angles give a symmetric pose.

Sampled poses are rejected and redrawn (vectorised, up to 20 rounds) while an elbow or wrist
lies inside the trunk (within 9 cm of the pelvis-neck segment).

Reaching motions interpolate from a start pose to a random target pose (standing ranges for
the trunk and legs, :data:`REACH_LOWER`/:data:`REACH_UPPER`) with the minimum-jerk profile
``s = 10 tau^3 - 15 tau^4 + 6 tau^5``: every joint follows ``s``; then the wrists are pulled
onto the straight line between their start and target positions by 8 damped Gauss-Newton
(Levenberg-Marquardt) steps on the arm angles, clamped to the joint ranges, each frame starting
from the interpolated angles. An arm keeps that straight-line path only when the IK tracks the
line within 1 mm in every frame and its joints never step more than twice as fast as the plain
interpolation (plus 0.02 rad), which rules out elbow-swivel flips between frames; otherwise the
arm keeps the joint interpolation (about 60 % of random reaches, mostly where the line would
cross a joint limit). Both ends are exact either way (``s`` = 0 or 1 needs no correction), so
every reach ends on its target.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from xcontrol.errors import MotionFormatError
from xcontrol.human.motion import Motion
from xcontrol.representation.skeleton import KEYPOINTS

#: Peak wrist speed of the generated reaching motions by default [m/s]: an engineering choice,
#: a deliberate reach that the shipped robots follow within their velocity limits.
DEFAULT_MAX_WRIST_SPEED = 0.5
#: Passes that lengthen over-fast moves (each is exact unless a reach's path choice changes).
_SPEED_PASSES = 4
#: Keypoint rows of the (left, right) wrists and shoulders.
_WRISTS = [KEYPOINTS.index("l_wrist"), KEYPOINTS.index("r_wrist")]
_SHOULDERS = [KEYPOINTS.index("l_shoulder"), KEYPOINTS.index("r_shoulder")]

logger = logging.getLogger(__name__)

#: Joint angle names, the columns of an (n, 19) angle array [rad].
ANGLE_NAMES: tuple[str, ...] = (
    "trunk_flexion", "trunk_lateral_bend", "trunk_twist",
    "l_shoulder_flexion", "l_shoulder_abduction", "l_shoulder_rotation", "l_elbow_flexion",
    "r_shoulder_flexion", "r_shoulder_abduction", "r_shoulder_rotation", "r_elbow_flexion",
    "l_hip_flexion", "l_hip_abduction", "l_hip_rotation", "l_knee_flexion",
    "r_hip_flexion", "r_hip_abduction", "r_hip_rotation", "r_knee_flexion",
)
_ANGLE_INDEX = {n: i for i, n in enumerate(ANGLE_NAMES)}

# Ranges in degrees: (lower, upper). Rotations are internal-positive. Trunk, shoulder, elbow,
# hip and knee from normal active ranges of motion (AAOS/Norkin-White style tables), with the
# shoulder adduction range widened for cross-body reaches (poses with an arm through the trunk
# are rejected by sample_poses).
_RANGES_DEG: dict[str, tuple[float, float]] = {
    "trunk_flexion": (-25.0, 75.0),
    "trunk_lateral_bend": (-30.0, 30.0),
    "trunk_twist": (-40.0, 40.0),
    "shoulder_flexion": (-50.0, 170.0),
    "shoulder_abduction": (-40.0, 160.0),
    "shoulder_rotation": (-90.0, 70.0),
    "elbow_flexion": (0.0, 150.0),
    "hip_flexion": (-20.0, 120.0),
    "hip_abduction": (-20.0, 45.0),
    "hip_rotation": (-40.0, 40.0),
    "knee_flexion": (0.0, 140.0),
}
# Narrower trunk and leg ranges for standing reaches; arms keep their full range.
_REACH_RANGES_DEG: dict[str, tuple[float, float]] = {
    **_RANGES_DEG,
    "trunk_flexion": (-10.0, 45.0),
    "trunk_lateral_bend": (-15.0, 15.0),
    "trunk_twist": (-30.0, 30.0),
    "hip_flexion": (-10.0, 25.0),
    "hip_abduction": (-5.0, 15.0),
    "hip_rotation": (-15.0, 15.0),
    "knee_flexion": (0.0, 30.0),
}


def _range_arrays(table: dict[str, tuple[float, float]]) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = [], []
    for name in ANGLE_NAMES:
        key = name if name.startswith("trunk") else name[2:]
        lo.append(math.radians(table[key][0]))
        hi.append(math.radians(table[key][1]))
    a, b = np.array(lo), np.array(hi)
    a.setflags(write=False)
    b.setflags(write=False)
    return a, b


#: Lower and upper joint angle limits [rad], shape (19,).
ANGLE_LOWER, ANGLE_UPPER = _range_arrays(_RANGES_DEG)
#: Joint angle ranges [rad] used for the start and target poses of reaches, shape (19,).
REACH_LOWER, REACH_UPPER = _range_arrays(_REACH_RANGES_DEG)

#: Per-subject length names, the columns of an (n, 9) length array [m].
LENGTH_NAMES: tuple[str, ...] = (
    "upper_arm", "forearm", "thigh", "shin", "shoulder_half_width", "hip_half_width", "trunk",
    "shoulder_drop", "hip_drop",
)
_LENGTH_RANGES_M: dict[str, tuple[float, float]] = {
    "upper_arm": (0.26, 0.34),
    "forearm": (0.22, 0.30),
    "thigh": (0.38, 0.48),
    "shin": (0.36, 0.46),
    "shoulder_half_width": (0.15, 0.21),
    "hip_half_width": (0.075, 0.125),
    "trunk": (0.45, 0.60),
    "shoulder_drop": (0.0, 0.06),
    "hip_drop": (0.0, 0.10),
}
#: Lower and upper length limits [m], shape (9,).
LENGTH_LOWER = np.array([_LENGTH_RANGES_M[n][0] for n in LENGTH_NAMES])
LENGTH_UPPER = np.array([_LENGTH_RANGES_M[n][1] for n in LENGTH_NAMES])
LENGTH_LOWER.setflags(write=False)
LENGTH_UPPER.setflags(write=False)
# Lengths that scale with stature (the drops are sampled independently).
_STATURE = np.array([n not in ("shoulder_drop", "hip_drop") for n in LENGTH_NAMES])
_STATURE_WEIGHT = 0.7

#: Elbows and wrists closer than this to the pelvis-neck segment are inside the trunk [m].
_TRUNK_RADIUS_M = 0.09
_MAX_REJECTION_ROUNDS = 20
#: Ankle height above the floor when standing [m], for placing motions in the world.
_ANKLE_HEIGHT_M = 0.08
_IK_STEPS = 8
#: An arm keeps its straight-line path when the IK tracks it this closely in every frame [m]...
_IK_TOLERANCE_M = 1e-3
#: ... and its joints never step faster than this factor times the joint interpolation's
#: fastest step, plus a margin [rad] (the IK can flip to another elbow swivel between frames).
_IK_SMOOTH_FACTOR = 2.0
_IK_SMOOTH_MARGIN_RAD = 0.02
_IK_DAMPING_M = 0.02
_IK_MAX_STEP_RAD = 0.5

_KP = {k: i for i, k in enumerate(KEYPOINTS)}
_L_ARM = slice(3, 7)
_R_ARM = slice(7, 11)
_MIRROR = np.array([1.0, -1.0, 1.0])


# ---------------------------------------------------------------------------------- kinematics
def _rot(axis: int, angle: np.ndarray) -> np.ndarray:
    """Rotation matrices about a coordinate axis: shape angle.shape + (3, 3), angle [rad]."""
    c, s = np.cos(angle), np.sin(angle)
    r = np.zeros(np.shape(angle) + (3, 3))
    a, b = [(1, 2), (2, 0), (0, 1)][axis]
    r[..., axis, axis] = 1.0
    r[..., a, a] = c
    r[..., a, b] = -s
    r[..., b, a] = s
    r[..., b, b] = c
    return r


def _limb_frame(q: np.ndarray, derivatives: bool = True) -> tuple[np.ndarray, ...]:
    """Columns 0 and 2 of ``Ry(-q0) Rx(q1) Rz(-q2)`` and their derivatives by q0, q1, q2.

    Args:
        q: Limb angles [rad], shape (..., >=3) (flexion, abduction, internal rotation).
        derivatives: Also compute the derivatives.

    Returns:
        ``(c0, c2)`` columns (..., 3), then with ``derivatives`` ``(dc0, dc2)`` of shape
        (..., 3, 3) whose last axis is the angle.
    """
    sa, ca = -np.sin(q[..., 0]), np.cos(q[..., 0])  # alpha = -q0
    sb, cb = np.sin(q[..., 1]), np.cos(q[..., 1])   # beta = q1
    sg, cg = -np.sin(q[..., 2]), np.cos(q[..., 2])  # gamma = -q2
    c2 = np.stack([sa * cb, -sb, ca * cb], axis=-1)
    c0 = np.stack([ca * cg + sa * sb * sg, cb * sg, -sa * cg + ca * sb * sg], axis=-1)
    if not derivatives:
        return c0, c2
    z = np.zeros_like(sa)
    # d/dalpha, d/dbeta, d/dgamma, then the chain rule signs (-1, +1, -1).
    dc2 = np.stack([-np.stack([ca * cb, z, -sa * cb], axis=-1),
                    np.stack([-sa * sb, -cb, -ca * sb], axis=-1),
                    np.zeros(c2.shape)], axis=-1)
    dc0 = np.stack([-np.stack([-sa * cg + ca * sb * sg, z, -ca * cg - sa * sb * sg], axis=-1),
                    np.stack([sa * cb * sg, -sb * sg, ca * cb * sg], axis=-1),
                    -np.stack([-ca * sg + sa * sb * cg, cb * cg, sa * sg + ca * sb * cg],
                              axis=-1)], axis=-1)
    return c0, c2, dc0, dc2


def _limb_soa(q0: np.ndarray, q1: np.ndarray, q2: np.ndarray, q3: np.ndarray,
              l1: np.ndarray, l2: np.ndarray, bend_sign: float) -> tuple[np.ndarray, ...]:
    """Middle and end points of a two-link limb hanging down from the origin (left-side form),
    one coordinate array (N,) at a time: ``(mx, my, mz, ex, ey, ez)``.

    ``Ry(-q0) Rx(q1) Rz(-q2)`` orients the first link, ``Ry(bend_sign * q3)`` the second
    relative to it.
    """
    sa, ca = -np.sin(q0), np.cos(q0)
    sb, cb = np.sin(q1), np.cos(q1)
    sg, cg = -np.sin(q2), np.cos(q2)
    c2x, c2y, c2z = sa * cb, -sb, ca * cb
    sbsg = sb * sg
    c0x, c0y, c0z = ca * cg + sa * sbsg, cb * sg, ca * sbsg - sa * cg
    th = bend_sign * q3
    st, ct = np.sin(th), np.cos(th)
    mx, my, mz = -l1 * c2x, -l1 * c2y, -l1 * c2z
    return (mx, my, mz, mx - l2 * (st * c0x + ct * c2x), my - l2 * (st * c0y + ct * c2y),
            mz - l2 * (st * c0z + ct * c2z))


def _arm_end_and_jacobian(q: np.ndarray, l1: np.ndarray, l2: np.ndarray
                          ) -> tuple[np.ndarray, np.ndarray]:
    """Arm-local wrist (left-side form, elbow ``Ry(-q3)``) and its Jacobian by the 4 angles.

    Returns the wrist (..., 3) and the Jacobian (..., 3, 4).
    """
    c0, c2, dc0, dc2 = _limb_frame(q)
    th = -q[..., 3]
    st, ct = np.sin(th)[..., None], np.cos(th)[..., None]
    a, b = l1[..., None], l2[..., None]
    end = -a * c2 - b * (st * c0 + ct * c2)
    jac = np.empty(q.shape[:-1] + (3, 4))
    jac[..., :3] = -a[..., None] * dc2 - b[..., None] * (st[..., None] * dc0 + ct[..., None] * dc2)
    jac[..., 3] = b * (ct * c0 - st * c2)  # d/dq3 = -d/dtheta
    return end, jac


def _trunk_rotation(angles: np.ndarray) -> np.ndarray:
    """``Rz(twist) Ry(flexion) Rx(-lateral_bend)``, shape (..., 3, 3)."""
    sf, cf = np.sin(angles[..., 0]), np.cos(angles[..., 0])
    sb, cb = -np.sin(angles[..., 1]), np.cos(angles[..., 1])
    st, ct = np.sin(angles[..., 2]), np.cos(angles[..., 2])
    r = np.empty(angles.shape[:-1] + (3, 3))
    r[..., 0, 0] = ct * cf
    r[..., 0, 1] = ct * sf * sb - st * cb
    r[..., 0, 2] = ct * sf * cb + st * sb
    r[..., 1, 0] = st * cf
    r[..., 1, 1] = st * sf * sb + ct * cb
    r[..., 1, 2] = st * sf * cb - ct * sb
    r[..., 2, 0] = -sf
    r[..., 2, 1] = cf * sb
    r[..., 2, 2] = cf * cb
    return r


_SIDES = np.array([[1.0, 1.0, 1.0], _MIRROR])  # left as is, right mirrored


def _arm_frame(angles: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, ...]:
    """Trunk rotation (..., 3, 3), neck (..., 3) and shoulder offsets in the trunk frame
    (..., 2, 3), left then right."""
    rt = _trunk_rotation(angles)
    neck = lengths[..., 6, None] * rt[..., :, 2]
    sw, drop = lengths[..., 4], lengths[..., 7]
    off = np.stack([np.zeros_like(sw), sw, -drop], axis=-1)[..., None, :] * _SIDES
    return rt, neck, off


_WRISTS = [KEYPOINTS.index("l_wrist"), KEYPOINTS.index("r_wrist")]


def _wrists(angles: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Left and right wrist positions in the body frame [m], shape (..., 2, 3)."""
    return forward_kinematics(angles, lengths)[..., _WRISTS, :]


def forward_kinematics(angles: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Keypoints of skeletons with given joint angles and lengths, in the body frame.

    Args:
        angles: Joint angles [rad], shape (..., 19), columns :data:`ANGLE_NAMES`.
        lengths: Subject lengths [m], shape (..., 9) broadcastable to ``angles``' batch shape,
            columns :data:`LENGTH_NAMES`.

    Returns:
        Keypoints [m], shape (..., 14, 3) in ``KEYPOINTS`` order; pelvis at the origin, facing
        +x, left +y, z up.

    Raises:
        MotionFormatError: If the last dimensions are not 19 and 9.
    """
    angles = np.asarray(angles, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.float64)
    if angles.shape[-1:] != (len(ANGLE_NAMES),) or lengths.shape[-1:] != (len(LENGTH_NAMES),):
        raise MotionFormatError(
            f"synthetic skeleton: angles shape {angles.shape} and lengths shape {lengths.shape}, "
            f"expected (..., {len(ANGLE_NAMES)}) and (..., {len(LENGTH_NAMES)})")
    batch = np.broadcast_shapes(angles.shape[:-1], lengths.shape[:-1])
    a = np.ascontiguousarray(
        np.broadcast_to(angles, batch + angles.shape[-1:]).reshape(-1, len(ANGLE_NAMES)).T)
    ln = np.ascontiguousarray(
        np.broadcast_to(lengths, batch + lengths.shape[-1:]).reshape(-1, len(LENGTH_NAMES)).T)
    n = a.shape[1]
    # Struct-of-arrays: every coordinate is an (N,) array, which keeps numpy's per-call
    # overhead low for small matrices (4096 poses in a few ms).
    out = np.empty((len(KEYPOINTS), 3, n))
    sf, cf = np.sin(a[0]), np.cos(a[0])
    sb, cb = -np.sin(a[1]), np.cos(a[1])
    st, ct = np.sin(a[2]), np.cos(a[2])
    sfsb, sfcb = sf * sb, sf * cb
    r = ((ct * cf, ct * sfsb - st * cb, ct * sfcb + st * sb),
         (st * cf, st * sfsb + ct * cb, st * sfcb - ct * sb),
         (-sf, cf * sb, cf * cb))
    neck = (ln[6] * r[0][2], ln[6] * r[1][2], ln[6] * r[2][2])
    out[_KP["pelvis"]] = 0.0
    out[_KP["neck"]] = neck
    for side, sign, c in (("l", 1.0, 3), ("r", -1.0, 7)):
        oy, oz = sign * ln[4], -ln[7]
        mx, my, mz, ex, ey, ez = _limb_soa(a[c], a[c + 1], a[c + 2], a[c + 3], ln[0], ln[1],
                                           -1.0)
        for name, (px, py, pz) in ((f"{side}_shoulder", (0.0, oy, oz)),
                                   (f"{side}_elbow", (mx, oy + sign * my, oz + mz)),
                                   (f"{side}_wrist", (ex, oy + sign * ey, oz + ez))):
            k = _KP[name]
            for i in range(3):
                out[k, i] = neck[i] + r[i][0] * px + r[i][1] * py + r[i][2] * pz
        c += 8
        hy, hz = sign * ln[5], -ln[8]
        mx, my, mz, ex, ey, ez = _limb_soa(a[c], a[c + 1], a[c + 2], a[c + 3], ln[2], ln[3],
                                           1.0)
        for name, pts in ((f"{side}_hip", (0.0, hy, hz)),
                          (f"{side}_knee", (mx, hy + sign * my, hz + mz)),
                          (f"{side}_ankle", (ex, hy + sign * ey, hz + ez))):
            for i in range(3):
                out[_KP[name], i] = pts[i]
    return np.ascontiguousarray(out.transpose(2, 0, 1)).reshape(batch + (len(KEYPOINTS), 3))


def _inside_trunk(kp: np.ndarray) -> np.ndarray:
    """Whether an elbow or wrist lies within the trunk capsule, shape (...,)."""
    a = kp[..., _KP["pelvis"], :]
    b = kp[..., _KP["neck"], :]
    ab = b - a
    idx = [_KP[k] for k in ("l_elbow", "l_wrist", "r_elbow", "r_wrist")]
    p = kp[..., idx, :] - a[..., None, :]
    t = np.clip(np.einsum("...kj,...j->...k", p, ab) / np.einsum("...j,...j->...", ab, ab)[
        ..., None], 0.0, 1.0)
    d = np.linalg.norm(p - t[..., None] * ab[..., None, :], axis=-1)
    return (d < _TRUNK_RADIUS_M).any(axis=-1)


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """The minimum-jerk time profile ``10 tau^3 - 15 tau^4 + 6 tau^5`` with ``tau`` clipped to
    [0, 1]; 0 at 0, 1 at 1, zero velocity and acceleration at both ends."""
    t = np.clip(tau, 0.0, 1.0)
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


def _yaw_translate(kp: np.ndarray, yaw: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """Rotate keypoints (n, ..., 14, 3) about z by yaw (n,) and add shift (n, 3)."""
    r = _rot(2, yaw)
    extra = kp.ndim - 2
    r = r.reshape(r.shape[:1] + (1,) * (extra - 1) + (3, 3))
    out = np.einsum("...ij,...kj->...ki", r, kp)
    return out + shift.reshape(shift.shape[:1] + (1,) * (extra - 1) + (1, 3))


@dataclass(frozen=True)
class ReachBatch:
    """A batch of reaching sequences (both hands reach at once), in the body frame.

    Attributes:
        keypoints: Keypoints [m], shape (n, frames, 14, 3).
        timestamps: Frame times [s], shape (frames,), ``i / fps``.
        target_right: Where the right wrist ends [m], shape (n, 3).
        target_left: Where the left wrist ends [m], shape (n, 3).
        angles: Joint angles [rad], shape (n, frames, 19).
        lengths: Subject lengths [m], shape (n, 9).
        reach_time_s: Time the targets are reached; the pose holds afterwards [s], shape (n,).
        straight_line: Whether each arm followed a straight wrist line (else joint
            interpolation), shape (n, 2), left then right.
    """

    keypoints: np.ndarray
    timestamps: np.ndarray
    target_right: np.ndarray
    target_left: np.ndarray
    angles: np.ndarray
    lengths: np.ndarray
    reach_time_s: np.ndarray
    straight_line: np.ndarray


class HumanPoseGenerator:
    """Random human skeletons, poses and reaching motions, reproducible per seed.

    Every method draws from the generator's own ``numpy.random.Generator``; two generators made
    with the same seed return the same values for the same sequence of calls.

    Args:
        seed: Seed of the random generator.
    """

    def __init__(self, seed: int = 0) -> None:
        self.seed = int(seed)
        self._rng = np.random.default_rng(self.seed)

    # ------------------------------------------------------------------ subjects and angles
    def sample_lengths(self, n: int) -> np.ndarray:
        """Random subject lengths within the anthropometric ranges.

        Args:
            n: Number of subjects.

        Returns:
            Lengths [m], shape (n, 9), columns :data:`LENGTH_NAMES`.
        """
        n = _count(n)
        stature = self._rng.random((n, 1))
        own = self._rng.random((n, len(LENGTH_NAMES)))
        u = np.where(_STATURE, _STATURE_WEIGHT * stature + (1.0 - _STATURE_WEIGHT) * own, own)
        return LENGTH_LOWER + u * (LENGTH_UPPER - LENGTH_LOWER)

    def sample_angles(self, n: int, *, reach: bool = False) -> np.ndarray:
        """Joint angles drawn uniformly within the joint ranges (no collision check).

        Args:
            n: Number of poses.
            reach: Use the standing-reach ranges (:data:`REACH_LOWER`/:data:`REACH_UPPER`).

        Returns:
            Angles [rad], shape (n, 19), columns :data:`ANGLE_NAMES`.
        """
        n = _count(n)
        lo, hi = (REACH_LOWER, REACH_UPPER) if reach else (ANGLE_LOWER, ANGLE_UPPER)
        return lo + self._rng.random((n, len(ANGLE_NAMES))) * (hi - lo)

    def _valid_angles(self, lengths: np.ndarray, *, reach: bool = False
                      ) -> tuple[np.ndarray, np.ndarray]:
        """Angles and keypoints for each subject in ``lengths`` (n, 9), the angles resampled
        while an elbow or wrist is inside the trunk."""
        n = lengths.shape[0]
        angles = self.sample_angles(n, reach=reach)
        kp = forward_kinematics(angles, lengths)
        bad = _inside_trunk(kp)
        rounds = 0
        while bad.any() and rounds < _MAX_REJECTION_ROUNDS:
            idx = np.flatnonzero(bad)
            angles[idx] = self.sample_angles(idx.size, reach=reach)
            kp[idx] = forward_kinematics(angles[idx], lengths[idx])
            bad[idx] = _inside_trunk(kp[idx])
            rounds += 1
        if bad.any():
            logger.debug("%d poses still self-intersect after %d rounds", int(bad.sum()), rounds)
        return angles, kp

    def keypoints(self, angles: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        """Keypoints in the body frame (see :func:`forward_kinematics`), shape (n, 14, 3)."""
        return forward_kinematics(angles, lengths)

    def sample_poses(self, n: int, *, random_yaw: bool = False,
                     max_translation_m: float = 0.0) -> np.ndarray:
        """Random poses of random subjects.

        Args:
            n: Number of poses.
            random_yaw: Rotate each pose about z by a uniform random angle in [-pi, pi).
            max_translation_m: Shift each pose by a uniform random vector in
                [-max, max]^3 [m] (0: pelvis at the origin).

        Returns:
            Keypoints [m], shape (n, 14, 3); in the body frame unless yaw or translation are
            asked for.
        """
        n = _count(n)
        lengths = self.sample_lengths(n)
        _, kp = self._valid_angles(lengths)
        return self._place(kp, random_yaw, max_translation_m)

    def _place(self, kp: np.ndarray, random_yaw: bool, max_translation_m: float) -> np.ndarray:
        if not math.isfinite(max_translation_m) or max_translation_m < 0.0:
            raise MotionFormatError(
                f"synthetic: max_translation_m {max_translation_m} must be finite and >= 0")
        if not random_yaw and max_translation_m == 0.0:
            return kp
        n = kp.shape[0]
        yaw = self._rng.uniform(-math.pi, math.pi, n) if random_yaw else np.zeros(n)
        shift = self._rng.uniform(-max_translation_m, max_translation_m, (n, 3))
        return _yaw_translate(kp, yaw, shift)

    # ------------------------------------------------------------------ reaching
    def reaching_batch(self, n: int, frames: int, fps: float, *,
                       hold_fraction: tuple[float, float] = (0.1, 0.4),
                       straight_paths: bool = True) -> ReachBatch:
        """Smooth goal-directed reaches of both hands from a random start pose to a random
        target pose, holding the target at the end.

        Args:
            n: Number of sequences.
            frames: Frames per sequence (>= 2).
            fps: Frame rate [1/s].
            hold_fraction: Range of the fraction of the sequence spent holding the target.
            straight_paths: Pull the wrists onto straight lines where the IK allows it (see
                the module docstring); ``False`` interpolates joint angles only (faster).

        Returns:
            The batch, in the body frame.

        Raises:
            MotionFormatError: On a bad count, fps or hold range.
        """
        n = _count(n)
        frames = _count(frames, "frames", minimum=2)
        fps = _rate(fps)
        lo, hi = hold_fraction
        if not (0.0 <= lo <= hi < 1.0):
            raise MotionFormatError(
                f"synthetic: hold_fraction {hold_fraction} must satisfy 0 <= lo <= hi < 1")
        lengths = self.sample_lengths(n)
        start, _ = self._valid_angles(lengths, reach=True)
        end, _ = self._valid_angles(lengths, reach=True)
        ts = np.arange(frames, dtype=np.float64) / fps
        reach_time = ts[-1] * (1.0 - self._rng.uniform(lo, hi, n))
        s = minimum_jerk(ts[None, :] / reach_time[:, None])  # (n, frames)
        straight, interp, residual = _reach_angles(start[:, None], end[:, None], s,
                                                   lengths[:, None], ik=straight_paths)
        ok = straight_paths & _smooth_enough(
            residual.max(axis=1), _arm_steps(straight, 1).max(axis=1),
            _arm_steps(interp, 1).max(axis=1))
        angles = _choose_arms(straight, interp, ok[:, None])
        kp = forward_kinematics(angles, lengths[:, None])
        final = _wrists(end, lengths)
        right, left = final[:, 1].copy(), final[:, 0].copy()
        for a in (kp, ts, right, left, angles, lengths, reach_time, ok):
            a.setflags(write=False)
        return ReachBatch(kp, ts, right, left, angles, lengths, reach_time, ok)

    def sample_pose_pairs(self, n: int, dt: float, *, random_yaw: bool = False,
                          max_translation_m: float = 0.0, straight_paths: bool = True
                          ) -> tuple[np.ndarray, np.ndarray]:
        """Pairs of poses ``dt`` apart along smooth reaching motions.

        Each pair comes from its own subject and reach (0.7-1.6 s minimum-jerk move, then a
        hold of up to 0.5 s); ``a`` is at a uniform random time of it and ``b`` ``dt`` later
        (in the hold, ``b`` may equal ``a``). An arm keeps its straight-line IK path when it is
        tracked in both poses and its joints move between them at most twice as fast as plain
        joint interpolation (plus 0.02 rad); otherwise both poses use the interpolation.

        Args:
            n: Number of pairs.
            dt: Time between ``a`` and ``b`` [s], finite and > 0.
            random_yaw: Rotate each pair (both poses alike) about z by a random angle.
            max_translation_m: Shift each pair (both poses alike) by a random vector [m].
            straight_paths: Use straight-line wrist paths where possible; ``False``
                interpolates joint angles only (faster).

        Returns:
            ``(a, b)``, keypoints [m] of shape (n, 14, 3) each.
        """
        n = _count(n)
        dt = float(dt)
        if not math.isfinite(dt) or dt <= 0.0:
            raise MotionFormatError(f"synthetic: dt {dt} must be finite and > 0 [s]")
        lengths = self.sample_lengths(n)
        start, _ = self._valid_angles(lengths, reach=True)
        end, _ = self._valid_angles(lengths, reach=True)
        move = self._rng.uniform(0.7, 1.6, n)
        hold = self._rng.uniform(0.0, 0.5, n)
        t_a = self._rng.random(n) * (move + hold)
        t = np.stack([t_a, t_a + dt], axis=1)  # (n, 2)
        s = minimum_jerk(t / move[:, None])
        straight, interp, residual = _reach_angles(start[:, None], end[:, None], s,
                                                   lengths[:, None], ik=straight_paths)
        ok = straight_paths & _smooth_enough(
            residual.max(axis=1), _arm_steps(straight, 1).max(axis=1),
            _arm_steps(interp, 1).max(axis=1))
        angles = _choose_arms(straight, interp, ok[:, None])
        kp = forward_kinematics(angles, lengths[:, None])  # (n, 2, 14, 3)
        kp = self._place(kp, random_yaw, max_translation_m)
        return kp[:, 0], kp[:, 1]

    def reaching_motion(self, n_reaches: int, fps: float, *,
                        move_s: tuple[float, float] = (0.7, 1.6),
                        hold_s: tuple[float, float] = (0.2, 0.8),
                        straight_paths: bool = True,
                        max_wrist_speed: float | None = DEFAULT_MAX_WRIST_SPEED) -> Motion:
        """One subject making ``n_reaches`` reaches in a row, as one continuous world motion.

        Each reach starts where the previous one ended, moves for a random time in ``move_s``
        (lengthened where needed so that neither wrist peaks above ``max_wrist_speed``) and
        holds for a random time in ``hold_s``. The subject stands facing +x with the pelvis
        above the origin at standing height (ankles 8 cm above z = 0 with straight legs).

        Args:
            n_reaches: Number of reaches (>= 1).
            fps: Frame rate [1/s].
            move_s: Range of the move durations [s].
            hold_s: Range of the hold durations [s].
            straight_paths: Use straight-line wrist paths where possible.
            max_wrist_speed: Peak speed of each wrist relative to its shoulder [m/s], measured
                on the generated frames (each over-fast move is lengthened by its excess ratio:
                a reach's path depends on its progress only); ``None``: no bound. The default
                is a calm, deliberate reach.

        Returns:
            The motion, all 14 keypoints, in world z-up metres.
        """
        n_reaches = _count(n_reaches, "n_reaches", minimum=1)
        fps = _rate(fps)
        for name, (lo, hi) in (("move_s", move_s), ("hold_s", hold_s)):
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi):
                raise MotionFormatError(f"synthetic: {name} {(lo, hi)} must be 0 <= lo <= hi")
        if move_s[0] <= 0.0:
            raise MotionFormatError(f"synthetic: move_s {move_s} must be > 0")
        lengths = self.sample_lengths(1)
        poses, _ = self._valid_angles(np.repeat(lengths, n_reaches + 1, axis=0), reach=True)
        move = self._rng.uniform(*move_s, n_reaches)
        hold = self._rng.uniform(*hold_s, n_reaches)
        if max_wrist_speed is not None and not (math.isfinite(max_wrist_speed)
                                                and max_wrist_speed > 0.0):
            raise MotionFormatError(f"synthetic: max_wrist_speed {max_wrist_speed} must be "
                                    "finite and > 0 [m/s]")
        for _ in range(_SPEED_PASSES):
            ts, k, angles = self._timeline(poses, lengths, move, hold, fps, straight_paths)
            kp = forward_kinematics(angles, lengths)
            if max_wrist_speed is None:
                break
            # A reach's path depends on its progress only, so its speed scales with 1 / its
            # duration: lengthen each move that peaks above the bound by that ratio.
            rel = kp[:, _WRISTS] - kp[:, _SHOULDERS]                          # (T, 2, 3)
            speed = np.linalg.norm(np.diff(rel, axis=0), axis=2).max(axis=1) * fps
            peak = np.zeros(n_reaches)
            np.maximum.at(peak, k[1:], np.where(k[1:] == k[:-1], speed, 0.0))
            ratio = peak / max_wrist_speed
            if ratio.max() <= 1.0 + 1e-6:
                break
            move = move * np.maximum(ratio, 1.0)
        height = lengths[0, 8] + lengths[0, 2] + lengths[0, 3] + _ANKLE_HEIGHT_M
        kp = kp + np.array([0.0, 0.0, height])
        return Motion(kp, KEYPOINTS, fps,
                      f"synthetic reaching (seed={self.seed}, reaches={n_reaches}, "
                      f"fps={fps:g})", ts)

    @staticmethod
    def _timeline(poses: np.ndarray, lengths: np.ndarray, move: np.ndarray, hold: np.ndarray,
                  fps: float, straight_paths: bool
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Frame times (T,), the reach index of each frame (T,) and the angles (T, 19) of
        reaches between ``poses`` (n + 1, 19) moving for ``move`` and holding for ``hold`` [s]."""
        n_reaches = move.shape[0]
        starts = np.concatenate([[0.0], np.cumsum(move + hold)])
        total = starts[-1]
        ts = np.arange(int(math.floor(total * fps + 1e-9)) + 1, dtype=np.float64) / fps
        k = np.clip(np.searchsorted(starts, ts, side="right") - 1, 0, n_reaches - 1)
        s = minimum_jerk((ts - starts[k]) / move[k])
        straight, interp, residual = _reach_angles(poses[k], poses[k + 1], s, lengths,
                                                   ik=straight_paths)
        # Worst residual and joint steps of each reach; steps across a reach boundary (where
        # both paths are at the same pose) are left out.
        same = (k[1:] == k[:-1])[:, None]
        worst = np.zeros((3, n_reaches, 2))
        np.maximum.at(worst[0], k, residual)
        np.maximum.at(worst[1], k[1:], np.where(same, _arm_steps(straight, 0), 0.0))
        np.maximum.at(worst[2], k[1:], np.where(same, _arm_steps(interp, 0), 0.0))
        angles = _choose_arms(straight, interp, straight_paths & _smooth_enough(*worst)[k])
        return ts, k, angles


def _reach_angles(start: np.ndarray, end: np.ndarray, s: np.ndarray, lengths: np.ndarray,
                  ik: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint angles along reaches at progress ``s``, with the wrists pulled onto straight lines.

    Args:
        start: Start angles [rad], shape broadcastable to (..., 19).
        end: Target angles [rad], same.
        s: Progress in [0, 1], shape (...).
        lengths: Subject lengths [m], broadcastable to (..., 9).
        ik: Run the IK; without it ``straight`` is the interpolation and the residual is inf.

    Returns:
        ``(straight, interpolated, residual)``: angles [rad] (..., 19) after the IK steps, the
        plain joint interpolation (..., 19), and each wrist's distance from its straight-line
        point after the IK [m] (..., 2), left then right.
    """
    s = np.asarray(s, dtype=np.float64)
    batch = np.broadcast_shapes(start.shape[:-1], end.shape[:-1], s.shape, lengths.shape[:-1])
    start = np.broadcast_to(start, batch + (19,))
    end = np.broadcast_to(end, batch + (19,))
    lengths = np.broadcast_to(lengths, batch + (len(LENGTH_NAMES),))
    angles = start + s[..., None] * (end - start)
    if not ik:
        return angles, angles, np.full(batch + (2,), np.inf)
    p0 = _wrists(start, lengths)
    p1 = _wrists(end, lengths)
    target = p0 + s[..., None, None] * (p1 - p0)  # (..., 2, 3) body frame
    # The trunk does not change during IK: express the targets in each arm's own frame (the
    # left-side form, un-mirroring the right arm) once.
    rt, neck, off = _arm_frame(angles, lengths)
    local = (np.einsum("...ji,...kj->...ki", rt, target - neck[..., None, :]) - off) * _SIDES
    ua = np.broadcast_to(lengths[..., 0, None], batch + (2,))
    fa = np.broadcast_to(lengths[..., 1, None], batch + (2,))
    q = np.stack([angles[..., _L_ARM], angles[..., _R_ARM]], axis=-2)  # (..., 2, 4)
    lo = np.stack([ANGLE_LOWER[_L_ARM], ANGLE_LOWER[_R_ARM]])
    hi = np.stack([ANGLE_UPPER[_L_ARM], ANGLE_UPPER[_R_ARM]])
    lam2 = _IK_DAMPING_M ** 2
    for _ in range(_IK_STEPS):
        p, jac = _arm_end_and_jacobian(q, ua, fa)
        err = local - p
        jjt = np.einsum("...ik,...jk->...ij", jac, jac)
        jjt[..., [0, 1, 2], [0, 1, 2]] += lam2
        y = _solve3(jjt, err)
        step = np.einsum("...ik,...i->...k", jac, y)
        step = np.clip(step, -_IK_MAX_STEP_RAD, _IK_MAX_STEP_RAD)
        q = np.clip(q + step, lo, hi)
    p, _ = _arm_end_and_jacobian(q, ua, fa)
    residual = np.linalg.norm(local - p, axis=-1)
    out = np.array(angles)
    out[..., _L_ARM] = q[..., 0, :]
    out[..., _R_ARM] = q[..., 1, :]
    return out, angles, residual


def _arm_steps(angles: np.ndarray, axis: int) -> np.ndarray:
    """Largest joint step of each arm between consecutive entries along ``axis``, (..., 2)."""
    d = np.abs(np.diff(angles, axis=axis))
    return np.stack([d[..., _L_ARM].max(axis=-1), d[..., _R_ARM].max(axis=-1)], axis=-1)


def _smooth_enough(residual: np.ndarray, step_straight: np.ndarray, step_interp: np.ndarray
                   ) -> np.ndarray:
    """Whether an arm may keep its straight-line path (see ``_IK_TOLERANCE_M``), per arm."""
    return (residual < _IK_TOLERANCE_M) & (
        step_straight <= _IK_SMOOTH_FACTOR * step_interp + _IK_SMOOTH_MARGIN_RAD)


def _choose_arms(straight: np.ndarray, interpolated: np.ndarray, ok: np.ndarray) -> np.ndarray:
    """Per arm, the straight-line angles where ``ok`` (..., 2) else the interpolated ones."""
    out = np.array(interpolated)
    for j, cols in enumerate((_L_ARM, _R_ARM)):
        out[..., cols] = np.where(ok[..., j, None], straight[..., cols], interpolated[..., cols])
    return out


def _solve3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Solve symmetric positive definite 3x3 systems ``a x = b`` (..., 3, 3), (..., 3) by
    Cramer's rule (vectorised; ``a`` is damped so never singular)."""
    c00 = a[..., 1, 1] * a[..., 2, 2] - a[..., 1, 2] * a[..., 2, 1]
    c01 = a[..., 1, 2] * a[..., 2, 0] - a[..., 1, 0] * a[..., 2, 2]
    c02 = a[..., 1, 0] * a[..., 2, 1] - a[..., 1, 1] * a[..., 2, 0]
    c11 = a[..., 0, 0] * a[..., 2, 2] - a[..., 0, 2] * a[..., 2, 0]
    c12 = a[..., 0, 1] * a[..., 2, 0] - a[..., 0, 0] * a[..., 2, 1]
    c22 = a[..., 0, 0] * a[..., 1, 1] - a[..., 0, 1] * a[..., 1, 0]
    det = a[..., 0, 0] * c00 + a[..., 0, 1] * c01 + a[..., 0, 2] * c02
    x0 = c00 * b[..., 0] + c01 * b[..., 1] + c02 * b[..., 2]
    x1 = c01 * b[..., 0] + c11 * b[..., 1] + c12 * b[..., 2]
    x2 = c02 * b[..., 0] + c12 * b[..., 1] + c22 * b[..., 2]
    return np.stack([x0, x1, x2], axis=-1) / det[..., None]


def _count(n: int, what: str = "n", minimum: int = 1) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < minimum:
        raise MotionFormatError(f"synthetic: {what} {n!r} must be an integer >= {minimum}")
    return int(n)


def _rate(fps: float) -> float:
    fps = float(fps)
    if not math.isfinite(fps) or fps <= 0.0:
        raise MotionFormatError(f"synthetic: fps {fps} must be finite and > 0")
    return fps


def sample_poses(n: int, seed: int = 0) -> np.ndarray:
    """Convenience: ``HumanPoseGenerator(seed).sample_poses(n)``, shape (n, 14, 3) [m]."""
    return HumanPoseGenerator(seed).sample_poses(n)


def reaching_motion(n_reaches: int, fps: float = 30.0, seed: int = 0) -> Motion:
    """Convenience: ``HumanPoseGenerator(seed).reaching_motion(n_reaches, fps)``."""
    return HumanPoseGenerator(seed).reaching_motion(n_reaches, fps)
