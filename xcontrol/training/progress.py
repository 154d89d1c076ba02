"""A live progress display for training: losses, steps/s and ETA on one line.

On a terminal the line is redrawn in place (carriage return); otherwise (logs, CI) a full line is
written every ``interval_s`` seconds. Writes to a stream, never ``print``.
"""

from __future__ import annotations

import sys
import time
from typing import IO


def _fmt_eta(seconds: float) -> str:
    seconds = max(0, int(seconds))
    h, rem = divmod(seconds, 3600)
    m, s = divmod(rem, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class Progress:
    """Progress of a run of ``total`` steps.

    Args:
        total: Steps to run in total (including any already done when resuming).
        start: Steps already done.
        stream: Where to write (default stderr).
        interval_s: Minimum time between redraws [s].
        clock: Monotonic clock [s] (injectable for tests).
    """

    def __init__(self, total: int, start: int = 0, stream: IO[str] | None = None,
                 interval_s: float = 0.5, clock=time.monotonic) -> None:
        self.total, self.start = total, start
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.interval_s = interval_s if self.tty else max(interval_s, 10.0)
        self.clock = clock
        self.t0 = clock()
        self._last = -1e9
        self.line = ""

    def update(self, step: int, losses: dict[str, float], force: bool = False) -> None:
        """Redraw with the losses after ``step`` (1-based count of steps done)."""
        now = self.clock()
        if not force and now - self._last < self.interval_s:
            return
        self._last = now
        done = step - self.start
        rate = done / max(now - self.t0, 1e-9)
        eta = (self.total - step) / rate if rate > 0 else float("inf")
        parts = " ".join(f"{k} {v:.4f}" for k, v in losses.items())
        eta_s = _fmt_eta(eta) if eta != float("inf") else "--:--"
        self.line = (f"step {step}/{self.total} | {parts} | {rate:.1f} steps/s | ETA {eta_s}")
        if self.tty:
            self.stream.write("\r" + self.line[:200].ljust(120))
        else:
            self.stream.write(self.line + "\n")
        self.stream.flush()

    def message(self, text: str) -> None:
        """A line of its own (held-out metrics, checkpoint written)."""
        if self.tty:
            self.stream.write("\r" + " " * 120 + "\r")
        self.stream.write(text + "\n")
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()
