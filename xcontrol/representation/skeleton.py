"""The embodiment-agnostic skeleton: keypoint names, body segments and their limbs.

Every embodiment (a human from mocap or a camera, a robot from forward kinematics) is reduced to
the same named keypoints. Coordinates are metres. World coordinates are **z up**; the body frame
(see :mod:`xcontrol.representation.features`) has x forward, y left, z up, origin at the pelvis
(humans) or at the profile's origin link (robots).

Segments follow the paper: left arm ``LA``, right arm ``RA``, trunk ``TK``, left leg ``LL``,
right leg ``RL``. A segment is a chain of limbs; a limb runs from one keypoint to the next.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Keypoint names, in the fixed order used for (T, K, 3) keypoint arrays.
KEYPOINTS: tuple[str, ...] = (
    "pelvis",
    "neck",
    "l_shoulder",
    "l_elbow",
    "l_wrist",
    "r_shoulder",
    "r_elbow",
    "r_wrist",
    "l_hip",
    "l_knee",
    "l_ankle",
    "r_hip",
    "r_knee",
    "r_ankle",
)
KEYPOINT_INDEX: dict[str, int] = {name: i for i, name in enumerate(KEYPOINTS)}

#: Segment names, in the fixed order of the latent subspaces.
SEGMENTS: tuple[str, ...] = ("LA", "RA", "TK", "LL", "RL")
ARM_SEGMENTS: tuple[str, ...] = ("LA", "RA")
#: The arm names users write (CLI, goal files) and the segments they stand for.
ARM_BY_SIDE: dict[str, str] = {"right": "RA", "left": "LA"}


@dataclass(frozen=True)
class Limb:
    """A limb: the direction from keypoint ``start`` to keypoint ``end``.

    ``rest`` is the canonical rest direction in the body frame; the limb's quaternion is the
    shortest rotation turning ``rest`` onto the limb direction. Rest directions are chosen so that
    the antipodal (ill-defined) direction is anatomically out of reach: arms rest pointing
    forward (a limb cannot point straight backwards), legs pointing down, the trunk up.
    """

    name: str
    start: str
    end: str
    rest: tuple[float, float, float]


_FORWARD = (1.0, 0.0, 0.0)
_DOWN = (0.0, 0.0, -1.0)
_UP = (0.0, 0.0, 1.0)

#: The limbs of each segment, proximal first.
SEGMENT_LIMBS: dict[str, tuple[Limb, ...]] = {
    "LA": (Limb("l_upper_arm", "l_shoulder", "l_elbow", _FORWARD),
           Limb("l_forearm", "l_elbow", "l_wrist", _FORWARD)),
    "RA": (Limb("r_upper_arm", "r_shoulder", "r_elbow", _FORWARD),
           Limb("r_forearm", "r_elbow", "r_wrist", _FORWARD)),
    "TK": (Limb("trunk", "pelvis", "neck", _UP),),
    "LL": (Limb("l_thigh", "l_hip", "l_knee", _DOWN),
           Limb("l_shin", "l_knee", "l_ankle", _DOWN)),
    "RL": (Limb("r_thigh", "r_hip", "r_knee", _DOWN),
           Limb("r_shin", "r_knee", "r_ankle", _DOWN)),
}

#: For the arms: (shoulder, elbow, wrist) keypoints. The wrist is the end effector.
ARM_KEYPOINTS: dict[str, tuple[str, str, str]] = {
    "LA": ("l_shoulder", "l_elbow", "l_wrist"),
    "RA": ("r_shoulder", "r_elbow", "r_wrist"),
}


def segment_keypoints(segment: str) -> tuple[str, ...]:
    """Keypoints a segment needs, in order (e.g. ``RA`` -> shoulder, elbow, wrist)."""
    names: list[str] = []
    for limb in SEGMENT_LIMBS[segment]:
        for k in (limb.start, limb.end):
            if k not in names:
                names.append(k)
    return tuple(names)


def required_keypoints(segments: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """Union of the keypoints that ``segments`` need, in :data:`KEYPOINTS` order."""
    need = {k for s in segments for k in segment_keypoints(s)}
    return tuple(k for k in KEYPOINTS if k in need)
