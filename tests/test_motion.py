"""Motion container, .npz recordings, load_motion dispatch and the ``xcontrol motion`` CLI."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from xcontrol.cli import main
from xcontrol.errors import MotionFormatError
from xcontrol.human.io import load_motion
from xcontrol.human.motion import Motion
from xcontrol.representation.skeleton import KEYPOINTS

ARM = ("l_shoulder", "l_elbow", "l_wrist")


def _motion(t: int = 5, names: tuple[str, ...] = KEYPOINTS, fps: float = 10.0) -> Motion:
    rng = np.random.default_rng(0)
    return Motion(rng.normal(size=(t, len(names), 3)), names, fps, "test-motion")


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize("kwargs, match", [
    ({"keypoints": np.zeros((4, 14, 2))}, r"shape \(4, 14, 2\), expected \(T, K, 3\)"),
    ({"keypoints": np.zeros((0, 14, 3))}, "no frames"),
    ({"keypoints": np.zeros((4, 13, 3))}, "13 keypoints .* but 14 names"),
    ({"names": KEYPOINTS[:-1] + ("nose",)}, r"unknown keypoint names \['nose'\]"),
    ({"names": ("neck", "neck"), "keypoints": np.zeros((4, 2, 3))}, "duplicate .*neck"),
    ({"names": ("neck", "pelvis"), "keypoints": np.zeros((4, 2, 3))},
     r"not in KEYPOINTS order; expected \['pelvis', 'neck'\]"),
    ({"fps": 0.0}, "fps 0.0 must be finite and > 0"),
    ({"fps": float("nan")}, "fps nan must be finite"),
    ({"timestamps": np.array([0.0, 0.1, 0.1, 0.3])}, "strictly increasing; frame 2"),
    ({"timestamps": np.zeros(3)}, r"timestamps have shape \(3,\), expected \(4,\)"),
    ({"keypoints": np.full((4, 14, 3), np.inf)}, "infinite"),
])
def test_invalid_motion_names_source_and_problem(kwargs, match):
    args = {"keypoints": np.zeros((4, 14, 3)), "names": KEYPOINTS, "fps": 30.0,
            "source": "clip.bvh"}
    args.update(kwargs)
    with pytest.raises(MotionFormatError, match=match) as e:
        Motion(**args)
    assert str(e.value).startswith("clip.bvh:")


def test_keypoints_are_a_read_only_copy_and_timestamps_default_to_i_over_fps():
    src = np.ones((3, 14, 3))
    m = Motion(src, KEYPOINTS, 4.0, "x")
    src[:] = 7.0
    assert (m.keypoints == 1.0).all()
    with pytest.raises(ValueError):
        m.keypoints[0, 0, 0] = 2.0
    with pytest.raises(ValueError):
        m.timestamps[0] = 1.0
    np.testing.assert_allclose(m.timestamps, [0.0, 0.25, 0.5])
    assert m.T == m.frames == 3
    assert m.duration_s == pytest.approx(0.5)
    assert m.keypoints.dtype == np.float64


def test_get_canonical_and_segments_present():
    names = ("pelvis", "neck") + ARM
    kp = np.arange(4 * 5 * 3, dtype=float).reshape(4, 5, 3)
    kp[2, 4] = np.nan  # l_wrist lost in one frame
    m = Motion(kp, names, 30.0, "partial")
    np.testing.assert_array_equal(m.get("l_elbow"), kp[:, 3])
    with pytest.raises(MotionFormatError, match="no keypoint 'r_wrist'"):
        m.get("r_wrist")
    can = m.canonical()
    assert can.shape == (4, 14, 3)
    np.testing.assert_array_equal(can[:, KEYPOINTS.index("neck")], kp[:, 1])
    assert np.isnan(can[:, KEYPOINTS.index("r_knee")]).all()
    # The trunk is complete; the left arm lost its wrist in frame 2; nothing else exists.
    assert m.segments_present() == ("TK",)
    assert "l_wrist" in m.missing_keypoints() and "neck" not in m.missing_keypoints()
    full = Motion(np.delete(kp, 2, axis=0), names, 30.0, "partial")
    assert full.segments_present() == ("LA", "TK")


def test_slice_keeps_timestamps_and_rejects_empty_ranges():
    m = _motion(10)
    s = m.slice(2, 6)
    assert s.T == 4
    np.testing.assert_allclose(s.timestamps, m.timestamps[2:6])
    np.testing.assert_array_equal(s.keypoints, m.keypoints[2:6])
    assert m.slice(-3).T == 3
    with pytest.raises(MotionFormatError, match=r"slice \[5:5\] selects no frame of 10"):
        m.slice(5, 5)


def test_resample_interpolates_linearly():
    t = np.arange(11) / 10.0
    kp = np.zeros((11, 14, 3))
    kp[:, :, 0] = 2.0 * t[:, None]  # x = 2 t: linear interpolation is exact
    kp[:, :, 2] = 1.0
    m = Motion(kp, KEYPOINTS, 10.0, "line")
    r = m.resample(25.0)
    assert r.fps == 25.0 and r.T == 26
    np.testing.assert_allclose(r.timestamps, np.arange(26) / 25.0)
    np.testing.assert_allclose(r.keypoints[:, 3, 0], 2.0 * r.timestamps, atol=1e-12)
    np.testing.assert_allclose(r.keypoints[:, :, 2], 1.0)
    down = m.resample(4.0)
    np.testing.assert_allclose(down.keypoints[:, 0, 0], 2.0 * np.arange(5) / 4.0, atol=1e-12)
    with pytest.raises(MotionFormatError, match="resample fps -1.0"):
        m.resample(-1.0)


# ------------------------------------------------------------------ npz recordings
def test_npz_round_trip(tmp_path: Path):
    ts = np.cumsum(np.full(6, 0.05)) + 3.0
    kp = np.random.default_rng(1).normal(size=(6, 5, 3))
    kp[1, 0] = np.nan
    m = Motion(kp, ("pelvis", "neck") + ARM, 20.0, "camera 0", ts)
    path = m.save_npz(tmp_path / "rec.npz")
    back = Motion.load_npz(path)
    np.testing.assert_array_equal(back.keypoints, m.keypoints)
    np.testing.assert_array_equal(back.timestamps, ts)
    assert back.names == m.names and back.fps == 20.0 and back.source == "camera 0"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.npz"]  # no temp file left
    assert load_motion(path).names == m.names


def test_npz_never_overwrites_unless_asked(tmp_path: Path):
    path = tmp_path / "rec.npz"
    _motion(3).save_npz(path)
    before = path.read_bytes()
    with pytest.raises(MotionFormatError, match="file exists; refusing to overwrite"):
        _motion(8).save_npz(path)
    assert path.read_bytes() == before
    _motion(8).save_npz(path, overwrite=True)
    assert Motion.load_npz(path).T == 8
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec.npz"]


def test_npz_rejects_foreign_and_future_files(tmp_path: Path):
    foreign = tmp_path / "other.npz"
    np.savez(foreign, data=np.zeros(3))
    with pytest.raises(MotionFormatError, match="other.npz: not an xcontrol motion recording"):
        Motion.load_npz(foreign)
    m = _motion(2)
    future = tmp_path / "future.npz"
    np.savez(future, format=np.array("xcontrol.motion"), version=np.array(99),
             keypoints=m.keypoints, names=np.array(m.names), fps=np.array(10.0),
             source=np.array("x"), timestamps=m.timestamps)
    with pytest.raises(MotionFormatError, match="version 99 is not supported"):
        Motion.load_npz(future)
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(MotionFormatError, match="junk.npz: cannot read"):
        Motion.load_npz(tmp_path / "junk.npz")


# ------------------------------------------------------------------ load_motion
def test_load_motion_errors(tmp_path: Path):
    with pytest.raises(MotionFormatError, match=r"unsupported motion file extension '\.c3d'.*"
                       r"\.bvh.*\.npy.*\.npz"):
        load_motion(tmp_path / "walk.c3d")
    with pytest.raises(MotionFormatError, match="missing.bvh: no such file"):
        load_motion(tmp_path / "missing.bvh")
    _motion(2).save_npz(tmp_path / "a.npz")
    with pytest.raises(MotionFormatError, match=r"bad options \['scale'\]"):
        load_motion(tmp_path / "a.npz", scale=0.01)


def test_load_motion_dispatches_on_real_files(shared_data: Path):
    bvh = load_motion(shared_data / "cmu_mocap" / "131_01_scaled.bvh")
    hml = load_motion(shared_data / "humanml3d_sample" / "012314_new_joints.npy")
    assert (bvh.frames, hml.frames) == (995, 170)
    assert (bvh.fps, hml.fps) == (120.0, 20.0)


# ------------------------------------------------------------------ CLI
def test_cli_inspect_json(shared_data: Path, capsys):
    rc = main(["motion", "inspect", str(shared_data / "cmu_mocap" / "131_01_scaled.bvh"),
               "--json"])
    assert rc == 0
    info = json.loads(capsys.readouterr().out)
    assert info["frames"] == 995 and info["fps"] == 120.0
    assert info["duration_s"] == pytest.approx(994 / 120.0)
    assert info["segments"] == ["LA", "RA", "TK", "LL", "RL"]
    assert 0.2 < info["limb_lengths_m"]["l_upper_arm"] < 0.4


def test_cli_synth_writes_and_refuses_to_overwrite(tmp_path: Path, capsys):
    out = tmp_path / "reach.npz"
    assert main(["motion", "synth", "--out", str(out), "--reaches", "2", "--fps", "25",
                 "--seed", "3"]) == 0
    m = Motion.load_npz(out)
    assert m.fps == 25.0 and m.segments_present() == ("LA", "RA", "TK", "LL", "RL")
    assert main(["motion", "synth", "--out", str(out)]) == 2
    assert "pass --force" in capsys.readouterr().err
    assert main(["motion", "synth", "--out", str(out), "--reaches", "1", "--force"]) == 0
    assert "reaches=1" in Motion.load_npz(out).source
    capsys.readouterr()
    assert main(["motion", "inspect", str(out)]) == 0
    text = capsys.readouterr().out
    assert "frames:" in text and "segments:  LA RA TK LL RL" in text
    assert main(["motion", "inspect", str(tmp_path / "nope.bvh")]) == 2
    assert "nope.bvh: no such file" in capsys.readouterr().err
