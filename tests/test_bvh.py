"""BVH parsing, forward kinematics, units, namings, handedness and malformed files."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from xcontrol.errors import MotionFormatError
from xcontrol.human.bvh import NAMINGS, guess_scale, load_bvh, read_bvh
from xcontrol.representation.skeleton import KEYPOINTS

K = {k: i for i, k in enumerate(KEYPOINTS)}


def knee_forward_fraction(kp: np.ndarray, min_bend_deg: float = 20.0) -> float:
    """Fraction of bent-knee frames whose knee lies in front of the hip-ankle line, "front"
    being the body's forward direction from the hips (y = r_hip -> l_hip, x = y x z). Knees bend
    forwards anatomically, so a left/right swap (mirror) gives a fraction near 0."""
    y = kp[:, K["l_hip"]] - kp[:, K["r_hip"]]
    y[:, 2] = 0.0
    y /= np.linalg.norm(y, axis=-1, keepdims=True)
    fwd = np.cross(y, [0.0, 0.0, 1.0])
    votes = []
    for s in "lr":
        hip, knee, ankle = (kp[:, K[f"{s}_{j}"]] for j in ("hip", "knee", "ankle"))
        thigh, shin = knee - hip, ankle - knee
        cos = (thigh * shin).sum(-1) / np.linalg.norm(thigh, axis=-1) / np.linalg.norm(shin,
                                                                                      axis=-1)
        bent = np.degrees(np.arccos(np.clip(cos, -1, 1))) > min_bend_deg
        line = ankle - hip
        t = ((knee - hip) * line).sum(-1, keepdims=True) / (line * line).sum(-1, keepdims=True)
        off = knee - hip - t * line
        votes.append(((off * fwd).sum(-1) > 0)[bent])
    v = np.concatenate(votes)
    assert v.size > 0, "no bent-knee frame to judge handedness by"
    return float(v.mean())


# ------------------------------------------------------------------ a small BVH writer
# (role, parent role, offset [m] in BVH axes: Y up, facing +Z, subject's left +X)
_ROLES = [
    ("hips", None, (0.0, 0.0, 0.0)),
    ("l_upleg", "hips", (0.1, -0.06, 0.0)), ("l_leg", "l_upleg", (0.0, -0.42, 0.0)),
    ("l_foot", "l_leg", (0.0, -0.40, 0.0)),
    ("r_upleg", "hips", (-0.1, -0.06, 0.0)), ("r_leg", "r_upleg", (0.0, -0.42, 0.0)),
    ("r_foot", "r_leg", (0.0, -0.40, 0.0)),
    ("spine", "hips", (0.0, 0.1, 0.0)), ("spine1", "spine", (0.0, 0.2, 0.0)),
    ("neck", "spine1", (0.0, 0.2, 0.0)), ("head", "neck", (0.0, 0.1, 0.0)),
    ("l_clav", "spine1", (0.03, 0.17, 0.0)), ("l_arm", "l_clav", (0.15, 0.0, 0.0)),
    ("l_forearm", "l_arm", (0.28, 0.0, 0.0)), ("l_hand", "l_forearm", (0.25, 0.0, 0.0)),
    ("r_clav", "spine1", (-0.03, 0.17, 0.0)), ("r_arm", "r_clav", (-0.15, 0.0, 0.0)),
    ("r_forearm", "r_arm", (-0.28, 0.0, 0.0)), ("r_hand", "r_forearm", (-0.25, 0.0, 0.0)),
]
_MB = {"hips": "Hips", "spine": "Spine", "spine1": "Spine1", "neck": "Neck", "head": "Head"}
for _s, _side in (("l", "Left"), ("r", "Right")):
    _MB.update({f"{_s}_upleg": f"{_side}UpLeg", f"{_s}_leg": f"{_side}Leg",
                f"{_s}_foot": f"{_side}Foot", f"{_s}_clav": f"{_side}Shoulder",
                f"{_s}_arm": f"{_side}Arm", f"{_s}_forearm": f"{_side}ForeArm",
                f"{_s}_hand": f"{_side}Hand"})
_POSER = {"hips": "hip", "spine": "abdomen", "spine1": "chest", "neck": "neck", "head": "head"}
for _s in "lr":
    _POSER.update({f"{_s}_upleg": f"{_s}Thigh", f"{_s}_leg": f"{_s}Shin",
                   f"{_s}_foot": f"{_s}Foot", f"{_s}_clav": f"{_s}Collar",
                   f"{_s}_arm": f"{_s}Shldr", f"{_s}_forearm": f"{_s}ForeArm",
                   f"{_s}_hand": f"{_s}Hand"})
_MIXAMO = {k: f"mixamorig:{v}" for k, v in _MB.items()}
#: The role each keypoint is at, for every naming above.
_ROLE_OF = {"pelvis": "hips", "neck": "neck"}
for _s in "lr":
    _ROLE_OF.update({f"{_s}_shoulder": f"{_s}_arm", f"{_s}_elbow": f"{_s}_forearm",
                     f"{_s}_wrist": f"{_s}_hand", f"{_s}_hip": f"{_s}_upleg",
                     f"{_s}_knee": f"{_s}_leg", f"{_s}_ankle": f"{_s}_foot"})

_ROT = "Zrotation Xrotation Yrotation"


def write_bvh(path: Path, names: dict[str, str], frames: list[dict[str, list[float]]],
              unit: float = 1.0, roles=_ROLES, frame_time: float = 0.01) -> Path:
    """Write a BVH of ``roles`` named by ``names``; ``frames`` give per-role channel values
    (root: 3 positions [m] then 3 rotations [deg]; others 3 rotations), default zero, root
    default position (0, 0.95, 0). Lengths are divided by ``unit`` (file unit in metres)."""
    children: dict[str | None, list[tuple[str, tuple[float, ...]]]] = {}
    for role, parent, off in roles:
        children.setdefault(parent, []).append((role, off))
    order: list[str] = []
    lines = ["HIERARCHY"]

    def emit(role: str, off: tuple[float, ...], depth: int, root: bool) -> None:
        pad = "\t" * depth
        lines.append(f"{pad}{'ROOT' if root else 'JOINT'} {names[role]}")
        lines.append(pad + "{")
        lines.append(pad + "\tOFFSET " + " ".join(f"{v / unit:.6f}" for v in off))
        chans = "Xposition Yposition Zposition " + _ROT if root else _ROT
        lines.append(f"{pad}\tCHANNELS {6 if root else 3} {chans}")
        order.append(role)
        kids = children.get(role, [])
        for kid, koff in kids:
            emit(kid, koff, depth + 1, False)
        if not kids:
            lines.extend([pad + "\tEnd Site", pad + "\t{", pad + "\t\tOFFSET 0.0 0.05 0.0",
                          pad + "\t}"])
        lines.append(pad + "}")

    root_role, _, root_off = roles[0]
    emit(root_role, root_off, 0, True)
    lines += ["MOTION", f"Frames: {len(frames)}", f"Frame Time: {frame_time}"]
    for fr in frames:
        vals: list[float] = []
        for role in order:
            if role == root_role:
                pos = fr.get("root_pos", [0.0, 0.95, 0.0])
                vals += [p / unit for p in pos] + fr.get(role, [0.0, 0.0, 0.0])
            else:
                vals += fr.get(role, [0.0, 0.0, 0.0])
        lines.append(" ".join(f"{v:.6f}" for v in vals))
    path.write_text("\n".join(lines) + "\n")
    return path


def _rest_bvh_world(role: str, root=(0.0, 0.95, 0.0)) -> np.ndarray:
    """Rest position of a role in world coordinates (z up): (x, y, z)_world = (z, x, y)_bvh."""
    parent = {r: p for r, p, _ in _ROLES}
    offset = {r: np.array(o) for r, _, o in _ROLES}
    p = np.array(root, dtype=float)
    r: str | None = role
    while r is not None and r != "hips":
        p = p + offset[r]
        r = parent[r]
    return p[[2, 0, 1]]


# ------------------------------------------------------------------ namings
@pytest.mark.parametrize("names", [_MB, _MIXAMO, _POSER], ids=["motionbuilder", "mixamo", "poser"])
def test_namings_map_joints_to_the_right_keypoints(tmp_path: Path, names):
    m = load_bvh(write_bvh(tmp_path / "a.bvh", names, [{}]))
    assert m.names == KEYPOINTS and m.fps == 100.0
    for kp, role in _ROLE_OF.items():
        np.testing.assert_allclose(m.get(kp)[0], _rest_bvh_world(role), atol=1e-6, err_msg=kp)
    # The MotionBuilder "LeftShoulder" is the clavicle: the shoulder keypoint is LeftArm.
    assert m.get("l_shoulder")[0, 1] == pytest.approx(0.18)
    # Handedness: the subject faces +x (rest pose faces +Z in BVH) with its left at +y.
    for part in ("shoulder", "elbow", "wrist", "hip", "knee", "ankle"):
        assert m.get(f"l_{part}")[0, 1] > m.get(f"r_{part}")[0, 1]


def test_cmu_naming_of_the_shared_file_is_told_apart_from_motionbuilder(tmp_path: Path):
    # CMU release (a): LeftCollar, then LeftShoulder IS the shoulder, LeftElbow, LeftWrist.
    cmu = {"hips": "Hips", "spine": "LowerBack", "spine1": "Chest", "neck": "Neck",
           "head": "Head"}
    for s, side in (("l", "Left"), ("r", "Right")):
        cmu.update({f"{s}_upleg": f"{side}Hip", f"{s}_leg": f"{side}Knee",
                    f"{s}_foot": f"{side}Ankle", f"{s}_clav": f"{side}Collar",
                    f"{s}_arm": f"{side}Shoulder", f"{s}_forearm": f"{side}Elbow",
                    f"{s}_hand": f"{side}Wrist"})
    m = load_bvh(write_bvh(tmp_path / "cmu.bvh", cmu, [{}]))
    for kp, role in _ROLE_OF.items():
        np.testing.assert_allclose(m.get(kp)[0], _rest_bvh_world(role), atol=1e-6, err_msg=kp)


def test_rotations_follow_the_skeleton(tmp_path: Path):
    # Channels are "Zrotation Xrotation Yrotation". Frame 1: LeftArm Zrotation +90 deg swings
    # the left arm straight up; frame 2: the root's Yrotation +90 deg turns the subject from
    # facing +x to facing +y.
    frames = [{}, {"l_arm": [90.0, 0.0, 0.0]},
              {"hips": [0.0, 0.0, 90.0], "root_pos": [1.0, 0.95, 2.0]}]
    m = load_bvh(write_bvh(tmp_path / "r.bvh", _MB, frames))
    sh = m.get("l_shoulder")[1]
    np.testing.assert_allclose(m.get("l_elbow")[1], sh + [0.0, 0.0, 0.28], atol=1e-6)
    np.testing.assert_allclose(m.get("l_wrist")[1], sh + [0.0, 0.0, 0.53], atol=1e-6)
    np.testing.assert_allclose(m.get("r_wrist")[1], m.get("r_wrist")[0], atol=1e-9)
    # Yaw: pelvis moved to the root position, left hip now at -x of the pelvis (facing +y).
    np.testing.assert_allclose(m.get("pelvis")[2], [2.0, 1.0, 0.95], atol=1e-6)
    np.testing.assert_allclose(m.get("l_hip")[2] - m.get("pelvis")[2], [-0.1, 0.0, -0.06],
                               atol=1e-6)


def _rx(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


@pytest.mark.parametrize("order", ["Zrotation Yrotation Xrotation",
                                   "Xrotation Yrotation Zrotation",
                                   "Yrotation Zrotation Xrotation"])
def test_rotation_channels_apply_in_written_order(tmp_path: Path, order):
    angles = {"X": 30.0, "Y": 45.0, "Z": 60.0}
    chans = order.split()
    text = "\n".join([
        "HIERARCHY", "ROOT Base", "{", "  OFFSET 0 0 0",
        f"  CHANNELS 6 Xposition Yposition Zposition {order}",
        "  JOINT Tip", "  {", "    OFFSET 0.1 0.2 0.3", "    CHANNELS 0",
        "    End Site", "    {", "      OFFSET 0 0 0", "    }", "  }", "}",
        "MOTION", "Frames: 1", "Frame Time: 0.1",
        "0.5 0.6 0.7 " + " ".join(str(angles[c[0]]) for c in chans), ""])
    path = tmp_path / "order.bvh"
    path.write_text(text)
    data = read_bvh(path)
    r = np.eye(3)
    for c in chans:  # intrinsic: R = R1 @ R2 @ R3 as written
        r = r @ {"X": _rx, "Y": _ry, "Z": _rz}[c[0]](np.radians(angles[c[0]]))
    pos = data.positions()
    np.testing.assert_allclose(pos[0, 1], [0.5, 0.6, 0.7] + r @ [0.1, 0.2, 0.3], atol=1e-12)
    assert [j.name for j in data.joints] == ["Base", "Tip", "Tip/End Site"]


# ------------------------------------------------------------------ units
@pytest.mark.parametrize("unit, expected", [(1.0, 1.0), (0.01, 0.01), (0.0254, 0.0254)])
def test_unit_is_guessed_from_the_height(tmp_path: Path, unit, expected):
    frames = [{}, {"l_forearm": [0.0, 40.0, 10.0], "root_pos": [0.3, 0.9, -0.2]}]
    ref = load_bvh(write_bvh(tmp_path / "m.bvh", _MB, frames))
    m = load_bvh(write_bvh(tmp_path / "u.bvh", _MB, frames, unit=unit))
    np.testing.assert_allclose(m.keypoints, ref.keypoints, atol=1e-5)
    explicit = load_bvh(tmp_path / "u.bvh", scale=expected * 2.0)
    np.testing.assert_allclose(explicit.keypoints, 2.0 * ref.keypoints, atol=1e-5)


def test_guess_scale_rule():
    assert guess_scale(1.4) == 1.0 and guess_scale(5.0) == 1.0
    assert guess_scale(140.0) == 0.01 and guess_scale(55.0) == 0.0254
    assert guess_scale(80.0) == 0.0254 and guess_scale(100.0) == 0.01


def test_bad_scale(tmp_path: Path):
    with pytest.raises(MotionFormatError, match=r"scale -1.0 must be finite and > 0"):
        load_bvh(write_bvh(tmp_path / "a.bvh", _MB, [{}]), scale=-1.0)


# ------------------------------------------------------------------ unknown / partial namings
def test_unknown_naming_lists_namings_and_missing_keypoints(tmp_path: Path):
    odd = {role: f"Bone{i}" for i, (role, _, _) in enumerate(_ROLES)}
    path = write_bvh(tmp_path / "odd.bvh", odd, [{}])
    with pytest.raises(MotionFormatError) as e:
        load_bvh(path)
    msg = str(e.value)
    assert msg.startswith(f"{path}: unknown BVH skeleton naming")
    for n in NAMINGS:
        assert n.name in msg
    assert "l_elbow (tried LeftForeArm)" in msg and "Bone3" in msg
    with pytest.raises(MotionFormatError, match="unknown naming 'vicon'"):
        load_bvh(path, naming="vicon")


def test_upper_body_only_needs_allow_missing(tmp_path: Path):
    roles = [r for r in _ROLES if not r[0].startswith(("l_upleg", "l_leg", "l_foot", "r_upleg",
                                                       "r_leg", "r_foot"))]
    path = write_bvh(tmp_path / "upper.bvh", _MB, [{}, {}], roles=roles)
    with pytest.raises(MotionFormatError, match="could not find keypoints l_hip"):
        load_bvh(path)
    m = load_bvh(path, allow_missing=True)
    assert m.segments_present() == ("LA", "RA", "TK")
    assert "l_hip" not in m.names


# ------------------------------------------------------------------ malformed files
def _line_of(text: str, needle: str, nth: int = 0) -> int:
    hits = [i + 1 for i, ln in enumerate(text.splitlines()) if needle in ln]
    return hits[nth]


def _good(tmp_path: Path) -> str:
    return write_bvh(tmp_path / "good.bvh", _MB, [{}, {}, {}]).read_text()


def _fails(tmp_path: Path, text: str, line: int, match: str) -> None:
    path = tmp_path / "bad.bvh"
    path.write_text(text)
    with pytest.raises(MotionFormatError, match=match) as e:
        load_bvh(path)
    assert str(e.value).startswith(f"{path}:{line}:"), str(e.value)


def test_missing_brace(tmp_path: Path):
    lines = _good(tmp_path).splitlines()
    last_close = max(i for i, ln in enumerate(lines) if ln.strip() == "}"
                     and i < lines.index("MOTION"))
    del lines[last_close]  # the root's closing brace
    text = "\n".join(lines)
    _fails(tmp_path, text, _line_of(text, "MOTION"), r"missing '\}' closing joint 'Hips'")


def test_extra_brace(tmp_path: Path):
    text = _good(tmp_path).replace("MOTION", "}\nMOTION")
    _fails(tmp_path, text, _line_of(text, "MOTION") - 1, r"expected ROOT, found '\}'")


def test_bad_channel(tmp_path: Path):
    text = _good(tmp_path)
    n = _line_of(text, "CHANNELS", 3)
    lines = text.splitlines()
    lines[n - 1] = lines[n - 1].replace("Xrotation", "Xrotaton")
    _fails(tmp_path, "\n".join(lines), n, "bad channel 'Xrotaton'.*valid channels")


def test_bad_channel_count(tmp_path: Path):
    text = _good(tmp_path).replace("CHANNELS 6", "CHANNELS six", 1)
    _fails(tmp_path, text, _line_of(text, "CHANNELS six"), "bad channel count 'six'")


def test_frame_with_wrong_number_of_values(tmp_path: Path):
    lines = _good(tmp_path).splitlines()
    n = len(lines) - 1  # 0-based index of frame 2 (the last line)
    lines[n - 1] = " ".join(lines[n - 1].split()[:-1])  # frame 1 loses a value
    _fails(tmp_path, "\n".join(lines), n, r"frame 1 has \d+ values, expected \d+")


def test_non_numeric_value(tmp_path: Path):
    lines = _good(tmp_path).splitlines()
    lines[-1] = lines[-1].replace("0.000000", "zero", 1)
    _fails(tmp_path, "\n".join(lines), len(lines), "frame 2 has a non-numeric value 'zero'")


@pytest.mark.parametrize("frames_line, match", [
    ("Frames: abc", "bad Frames count 'abc'"),
    ("Frames: -3", "bad Frames count '-3'"),
    ("Frames: 5", r"'Frames: 5' but the file has only 3 frame lines"),
    ("Frames: 0", "bad Frames count 0"),
    ("Frame count 3", "expected 'Frames: <count>'"),
])
def test_bad_frames_count(tmp_path: Path, frames_line, match):
    text = _good(tmp_path).replace("Frames: 3", frames_line)
    _fails(tmp_path, text, _line_of(text, frames_line), match)


def test_more_frames_than_declared(tmp_path: Path):
    text = _good(tmp_path).replace("Frames: 3", "Frames: 2")
    _fails(tmp_path, text, len(text.splitlines()), "more frame lines than 'Frames: 2'")


def test_bad_frame_time_and_header(tmp_path: Path):
    text = _good(tmp_path).replace("Frame Time: 0.01", "Frame Time: 0")
    _fails(tmp_path, text, _line_of(text, "Frame Time"), "bad Frame Time '0'")
    text = _good(tmp_path).replace("HIERARCHY", "HIERARCHIE")
    _fails(tmp_path, text, 1, "expected 'HIERARCHY'")
    text = _good(tmp_path).replace("OFFSET 0.100000", "OFFSET 0.1x", 1)
    _fails(tmp_path, text, _line_of(text, "OFFSET 0.1x"), "expected a number for OFFSET x")


def test_missing_file(tmp_path: Path):
    with pytest.raises(MotionFormatError, match="nope.bvh: no such file"):
        load_bvh(tmp_path / "nope.bvh")


# ------------------------------------------------------------------ real CMU data
def test_cmu_131_01(shared_data: Path):
    path = shared_data / "cmu_mocap" / "131_01_scaled.bvh"
    t0 = time.perf_counter()
    m = load_bvh(path)
    elapsed = time.perf_counter() - t0
    assert elapsed < 1.0, f"parsing the 1 MB CMU file took {elapsed:.2f} s"
    assert m.frames == 995 and m.fps == 120.0
    assert m.duration_s == pytest.approx(994 / 120.0)
    assert m.names == KEYPOINTS and m.segments_present() == ("LA", "RA", "TK", "LL", "RL")

    def limb(a: str, b: str) -> np.ndarray:
        return np.linalg.norm(m.get(a) - m.get(b), axis=-1)

    for a, b, lo, hi in [("l_shoulder", "l_elbow", 0.2, 0.4), ("r_shoulder", "r_elbow", 0.2, 0.4),
                         ("l_elbow", "l_wrist", 0.15, 0.35), ("r_elbow", "r_wrist", 0.15, 0.35),
                         ("l_hip", "l_knee", 0.3, 0.55), ("l_knee", "l_ankle", 0.3, 0.55),
                         ("r_hip", "r_knee", 0.3, 0.55), ("r_knee", "r_ankle", 0.3, 0.55),
                         ("l_shoulder", "r_shoulder", 0.25, 0.5), ("pelvis", "neck", 0.25, 0.7)]:
        d = limb(a, b)
        assert lo < d.mean() < hi, (a, b, d.mean())
        if a != "pelvis" and (a, b) != ("l_shoulder", "r_shoulder"):
            assert d.std() < 1e-6, (a, b)  # limbs are rigid bones (the spine chain is not)
    kp = m.keypoints
    # z up: the neck above the pelvis above the ankles in every frame.
    assert (kp[:, K["neck"], 2] > kp[:, K["pelvis"], 2]).all()
    assert (kp[:, K["pelvis"], 2] > kp[:, K["l_ankle"], 2]).all()
    # Handedness: the subject walks forwards (along x = y x z from the hips) and its knees
    # bend forwards; a mirrored subject would walk "backwards" with backward knees.
    y = kp[:, K["l_hip"]] - kp[:, K["r_hip"]]
    y[:, 2] = 0.0
    fwd = np.cross(y / np.linalg.norm(y, axis=-1, keepdims=True), [0.0, 0.0, 1.0])
    walk = np.diff(kp[:, K["pelvis"]], axis=0)
    assert (walk * fwd[1:]).sum() > 1.5  # metres travelled forwards
    assert knee_forward_fraction(kp) > 0.9


def test_cmu_131_02(shared_data: Path):
    m = load_bvh(shared_data / "cmu_mocap" / "131_02_scaled.bvh")
    assert m.frames == 1248 and m.fps == 120.0
    assert knee_forward_fraction(m.keypoints) > 0.9


def test_tolerates_crlf_same_line_braces_and_blank_lines(tmp_path: Path):
    ref = load_bvh(write_bvh(tmp_path / "ref.bvh", _MB, [{}, {"l_arm": [10.0, 20.0, 30.0]}]))
    text = (tmp_path / "ref.bvh").read_text()
    lines = text.splitlines()
    out: list[str] = []
    for ln in lines:  # "JOINT Name" + "{" -> "JOINT Name {"; blank lines in between
        if ln.strip() == "{" and out[-2].split()[0] in ("ROOT", "JOINT"):
            out[-2] += " {"
        else:
            out += [ln, ""]
    (tmp_path / "crlf.bvh").write_bytes("\r\n".join(out).encode())
    m = load_bvh(tmp_path / "crlf.bvh")
    np.testing.assert_allclose(m.keypoints, ref.keypoints)
