"""``xcontrol bench driver``: the driver host and the mock robot under adversarial targets.

Example::

    xcontrol bench driver --robot tiago_dual --rate 1000 --seconds 10 --ticks 1000000 --json

Two phases, both through the real path (``make_driver({"type": "mock"})`` → DriverHost →
validation → shield → Ruckig → mock):

1. **Fake clock** (faster than real time): ``--ticks`` ticks on a
   :class:`~xcontrol.control.timing.FakeClock`. Reports the tick cost (wall time of
   ``host.step()``, p50/p99/max [µs]) and the limit violations of the applied commands.
2. **Real time**: ``--seconds`` of the loop paced by a
   :class:`~xcontrol.control.timing.RateLimiter` on the monotonic clock. Reports the period
   error ``|actual period - 1/rate|`` (p50/p99/max [ms]), the tick cost and violations again.

The targets are adversarial: a fast sinusoidal stream that overshoots the joint limits, with
NaN, ±inf, 1e300, teleport jumps, wrong DoF, unknown joint names, replayed sequence numbers,
silences longer than the command timeout, e-stops, injected backend faults, dropped and frozen
states, and (fake clock only) late ticks. Violations are counted independently of the host
from the applied positions, per trajectory epoch: position outside ``[lower, upper]``, or a
first/second/third finite difference over ``v dt``, ``a dt²``, ``j dt³`` (relative tolerance
1e-9 plus float64 rounding, :func:`~xcontrol.control.safety.difference_bounds`).

``--robot`` is a robot of the catalog (``xcontrol robots``); ``gen3_builtin`` is a built-in
Kinova-Gen3-like 7-DoF limit set (URDF position and velocity limits, hardware.md 1.1) for use
without a profile. The JSON holds ``ticks``, ``violations``, ``tick_us_p50``, ``tick_us_p99``
(fake-clock phase) and ``period_err_ms_p99`` (real-time phase), plus both phases in full.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections.abc import Callable
from typing import Any

import numpy as np

HELP = "driver host + mock robot under adversarial targets: tick cost, period error, violations"

#: Name of the built-in 7-DoF limit set.
BUILTIN = "gen3_builtin"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default=BUILTIN,
                   help=f"robot profile name, or {BUILTIN} (default) for built-in Gen3-like limits")
    p.add_argument("--rate", type=float, default=1000.0, help="control rate [Hz] (100-1000)")
    p.add_argument("--seconds", type=float, default=5.0, help="real-time phase length [s]")
    p.add_argument("--ticks", type=int, default=1_000_000,
                   help="fake-clock phase length [ticks] (default 1e6)")
    p.add_argument("--seed", type=int, default=0, help="seed of the adversarial targets")
    p.add_argument("--spin-us", type=float, default=0.0,
                   help="busy-wait the last N µs of each real-time sleep (default 0: sleep only)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def builtin_gen3_limits() -> Any:
    """A Kinova Gen3 7-DoF-like limit set (hardware.md 1.1) for benches without a profile.

    Positions: URDF ±2.24/±2.57/±2.09 rad on joints 2/4/6, ±2π on the continuous joints (the
    ``use_external_cable`` variant), minus a 0.1 rad margin (MoveIt's default). Velocities: the
    URDF 1.3963 rad/s (joints 1-4) and 1.2218 rad/s (joints 5-7). Acceleration and jerk are an
    engineering choice (2 / 4 rad/s², 20 / 40 rad/s³): Kinova publishes no jerk limit.
    """
    from xcontrol.robots.limits import JointLimits

    hw = np.array([2 * math.pi, 2.24, 2 * math.pi, 2.57, 2 * math.pi, 2.09, 2 * math.pi])
    vel = np.array([1.3963] * 4 + [1.2218] * 3)
    return JointLimits(
        names=tuple(f"joint_{i}" for i in range(1, 8)), lower=-hw + 0.1, upper=hw - 0.1,
        velocity=vel, acceleration=np.array([2.0] * 4 + [4.0] * 3),
        jerk=np.array([20.0] * 4 + [40.0] * 3), hardware_lower=-hw, hardware_upper=hw,
        hardware_velocity=vel,
        sources={"position": "Gen3 URDF minus 0.1 rad", "velocity": "Gen3 URDF",
                 "acceleration": "engineering choice", "jerk": "engineering choice"})


def _robot(name: str) -> tuple[Any, Callable[[np.ndarray], dict[str, np.ndarray]] | None,
                               dict[str, Any], str]:
    """(limits, ee_fn, workspace boxes, description) of ``name``."""
    if name == BUILTIN:
        return builtin_gen3_limits(), None, {}, f"{BUILTIN} (built-in Gen3-like limits, no FK)"
    from xcontrol.robots.catalog import load_robot

    model = load_robot(name)
    boxes = {seg: (tuple(b.lower), tuple(b.upper))
             for seg, b in model.profile.workspace.items()}
    segs = tuple(boxes)

    def ee_fn(q: np.ndarray) -> dict[str, np.ndarray]:
        return {s: model.ee_single(q, s) for s in segs}

    return model.limits, (ee_fn if segs else None), boxes, f"{name} (catalog profile)"


class _Adversary:
    """Drives one host + mock with adversarial targets, e-stops and faults."""

    def __init__(self, host: Any, driver: Any, limits: Any, rate_hz: float, seed: int,
                 late_ticks: bool) -> None:
        from xcontrol.control.types import JointTarget

        self.JointTarget = JointTarget
        self.host = host
        self.driver = driver
        self.rng = np.random.default_rng(seed)
        self.rate = rate_hz
        self.late_ticks = late_ticks
        n = limits.dof
        self.n = n
        self.mid = 0.5 * (limits.lower + limits.upper)
        self.half = 0.5 * (limits.upper - limits.lower)
        # A stream up to 20 % past the limits, up to 2x the velocity limit.
        self.amp = self.half * self.rng.uniform(0.3, 1.2, n)
        self.freq = self.rng.uniform(0.5, 2.0, n) * limits.velocity / (2 * math.pi * self.amp)
        self.phase = self.rng.uniform(0, 2 * math.pi, n)
        self.names = limits.names
        self.seq = 0
        self.next_send = 0
        self.quiet_until = -1
        self.estop_until = -1
        self.fault_until = -1
        self.k = 0

    def nominal(self, t: float) -> np.ndarray:
        q: np.ndarray = self.mid + self.amp * np.sin(2 * math.pi * self.freq * t + self.phase)
        return q

    def before_tick(self, t: float) -> int:
        """Inject this tick's events; returns extra ticks of lateness (fake clock only)."""
        rng, k, rate = self.rng, self.k, self.rate
        self.k += 1
        if k == self.estop_until:
            self.host.release_estop()
        if k == self.fault_until:
            self.driver.inject_freeze(0)
            self.host.clear_fault()
        if self.estop_until < k and rng.random() < 0.2 / rate:
            self.host.estop("bench")
            self.estop_until = k + int(rng.uniform(0.05, 0.5) * rate)
        if self.fault_until < k and rng.random() < 0.15 / rate:
            if rng.random() < 0.5:
                self.driver.inject_fault("bench fault")
            else:
                self.driver.inject_freeze(-1)
            self.fault_until = k + int(rng.uniform(0.05, 0.3) * rate)
        if rng.random() < 1.0 / rate:
            self.driver.inject_drop(int(rng.integers(1, 5)))
        if k > self.quiet_until and rng.random() < 0.5 / rate:
            self.quiet_until = k + int(rng.uniform(0.05, 0.4) * rate)
        if k >= self.next_send and k > self.quiet_until:
            self.next_send = k + int(rng.integers(1, max(2, int(rate / 30))))
            self.host.set_target(self._target(t))
        if self.late_ticks and rng.random() < 0.002:
            return int(rng.integers(1, 10))
        return 0

    def _target(self, t: float) -> Any:
        rng = self.rng
        q = self.nominal(t)
        names = None
        self.seq += 1
        seq = self.seq
        r = rng.random()
        if r < 0.02:
            q[rng.integers(self.n)] = np.nan
        elif r < 0.03:
            q[rng.integers(self.n)] = np.inf
        elif r < 0.04:
            q[rng.integers(self.n)] = -np.inf
        elif r < 0.05:
            q[rng.integers(self.n)] = 1e300 * rng.choice((-1.0, 1.0))
        elif r < 0.08:
            q[rng.integers(self.n)] += rng.uniform(0.5, 3.0) * rng.choice((-1.0, 1.0))
        elif r < 0.09:
            q = q[:-1]
        elif r < 0.10:
            names = tuple(self.names[:-1]) + ("no_such_joint",)
        elif r < 0.12:
            seq = max(0, self.seq - int(rng.integers(1, 5)))
        elif r < 0.14:
            names = tuple(reversed(self.names))
            q = q[::-1].copy()
        return self.JointTarget(q=q, seq=seq, names=names, stamp_s=t)


class _Recorder:
    """Collects applied positions and checks them chunk by chunk, per epoch."""

    def __init__(self, limits: Any, dt: float, capacity: int = 1 << 16) -> None:
        from xcontrol.control.safety import EXTENT_TOL, difference_bounds

        self.limits = limits
        self.bounds = difference_bounds(limits, dt)
        self.lo = limits.lower - EXTENT_TOL
        self.hi = limits.upper + EXTENT_TOL
        self.buf = np.zeros((capacity, limits.dof))
        self.epochs = np.zeros(capacity, dtype=np.int64)
        self.i = 0
        self.tail = np.zeros((0, limits.dof))
        self.tail_epoch = -1
        self.samples = 0
        self.violations = {"position": 0, "velocity": 0, "acceleration": 0, "jerk": 0}
        self.refused = 0

    def __call__(self, applied: Any) -> None:
        if applied.refused:
            self.refused += 1
        self.buf[self.i] = applied.q
        self.epochs[self.i] = applied.epoch
        self.i += 1
        if self.i == self.buf.shape[0]:
            self.flush()

    def flush(self) -> None:
        m = self.i
        if m == 0:
            return
        p = self.buf[:m]
        ep = self.epochs[:m]
        self.samples += m
        out = (p < self.lo) | (p > self.hi)
        self.violations["position"] += int(out.any(axis=1).sum())
        starts = np.flatnonzero(np.diff(ep)) + 1
        for seg_start, seg_end in zip(np.r_[0, starts], np.r_[starts, m], strict=True):
            seg = p[seg_start:seg_end]
            if seg_start == 0 and ep[0] == self.tail_epoch and self.tail.shape[0] == 3:
                hist = self.tail
            else:
                hist = np.repeat(seg[:1], 3, axis=0)
            x = np.concatenate([hist, seg])
            d = x
            for k, name in enumerate(("velocity", "acceleration", "jerk")):
                d = np.diff(d, axis=0)
                over = np.abs(d[2 - k:]) > self.bounds[k]
                self.violations[name] += int(over.any(axis=1).sum())
            self.tail = x[-3:].copy()
            self.tail_epoch = int(ep[seg_end - 1])
        self.i = 0

    @property
    def total(self) -> int:
        return sum(self.violations.values())


def _phase(limits: Any, ee_fn: Any, boxes: dict[str, Any], rate: float, ticks: int,
           seconds: float, seed: int, realtime: bool, spin_s: float) -> dict[str, Any]:
    from xcontrol.control.driver import make_driver
    from xcontrol.control.host import DriverHost, HostConfig
    from xcontrol.control.safety import ShieldConfig
    from xcontrol.control.timing import FakeClock, MonotonicClock

    fake_clock = FakeClock()
    clock = MonotonicClock(spin_s=spin_s) if realtime else fake_clock
    dt = 1.0 / rate
    driver = make_driver({"type": "mock", "lag_s": 0.01, "latency_ticks": 1, "noise": 1e-5,
                          "seed": seed}, limits=limits, clock=clock, where="bench.driver")
    rec = _Recorder(limits, dt)
    host = DriverHost(driver, limits, HostConfig(rate_hz=rate, shield=ShieldConfig(
        workspace=boxes)), clock=clock, ee_fn=ee_fn, on_applied=rec)
    adv = _Adversary(host, driver, limits, rate, seed, late_ticks=not realtime)
    if realtime:
        ticks = max(1, int(round(seconds * rate)))
    cost = np.zeros(ticks)
    perf = MonotonicClock.now
    driver.connect()
    try:
        if realtime:
            host.rate.reset()
            for k in range(ticks):
                adv.before_tick(clock.now())
                t0 = perf()
                host.step()
                cost[k] = perf() - t0
                host.rate.sleep()
        else:
            for k in range(ticks):
                late = adv.before_tick(fake_clock.t)
                t0 = perf()
                host.step()
                cost[k] = perf() - t0
                fake_clock.advance(dt * (1 + late))
    finally:
        driver.disconnect()
    rec.flush()
    from xcontrol.control.timing import summarize

    c = summarize(cost, 1e6)
    out: dict[str, Any] = {
        "clock": "monotonic (real time)" if realtime else "fake (faster than real time)",
        "ticks": ticks, "applied": rec.samples, "violations": rec.total,
        "violations_by_limit": rec.violations, "refused_by_mock": rec.refused,
        "tick_us_p50": c["p50"], "tick_us_p99": c["p99"], "tick_us_max": c["max"],
        "sections_us_p50": {k: round(v["p50"], 2) for k, v in host.timer.stats().items()},
        "counters": {k: v for k, v in host.counters().items() if v},
    }
    if realtime:
        pe = host.rate.period_error_stats()
        out.update(seconds=seconds, period_err_ms_p50=pe["p50"], period_err_ms_p99=pe["p99"],
                   period_err_ms_max=pe["max"], missed_deadlines=host.rate.overruns)
    return out


def run(args: argparse.Namespace) -> int:
    from xcontrol.errors import ConfigError

    if args.ticks < 1 or args.seconds <= 0:
        raise ConfigError(f"bench driver: --ticks must be >= 1 and --seconds > 0, got "
                          f"{args.ticks} and {args.seconds}")
    limits, ee_fn, boxes, desc = _robot(args.robot)
    control_log = logging.getLogger("xcontrol.control")
    level = control_log.level
    control_log.setLevel(logging.CRITICAL)  # thousands of injected faults would flood the log
    try:
        fake = _phase(limits, ee_fn, boxes, args.rate, args.ticks, args.seconds, args.seed,
                      realtime=False, spin_s=0.0)
        real = _phase(limits, ee_fn, boxes, args.rate, 0, args.seconds, args.seed + 1,
                      realtime=True, spin_s=args.spin_us * 1e-6)
    finally:
        control_log.setLevel(level)
    result = {
        "robot": args.robot, "description": desc, "dof": limits.dof, "rate_hz": args.rate,
        "ticks": fake["ticks"], "violations": fake["violations"] + real["violations"],
        "tick_us_p50": fake["tick_us_p50"], "tick_us_p99": fake["tick_us_p99"],
        "period_err_ms_p50": real["period_err_ms_p50"],
        "period_err_ms_p99": real["period_err_ms_p99"],
        "period_err_ms_max": real["period_err_ms_max"],
        "fake_clock": fake, "real_time": real,
    }
    if args.json:
        sys.stdout.write(json.dumps(result, indent=2) + "\n")
    else:
        sys.stdout.write(
            f"bench driver: {desc}, {limits.dof} DoF at {args.rate:g} Hz\n"
            f"  fake clock : {fake['ticks']} ticks, {fake['violations']} violations "
            f"{fake['violations_by_limit']}, tick p50 {fake['tick_us_p50']:.1f} us "
            f"p99 {fake['tick_us_p99']:.1f} us max {fake['tick_us_max']:.0f} us\n"
            f"  real time  : {real['ticks']} ticks in {args.seconds:g} s, {real['violations']} "
            f"violations, tick p50 {real['tick_us_p50']:.1f} us p99 {real['tick_us_p99']:.1f} us, "
            f"period error p50 {real['period_err_ms_p50']:.3f} ms p99 "
            f"{real['period_err_ms_p99']:.3f} ms max {real['period_err_ms_max']:.3f} ms\n"
            f"  counters   : {fake['counters']}\n")
    return 0 if result["violations"] == 0 and fake["refused_by_mock"] == 0 else 1
