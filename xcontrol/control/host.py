"""The driver host loop: the only path from a target to a robot.

Each tick of :meth:`DriverHost.step`, in named :class:`~xcontrol.control.timing.CycleTimer`
sections:

1. ``read``: read the joint state; a backend fault means FAULT; no fresh state for
   ``state_timeout_s`` means DISCONNECTED; a commanded/measured gap over
   ``max_tracking_error`` (a frozen encoder, a blocked joint) means FAULT.
2. ``validate``: take the latest target from a one-value slot (never a queue;
   :meth:`DriverHost.set_target` is thread-safe and stamps the receive time on the host clock)
   and check it (:mod:`~xcontrol.control.validation`).
3. ``shield``: clamp it into the position limits; project a step a little over the jump bound
   (shortened along its direction) and a target a little outside the feasible set (the
   robot's keep-out volumes and any workspace boxes: cut back to the feasible part of its
   step); refuse teleports, deep exits and bad data (:mod:`~xcontrol.control.safety`).
   Joints the backend does not command (:attr:`~xcontrol.control.driver.Driver.
   commanded_joints`) follow their measured values.
4. ``smooth``: follow it with Ruckig, or brake (:class:`~xcontrol.control.smoothing.Smoother`).
5. ``send``: send the command, report what the driver applied (``on_applied``) and any status
   change (``on_status``).

Behaviour:

* **Engage and resume.** The first accepted target (and the first after a fault is cleared)
  seeds the trajectory at rest at the *measured* position, and that tick's command is the
  measured position itself, so the output never jumps. After a hold (STALE, e-stop release,
  reconnect) the trajectory continues from the commanded state, which is where the robot is;
  if the robot is at rest further than ``resume_tolerance`` from it (pushed, or lagging), it is
  re-seeded from the measured position. Every re-seed starts a new ``epoch``.
* **Stale targets.** When the last valid target is older than ``command_timeout_s`` (receiver
  clock), the host decelerates to rest within the jerk limits (Ruckig velocity interface, target
  velocity 0) and reports STALE until a fresh valid target arrives.
* **Projected targets** are applied as projected and counted (``projected``,
  ``projected_jump``, ``projected_keep_out``). The jump reference is the previous accepted
  target while following and the measured state after a hold; a teleport is judged against the
  previous target as received, so one outlier does not move the reference.
* **Rejected targets** (counted by reason in :attr:`DriverHost.rejected`) are never applied and
  do not refresh the watchdog: the robot keeps to the last valid target, then holds.
* **E-stop** (:meth:`DriverHost.estop`): latched; the fastest stop the jerk limits allow, then
  holding; every target is ignored until :meth:`DriverHost.release_estop`; only targets received
  after the release count. Repeated smoothing failures latch it too, with a
  :class:`~xcontrol.errors.SafetyViolation` in :attr:`DriverHost.last_violation`.
* **Faults** (reported by the backend, a refused command, a failed send, a tracking error):
  FAULT, nothing is sent until :meth:`DriverHost.clear_fault`, then the next target re-engages
  from the measured state.
"""

from __future__ import annotations

import logging
import math
import threading
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xcontrol.control.driver import Driver, config_from_dict
from xcontrol.control.safety import (
    EeFn,
    FeasibleSet,
    LimitLatch,
    ShieldConfig,
    clamp_positions,
    feasible_fraction,
    jump_mask,
    scale_step,
)
from xcontrol.control.smoothing import Outcome, Smoother
from xcontrol.control.timing import Clock, CycleTimer, MonotonicClock, RateLimiter
from xcontrol.control.types import AppliedCommand, HostStatus, JointState, JointTarget
from xcontrol.control.validation import REJECT_REASONS, check_target
from xcontrol.errors import ConfigError, DriverError, DriverNotConnected, SafetyViolation
from xcontrol.robots.limits import JointLimits

logger = logging.getLogger(__name__)

#: Rejection reasons of the host besides :data:`~xcontrol.control.validation.REJECT_REASONS`.
HOST_REJECT_REASONS: tuple[str, ...] = ("jump", "workspace", "estop", "fault", "disconnected",
                                        "no_state")
#: The named loop sections, in tick order.
SECTIONS: tuple[str, ...] = ("read", "validate", "shield", "smooth", "send")
#: Ticks of (time, measured, commanded) kept for a SafetyViolation's log.
_LOG_TICKS = 32


@dataclass(frozen=True, kw_only=True)
class HostConfig:
    """Driver host settings.

    Attributes:
        rate_hz: Control rate [Hz], 100 to 1000.
        command_timeout_s: A target older than this on the receiver's clock is stale [s]
            (MoveIt Servo's ``incoming_command_timeout`` default).
        state_timeout_s: No fresh joint state for this long means DISCONNECTED [s].
        max_tracking_error: Largest allowed |commanded - measured| per joint [rad] or [m];
            beyond it the host faults (a frozen state stream or a blocked joint).
        resume_tolerance: After a hold, a robot at rest further than this from the commanded
            position is re-seeded from its measured position [rad] or [m].
        max_smoothing_errors: Consecutive Ruckig failures that latch the e-stop [-].
        max_sender_age_s: If set, targets whose sender stamp is further than this from the
            host clock are rejected [s] (needs a shared monotonic clock).
        shield: The target checks (teleport jumps, workspace boxes).
    """

    rate_hz: float = 500.0
    command_timeout_s: float = 0.1
    state_timeout_s: float = 0.05
    max_tracking_error: float = 0.25
    resume_tolerance: float = 0.02
    max_smoothing_errors: int = 100
    max_sender_age_s: float | None = None
    shield: ShieldConfig = field(default_factory=ShieldConfig)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rate_hz) and 100.0 <= self.rate_hz <= 1000.0):
            raise ConfigError(f"host.rate_hz must be in [100, 1000] [Hz], got {self.rate_hz}")
        period = 1.0 / self.rate_hz
        for name in ("command_timeout_s", "state_timeout_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= period):
                raise ConfigError(f"host.{name} must be at least one period ({period:.4g} s), "
                                  f"got {v}")
        for name in ("max_tracking_error", "resume_tolerance"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"host.{name} must be > 0 [rad], got {v}")
        if self.max_smoothing_errors < 1:
            raise ConfigError(f"host.max_smoothing_errors must be >= 1, got "
                              f"{self.max_smoothing_errors}")
        if self.max_sender_age_s is not None and not self.max_sender_age_s > 0.0:
            raise ConfigError(f"host.max_sender_age_s must be > 0 [s] or null, got "
                              f"{self.max_sender_age_s}")

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "host") -> HostConfig:
        """Build from a YAML mapping, rejecting unknown keys and wrong types (naming the key)."""
        return config_from_dict(cls, d, where)


class DriverHost:
    """Runs one driver: validate, shield, smooth, send (see the module docstring).

    Args:
        driver: A connected driver.
        limits: The robot's joint limits (the same joints, in the same order, as the driver's).
        config: Host settings.
        clock: The loop's monotonic clock (a :class:`~xcontrol.control.timing.FakeClock` in
            tests).
        ee_fn: End-effector positions of a joint vector, ``q (n,) -> {segment: (3,)}`` [m] in
            the body frame; required when ``config.shield.workspace`` has boxes.
        feasible: The robot's feasible set (keep-out volumes from its geometry), onto which
            targets a little outside are projected.
        name: The robot's name in log messages (default: the driver type).
        on_applied: Called with every applied command.
        on_status: Called with ``(status, detail)`` whenever the status changes.
        timer_clock: The clock measuring loop cost (default: the real monotonic clock).

    Attributes:
        last_reading: The driver's last ``read_state()`` as the host took it (``None`` before
            the first, or after a read error), fresh or not: what a node republishes, since a
            second read could advance the backend behind the host's back.
    """

    def __init__(self, driver: Driver, limits: JointLimits, config: HostConfig | None = None,
                 *, clock: Clock | None = None, ee_fn: EeFn | None = None,
                 on_applied: Callable[[AppliedCommand], None] | None = None,
                 on_status: Callable[[HostStatus, str], None] | None = None,
                 timer_clock: Clock | None = None,
                 feasible: FeasibleSet | None = None, name: str = "") -> None:
        self.config = config if config is not None else HostConfig()
        cfg = self.config
        if driver.limits.names != limits.names:
            raise ConfigError(f"driver {driver.name!r} joints {list(driver.limits.names)} differ "
                              f"from the host's {list(limits.names)}")
        if cfg.shield.workspace and ee_fn is None:
            raise ConfigError("host.shield.workspace has boxes "
                              f"({', '.join(cfg.shield.workspace)}) but no ee_fn was given")
        self.driver = driver
        #: The robot's name in log messages.
        self.name = name or driver.name or "driver"
        self.limits = limits
        self.names = limits.names
        self.clock: Clock = clock if clock is not None else MonotonicClock()
        self.dt = 1.0 / cfg.rate_hz
        self.ee_fn = ee_fn
        self.on_applied = on_applied
        self.on_status = on_status
        self.rate = RateLimiter(cfg.rate_hz, self.clock)
        self.timer = CycleTimer(self.dt, clock=timer_clock)
        self._sec = [self.timer.section(s) for s in SECTIONS]
        self.smoother = Smoother(limits, self.dt)
        self.latch = LimitLatch(logger, prefix=f"[{self.name}] ")
        self._jump_limit = cfg.shield.jump_speed_factor * limits.velocity
        self._teleport_limit = cfg.shield.teleport_factor * limits.velocity
        if feasible is None and cfg.shield.workspace:
            feasible = FeasibleSet(None, (), None, ee_fn, cfg.shield.workspace)
        elif feasible is not None and cfg.shield.workspace:
            feasible = FeasibleSet(feasible.points_fn, feasible.labels, feasible.keep_out,
                                   ee_fn, cfg.shield.workspace)
        #: The feasible set targets are projected onto (``None``: positions limits only).
        self.feasible: FeasibleSet | None = feasible if feasible else None
        #: The deepest violation a projected target had [m].
        self.projection_max_m = 0.0
        self._projecting = False
        self._refusing: set[str] = set()
        mask = driver.commanded_joints
        #: Joints the backend does not drive (``None``: it drives all of them).
        self._uncommanded = None if mask is None or np.all(mask) else ~np.asarray(mask, bool)
        self._rx_q = np.zeros(limits.dof)
        self._rx_t = -math.inf
        self._rx_valid = False

        n = limits.dof
        self._lock = threading.Lock()
        self._slot: tuple[JointTarget, float] | None = None
        self._req_estop: str | None = None
        self._req_release = False
        self._req_clear = False

        # Flags; the status is derived from them (see status).
        self._fault = ""
        self._estop = False
        self._estop_reason = ""
        self._disconnected = False
        self._sending = False
        self._tracking = False
        self._stale = False
        self._status = HostStatus.HOLD
        self._seed_tick = False

        self._q_meas = np.zeros(n)
        self._err = np.zeros(n)
        self._have_state = False
        self.last_reading: JointState | None = None
        self._need_fresh = False
        self._state_seq: int | None = None
        self._state_s = self.clock.now()
        self._target = np.zeros(n)
        self._requested = np.zeros(n)
        self._target_seq = -1
        self._target_rx = -math.inf
        self._last_seq: int | None = None
        self._accept_after_s = -math.inf
        self._accept_after_reason = "estop"
        self._consec_errors = 0
        self._log_t = np.zeros(_LOG_TICKS)
        self._log_meas = np.zeros((_LOG_TICKS, n))
        self._log_cmd = np.zeros((_LOG_TICKS, n))
        self._log_i = 0
        self._logged = 0

        #: Rejected targets by reason.
        self.rejected: dict[str, int] = {r: 0 for r in REJECT_REASONS + HOST_REJECT_REASONS}
        #: Event counters (see :meth:`counters`).
        self.events: dict[str, int] = {
            "ticks": 0, "sent": 0, "received": 0, "superseded": 0, "accepted": 0, "holds": 0,
            "estops": 0, "faults": 0, "reseeds": 0, "state_dropped": 0, "read_errors": 0,
            "send_errors": 0, "refused": 0, "disconnects": 0, "engage_waits": 0,
            "projected": 0, "projected_jump": 0, "projected_keep_out": 0}
        #: Epoch of the trajectory (see :class:`~xcontrol.control.types.AppliedCommand`).
        self.epoch = 0
        #: The last safety violation that latched the e-stop, with its (state, command) log.
        self.last_violation: SafetyViolation | None = None

    # ------------------------------------------------------------------ thread-safe inputs
    def set_target(self, target: JointTarget) -> None:
        """Offer a target (latest value wins; stamped with the host clock on receipt)."""
        rx = self.clock.now()
        with self._lock:
            if self._slot is not None:
                self.events["superseded"] += 1
            self._slot = (target, rx)
            self.events["received"] += 1

    def estop(self, reason: str = "requested") -> None:
        """Latch the e-stop (takes effect at the next tick)."""
        with self._lock:
            self._req_estop = reason or "requested"

    def release_estop(self) -> None:
        """Release a latched e-stop; only targets received afterwards are followed."""
        with self._lock:
            self._req_release = True

    def clear_fault(self) -> None:
        """Clear a fault (asks the driver too); the next target re-engages from the measured
        state."""
        with self._lock:
            self._req_clear = True

    # ------------------------------------------------------------------ reporting
    @property
    def status(self) -> HostStatus:
        """The status after the last tick."""
        return self._status

    @property
    def fault_reason(self) -> str:
        """Why the host is in FAULT (empty otherwise)."""
        return self._fault

    @property
    def estop_reason(self) -> str:
        """Why the e-stop is latched (empty otherwise)."""
        return self._estop_reason if self._estop else ""

    @property
    def requested(self) -> np.ndarray:
        """The last accepted target as sent (joint order, before clamping), ``(n,)`` copy."""
        return self._requested.copy()

    @property
    def target(self) -> np.ndarray:
        """The target being followed (clamped into the position limits), ``(n,)`` copy."""
        return self._target.copy()

    def limit_active(self) -> np.ndarray:
        """Per joint, whether a joint limit (position, jump, stop distance, velocity,
        acceleration, jerk) is currently hit, bool ``(n,)`` (for the bus's ``limit_hit``)."""
        active: set[str] = set()
        for kind in ("position", "jump", "stop_distance", "velocity", "acceleration", "jerk"):
            active.update(self.latch.active(kind))
        return np.array([name in active for name in self.names], dtype=bool)

    @property
    def commanded(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Copies of the last commanded position, velocity and acceleration, each ``(n,)``."""
        s = self.smoother
        return s.p.copy(), s.v.copy(), s.a.copy()

    def counters(self) -> dict[str, int]:
        """Every counter: events, ``rejected_<reason>``, smoothing and loop counters."""
        out = dict(self.events)
        out.update({f"rejected_{k}": v for k, v in self.rejected.items()})
        s = self.smoother
        out.update(ruckig_errors=s.ruckig_errors, limit_brakes=s.limit_brakes,
                   check_brakes=s.check_brakes, check_failures=s.check_failures,
                   plan_errors=s.plan_errors, overruns=self.timer.overruns,
                   rate_overruns=self.rate.overruns)
        out.update({f"limit_{k}": v for k, v in self.latch.started.items()})
        return out

    # ------------------------------------------------------------------ the loop
    def run(self, stop: threading.Event) -> None:
        """Tick at ``rate_hz`` until ``stop`` is set; logs a summary when it ends."""
        self.rate.reset()
        try:
            while not stop.is_set():
                self.step()
                self.rate.sleep()
        finally:
            pe = self.rate.period_error_stats()
            logger.info("driver host %r stopped: %s\n  period error p50 %.3f ms p99 %.3f ms "
                        "max %.3f ms\n  counters %s", self.name, self.timer.summary(),
                        pe["p50"], pe["p99"], pe["max"],
                        {k: v for k, v in self.counters().items() if v})

    def step(self) -> HostStatus:
        """Run one tick; returns the status after it."""
        now = self.clock.now()
        timer = self.timer
        timer.begin()
        self.events["ticks"] += 1
        self._handle_requests(now)
        sec_read, sec_validate, sec_shield, sec_smooth, sec_send = self._sec
        with sec_read:
            self._read(now)
        with sec_validate:
            item = self._take()
            q = None
            if item is not None:
                q = self._validate(item[0], item[1], now)
        with sec_shield:
            accepted = False
            if q is not None and item is not None:
                accepted = self._shield(q, item[0], item[1])
        with sec_smooth:
            self._advance(now, accepted)
        with sec_send:
            if self._sending and not self._fault:
                self._send(now)
        self._update_status()
        timer.end()
        return self._status

    # ------------------------------------------------------------------ tick parts
    def _handle_requests(self, now: float) -> None:
        with self._lock:
            req_estop, self._req_estop = self._req_estop, None
            release, self._req_release = self._req_release, False
            clear, self._req_clear = self._req_clear, False
        if req_estop is not None:
            self._latch_estop(req_estop)
        if release and self._estop:
            self._estop = False
            self._accept_after_s = now
            self._accept_after_reason = "estop"
            self._stale = False
            logger.warning("[%s] e-stop released; waiting for a fresh target", self.name)
        if clear and self._fault:
            try:
                self.driver.clear_fault()
            except DriverError as e:
                logger.error("[%s] clear_fault failed: %s", self.name, e)
                return
            logger.warning("[%s] fault cleared (was: %s)", self.name, self._fault)
            self._fault = ""
            self._sending = False
            # Re-engage only from a state read after the clear: the last reading may predate
            # it (a frozen encoder, a dropped reading) and differ from where the robot is.
            self._need_fresh = True
            self._stale = False
            self._accept_after_s = now
            self._accept_after_reason = "fault"

    def _latch_estop(self, reason: str) -> None:
        if not self._estop:
            self.events["estops"] += 1
            logger.warning("[%s] E-STOP latched: %s", self.name, reason)
        self._estop = True
        self._estop_reason = reason
        self._tracking = False
        self._stale = False

    def _enter_fault(self, reason: str) -> None:
        if not self._fault:
            self.events["faults"] += 1
            logger.error("[%s] FAULT: %s; no commands until clear_fault()", self.name,
                         reason)
        self._fault = reason
        self._sending = False
        self._tracking = False
        self._stale = False

    def _read(self, now: float) -> None:
        try:
            st = self.driver.read_state()
        except DriverError:
            st = None
            self.events["read_errors"] += 1
        self.last_reading = st
        fresh = False
        if st is not None:
            if st.fault:
                self._enter_fault(f"backend fault: {st.fault}")
            if st.seq != self._state_seq:
                q = st.q
                n = self._q_meas.shape[0]
                if q.shape == self._q_meas.shape:
                    if self._sending and not self._fault:
                        # One pass gives the tracking error and catches NaN/inf (NaN fails <=).
                        err = self._err
                        np.subtract(q, self.smoother.p, out=err)
                        np.abs(err, out=err)
                        if self._uncommanded is not None:
                            err[self._uncommanded] = 0.0  # not driven: nothing to track
                        fresh = np.count_nonzero(err <= self.config.max_tracking_error) == n
                        if not fresh and np.isfinite(q).all():
                            fresh = True
                            j = int(err.argmax())
                            self._enter_fault(
                                f"tracking error {err[j]:.4f} on {self.names[j]} exceeds "
                                f"{self.config.max_tracking_error} (frozen state or blocked "
                                "joint)")
                    else:
                        fresh = bool(np.isfinite(q).all())
                if fresh:
                    self._state_seq = st.seq
                    self._need_fresh = False
                    self._q_meas[:] = q
                    self._have_state = True
                    self._state_s = now
            if not fresh:
                self.events["state_dropped"] += 1
        if fresh:
            if self._disconnected:
                self._disconnected = False
                self._stale = False
                logger.warning("[%s] joint states are back", self.name)
        elif (not self._disconnected and not self._fault
              and now - self._state_s > self.config.state_timeout_s):
            self._disconnected = True
            self._tracking = False
            self._stale = False
            self.events["disconnects"] += 1
            logger.error("[%s] no fresh joint state for %.3f s: DISCONNECTED, braking",
                         self.name, now - self._state_s)

    def _take(self) -> tuple[JointTarget, float] | None:
        with self._lock:
            item, self._slot = self._slot, None
        return item

    def _reject(self, reason: str) -> None:
        self.rejected[reason] += 1

    def _validate(self, target: JointTarget, rx: float, now: float) -> np.ndarray | None:
        if self._fault:
            self._reject("fault")
            return None
        if self._estop:
            self._reject("estop")
            return None
        if rx <= self._accept_after_s:
            # Received before the e-stop release or the fault clear: never followed.
            self._reject(self._accept_after_reason)
            return None
        if self._disconnected:
            self._reject("disconnected")
            return None
        q, reason = check_target(target, names=self.names, last_seq=self._last_seq,
                                 received_s=rx, now_s=now,
                                 command_timeout_s=self.config.command_timeout_s,
                                 max_sender_age_s=self.config.max_sender_age_s)
        if q is None:
            self._reject(reason)
            return None
        self._last_seq = int(target.seq)
        if not self._have_state:
            self._reject("no_state")
            return None
        return q

    def _shield(self, q: np.ndarray, target: JointTarget, rx: float) -> bool:
        lim = self.limits
        sh = self.config.shield
        clamped, hit = clamp_positions(q, lim.lower, lim.upper)
        held = self._uncommanded
        if held is not None:
            # Joints the backend does not drive follow where they are.
            clamped[held] = self._q_meas[held]
            hit[held] = False
        # The jump reference: the previous accepted target while following; after a hold (or at
        # engage) the measured state, so a target after a hold is checked too.
        if self._tracking:
            ref, elapsed = self._target, rx - self._target_rx
        else:
            ref, elapsed = self._q_meas.copy(), 0.0
        window = max(float(elapsed), sh.jump_window_s)
        # A teleport is a jump in the incoming stream itself (bad data), judged against the
        # previous valid target as it was received, not against what the shield made of it.
        if self._tracking and self._rx_valid:
            _, rx_speed = jump_mask(clamped, self._rx_q, rx - self._rx_t, lim.velocity,
                                    sh.teleport_factor, sh.jump_window_s)
            if np.any(rx_speed > self._teleport_limit):
                # An outlier does not move the reference: the stream continues after it.
                j = int(np.argmax(rx_speed / lim.velocity))
                self._refuse("jump", f"{self.names[j]} would move {rx_speed[j]:.3f} rad/s, "
                                     f"{rx_speed[j] / lim.velocity[j]:.1f} x its velocity limit "
                                     f"(teleport beyond {sh.teleport_factor:g} x): refused")
                return False
        self._rx_q[:] = clamped
        self._rx_t = rx
        self._rx_valid = True
        mask, speed = jump_mask(clamped, ref, elapsed, lim.velocity, sh.jump_speed_factor,
                                sh.jump_window_s)
        projected: list[str] = []
        if mask.any():
            clamped, scale = scale_step(clamped, ref, self._jump_limit * window)
            j = int(np.argmax(speed / lim.velocity))
            projected.append(f"step of {self.names[j]} {speed[j] / lim.velocity[j]:.1f} x its "
                             f"velocity limit shortened to {sh.jump_speed_factor:g} x")
            self.events["projected_jump"] += 1
        feasible = self.feasible
        if feasible:
            try:
                dist, what = feasible.check(clamped)
            except Exception as e:  # noqa: BLE001 - a broken FK must not crash the loop
                dist, what = math.inf, f"feasibility check failed: {e}"
            if dist > 0.0:
                if not dist <= sh.max_projection_m:
                    self._refuse("workspace", f"{what}: beyond the {sh.max_projection_m:.3f} m "
                                              "that is projected, refused")
                    return False
                ref_dist = feasible.violation(ref)
                if ref_dist <= 0.0:
                    a = feasible_fraction(ref, clamped, feasible.violation)
                    clamped = ref + a * (clamped - ref)
                elif dist > ref_dist:
                    clamped = ref.copy()  # the robot is already inside: never deeper
                projected.append(f"{what}: projected onto the feasible set")
                self.events["projected_keep_out"] += 1
                self.projection_max_m = max(self.projection_max_m, dist)
        self._refusing.clear()
        if projected:
            self.events["projected"] += 1
            if not self._projecting:
                logger.info("[%s] %s (logged once until targets are feasible again)",
                            self.name, "; ".join(projected))
            self._projecting = True
        elif self._projecting:
            self._projecting = False
            logger.info("[%s] targets feasible again", self.name)
        self.latch.update("position", self.names, hit, q,
                          np.where(q < lim.lower, lim.lower, lim.upper), unit="rad")
        self._target[:] = clamped
        self._requested[:] = q
        self._target_seq = int(target.seq)
        self._target_rx = rx
        self.events["accepted"] += 1
        return True

    def _refuse(self, reason: str, detail: str) -> None:
        """Count a refused target; log it once while the same refusal repeats."""
        self._reject(reason)
        if reason not in self._refusing:
            self._refusing.add(reason)
            self.latch.started[reason] = self.latch.started.get(reason, 0) + 1
            logger.warning("[%s] %s (logged once while it repeats)", self.name, detail)

    def _reseed(self) -> None:
        self.smoother.reset(self._q_meas)
        self.epoch += 1
        self.events["reseeds"] += 1
        self._seed_tick = True

    def _advance(self, now: float, accepted: bool) -> None:
        sm = self.smoother
        if accepted and not self._sending and self._need_fresh:
            accepted = False  # no fresh state since the fault was cleared: do not engage yet
            self.events["engage_waits"] += 1
        if accepted:
            if not self._sending:
                self._reseed()
                self._sending = True
            elif (not self._tracking and sm.at_rest and np.abs(self._q_meas - sm.p).max()
                  > self.config.resume_tolerance):
                self._reseed()
            sm.set_target(self._target)
            self._tracking = True
            self._stale = False
        elif self._tracking and now - self._target_rx > self.config.command_timeout_s:
            self._tracking = False
            self._stale = True
            self.events["holds"] += 1
            logger.warning("[%s] target stale (%.3f s old, timeout %.3f s): holding",
                           self.name, now - self._target_rx,
                           self.config.command_timeout_s)
        if not self._sending or self._fault:
            return
        if self._seed_tick:
            # The engage tick sends the measured position itself, at rest.
            self._seed_tick = False
            return
        if self._tracking and not self._estop and not self._disconnected:
            outcome = sm.track()
            if outcome is Outcome.BRAKE_ERROR:
                self._consec_errors += 1
                if self._consec_errors >= self.config.max_smoothing_errors:
                    self._violation(f"{self._consec_errors} consecutive Ruckig failures "
                                    f"(last: {sm.last_error.strip().splitlines()[:1]})")
                    self._consec_errors = 0
            else:
                self._consec_errors = 0
            if outcome is Outcome.BRAKE_LIMIT:
                self.latch.update("stop_distance", self.names, sm.stop_mask)
            else:
                self.latch.update("stop_distance", self.names, None)
            if outcome is Outcome.BRAKE_CHECK:
                for k, kind in enumerate(("velocity", "acceleration", "jerk")):
                    self.latch.update(kind, self.names, sm.check_mask[k])
        else:
            sm.hold()
        if sm.check_failures:
            self._violation(f"a braking sample broke a finite-difference limit "
                            f"({sm.check_failures} so far)")
            sm.check_failures = 0

    def _violation(self, text: str) -> None:
        i = self._log_i
        order = [(i + k) % _LOG_TICKS for k in range(_LOG_TICKS)]
        kept = min(self._logged, _LOG_TICKS)
        log = [(float(self._log_t[j]), self._log_meas[j].copy(), self._log_cmd[j].copy())
               for j in order[_LOG_TICKS - kept:]]
        self.last_violation = SafetyViolation(f"[{self.name}] {text}", log=log)
        self._latch_estop(f"safety violation: {text}")

    def _send(self, now: float) -> None:
        sm = self.smoother
        block = np.empty((3, self.limits.dof))
        block[0] = sm.p
        block[1] = sm.v
        block[2] = sm.a
        block.setflags(write=False)
        q, dq, ddq = block
        cmd = AppliedCommand(t_s=now, q=q, dq=dq, ddq=ddq, dt_s=self.dt, status=self._status_now(),
                             target_seq=self._target_seq, epoch=self.epoch)
        i = self._log_i
        self._log_t[i] = now
        self._log_meas[i] = self._q_meas
        self._log_cmd[i] = q
        self._log_i = (i + 1) % _LOG_TICKS
        self._logged += 1
        try:
            applied = self.driver.send_command(cmd)
        except DriverNotConnected as e:
            self.events["send_errors"] += 1
            logger.debug("[%s] send failed: %s", self.name, e)
            return
        except DriverError as e:
            self.events["send_errors"] += 1
            self._enter_fault(f"send failed: {e}")
            return
        self.events["sent"] += 1
        if applied.refused:
            self.events["refused"] += 1
            self._enter_fault(f"driver refused the command: {applied.refused}")
        if self.on_applied is not None:
            self.on_applied(applied)

    def _status_now(self) -> HostStatus:
        if self._fault:
            return HostStatus.FAULT
        if self._estop:
            return HostStatus.ESTOP
        if self._disconnected:
            return HostStatus.DISCONNECTED
        if self._tracking:
            return HostStatus.OK
        if self._stale:
            return HostStatus.STALE
        return HostStatus.HOLD

    def _update_status(self) -> None:
        status = self._status_now()
        if status is not self._status:
            self._status = status
            detail = {HostStatus.FAULT: self._fault,
                      HostStatus.ESTOP: self._estop_reason}.get(status, "")
            if self.on_status is not None:
                self.on_status(status, detail)
