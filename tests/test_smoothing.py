"""The Ruckig smoother: tracking, holds, the braking fallback and the position-limit guard."""

from __future__ import annotations

import math

import numpy as np
import pytest

from xcontrol.control.safety import difference_excess
from xcontrol.control.smoothing import Outcome, Smoother
from xcontrol.errors import ConfigError
from xcontrol.robots.limits import JointLimits

DT = 0.001


def limits2() -> JointLimits:
    lo = np.array([-1.0, -2.0])
    hi = np.array([1.0, 2.0])
    return JointLimits(names=("a", "b"), lower=lo, upper=hi, velocity=[1.0, 1.5],
                       acceleration=[2.0, 3.0], jerk=[20.0, 30.0], hardware_lower=lo - 0.1,
                       hardware_upper=hi + 0.1, hardware_velocity=[1.0, 1.5])


def run(sm: Smoother, ticks: int, hold: bool = False) -> tuple[np.ndarray, list[Outcome]]:
    ps, outs = [], []
    for _ in range(ticks):
        outs.append(sm.hold() if hold else sm.track())
        ps.append(sm.p.copy())
    return np.array(ps), outs


def no_excess(positions: np.ndarray, lim: JointLimits) -> bool:
    return all(v.max() == 0.0 for v in difference_excess(positions, DT, lim).values())


def test_reaches_the_target_within_limits() -> None:
    lim = limits2()
    sm = Smoother(lim, DT)
    sm.reset(np.array([0.0, 0.0]))
    sm.set_target(np.array([0.8, -1.5]))
    ps, outs = run(sm, 3000)
    np.testing.assert_allclose(sm.p, [0.8, -1.5], atol=1e-9)
    assert outs[-1] is Outcome.FINISHED and sm.at_rest
    seq = np.vstack([[0.0, 0.0], ps])
    assert no_excess(seq, lim)
    # Time-optimal-ish: joint b needs 1.5 rad at 1.5 rad/s, i.e. a bit over 1 s.
    first_done = outs.index(Outcome.FINISHED)
    assert 1.0 / DT < first_done < 2.0 / DT


def test_hold_stops_as_fast_as_the_limits_allow() -> None:
    lim = limits2()
    sm = Smoother(lim, DT)
    # Distances in the ratio of the velocity limits: both joints cruise at their limit.
    sm.reset(np.array([-0.9, -1.35]))
    sm.set_target(np.array([0.9, 1.35]))
    run(sm, 1500)
    np.testing.assert_allclose(np.abs(sm.v), lim.velocity, rtol=1e-6)
    assert np.allclose(sm.a, 0.0, atol=1e-9)
    p_before = sm.p.copy()
    ps, outs = run(sm, 2000, hold=True)
    assert set(outs) == {Outcome.HOLD} and sm.at_rest
    vel = np.diff(np.vstack([p_before, ps]), axis=0) / DT
    stop_ticks = [int(np.flatnonzero(np.abs(vel[:, j]) > 1e-9).max()) + 1 for j in range(2)]
    # Time-optimal stop from cruise (a = 0): v/a_max + a_max/j_max per joint.
    expected = lim.velocity / lim.acceleration + lim.acceleration / lim.jerk
    np.testing.assert_allclose(np.array(stop_ticks) * DT, expected, atol=2 * DT)
    # |v| never increases during the stop.
    assert (np.diff(np.abs(vel), axis=0) <= 1e-9).all()


def test_reset_is_at_rest_at_the_given_position() -> None:
    sm = Smoother(limits2(), DT)
    assert not sm.seeded
    sm.reset(np.array([0.3, -0.4]))
    assert sm.seeded and sm.at_rest and sm.stop_time_left == 0.0
    np.testing.assert_array_equal(sm.p, [0.3, -0.4])
    ps, outs = run(sm, 10, hold=True)
    np.testing.assert_array_equal(ps, np.tile([0.3, -0.4], (10, 1)))
    for bad in (np.array([0.0]), np.array([np.nan, 0.0])):
        with pytest.raises(ValueError, match="2 finite positions"):
            sm.reset(bad)


@pytest.mark.parametrize("target", [[math.inf, 0.0], [1e12, 0.0], [-math.inf, 1.0]])
def test_ruckig_error_brakes_from_the_last_good_state(target) -> None:
    lim = limits2()
    sm = Smoother(lim, DT)
    sm.reset(np.zeros(2))
    sm.set_target(np.array([0.9, 1.5]))
    ps1, _ = run(sm, 300)                    # moving
    v_before = sm.v.copy()
    sm.set_target(np.array(target))          # Ruckig cannot take this target
    ps2, outs = run(sm, 1500)
    assert set(outs) == {Outcome.BRAKE_ERROR}
    assert sm.ruckig_errors == 1500 and sm.last_error
    # Never the raw target: it brakes to rest close to where it was, within the limits.
    assert sm.at_rest
    assert np.all(np.abs(sm.p - ps1[-1]) <= np.abs(v_before) * 1.0 + 1e-9)
    assert no_excess(np.vstack([[0.0, 0.0], ps1, ps2]), lim)
    # A good target afterwards is followed again, smoothly.
    sm.set_target(np.array([0.0, 0.0]))
    ps3, outs3 = run(sm, 3000)
    assert outs3[-1] is Outcome.FINISHED
    assert no_excess(np.vstack([[0.0, 0.0], ps1, ps2, ps3]), lim)


def test_position_guard_brakes_before_the_limit() -> None:
    # Community Ruckig has no position limits: a target beyond the range (the host clamps, this
    # checks the second line of defence) must not drive the output past the limit.
    lim = limits2()
    sm = Smoother(lim, DT)
    sm.reset(np.array([0.0, 0.0]))
    sm.set_target(np.array([3.0, -5.0]))
    ps, outs = run(sm, 4000)
    assert Outcome.BRAKE_LIMIT in outs and sm.limit_brakes > 0
    assert (ps <= lim.upper + 1e-12).all() and (ps >= lim.lower - 1e-12).all()
    assert sm.at_rest
    # Joint a (the first to reach its limit) stops just short of it; the guard halts the
    # whole arm (as MoveIt Servo's halt_all_joints does), so joint b stops on its way.
    assert 0.95 < ps[-1, 0] <= 1.0 + 1e-12            # within EXTENT_TOL of the limit
    assert lim.lower[1] <= ps[-1, 1] < -1.0
    assert no_excess(np.vstack([[0.0, 0.0], ps]), lim)
    assert sm.stop_mask[0]


def test_guard_lets_a_joint_outside_its_range_come_back() -> None:
    lim = limits2()
    sm = Smoother(lim, DT)
    sm.reset(np.array([1.05, 0.0]))           # switched on 5 cm above the range
    sm.set_target(np.array([0.5, 0.0]))
    ps, outs = run(sm, 3000)
    assert outs[-1] is Outcome.FINISHED
    assert ps[:, 0].max() <= 1.05 + 1e-12       # never further out
    np.testing.assert_allclose(sm.p, [0.5, 0.0], atol=1e-9)


def test_constructor_checks_dt() -> None:
    for bad in (0.0, -0.001, math.nan):
        with pytest.raises(ConfigError, match="dt must be > 0"):
            Smoother(limits2(), bad)
