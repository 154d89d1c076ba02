"""Table tests of the pure safety-shield functions and the limit-hit latch."""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest

from xcontrol.control.safety import (
    EXTENT_TOL,
    LimitLatch,
    ShieldConfig,
    clamp_positions,
    difference_bounds,
    difference_excess,
    jump_mask,
    stop_extent_ok,
    workspace_violations,
)
from xcontrol.errors import ConfigError
from xcontrol.robots.limits import JointLimits

LO = np.array([-1.0, -2.0, 0.0])
HI = np.array([1.0, 2.0, 0.5])


def limits3() -> JointLimits:
    return JointLimits(names=("a", "b", "c"), lower=LO, upper=HI, velocity=[1.0, 2.0, 0.5],
                       acceleration=[4.0, 8.0, 2.0], jerk=[40.0, 80.0, 20.0],
                       hardware_lower=LO - 0.1, hardware_upper=HI + 0.1,
                       hardware_velocity=[1.0, 2.0, 0.5])


@pytest.mark.parametrize("q, expected, hit", [
    ([0.0, 0.0, 0.25], [0.0, 0.0, 0.25], [False, False, False]),
    ([-1.0, 2.0, 0.0], [-1.0, 2.0, 0.0], [False, False, False]),        # exactly on the limits
    ([-1.0 - 1e-12, 2.0, 0.5 + 1e-12], [-1.0, 2.0, 0.5], [True, False, True]),
    ([5.0, -7.0, 0.3], [1.0, -2.0, 0.3], [True, True, False]),
    ([1e300, -1e300, 1e300], [1.0, -2.0, 0.5], [True, True, True]),
])
def test_clamp_positions(q, expected, hit) -> None:
    out, mask = clamp_positions(np.array(q), LO, HI)
    np.testing.assert_array_equal(out, expected)
    np.testing.assert_array_equal(mask, hit)


def test_clamp_positions_in_place() -> None:
    q = np.array([3.0, 0.0, -1.0])
    out, _ = clamp_positions(q, LO, HI, out=q)
    assert out is q
    np.testing.assert_array_equal(q, [1.0, 0.0, 0.0])


@pytest.mark.parametrize("dq, elapsed, expected", [
    ([0.0, 0.0, 0.0], 0.01, [False, False, False]),
    # 0.29 rad in a window of 0.1 s is 2.9 rad/s < 3 x 1.0 rad/s.
    ([0.29, 0.0, 0.0], 0.01, [False, False, False]),
    ([0.31, 0.0, 0.0], 0.01, [True, False, False]),
    # A longer gap than the window lowers the implied speed: 0.31 / 0.2 = 1.55 rad/s.
    ([0.31, 0.0, 0.0], 0.2, [False, False, False]),
    ([0.0, -0.61, 0.16], 0.05, [False, True, True]),
])
def test_jump_mask(dq, elapsed, expected) -> None:
    ref = np.array([0.1, 0.2, 0.3])
    vel = np.array([1.0, 2.0, 0.5])
    mask, speed = jump_mask(ref + np.array(dq), ref, elapsed, vel, 3.0, 0.1)
    np.testing.assert_array_equal(mask, expected)
    np.testing.assert_allclose(speed, np.abs(dq) / max(elapsed, 0.1))


BOXES = {"RA": ((0.0, -1.0, -0.5), (1.0, 0.0, 0.5)), "LA": ((0.0, 0.0, -0.5), (1.0, 1.0, 0.5))}


@pytest.mark.parametrize("ee, expected", [
    ({"RA": [0.5, -0.5, 0.0], "LA": [0.5, 0.5, 0.0]}, []),
    ({"RA": [1.0, 0.0, 0.5], "LA": [0.0, 0.0, -0.5]}, []),                  # on the faces
    ({"RA": [1.3, -0.5, 0.0], "LA": [0.5, 0.5, 0.0]}, [("RA", 0.3)]),
    ({"RA": [1.3, 0.4, 0.0], "LA": [0.5, 0.5, 0.0]}, [("RA", 0.5)]),         # corner: 3-4-5
    ({"RA": [0.5, -0.5, 0.0]}, [("LA", math.inf)]),                          # missing
    ({"RA": [np.nan, -0.5, 0.0], "LA": [0.5, 0.5, 0.0]}, [("RA", math.inf)]),
    ({"RA": [0.5, -0.5, 0.0], "LA": [0.5, 0.5, -0.75]}, [("LA", 0.25)]),
])
def test_workspace_violations(ee, expected) -> None:
    got = workspace_violations({k: np.array(v) for k, v in ee.items()}, BOXES)
    assert [s for s, _ in got] == [s for s, _ in expected]
    for (_, d), (_, e) in zip(got, expected, strict=True):
        assert d == pytest.approx(e)


def test_workspace_without_boxes_is_free() -> None:
    assert workspace_violations({"RA": np.array([99.0, 99.0, 99.0])}, {}) == []


@pytest.mark.parametrize("emin, emax, current, expected", [
    ([-0.5, 0.0, 0.1], [0.5, 1.0, 0.4], [0.0, 0.5, 0.2], [True, True, True]),
    ([-1.0, -2.0, 0.0], [1.0, 2.0, 0.5], [0.0, 0.0, 0.2], [True, True, True]),   # exactly
    ([-1.0 - 1e-9, 0.0, 0.0], [0.0, 2.0 + 1e-9, 0.5], [0.0, 0.0, 0.2], [False, False, True]),
    # Joint a already above its range (switched on there) may brake back toward it ...
    ([1.1, 0.0, 0.1], [1.2, 0.0, 0.1], [1.2, 0.0, 0.1], [True, True, True]),
    # ... but never further out than where it is.
    ([1.2, 0.0, 0.1], [1.3, 0.0, 0.1], [1.2, 0.0, 0.1], [False, True, True]),
])
def test_stop_extent_ok(emin, emax, current, expected) -> None:
    ok = stop_extent_ok(np.array(emin), np.array(emax), LO, HI, np.array(current))
    np.testing.assert_array_equal(ok, expected)


def test_extent_tolerance_is_tiny() -> None:
    ok = stop_extent_ok(LO - 0.5 * EXTENT_TOL, HI + 0.5 * EXTENT_TOL, LO, HI, np.zeros(3))
    assert ok.all()


def test_difference_bounds_values() -> None:
    lim = limits3()
    b = difference_bounds(lim, 0.001)
    assert b.shape == (3, 3) and not b.flags.writeable
    # Dominated by the limits: v dt, a dt^2, j dt^3 with a tiny slack.
    np.testing.assert_allclose(b[0], lim.velocity * 1e-3, rtol=1e-6)
    np.testing.assert_allclose(b[1], lim.acceleration * 1e-6, rtol=1e-6)
    np.testing.assert_allclose(b[2], lim.jerk * 1e-9, rtol=1e-4)
    assert (b[2] > lim.jerk * 1e-9).all()


def _ramp(rate: float, n: int = 200) -> np.ndarray:
    """Constant velocity ``rate`` [rad/s] on joint a from rest, at 1 kHz (infinite a, j)."""
    p = np.zeros((n, 3))
    p[:, 0] = rate * 1e-3 * np.arange(n)
    return p


@pytest.mark.parametrize("kind, positions, expect_violation", [
    ("velocity", np.zeros((50, 3)), False),
    ("position", np.tile(HI, (5, 1)), False),
    ("position", np.tile(HI + [1e-6, 0, 0], (5, 1)), True),
    ("position", np.tile(LO - [0, 1e-6, 0], (5, 1)), True),
    ("velocity", _ramp(1.01), True),
    ("acceleration", _ramp(0.5), True),     # the step from rest to 0.5 rad/s in one tick
    ("jerk", _ramp(0.001), True),
])
def test_difference_excess_detects(kind, positions, expect_violation) -> None:
    ex = difference_excess(positions, 1e-3, limits3())
    assert (ex[kind].max() > 0) == expect_violation


def test_difference_excess_passes_a_jerk_limited_profile() -> None:
    # Exact samples of a jerk-limited start: j = j_max for 0.05 s, then -j_max for 0.05 s.
    lim = limits3()
    j = lim.jerk[0]
    t = np.arange(0, 0.2, 1e-3)
    t1 = np.minimum(t, 0.05)
    t2 = np.clip(t - 0.05, 0, 0.05)
    t3 = np.clip(t - 0.1, 0, None)
    a1 = j * 0.05
    v1 = j * 0.05 ** 2 / 2
    p1 = j * 0.05 ** 3 / 6
    v2 = v1 + a1 * 0.05 - j * 0.05 ** 2 / 2
    p2 = p1 + v1 * 0.05 + a1 * 0.05 ** 2 / 2 - j * 0.05 ** 3 / 6
    p = np.where(t <= 0.05, j * t1 ** 3 / 6,
                 np.where(t <= 0.1, p1 + v1 * t2 + a1 * t2 ** 2 / 2 - j * t2 ** 3 / 6,
                          p2 + v2 * t3))
    assert v2 <= lim.velocity[0] and a1 <= lim.acceleration[0]
    positions = np.zeros((t.size, 3))
    positions[:, 0] = p
    ex = difference_excess(positions, 1e-3, lim)
    assert all(v.max() == 0.0 for v in ex.values())
    # The same profile at 1.1 x the jerk limit is caught.
    positions[:, 0] = 1.1 * p
    assert difference_excess(positions, 1e-3, lim)["jerk"].max() > 0


def test_limit_latch_logs_once_until_it_clears(caplog) -> None:
    latch = LimitLatch(prefix="[r] ")
    names = ("a", "b", "c")
    with caplog.at_level(logging.INFO, logger="xcontrol.control.safety"):
        assert latch.update("position", names, np.array([True, False, False]),
                            np.array([1.5, 0, 0]), np.array([1.0, 0, 0])) == 1
        for _ in range(10):
            assert latch.update("position", names, np.array([True, False, False])) == 0
        assert latch.active("position") == ("a",)
        assert latch.update("position", names, np.array([True, True, False])) == 1
        assert latch.update("position", names, None) == 0          # both clear
        assert latch.active("position") == ()
        assert latch.update("position", names, np.array([True, False, False])) == 1
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    infos = [r.getMessage() for r in caplog.records if r.levelno == logging.INFO]
    assert warnings == [
        "[r] position limit hit on a: 1.5 vs limit 1 (logged once until it clears)",
        "[r] position limit hit on b (logged once until it clears)",
        "[r] position limit hit on a (logged once until it clears)"]
    assert infos == ["[r] position limit on a cleared", "[r] position limit on b cleared"]
    assert latch.started == {"position": 3}


def test_limit_latch_kinds_are_independent() -> None:
    latch = LimitLatch()
    latch.update("jump", ("a", "b"), np.array([True, False]))
    latch.update("position", ("a", "b"), np.array([False, True]))
    assert latch.active("jump") == ("a",) and latch.active("position") == ("b",)


def test_shield_config_from_dict_profile_layout() -> None:
    cfg = ShieldConfig.from_dict({"jump_speed_factor": 4, "workspace": {
        "RA": {"min": [-0.2, -1.05, -0.7], "max": [0.95, 0.35, 0.55]}}}, where="x.yaml:shield")
    assert cfg.jump_speed_factor == 4.0
    assert cfg.workspace == {"RA": ((-0.2, -1.05, -0.7), (0.95, 0.35, 0.55))}


@pytest.mark.parametrize("d, message", [
    ({"jump_speed_factor": 0.5}, "jump_speed_factor must be in [1, 20]"),
    ({"jump_speed_factor": 1e9}, "jump_speed_factor must be in [1, 20]"),
    ({"teleport_factor": 2.0}, "teleport_factor must be in [jump_speed_factor"),
    ({"max_projection_m": 5.0}, "max_projection_m must be in [0, 0.5]"),
    ({"jump_window_s": 0}, "jump_window_s must be > 0"),
    ({"jump_window_s": "fast"}, "x.yaml:shield.jump_window_s: expected a number"),
    ({"teleport": 3}, "unknown key(s) teleport; known: jump_speed_factor, jump_window_s, "
                      "max_projection_m, teleport_factor, workspace"),
    ({"workspace": {"RA": {"min": [0, 0, 0], "max": [1, 1]}}}, "workspace.RA"),
    ({"workspace": {"RA": {"min": [0, 0, 0], "max": [1, -1, 1]}}}, "min < max"),
    ({"workspace": {"RA": {"lo": [0, 0, 0], "max": [1, 1, 1]}}}, "needs exactly 'min' and "
                                                                 "'max'"),
])
def test_shield_config_rejects(d, message) -> None:
    with pytest.raises(ConfigError) as e:
        ShieldConfig.from_dict(d, where="x.yaml:shield")
    assert message in str(e.value)


@pytest.mark.parametrize("q, dt, reason", [
    ([0.0, 0.0], 0.004, ""),
    ([0.0, 0.0, 0.0], 0.004, "malformed command (shape (3,), expected (2,))"),
    ([np.nan, 0.0], 0.004, "non-finite command"),
    ([0.0, 3.5], 0.004, "position 3.500000 of b outside the hardware range [-3.0000, 3.0000]"),
    ([-1.6, 0.0], 0.004, "position -1.600000 of a outside the hardware range"),
    ([0.0, 0.0], 0.0, "command period dt_s=0.0 is not positive"),
])
def test_hardware_refusal_table(q, dt, reason) -> None:
    from xcontrol.control.safety import hardware_refusal

    lim = JointLimits(names=("a", "b"), lower=[-1.4, -2.9], upper=[1.4, 2.9],
                      velocity=[1.0, 1.0], acceleration=[1.0, 1.0], jerk=[1.0, 1.0],
                      hardware_lower=[-1.5, -3.0], hardware_upper=[1.5, 3.0],
                      hardware_velocity=[1.0, 1.0])
    mid = 0.5 * (lim.hardware_lower + lim.hardware_upper)
    half = 0.5 * (lim.hardware_upper - lim.hardware_lower)
    got = hardware_refusal(np.asarray(q, dtype=float), dt, lim, mid, half)
    assert (got == "") if not reason else got.startswith(reason), got
