"""The :class:`~xcontrol.drivers.kinova_gen3.kortex.KortexArm` surface over Kinova's ``kortex_api``.

``kortex_api`` is not on PyPI: it is Kinova's wheel (``kortex_api-2.6.0.post3-py3-none-any.whl``,
linked from ``Kinovarobotics/kortex`` ``api_python/examples/readme.md``), an optional install. It
is imported only inside :meth:`KortexApiArm.connect`, so xcontrol imports, tests and runs without
it; a missing wheel is a :class:`~xcontrol.errors.DriverError` saying how to install it.

The calls follow Kinova's Python examples (``Kinovarobotics/kortex`` ``api_python/examples/``):

* ``utilities.py``: transports, routers, ``Session_pb2.CreateSessionInfo``, ``SessionManager``,
  ``CloseSession`` then ``transport.disconnect()``;
* ``102-Movement_high_level/04-send_joint_speeds.py``: ``Base_pb2.JointSpeeds`` in deg/s,
  ``duration = 0``;
* ``106-Gripper_command/01-gripper_command.py``: ``GRIPPER_POSITION``, finger 1, 0 open .. 1
  closed;
* ``107-Gripper_low_level_command/01-gripper_low_level_command.py``: the Robotiq in the cyclic
  frame's interconnect command, in percent;
* ``108-Gen3_torque_control/01-torque_control_cyclic.py``: ``BaseCyclic.Refresh`` with
  ``flags = 1``, ``command_id = frame_id`` and ``RouterClientSendOptions`` with
  ``timeout_ms = 3``.

This module cannot run here (no arm, no wheel): it was written against the SDK's documented API
and has not been run against either; see the driver README's "Verified" section.
"""

from __future__ import annotations

import collections
import collections.abc
import concurrent.futures
import ipaddress
import logging
import socket
from types import SimpleNamespace
from typing import Any

import numpy as np
from xcontrol.drivers.kinova_gen3.kortex import (
    SERVOING_FLAG,
    DeviceInfo,
    KortexFeedback,
    KortexTimeout,
)

from xcontrol.errors import DriverError

logger = logging.getLogger(__name__)

#: The wheel Kinova publishes for Gen3 firmware 2.5.x (Kinovarobotics/kortex readme.md).
KORTEX_WHEEL = "kortex_api-2.6.0.post3-py3-none-any.whl"
INSTALL_HINT = (
    f"kortex_api is not on PyPI: download Kinova's wheel {KORTEX_WHEEL} (linked from "
    "github.com/Kinovarobotics/kortex, api_python/examples/readme.md) and install it into the "
    f"environment that runs the driver: python -m pip install {KORTEX_WHEEL} protobuf==3.20.3 "
    "(the wheel needs protobuf 3.x; mediapipe, xcontrol's [capture] extra, needs protobuf 4, so "
    "keep them in separate environments). To run without an arm set kinova_gen3.sdk: simulated.")
#: What a Kortex call raises when its reply does not come in time (the SDK waits on a
#: concurrent.futures future; before Python 3.11 that is not the builtin TimeoutError).
_TIMEOUTS = (TimeoutError, concurrent.futures.TimeoutError)
#: Finger identifier of the Robotiq 2F-85 in Base.SendGripperCommand (106-Gripper_command).
_FINGER_ID = 1


def probe_tcp(ip: str, port: int, timeout_s: float) -> None:
    """Open and close one TCP connection to ``ip:port`` within ``timeout_s``.

    Kortex's ``TCPTransport.connect`` waits for the operating system's TCP timeout (minutes on
    Linux) when nothing answers; this check fails within ``timeout_s`` instead.

    Args:
        ip: The arm's IPv4 address.
        port: The Kortex TCP port (10000).
        timeout_s: How long to wait [s].

    Raises:
        DriverError: Naming ``ip:port``, the reason and what to check.
    """
    try:
        with socket.create_connection((ip, port), timeout=timeout_s):
            pass
    except OSError as e:  # socket.timeout is an OSError
        reason = "no answer" if isinstance(e, TimeoutError) else (e.strerror or str(e))
        try:
            subnet = ipaddress.IPv4Network(f"{ip}/24", strict=False)
            net = f"a static address in {subnet}"
        except ValueError:
            net = "an address in the arm's subnet"
        raise DriverError(
            f"Kinova Gen3 at {ip}:{port} is unreachable over TCP within {timeout_s:g} s "
            f"({reason}); check the Ethernet cable, that this PC has {net}, and kinova_gen3.ip "
            "/ tcp_port") from e


def import_kortex_api() -> SimpleNamespace:
    """Import the parts of ``kortex_api`` the adapter uses.

    Returns:
        A namespace with the SDK's classes and message modules.

    Raises:
        DriverError: The wheel is missing (with install instructions) or does not load (the
            usual cause: a protobuf 4 install).
    """
    # The wheel's protobuf 3.x still reads these aliases, removed from collections in Python
    # 3.10; Kinova's own examples restore them the same way.
    for name in ("MutableMapping", "MutableSequence"):
        if not hasattr(collections, name):
            setattr(collections, name, getattr(collections.abc, name))
    try:
        from kortex_api.autogen.client_stubs.BaseClientRpc import BaseClient
        from kortex_api.autogen.client_stubs.BaseCyclicClientRpc import BaseCyclicClient
        from kortex_api.autogen.client_stubs.DeviceConfigClientRpc import DeviceConfigClient
        from kortex_api.autogen.messages import Base_pb2, BaseCyclic_pb2, Session_pb2
        from kortex_api.Exceptions.KServerException import KServerException
        from kortex_api.RouterClient import RouterClient, RouterClientSendOptions
        from kortex_api.SessionManager import SessionManager
        from kortex_api.TCPTransport import TCPTransport
        from kortex_api.UDPTransport import UDPTransport
    except ImportError as e:
        raise DriverError(f"kinova_gen3.sdk: kortex_api cannot be imported ({e}). "
                          f"{INSTALL_HINT}") from e
    except TypeError as e:
        # "Expected a message Descriptor": the wheel's generated code under protobuf 4.
        raise DriverError(f"kinova_gen3.sdk: kortex_api does not load with the installed "
                          f"protobuf ({e}). {INSTALL_HINT}") from e
    return SimpleNamespace(
        BaseClient=BaseClient, BaseCyclicClient=BaseCyclicClient,
        DeviceConfigClient=DeviceConfigClient, Base_pb2=Base_pb2, BaseCyclic_pb2=BaseCyclic_pb2,
        Session_pb2=Session_pb2, KServerException=KServerException, RouterClient=RouterClient,
        RouterClientSendOptions=RouterClientSendOptions, SessionManager=SessionManager,
        TCPTransport=TCPTransport, UDPTransport=UDPTransport)


def decode_firmware(version: int) -> str:
    """``DeviceConfig.FirmwareVersion.firmware_version`` as ``major.minor.patch (0x...)``.

    The byte layout (major, minor, patch in bits 16-23, 8-15, 0-7) is how ros_kortex prints it;
    the raw value is kept in parentheses.
    """
    v = int(version)
    return f"{(v >> 16) & 0xFF}.{(v >> 8) & 0xFF}.{v & 0xFF} (0x{v:x})"


class KortexApiArm:
    """The Gen3 over ``kortex_api``: a TCP router (Base, DeviceConfig) and a UDP router
    (BaseCyclic), one session each.

    Protobuf messages used every cycle (the BaseCyclic command, the send options) are built
    once in :meth:`connect`, not per call.

    Args:
        cyclic_timeout_ms: Reply timeout of one BaseCyclic refresh [ms].
        call_timeout_s: Reply timeout of every other call [s].
        gripper_speed_percent: Speed of a cyclic (low-level) gripper command [%].
        gripper_force_percent: Force limit of a cyclic gripper command [%].
    """

    def __init__(self, *, cyclic_timeout_ms: int = 3, call_timeout_s: float = 3.0,
                 gripper_speed_percent: float = 50.0,
                 gripper_force_percent: float = 50.0) -> None:
        self._cyclic_timeout_ms = int(cyclic_timeout_ms)
        self._call_timeout_ms = max(1, int(call_timeout_s * 1000.0))
        self._gripper_speed = float(gripper_speed_percent)
        self._gripper_force = float(gripper_force_percent)
        self._k: SimpleNamespace | None = None
        self._where = ""
        self._transports: list[Any] = []
        self._routers: list[Any] = []
        self._sessions: list[Any] = []
        self._base: Any = None
        self._cyclic: Any = None
        self._device_config: Any = None
        self._command: Any = None
        self._gripper_motor: Any = None
        self._cyclic_opts: Any = None
        self._rpc_opts: Any = None
        self._n = 0

    # ------------------------------------------------------------------ connection
    def connect(self, *, ip: str, tcp_port: int, udp_port: int, username: str, password: str,
                session_inactivity_timeout_ms: int, connection_inactivity_timeout_ms: int,
                timeout_s: float) -> None:
        """Import the SDK, check the TCP port answers, open both transports and sessions."""
        k = import_kortex_api()
        self._k = k
        self._where = f"Kinova Gen3 at {ip}"
        probe_tcp(ip, tcp_port, timeout_s)
        opts = k.RouterClientSendOptions()
        opts.timeout_ms = max(1, int(timeout_s * 1000.0))
        info = k.Session_pb2.CreateSessionInfo()
        info.username = username
        info.password = password
        info.session_inactivity_timeout = int(session_inactivity_timeout_ms)
        info.connection_inactivity_timeout = int(connection_inactivity_timeout_ms)
        try:
            for transport_cls, port in ((k.TCPTransport, tcp_port), (k.UDPTransport, udp_port)):
                transport = transport_cls()
                router = k.RouterClient(transport, k.RouterClient.basicErrorCallback)
                self._transports.append(transport)
                self._routers.append(router)
                kind = "TCP" if transport_cls is k.TCPTransport else "UDP"
                try:
                    transport.connect(ip, port)
                except Exception as e:  # noqa: BLE001 - the SDK raises bare Exceptions here
                    raise DriverError(f"{self._where}:{port}: cannot open the {kind} transport "
                                      f"({e})") from e
                session = k.SessionManager(router)
                try:
                    session.CreateSession(info, opts)
                except _TIMEOUTS as e:
                    raise DriverError(f"{self._where}:{port}: no answer to CreateSession over "
                                      f"{kind} within {timeout_s:g} s (is the arm booted, is "
                                      f"kinova_gen3.{kind.lower()}_port right?)") from e
                except k.KServerException as e:
                    raise DriverError(f"{self._where}:{port}: session refused for user "
                                      f"{username!r} ({e}); check kinova_gen3.username and the "
                                      "password in the variable named by "
                                      "kinova_gen3.password_env") from e
                self._sessions.append(session)
            tcp_router, udp_router = self._routers
            self._base = k.BaseClient(tcp_router)
            self._device_config = k.DeviceConfigClient(tcp_router)
            self._cyclic = k.BaseCyclicClient(udp_router)
            self._rpc_opts = k.RouterClientSendOptions()
            self._rpc_opts.timeout_ms = self._call_timeout_ms
            self._cyclic_opts = k.RouterClientSendOptions()
            self._cyclic_opts.andForget = False
            self._cyclic_opts.delay_ms = 0
            self._cyclic_opts.timeout_ms = self._cyclic_timeout_ms
            self._n = self.actuator_count()
            self._command = k.BaseCyclic_pb2.Command()
            self._command.frame_id = 0
            for _ in range(self._n):
                actuator = self._command.actuators.add()
                actuator.flags = SERVOING_FLAG
        except BaseException:
            self.close()
            raise

    def close(self) -> None:
        """Close both sessions (1 s timeout each, as Kinova's utilities.py), then the
        transports; errors are logged, never raised."""
        k = self._k
        for session in reversed(self._sessions):
            try:
                opts = k.RouterClientSendOptions() if k is not None else None
                if opts is not None:
                    opts.timeout_ms = 1000
                session.CloseSession(opts)
            except Exception as e:  # noqa: BLE001 - closing must go on
                logger.warning("%s: CloseSession failed: %s", self._where, e)
        for router in self._routers:
            try:
                router.SetActivationStatus(False)
            except Exception as e:  # noqa: BLE001
                logger.debug("%s: router deactivation failed: %s", self._where, e)
        for transport in reversed(self._transports):
            try:
                transport.disconnect()
            except Exception as e:  # noqa: BLE001
                logger.warning("%s: transport disconnect failed: %s", self._where, e)
        self._sessions.clear()
        self._routers.clear()
        self._transports.clear()
        self._base = self._cyclic = self._device_config = None

    # ------------------------------------------------------------------ calls
    def _call(self, what: str, fn: Any, *args: Any, options: Any = None) -> Any:
        k = self._k
        if k is None or fn is None:
            raise DriverError(f"{what}: the Kortex connection is not open")
        try:
            return fn(*args, options=options if options is not None else self._rpc_opts)
        except _TIMEOUTS as e:
            raise KortexTimeout(f"{self._where}: {what}: no answer in time") from e
        except k.KServerException as e:
            raise DriverError(f"{self._where}: {what} refused: {e}") from e
        except Exception as e:  # noqa: BLE001 - the SDK raises bare Exceptions
            raise DriverError(f"{self._where}: {what} failed: {e}") from e

    def device_info(self) -> DeviceInfo:
        """Firmware, serial and model of the base (empty fields where a call fails)."""
        dc = self._device_config
        out: dict[str, str] = {}
        for key, method, attr in (("firmware", "GetFirmwareVersion", "firmware_version"),
                                  ("serial", "GetSerialNumber", "serial_number"),
                                  ("model", "GetModelNumber", "model_number")):
            try:
                msg = self._call(f"DeviceConfig.{method}", getattr(dc, method, None))
                value = getattr(msg, attr)
                out[key] = decode_firmware(value) if key == "firmware" else str(value)
            except DriverError as e:
                logger.info("%s", e)
                out[key] = ""
        return DeviceInfo(**out)

    def actuator_count(self) -> int:
        """``Base.GetActuatorCount().count``."""
        return int(self._call("Base.GetActuatorCount",
                              getattr(self._base, "GetActuatorCount", None)).count)

    def get_servoing_mode(self) -> int:
        """``Base.GetServoingMode().servoing_mode``."""
        return int(self._call("Base.GetServoingMode",
                              getattr(self._base, "GetServoingMode", None)).servoing_mode)

    def set_servoing_mode(self, mode: int) -> None:
        """``Base.SetServoingMode(ServoingModeInformation(servoing_mode=mode))``."""
        k = self._require()
        info = k.Base_pb2.ServoingModeInformation()
        info.servoing_mode = int(mode)
        self._call("Base.SetServoingMode", getattr(self._base, "SetServoingMode", None), info)

    def set_admittance(self, mode: int) -> None:
        """``Base.SetAdmittance(Admittance(admittance_mode=mode))``."""
        k = self._require()
        msg = k.Base_pb2.Admittance()
        msg.admittance_mode = int(mode)
        self._call("Base.SetAdmittance", getattr(self._base, "SetAdmittance", None), msg)

    def get_arm_state(self) -> int:
        """``Base.GetArmState().active_state``."""
        return int(self._call("Base.GetArmState",
                              getattr(self._base, "GetArmState", None)).active_state)

    def clear_faults(self) -> None:
        """``Base.ClearFaults()``."""
        self._call("Base.ClearFaults", getattr(self._base, "ClearFaults", None))

    def stop(self) -> None:
        """``Base.Stop()``."""
        self._call("Base.Stop", getattr(self._base, "Stop", None))

    def refresh_feedback(self) -> KortexFeedback:
        """``BaseCyclic.RefreshFeedback`` with the cyclic timeout."""
        fb = self._call("BaseCyclic.RefreshFeedback",
                        getattr(self._cyclic, "RefreshFeedback", None),
                        options=self._cyclic_opts)
        return self._feedback(fb)

    def refresh(self, positions_deg: np.ndarray, frame_id: int,
                gripper_percent: float | None = None) -> KortexFeedback:
        """``BaseCyclic.Refresh(command, 0, options)`` with the positions and ``frame_id``."""
        cmd = self._command
        if cmd is None:
            raise DriverError("BaseCyclic.Refresh: the Kortex connection is not open")
        if len(positions_deg) != self._n:
            raise DriverError(f"BaseCyclic.Refresh: {len(positions_deg)} positions for "
                              f"{self._n} actuators")
        cmd.frame_id = int(frame_id)
        for actuator, position in zip(cmd.actuators, positions_deg, strict=True):
            actuator.flags = SERVOING_FLAG
            actuator.position = float(position)
            actuator.command_id = int(frame_id)
        if gripper_percent is not None:
            if self._gripper_motor is None:
                cmd.interconnect.command_id.identifier = 0
                cmd.interconnect.gripper_command.command_id.identifier = 0
                self._gripper_motor = cmd.interconnect.gripper_command.motor_cmd.add()
            self._gripper_motor.position = float(gripper_percent)
            self._gripper_motor.velocity = self._gripper_speed
            self._gripper_motor.force = self._gripper_force
        fb = self._call("BaseCyclic.Refresh", getattr(self._cyclic, "Refresh", None), cmd, 0,
                        options=self._cyclic_opts)
        return self._feedback(fb)

    def send_joint_speeds(self, speeds_deg_s: np.ndarray) -> None:
        """``Base.SendJointSpeedsCommand`` with joint identifiers 0..n-1, ``duration = 0``."""
        k = self._require()
        msg = k.Base_pb2.JointSpeeds()
        for i, v in enumerate(speeds_deg_s):
            js = msg.joint_speeds.add()
            js.joint_identifier = i
            js.value = float(v)
            js.duration = 0
        self._call("Base.SendJointSpeedsCommand",
                   getattr(self._base, "SendJointSpeedsCommand", None), msg)

    def send_gripper_position(self, fraction: float) -> None:
        """``Base.SendGripperCommand`` in ``GRIPPER_POSITION`` mode (finger 1)."""
        k = self._require()
        msg = k.Base_pb2.GripperCommand()
        msg.mode = k.Base_pb2.GRIPPER_POSITION
        finger = msg.gripper.finger.add()
        finger.finger_identifier = _FINGER_ID
        finger.value = float(fraction)
        self._call("Base.SendGripperCommand", getattr(self._base, "SendGripperCommand", None),
                   msg)

    # ------------------------------------------------------------------ internals
    def _require(self) -> SimpleNamespace:
        if self._k is None or self._base is None:
            raise DriverError("Kortex: the connection is not open")
        return self._k

    def _feedback(self, fb: Any) -> KortexFeedback:
        acts = fb.actuators
        n = len(acts)
        pos = np.fromiter((a.position for a in acts), np.float64, n)
        vel = np.fromiter((a.velocity for a in acts), np.float64, n)
        fa = np.fromiter((a.fault_bank_a for a in acts), np.int64, n)
        fbb = np.fromiter((a.fault_bank_b for a in acts), np.int64, n)
        for arr in (pos, vel, fa, fbb):
            arr.setflags(write=False)
        motors = fb.interconnect.gripper_feedback.motor
        gripper = float(motors[0].position) if len(motors) else float("nan")
        base = fb.base
        return KortexFeedback(positions_deg=pos, velocities_deg_s=vel,
                              arm_state=int(base.active_state),
                              base_fault_bank_a=int(base.fault_bank_a),
                              base_fault_bank_b=int(base.fault_bank_b),
                              actuator_fault_bank_a=fa, actuator_fault_bank_b=fbb,
                              gripper_percent=gripper)
