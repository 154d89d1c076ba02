"""The driver, retarget and policy nodes: each ``run(cfg, session, stop)`` on a real loopback
Zenoh session pair, stopped by its event, with exact message counts and values."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from contextlib import contextmanager
from typing import Any

import numpy as np
import pytest
from tiny_models import tiny_models
from xcontrol.drivers.mock import MockDriver, MockDriverConfig

from xcontrol.bus import messages as msgs
from xcontrol.bus import qos
from xcontrol.bus.keys import Keys
from xcontrol.bus.messages import joint_names_hash
from xcontrol.bus.session import Publisher, Subscriber, publisher_for
from xcontrol.control.host import HostConfig
from xcontrol.human.synthetic import reaching_motion
from xcontrol.nodes import driver as driver_node
from xcontrol.nodes import policy as policy_node
from xcontrol.nodes import retarget as retarget_node
from xcontrol.nodes.driver import DriverNodeConfig, SequenceGate
from xcontrol.nodes.frames import AlignmentConfig, FrameEdge
from xcontrol.nodes.policy import PolicyNodeConfig
from xcontrol.nodes.retarget import RetargetConfig, RetargetPlan, RetargetSummary
from xcontrol.representation.skeleton import KEYPOINTS
from xcontrol.retarget.latent import LatentRetargeter
from xcontrol.robots.catalog import load_robot
from xcontrol.testing import loopback_sessions, wait_until

KEYS = Keys()
KINOVA = load_robot("kinova_gen3")
TIAGO = load_robot("tiago_dual")


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_models(tmp_path_factory.getbasetemp())


class Recorder:
    """Collects the messages of one key (thread-safe)."""

    def __init__(self, session: Any, key: str, msg_type: type) -> None:
        self.items: list[Any] = []
        self.times: list[int] = []
        self._lock = threading.Lock()
        self._sub = Subscriber(session, key, msg_type, self._add)

    def _add(self, m: Any) -> None:
        with self._lock:
            self.items.append(m)
            self.times.append(time.monotonic_ns())

    def snapshot(self) -> list[Any]:
        with self._lock:
            return list(self.items)


@contextmanager
def running(run: Callable[..., Any], cfg: Any, session: Any, **kw: Any):
    """Run a node in a thread; on exit stop it and keep its return value in ``box[0]``."""
    stop = threading.Event()
    box: list[Any] = []
    errors: list[BaseException] = []

    def target() -> None:
        try:
            box.append(run(cfg, session, stop, keys=KEYS, **kw))
        except BaseException as e:  # noqa: BLE001 - re-raised in the test thread
            errors.append(e)

    t = threading.Thread(target=target)
    t.start()
    try:
        yield box
    finally:
        stop.set()
        t.join(20.0)
        assert not t.is_alive(), "node did not stop"
        if errors:
            raise errors[0]


def driver_cfg(**kw: Any) -> DriverNodeConfig:
    base = dict(robot="kinova_gen3",
                driver={"type": "mock", "lag_s": 0.0, "latency_ticks": 0,
                        "initial_q": list(KINOVA.home), "gripper": True},
                host=HostConfig(rate_hz=250.0), workspace=False, state_rate_hz=50.0,
                status_rate_hz=5.0, stats_period_s=0.2)
    base.update(kw)
    return DriverNodeConfig(**base)


def mock_driver() -> MockDriver:
    cfg = MockDriverConfig(lag_s=0.0, latency_ticks=0, initial_q=tuple(KINOVA.home),
                           gripper=True)
    return MockDriver(cfg, limits=KINOVA.limits)


# ------------------------------------------------------------------ driver node
def test_sequence_gate_accepts_restarts_and_refuses_replays():
    gate = SequenceGate()
    assert [gate.map("a", t, s) for t, s in ((10, 0), (20, 1), (30, 2))] == [0, 1, 2]
    assert gate.map("a", 25, 1) == 2          # a replayed, older message: not above the last
    assert gate.map("a", 30, 2) == 2          # a duplicate
    assert gate.map("a", 40, 0) == 3          # the sender restarted: seq 0 again, newer stamp
    assert gate.restarts == 1
    assert gate.map("b", 5, 0) == 4           # another sender has its own sequence


def test_one_message_stamped_far_ahead_cannot_lock_a_sender_out():
    gate = SequenceGate()
    assert [gate.map("retarget", t, s) for t, s in ((10, 0), (20, 1))] == [0, 1]
    assert gate.map("retarget", 2**63 - 1, 2**64 - 1) == 2        # the forged message
    # The real stream goes on: refused until it is clearly a live stream of its own ...
    got = [gate.map("retarget", 30 + 10 * k, 2 + k) for k in range(6)]
    assert got[:2] == [2, 2] and got[2:] == [3, 4, 5, 6]
    assert gate.resyncs == 1
    # ... while an isolated replay of an old message is still refused.
    assert gate.map("retarget", 15, 1) == 6
    assert gate.map("retarget", 200, 9) == 7


def test_driver_node_follows_targets_publishes_and_holds():
    drv = mock_driver()
    goal = KINOVA.home + np.array([0.05, -0.04, 0.03, 0.02, -0.05, 0.04, 0.06])
    with loopback_sessions(2) as (a, b):
        states = Recorder(b, KEYS.state("kinova_gen3"), msgs.JointState)
        status = Recorder(b, KEYS.status("kinova_gen3"), msgs.RobotStatus)
        applied = Recorder(b, KEYS.applied("kinova_gen3"), msgs.AppliedCommand)
        stats = Recorder(b, KEYS.node_stats("driver_kinova_gen3"), msgs.NodeStats)
        pub = publisher_for(b, KEYS, "kinova_gen3", "target", sender="test")
        with running(driver_node.run, driver_cfg(), a, driver=drv) as box:
            assert pub.wait_matched(5.0)
            assert wait_until(lambda: len(states.snapshot()) > 0, 5.0)
            n = 60
            for i in range(n):
                q = KINOVA.home + (i + 1) / n * (goal - KINOVA.home)
                pub.put(msgs.JointTarget(robot="kinova_gen3", positions=q,
                                         names_hash=joint_names_hash(KINOVA.joint_names)))
                time.sleep(0.01)
            assert wait_until(lambda: np.abs(drv.true_position - goal).max() < 1e-3, 5.0)
            # Nothing new: the watchdog holds after command_timeout_s (0.1 s).
            assert wait_until(lambda: status.snapshot()[-1].state is msgs.RobotState.HOLD, 2.0)
        summary = box[0]
        # The final NodeStats is sent as the node stops; let it arrive.
        recv = "recv/robot/kinova_gen3/target"
        assert wait_until(lambda: dict(stats.snapshot()[-1].counters).get(recv) == n, 5.0), \
            stats.snapshot()[-1].counters
    # Two targets that land within one host tick (a loaded machine) leave the older superseded:
    # the slot holds the latest value, never a queue.
    accepted = summary.counters["accepted"]
    assert summary.targets == n and accepted + summary.counters.get("superseded", 0) == n
    assert accepted >= n // 2
    assert summary.counters["holds"] == 1 and summary.counters["rejected_sequence"] == 0
    seen = [s.state for s in status.snapshot()]
    assert seen[0] is msgs.RobotState.HOLD and msgs.RobotState.OK in seen
    assert seen[-1] is msgs.RobotState.HOLD and status.snapshot()[-1].holds == 1
    last = states.snapshot()[-1]
    assert last.joint_names == KINOVA.joint_names
    np.testing.assert_allclose(last.positions, goal, atol=1e-3)
    # Every applied command says which target it followed.
    final = [m for m in applied.snapshot() if np.allclose(m.requested, goal, atol=0, rtol=0)]
    assert final and np.allclose(final[-1].applied, goal, atol=1e-3)
    assert not any(m.limit_hit.any() for m in applied.snapshot())
    # The last NodeStats counts exactly what the node published.
    counters = dict(stats.snapshot()[-1].counters)
    assert counters["recv/robot/kinova_gen3/target"] == n
    assert counters["pub/robot/kinova_gen3/state"] == summary.published["robot/kinova_gen3/state"]
    assert counters["pub/robot/kinova_gen3/state"] == len(states.snapshot())


def test_driver_node_estop_latches_until_both_keys_release():
    drv = mock_driver()
    with loopback_sessions(2) as (a, b):
        status = Recorder(b, KEYS.status("kinova_gen3"), msgs.RobotStatus)
        target = publisher_for(b, KEYS, "kinova_gen3", "target", sender="test")
        glob = Publisher(b, KEYS.estop(), msgs.EStop, sender="test", qos=qos.ESTOP)
        mine = Publisher(b, KEYS.estop("kinova_gen3"), msgs.EStop, sender="test", qos=qos.ESTOP)
        with running(driver_node.run, driver_cfg(), a, driver=drv) as box:
            assert glob.wait_matched(5.0) and mine.wait_matched(5.0)
            assert wait_until(lambda: len(status.snapshot()) > 0, 5.0)
            glob.put(msgs.EStop(engage=True, reason="test stop"))
            assert wait_until(lambda: any(s.state is msgs.RobotState.ESTOP
                                          for s in status.snapshot()), 2.0)
            first = next(s for s in status.snapshot() if s.state is msgs.RobotState.ESTOP)
            assert first.detail == "global e-stop: test stop"
            # Two keys, two subscribers: their order is not the bus's promise, so the arm's own
            # e-stop goes second only once the first has latched.
            mine.put(msgs.EStop(engage=True, reason="arm stop"))
            assert wait_until(lambda: status.snapshot()[-1].detail == "robot e-stop: arm stop",
                              2.0)
            # Targets are ignored while latched.
            for _ in range(5):
                target.put(msgs.JointTarget(robot="kinova_gen3", positions=KINOVA.home,
                                            names_hash=joint_names_hash(KINOVA.joint_names)))
                time.sleep(0.02)
            glob.put(msgs.EStop(engage=False))
            time.sleep(0.2)
            assert status.snapshot()[-1].state is msgs.RobotState.ESTOP  # the arm's own holds
            mine.put(msgs.EStop(engage=False))
            assert wait_until(lambda: status.snapshot()[-1].state is msgs.RobotState.HOLD, 2.0)
        summary = box[0]
    assert summary.estops == 4
    assert summary.counters["estops"] == 1 and summary.counters["rejected_estop"] == 5
    assert summary.counters["accepted"] == 0
    np.testing.assert_allclose(drv.true_position, KINOVA.home, atol=1e-9)


def test_driver_node_applies_gripper_commands_and_rejects_foreign_joint_orders():
    drv = mock_driver()
    with loopback_sessions(2) as (a, b):
        status = Recorder(b, KEYS.status("kinova_gen3"), msgs.RobotStatus)
        grip = publisher_for(b, KEYS, "kinova_gen3", "gripper", sender="test")
        target = publisher_for(b, KEYS, "kinova_gen3", "target", sender="test")
        with running(driver_node.run, driver_cfg(), a, driver=drv) as box:
            assert grip.wait_matched(5.0) and target.wait_matched(5.0)
            grip.put(msgs.GripperCommand(robot="kinova_gen3", close=True))
            assert wait_until(lambda: drv.gripper_open is False, 2.0)
            grip.put(msgs.GripperCommand(robot="kinova_gen3", close=False))
            assert wait_until(lambda: drv.gripper_open is True, 2.0)
            for _ in range(3):  # the hash of another joint order
                target.put(msgs.JointTarget(robot="kinova_gen3", positions=KINOVA.home,
                                            names_hash=joint_names_hash(("a",) * 1 + ("b",))))
                time.sleep(0.02)
            assert wait_until(lambda: dict(status.snapshot()[-1].rejected).get("joint_names")
                              == 3, 2.0)
        summary = box[0]
    assert summary.grippers == 2 and summary.counters["accepted"] == 0


# ------------------------------------------------------------------ retarget node
def human_poses(n: int) -> list[np.ndarray]:
    motion = reaching_motion(1, fps=20.0, seed=4)
    index = [motion.names.index(k) for k in KEYPOINTS]
    return [np.asarray(motion.keypoints[i][index]) for i in range(n)]


def test_retarget_node_publishes_one_target_per_valid_pose(tiny):
    cfg = RetargetConfig(targets=("tiago_dual", "kinova_gen3"), human="operator",
                         checkpoint=tiny.latent, segments={"tiago_dual": ("RA",)},
                         stats_period_s=0.2)
    plan = RetargetPlan(cfg)
    poses = human_poses(6)
    conf = np.ones(len(KEYPOINTS))
    # The node sees poses 0, 1, 2, 4, 5 at least 0.1 s apart (the step bound's longest frame
    # interval), as this replay of its own per-frame path does.
    kept = [poses[i] for i in (0, 1, 2, 4, 5)]
    want = [plan.human_frame(p, conf, RetargetSummary(), float(i)).targets
            for i, p in enumerate(kept)]
    with loopback_sessions(2) as (a, b):
        got = {t: Recorder(b, KEYS.target(t), msgs.JointTarget) for t in cfg.targets}
        latents = Recorder(b, KEYS.latent("operator"), msgs.LatentPose)
        pub = Publisher(b, KEYS.human_pose("operator"), msgs.HumanPose, sender="cap",
                        qos=qos.POSE)
        with running(retarget_node.run, cfg, a) as box:
            assert pub.wait_matched(10.0)
            bad = poses[0].copy()
            bad[3, 0] = np.nan
            sent = [(p, True) for p in poses[:3]] + [(poses[3], False), (bad, True)] + \
                   [(p, True) for p in poses[4:]]
            for p, valid in sent:
                pub.put(msgs.HumanPose(source="operator", keypoints=p, confidence=conf,
                                       valid=valid, frame="world"))
                time.sleep(0.15)
            assert wait_until(lambda: len(got["kinova_gen3"].snapshot()) == 5, 3.0)
            time.sleep(0.2)
        summary = box[0]
    assert summary.frames == 7
    assert summary.published == {"tiago_dual": 5, "kinova_gen3": 5}
    assert summary.rejected == {"invalid": 1, "non_finite": 1}
    assert summary.paths == {"tiago_dual": "human", "kinova_gen3": "human"}
    for t in cfg.targets:
        msgs_t = got[t].snapshot()
        assert len(msgs_t) == 5
        for m, w in zip(msgs_t, want, strict=True):
            np.testing.assert_array_equal(m.positions, w[t])
            assert m.names_hash == joint_names_hash(load_robot(t).joint_names)
    # tiago_dual follows only its right arm; the left stays at home exactly.
    left = TIAGO.segment_slice("LA")
    for m in got["tiago_dual"].snapshot():
        np.testing.assert_array_equal(m.positions[left], TIAGO.home[left])
    assert len(latents.snapshot()) == 5
    # The synthetic human has every segment; the latent says so.
    assert latents.snapshot()[0].segments == ("LA", "RA", "TK", "LL", "RL")


def test_the_ik_polish_lowers_the_similarity_of_what_each_target_follows(tiny):
    import torch

    from xcontrol.errors import ConfigError
    from xcontrol.representation.metrics import similarity
    from xcontrol.retarget.ik import LATENT_IK_OMEGA
    from xcontrol.retarget.latent import human_motion_features

    base = dict(targets=("tiago_dual", "kinova_gen3"), human="op", checkpoint=tiny.latent,
                segments={"tiago_dual": ("RA",)})
    plain = RetargetPlan(RetargetConfig(**base))
    polished = RetargetPlan(RetargetConfig(**base, ik_iterations=5))
    conf = np.ones(len(KEYPOINTS))
    home = np.asarray(TIAGO.home)
    left = TIAGO.segment_slice("LA")
    for p in human_poses(4):
        a = plain.human_frame(p, conf, RetargetSummary()).targets
        b = polished.human_frame(p, conf, RetargetSummary()).targets
        _, feats = human_motion_features(p[None], KEYPOINTS, ("LA", "RA"))
        for robot, model, segs in ((TIAGO, "tiago_dual", ("RA",)),
                                   (KINOVA, "kinova_gen3", ("RA",))):
            def cost(q, robot=robot, segs=segs, feats=feats):
                with torch.no_grad():
                    f = robot.features(torch.tensor(q[None], dtype=torch.float32))
                return sum(float(similarity(feats, f, s, LATENT_IK_OMEGA)[0]) for s in segs)
            assert cost(b[model]) <= cost(a[model]) + 1e-6
            lim = robot.limits
            assert np.all(b[model] >= np.asarray(lim.lower) - 1e-9)
            assert np.all(b[model] <= np.asarray(lim.upper) + 1e-9)
        np.testing.assert_array_equal(b["tiago_dual"][left], home[left])   # not followed
    assert not np.array_equal(a["kinova_gen3"], b["kinova_gen3"])
    with pytest.raises(ConfigError, match=r"ik_iterations: must be an integer in \[0, 100\]"):
        RetargetConfig(**base, ik_iterations=-1)
    with pytest.raises(ConfigError, match="ik_iterations: only with a human source"):
        RetargetConfig(targets=("tiago_dual",), robot="kinova_gen3", ik_iterations=3)


def test_robots_named_apart_from_their_profile_retarget_like_the_profile(tiny):
    """Two deployment robots on one profile (robots.<name>.profile): each gets the profile's
    joints under its own name, equal to what the profile's own name gets."""
    poses = human_poses(3)
    conf = np.ones(len(KEYPOINTS))
    plain = RetargetPlan(RetargetConfig(targets=("kinova_gen3", "tiago_dual"), human="op",
                                        checkpoint=tiny.latent))
    named = RetargetPlan(RetargetConfig(
        targets=("left_gen3", "right_gen3", "tiago_dual"), human="op", checkpoint=tiny.latent,
        segments={"left_gen3": ("RA",)},
        profiles={"left_gen3": "kinova_gen3", "right_gen3": "kinova_gen3"}))
    for p in poses:
        a = plain.human_frame(p, conf, RetargetSummary()).targets
        b = named.human_frame(p, conf, RetargetSummary()).targets
        assert set(b) == {"left_gen3", "right_gen3", "tiago_dual"}
        for t in ("left_gen3", "right_gen3"):
            np.testing.assert_array_equal(b[t], a["kinova_gen3"])
        np.testing.assert_array_equal(b["tiago_dual"], a["tiago_dual"])
    assert named.hashes["left_gen3"] == joint_names_hash(KINOVA.joint_names)


def test_a_mirrored_robot_named_apart_from_its_profile_uses_its_own_frames(tiny):
    q_src = KINOVA.home + np.array([0.3, -0.2, 0.1, -0.3, 0.2, 0.1, -0.1])

    def edge(src: str) -> AlignmentConfig:
        return AlignmentConfig(frames=(FrameEdge(from_frame=f"{src}/base",
                                                 to_frame="tiago_dual/shoulder_RA",
                                                 rpy=(0.0, np.pi / 2, 0.0)),))

    frames = {}
    for src, profiles in (("kinova_gen3", {}), ("arm", {"arm": "kinova_gen3"})):
        for label, alignment in (("latent", AlignmentConfig()), ("aligned", edge(src))):
            plan = RetargetPlan(RetargetConfig(targets=("tiago_dual",), robot=src,
                                               checkpoint=tiny.latent, alignment=alignment,
                                               profiles=profiles,
                                               via="embedding" if label == "latent" else None))
            assert plan.paths == {"tiago_dual": "latent" if label == "latent" else "keypoints"}
            frames[src, label] = plan.robot_frame(q_src, RetargetSummary()).targets
    for label in ("latent", "aligned"):
        np.testing.assert_array_equal(frames["arm", label]["tiago_dual"],
                                      frames["kinova_gen3", label]["tiago_dual"])
    assert not np.array_equal(frames["arm", "latent"]["tiago_dual"],
                              frames["arm", "aligned"]["tiago_dual"])


def test_the_policy_node_serves_a_robot_named_apart_from_its_profile(tiny):
    runners = policy_node.build_runners(PolicyNodeConfig(
        robot="arm", checkpoint=tiny.latent, policy=tiny.policy,
        profiles={"arm": "kinova_gen3"}))
    (runner,) = runners.values()
    assert runner.robot.name == "kinova_gen3"
    # Goals in the deployment's frames of "arm" resolve (its base is the profile's base).
    p = runner.to_body([0.4, 0.0, 0.4], frame="arm/base")
    np.testing.assert_allclose(p, runner.to_body([0.4, 0.0, 0.4], frame="base"))


def test_retarget_node_mirrors_a_robot_with_and_without_alignment(tiny):
    names_hash = joint_names_hash(KINOVA.joint_names)
    q_src = KINOVA.home + np.array([0.3, -0.2, 0.1, -0.3, 0.2, 0.1, -0.1])
    aligned = AlignmentConfig(frames=(FrameEdge(from_frame="kinova_gen3/base",
                                                to_frame="tiago_dual/shoulder_RA",
                                                rpy=(0.0, np.pi / 2, 0.0)),))
    turned = AlignmentConfig(frames=(FrameEdge(from_frame="kinova_gen3/base",
                                               to_frame="tiago_dual/shoulder_RA",
                                               rpy=(0.0, np.pi / 2, np.pi / 2)),))
    results = {}
    for label, alignment in (("latent", AlignmentConfig()), ("aligned", aligned),
                             ("turned", turned), ("profiles", AlignmentConfig())):
        cfg = RetargetConfig(targets=("tiago_dual",), robot="kinova_gen3",
                             checkpoint=tiny.latent, segments={"tiago_dual": ("RA",)},
                             alignment=alignment, max_rate_hz=100.0,
                             via="embedding" if label == "latent" else None)
        frame = RetargetPlan(cfg).robot_frame(q_src, RetargetSummary())
        expected = frame.targets["tiago_dual"]
        with loopback_sessions(2) as (a, b):
            got = Recorder(b, KEYS.target("tiago_dual"), msgs.JointTarget)
            pub = publisher_for(b, KEYS, "kinova_gen3", "state", sender="drv")
            with running(retarget_node.run, cfg, a) as box:
                assert pub.wait_matched(10.0)
                for _ in range(4):
                    pub.put(msgs.JointState(robot="kinova_gen3", positions=q_src,
                                            velocities=np.zeros(7), names_hash=names_hash))
                    time.sleep(0.05)
                pub.put(msgs.JointState(robot="kinova_gen3", positions=q_src[:6],
                                        velocities=np.zeros(6), names_hash=1))
                assert wait_until(lambda got=got: len(got.snapshot()) >= 4, 3.0)
                time.sleep(0.2)
            summary = box[0]
        assert summary.frames == 5 and summary.rejected == {"joint_names": 1}
        assert summary.paths == {"tiago_dual": "latent" if label == "latent" else "keypoints"}
        assert len(got.snapshot()) == 4
        for m in got.snapshot():
            np.testing.assert_array_equal(m.positions, expected)
        results[label] = expected
    left = TIAGO.segment_slice("LA")
    for q in results.values():
        np.testing.assert_array_equal(q[left], TIAGO.home[left])
    # The alignment's rotation changes what the TIAGo does.
    assert np.abs(results["aligned"] - results["turned"]).max() > 1e-3
    # Without an alignment the keypoints go through unrotated: the profiles' body frames.
    rt = LatentRetargeter.from_checkpoint(tiny.latent)
    expect = rt.robot_to("kinova_gen3", q_src[None], ["tiago_dual"], via="keypoints")
    right = TIAGO.segment_slice("RA")
    np.testing.assert_allclose(results["profiles"][right], expect["tiago_dual"][0][right],
                               rtol=0, atol=1e-5)


def test_retarget_config_refuses_bad_fields():
    with pytest.raises(Exception, match="give exactly one input"):
        RetargetConfig(targets=("tiago_dual",))
    with pytest.raises(Exception, match="cannot be its own target"):
        RetargetConfig(targets=("kinova_gen3",), robot="kinova_gen3")
    with pytest.raises(Exception, match=r"segments\.g1: not one of the targets"):
        RetargetConfig(targets=("tiago_dual",), human="op", segments={"g1": ("RA",)})
    with pytest.raises(Exception, match="via: only with a robot source"):
        RetargetConfig(targets=("tiago_dual",), human="op", via="keypoints")
    with pytest.raises(Exception, match="via: must be one of embedding, keypoints"):
        RetargetConfig(targets=("tiago_dual",), robot="kinova_gen3", via="joints")


# ------------------------------------------------------------------ policy node
def test_policy_node_runs_a_sequence_and_reports_each_goal(tiny, tmp_path):
    seq = tmp_path / "seq.yaml"
    seq.write_text("on_failure: continue\nsteps:\n"
                   "  - {reach: [0.45, -0.05, 0.40], frame: base, horizon: 0.4}\n"
                   "  - {gripper: close, hold: 0.1}\n"
                   "  - {reach: [0.40, 0.10, 0.45], frame: base, horizon: 0.4}\n"
                   "  - {gripper: open, hold: 0.1}\n")
    drv = mock_driver()
    pcfg = PolicyNodeConfig(robot="kinova_gen3", checkpoint=tiny.latent, policy=tiny.policy,
                            sequence=seq, tolerance_m=0.5, settle_s=0.2, stats_period_s=0.2,
                            max_speed_fraction=1.0)
    with loopback_sessions(3) as (a, b, c):
        results = Recorder(c, KEYS.goal_result("kinova_gen3"), msgs.GoalResult)
        grips = Recorder(c, KEYS.gripper("kinova_gen3"), msgs.GripperCommand)
        targets = Recorder(c, KEYS.target("kinova_gen3"), msgs.JointTarget)
        goal_pub = publisher_for(c, KEYS, "kinova_gen3", "goal", sender="cli")
        with running(driver_node.run, driver_cfg(), a, driver=drv), \
                running(policy_node.run, pcfg, b) as box:
            assert wait_until(lambda: len(results.snapshot()) == 4, 30.0)
            assert goal_pub.wait_matched(5.0)
            goal_pub.put(msgs.Goal(robot="kinova_gen3", arm="RA", position=[3.0, 0.0, 0.4],
                                   frame="base", horizon_s=0.5, goal_id=77))
            assert wait_until(lambda: len(results.snapshot()) == 5, 10.0)
            goal_pub.put(msgs.Goal(robot="kinova_gen3", arm="LA", position=[0.4, 0.0, 0.4],
                                   frame="base", horizon_s=0.5, goal_id=78))
            assert wait_until(lambda: len(results.snapshot()) == 6, 10.0)
        summary = box[0]
    res = results.snapshot()
    assert [r.goal_id for r in res[:4]] == [0, 1, 2, 3]
    assert res[1].reached and res[1].reason == "gripper close"
    assert res[3].reached and res[3].reason == "gripper open"
    for r in (res[0], res[2]):
        assert r.reached == (r.final_distance_m <= 0.5)
    second = summary.outcomes[2]
    assert second.kind == "reach" and second.policy_error_m is not None
    assert second.distance_m == pytest.approx(res[2].final_distance_m)
    assert [g.close for g in grips.snapshot()] == [True, False]
    assert drv.gripper_open is True
    assert len(targets.snapshot()) == summary.targets > 2 * 20   # two 0.4 s rollouts at 50 Hz
    by_id = {r.goal_id: r for r in res[4:]}
    assert len(res) == 6 and set(by_id) == {77, 78}
    assert not by_id[77].reached and "unreachable" in by_id[77].reason
    assert not by_id[78].reached and "arm LA is not served" in by_id[78].reason
    assert summary.sequence_done


def test_policy_node_reports_a_missing_robot_state(tiny, tmp_path):
    seq = tmp_path / "one.yaml"
    seq.write_text("steps:\n  - {reach: [0.45, -0.05, 0.40], horizon: 0.4}\n"
                   "  - {gripper: close}\n")
    pcfg = PolicyNodeConfig(robot="kinova_gen3", checkpoint=tiny.latent, policy=tiny.policy,
                            sequence=seq, start_timeout_s=0.3)
    with loopback_sessions(2) as (a, b):
        results = Recorder(b, KEYS.goal_result("kinova_gen3"), msgs.GoalResult)
        with running(policy_node.run, pcfg, a) as box:
            assert wait_until(lambda: len(results.snapshot()) == 2, 10.0)
        summary = box[0]
    assert [r.reached for r in results.snapshot()] == [False, False]
    assert all("no joint state from kinova_gen3 within 0.3 s" in r.reason
               for r in results.snapshot())
    assert summary.targets == 0


def test_frames_of_a_robot_put_the_shoulder_at_its_home_keypoint():
    from xcontrol.nodes.frames import frame_graph

    graph = frame_graph(AlignmentConfig(), [KINOVA, TIAGO])
    kp = TIAGO.keypoints_single(TIAGO.home)
    shoulder = kp[TIAGO.keypoint_names.index("r_shoulder")]
    np.testing.assert_allclose(graph.apply("tiago_dual/shoulder_RA", "tiago_dual/body",
                                           np.zeros(3)), shoulder, atol=1e-12)
    # kinova base z (up) is body x (forward): p_base = R(rpy) p_body.
    np.testing.assert_allclose(graph.apply("kinova_gen3/body", "kinova_gen3/base",
                                           np.array([1.0, 0.0, 0.0])), [0.0, 0.0, 1.0],
                               atol=1e-12)
    with pytest.raises(Exception, match="no chain of transforms"):
        graph.transform("kinova_gen3/body", "tiago_dual/body")


@pytest.mark.parametrize("q, expect_rows", [
    (np.array([[0.0, 0.0], [0.01, 0.0], [0.02, 0.01]]), 3),      # slow already: unchanged
    (np.array([[0.0, 0.0], [0.5, 0.0]]), 26),                    # 0.5 rad at 1 rad/s: 0.5 s
    (np.array([[0.0, 0.0], [0.0, -0.2], [0.0, -0.2]]), 12),      # 0.2 rad, then a hold step
])
def test_retime_keeps_every_joint_under_the_speed_limit(q, expect_rows):
    from xcontrol.nodes.policy import retime

    dt, vel = 0.02, np.array([1.0, 1.0])
    out = retime(q, dt, vel, 1.0)
    assert out.shape == (expect_rows, 2)
    np.testing.assert_array_equal(out[0], q[0])
    np.testing.assert_array_equal(out[-1], q[-1])
    speed = np.abs(np.diff(out, axis=0)) / dt
    assert (speed <= vel + 1e-9).all()
    if expect_rows == len(q):
        np.testing.assert_allclose(out, q)
