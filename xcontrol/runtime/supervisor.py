"""The supervisor of ``xcontrol up``: one process per node, liveliness, restarts, a clean stop.

    xcontrol up --config configs/demo.yaml --mock --duration 10

:func:`up` (or a :class:`Supervisor` used as a context manager) takes a validated
:class:`~xcontrol.runtime.config.RuntimeConfig` and:

1. opens its own Zenoh session from ``cfg.bus`` (the deployment's listening hub) and watches
   every node's liveliness token, NodeStats and every robot's RobotStatus;
2. spawns each node in its own process (``multiprocessing`` *spawn* context): the child ignores
   SIGINT (the supervisor forwards Ctrl-C as a stop request), asks the kernel for SIGTERM when
   the supervisor dies (``PR_SET_PDEATHSIG``) and also watches its parent itself, opens its own
   session from :func:`~xcontrol.runtime.config.node_bus` and calls the node module's
   ``run(node_cfg, session, stop, keys=keys)``; SIGTERM sets ``stop``. Drivers start first;
3. runs until the duration is over (counted from the end of start-up: every node alive or
   ended for good), a stop is
   requested (SIGINT/SIGTERM in :func:`up`, or :meth:`Supervisor.request_stop`), every node has
   ended, or a node failed for good with ``supervisor.on_failure: stop``. A node whose process
   ends is restarted per its :class:`~xcontrol.runtime.config.RestartPolicy`; a node that loses
   its liveliness token is reported at once;
4. stops in order (capture, retarget and policy nodes first, drivers last, so robots hold until
   the end), gives each ``grace_s`` to finish, then SIGTERM, then SIGKILL after as long again,
   and joins every process: nothing is left behind, also when a node crashed or the supervisor
   itself raised;
5. returns a :class:`RunSummary` (messages per key, rejected messages, holds, limit hits,
   e-stops, node exits and events) built from the nodes' NodeStats and RobotStatus messages,
   with ``exit_code`` 1 when any node failed.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import faulthandler
import importlib
import logging
import multiprocessing as mp
import os
import signal
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

from xcontrol.errors import ConfigError
from xcontrol.runtime.config import DRIVER_PREFIX, NodeSpec, RuntimeConfig, node_bus

logger = logging.getLogger(__name__)

#: The module whose ``run(cfg, session, stop, keys=...)`` each node kind calls.
NODE_MODULES: dict[str, str] = {
    "driver": "xcontrol.nodes.driver",
    "capture": "xcontrol.nodes.capture",
    "retarget": "xcontrol.nodes.retarget",
    "policy": "xcontrol.nodes.policy",
}
#: Period of the supervisor's watch loop [s].
_POLL_S = 0.02
#: Exit status of a child whose parent died before it was ready.
_EXIT_ORPHAN = 3
#: Exit status of a child whose ``run`` raised.
_EXIT_ERROR = 1
_PR_SET_PDEATHSIG = 1


# ----------------------------------------------------------------------------------- the child
def _ask_for_parent_death_signal() -> None:
    """Linux: deliver SIGTERM to this process when its parent thread ends (best effort)."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the parent watcher below still works
        pass


def _child_main(kind: str, name: str, cfg: Any, bus: Any, stop_conn: Any, parent_pid: int,
                grace_s: float, log_level: int) -> None:
    """Entry point of a node process (runs in the spawned child)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _ask_for_parent_death_signal()
    if os.getppid() != parent_pid:
        os._exit(_EXIT_ORPHAN)
    logging.basicConfig(level=log_level,
                        format=f"%(asctime)s [{name}] %(levelname)s %(name)s: %(message)s")
    log = logging.getLogger(f"xcontrol.node.{name}")
    stop = threading.Event()
    # The SIGTERM handler only flips this flag; the watch thread sets ``stop``. Setting the
    # Event in the handler would take its lock, which the interrupted main thread may hold
    # (inside ``stop.wait``): the node would deadlock and never exit.
    terminated = [False]

    def on_term(signum: int, frame: Any) -> None:
        del signum, frame  # Unused.
        terminated[0] = True

    signal.signal(signal.SIGTERM, on_term)

    def watch() -> None:
        # SIGTERM, a stop request from the supervisor, or the supervisor gone: its end of
        # the pipe closed (poll reports EOF) or this process reparented.
        while not stop.is_set():
            if terminated[0] or stop_conn.poll(0.1) or os.getppid() != parent_pid:
                stop.set()
        # A node that does not return in time is ended here. faulthandler's watchdog is a C
        # thread: it fires even when a native call holds the GIL (a blocked session close),
        # writes every thread's stack to stderr, then calls _exit(1).
        faulthandler.dump_traceback_later(2.0 * grace_s, exit=True)
        time.sleep(2.0 * grace_s)
        log.error("node %s did not stop within %.1f s; exiting", name, 2.0 * grace_s)
        os._exit(_EXIT_ERROR)

    threading.Thread(target=watch, name="stop-watch", daemon=True).start()
    from xcontrol.bus.session import open_session

    code = 0
    try:
        module = importlib.import_module(NODE_MODULES[kind])
        session = open_session(bus)
        try:
            module.run(cfg, session, stop, keys=bus.keys)
        finally:
            session.close()  # type: ignore[no-untyped-call]  # zenoh's stub
    except Exception:  # a node process boundary: log, report through the exit status
        log.exception("node %s (%s) failed", name, kind)
        code = _EXIT_ERROR
    logging.shutdown()
    os._exit(code)


# ----------------------------------------------------------------------------------- reports
#: A robot that applied fewer than this share of its targets is flagged in the summary.
APPLIED_WARN = 0.9

@dataclass
class NodeReport:
    """One node's life in a run.

    Attributes:
        name: Node name.
        kind: ``driver``, ``capture``, ``retarget`` or ``policy``.
        starts: Processes started for it.
        exits: Exit status of each ended process (negative: killed by that signal).
        pid: The current (or last) process id.
        failed: It ended with a failure at least once (non-zero exit outside a requested
            stop, never alive within the start-up timeout, or had to be killed on stop).
        alive: Its liveliness token is present.
        stats: Its last NodeStats.
    """

    name: str
    kind: str
    starts: int = 0
    exits: list[int] = field(default_factory=list)
    pid: int | None = None
    failed: bool = False
    alive: bool = False
    stats: Any = None


@dataclass
class RunSummary:
    """What a run did, from the supervisor's and the nodes' reports.

    Attributes:
        name: The deployment's name.
        duration_s: Time from the start to the end of the stop [s].
        nodes: Per node.
        robots: Last RobotStatus per robot.
        messages: Messages published per key (relative to the namespace), with the node.
        rejected: Rejected messages by ``<where>:<reason>``.
        holds: Holds over every robot.
        limit_hits: Limit hits over every robot.
        estops: E-stop latches over every robot.
        applied: Per robot, ``(applied, offered, projected)``: targets the driver host took
            (as they were or projected onto the feasible set), targets it examined, and of the
            applied ones those it projected.
        events: ``(t [s], node, text)`` of everything that happened to the processes.
        exit_code: 0, or 1 when a node failed.
    """

    name: str
    duration_s: float = 0.0
    nodes: dict[str, NodeReport] = field(default_factory=dict)
    robots: dict[str, Any] = field(default_factory=dict)
    messages: dict[str, tuple[int, str]] = field(default_factory=dict)
    rejected: dict[str, int] = field(default_factory=dict)
    holds: int = 0
    limit_hits: int = 0
    estops: int = 0
    applied: dict[str, tuple[int, int, int]] = field(default_factory=dict)
    events: list[tuple[float, str, str]] = field(default_factory=list)
    exit_code: int = 0

    def format(self) -> str:
        """The summary as text (printed by ``xcontrol up``)."""
        lines = [f"xcontrol up {self.name}: ran {self.duration_s:.1f} s, {len(self.nodes)} "
                 f"nodes, exit status {self.exit_code}"]
        lines.append("nodes:")
        lines.append(f"  {'name':<24}{'kind':<10}{'starts':>7}  {'exits':<14}{'rate':>10}  "
                     "result")
        for rep in self.nodes.values():
            exits = ",".join(str(e) for e in rep.exits) or "-"
            rate = f"{rep.stats.rate_hz:.1f} Hz" if rep.stats is not None else "-"
            lines.append(f"  {rep.name:<24}{rep.kind:<10}{rep.starts:>7}  {exits:<14}"
                         f"{rate:>10}  {'FAILED' if rep.failed else 'ok'}")
        lines.append("messages per key:")
        if self.messages:
            for key, (n, node) in sorted(self.messages.items()):
                lines.append(f"  {key:<40}{n:>9}  ({node})")
        else:
            lines.append("  none reported")
        lines.append("robots:")
        lines.append(f"  {'robot':<20}{'state':<14}{'holds':>6}{'limit hits':>12}"
                     f"{'rejected':>10}{'applied':>10}  targets")
        for robot, st in sorted(self.robots.items()):
            applied, offered, projected = self.applied.get(robot, (0, 0, 0))
            pct = f"{100.0 * applied / offered:.1f} %" if offered else "-"
            note = f"{applied} of {offered}" + (f", {projected} projected" if projected else "")
            if offered and applied < APPLIED_WARN * offered:
                note += (f"  LOW: under {100 * APPLIED_WARN:.0f} % of the targets reached "
                         "the robot (see the refusals below)")
            lines.append(f"  {robot:<20}{st.state.name:<14}{st.holds:>6}{st.limit_hits:>12}"
                         f"{st.rejected_total:>10}{pct:>10}  {note}")
        lines.append(f"holds: {self.holds}   limit hits: {self.limit_hits}   e-stops: "
                     f"{self.estops}")
        if self.rejected:
            lines.append("rejected messages: " + ", ".join(
                f"{k} {v}" for k, v in sorted(self.rejected.items())))
        else:
            lines.append("rejected messages: none")
        if self.events:
            lines.append("events:")
            for t, node, text in self.events:
                lines.append(f"  {t:8.2f} s  {node:<24}{text}")
        return "\n".join(lines)


def _describe_exit(code: int) -> str:
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit status {code}"


# ----------------------------------------------------------------------------------- the supervisor
@dataclass
class _Proc:
    spec: NodeSpec
    report: NodeReport
    process: Any = None
    stop_conn: Any = None
    stopping: bool = False
    ended: bool = False
    restart_at: float | None = None
    restarts: int = 0


class Supervisor:
    """Starts, watches, restarts and stops the nodes of one deployment.

    Use as a context manager (the exit always stops and joins every process)::

        with Supervisor(cfg, mock=True) as sup:
            sup.wait_alive()
            ...                      # sup.pid("retarget"), sup.summary()
        summary = sup.result

    Args:
        cfg: A validated config (:func:`~xcontrol.runtime.config.load_config`).
        mock: Swap every driver for the mock.
        log_level: Logging level of the node processes.
    """

    def __init__(self, cfg: RuntimeConfig, *, mock: bool = False,
                 log_level: int = logging.INFO) -> None:
        self.cfg = cfg
        self.mock = mock
        self.log_level = log_level
        self.specs = cfg.node_specs(mock)
        self.bus = node_bus(cfg.bus)
        self._ctx = mp.get_context("spawn")
        self._procs: dict[str, _Proc] = {s.name: _Proc(s, NodeReport(s.name, s.kind))
                                         for s in self.specs}
        self._lock = threading.Lock()
        # A plain flag, not a threading.Event: Event.set takes a lock, and a signal handler
        # that runs while its own thread holds that lock deadlocks.
        self._stopping = False
        self._stop_reason: str | None = None
        self._t0 = time.monotonic()
        self._up_at: float | None = None
        self._session: Any = None
        self._watchers: list[Any] = []
        self._robots: dict[str, Any] = {}
        self._events: list[tuple[float, str, str]] = []
        self._started = False
        self._closed = False
        #: The summary of the finished run (set by :meth:`close`).
        self.result: RunSummary | None = None

    # ------------------------------------------------------------------ events
    def _event(self, node: str, text: str, level: int = logging.INFO) -> None:
        t = time.monotonic() - self._t0
        with self._lock:
            self._events.append((t, node, text))
        logger.log(level, "%s: %s", node, text)

    def _on_liveliness(self, node: str, alive: bool) -> None:
        proc = self._procs.get(node)
        if proc is None:
            return
        proc.report.alive = alive
        if alive:
            self._event(node, "alive")
        elif not proc.stopping and not self._stopping:
            self._event(node, "liveliness lost", logging.WARNING)

    def _on_stats(self, msg: Any) -> None:
        proc = self._procs.get(msg.sender)
        if proc is not None:
            proc.report.stats = msg

    def _on_status(self, msg: Any) -> None:
        self._robots[msg.robot] = msg

    # ------------------------------------------------------------------ life cycle
    def start(self) -> None:
        """Open the supervisor's session and spawn every node (drivers first).

        Raises:
            BusError: The supervisor's session cannot open (e.g. its listen port is taken).
        """
        from xcontrol.bus import messages as msgs
        from xcontrol.bus.qos import LivelinessWatcher
        from xcontrol.bus.session import Subscriber, open_session

        if self._started:
            raise ConfigError("Supervisor.start() called twice")
        self._started = True
        self._t0 = time.monotonic()
        keys = self.cfg.keys
        self._session = open_session(self.cfg.bus)
        self._watchers.append(LivelinessWatcher(self._session, keys, self._on_liveliness))
        self._watchers.append(Subscriber(self._session, keys.all_node_stats(), msgs.NodeStats,
                                         self._on_stats))
        self._watchers.append(Subscriber(self._session, keys.all_robots("status"),
                                         msgs.RobotStatus, self._on_status))
        for proc in self._procs.values():
            self._spawn(proc)

    def _spawn(self, proc: _Proc) -> None:
        spec = proc.spec
        # A pipe rather than a multiprocessing.Event: setting an Event blocks for good when a
        # process died while waiting on it.
        reader, writer = self._ctx.Pipe(duplex=False)
        if proc.stop_conn is not None:
            proc.stop_conn.close()
        proc.stop_conn = writer
        proc.process = self._ctx.Process(
            target=_child_main, name=f"xcontrol-{spec.name}",
            args=(spec.kind, spec.name, spec.config, self.bus, reader, os.getpid(),
                  self.cfg.supervisor.grace_s, self.log_level))
        try:
            with _sigint_ignored():
                proc.process.start()
        finally:
            reader.close()
        proc.report.starts += 1
        proc.report.pid = proc.process.pid
        proc.ended = False
        proc.restart_at = None
        self._event(spec.name, f"started ({spec.kind}, pid {proc.process.pid})")

    def pid(self, node: str) -> int | None:
        """The process id of ``node``'s current process."""
        proc = self._procs.get(node)
        if proc is None:
            raise ConfigError(f"no node {node!r}; nodes: {', '.join(self._procs)}")
        return proc.process.pid if proc.process is not None else None

    @property
    def node_names(self) -> tuple[str, ...]:
        """Every node, in start order."""
        return tuple(self._procs)

    def alive(self) -> frozenset[str]:
        """Nodes whose liveliness token is present."""
        return frozenset(n for n, p in self._procs.items() if p.report.alive)

    def wait_alive(self, timeout_s: float | None = None) -> bool:
        """Poll (and handle exits) until every node is alive, up to ``timeout_s`` [s]
        (default: ``supervisor.startup_timeout_s``)."""
        timeout = self.cfg.supervisor.startup_timeout_s if timeout_s is None else timeout_s
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not self._stopping:
            self.poll()
            if len(self.alive()) == len(self._procs):
                return True
            time.sleep(_POLL_S)
        return len(self.alive()) == len(self._procs)

    def _started_up(self) -> bool:
        """Every node is alive, or has ended with no restart pending."""
        return all(p.report.alive or (p.ended and p.restart_at is None)
                   for p in self._procs.values())

    def request_stop(self, reason: str | None = None) -> None:
        """Ask :meth:`run` to stop; ``reason`` is logged by :meth:`run`. Thread- and
        signal-safe: it only assigns attributes (no lock, no logging)."""
        self._stop_reason = reason
        self._stopping = True

    def poll(self) -> None:
        """Handle ended processes and due restarts once."""
        now = time.monotonic()
        if self._up_at is None and self._started_up():
            self._up_at = now
            alive = len(self.alive())
            self._event("supervisor", f"start-up done: {alive} of {len(self._procs)} nodes "
                        "alive")
        for proc in self._procs.values():
            p = proc.process
            if not proc.ended and p is not None and p.exitcode is not None:
                proc.ended = True
                code = int(p.exitcode)
                proc.report.exits.append(code)
                failed = code != 0
                level = logging.ERROR if failed else logging.INFO
                self._event(proc.spec.name, f"ended: {_describe_exit(code)}", level)
                if failed:
                    proc.report.failed = True
                pol = proc.spec.restart
                again = (pol.policy == "always" or (pol.policy == "on-failure" and failed))
                if again and proc.restarts < pol.max_restarts and not self._stopping:
                    proc.restarts += 1
                    proc.restart_at = now + pol.backoff_s
                    self._event(proc.spec.name, f"restarting in {pol.backoff_s:g} s "
                                f"({proc.restarts}/{pol.max_restarts})")
                elif failed and self.cfg.supervisor.on_failure == "stop":
                    self._event("supervisor", f"{proc.spec.name} failed; stopping "
                                "(supervisor.on_failure: stop)", logging.ERROR)
                    self._stopping = True
            if proc.ended and proc.restart_at is not None and now >= proc.restart_at:
                self._spawn(proc)

    def run(self, duration_s: float | None = None) -> None:
        """Watch until the duration is over (from all nodes alive), a stop is requested, every
        node has ended, or the start-up timeout passes without every node alive."""
        startup = self.cfg.supervisor.startup_timeout_s
        while not self._stopping:
            self.poll()
            now = time.monotonic()
            if self._up_at is None and now - self._t0 > startup:
                missing = sorted(set(self._procs) - self.alive())
                self._event("supervisor", f"not every node alive after {startup:g} s "
                            f"(missing: {', '.join(missing)}); stopping", logging.ERROR)
                for n in missing:
                    self._procs[n].report.failed = True
                break
            if (duration_s is not None and self._up_at is not None
                    and now - self._up_at >= duration_s):
                self._event("supervisor", f"duration {duration_s:g} s reached")
                break
            if all(p.ended and p.restart_at is None for p in self._procs.values()):
                self._event("supervisor", "every node has ended")
                break
            time.sleep(_POLL_S)
        if self._stop_reason is not None:
            self._event("supervisor", f"{self._stop_reason}: stopping", logging.WARNING)

    def _stop_group(self, procs: list[_Proc]) -> None:
        """Stop request, then SIGTERM, then SIGKILL, ``grace_s`` apart; join them all."""
        grace = self.cfg.supervisor.grace_s
        for proc in procs:
            proc.stopping = True
            proc.restart_at = None
            if proc.stop_conn is not None:
                with contextlib.suppress(OSError):  # a dead child's end is gone
                    proc.stop_conn.send(b"stop")
        live = [p for p in procs if p.process is not None and p.process.is_alive()]
        for escalation in ("terminate", "kill", None):
            deadline = time.monotonic() + grace
            for proc in live:
                proc.process.join(max(0.0, deadline - time.monotonic()))
            live = [p for p in live if p.process.is_alive()]
            if not live or escalation is None:
                break
            for proc in live:
                name = "SIGTERM" if escalation == "terminate" else "SIGKILL"
                self._event(proc.spec.name, f"still running {grace:g} s after the "
                            f"{'stop request' if escalation == 'terminate' else 'SIGTERM'}; "
                            f"sending {name}", logging.WARNING)
                proc.report.failed = True
                getattr(proc.process, escalation)()
        for proc in live:  # pragma: no cover - SIGKILL cannot be ignored
            proc.process.join()

    def close(self) -> RunSummary:
        """Stop every node in order, join every process, close the session; the summary."""
        if self._closed:
            return self.result if self.result is not None else self.summary()
        self._closed = True
        self._stopping = True
        if self._started:
            for proc in self._procs.values():
                proc.restart_at = None
            upstream = [p for p in self._procs.values() if p.spec.kind != "driver"]
            drivers = [p for p in self._procs.values() if p.spec.kind == "driver"]
            try:
                self._stop_group(upstream)
                self._stop_group(drivers)
            finally:
                for proc in self._procs.values():
                    p = proc.process
                    if p is not None and p.is_alive():  # pragma: no cover - after SIGKILL
                        p.kill()
                        p.join()
                for proc in self._procs.values():
                    p = proc.process
                    if p is not None and not proc.ended and p.exitcode is not None:
                        proc.ended = True
                        proc.report.exits.append(int(p.exitcode))
                        if p.exitcode != 0:
                            proc.report.failed = True
                        self._event(proc.spec.name, f"stopped: {_describe_exit(p.exitcode)}",
                                    logging.INFO if p.exitcode == 0 else logging.ERROR)
                for proc in self._procs.values():
                    if proc.stop_conn is not None:
                        proc.stop_conn.close()
                # Give the last NodeStats/RobotStatus a moment, then close.
                time.sleep(0.05)
                for w in self._watchers:
                    with contextlib.suppress(Exception):
                        w.close()
                if self._session is not None:
                    self._session.close()
        self.result = self.summary()
        return self.result

    def __enter__(self) -> Supervisor:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ the summary
    def summary(self) -> RunSummary:
        """The run's summary so far (final after :meth:`close`)."""
        keys = self.cfg.keys
        ns = len(keys.namespace) + 1
        out = RunSummary(name=self.cfg.name, duration_s=time.monotonic() - self._t0)
        out.nodes = {n: dataclasses.replace(p.report, exits=list(p.report.exits))
                     for n, p in self._procs.items()}
        out.robots = dict(self._robots)
        for name, proc in self._procs.items():
            st = proc.report.stats
            if st is None:
                continue
            counters = dict(st.counters)
            if proc.spec.kind == "capture" and "published" in counters:
                key = keys.human_pose(proc.spec.config.name)[ns:]
                out.messages[key] = (counters["published"], name)
            for k, v in counters.items():
                if k.startswith("pub/"):
                    out.messages[k[4:]] = (v, name)
                elif k.startswith("rejected_") and proc.spec.kind != "driver":
                    out.rejected[f"{name}:{k[len('rejected_'):]}"] = v
                elif k == "invalid" and proc.spec.kind == "capture" and v:
                    out.rejected[f"{name}:invalid_pose"] = v
            if st.decode_errors:
                out.rejected[f"{name}:decode"] = st.decode_errors
            if proc.spec.kind == "driver":
                out.estops += counters.get("estops", 0)
                offered = counters.get("received", 0) - counters.get("superseded", 0)
                out.applied[proc.spec.config.robot] = (counters.get("accepted", 0), offered,
                                                       counters.get("projected", 0))
        for robot, status in list(self._robots.items()):  # a zenoh thread adds robots
            out.holds += status.holds
            out.limit_hits += status.limit_hits
            for reason, n in status.rejected:
                out.rejected[f"{DRIVER_PREFIX}{robot}:{reason}"] = n
        with self._lock:
            out.events = list(self._events)
        out.exit_code = 1 if any(r.failed for r in out.nodes.values()) else 0
        return out


@contextlib.contextmanager
def _sigint_ignored() -> Iterator[None]:
    """Ignore SIGINT while a child is spawned, so the child inherits the ignore (the main
    thread only; elsewhere the child sets it itself first thing)."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, old)


def up(cfg: RuntimeConfig, mock: bool = False, duration: float | None = None, *,
       log_level: int = logging.INFO) -> RunSummary:
    """Run a deployment until ``duration`` passes, SIGINT/SIGTERM, or every node has ended.

    Args:
        cfg: A validated config (:func:`~xcontrol.runtime.config.load_config`).
        mock: Swap every driver for the mock.
        duration: Stop cleanly this long after every node is alive [s]; ``None``: run until
            a signal.
        log_level: Logging level of the node processes.

    Returns:
        The run's summary; ``exit_code`` is 1 when a node failed.

    Raises:
        ConfigError: ``duration`` is not positive (checkpoint overrides are applied and
            checked by :func:`~xcontrol.runtime.config.load_config`).
        BusError: The supervisor's session cannot open.
    """
    if duration is not None and not duration > 0:
        raise ConfigError(f"--duration must be > 0 [s], got {duration}")
    sup = Supervisor(cfg, mock=mock, log_level=log_level)
    handlers: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        def on_signal(signum: int, frame: Any) -> None:
            del frame  # Unused.
            sup.request_stop(signal.Signals(signum).name)

        for sig in (signal.SIGINT, signal.SIGTERM):
            handlers[sig] = signal.signal(sig, on_signal)
    try:
        sup.start()
        sup.run(duration)
    finally:
        try:
            summary = sup.close()
        finally:
            for sig, old in handlers.items():
                signal.signal(sig, old)
    logger.debug("run summary:\n%s", summary.format())  # the CLI prints it
    return summary
