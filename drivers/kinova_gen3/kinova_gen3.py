"""The Kinova Gen3 driver (registered type ``kinova_gen3``) over the Kortex API.

The driver talks to a :class:`~xcontrol.drivers.kinova_gen3.kortex.KortexArm`: Kinova's SDK
(``sdk: kortex_api``, :class:`~xcontrol.drivers.kinova_gen3.kortex_api_arm.KortexApiArm`, imported
in :meth:`KinovaGen3Driver.connect` only) or the shipped simulation (``sdk: simulated``,
:class:`~xcontrol.drivers.kinova_gen3.simulated.SimulatedKortexArm`). Kortex speaks degrees
(``BaseCyclic.proto``: positions 0..360 deg, velocities deg/s), xcontrol radians; this module
converts at the boundary and nowhere else.

Modes (``servoing``):

* ``low_level``: LOW_LEVEL_SERVOING on connect; each host command becomes one
  ``BaseCyclic.Refresh`` frame over UDP (positions in degrees, ``frame_id`` +1 per frame wrapping
  after 65535, each actuator's ``command_id`` = ``frame_id``), so the driver host's rate (up to
  1 kHz) is the frame rate. The feedback returned by a frame is the next tick's state (it was
  measured when that frame was sent, one host period before the read), so a sending tick costs
  one UDP round trip, not two; a fault the arm raises shows at the latest one period later.
* ``high_level``: SINGLE_LEVEL_SERVOING; the host's position command becomes joint speeds
  (deg/s) sent at most ``high_level_rate_hz`` (<= 40 Hz, Kortex's limit for joint speed
  commands); between two sends the base keeps the last speeds, and when the host stops sending
  (a fault) the driver stops the arm (``Base.Stop``) after two command periods.
* ``passive``: SINGLE_LEVEL_SERVOING with Kortex admittance on (the arm is guided by hand); the
  driver reads state and never commands anything (see :meth:`KinovaGen3Driver.send_command`).

Safety behaviour: nothing is sent before the first state is read, the first command (after
connect or a cleared fault) must be within ``start_tolerance_rad`` of the measured position, a
low-level step faster than twice the hardware velocity limit is refused, faults the arm reports
(arm state, base and actuator fault banks) are read every tick, latched in
:attr:`JointState.fault <xcontrol.control.types.JointState.fault>` and cleared only by
:meth:`KinovaGen3Driver.clear_fault`; while faulted nothing is sent. A refusal latches a fault
as well (the mock driver's contract).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import threading
from typing import Any, ClassVar

import numpy as np
from xcontrol.drivers.kinova_gen3.config_kinova_gen3 import KinovaGen3Config
from xcontrol.drivers.kinova_gen3.kortex import (
    ADMITTANCE,
    ADMITTANCE_DISABLED,
    ARM_STATE_NAMES,
    FRAME_ID_MAX,
    LOW_LEVEL_SERVOING,
    SERVOING_MODE_NAMES,
    SINGLE_LEVEL_SERVOING,
    KortexArm,
    KortexFeedback,
    KortexTimeout,
)

from xcontrol.control.driver import Driver, register_driver, requires_connected
from xcontrol.control.timing import Clock
from xcontrol.control.types import AppliedCommand, JointState
from xcontrol.errors import ConfigError, DriverError
from xcontrol.robots.limits import JointLimits

logger = logging.getLogger(__name__)

_TWO_PI = 2.0 * math.pi
#: A low-level step is refused beyond this multiple of the hardware velocity limit x dt (the
#: host's Ruckig output stays within 1x; the actuators would answer a jump with a following
#: error, 5 deg by default, Gen3 User Guide).
_STEP_MARGIN = 2.0
#: In high_level, the arm is stopped when no command came for this many command periods.
_SPEED_HOLD_PERIODS = 2.0
#: Robotiq 2F-85 positions: Base.SendGripperCommand fraction and cyclic percent (0 = open).
_GRIPPER_OPEN, _GRIPPER_CLOSED = 0.0, 1.0


# ---------------------------------------------------------------------- unit conversions
def wrap_to_pi(x: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi) [rad], elementwise, shape of ``x``."""
    out: np.ndarray = np.remainder(np.asarray(x, dtype=np.float64) + math.pi, _TWO_PI) - math.pi
    return out


def wire_to_rad(positions_deg: np.ndarray, reference: np.ndarray | None,
                continuous: np.ndarray) -> np.ndarray:
    """Kortex feedback positions (0..360 deg) as xcontrol joint positions [rad].

    A limited joint (Gen3 joints 2, 4, 6: less than one turn of travel) is wrapped into
    [-pi, pi), which is exact. A continuous joint (1, 3, 5, 7) is unwrapped relative to
    ``reference`` (the previous reading): the result is the angle nearest to it, so crossing
    0/360 deg on the wire does not jump by a turn. Without a reference it is wrapped into
    [-pi, pi) like ros2_kortex does.

    Args:
        positions_deg: Feedback positions, shape ``(n,)`` [deg].
        reference: The previous reading, shape ``(n,)`` [rad], or ``None``.
        continuous: Which joints are continuous, bool ``(n,)``.

    Returns:
        Positions, shape ``(n,)`` [rad].
    """
    rad = np.deg2rad(np.asarray(positions_deg, dtype=np.float64))
    wrapped = wrap_to_pi(rad)
    if reference is None:
        return wrapped
    unwrapped = reference + wrap_to_pi(rad - reference)
    out: np.ndarray = np.where(continuous, unwrapped, wrapped)
    return out


def rad_to_wire(q: np.ndarray) -> np.ndarray:
    """xcontrol joint positions [rad] as Kortex position commands in [0, 360) [deg]."""
    deg = np.remainder(np.rad2deg(np.asarray(q, dtype=np.float64)), 360.0)
    deg[deg >= 360.0] = 0.0  # remainder(-1e-17, 360) rounds to 360.0
    return deg


def continuous_joints(limits: JointLimits) -> np.ndarray:
    """Joints whose hardware range spans a full turn (the profile's continuous joints), bool
    ``(n,)``."""
    span = limits.hardware_upper - limits.hardware_lower
    out: np.ndarray = span >= _TWO_PI - 1e-6
    return out


@register_driver("kinova_gen3")
class KinovaGen3Driver(Driver):
    """A Kinova Gen3 arm through the Kortex API (see the module docstring for the modes).

    Args:
        config: The Gen3 settings.
        limits: The robot's joint limits (``configs/robots/kinova_gen3.yaml``); joints whose
            hardware range spans a full turn are treated as continuous for angle unwrapping.
        clock: The driver host's clock (stamps states, paces high-level speed commands, drives
            the simulated arm).
        arm: A :class:`~xcontrol.drivers.kinova_gen3.kortex.KortexArm` to use instead of the
            one ``config.sdk`` selects (tests pass a simulated or recording arm).

    Attributes:
        commands_sent: Low-level frames or high-level speed commands sent.
        skipped: Commands not sent: passive mode, or high-level ticks between two speed sends.
        lost_frames: BaseCyclic refreshes that got no reply.
        speed_stops: Times the arm was stopped because the host stopped commanding speeds.
        refusals: Every refusal, oldest first.
    """

    config_class = KinovaGen3Config
    config: KinovaGen3Config
    #: The Gen3 can carry a Robotiq 2F-85; :meth:`set_gripper` raises when ``gripper: false``.
    has_gripper: ClassVar[bool] = True

    def __init__(self, config: KinovaGen3Config, *, limits: JointLimits,
                 clock: Clock | None = None, arm: KortexArm | None = None) -> None:
        super().__init__(config, limits=limits, clock=clock)
        n = limits.dof
        if config.sim_initial_q is not None and len(config.sim_initial_q) != n:
            raise ConfigError(f"kinova_gen3.sim_initial_q has {len(config.sim_initial_q)} "
                              f"values, the robot has {n} joints ({', '.join(limits.names)})")
        self._given_arm = arm
        self._arm: KortexArm | None = None
        self._connected = False
        self._continuous = continuous_joints(limits)
        self._q = np.zeros(n)              # last reading, unwrapped [rad]
        self._have_ref = False
        self._state: JointState | None = None
        self._seq = 0
        self._fault = ""
        self._arm_fault = False
        self._first_cmd = True
        self._last_cmd = np.zeros(n)       # last position sent [rad]
        self._last_wire = np.zeros(n)      # last feedback positions [deg]
        self._frame_id = 0
        self._cached: KortexFeedback | None = None
        self._lost = 0
        self._last_speed_send = -math.inf
        self._last_cmd_call = -math.inf
        self._speeds_moving = False
        self._speed_period = 1.0 / config.high_level_rate_hz
        self._gripper_percent: float | None = None
        self.commands_sent = 0
        self.skipped = 0
        self.lost_frames = 0
        self.speed_stops = 0
        self.refusals: list[str] = []

    # ------------------------------------------------------------------ Driver interface
    @property
    def is_connected(self) -> bool:
        return self._connected

    @property
    def arm(self) -> KortexArm | None:
        """The Kortex surface in use while connected (``None`` otherwise)."""
        return self._arm

    def connect(self) -> None:
        """Open the sessions, read the arm once and enter the configured servoing mode.

        Raises:
            DriverError: The password variable is unset, the SDK is missing, the arm is
                unreachable or refuses the session (each naming what to fix), the actuator
                count differs from the profile, or a servoing mode switch failed. Nothing is
                sent to the arm in any of these cases.
        """
        if self._connected:
            return
        cfg = self.config
        password = self._password()
        arm = self._given_arm if self._given_arm is not None else self._make_arm()
        try:
            arm.connect(ip=cfg.ip, tcp_port=cfg.tcp_port, udp_port=cfg.udp_port,
                        username=cfg.username, password=password,
                        session_inactivity_timeout_ms=cfg.session_inactivity_timeout_ms,
                        connection_inactivity_timeout_ms=cfg.connection_inactivity_timeout_ms,
                        timeout_s=cfg.connect_timeout_s)
            self._arm = arm
            count = arm.actuator_count()
            if count != self.limits.dof:
                raise DriverError(f"Kinova Gen3 at {cfg.ip} reports {count} actuators, the "
                                  f"robot profile has {self.limits.dof} joints "
                                  f"({', '.join(self.limits.names)})")
            self._reset_stream()
            fb = arm.refresh_feedback()
            self._check_feedback(fb)
            self._q[:] = wire_to_rad(fb.positions_deg, None, self._continuous)
            self._have_ref = True
            self._fault = ""
            self._arm_fault = False
            fault = fb.fault_text()
            if fault:
                # Reported, not cleared: clearing is the operator's decision (clear_fault).
                self._latch(f"Kinova Gen3 in fault at connect: {fault}", arm_fault=True)
            else:
                self._enter_mode(arm)
        except BaseException:
            self._arm = None
            arm.close()
            raise
        self._connected = True
        logger.info("Kinova Gen3 at %s connected (%s, sdk %s)", cfg.ip, cfg.servoing, cfg.sdk)

    def disconnect(self) -> None:
        """Stop, leave low-level servoing / admittance, close the sessions and transports.

        Each step is attempted even if an earlier one fails (failures are logged); safe to
        call twice. Order: ``low_level``: SINGLE_LEVEL_SERVOING then ``Base.Stop``;
        ``high_level``: ``Base.Stop`` then SINGLE_LEVEL_SERVOING; ``passive``: admittance off,
        ``Base.Stop``, SINGLE_LEVEL_SERVOING. Then the sessions and transports are closed.
        """
        arm = self._arm
        self._connected = False
        if arm is None:
            return
        self._arm = None
        steps: list[tuple[str, Any]] = []
        if self.config.servoing == "low_level":
            steps += [("SetServoingMode(SINGLE_LEVEL_SERVOING)",
                       lambda: arm.set_servoing_mode(SINGLE_LEVEL_SERVOING)),
                      ("Stop", arm.stop)]
        else:
            if self.config.servoing == "passive":
                steps.append(("SetAdmittance(DISABLED)",
                              lambda: arm.set_admittance(ADMITTANCE_DISABLED)))
            steps += [("Stop", arm.stop),
                      ("SetServoingMode(SINGLE_LEVEL_SERVOING)",
                       lambda: arm.set_servoing_mode(SINGLE_LEVEL_SERVOING))]
        for what, step in steps:
            try:
                step()
            except DriverError as e:
                logger.warning("Kinova Gen3 at %s: %s on disconnect failed: %s",
                               self.config.ip, what, e)
        arm.close()
        self._speeds_moving = False
        logger.info("Kinova Gen3 at %s disconnected (%s): %d commands sent, %d not sent, %d "
                    "refused, %d lost frames, %d speed stops", self.config.ip,
                    self.config.servoing, self.commands_sent, self.skipped, len(self.refusals),
                    self.lost_frames, self.speed_stops)

    @requires_connected
    def read_state(self) -> JointState:
        """The latest joint state [rad], [rad/s], with the arm's latched fault text.

        In ``low_level`` the feedback that came back with the last frame is used when one was
        sent since the previous read (it is newer than any other); otherwise
        ``BaseCyclic.RefreshFeedback`` is called. A refresh without a reply returns the
        previous state again (same ``seq``: not fresh), which the host times out on.
        """
        arm = self._require_arm()
        now = self.clock.now()
        fb, self._cached = self._cached, None
        if fb is None:
            try:
                fb = arm.refresh_feedback()
            except KortexTimeout as e:
                self.lost_frames += 1
                if self._state is None:
                    raise DriverError(f"Kinova Gen3 at {self.config.ip}: no feedback ({e})") \
                        from e
                return self._state
        self._check_feedback(fb)
        q = wire_to_rad(fb.positions_deg, self._q if self._have_ref else None, self._continuous)
        self._q[:] = q
        self._last_wire[:] = fb.positions_deg
        self._have_ref = True
        fault = fb.fault_text()
        if fault and not self._arm_fault:
            self._latch(f"Kinova Gen3 reports a fault: {fault}", arm_fault=True)
        if self.config.servoing == "high_level" and self._speeds_moving and (
                self._fault or now - self._last_cmd_call
                > _SPEED_HOLD_PERIODS * self._speed_period):
            self._stop_speeds(arm)
        self._seq += 1
        q.setflags(write=False)
        dq = np.deg2rad(fb.velocities_deg_s)
        dq.setflags(write=False)
        self._state = JointState(t_s=now, q=q, dq=dq, seq=self._seq, fault=self._fault)
        return self._state

    @requires_connected
    def send_command(self, cmd: AppliedCommand) -> AppliedCommand:
        """Send one host command the way the configured mode does (see the module docstring).

        Returns:
            ``cmd`` itself when it was sent (``high_level``: also on the ticks between two
            speed sends, while the base keeps following the last speeds); a copy holding the
            last sent (or measured) position with ``refused`` set when it was refused; in
            ``passive`` a copy holding the measured position at rest with ``refused`` empty:
            nothing is sent and nothing is wrong, so the host does not fault (a host that
            follows targets on a passive arm will still fault on its own tracking check once
            the hand moves the arm away from its trajectory).
        """
        arm = self._require_arm()
        now = self.clock.now()
        self._last_cmd_call = now
        mode = self.config.servoing
        if mode == "passive":
            self.skipped += 1
            return self._holding(cmd, self._q, refused="")
        reason = self._refusal(cmd)
        if reason:
            self.refusals.append(reason)
            self._latch(reason, arm_fault=False)
            held = self._q if self._first_cmd else self._last_cmd
            return self._holding(cmd, held, refused=reason)
        if mode == "low_level":
            self._send_frame(arm, cmd.q)
        else:
            self._send_speeds(arm, cmd, now)
        return cmd

    @requires_connected
    def clear_fault(self) -> None:
        """Clear the latched fault; if the arm itself reported it, ask the arm too.

        For an arm fault: ``low_level`` does SINGLE_LEVEL_SERVOING, ``Base.ClearFaults``,
        LOW_LEVEL_SERVOING (ros2_kortex's reset sequence); ``passive`` clears and re-enables
        admittance; ``high_level`` clears. Afterwards a new state must be read and the next
        command must start at it.

        Raises:
            DriverError: The arm refused (the fault stays latched).
        """
        arm = self._require_arm()
        if self._arm_fault:
            if self.config.servoing == "low_level":
                arm.set_servoing_mode(SINGLE_LEVEL_SERVOING)
                arm.clear_faults()
                self._enter_mode(arm)
            else:
                arm.clear_faults()
                self._enter_mode(arm)
        logger.warning("Kinova Gen3 at %s: fault cleared (was: %s)", self.config.ip,
                       self._fault or "none")
        self._fault = ""
        self._arm_fault = False
        self._reset_stream()

    def set_gripper(self, open: bool) -> None:  # noqa: A002 - the interface's word
        """Open (``True``) or close the Robotiq 2F-85.

        ``high_level``: ``Base.SendGripperCommand`` (GRIPPER_POSITION, 0 open .. 1 closed).
        ``low_level``: the base's high-level commands are unavailable in low-level servoing, so
        the position goes into every cyclic frame's interconnect command (0 open .. 100 closed
        [%]), as ros2_kortex does; one frame holding the arm where it is commanded (or
        measured) is sent right away so the gripper moves even while the host holds.

        Raises:
            DriverError: No gripper configured, not connected, ``passive`` mode (it commands
                nothing) or the arm is in fault.
        """
        if not self.config.gripper:
            raise DriverError("kinova_gen3: no gripper configured (set gripper: true)")
        if not self._connected:
            raise DriverError("kinova_gen3: the driver is not connected")
        arm = self._require_arm()
        if self.config.servoing == "passive":
            raise DriverError("kinova_gen3: servoing passive commands nothing, not even the "
                              "gripper")
        if self._fault:
            raise DriverError(f"kinova_gen3: gripper command refused, the arm is in fault "
                              f"({self._fault})")
        fraction = _GRIPPER_OPEN if open else _GRIPPER_CLOSED
        what = "open" if open else "close"
        if self.config.servoing == "high_level":
            arm.send_gripper_position(fraction)
            logger.info("Kinova Gen3 at %s: gripper %s sent (Base.SendGripperCommand %g)",
                        self.config.ip, what, fraction)
            return
        self._gripper_percent = 100.0 * fraction
        if self._state is None:
            logger.info("Kinova Gen3 at %s: gripper %s (%g %%) goes out with the first frame",
                        self.config.ip, what, self._gripper_percent)
            return  # goes out with the first frame
        hold = self._last_cmd if not self._first_cmd else None
        self._send_frame(arm, hold, count=False)
        logger.info("Kinova Gen3 at %s: gripper %s sent (cyclic frame %d, %g %%)",
                    self.config.ip, what, self._frame_id, self._gripper_percent)

    # ------------------------------------------------------------------ probe
    @classmethod
    def probe(cls, config: KinovaGen3Config, limits: JointLimits, timeout_s: float = 5.0,
              *, arm: KortexArm | None = None) -> str:
        """Connect, read one state, report, disconnect: for ``xcontrol check --connect``.

        Changes nothing on the arm: no servoing mode switch, no admittance, no command.

        Args:
            config: The Gen3 settings.
            limits: The robot's joint limits.
            timeout_s: The whole probe must finish within this [s].
            arm: A Kortex surface to use instead of the one ``config.sdk`` selects.

        Returns:
            A one-line summary: address, firmware and serial (when the arm tells), actuator
            count, servoing mode, arm state, fault, joint positions [rad].

        Raises:
            DriverError: Any failure, or no complete answer within ``timeout_s``.
        """
        if not (math.isfinite(timeout_s) and timeout_s > 0.0):
            raise DriverError(f"probe timeout_s must be > 0 [s], got {timeout_s}")
        cfg = dataclasses.replace(config, connect_timeout_s=max(
            0.1, min(config.connect_timeout_s, timeout_s)))
        driver = cls(cfg, limits=limits, arm=arm)
        result: list[str] = []
        error: list[BaseException] = []

        def run() -> None:
            try:
                result.append(driver._probe_once())
            except BaseException as e:  # noqa: BLE001 - handed to the caller
                error.append(e)

        worker = threading.Thread(target=run, name="kinova_gen3-probe", daemon=True)
        worker.start()
        worker.join(timeout_s)
        if worker.is_alive():
            raise DriverError(f"Kinova Gen3 at {cfg.ip}: probe got no complete answer within "
                              f"{timeout_s:g} s")
        if error:
            e = error[0]
            if isinstance(e, DriverError):
                raise e
            raise DriverError(f"Kinova Gen3 at {cfg.ip}: probe failed: {e}") from e
        return result[0]

    def _probe_once(self) -> str:
        cfg = self.config
        arm = self._given_arm if self._given_arm is not None else self._make_arm()
        arm.connect(ip=cfg.ip, tcp_port=cfg.tcp_port, udp_port=cfg.udp_port,
                    username=cfg.username, password=self._password(),
                    session_inactivity_timeout_ms=cfg.session_inactivity_timeout_ms,
                    connection_inactivity_timeout_ms=cfg.connection_inactivity_timeout_ms,
                    timeout_s=cfg.connect_timeout_s)
        try:
            info = arm.device_info()
            count = arm.actuator_count()
            mode = arm.get_servoing_mode()
            fb = arm.refresh_feedback()
            self._check_feedback(fb)
        finally:
            arm.close()
        q = wire_to_rad(fb.positions_deg, None, self._continuous)
        ident = ", ".join(part for part in (f"firmware {info.firmware}" if info.firmware else "",
                                            f"serial {info.serial}" if info.serial else "",
                                            info.model) if part)
        fault = fb.fault_text() or "no fault"
        joints = ", ".join(f"{v:.4f}" for v in q)
        return (f"Kinova Gen3 at {cfg.ip}:{cfg.tcp_port}/{cfg.udp_port} (sdk {cfg.sdk}"
                f"{', ' + ident if ident else ''}): {count} actuators, "
                f"{SERVOING_MODE_NAMES.get(mode, str(mode))}, "
                f"{ARM_STATE_NAMES.get(fb.arm_state, str(fb.arm_state))}, {fault}; "
                f"q [rad] = [{joints}]")

    # ------------------------------------------------------------------ internals
    def _password(self) -> str:
        name = self.config.password_env
        value = os.environ.get(name)
        if value is None:
            if self.config.sdk == "simulated":
                return ""  # the in-process arm has nothing to authenticate against
            raise DriverError(f"kinova_gen3.password_env: the environment variable {name} is "
                              f"not set; export {name}=<the arm's password> before starting "
                              "(the password never goes in the config)")
        return value

    def _make_arm(self) -> KortexArm:
        cfg = self.config
        if cfg.sdk == "simulated":
            from xcontrol.drivers.kinova_gen3.simulated import SimulatedKortexArm

            lim = self.limits
            ranges = [None if c else (math.degrees(lo), math.degrees(hi))
                      for c, lo, hi in zip(self._continuous, lim.hardware_lower,
                                           lim.hardware_upper, strict=True)]
            q0 = np.zeros(lim.dof) if cfg.sim_initial_q is None else np.array(cfg.sim_initial_q)
            return SimulatedKortexArm(clock=self.clock, n_joints=lim.dof,
                                      initial_deg=np.rad2deg(q0), lag_s=cfg.sim_lag_s,
                                      ip=cfg.ip, tcp_port=cfg.tcp_port, udp_port=cfg.udp_port,
                                      limits_deg=ranges, gripper=cfg.gripper)
        from xcontrol.drivers.kinova_gen3.kortex_api_arm import KortexApiArm

        return KortexApiArm(cyclic_timeout_ms=cfg.cyclic_timeout_ms,
                            call_timeout_s=cfg.connect_timeout_s,
                            gripper_speed_percent=cfg.gripper_speed_percent,
                            gripper_force_percent=cfg.gripper_force_percent)

    def _require_arm(self) -> KortexArm:
        arm = self._arm
        if arm is None:
            raise DriverError(f"Kinova Gen3 at {self.config.ip}: not connected")
        return arm

    def _enter_mode(self, arm: KortexArm) -> None:
        mode = self.config.servoing
        want = LOW_LEVEL_SERVOING if mode == "low_level" else SINGLE_LEVEL_SERVOING
        arm.set_servoing_mode(want)
        got = arm.get_servoing_mode()
        if got != want:
            raise DriverError(f"Kinova Gen3 at {self.config.ip}: asked for "
                              f"{SERVOING_MODE_NAMES[want]}, the arm reports "
                              f"{SERVOING_MODE_NAMES.get(got, str(got))}")
        if mode == "passive":
            arm.set_admittance(ADMITTANCE[self.config.admittance])

    def _reset_stream(self) -> None:
        # A new command stream: a fresh state first, then a command starting at it.
        self._state = None
        self._first_cmd = True
        self._cached = None
        self._lost = 0

    def _check_feedback(self, fb: KortexFeedback) -> None:
        n = self.limits.dof
        pos, vel = fb.positions_deg, fb.velocities_deg_s
        if pos.shape != (n,) or vel.shape != (n,):
            raise DriverError(f"Kinova Gen3 at {self.config.ip}: feedback has {pos.size} "
                              f"actuators, expected {n}")
        if not (np.isfinite(pos).all() and np.isfinite(vel).all()):
            raise DriverError(f"Kinova Gen3 at {self.config.ip}: non-finite feedback "
                              f"{pos.tolist()}")

    def _latch(self, reason: str, *, arm_fault: bool) -> None:
        if not self._fault:
            logger.error("Kinova Gen3 at %s: FAULT: %s", self.config.ip, reason)
            self._fault = reason
        self._arm_fault = self._arm_fault or arm_fault

    def _refusal(self, cmd: AppliedCommand) -> str:
        if self._fault:
            return f"robot in fault ({self._fault})"
        if self._state is None:
            return ("no joint state read since connect (or since the fault was cleared); the "
                    "driver sends nothing before it has measured the arm")
        lim = self.limits
        q = cmd.q
        if q.shape != (lim.dof,):
            return f"malformed command (shape {q.shape}, expected ({lim.dof},))"
        if not np.isfinite(q).all():
            return f"non-finite command {q.tolist()}"
        if self._first_cmd:
            err = np.abs(q - self._q)
            j = int(err.argmax())
            if err[j] > self.config.start_tolerance_rad:
                return (f"first command is {err[j]:.4f} rad from the measured position of "
                        f"{lim.names[j]} (kinova_gen3.start_tolerance_rad "
                        f"{self.config.start_tolerance_rad}); a command stream must start at "
                        "the measured state")
            return ""
        if self.config.servoing == "low_level":
            if not cmd.dt_s > 0.0:
                return f"command period dt_s={cmd.dt_s} is not positive"
            allowed = lim.hardware_velocity * (_STEP_MARGIN * cmd.dt_s)
            step = np.abs(q - self._last_cmd)
            if (np.count_nonzero(step <= allowed) != lim.dof
                    and np.count_nonzero(np.abs(q - self._q) <= allowed) != lim.dof):
                j = int((step - allowed).argmax())
                return (f"step of {lim.names[j]} implies {step[j] / cmd.dt_s:.4f} rad/s, over "
                        f"{_STEP_MARGIN:g} x the hardware velocity limit "
                        f"{lim.hardware_velocity[j]:.4f} rad/s")
        return ""

    def _send_frame(self, arm: KortexArm, q: np.ndarray | None, *, count: bool = True) -> None:
        """One BaseCyclic frame at ``q`` [rad] (``None``: the last measured wire positions)."""
        deg = self._last_wire.copy() if q is None else rad_to_wire(q)
        frame = self._frame_id + 1
        if frame > FRAME_ID_MAX:
            frame = 0
        self._frame_id = frame
        self._cached = None
        try:
            self._cached = arm.refresh(deg, frame, self._gripper_percent)
            self._lost = 0
        except KortexTimeout as e:
            # The frame may well have arrived; only its reply is missing.
            self._lost += 1
            self.lost_frames += 1
            if self._lost >= self.config.max_lost_frames:
                raise DriverError(f"Kinova Gen3 at {self.config.ip}: {self._lost} consecutive "
                                  f"BaseCyclic frames without a reply (UDP {self.config.udp_port}"
                                  f"): {e}") from e
        if q is not None and count:
            self._last_cmd[:] = q
            self._first_cmd = False
            self.commands_sent += 1

    def _send_speeds(self, arm: KortexArm, cmd: AppliedCommand, now: float) -> None:
        period = self._speed_period
        if now - self._last_speed_send < period - 1e-9:
            # The base keeps running the last speeds until the next send (<= 40 Hz).
            self.skipped += 1
            self._first_cmd = False
            return
        # The trajectory's mean speed over the next command period, plus a correction of the
        # position error measured now.
        v = cmd.dq + (0.5 * period) * cmd.ddq + self.config.speed_gain_per_s * (cmd.q - self._q)
        v = np.clip(v, -self.limits.velocity, self.limits.velocity)
        arm.send_joint_speeds(np.rad2deg(v))
        self._last_speed_send = now
        self._speeds_moving = bool(np.any(v != 0.0))
        self._last_cmd[:] = cmd.q
        self._first_cmd = False
        self.commands_sent += 1

    def _stop_speeds(self, arm: KortexArm) -> None:
        try:
            arm.stop()
        except DriverError as e:
            logger.error("Kinova Gen3 at %s: Base.Stop failed: %s", self.config.ip, e)
            return
        self._speeds_moving = False
        self.speed_stops += 1

    def _holding(self, cmd: AppliedCommand, q: np.ndarray, *, refused: str) -> AppliedCommand:
        return cmd.holding(q, refused)
