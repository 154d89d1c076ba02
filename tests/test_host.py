"""The driver host with a FakeClock: engage, stale holds, rejections, e-stop, faults, run()."""

from __future__ import annotations

import logging
import math
import threading

import numpy as np
import pytest

from xcontrol.control.driver import Driver, DriverConfig, make_driver
from xcontrol.control.host import SECTIONS, DriverHost, HostConfig
from xcontrol.control.safety import ShieldConfig
from xcontrol.control.timing import FakeClock
from xcontrol.control.types import AppliedCommand, HostStatus, JointState, JointTarget
from xcontrol.errors import ConfigError, DriverError
from xcontrol.robots.limits import JointLimits

RATE = 500.0
DT = 1.0 / RATE


def gen3_like() -> JointLimits:
    hw = np.array([2 * math.pi, 2.24, 2 * math.pi, 2.57, 2 * math.pi, 2.09, 2 * math.pi])
    vel = np.array([1.3963] * 4 + [1.2218] * 3)
    return JointLimits(names=tuple(f"joint_{i}" for i in range(1, 8)), lower=-hw + 0.1,
                       upper=hw - 0.1, velocity=vel, acceleration=[2.0] * 4 + [4.0] * 3,
                       jerk=[20.0] * 4 + [40.0] * 3, hardware_lower=-hw, hardware_upper=hw,
                       hardware_velocity=vel)


def dual_arm_like() -> JointLimits:
    lo = np.tile([-1.1781, -1.1781, -0.7854, -0.3927, -2.0944, -1.4137, -2.0944], 2)
    hi = np.tile([1.5708, 1.5708, 3.9270, 2.3562, 2.0944, 1.4137, 2.0944], 2)
    vel = np.tile([1.95, 1.95, 2.35, 2.35, 1.95, 1.76, 1.76], 2)
    names = tuple(f"arm_{s}_{i}_joint" for s in ("left", "right") for i in range(1, 8))
    return JointLimits(names=names, lower=lo + 0.07, upper=hi - 0.07, velocity=vel,
                       acceleration=np.full(14, 3.5), jerk=np.full(14, 35.0),
                       hardware_lower=lo, hardware_upper=hi, hardware_velocity=vel)


class Rig:
    """A host + mock on a FakeClock, recording every applied command and status change."""

    def __init__(self, limits: JointLimits | None = None, *, mock: dict | None = None,
                 ee_fn=None, **host_cfg) -> None:
        self.limits = limits or gen3_like()
        self.clock = FakeClock()
        self.driver = make_driver({"type": "mock", "lag_s": 0.0, "latency_ticks": 0,
                                   **(mock or {})}, limits=self.limits, clock=self.clock)
        self.applied: list[AppliedCommand] = []
        self.statuses: list[tuple[float, HostStatus, str]] = []
        cfg = HostConfig(rate_hz=RATE, **host_cfg)
        self.host = DriverHost(self.driver, self.limits, cfg, clock=self.clock, ee_fn=ee_fn,
                               on_applied=self.applied.append,
                               on_status=lambda s, d: self.statuses.append((self.clock.t, s, d)))
        self.driver.connect()
        self.seq = 0

    def target(self, q, **kw) -> None:
        self.seq += 1
        self.host.set_target(JointTarget(q=np.asarray(q, dtype=float), seq=kw.pop("seq", self.seq),
                                         **kw))

    def tick(self, n: int = 1, q=None, every: int = 1) -> None:
        for k in range(n):
            if q is not None and k % every == 0:
                self.target(q)
            self.host.step()
            self.clock.advance(DT)

    @property
    def positions(self) -> np.ndarray:
        return np.array([a.q for a in self.applied])


def test_engage_starts_at_the_measured_position() -> None:
    start = (0.3, -0.5, 1.0, 0.8, -1.0, 0.2, 0.1)
    rig = Rig(mock={"initial_q": start})
    rig.tick(5)                                       # no target: nothing is sent
    assert rig.applied == [] and rig.host.status is HostStatus.HOLD
    far = np.array(start) + 1.0                      # 1 rad away on every joint
    rig.tick(3, q=far)
    first = rig.applied[0]
    np.testing.assert_array_equal(first.q, start)     # exactly the measured position
    assert first.epoch == 1 and first.status is HostStatus.OK
    np.testing.assert_array_equal(first.dq, 0.0)
    steps = np.abs(np.diff(rig.positions, axis=0))
    assert (steps <= rig.limits.velocity * DT * (1 + 1e-9)).all()
    assert rig.host.counters()["reseeds"] == 1


def test_engage_with_measurement_noise_starts_at_the_reading() -> None:
    rig = Rig(mock={"noise": 1e-4, "seed": 3})
    rig.tick(2)
    rig.target(np.zeros(7) + 0.5)
    rig.host.step()
    measured = rig.driver._last_state.q       # the reading of this very tick
    np.testing.assert_array_equal(rig.applied[0].q, measured)
    assert np.abs(measured).max() > 0.0        # it really was noisy


def test_follows_a_target_and_finishes_there() -> None:
    rig = Rig()
    goal = np.array([0.5, -0.4, 0.3, 1.0, -0.2, 0.6, 0.0])
    rig.tick(2500, q=goal, every=5)
    np.testing.assert_allclose(rig.positions[-1], goal, atol=1e-9)
    assert rig.host.status is HostStatus.OK
    np.testing.assert_allclose(rig.driver.true_position, goal, atol=1e-9)


def test_hold_begins_within_timeout_plus_one_tick_and_brakes_at_the_jerk_limit() -> None:
    rig = Rig()
    lim = rig.limits
    # A long move of joints 1-4 (same limits, so no time-synchronisation slows one down):
    # they cruise at the velocity limit when the targets stop.
    goal = np.array([2.0, 2.0, 2.0, 2.0, 0.0, 0.0, 0.0])
    moving = slice(0, 4)
    t_last = None
    for _ in range(int(1.2 * RATE)):
        rig.target(goal)
        t_last = rig.clock.t
        rig.host.step()
        rig.clock.advance(DT)
    assert rig.host.status is HostStatus.OK
    np.testing.assert_allclose(np.abs(rig.applied[-1].dq[moving]), lim.velocity[moving],
                               rtol=1e-6)
    # Silence: the host must begin holding within command_timeout_s + one tick.
    while rig.host.status is HostStatus.OK:
        rig.host.step()
        rig.clock.advance(DT)
    onset = next(t for t, s, _ in rig.statuses if s is HostStatus.STALE)
    timeout = rig.host.config.command_timeout_s
    assert t_last + timeout - 1e-9 <= onset <= t_last + timeout + DT + 1e-9
    i0 = next(i for i, a in enumerate(rig.applied) if a.status is HostStatus.STALE)
    rig.tick(int(2.0 * RATE))
    assert rig.host.status is HostStatus.STALE        # until a fresh valid target
    p = rig.positions[i0 - 1:]
    v = np.diff(p, axis=0) / DT
    # Deceleration right away, never re-accelerating.
    assert (np.diff(np.abs(v), axis=0) <= 1e-9).all()
    stopped = np.array([np.flatnonzero(np.abs(v[:, j]) > 1e-9).max() + 1 for j in range(4)])
    # Time-optimal jerk-limited stop from cruise: v/a + a/j, within one tick.
    expected = (lim.velocity / lim.acceleration + lim.acceleration / lim.jerk)[moving]
    np.testing.assert_allclose(stopped * DT, expected, atol=DT + 1e-9)
    # The old target is not tracked after the timeout.
    assert (np.abs(p[-1] - goal)[moving] > 0.1).all()


def test_fresh_target_after_stale_continues_without_a_reseed() -> None:
    rig = Rig()
    rig.tick(300, q=np.full(7, 0.2))
    rig.tick(400)                                      # stale, at rest where commanded
    assert rig.host.status is HostStatus.STALE
    epoch = rig.applied[-1].epoch
    rig.tick(200, q=np.full(7, -0.2))
    assert rig.host.status is HostStatus.OK
    assert all(a.epoch == epoch for a in rig.applied)  # one continuous trajectory
    assert rig.host.counters()["reseeds"] == 1


class ScriptedDriver(Driver):
    """A driver whose measured position the test sets (a robot that can be pushed)."""

    config_class = DriverConfig

    def __init__(self, limits: JointLimits, clock: FakeClock) -> None:
        self.config = DriverConfig()
        self.limits = limits
        self.clock = clock
        self.q = np.zeros(limits.dof)
        self.seq = 0
        self.fault = ""
        self.sent: list[AppliedCommand] = []
        self.follow = True

    @property
    def is_connected(self) -> bool:
        return True

    def connect(self) -> None:
        pass

    def disconnect(self) -> None:
        pass

    def read_state(self) -> JointState:
        self.seq += 1
        return JointState(t_s=self.clock.now(), q=self.q.copy(), seq=self.seq, fault=self.fault)

    def send_command(self, cmd: AppliedCommand) -> AppliedCommand:
        self.sent.append(cmd)
        if self.follow:
            self.q = cmd.q.copy()
        return cmd


def test_resume_far_from_the_commanded_state_reseeds_from_the_measured_one() -> None:
    lim = gen3_like()
    clock = FakeClock()
    drv = ScriptedDriver(lim, clock)
    host = DriverHost(drv, lim, HostConfig(rate_hz=RATE), clock=clock)
    seq = 0

    def run(n, q=None):
        nonlocal seq
        for _ in range(n):
            if q is not None:
                seq += 1
                host.set_target(JointTarget(q=q, seq=seq))
            host.step()
            clock.advance(DT)

    run(300, np.full(7, 0.3))
    run(300)
    assert host.status is HostStatus.STALE
    pushed = drv.sent[-1].q + 0.1                     # someone moved the arm by 0.1 rad
    drv.q = pushed.copy()
    n_before = len(drv.sent)
    run(3, np.full(7, 0.3))
    resumed = drv.sent[n_before]
    np.testing.assert_array_equal(resumed.q, pushed)   # starts where the robot is
    assert resumed.epoch == drv.sent[n_before - 1].epoch + 1
    assert host.counters()["reseeds"] == 2


@pytest.mark.parametrize("make, reason", [
    (lambda n: dict(q=np.full(n, np.nan)), "non_finite"),
    (lambda n: dict(q=np.r_[np.zeros(n - 1), np.inf]), "non_finite"),
    (lambda n: dict(q=np.r_[-np.inf, np.zeros(n - 1)]), "non_finite"),
    (lambda n: dict(q=np.zeros(n - 1)), "dof"),
    (lambda n: dict(q=np.zeros((n, 1))), "dof"),
    (lambda n: dict(q=["a"] * n), "dof"),
    (lambda n: dict(q=np.zeros(n), names=tuple(f"x{i}" for i in range(n))), "joint_names"),
    (lambda n: dict(q=np.zeros(n), names=("joint_1",) * n), "joint_names"),
    (lambda n: dict(q=np.zeros(n), seq=1), "sequence"),
])
def test_invalid_targets_are_rejected_counted_and_never_applied(make, reason) -> None:
    rig = Rig()
    rig.tick(50, q=np.full(7, 0.1))                   # engaged, following 0.1
    before = rig.host.rejected[reason]
    for _ in range(20):
        kw = make(7)
        rig.seq += 1
        rig.host.set_target(JointTarget(seq=kw.pop("seq", rig.seq), **kw))
        rig.host.step()
        rig.clock.advance(DT)
    assert rig.host.rejected[reason] == before + 20
    assert np.isfinite(rig.positions).all()
    # Rejected targets do not refresh the watchdog: the robot holds after the timeout.
    rig.tick(int(0.2 * RATE))
    assert rig.host.status is HostStatus.STALE
    # It only ever moved toward the valid target (0.1) and stopped short of or at it; the
    # invalid ones (zeros, NaN, ...) never turned it back.
    p = rig.positions
    assert (np.diff(p, axis=0) >= -1e-12).all() and (p <= 0.1 + 1e-12).all()


def test_stale_delivery_is_rejected_on_the_receiver_clock() -> None:
    rig = Rig()
    rig.tick(20, q=np.full(7, 0.1))
    # A target with a perfectly fresh sender stamp, received 0.15 s before the loop takes it.
    rig.target(np.full(7, 0.2), stamp_s=rig.clock.t + 0.15)
    rig.clock.advance(0.15)
    rig.host.step()
    assert rig.host.rejected["stale"] == 1


def test_sender_stamp_check_is_optional() -> None:
    rig = Rig(max_sender_age_s=0.05)
    rig.target(np.zeros(7), stamp_s=rig.clock.t - 3600.0)       # sender clock an hour behind
    rig.tick()
    rig.target(np.zeros(7))                                      # no stamp at all
    rig.tick()
    assert rig.host.rejected["sender_stamp"] == 2 and rig.applied == []
    rig.target(np.zeros(7), stamp_s=rig.clock.t)
    rig.tick()
    assert len(rig.applied) == 1


def test_named_targets_in_another_order_are_reordered() -> None:
    rig = Rig()
    names = rig.limits.names[::-1]
    goal = np.linspace(0.1, 0.7, 7)
    for _ in range(1500):
        rig.target(goal[::-1], names=names)
        rig.host.step()
        rig.clock.advance(DT)
    np.testing.assert_allclose(rig.positions[-1], goal, atol=1e-9)


def test_out_of_range_targets_are_clamped_and_logged_once(caplog) -> None:
    rig = Rig()
    lim = rig.limits
    goal = lim.upper + 0.5
    with caplog.at_level(logging.WARNING, logger="xcontrol.control.host"):
        for _ in range(3000):
            rig.target(goal)
            rig.host.step()
            rig.clock.advance(DT)
    assert (rig.positions <= lim.upper + 1e-12).all()
    np.testing.assert_allclose(rig.positions[-1], lim.upper, atol=1e-8)
    np.testing.assert_array_equal(rig.host.requested, goal)
    np.testing.assert_array_equal(rig.host.target, lim.upper)
    assert rig.host.limit_active().all()
    hits = [r for r in caplog.records if "position limit hit" in r.getMessage()]
    assert len(hits) == 7                               # once per joint, not once per target
    assert rig.driver.refusals == []


def test_a_step_over_the_jump_bound_is_shortened_and_a_teleport_refused() -> None:
    rig = Rig()
    lim = rig.limits
    rig.tick(100, q=np.full(7, 0.1))
    fast = np.full(7, 0.1)
    fast[3] += 1.0                                     # 1 rad within one target period
    rig.target(fast)
    rig.tick()
    # 10 rad/s over the 0.1 s window is 7 x joint 4's limit: shortened to 3 x along the step.
    assert rig.host.rejected["jump"] == 0 and rig.host.events["projected_jump"] == 1
    window = rig.host.config.shield.jump_window_s
    np.testing.assert_allclose(rig.host.target[3] - 0.1, 3.0 * lim.velocity[3] * window)
    np.testing.assert_allclose(np.delete(rig.host.target, 3), 0.1)
    teleport = np.full(7, 0.1)
    teleport[0] += 5.0                                 # 50 rad/s: 36 x the limit
    rig.target(teleport)
    rig.tick()
    assert rig.host.rejected["jump"] == 1
    # An outlier frame does not move the reference: the stream continues.
    rig.tick(10, q=np.full(7, 0.11))
    assert rig.host.rejected["jump"] == 1 and rig.host.status is HostStatus.OK


def test_after_a_hold_the_jump_reference_is_the_measured_state() -> None:
    rig = Rig()
    lim = rig.limits
    rig.tick(100, q=np.full(7, 0.1))
    rig.tick(100)                                      # no targets: STALE, holding at 0.1
    assert rig.host.status is HostStatus.STALE
    far = np.full(7, 0.1)
    far[0] += 2.5                                      # far from where the robot stopped
    rig.target(far)
    rig.tick()
    # Checked against the measured state (not skipped), and shortened rather than refused.
    assert rig.host.rejected["jump"] == 0 and rig.host.events["projected_jump"] == 1
    window = rig.host.config.shield.jump_window_s
    measured = rig.host.last_reading.q[0]
    assert rig.host.target[0] == pytest.approx(measured + 3.0 * lim.velocity[0] * window,
                                               abs=1e-9)
    assert rig.host.status is HostStatus.OK


def test_workspace_box_projects_small_exits_and_refuses_large_ones() -> None:
    def ee_fn(q: np.ndarray) -> dict[str, np.ndarray]:
        return {"RA": q[:3].copy()}                   # a toy FK: the EE is (q1, q2, q3)

    box = {"RA": ((-0.5, -0.5, -0.5), (0.5, 0.5, 0.5))}
    rig = Rig(ee_fn=ee_fn, shield=ShieldConfig(workspace=box, max_projection_m=0.05))
    rig.tick(100, q=np.full(7, 0.2))
    out = np.full(7, 0.2)
    out[1] = 0.45                                      # inside
    rig.tick(5, q=out)
    out[1] = 0.53                                      # 3 cm outside: projected back
    rig.tick(5, q=out)
    assert rig.host.rejected["workspace"] == 0
    assert rig.host.events["projected_keep_out"] == 5
    assert rig.host.target[1] == pytest.approx(0.5, abs=1e-3)
    assert rig.host.target[1] <= 0.5
    out[1] = 0.65                                      # 15 cm outside: refused
    rig.tick(5, q=out)
    assert rig.host.rejected["workspace"] == 5
    assert (rig.positions[:, 1] <= 0.5 + 1e-12).all()
    with pytest.raises(ConfigError, match="no ee_fn was given"):
        Rig(shield=ShieldConfig(workspace=box))


def test_estop_latches_stops_fast_and_releases_only_on_request() -> None:
    rig = Rig()
    lim = rig.limits
    goal = np.array([2.0, 2.0, 2.0, 2.0, 0.0, 0.0, 0.0])   # joints 1-4 cruise (see above)
    rig.tick(int(1.2 * RATE), q=goal)
    rig.host.estop("operator")
    rig.tick(int(1.5 * RATE), q=goal)                  # targets keep coming: all ignored
    assert rig.host.status is HostStatus.ESTOP and rig.host.estop_reason == "operator"
    assert rig.host.rejected["estop"] == int(1.5 * RATE)
    i0 = next(i for i, a in enumerate(rig.applied) if a.status is HostStatus.ESTOP)
    v = np.diff(rig.positions[i0 - 1:], axis=0) / DT
    stopped = np.array([np.flatnonzero(np.abs(v[:, j]) > 1e-9).max() + 1 for j in range(4)])
    expected = (lim.velocity / lim.acceleration + lim.acceleration / lim.jerk)[:4]
    np.testing.assert_allclose(stopped * DT, expected, atol=DT + 1e-9)
    held = rig.positions[-1].copy()
    rig.tick(100)
    assert rig.host.status is HostStatus.ESTOP          # latched without targets too
    rig.target(np.zeros(7))                            # received before the release
    rig.host.release_estop()
    rig.tick()
    assert rig.host.status is HostStatus.HOLD
    np.testing.assert_array_equal(rig.positions[-1], held)
    rig.tick(5, q=np.zeros(7))                         # a fresh target after the release
    assert rig.host.status is HostStatus.OK
    assert [s for _, s, _ in rig.statuses] == [HostStatus.OK, HostStatus.ESTOP,
                                               HostStatus.HOLD, HostStatus.OK]
    assert rig.host.counters()["estops"] == 1


def test_backend_fault_stops_commands_until_cleared() -> None:
    rig = Rig()
    rig.tick(100, q=np.full(7, 0.3))
    sent = rig.driver.commands
    rig.driver.inject_fault("joint 3 over-temperature")
    rig.tick(50, q=np.full(7, 0.3))
    assert rig.host.status is HostStatus.FAULT
    assert "joint 3 over-temperature" in rig.host.fault_reason
    assert rig.driver.commands == sent                 # nothing sent in FAULT
    assert rig.host.rejected["fault"] == 50
    rig.host.clear_fault()
    rig.tick()
    assert rig.host.status is HostStatus.HOLD and rig.driver._fault == ""
    n = len(rig.applied)
    measured = rig.driver._last_state.q.copy()
    rig.tick(3, q=np.full(7, 0.0))
    first = rig.applied[n]
    np.testing.assert_array_equal(first.q, measured)   # re-engaged from the measured state
    assert first.epoch == rig.applied[n - 1].epoch + 1


def test_fault_clear_does_not_release_an_estop() -> None:
    rig = Rig()
    rig.tick(10, q=np.zeros(7))
    rig.host.estop()
    rig.driver.inject_fault("bus error")
    rig.tick(5)
    assert rig.host.status is HostStatus.FAULT
    rig.host.clear_fault()
    rig.tick(5, q=np.zeros(7))
    assert rig.host.status is HostStatus.ESTOP


def test_dropped_states_disconnect_and_recover() -> None:
    rig = Rig(state_timeout_s=0.05)
    rig.tick(100, q=np.full(7, 0.2))
    rig.driver.inject_drop(10)                         # 20 ms: tolerated
    rig.tick(12, q=np.full(7, 0.2))
    assert rig.host.status is HostStatus.OK
    rig.driver.inject_drop(100)                        # 200 ms: DISCONNECTED, braking
    rig.tick(60, q=np.full(7, 0.2))
    assert rig.host.status is HostStatus.DISCONNECTED
    assert rig.applied[-1].status is HostStatus.DISCONNECTED   # still braking on its own state
    rig.tick(60)
    assert rig.host.status is HostStatus.HOLD
    rig.tick(5, q=np.full(7, 0.2))
    assert rig.host.status is HostStatus.OK
    c = rig.host.counters()
    assert c["disconnects"] == 1 and c["state_dropped"] == 110


def test_last_reading_is_the_state_the_host_took_fresh_or_not() -> None:
    rig = Rig()
    assert rig.host.last_reading is None
    rig.tick(5, q=np.full(7, 0.2))
    first = rig.host.last_reading
    assert first is rig.driver._last_state and first.seq == 5    # one read per tick
    rig.driver.inject_drop(3)
    rig.tick(3, q=np.full(7, 0.2))
    assert rig.host.last_reading is first                         # the repeated, stale reading
    rig.tick(1, q=np.full(7, 0.2))
    assert rig.host.last_reading.seq == 6


def test_frozen_state_while_moving_faults() -> None:
    rig = Rig(max_tracking_error=0.05)
    rig.tick(50, q=np.full(7, 1.0))
    rig.driver.inject_freeze(-1)
    rig.tick(200, q=np.full(7, 1.0))
    assert rig.host.status is HostStatus.FAULT
    assert "tracking error" in rig.host.fault_reason


def test_refused_command_means_fault() -> None:
    class Refusing(ScriptedDriver):
        def send_command(self, cmd: AppliedCommand) -> AppliedCommand:
            return AppliedCommand(t_s=cmd.t_s, q=cmd.q, dq=cmd.dq, ddq=cmd.ddq, dt_s=cmd.dt_s,
                                  status=cmd.status, refused="over the torque limit")

    lim = gen3_like()
    clock = FakeClock()
    host = DriverHost(Refusing(lim, clock), lim, HostConfig(rate_hz=RATE), clock=clock)
    host.set_target(JointTarget(q=np.zeros(7), seq=1))
    host.step()
    assert host.status is HostStatus.FAULT and "over the torque limit" in host.fault_reason


def test_send_error_means_fault() -> None:
    class Broken(ScriptedDriver):
        def send_command(self, cmd: AppliedCommand) -> AppliedCommand:
            raise DriverError("socket closed")

    lim = gen3_like()
    clock = FakeClock()
    host = DriverHost(Broken(lim, clock), lim, HostConfig(rate_hz=RATE), clock=clock)
    host.set_target(JointTarget(q=np.zeros(7), seq=1))
    host.step()
    assert host.status is HostStatus.FAULT and "socket closed" in host.fault_reason


def test_latest_value_slot_not_a_queue() -> None:
    rig = Rig()
    for k in range(10):                                # ten targets arrive between two ticks
        rig.target(np.full(7, 0.01 * k))
    rig.tick()
    rig.tick(2000)
    c = rig.host.counters()
    assert c["received"] == 10 and c["superseded"] == 9 and c["accepted"] == 1
    assert rig.applied[-1].target_seq == 10


def test_set_target_from_another_thread() -> None:
    rig = Rig()
    goal = np.full(7, 0.05)

    def sender() -> None:
        for k in range(200):
            rig.host.set_target(JointTarget(q=goal, seq=k + 1))

    t = threading.Thread(target=sender)
    t.start()
    for _ in range(100):
        rig.host.step()
        rig.clock.advance(DT)
    t.join()
    c = rig.host.counters()
    assert c["received"] == 200 and c["accepted"] + c["superseded"] <= 200
    assert c["rejected_sequence"] == 0


def test_run_paces_on_the_clock_until_stopped() -> None:
    rig = Rig()
    stop = threading.Event()
    done: list[AppliedCommand] = []

    def on_applied(a: AppliedCommand) -> None:
        done.append(a)
        if len(done) == 100:
            stop.set()

    rig.host.on_applied = on_applied
    rig.target(np.full(7, 0.1))
    rig.host.run(stop)
    assert len(done) == 100
    # The FakeClock advanced by exactly one period per tick.
    ticks = rig.host.counters()["ticks"]
    assert rig.clock.t == pytest.approx(ticks * DT)
    assert rig.clock.sleeps == ticks
    assert set(rig.host.timer.stats()) == set(SECTIONS) | {"cycle"}


def test_dual_arm_host() -> None:
    lim = dual_arm_like()
    rig = Rig(lim)
    goal = 0.5 * (lim.lower + lim.upper) + 0.3
    rig.tick(3000, q=goal, every=10)
    np.testing.assert_allclose(rig.positions[-1], goal, atol=1e-9)


@pytest.mark.parametrize("cfg, message", [
    ({"rate_hz": 50}, "host.rate_hz must be in [100, 1000] [Hz], got 50"),
    ({"rate_hz": 2000.0}, "host.rate_hz must be in [100, 1000]"),
    ({"command_timeout_s": 0.0}, "host.command_timeout_s must be at least one period"),
    ({"state_timeout_s": -1}, "host.state_timeout_s must be at least one period"),
    ({"max_tracking_error": 0}, "host.max_tracking_error must be > 0"),
    ({"max_smoothing_errors": 0}, "host.max_smoothing_errors must be >= 1"),
    ({"max_sender_age_s": 0.0}, "host.max_sender_age_s must be > 0"),
    ({"rate": 100}, "h.yaml:host: unknown key(s) rate; known: "),
    ({"shield": {"jump_window": 1}}, "h.yaml:host.shield: unknown key(s) jump_window"),
    ({"shield": {"workspace": {"RA": {"min": [0, 0, 0], "max": [1, 1, 0]}}}}, "min < max"),
])
def test_host_config_rejects(cfg, message) -> None:
    with pytest.raises(ConfigError) as e:
        HostConfig.from_dict(cfg, where="h.yaml:host")
    assert message in str(e.value)


def test_host_config_from_dict() -> None:
    cfg = HostConfig.from_dict({"rate_hz": 1000, "command_timeout_s": 0.05,
                                "shield": {"jump_speed_factor": 5}})
    assert cfg.rate_hz == 1000.0 and cfg.shield.jump_speed_factor == 5.0


def test_host_needs_the_drivers_joints() -> None:
    lim = gen3_like()
    other = dual_arm_like()
    clock = FakeClock()
    drv = make_driver({"type": "mock"}, limits=other, clock=clock)
    with pytest.raises(ConfigError, match="joints"):
        DriverHost(drv, lim, clock=clock)


def test_repeated_ruckig_failures_brake_then_latch_the_estop() -> None:
    from ruckig import RuckigError

    from xcontrol.control.safety import difference_excess
    from xcontrol.errors import SafetyViolation

    class FailingRuckig:
        """Stands in for the tracking Ruckig instance: every update raises."""

        def update(self, inp, out):
            raise RuckigError("injected failure")

    rig = Rig(max_smoothing_errors=25)
    rig.tick(300, q=np.full(7, 1.0))                 # moving toward 1 rad
    a_before = rig.applied[-1].ddq.copy()
    assert np.abs(rig.applied[-1].dq).max() > 0.3
    rig.host.smoother._otg = FailingRuckig()
    rig.tick(24, q=np.full(7, 1.0))
    assert rig.host.status is HostStatus.OK           # braking, not yet latched
    # The brake ramps the acceleration down at exactly the jerk limit (the fastest stop).
    np.testing.assert_allclose(rig.applied[-1].ddq[:4],
                               a_before[:4] - rig.limits.jerk[:4] * 24 * DT, atol=1e-9)
    rig.tick(1, q=np.full(7, 1.0))
    assert rig.host.status is HostStatus.ESTOP
    assert "25 consecutive Ruckig failures" in rig.host.estop_reason
    v = rig.host.last_violation
    assert isinstance(v, SafetyViolation) and len(v.log) == 32
    t, measured, commanded = v.log[-1]
    np.testing.assert_array_equal(commanded, rig.applied[-2].q)   # the last one sent before
    rig.tick(1500)
    # Never the raw target: it braked to rest from the last good state, within every limit.
    assert np.abs(rig.applied[-1].dq).max() == 0.0
    assert (rig.positions[:, :4] < 0.95).all()
    ex = difference_excess(rig.positions, DT, rig.limits)
    assert all(e.max() == 0.0 for e in ex.values())
    assert rig.host.counters()["ruckig_errors"] >= 25


def test_joints_the_backend_does_not_command_follow_where_they_are() -> None:
    """A backend that drives one arm of two (TIAGo with ``arms: [right]``) reports the other
    arm where it is; the host follows the measured values there, whatever the target says, and
    never faults on tracking them."""
    from xcontrol.drivers.mock.mock import MockDriver

    class OneArm(MockDriver):
        @property
        def commanded_joints(self) -> np.ndarray:
            mask = np.zeros(self.limits.dof, dtype=bool)
            mask[7:] = True
            return mask

    lim = dual_arm_like()
    clock = FakeClock()
    start = np.full(14, 0.2)
    driver = OneArm(make_driver({"type": "mock", "lag_s": 0.0, "latency_ticks": 0,
                                 "initial_q": tuple(start)}, limits=lim).config,
                    limits=lim, clock=clock)
    driver.connect()
    host = DriverHost(driver, lim, HostConfig(rate_hz=RATE), clock=clock)
    target = np.full(14, 0.2)
    target[:7] = 0.8                                   # the uncommanded arm: ignored
    target[7:] = 0.3
    for k in range(int(2 * RATE)):
        if k % 10 == 0:
            host.set_target(JointTarget(q=target, seq=k + 1))
        host.step()
        clock.advance(DT)
    assert host.status is HostStatus.OK and host.fault_reason == ""
    np.testing.assert_allclose(host.target[:7], 0.2, atol=1e-12)
    np.testing.assert_allclose(host.commanded[0][7:], 0.3, atol=1e-6)
    np.testing.assert_allclose(host.commanded[0][:7], 0.2, atol=1e-9)
