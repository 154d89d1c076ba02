"""Clocks, the rate limiter and the cycle timer, driven deterministically by a FakeClock."""

from __future__ import annotations

import numpy as np
import pytest

from xcontrol.control.timing import (
    Clock,
    CycleTimer,
    FakeClock,
    MonotonicClock,
    RateLimiter,
    summarize,
)
from xcontrol.errors import ConfigError


def test_fake_clock_moves_only_when_told() -> None:
    c = FakeClock(10.0)
    assert c.now() == 10.0 == c.now()
    c.advance(0.5)
    c.sleep(0.25)
    c.sleep(-1.0)            # a negative sleep is a no-op, but counted
    assert c.now() == pytest.approx(10.75)
    assert c.sleeps == 2
    with pytest.raises(ValueError, match="backwards"):
        c.advance(-0.1)


def test_clocks_satisfy_the_protocol() -> None:
    assert isinstance(FakeClock(), Clock)
    assert isinstance(MonotonicClock(), Clock)


def test_monotonic_clock_sleeps_at_least_the_time() -> None:
    c = MonotonicClock(spin_s=0.001)
    t0 = c.now()
    c.sleep(0.003)
    t1 = c.now()
    assert t1 - t0 >= 0.003
    c.sleep(0.0)
    c.sleep(-1.0)
    assert c.now() >= t1
    with pytest.raises(ConfigError, match="spin_s"):
        MonotonicClock(spin_s=-1.0)


def test_rate_limiter_keeps_absolute_deadlines() -> None:
    clock = FakeClock(100.0)
    rate = RateLimiter(200.0, clock)
    assert rate.dt == pytest.approx(0.005)
    wakes = []
    for work in (0.001, 0.004, 0.0, 0.002):
        clock.advance(work)          # loop body cost
        rate.sleep()
        wakes.append(clock.now())
    # Deadlines 100.005, 100.010, ... regardless of the body cost.
    np.testing.assert_allclose(wakes, 100.0 + 0.001 + 0.005 * np.arange(1, 5), atol=1e-12)
    assert rate.overruns == 0
    stats = rate.period_error_stats()
    assert stats["n"] == 3 and stats["max"] == pytest.approx(0.0, abs=1e-9)


def test_rate_limiter_counts_overruns_and_resyncs() -> None:
    clock = FakeClock()
    rate = RateLimiter(100.0, clock)
    rate.sleep()                     # t = 0.01
    clock.advance(0.013)             # overrun by 3 ms: no sleep, still on the old schedule
    rate.sleep()
    assert rate.overruns == 1 and clock.now() == pytest.approx(0.023)
    rate.sleep()                     # back on the grid: next deadline 0.03
    assert clock.now() == pytest.approx(0.03)
    clock.advance(0.05)              # more than a whole period late: restart from now
    rate.sleep()
    assert rate.overruns == 2
    t = clock.now()
    rate.sleep()
    assert clock.now() == pytest.approx(t + 0.01)
    # Periods 13, 7, 50 and 10 ms: errors 3, 3, 40 and 0 ms.
    stats = rate.period_error_stats()
    assert stats["n"] == 4
    assert stats["max"] == pytest.approx(40.0, abs=1e-6)
    assert stats["p50"] == pytest.approx(3.0, abs=1e-6)


class LateClock(FakeClock):
    """A fake clock whose sleeps overshoot by the given amounts (kernel wake-up latency)."""

    def __init__(self, late: list[float]) -> None:
        super().__init__()
        self.late = list(late)

    def sleep(self, seconds: float) -> None:
        super().sleep(seconds + (self.late.pop(0) if self.late else 0.0))


def test_rate_limiter_period_error_statistics() -> None:
    clock = LateClock([0.0, 0.0, 0.0002, 0.0, 0.0005, 0.0])
    rate = RateLimiter(1000.0, clock)
    for _ in range(6):
        rate.sleep()
    # Wakes at 1, 2, 3.2, 4, 5.5, 6 ms: periods 1, 1.2, 0.8, 1.5, 0.5 ms.
    s = rate.period_error_stats()
    assert s["n"] == 5
    assert s["max"] == pytest.approx(0.5, abs=1e-9)
    assert s["p50"] == pytest.approx(0.2, abs=1e-9)
    assert rate.overruns == 0


def test_rate_limiter_rejects_bad_rates() -> None:
    for bad in (0.0, -5.0, float("nan"), float("inf")):
        with pytest.raises(ConfigError, match="rate must be a finite number > 0"):
            RateLimiter(bad, FakeClock())


def test_cycle_timer_sections_and_overruns() -> None:
    clock = FakeClock()
    timer = CycleTimer(period_s=0.001, clock=clock)
    for cost_read, cost_send in [(0.0002, 0.0001)] * 98 + [(0.0009, 0.0003), (0.002, 0.0)]:
        timer.begin()
        with timer.section("read"):
            clock.advance(cost_read)
        with timer.section("send"):
            clock.advance(cost_send)
        timer.end()
    assert timer.cycles == 100
    assert timer.overruns == 2     # 1.2 ms and 2.0 ms cycles
    st = timer.stats()
    assert set(st) == {"read", "send", "cycle"}
    assert st["read"]["p50"] == pytest.approx(200.0)
    assert st["read"]["max"] == pytest.approx(2000.0)
    assert st["cycle"]["p50"] == pytest.approx(300.0)
    assert 300.0 <= st["cycle"]["p99"] <= 2000.0
    assert timer.section("read") is timer.section("read")       # reused, no allocation
    text = timer.summary()
    assert "100 cycles, 2 overruns" in text and "read" in text and "send" in text


def test_cycle_timer_ring_keeps_the_latest_samples() -> None:
    clock = FakeClock()
    timer = CycleTimer(period_s=1.0, clock=clock, capacity=10)
    for i in range(25):
        timer.begin()
        clock.advance(float(i))
        timer.end()
    costs = timer.cycle_costs()
    assert sorted(costs.tolist()) == [float(i) for i in range(15, 25)]
    assert timer.stats()["cycle"]["n"] == 25
    assert timer.overruns == 23


def test_cycle_timer_end_without_begin() -> None:
    timer = CycleTimer(period_s=0.01, clock=FakeClock())
    with pytest.raises(RuntimeError, match="without begin"):
        timer.end()
    with pytest.raises(ConfigError, match="period_s"):
        CycleTimer(period_s=0.0)


def test_summarize() -> None:
    s = summarize(np.arange(101, dtype=float), scale=2.0)
    assert s == {"n": 101, "p50": 100.0, "p99": 198.0, "max": 200.0, "mean": 100.0}
    empty = summarize(np.zeros(0))
    assert empty["n"] == 0 and np.isnan(empty["p50"])
