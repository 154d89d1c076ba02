"""Clocks, loop pacing and loop-cost statistics for every control loop.

Every loop in xcontrol takes a :class:`Clock` so tests can drive it with a :class:`FakeClock`
instead of the wall clock. :class:`MonotonicClock` reads ``time.perf_counter`` (monotonic, high
resolution; never the wall clock, which NTP can step). :class:`RateLimiter` paces a loop at a fixed
rate on absolute deadlines and counts missed deadlines; :class:`CycleTimer` measures named
sections of each cycle (``with timer.section("read"):``), counts cycles that overran the period
and reports p50/p99/max. Both keep their samples in preallocated ring buffers, so a loop does not
allocate per tick.
"""

from __future__ import annotations

import logging
import time
from typing import Protocol, runtime_checkable

import numpy as np

from xcontrol.errors import ConfigError

logger = logging.getLogger(__name__)

#: Samples kept per statistic (ring buffer length).
DEFAULT_CAPACITY = 100_000


@runtime_checkable
class Clock(Protocol):
    """A monotonic clock a loop can be driven by."""

    def now(self) -> float:
        """Current time [s] (arbitrary origin, never goes backwards)."""
        ...

    def sleep(self, seconds: float) -> None:
        """Wait ``seconds`` [s] (a fake clock just advances)."""
        ...


class MonotonicClock:
    """The real monotonic clock (``time.perf_counter``).

    Args:
        spin_s: The last part of each sleep that is busy-waited instead of slept [s]. ``0``
            sleeps the whole time (kind to a shared CPU); a few hundred microseconds remove most
            of the kernel's wake-up latency at the cost of that much CPU per sleep.
    """

    def __init__(self, spin_s: float = 0.0) -> None:
        if not spin_s >= 0.0:
            raise ConfigError(f"MonotonicClock spin_s must be >= 0 [s], got {spin_s}")
        self.spin_s = float(spin_s)

    #: ``time.perf_counter()`` [s] (bound directly: loops call it several times per tick).
    now = staticmethod(time.perf_counter)

    def sleep(self, seconds: float) -> None:
        """Sleep ``seconds`` [s], busy-waiting the last ``spin_s`` of it."""
        if seconds <= 0.0:
            return
        deadline = time.perf_counter() + seconds
        coarse = seconds - self.spin_s
        if coarse > 0.0:
            time.sleep(coarse)
        while time.perf_counter() < deadline:
            pass


class FakeClock:
    """A clock that only moves when told to (for deterministic tests).

    Args:
        start: Initial time [s].
    """

    def __init__(self, start: float = 0.0) -> None:
        self.t = float(start)
        self.sleeps = 0

    def now(self) -> float:
        """The current fake time [s]."""
        return self.t

    def sleep(self, seconds: float) -> None:
        """Advance the time by ``seconds`` (if positive) and count the call."""
        self.sleeps += 1
        if seconds > 0.0:
            self.t += seconds

    def advance(self, seconds: float) -> None:
        """Move the time forward by ``seconds`` [s] (must be >= 0)."""
        if not seconds >= 0.0:
            raise ValueError(f"FakeClock cannot go backwards (advance {seconds})")
        self.t += seconds


class _Ring:
    """A fixed-size ring of float samples with percentile statistics."""

    __slots__ = ("buf", "count")

    def __init__(self, capacity: int) -> None:
        self.buf = np.zeros(capacity, dtype=np.float64)
        self.count = 0

    def add(self, x: float) -> None:
        self.buf[self.count % self.buf.shape[0]] = x
        self.count += 1

    def values(self) -> np.ndarray:
        return self.buf[: min(self.count, self.buf.shape[0])]

    def stats(self, scale: float) -> dict[str, float]:
        return summarize(self.values(), scale, self.count)


def summarize(values: np.ndarray, scale: float = 1.0, n: int | None = None) -> dict[str, float]:
    """n, p50, p99, max and mean of ``values`` times ``scale`` (NaN statistics when empty).

    Args:
        values: Samples, shape ``(N,)``.
        scale: Unit factor applied to every statistic (e.g. ``1e6`` for s -> µs).
        n: The count to report (defaults to ``len(values)``; a ring reports all it saw).
    """
    count = int(values.size if n is None else n)
    if values.size == 0:
        nan = float("nan")
        return {"n": count, "p50": nan, "p99": nan, "max": nan, "mean": nan}
    p50, p99 = np.percentile(values, (50.0, 99.0))
    return {"n": count, "p50": float(p50) * scale, "p99": float(p99) * scale,
            "max": float(values.max()) * scale, "mean": float(values.mean()) * scale}


def _check_rate(rate_hz: float) -> float:
    rate = float(rate_hz)
    if not rate > 0.0 or not np.isfinite(rate):
        raise ConfigError(f"rate must be a finite number > 0 [Hz], got {rate_hz}")
    return rate


class RateLimiter:
    """Paces a loop at ``rate_hz`` on absolute deadlines.

    Call :meth:`sleep` once per iteration. Deadlines are ``start + k * period``, so the loop does
    not drift. A call that finds its deadline already passed is an overrun: it is counted, and
    if the loop fell more than a whole period behind, the schedule restarts from now (the loop
    never tries to catch up with a burst of short periods).

    Args:
        rate_hz: Loop rate [Hz].
        clock: The clock to pace on.
        capacity: Period samples kept for :meth:`stats`.
    """

    def __init__(self, rate_hz: float, clock: Clock | None = None,
                 capacity: int = DEFAULT_CAPACITY) -> None:
        self.rate_hz = _check_rate(rate_hz)
        self.period = 1.0 / self.rate_hz
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.overruns = 0
        self._next: float | None = None
        self._last_wake: float | None = None
        self._periods = _Ring(capacity)

    @property
    def dt(self) -> float:
        """The period [s] (pass this to anything that integrates over one loop step)."""
        return self.period

    def reset(self) -> None:
        """Restart the schedule at the next :meth:`sleep`."""
        self._next = None
        self._last_wake = None

    def sleep(self) -> None:
        """Wait for the next deadline (returns immediately on an overrun)."""
        now = self.clock.now()
        if self._next is None:
            self._next = now
        self._next += self.period
        remaining = self._next - now
        if remaining > 0.0:
            self.clock.sleep(remaining)
        else:
            self.overruns += 1
            if -remaining > self.period:
                self._next = now
        wake = self.clock.now()
        if self._last_wake is not None:
            self._periods.add(wake - self._last_wake)
        self._last_wake = wake

    def period_error_stats(self) -> dict[str, float]:
        """Statistics of ``|actual period - period|`` [ms]: n, p50, p99, max, mean."""
        v = self._periods.values()
        return summarize(np.abs(v - self.period), 1e3, self._periods.count)


class _Section:
    """The context manager of one named section (reused every cycle, no allocation)."""

    __slots__ = ("name", "_now", "_ring", "_t0")

    def __init__(self, name: str, clock: Clock, capacity: int) -> None:
        self.name = name
        self._now = clock.now
        self._ring = _Ring(capacity)
        self._t0 = 0.0

    def __enter__(self) -> _Section:
        self._t0 = self._now()
        return self

    def __exit__(self, *exc: object) -> None:
        ring = self._ring
        ring.buf[ring.count % ring.buf.shape[0]] = self._now() - self._t0
        ring.count += 1


class CycleTimer:
    """Measures the cost of each loop cycle and of its named sections.

    Usage::

        timer = CycleTimer(period_s=0.001)
        timer.begin()
        with timer.section("read"):
            ...
        timer.end()      # counts an overrun when the cycle took longer than period_s

    Args:
        period_s: The loop period [s]; a cycle costing more is an overrun.
        clock: The clock that measures cost (defaults to the real monotonic clock, also when the
            loop itself runs on a fake clock: cost is real CPU time).
        capacity: Samples kept per section for :meth:`stats`.
    """

    def __init__(self, period_s: float, clock: Clock | None = None,
                 capacity: int = DEFAULT_CAPACITY) -> None:
        if not period_s > 0.0:
            raise ConfigError(f"CycleTimer period_s must be > 0 [s], got {period_s}")
        self.period_s = float(period_s)
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.capacity = int(capacity)
        self.overruns = 0
        self.cycles = 0
        self._sections: dict[str, _Section] = {}
        self._total = _Ring(self.capacity)
        self._t0: float | None = None

    def section(self, name: str) -> _Section:
        """The context manager timing section ``name`` (created on first use)."""
        sec = self._sections.get(name)
        if sec is None:
            sec = _Section(name, self.clock, self.capacity)
            self._sections[name] = sec
        return sec

    def begin(self) -> None:
        """Mark the start of a cycle."""
        self._t0 = self.clock.now()

    def end(self) -> float:
        """Mark the end of the cycle started by :meth:`begin`.

        Returns:
            The cycle's cost [s].
        """
        if self._t0 is None:
            raise RuntimeError("CycleTimer.end() called without begin()")
        cost = self.clock.now() - self._t0
        self._t0 = None
        self._total.add(cost)
        self.cycles += 1
        if cost > self.period_s:
            self.overruns += 1
        return cost

    def stats(self) -> dict[str, dict[str, float]]:
        """Per section and for the whole cycle (``"cycle"``): n, p50, p99, max, mean [µs]."""
        out = {name: sec._ring.stats(1e6) for name, sec in self._sections.items()}
        out["cycle"] = self._total.stats(1e6)
        return out

    def cycle_costs(self) -> np.ndarray:
        """The kept cycle costs [s], oldest first when the ring has not wrapped."""
        return self._total.values().copy()

    def summary(self) -> str:
        """One line per section: p50/p99/max [µs], plus cycles and overruns."""
        lines = [f"{self.cycles} cycles, {self.overruns} overruns "
                 f"(period {self.period_s * 1e3:.3f} ms)"]
        for name, s in self.stats().items():
            lines.append(f"  {name:<10} p50 {s['p50']:8.1f} us  p99 {s['p99']:8.1f} us  "
                         f"max {s['max']:8.1f} us")
        return "\n".join(lines)
