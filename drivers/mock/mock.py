"""The mock driver: simulated joint servos with lag, latency, noise and fault injection.

It is a registered driver type (``type: mock``), not a test-only class: ``xcontrol up`` with a
mock robot goes through the same factory, driver host, shield and Ruckig path as hardware. Like a
real robot it has its own limits (the profile's ``hardware_*`` limits, which sit outside the
host's margins) and refuses a command that leaves the hardware position range or steps faster
than the hardware velocity limit; a refusal latches a fault that the next state reports and that
only :meth:`MockDriver.clear_fault` resets: it refuses and reports what a real robot would
refuse.
"""

from __future__ import annotations

import math

import numpy as np
from xcontrol.drivers.mock.config_mock import MockDriverConfig

from xcontrol.control.driver import Driver, register_driver, requires_connected
from xcontrol.control.safety import hardware_refusal
from xcontrol.control.timing import Clock
from xcontrol.control.types import AppliedCommand, JointState
from xcontrol.errors import ConfigError, DriverError
from xcontrol.robots.limits import JointLimits


@register_driver("mock")
class MockDriver(Driver):
    """Simulated robot: one first-order servo per joint behind a command delay line.

    Each :meth:`read_state` advances the simulation to the clock's now: the servo setpoint is the
    command sent ``latency_ticks`` commands earlier, and each joint approaches it with time
    constant ``lag_s``. The reading adds Gaussian noise of std ``noise``.

    Fault injection (for tests): :meth:`inject_drop` (the next reads return the previous state,
    same ``seq``), :meth:`inject_freeze` (fresh ``seq`` but positions stuck, a frozen encoder),
    :meth:`inject_fault` (the backend reports a fault and refuses commands).

    Args:
        config: Mock settings.
        limits: The robot's limits; ``hardware_lower``/``hardware_upper``/``hardware_velocity``
            are what the simulated robot itself enforces.
        clock: The driver host's clock.
    """

    config_class = MockDriverConfig
    config: MockDriverConfig

    def __init__(self, config: MockDriverConfig, *, limits: JointLimits,
                 clock: Clock | None = None) -> None:
        super().__init__(config, limits=limits, clock=clock)
        n = limits.dof
        if config.initial_q is None:
            q0 = 0.5 * (limits.lower + limits.upper)
        else:
            q0 = np.array(config.initial_q, dtype=np.float64)
            if q0.shape != (n,):
                raise ConfigError(f"mock.initial_q has {q0.size} values, the robot has {n} "
                                  f"joints ({', '.join(limits.names)})")
        self._q0 = q0
        self._rng = np.random.default_rng(config.seed)
        self._connected = False
        self._q = q0.copy()              # true joint positions
        self._q_prev = q0.copy()
        self._pipe = np.tile(q0, (config.latency_ticks + 1, 1))
        self._pipe_i = 0
        self._last_cmd = q0.copy()
        self._first_cmd = True
        self._t_sim = 0.0
        self._elapsed = 0.0
        self._seq = 0
        self._fault = ""
        self._last_state: JointState | None = None
        self._drop = 0
        self._freeze = 0
        self._frozen_q = q0.copy()
        self._noise = np.zeros(n)
        self._vel_tol = 1.0 + config.velocity_tolerance
        self._hw_mid = 0.5 * (limits.hardware_lower + limits.hardware_upper)
        self._hw_half = 0.5 * (limits.hardware_upper - limits.hardware_lower)
        self._step_dt = 0.0
        self._max_step = np.zeros(n)
        self.gripper_open: bool | None = None
        #: Every refusal, oldest first.
        self.refusals: list[str] = []
        #: Commands accepted.
        self.commands = 0

    # ------------------------------------------------------------------ Driver interface
    @property
    def is_connected(self) -> bool:
        return self._connected

    def connect(self) -> None:
        """Start the simulation at ``initial_q`` at rest."""
        self._connected = True
        self._t_sim = self.clock.now()
        self._first_cmd = True

    def disconnect(self) -> None:
        """Stop; the simulated robot keeps its position."""
        self._connected = False

    @requires_connected
    def read_state(self) -> JointState:
        """Advance the simulation to now and return the (possibly injected) reading."""
        now = self.clock.now()
        self._simulate(now)
        if self._drop > 0 and self._last_state is not None:
            self._drop -= 1
            return self._last_state
        self._seq += 1
        if self._freeze != 0:
            if self._freeze > 0:
                self._freeze -= 1
            q = self._frozen_q.copy()
        else:
            q = self._q.copy()
            if self.config.noise > 0.0:
                self._rng.standard_normal(out=self._noise)
                q += self.config.noise * self._noise
        q.setflags(write=False)
        state = JointState(t_s=now, q=q, dq=self._velocity(), seq=self._seq, fault=self._fault)
        self._last_state = state
        return state

    @requires_connected
    def send_command(self, cmd: AppliedCommand) -> AppliedCommand:
        """Apply ``cmd`` unless the simulated hardware would refuse it (then hold and fault)."""
        reason = self._refusal(cmd)
        if reason:
            if not self._fault:
                self._fault = reason
            self.refusals.append(reason)
            return cmd.holding(self._last_cmd, reason)
        self._pipe_i = (self._pipe_i + 1) % self._pipe.shape[0]
        self._pipe[self._pipe_i] = cmd.q
        self._last_cmd[:] = cmd.q
        self._first_cmd = False
        self.commands += 1
        return cmd

    def clear_fault(self) -> None:
        """Reset an injected or refusal fault; the next command must start near the robot."""
        self._fault = ""
        self._first_cmd = True

    def set_gripper(self, open: bool) -> None:  # noqa: A002 - the interface's word
        """Open or close the simulated gripper (only with ``gripper: true``)."""
        if not self.config.gripper:
            raise DriverError("mock robot has no gripper (set gripper: true in its config)")
        if not self._connected:
            raise DriverError("mock driver is not connected")
        self.gripper_open = bool(open)

    # ------------------------------------------------------------------ fault injection
    def inject_drop(self, reads: int) -> None:
        """The next ``reads`` calls of :meth:`read_state` return the previous state again."""
        self._drop = int(reads)

    def inject_freeze(self, reads: int = -1) -> None:
        """Freeze the measured positions for ``reads`` reads (``-1``: until ``0`` is given).

        The frozen value is the last reading (or the true position before any reading).
        """
        if self._freeze == 0:
            last = self._last_state
            self._frozen_q[:] = last.q if last is not None else self._q
        self._freeze = int(reads)

    def inject_fault(self, reason: str = "injected fault") -> None:
        """The backend reports ``reason`` as a fault and refuses commands until cleared."""
        self._fault = reason or "injected fault"

    @property
    def true_position(self) -> np.ndarray:
        """The simulated joint positions without noise (a copy), ``(n,)``."""
        q: np.ndarray = self._q.copy()
        return q

    # ------------------------------------------------------------------ internals
    def _simulate(self, now: float) -> None:
        elapsed = now - self._t_sim
        self._t_sim = now
        self._q_prev[:] = self._q
        self._elapsed = elapsed
        if elapsed <= 0.0:
            return
        setpoint = self._pipe[(self._pipe_i - self.config.latency_ticks) % self._pipe.shape[0]]
        lag = self.config.lag_s
        if lag <= 0.0:
            self._q[:] = setpoint
        else:
            k = 1.0 - math.exp(-elapsed / lag)
            self._q += k * (setpoint - self._q)

    def _velocity(self) -> np.ndarray:
        elapsed = self._elapsed
        dq: np.ndarray
        if elapsed > 0.0:
            dq = (self._q - self._q_prev) / elapsed
        else:
            dq = np.zeros_like(self._q)
        dq.setflags(write=False)
        return dq

    def _refusal(self, cmd: AppliedCommand) -> str:
        lim = self.limits
        q = cmd.q
        if self._fault:
            return f"robot in fault ({self._fault})"
        reason = hardware_refusal(q, cmd.dt_s, lim, self._hw_mid, self._hw_half)
        if reason:
            return reason
        dt = cmd.dt_s
        ref = self._q if self._first_cmd else self._last_cmd
        step = np.abs(q - ref)
        if dt != self._step_dt:
            self._step_dt = dt
            self._max_step = lim.hardware_velocity * self._vel_tol * dt
        if (np.count_nonzero(step <= self._max_step) != lim.dof
                and np.count_nonzero(np.abs(q - self._q) <= self._max_step) != lim.dof):
            # Refused only if the step is too fast from both the last command and the actual
            # position: a command where the robot already is (after it was pushed, or lagged)
            # is a physical no-op, which Kinova's low-level servoing accepts.
            speed = step / dt
            j = int(np.flatnonzero(step > self._max_step)[0])
            what = "start" if self._first_cmd else "step"
            return (f"{what} of {lim.names[j]} implies {speed[j]:.4f}/s, over the hardware "
                    f"velocity limit {lim.hardware_velocity[j]:.4f}/s")
        return ""
