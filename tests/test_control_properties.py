"""Property tests of the control core: random adversarial targets never break a limit.

Hypothesis draws scenarios (target streams with NaN, ±inf, 1e300, jumps, out-of-range values,
wrong DoF, bad names, replayed sequence numbers, silences, stale deliveries, late ticks,
e-stops, backend faults, dropped and frozen states) and runs them through the real path:
``make_driver({"type": "mock"})`` → :class:`DriverHost` (validation, shield, Ruckig) → mock.
The applied commands are then checked *independently of the host*: per trajectory epoch, every
position inside ``[lower, upper]`` and the first/second/third finite differences at the tick
period within ``v dt``, ``a dt²``, ``j dt³`` (tolerance: 1e-9 relative plus float64 rounding).
Each robot gets 50 examples x 2000 ticks = 10^5 ticks.
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st

from xcontrol.control.driver import make_driver
from xcontrol.control.host import DriverHost, HostConfig
from xcontrol.control.timing import FakeClock
from xcontrol.control.types import HostStatus, JointTarget
from xcontrol.robots.limits import JointLimits

TICKS_PER_EXAMPLE = 2000
EXAMPLES = 50
RATE_HZ = 1000.0
DT = 1.0 / RATE_HZ
EPS = np.finfo(np.float64).eps


def gen3_like() -> JointLimits:
    """7 DoF, Kinova Gen3 URDF positions/velocities, hand-picked acceleration and jerk."""
    hw = np.array([2 * math.pi, 2.24, 2 * math.pi, 2.57, 2 * math.pi, 2.09, 2 * math.pi])
    vel = np.array([1.3963] * 4 + [1.2218] * 3)
    return JointLimits(names=tuple(f"joint_{i}" for i in range(1, 8)), lower=-hw + 0.1,
                       upper=hw - 0.1, velocity=vel, acceleration=[2.0] * 4 + [4.0] * 3,
                       jerk=[20.0] * 4 + [40.0] * 3, hardware_lower=-hw, hardware_upper=hw,
                       hardware_velocity=vel)


def dual_arm_like() -> JointLimits:
    """14 DoF, TIAGo++-like arms (hardware.md 2.2) with a 0.07 rad margin."""
    lo = np.array([-1.1781, -1.1781, -0.7854, -0.3927, -2.0944, -1.4137, -2.0944])
    hi = np.array([1.5708, 1.5708, 3.9270, 2.3562, 2.0944, 1.4137, 2.0944])
    vel = np.array([1.95, 1.95, 2.35, 2.35, 1.95, 1.76, 1.76])
    names = tuple(f"arm_{side}_{i}_joint" for side in ("left", "right") for i in range(1, 8))
    lo2, hi2, vel2 = np.tile(lo, 2), np.tile(hi, 2), np.tile(vel, 2)
    return JointLimits(names=names, lower=lo2 + 0.07, upper=hi2 - 0.07, velocity=vel2,
                       acceleration=np.full(14, 3.5), jerk=np.full(14, 35.0),
                       hardware_lower=lo2, hardware_upper=hi2, hardware_velocity=vel2)


ROBOTS = {"gen3_like": gen3_like(), "dual_arm_like": dual_arm_like()}


def violations(applied: np.ndarray, epochs: np.ndarray, limits: JointLimits) -> dict[str, int]:
    """Samples breaking each limit, computed from the applied positions alone."""
    scale = np.maximum(np.abs(limits.hardware_lower), np.abs(limits.hardware_upper)) + 2.0
    rounding = 16.0 * EPS * scale
    out = {"non_finite": int((~np.isfinite(applied)).any(axis=1).sum()), "position": 0,
           "velocity": 0, "acceleration": 0, "jerk": 0}
    lim = {"velocity": limits.velocity, "acceleration": limits.acceleration,
           "jerk": limits.jerk}
    tol_pos = 1e-9 * np.maximum(np.abs(limits.lower), np.abs(limits.upper))
    out["position"] = int(((applied < limits.lower - tol_pos)
                           | (applied > limits.upper + tol_pos)).any(axis=1).sum())
    starts = np.r_[0, np.flatnonzero(np.diff(epochs)) + 1, len(epochs)]
    for a, b in zip(starts[:-1], starts[1:], strict=True):
        seg = applied[a:b]
        # Each epoch starts at rest at its first sample.
        x = np.concatenate([np.repeat(seg[:1], 3, axis=0), seg])
        for k, name in enumerate(("velocity", "acceleration", "jerk"), start=1):
            x = np.diff(x, axis=0)
            bound = lim[name] * DT ** k * (1.0 + 1e-9) + rounding * 2.0 ** k
            out[name] += int((np.abs(x[3 - k:]) > bound).any(axis=1).sum())
    return out


KINDS = ("smooth", "sweep", "sweep", "uniform", "limits", "nan", "posinf", "neginf", "huge", "jump",
         "wrong_dof", "bad_names", "old_seq", "silence", "stale_delivery", "special")
EVENTS = ("none", "none", "none", "estop", "release", "fault", "clear", "drop", "freeze",
          "unfreeze", "late")

special_floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
segment = st.tuples(
    st.integers(1, 250),                       # ticks in this segment
    st.sampled_from(KINDS),
    st.integers(1, 25),                        # send a target every N ticks
    st.sampled_from(EVENTS),
    st.lists(special_floats, min_size=1, max_size=4),
)
scenario = st.tuples(st.integers(0, 2**32 - 1), st.lists(segment, min_size=1, max_size=40))


def run_scenario(limits: JointLimits, seed: int, segments: list) -> dict:
    n = limits.dof
    rng = np.random.default_rng(seed)
    clock = FakeClock()
    driver = make_driver({"type": "mock", "lag_s": float(rng.uniform(0.0, 0.03)),
                          "latency_ticks": int(rng.integers(0, 3)),
                          "noise": float(rng.choice([0.0, 1e-5])), "seed": seed},
                         limits=limits, clock=clock)
    applied = np.full((TICKS_PER_EXAMPLE, n), np.nan)
    epochs = np.zeros(TICKS_PER_EXAMPLE, dtype=np.int64)
    count = [0]
    sent_in_fault = [0]

    blind = [0]

    def on_applied(cmd) -> None:
        if cmd.refused:
            # A command the robot refused did not move it (the robot is in its own fault
            # reaction); the next applied command starts a new stretch of motion.
            blind[0] += 1
            return
        i = count[0]
        applied[i] = cmd.q
        epochs[i] = cmd.epoch + 1_000_000 * blind[0]
        count[0] = i + 1
        if cmd.status is HostStatus.FAULT:
            sent_in_fault[0] += 1

    host = DriverHost(driver, limits, HostConfig(rate_hz=RATE_HZ), clock=clock,
                      on_applied=on_applied)
    driver.connect()
    mid = 0.5 * (limits.lower + limits.upper)
    half = 0.5 * (limits.upper - limits.lower)
    walk = mid.copy()
    freq = rng.uniform(0.5, 2.0, n) * limits.velocity / (2 * math.pi * 1.3 * half)
    phase = rng.uniform(0.0, 2 * math.pi, n)
    seq = 0
    tick = 0
    seg_i = 0
    while tick < TICKS_PER_EXAMPLE:
        ticks, kind, every, event, specials = segments[seg_i % len(segments)]
        seg_i += 1
        if event == "estop":
            host.estop("property test")
        elif event == "release":
            host.release_estop()
        elif event == "fault":
            driver.inject_fault("property test fault")
        elif event == "clear":
            host.clear_fault()
        elif event == "drop":
            driver.inject_drop(int(rng.integers(1, 80)))
        elif event == "freeze":
            driver.inject_freeze(int(rng.integers(1, 400)))
        elif event == "unfreeze":
            driver.inject_freeze(0)
        for j in range(ticks):
            if tick >= TICKS_PER_EXAMPLE:
                break
            if kind != "silence" and j % every == 0:
                seq += 1
                s = seq
                names = None
                walk += rng.normal(0.0, 0.02, n)
                if kind == "smooth":
                    q = walk.copy()
                elif kind == "sweep":
                    # Up to 2x the velocity limit, 30 % past the limits: clamped, braked.
                    q = mid + 1.3 * half * np.sin(2 * math.pi * freq * clock.t + phase)
                elif kind == "uniform":
                    q = rng.uniform(limits.lower - 2 * math.pi, limits.upper + 2 * math.pi)
                elif kind == "limits":
                    pick = rng.integers(0, 4, n)
                    q = np.choose(pick, [limits.lower, limits.upper, limits.lower - 1e-12,
                                         limits.upper + 1e-12])
                elif kind in ("nan", "posinf", "neginf", "huge"):
                    q = walk.copy()
                    q[rng.integers(n)] = {"nan": np.nan, "posinf": np.inf, "neginf": -np.inf,
                                          "huge": 1e300}[kind]
                elif kind == "jump":
                    q = mid + half * rng.uniform(-1.0, 1.0, n)
                elif kind == "wrong_dof":
                    q = walk[: int(rng.integers(0, n))].copy()
                elif kind == "bad_names":
                    q = walk.copy()
                    names = tuple(limits.names[:-1]) + ("not_a_joint",)
                elif kind == "old_seq":
                    q = walk.copy()
                    s = seq - int(rng.integers(1, 10))
                elif kind == "special":
                    q = walk.copy()
                    for v in specials:
                        q[rng.integers(n)] = v
                else:  # stale_delivery: received, then the loop stalls past the timeout
                    q = walk.copy()
                host.set_target(JointTarget(q=q, seq=s, names=names, stamp_s=clock.t))
                if kind == "stale_delivery":
                    clock.advance(0.1 + DT)
            host.step()
            tick += 1
            late = event == "late" and j % 50 == 0
            clock.advance(DT * (1 + (int(rng.integers(1, 20)) if late else 0)))
        np.clip(walk, limits.lower - 0.3, limits.upper + 0.3, out=walk)
        if host.status is HostStatus.FAULT and rng.random() < 0.7:
            driver.inject_freeze(0)
            host.clear_fault()
    m = count[0]
    return {"violations": violations(applied[:m], epochs[:m], limits), "applied": m,
            "refusals": [r for r in driver.refusals if not r.startswith("robot in fault")],
            "sent_in_fault": sent_in_fault[0],
            "check_failures": host.smoother.check_failures, "host": host}


@pytest.mark.parametrize("robot", sorted(ROBOTS))
def test_adversarial_targets_never_break_a_limit(robot: str) -> None:
    limits = ROBOTS[robot]
    totals = {"ticks": 0, "applied": 0, "ruckig_errors": 0, "limit_brakes": 0, "estops": 0,
              "faults": 0, "holds": 0, "rejected": 0}
    logging.getLogger("xcontrol.control").setLevel(logging.CRITICAL)

    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True, database=None,
              phases=[Phase.explicit, Phase.generate],
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(scenario)
    def check(sc) -> None:
        seed, segments = sc
        r = run_scenario(limits, seed, segments)
        assert r["violations"] == {"non_finite": 0, "position": 0, "velocity": 0,
                                   "acceleration": 0, "jerk": 0}, r["violations"]
        # The robot never refuses a command for its limits. It does refuse commands sent while
        # it is in a backend fault that the host could not see yet (the fault came with dropped
        # state readings): the host then enters FAULT and stops sending.
        assert r["refusals"] == []
        assert r["sent_in_fault"] == 0
        assert r["check_failures"] == 0
        c = r["host"].counters()
        totals["ticks"] += c["ticks"]
        totals["applied"] += r["applied"]
        for k in ("ruckig_errors", "limit_brakes", "estops", "faults", "holds"):
            totals[k] += c[k]
        totals["rejected"] += sum(v for k, v in c.items() if k.startswith("rejected_"))

    try:
        check()
    finally:
        logging.getLogger("xcontrol.control").setLevel(logging.NOTSET)
    assert totals["ticks"] == EXAMPLES * TICKS_PER_EXAMPLE == 100_000
    # The scenarios did exercise the paths they are meant to (not a vacuous pass).
    assert totals["applied"] > 30_000
    assert totals["rejected"] > 100
    assert totals["estops"] > 0 and totals["faults"] > 0 and totals["holds"] > 0
