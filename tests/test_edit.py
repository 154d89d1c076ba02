"""Latent motion editing: segments come from their sources, lengths combine as documented,
human and robot sources both work, and bad requests are refused."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from tiny_models import tiny_models

from xcontrol.errors import MotionFormatError
from xcontrol.human.motion import Motion
from xcontrol.human.synthetic import reaching_motion
from xcontrol.model.checkpoint import load_checkpoint
from xcontrol.policy.edit import (
    compose_latent,
    compose_motion,
    edit_files,
    load_edit_source,
    parse_segment_specs,
)
from xcontrol.retarget.latent import LatentRetargeter
from xcontrol.retarget.trajectory import JointTrajectory


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_models(tmp_path_factory.getbasetemp())


@pytest.fixture(scope="module")
def latent(tiny):
    model, _ = load_checkpoint(tiny.latent, kind="latent")
    return model


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    """Two human recordings: a (2 reaches, longer) and b (1 reach), both 20 fps."""
    folder = tmp_path_factory.mktemp("clips")
    a = reaching_motion(2, fps=20.0, seed=1)
    b = reaching_motion(1, fps=20.0, seed=2)
    return a.save_npz(folder / "a.npz"), b.save_npz(folder / "b.npz"), a, b


def test_every_segment_from_one_source_is_plain_retargeting(tiny, latent, clips):
    path_a, _, motion_a, _ = clips
    traj = edit_files(latent, "tiago_dual", {"RA": path_a, "LA": path_a})
    ref = LatentRetargeter.from_checkpoint(tiny.latent).retarget_motion(motion_a, "tiago_dual")
    np.testing.assert_allclose(traj.t, ref.t - ref.t[0], atol=1e-9)
    np.testing.assert_allclose(traj.q, ref.q, atol=1e-5)
    assert traj.method == "edit" and "RA=" in traj.source


def test_segments_come_from_their_sources(latent, clips):
    path_a, path_b, _, _ = clips
    a = load_edit_source(path_a, latent, ["RA"])
    b = load_edit_source(path_b, latent)
    times, z = compose_latent(latent, "tiago_dual", {"RA": a}, b)
    ra = latent.segment_slice("RA")
    np.testing.assert_allclose(z[:, ra], a.at(times)[:, ra])
    others = np.ones(latent.latent_dim, dtype=bool)
    others[ra] = False
    np.testing.assert_allclose(z[:, others], b.at(times)[:, others])
    # Different sources really give different arm latents.
    assert np.abs(a.at(times)[:, ra] - b.at(times)[:, ra]).max() > 1e-3


def test_lengths_shortest_and_pad(latent, clips):
    path_a, path_b, motion_a, motion_b = clips
    a = load_edit_source(path_a, latent, ["RA"])
    b = load_edit_source(path_b, latent, ["LA"])
    assert a.duration_s > b.duration_s
    t_short, _ = compose_latent(latent, "tiago_dual", {"RA": a, "LA": b}, a)
    assert t_short[-1] == pytest.approx(b.duration_s, abs=0.05 + 1e-9)
    t_pad, z_pad = compose_latent(latent, "tiago_dual", {"RA": a, "LA": b}, a, length="pad")
    assert t_pad[-1] == pytest.approx(a.duration_s, abs=0.05 + 1e-9)
    la = latent.segment_slice("LA")
    tail = t_pad > b.duration_s
    assert tail.sum() > 5
    np.testing.assert_allclose(z_pad[tail][:, la], np.repeat(b.z[-1:, la], tail.sum(), axis=0))
    with pytest.raises(MotionFormatError, match="unknown length mode 'longest'"):
        compose_latent(latent, "tiago_dual", {"RA": a}, b, length="longest")
    traj = compose_motion(latent, "tiago_dual", {"RA": a}, b, fps=10.0)
    np.testing.assert_allclose(np.diff(traj.t), 0.1)


def test_robot_trajectory_sources(tiny, latent, clips, tmp_path):
    path_a, path_b, motion_a, _ = clips
    rt = LatentRetargeter.from_checkpoint(tiny.latent)
    tiago = rt.retarget_motion(motion_a, "tiago_dual").save(tmp_path / "tiago.npz")
    kinova = rt.retarget_motion(motion_a, "kinova_gen3").save(tmp_path / "kinova.npz")
    # A tiago arm motion drives kinova's (only) arm.
    traj = edit_files(latent, "kinova_gen3", {"RA": tiago})
    assert traj.robot == "kinova_gen3" and traj.q.shape[1] == 7
    src = load_edit_source(tiago, latent, ["RA"])
    assert src.kind == "tiago_dual" and src.segments == ("LA", "RA")
    with pytest.raises(MotionFormatError, match="target kinova_gen3 has no segment TK"):
        edit_files(latent, "kinova_gen3", {"RA": tiago, "TK": path_b})
    with pytest.raises(MotionFormatError, match="robot kinova_gen3 has no segment.s. LA"):
        edit_files(latent, "tiago_dual", {"LA": kinova})
    # A robot source as the base: the segments it lacks are the standing pose (a warning).
    traj = edit_files(latent, "tiago_dual", {"RA": path_a}, base=kinova)
    assert traj.frames > 1


def test_missing_keypoints_are_reported(latent, clips, tmp_path):
    _, _, motion_a, _ = clips
    kp = np.array(motion_a.keypoints)
    kp[3, motion_a.names.index("r_wrist")] = np.nan
    bad = Motion(kp, motion_a.names, motion_a.fps, "holey").save_npz(tmp_path / "holey.npz")
    with pytest.raises(MotionFormatError, match=r"keypoints missing \(NaN\) in 1 frame"):
        load_edit_source(bad, latent, ["RA"])
    arms_only = Motion(motion_a.keypoints[:, 2:8], motion_a.names[2:8], motion_a.fps,
                       "arms only").save_npz(tmp_path / "arms.npz")
    with pytest.raises(MotionFormatError, match="missing keypoint"):
        load_edit_source(arms_only, latent, ["LL"])


def test_segment_specs():
    assert parse_segment_specs(["ra=a.bvh", "TK=b.npz"]) == {"RA": Path("a.bvh"),
                                                             "TK": Path("b.npz")}
    with pytest.raises(MotionFormatError, match="expected SEGMENT=FILE"):
        parse_segment_specs(["RA"])
    with pytest.raises(MotionFormatError, match="unknown segment 'HEAD'"):
        parse_segment_specs(["HEAD=x.bvh"])
    with pytest.raises(MotionFormatError, match="--segment RA given twice"):
        parse_segment_specs(["RA=a.bvh", "RA=b.bvh"])


def test_cli_edit(tiny, clips, tmp_path, capsys):
    from xcontrol.cli import main

    path_a, path_b, _, _ = clips
    out = tmp_path / "edit.npz"
    args = ["edit", "--target", "tiago_dual", "--segment", f"RA={path_a}", "--segment",
            f"LA={path_b}", "--length", "pad", "--fps", "10", "--checkpoint", str(tiny.latent),
            "--out", str(out)]
    assert main(args) == 0
    assert "wrote" in capsys.readouterr().out
    traj = JointTrajectory.load(out)
    assert traj.robot == "tiago_dual" and traj.method == "edit"
    np.testing.assert_allclose(np.diff(traj.t), 0.1)
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(args[:-2] + ["--out", str(tmp_path / "e2.npz"), "--target", "g1"]) == 2
    assert "lacks robot(s) g1" in capsys.readouterr().err
