"""Retargeting: the latent path, the IK baseline, the CLI and the evaluation table."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from xcontrol.cli import main
from xcontrol.errors import CheckpointError, MotionFormatError
from xcontrol.human.motion import Motion
from xcontrol.human.synthetic import reaching_motion
from xcontrol.representation import metrics
from xcontrol.representation.skeleton import KEYPOINTS
from xcontrol.retarget.ik import IKRetargeter
from xcontrol.retarget.latent import LatentRetargeter, human_motion_features
from xcontrol.retarget.trajectory import JointTrajectory
from xcontrol.robots.catalog import load_robot
from xcontrol.training.config import BatchConfig, EvalConfig, ModelConfig, TrainConfig
from xcontrol.training.latent import train_latent
from xcontrol.training.progress import Progress


class _Quiet:
    def write(self, s):
        pass

    def flush(self):
        pass


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    out = tmp_path_factory.mktemp("ck") / "tiny.pt"
    cfg = TrainConfig(robots=("tiago_dual", "kinova_gen3"), steps=4, checkpoint_every=4,
                      batch=BatchConfig(human=64, robot=64, triplets=128, temporal=16),
                      model=ModelConfig(hidden=32, layers=3, mask_absent=True),
                      eval=EvalConfig(every=4, poses=32))
    train_latent(cfg, out, progress=Progress(4, stream=_Quiet()))
    return out


@pytest.fixture(scope="module")
def motion_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("m") / "reach.npz"
    reaching_motion(2, fps=20.0, seed=3).slice(0, 30).save_npz(path)
    return path


def test_latent_retarget_motion_gives_joints_inside_limits(checkpoint):
    rt = LatentRetargeter.from_checkpoint(checkpoint)
    motion = reaching_motion(1, fps=20.0, seed=1)
    traj = rt.retarget_motion(motion, "kinova_gen3")
    lim = rt.robots["kinova_gen3"].limits
    assert traj.q.shape == (motion.frames, 7)
    assert (traj.q >= lim.lower - 1e-9).all() and (traj.q <= lim.upper + 1e-9).all()
    np.testing.assert_allclose(traj.t, motion.timestamps)


def test_ik_baseline_matches_the_human_better_than_the_home_pose():
    robot = load_robot("kinova_gen3", dtype=torch.float64)
    motion = reaching_motion(1, fps=10.0, seed=2).slice(0, 6)
    _, feats = human_motion_features(motion.keypoints, motion.names, robot.segment_names)
    feats = {s: f for s, f in feats.items() if s in robot.segment_names}
    q = IKRetargeter(robot, iters_first=60, iters=15).solve_sequence(feats)
    with torch.no_grad():
        fit = robot.features(torch.tensor(q))
        home = robot.features(torch.tensor(np.repeat(robot.home[None], len(q), 0)))
    assert metrics.nds(feats, fit) < 0.5 * metrics.nds(feats, home)
    assert metrics.limb_angle_deg(feats, fit) < metrics.limb_angle_deg(feats, home)
    lim = robot.limits
    assert (q >= lim.lower - 1e-9).all() and (q <= lim.upper + 1e-9).all()


def test_latent_seeded_ik_never_ends_worse_than_its_seeds():
    """Each frame's seed is one of the candidates the optimizer starts from, so the frame's S
    can only go down from the seed's (a deliberately poor seed here: the home pose)."""
    from xcontrol.errors import XControlError
    from xcontrol.representation.metrics import similarity

    robot = load_robot("kinova_gen3", dtype=torch.float64)
    motion = reaching_motion(1, fps=10.0, seed=3).slice(0, 5)
    _, feats = human_motion_features(motion.keypoints, motion.names, robot.segment_names)
    feats = {s: f for s, f in feats.items() if s in robot.segment_names}
    seeds = np.repeat(np.asarray(robot.home)[None], motion.frames, 0)
    ik = IKRetargeter(robot, iters_first=10, iters=5)
    q = ik.solve_sequence(feats, seeds=seeds)

    def cost(qq):
        with torch.no_grad():
            f = robot.features(torch.tensor(qq))
            return sum(similarity(feats, f, s, 1.0) for s in robot.segment_names).numpy()

    assert np.all(cost(q) <= cost(seeds) + 1e-9)
    assert cost(q).mean() < 0.5 * cost(seeds).mean()
    with pytest.raises(XControlError, match=r"seeds must be \(5, 7\)"):
        ik.solve_sequence(feats, seeds=seeds[:3])


def test_ik_omega_trades_hand_position_for_limb_direction():
    """The EE weight moves the optimum along the trade-off: from the same starts, a higher omega
    ends with the hand closer and the limbs further from the human's (tiago_dual's arm has other
    proportions than a human's, so both cannot match at once)."""
    robot = load_robot("tiago_dual", dtype=torch.float64)
    motion = reaching_motion(1, fps=10.0, seed=2).slice(0, 4)
    _, feats = human_motion_features(motion.keypoints, motion.names, ("RA",))
    feats = {"RA": feats["RA"]}
    seeds = np.repeat(np.asarray(robot.home)[None], motion.frames, 0)
    out = {}
    for omega in (0.1, 3.0):
        q = IKRetargeter(robot, omega=omega, iters_first=60, iters=30).solve_sequence(
            feats, seeds=seeds)
        with torch.no_grad():
            fit = robot.features(torch.tensor(q))
        out[omega] = (metrics.nds(feats, fit, ("RA",)), metrics.limb_angle_deg(feats, fit,
                                                                               ("RA",)))
    assert out[3.0][0] < out[0.1][0]      # hand closer
    assert out[3.0][1] > out[0.1][1]      # limbs further


def test_ik_from_a_single_arm_source_leaves_the_other_segments_at_their_start():
    """kinova_gen3 -> tiago_dual: only RA is constrained; LA stays where the optimization
    started (home), and RA still moves towards the source."""
    tiago = load_robot("tiago_dual", dtype=torch.float64)
    kinova = load_robot("kinova_gen3", dtype=torch.float64)
    g = torch.Generator().manual_seed(5)
    with torch.no_grad():
        src = kinova.features(kinova.sample(4, g))
    q = IKRetargeter(tiago, iters_first=20, iters=5, starts=1).solve_sequence(src)
    home = np.asarray(tiago.home)
    sl = tiago.segment_slice("LA")
    np.testing.assert_allclose(q[:, sl], np.repeat(home[None, sl], 4, 0), atol=1e-9)
    with torch.no_grad():
        fit = tiago.features(torch.tensor(q))
        rest = tiago.features(torch.tensor(np.repeat(home[None], 4, 0)))
    # The first frame starts from home: the optimization can only lower its S.
    assert (metrics.similarity(src, fit, "RA", 1.0)[0]
            < metrics.similarity(src, rest, "RA", 1.0)[0])


def test_motion_missing_required_keypoints_names_them():
    names = tuple(k for k in KEYPOINTS if k not in ("r_elbow", "r_wrist"))
    m = Motion(keypoints=np.zeros((3, len(names), 3)), names=names, fps=10.0, source="clip.bvh")
    with pytest.raises(MotionFormatError, match=r"clip\.bvh: missing keypoint\(s\) r_elbow, "
                                                r"r_wrist"):
        human_motion_features(m.keypoints, m.names, ("RA",), m.source)


def test_checkpoint_lacking_the_robot_names_file_and_robots(checkpoint):
    with pytest.raises(CheckpointError, match=r"tiny\.pt.*lacks robot\(s\) g1.*tiago_dual"):
        LatentRetargeter.from_checkpoint(checkpoint, require_robots=("g1",))


def test_retarget_cli_writes_and_refuses_to_overwrite(checkpoint, motion_file, tmp_path, capsys):
    out = tmp_path / "t.npz"
    args = ["retarget", "--motion", str(motion_file), "--target", "tiago_dual",
            "--checkpoint", str(checkpoint), "--out", str(out)]
    assert main(args) == 0
    traj = JointTrajectory.load(out)
    assert traj.robot == "tiago_dual" and traj.frames == 30 and traj.method == "latent"
    mtime = out.stat().st_mtime_ns
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert out.stat().st_mtime_ns == mtime
    # Robot to robot: the TIAGo trajectory drives the Kinova.
    out2 = tmp_path / "k.npz"
    assert main(["retarget", "--motion", str(out), "--source", "tiago_dual", "--target",
                 "kinova_gen3", "--checkpoint", str(checkpoint), "--out", str(out2)]) == 0
    by_kp = JointTrajectory.load(out2)
    assert by_kp.q.shape == (30, 7) and by_kp.method == "latent/keypoints"
    rt = LatentRetargeter.from_checkpoint(checkpoint)
    np.testing.assert_array_equal(by_kp.q, rt.robot_to("tiago_dual", traj.q, ["kinova_gen3"],
                                                       via="keypoints")["kinova_gen3"])
    out3 = tmp_path / "e.npz"
    assert main(["retarget", "--motion", str(out), "--source", "tiago_dual", "--target",
                 "kinova_gen3", "--checkpoint", str(checkpoint), "--out", str(out3),
                 "--via", "embedding"]) == 0
    by_er = JointTrajectory.load(out3)
    assert by_er.method == "latent/embedding"
    np.testing.assert_array_equal(by_er.q, rt.robot_to("tiago_dual", traj.q, ["kinova_gen3"],
                                                       via="embedding")["kinova_gen3"])
    assert main(["retarget", "--motion", str(motion_file), "--target", "kinova_gen3",
                 "--checkpoint", str(checkpoint), "--out", str(tmp_path / "h.npz"),
                 "--via", "keypoints"]) == 2
    assert "--via applies to a robot --source" in capsys.readouterr().err
    assert main(["retarget", "--motion", str(out), "--source", "tiago_dual", "--target",
                 "kinova_gen3", "--checkpoint", str(checkpoint), "--out", str(tmp_path / "x.npz"),
                 "--method", "ik"]) == 2
    assert "supports --method latent only, not ik" in capsys.readouterr().err


def test_retarget_cli_latent_seeded_ik(checkpoint, motion_file, tmp_path):
    out = tmp_path / "k.npz"
    assert main(["retarget", "--motion", str(motion_file), "--target", "kinova_gen3",
                 "--checkpoint", str(checkpoint), "--out", str(out),
                 "--method", "latent+ik"]) == 0
    traj = JointTrajectory.load(out)
    assert traj.method == "latent+ik" and traj.q.shape == (30, 7)
    lim = load_robot("kinova_gen3").limits
    assert (traj.q >= lim.lower - 1e-9).all() and (traj.q <= lim.upper + 1e-9).all()


def test_eval_retarget_json_has_the_table_fields(checkpoint, motion_file, capsys):
    assert main(["eval", "retarget", "--motion", str(motion_file), "--targets", "kinova_gen3",
                 "--method", "latent,ik,latent+ik", "--checkpoint", str(checkpoint),
                 "--max-frames", "5", "--ik-iters", "5", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rows = {r["method"]: r for r in out["results"]}
    assert set(rows) == {"latent", "ik", "latent+ik"}
    for r in rows.values():
        for key in ("source", "target", "frames", "rs", "limb_deg", "nds", "nvs", "ms_per_frame"):
            assert key in r
        assert r["frames"] == 5 and r["source"] == "human" and r["target"] == "kinova_gen3"
    # The optimizer beats an untrained 4-step model on the metric it optimizes, and seeding
    # it with that model's output still polishes it.
    assert rows["ik"]["nds"] < rows["latent"]["nds"]
    assert rows["latent+ik"]["nds"] < rows["latent"]["nds"]


def test_eval_retarget_segments_scores_only_those(checkpoint, motion_file, capsys):
    def run(*extra):
        assert main(["eval", "retarget", "--motion", str(motion_file), "--targets", "tiago_dual",
                     "--checkpoint", str(checkpoint), "--max-frames", "6", "--json",
                     *extra]) == 0
        return json.loads(capsys.readouterr().out)["results"][0]

    both, right, left = run(), run("--segments", "RA"), run("--segments", "LA")
    assert both["segments"] == ["LA", "RA"] and right["segments"] == ["RA"]
    # Limb angles average over limbs: both arms' mean is the mean of the two arms'.
    assert both["limb_deg"] == pytest.approx((right["limb_deg"] + left["limb_deg"]) / 2,
                                             abs=1e-4)
    assert main(["eval", "retarget", "--motion", str(motion_file), "--targets", "tiago_dual",
                 "--checkpoint", str(checkpoint), "--segments", "LL"]) == 2
    assert "do not share segment(s) LL; they share LA, RA" in capsys.readouterr().err
    assert main(["eval", "retarget", "--motion", str(motion_file), "--targets", "tiago_dual",
                 "--checkpoint", str(checkpoint), "--segments", "RX"]) == 2
    assert "unknown segment(s) RX" in capsys.readouterr().err


def test_missing_checkpoint_file_is_named(tmp_path, motion_file, capsys):
    missing = tmp_path / "nope.pt"
    assert main(["retarget", "--motion", str(motion_file), "--target", "tiago_dual",
                 "--checkpoint", str(missing), "--out", str(tmp_path / "x.npz")]) == 2
    assert "nope.pt" in capsys.readouterr().err


def test_keypoint_features_of_body_frame_keypoints_are_the_human_encoder_input():
    from xcontrol.representation.features import (
        SEGMENT_SLICES,
        human_body_frame,
        standing_features,
        to_body_frame,
    )
    from xcontrol.retarget.latent import keypoint_features

    motion = reaching_motion(1, fps=10.0, seed=4).slice(0, 5)
    flat, _ = human_motion_features(motion.keypoints, motion.names, ("LA", "RA"))
    kp = torch.tensor(motion.keypoints, dtype=torch.float64)
    body = to_body_frame(kp, *human_body_frame(kp, motion.names))
    got = keypoint_features(body, motion.names, ("LA", "RA", "TK", "LL", "RL"))
    assert got.dtype == torch.float32 and got.shape == flat.shape
    torch.testing.assert_close(got, flat, rtol=0, atol=1e-6)
    # Segments not given take the standing pose, as for a motion that lacks them.
    arms = keypoint_features(body, motion.names, ("RA",))
    standing = standing_features().to(torch.float32).expand_as(flat)
    ra = SEGMENT_SLICES["RA"]
    torch.testing.assert_close(arms[:, ra], flat[:, ra], rtol=0, atol=1e-6)
    others = torch.ones(flat.shape[1], dtype=torch.bool)
    others[ra] = False
    torch.testing.assert_close(arms[:, others], standing[:, others], rtol=0, atol=1e-6)


def test_a_robot_source_through_its_keypoints_is_the_human_path_on_its_fk(checkpoint):
    from xcontrol.retarget.latent import keypoint_features

    rt = LatentRetargeter.from_checkpoint(checkpoint)
    kinova = rt.robots["kinova_gen3"]
    q = kinova.sample(6, torch.Generator().manual_seed(0)).numpy()
    via_kp = rt.robot_to("kinova_gen3", q, ["tiago_dual"], via="keypoints")["tiago_dual"]
    kp = kinova.keypoints(torch.as_tensor(q, dtype=kinova.dtype))
    expect = rt.human_to(keypoint_features(kp, kinova.keypoint_names, ("RA",)), ["tiago_dual"])
    np.testing.assert_array_equal(via_kp, expect["tiago_dual"])
    via_er = rt.robot_to("kinova_gen3", q, ["tiago_dual"])["tiago_dual"]
    assert not np.allclose(via_er, via_kp)
    with pytest.raises(ValueError, match="via must be one of embedding, keypoints"):
        rt.robot_to("kinova_gen3", q, ["tiago_dual"], via="joints")


def test_eval_retarget_robot_source_rows_name_their_path(checkpoint, motion_file, capsys):
    base = ["eval", "retarget", "--motion", str(motion_file), "--targets", "tiago_dual",
            "--source", "kinova_gen3", "--checkpoint", str(checkpoint), "--max-frames", "4"]
    assert main([*base, "--via", "embedding,keypoints", "--method", "latent,ik",
                 "--json"]) == 0
    rows = json.loads(capsys.readouterr().out)["results"]
    assert sorted((r["method"], r["via"]) for r in rows) == [
        ("ik", ""), ("latent", "embedding"), ("latent", "keypoints")]
    assert all(r["source"] == "kinova_gen3" and r["segments"] == ["RA"] for r in rows)
    assert main([*base, "--via", "keypoints"]) == 0
    assert "latent/kp" in capsys.readouterr().out
    assert main([*base, "--via", "joints"]) == 2
    assert "--via: unknown path(s) joints" in capsys.readouterr().err
    human = ["eval", "retarget", "--motion", str(motion_file), "--targets", "tiago_dual",
             "--checkpoint", str(checkpoint), "--via", "keypoints"]
    assert main(human) == 2
    assert "--via applies to a robot --source" in capsys.readouterr().err
