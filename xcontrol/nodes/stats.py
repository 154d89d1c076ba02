"""A node's :class:`~xcontrol.bus.messages.NodeStats`: when it is due, and how it is filled.

Every node publishes its loop statistics every ``stats_period_s`` and once more when it stops
(the final report's rate is over the whole run). :class:`StatsReporter` keeps that schedule and
the rate bookkeeping, so the nodes only say what they count.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from typing import Any

from xcontrol.bus.messages import MAX_COUNTERS, NodeStats
from xcontrol.control.timing import CycleTimer


class StatsReporter:
    """Publishes one node's NodeStats on ``pub`` every ``period_s`` from ``t0``.

    Args:
        pub: The node's NodeStats publisher (:class:`~xcontrol.bus.session.Publisher`).
        period_s: Period [s] (> 0).
        t0: Start of the node's loop on its clock [s]; uptime and the final rate count from it.
    """

    def __init__(self, pub: Any, period_s: float, t0: float) -> None:
        self.pub = pub
        self.period_s = float(period_s)
        self.t0 = float(t0)
        self._next = self.t0 + self.period_s
        self._last = (self.t0, 0)

    def due(self, now: float) -> bool:
        """Whether the periodic report is due at ``now`` [s]."""
        return now >= self._next

    def publish(self, now: float, ticks: int, *, counted: int | None = None,
                rate_hz: float | None = None, overruns: int = 0, decode_errors: int = 0,
                timer: CycleTimer | None = None,
                counters: Mapping[str, int] | Iterable[tuple[str, int]] = (),
                final: bool = False) -> NodeStats:
        """Publish a report and schedule the next one ``period_s`` after ``now``.

        Args:
            now: Time of the report [s], on the clock of ``t0``.
            ticks: Loop iterations since start.
            counted: What the rate counts (default ``ticks``), e.g. frames published.
            rate_hz: The rate to report as it is (a node paced at a fixed rate); default: the
                growth of ``counted`` per second since the last report (since ``t0`` when
                ``final``).
            overruns: Iterations that overran their period.
            decode_errors: Messages the node rejected.
            timer: The loop body's timer, for the cycle p50/p99.
            counters: Named counters; sorted, and the first :data:`MAX_COUNTERS` kept.
            final: The node's last report: the rate over the whole run.

        Returns:
            The message sent.
        """
        count = ticks if counted is None else counted
        t_last, n_last = (self.t0, 0) if final else self._last
        if rate_hz is None:
            span = now - t_last
            rate_hz = (count - n_last) / span if span > 0.0 else 0.0
        p50 = p99 = 0.0
        if timer is not None:
            cycle = timer.stats()["cycle"]
            p50 = cycle["p50"] * 1e-6 if math.isfinite(cycle["p50"]) else 0.0
            p99 = cycle["p99"] * 1e-6 if math.isfinite(cycle["p99"]) else 0.0
        # dict(): a C-level copy, safe against callbacks that grow the counters meanwhile.
        items = dict(counters)
        msg = NodeStats(rate_hz=max(rate_hz, 0.0), ticks=ticks, overruns=overruns,
                        decode_errors=decode_errors, cycle_p50_s=p50, cycle_p99_s=p99,
                        uptime_s=max(now - self.t0, 0.0),
                        counters=tuple(sorted(items.items())[:MAX_COUNTERS]))
        self.pub.put(msg)
        self._last = (now, count)
        self._next = now + self.period_s
        return msg
