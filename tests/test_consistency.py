"""Temporal consistency of the retarget node (TargetFollower) on the real TIAGo++ and Gen3
models, fed joint vectors as the latent decoder's per-frame output."""

from __future__ import annotations

import math
from dataclasses import replace
from functools import cache

import numpy as np
import pytest

from xcontrol.control.timing import FakeClock
from xcontrol.control.types import HostStatus, JointTarget
from xcontrol.errors import ConfigError
from xcontrol.nodes.driver import DriverNodeConfig, build_host
from xcontrol.retarget.consistency import ConsistencyConfig, TargetFollower, follow_sequence
from xcontrol.robots.catalog import load_robot
from xcontrol.robots.keepout import arm_points, arm_rows, penetration

DT = 1.0 / 30.0
CFG = ConsistencyConfig()


def follower(robot: str, **cfg) -> TargetFollower:
    m = load_robot(robot)
    return TargetFollower(m, m.segment_names, np.asarray(m.limits.velocity),
                          replace(CFG, **cfg))


def run(f: TargetFollower, stream, dt: float = DT) -> np.ndarray:
    return np.array([f.step(q, dt) for q in stream])


def wrist(robot: str, q: np.ndarray, seg: str = "RA") -> np.ndarray:
    return load_robot(robot).ee_single(q, seg)


@cache
def host_feasible(robot: str):
    """The driver host's feasible set, built as the driver node builds it."""
    host, _ = build_host(DriverNodeConfig(robot=robot, driver={"type": "mock"}),
                         clock=FakeClock())
    assert host.feasible is not None
    return host.feasible


def needed_push(robot: str, q: np.ndarray) -> float:
    """How far the deepest checked arm point of ``q`` is inside the inflated volumes, plus the
    follower's slack: the least distance that point has to move to get out [m]."""
    m = load_robot(robot)
    ko = m.profile.keep_out
    rows, _ = arm_rows(m.keypoint_names, m.segment_names)
    depth, _, _ = penetration(arm_points(m.keypoints_single(q), rows, ko.hand_m), ko.lower,
                              ko.upper)
    return float(depth.max()) + CFG.keep_out_slack_m


def step_bound(robot: str, dt: float) -> np.ndarray:
    v = np.asarray(load_robot(robot).limits.velocity)
    return CFG.velocity_fraction * v * min(dt, CFG.max_dt_s)


# ------------------------------------------------------------------------------- null space
@pytest.mark.parametrize("robot, joint", [("kinova_gen3", "joint_7"),
                                          ("tiago_dual", "arm_right_7_joint")])
def test_null_space_joint_is_held_with_the_small_prior(robot, joint) -> None:
    m = load_robot(robot)
    j = m.joint_names.index(joint)
    _, jac = m.keypoint_jacobian_single(m.home)
    assert np.abs(jac[..., j]).max() < 1e-12            # the wrist roll moves no keypoint
    # The decoder leaves it free: it sweeps +-1.5 rad at 1.5 Hz while nothing else changes.
    stream = np.tile(m.home, (60, 1))
    stream[:, j] += 1.5 * np.sin(2 * math.pi * np.arange(60) / 20)
    frac = CFG.prior_weight ** 2 / (CFG.step_weight ** 2 + CFG.prior_weight ** 2)
    bound = step_bound(robot, DT)[j]
    f = follower(robot)
    out = run(f, stream)
    np.testing.assert_array_equal(out[0], stream[0])    # the first frame is the latent
    for k in range(1, len(out)):
        step = out[k, j] - out[k - 1, j]
        pull = stream[k, j] - out[k - 1, j]
        assert abs(step) <= frac * abs(pull) + 1e-12, k   # at most the prior's fraction
        assert abs(step) <= bound * (1 + 1e-12), k
        assert step * pull >= 0.0                         # towards the latent output
    np.testing.assert_allclose(np.delete(out, j, axis=1), np.delete(stream, j, axis=1),
                               atol=1e-9)
    kp = np.array([m.keypoints_single(q) for q in out])
    np.testing.assert_allclose(kp, np.broadcast_to(m.keypoints_single(m.home), kp.shape),
                               atol=1e-9)
    assert np.ptp(out[:, j]) < 0.25 * np.ptp(stream[:, j])


# ----------------------------------------------------------------------------- redundancy
def test_redundant_branch_is_kept_when_the_latent_alternates() -> None:
    # Gen3 with joint 2 at 0: the joint 1 and joint 3 axes line up, so counter-rotating them
    # by +-0.5 rad moves the keypoints by about a centimetre only (the shoulder sits 5 mm off
    # the joint-1 axis, the joint-3 axis 1 mm off it). A decoder that flips between the two
    # branches every frame asks for 1 rad swings of two joints for nothing.
    robot = "kinova_gen3"
    m = load_robot(robot)
    q0 = m.home.copy()
    q0[1] = 0.0
    a, b = q0.copy(), q0.copy()
    a[0], a[2] = q0[0] + 0.5, q0[2] - 0.5
    b[0], b[2] = q0[0] - 0.5, q0[2] + 0.5
    kp_gap = np.linalg.norm(m.keypoints_single(a) - m.keypoints_single(b), axis=1).max()
    assert kp_gap < 0.015
    stream = [a if k % 2 == 0 else b for k in range(60)]
    out = run(follower(robot), stream)
    np.testing.assert_array_equal(out[0], a)
    steps = np.abs(np.diff(out, axis=0))
    assert (steps <= step_bound(robot, DT) * (1 + 1e-12)).all()
    assert steps.max() < 0.05                                  # vs 1 rad in the latent
    # Never on the other branch: joints 1 and 3 stay on a's side of the aligned pose.
    assert (out[:, 0] - q0[0]).min() > 0.15 and (out[:, 2] - q0[2]).max() < -0.15
    err = np.array([np.linalg.norm(m.keypoints_single(o) - m.keypoints_single(s), axis=1).max()
                    for o, s in zip(out, stream, strict=True)])
    assert err.max() < 0.008 and err.mean() < 0.004


# ------------------------------------------------------------------------------- step bound
#: A far pose for each robot, away from home on every arm joint and clear of the volumes.
FAR = {
    "kinova_gen3": np.array([1.2, -0.6, 1.0, 1.2, 1.0, 0.8, 0.5]),
    # Both TIAGo arms raised forward and out, elbows bent.
    "tiago_dual": np.array([0.5, 0.3, 0.0, 1.2, 0.0, 0.0, 0.0] * 2),
}


def _dts(kind: str, n: int) -> np.ndarray:
    if kind == "30 Hz":
        return np.full(n, DT)
    if kind == "60 Hz":
        return np.full(n, 1.0 / 60.0)
    rng = np.random.default_rng(4)                       # jittered, with one 0.5 s pause
    dts = rng.uniform(0.015, 0.06, n)
    dts[20] = 0.5
    return dts


@pytest.mark.parametrize("robot, rate", [("kinova_gen3", "30 Hz"), ("kinova_gen3", "60 Hz"),
                                         ("kinova_gen3", "jittered"), ("tiago_dual", "30 Hz"),
                                         ("tiago_dual", "60 Hz"), ("tiago_dual", "jittered")])
def test_teleport_moves_within_the_velocity_bound_and_arrives(robot, rate) -> None:
    # The latent output jumps from home to a far pose and stays there. Every published step is
    # within velocity_fraction * v * dt for the dt passed (capped at max_dt_s after the 0.5 s
    # pause of the jittered stream). The largest joint distance is 2.7 rad (TIAGo) / 2.0 rad
    # (Gen3): at 0.9 x 1.2-2.35 rad/s the robot can be there in under 3 s, so after 4 s the
    # keypoints agree.
    m = load_robot(robot)
    far = FAR[robot]
    assert host_feasible(robot).check(far) == (0.0, "")
    dts = _dts(rate, int(4.0 * (60 if rate == "60 Hz" else 30)))
    f = follower(robot)
    prev = f.step(m.home, DT)
    for k, dt in enumerate(dts):
        q = f.step(far, float(dt))
        over = np.abs(q - prev) / step_bound(robot, float(dt))
        assert over.max() <= 1 + 1e-12, f"frame {k}: step {over.max():.3f} x the bound"
        prev = q
    assert f.shortened > 0
    err = np.linalg.norm(m.keypoints_single(q) - m.keypoints_single(far), axis=1).max()
    assert err < 2e-3, f"{robot} at {rate}: keypoints still {err:.3f} m from the far pose"


# --------------------------------------------------------------------------------- keep-out
def _gen3(j2: float, j4: float) -> np.ndarray:
    q = load_robot("kinova_gen3").home.copy()
    q[1], q[3] = j2, j4
    return q


def _tiago(j2: float, j3: float, j4: float) -> np.ndarray:
    m = load_robot("tiago_dual")
    q = m.home.copy()
    s = m.segment_slice("RA")
    q[s] = 0.0
    q[s.start + 1], q[s.start + 2], q[s.start + 3] = j2, j3, j4
    return q


#: Latent outputs inside a keep-out volume, each with a feasible pose the stream starts from:
#: the Gen3 hand below the table (shoulder leaned out with joint 2, elbow joint 4), and the
#: TIAGo right hand swung from the hanging arm into the base or the torso column (upper-arm
#: roll joint 3 near pi, elbow bent).
INSIDE = {
    "gen3 hand tip 2 cm below the table": ("kinova_gen3", _gen3(1.2, 1.6), None),
    "gen3 hand tip 16 cm below the table": ("kinova_gen3", _gen3(1.4, 1.6), None),
    "gen3 forearm down into the table": ("kinova_gen3", _gen3(1.2, 2.0), None),
    "gen3 arm leaned far out, into the table": ("kinova_gen3", _gen3(1.6, 2.0), None),
    "tiago hand into the base top": ("tiago_dual", _tiago(1.5, 3.09, 0.5), _tiago(1.2, 0, 0)),
    "tiago wrist into the base": ("tiago_dual", _tiago(1.5, 2.71, 0.5), _tiago(1.2, 0, 0)),
    "tiago hand into the column": ("tiago_dual", _tiago(1.2, 3.09, 1.5), _tiago(1.2, 0, 0)),
    "tiago hand deep in the base": ("tiago_dual", _tiago(1.2, 3.09, 1.0), _tiago(1.2, 0, 0)),
}


def _inside_case(name: str) -> tuple[str, np.ndarray, np.ndarray]:
    robot, inside, start = INSIDE[name]
    start = load_robot(robot).home if start is None else start
    assert host_feasible(robot).check(start) == (0.0, "")
    dist, what = host_feasible(robot).check(inside)
    assert dist > 0.02, what
    return robot, inside, start


def _ramp_and_hold(start: np.ndarray, goal: np.ndarray, ramp: int = 30, hold: int = 60):
    return [start + (goal - start) * min(1.0, k / ramp) for k in range(ramp + hold + 1)]


@cache
def _pushed_stream(case: str) -> np.ndarray:
    """The published stream of a latent that moves from a feasible pose into the case's volume
    in 1 s and stays there for 2 s."""
    robot, inside, start = _inside_case(case)
    out = run(follower(robot), _ramp_and_hold(start, inside))
    out.setflags(write=False)
    return out


@pytest.mark.parametrize("case", list(INSIDE))
def test_latent_inside_a_volume_is_published_outside_near_the_nearest_feasible_pose(
        case) -> None:
    robot, inside, _ = _inside_case(case)
    out = _pushed_stream(case)
    feasible = host_feasible(robot)
    for k, q in enumerate(out):
        dist, what = feasible.check(q)
        assert dist == 0.0, f"frame {k}: {what}"
    # The deepest point has to move at least `need`; the wrist of the nearest feasible pose
    # need not move much more than that (an offline SLSQP solve of the nearest feasible pose,
    # keypoints closest to the latent's with every arm point outside, puts its wrist within
    # need + 3 cm for every case here). The follower is local (its docstring says so): it
    # slides to a feasible pose from where the stream came, within need + 9 cm here (the
    # worst case, the TIAGo hand swung into the torso column, is need + 8.1 cm).
    need = needed_push(robot, inside)
    moved = np.linalg.norm(wrist(robot, out[-1]) - wrist(robot, inside))
    assert moved <= need + 0.09, f"wrist {moved:.3f} m from the latent's, push needed {need:.3f}"


@pytest.mark.parametrize("case", list(INSIDE))
def test_push_out_settles_while_the_latent_holds_still(case) -> None:
    out = _pushed_stream(case)
    steps = np.diff(out[-31:], axis=0)                     # the last second, latent constant
    last = np.abs(steps).max()
    flips = int((np.einsum("ij,ij->i", steps[1:], steps[:-1]) < 0).sum())
    # No oscillation: the stream may still creep along the boundary towards the latent pose
    # (the prior pulls, the keep-out push holds), always the same way and slowly.
    assert flips == 0 and last < 5e-3, (f"published target still moves {last:.4f} rad per "
                                        f"frame, reversing {flips} times in the last 30 frames")


@pytest.mark.parametrize("case", list(INSIDE))
def test_first_frame_inside_a_volume_is_pushed_out(case) -> None:
    # The first frame has no previous target to cut back to: the docstring promises the latent
    # output pushed out of any keep-out volume, or where a deep start holds the push, the
    # feasible part of the way from home. Either way it is feasible; how near it lands to the
    # nearest feasible pose is checked for a streamed latent, above.
    robot, inside, _ = _inside_case(case)
    f = follower(robot)
    q = f.step(inside, DT)
    dist, what = host_feasible(robot).check(q)
    assert dist == 0.0, what
    # It is a pose between home and the latent's (not home itself, unless that is all there
    # is): the hand moved out of home towards the latent wrist.
    assert np.linalg.norm(wrist(robot, q) - wrist(robot, inside)) < np.linalg.norm(
        wrist(robot, load_robot(robot).home) - wrist(robot, inside))


# -------------------------------------------------------------------------- limits, first frame
@pytest.mark.parametrize("robot", ["kinova_gen3", "tiago_dual"])
def test_outputs_stay_within_the_position_limits(robot) -> None:
    m = load_robot(robot)
    lo, hi = np.asarray(m.limits.lower), np.asarray(m.limits.upper)
    rng = np.random.default_rng(7)
    # A wild decoder: anywhere up to 0.5 rad beyond the limits, every frame.
    stream = rng.uniform(lo - 0.5, hi + 0.5, (60, m.dof))
    stream[0] = hi + 0.3
    f = follower(robot)
    out = run(f, stream)
    assert (out >= lo).all() and (out <= hi).all()
    steps = np.abs(np.diff(out, axis=0))
    assert (steps <= step_bound(robot, DT) * (1 + 1e-12)).all()


@pytest.mark.parametrize("robot", ["kinova_gen3", "tiago_dual"])
def test_first_frame_equals_a_feasible_latent(robot) -> None:
    m = load_robot(robot)
    ko = m.profile.keep_out
    rows, _ = arm_rows(m.keypoint_names, m.segment_names)
    rng = np.random.default_rng(8)
    poses = [m.home]
    while len(poses) < 4:
        q = rng.uniform(m.limits.lower, m.limits.upper)
        # Clear of the volumes by more than the follower's slack (a pose within the slack is
        # feasible for the host but gets the push).
        depth, _, _ = penetration(arm_points(m.keypoints_single(q), rows, ko.hand_m),
                                  ko.lower - 0.02, ko.upper + 0.02)
        if depth.max() == 0.0:
            poses.append(q)
    for q in poses:
        np.testing.assert_array_equal(follower(robot).step(q, DT), q)


def test_reset_starts_afresh() -> None:
    m = load_robot("kinova_gen3")
    f = follower("kinova_gen3")
    f.step(m.home, DT)
    f.reset()
    np.testing.assert_array_equal(f.step(FAR["kinova_gen3"], DT), FAR["kinova_gen3"])


# ------------------------------------------------------------------ follow_sequence, config
def _wandering(robot: str, n: int) -> np.ndarray:
    m = load_robot(robot)
    t = np.arange(n)[:, None]
    q = m.home + 0.6 * np.sin(2 * math.pi * t / 45 + np.arange(m.dof))
    q[n // 2:] = FAR[robot]                                  # and a teleport halfway
    return q


@pytest.mark.parametrize("robot", ["kinova_gen3", "tiago_dual"])
def test_follow_sequence_equals_stepping_frame_by_frame(robot) -> None:
    m = load_robot(robot)
    q = _wandering(robot, 60)
    f = follower(robot)
    np.testing.assert_array_equal(follow_sequence(m, q, 30.0), run(f, q, 1.0 / 30.0))
    assert follow_sequence(m, q[:0], 30.0).shape == (0, m.dof)


def test_follow_sequence_of_a_slow_motion_uses_its_frame_interval() -> None:
    # At 5 fps a frame is 0.2 s, beyond max_dt_s (0.1 s): the frames are not pauses, so the
    # step bound is 0.9 v x 0.2 s.
    robot = "kinova_gen3"
    m = load_robot(robot)
    q = _wandering(robot, 30)
    out = follow_sequence(m, q, 5.0)
    np.testing.assert_array_equal(out, run(follower(robot, max_dt_s=0.2), q, 0.2))
    steps = np.abs(np.diff(out, axis=0))
    v = np.asarray(m.limits.velocity)
    assert (steps <= CFG.velocity_fraction * v * 0.2 * (1 + 1e-12)).all()
    assert (steps > CFG.velocity_fraction * v * 0.1 * 1.01).any()


@pytest.mark.parametrize("kwargs, key", [
    ({"iterations": -1}, "consistency.iterations"),
    ({"iterations": 21}, "consistency.iterations"),
    ({"iterations": True}, "consistency.iterations"),
    ({"iterations": 2.5}, "consistency.iterations"),
    ({"keypoint_weight": -1.0}, "consistency.keypoint_weight"),
    ({"keypoint_weight": math.nan}, "consistency.keypoint_weight"),
    ({"keypoint_weight": 2e6}, "consistency.keypoint_weight"),
    ({"step_weight": -0.1}, "consistency.step_weight"),
    ({"prior_weight": math.inf}, "consistency.prior_weight"),
    ({"keep_out_weight": 1e7}, "consistency.keep_out_weight"),
    ({"step_weight": 0.0, "prior_weight": 0.0}, "step_weight and prior_weight cannot both"),
    ({"keep_out_slack_m": -0.01}, "consistency.keep_out_slack_m"),
    ({"keep_out_slack_m": 0.2}, "consistency.keep_out_slack_m"),
    ({"velocity_fraction": 0.0}, "consistency.velocity_fraction"),
    ({"velocity_fraction": 1.01}, "consistency.velocity_fraction"),
    ({"velocity_fraction": math.nan}, "consistency.velocity_fraction"),
    ({"max_dt_s": 0.0}, "consistency.max_dt_s"),
    ({"max_dt_s": 11.0}, "consistency.max_dt_s"),
    ({"max_dt_s": math.inf}, "consistency.max_dt_s"),
    ({"switch_margin_m": -0.01}, "consistency.switch_margin_m"),
    ({"recover_weight": -1.0}, "consistency.recover_weight"),
    ({"recover_start_m": 0.2, "recover_full_m": 0.1}, "recover_start_m < recover_full_m"),
])
def test_consistency_config_refuses_bad_values_naming_the_key(kwargs, key) -> None:
    with pytest.raises(ConfigError, match=key):
        ConsistencyConfig(**kwargs)


def test_follower_and_follow_sequence_refuse_bad_arguments() -> None:
    m = load_robot("kinova_gen3")
    v = np.asarray(m.limits.velocity)
    for bad in (v[:6], np.zeros(7), -v, np.where(np.arange(7) == 3, math.nan, v)):
        with pytest.raises(ConfigError, match="kinova_gen3: velocity limits must be 7 positive"):
            TargetFollower(m, m.segment_names, bad)
    for fps in (0.0, -30.0, math.nan, math.inf):
        with pytest.raises(ConfigError, match="frame rate"):
            follow_sequence(m, np.tile(m.home, (3, 1)), fps)


# ----------------------------------------------------------------------------- end to end
def test_published_stream_is_accepted_by_the_driver_host() -> None:
    robot = "kinova_gen3"
    m = load_robot(robot)
    fps = 30.0
    sweep = np.tile(m.home, (30, 1))
    sweep[:, 6] += 1.5 * np.sin(2 * math.pi * np.arange(30) / 15)      # free wrist roll
    below = _ramp_and_hold(m.home, _gen3(1.2, 1.6), 30, 30)           # hand under the table
    stream = np.vstack([np.tile(m.home, (15, 1)), sweep, below,
                        np.tile(FAR[robot], (90, 1))])                # and a teleport
    published = follow_sequence(m, stream, fps)

    clock = FakeClock()
    statuses: list[HostStatus] = []
    host, driver = build_host(
        DriverNodeConfig(robot=robot, driver={"type": "mock", "lag_s": 0.02,
                                              "latency_ticks": 1,
                                              "initial_q": [float(x) for x in m.home]}),
        clock=clock, on_status=lambda s, _d: statuses.append(s))
    assert host.feasible                                   # the keep-out check is on
    driver.connect()
    rate = host.config.rate_hz
    sent = 0
    for _ in range(int(round(len(published) * rate / fps)) + int(0.05 * rate)):
        if sent < len(published) and clock.t + 1e-9 >= sent / fps:
            host.set_target(JointTarget(q=published[sent], seq=sent + 1))
            sent += 1
        host.step()
        clock.advance(1.0 / rate)
    assert sent == len(published)
    c = host.counters()
    assert {k: v for k, v in c.items() if k.startswith("rejected_") and v} == {}
    assert c["accepted"] == len(published)
    assert c["refused"] == c["faults"] == c["holds"] == 0
    assert c["projected_keep_out"] == 0 and c["projected_jump"] == 0
    assert HostStatus.STALE not in statuses and host.status is HostStatus.OK
    assert driver.refusals == []
    np.testing.assert_allclose(driver.true_position, published[-1], atol=1e-3)
