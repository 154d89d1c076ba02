"""The deployment config of ``xcontrol up`` / ``xcontrol check``: loading, strict validation and
the wiring checks, all before any process starts.

    xcontrol check --config configs/demo.yaml --mock
    xcontrol up --config configs/demo.yaml --mock --duration 10

A config file has these sections (every one but ``robots`` optional)::

    name: demo
    bus: {listen: [tcp/127.0.0.1:7450]}        # xcontrol.bus.session.BusConfig
    supervisor: {on_failure: continue, grace_s: 3.0, startup_timeout_s: 60.0}
    alignment:                                  # xcontrol.nodes.frames
      frames: [{from: kinova_gen3/base, to: tiago_dual/shoulder_RA, rpy: [0, 1.5708, 0]}]
      files: []                                 # calibration files (xcontrol calibrate)
    robots:
      tiago_dual:                               # robot name = key chunk of its topics
        profile: tiago_dual                     # configs/robots/<profile>.yaml (default: name)
        driver: {type: tiago_ros2, connect: [tcp/10.68.0.1:7447]}   # type: from the registry
        mock: {lag_s: 0.02}                     # the mock used with --mock (initial_q: home)
        host: {rate_hz: 250, command_timeout_s: 0.1}   # xcontrol.control.host.HostConfig
        limits: {velocity_scale: 0.5}           # stricter than the profile, never looser
        workspace: true                         # the profile's end-effector boxes
        state_rate_hz: 100
        restart: {policy: on-failure, max_restarts: 3, backoff_s: 1.0}
    nodes:
      operator: {type: capture, source: synthetic, loop: true}   # xcontrol.nodes.capture
      retarget: {type: retarget, human: operator, targets: [tiago_dual]}
      pick: {type: policy, robot: kinova_gen3, sequence: goals/pick_place_kinova.yaml}
    remote:                                     # produced or consumed by another deployment
      robots: []      # robots whose drivers run elsewhere (their states are on the bus)
      sources: []     # capture sources running elsewhere
      targets: []     # robots here whose targets come from elsewhere

Each node entry has a ``type`` (``capture``, ``retarget`` or ``policy``), an optional
``restart`` policy, and the fields of that node's config dataclass
(:class:`~xcontrol.nodes.capture.CaptureConfig`,
:class:`~xcontrol.nodes.retarget.RetargetConfig`,
:class:`~xcontrol.nodes.policy.PolicyNodeConfig`); the node's name is its key. One driver node per
robot is added, named ``driver_<robot>``. Relative paths (videos, motions, checkpoints, goal
sequences, calibration files, profile files) are relative to the config file's folder.

Validation (:func:`load_config`), in two stages, every error naming the file and the key:

1. structure: unknown keys, missing keys, wrong types, out-of-range values, wrong units (an angle
   or joint value only plausible in degrees, a timeout only plausible in milliseconds), missing
   files, limits above a robot's hardware limits, a driver section its type's config class
   rejects;
2. wiring and resources (:func:`check_config`): every input has a producer (a retarget node's
   human source or source robot, a policy's robot state, every robot's targets, exactly one
   producer each), every robot name exists, alignment frames name known robots, checkpoints
   load and contain the robots (and the policy fits its latent space and arm), goal sequences
   are reachable, and each driver type has a backend (without ``--mock``: a type whose backend
   is planned but not implemented yet fails here, with a message saying so).
"""

from __future__ import annotations

import dataclasses
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from xcontrol.errors import ConfigError, XControlError
from xcontrol.nodes.frames import ROBOT_FRAMES, AlignmentConfig
from xcontrol.schema import build, load_yaml

logger = logging.getLogger(__name__)

#: Node types a config's ``nodes:`` section can hold.
NODE_TYPES: tuple[str, ...] = ("capture", "retarget", "policy")
#: The supervisor's own name for driver nodes: ``driver_<robot>``.
DRIVER_PREFIX = "driver_"
_TOP_KEYS = ("name", "bus", "supervisor", "alignment", "robots", "nodes", "remote")
_ROBOT_KEYS = ("profile", "driver", "mock", "host", "limits", "workspace", "state_rate_hz",
               "status_rate_hz", "applied_rate_hz", "restart")
#: Node-config fields the runtime fills in; a config may not set them.
_INJECTED = ("node_name", "alignment", "profiles", "velocity_limits")
#: Host timeouts above this are only plausible in milliseconds [s].
_MAX_TIMEOUT_S = 1.0
#: Joint values beyond this are only plausible in degrees [rad].
_DEGREES_RAD = 4.0 * math.pi


@dataclass(frozen=True, kw_only=True)
class RestartPolicy:
    """When the supervisor restarts a node whose process ended.

    Attributes:
        policy: ``never``; ``on-failure`` (a non-zero exit or a kill); ``always`` (also after
            a clean exit, e.g. a capture whose video ended).
        max_restarts: Restarts allowed per run.
        backoff_s: Wait before each restart [s].
    """

    policy: Literal["never", "on-failure", "always"] = "never"
    max_restarts: int = 3
    backoff_s: float = 1.0

    def __post_init__(self) -> None:
        if not 0 <= self.max_restarts <= 1000:
            raise ConfigError(f"max_restarts: must be in [0, 1000], got {self.max_restarts}")
        if not 0.0 <= self.backoff_s <= 600.0:
            raise ConfigError(f"backoff_s: must be in [0, 600] [s], got {self.backoff_s}")


@dataclass(frozen=True, kw_only=True)
class SupervisorConfig:
    """The supervisor's own settings.

    Attributes:
        on_failure: When a node fails for good (no restart left): ``continue`` (the others go
            on; drivers hold without targets) or ``stop`` (stop everything).
        grace_s: How long a stopping node may take before SIGTERM, then as long again before
            SIGKILL [s].
        startup_timeout_s: How long every node may take to declare its liveliness [s].
    """

    on_failure: Literal["continue", "stop"] = "continue"
    grace_s: float = 3.0
    startup_timeout_s: float = 60.0

    def __post_init__(self) -> None:
        if not 0.1 <= self.grace_s <= 60.0:
            raise ConfigError(f"grace_s: must be in [0.1, 60] [s], got {self.grace_s}")
        if not 1.0 <= self.startup_timeout_s <= 600.0:
            raise ConfigError(f"startup_timeout_s: must be in [1, 600] [s], got "
                              f"{self.startup_timeout_s}")


@dataclass(frozen=True, kw_only=True)
class RemoteConfig:
    """What another deployment (another host) produces or consumes on the same bus.

    Attributes:
        robots: Robots whose drivers run elsewhere: their states are on the bus and their
            targets go there.
        sources: Capture sources (HumanPose names) running elsewhere.
        targets: Robots driven here whose targets come from elsewhere.
    """

    robots: tuple[str, ...] = ()
    sources: tuple[str, ...] = ()
    targets: tuple[str, ...] = ()


@dataclass(frozen=True)
class NodeSpec:
    """One node process of a deployment.

    Attributes:
        name: Node name (liveliness token, message sender).
        kind: ``driver``, ``capture``, ``retarget`` or ``policy``.
        config: The node's config dataclass, handed to its ``run``.
        restart: Its restart policy.
    """

    name: str
    kind: str
    config: Any
    restart: RestartPolicy


@dataclass(frozen=True)
class RobotConfig:
    """One robot of the deployment (from ``robots.<name>``).

    Attributes:
        name: Robot name.
        profile: Profile name or path.
        driver: The driver section as written (``type`` plus its keys).
        mock: The mock driver section used with ``--mock`` (``type: mock`` included).
        node: The driver node's config for the real driver.
        restart: The driver node's restart policy.
    """

    name: str
    profile: str
    driver: dict[str, Any]
    mock: dict[str, Any]
    node: Any
    restart: RestartPolicy

    def driver_node(self, mock: bool) -> Any:
        """The driver node config, with the mock driver when ``mock``."""
        if not mock:
            return self.node
        return dataclasses.replace(self.node, driver=dict(self.mock))


@dataclass(frozen=True)
class RuntimeConfig:
    """A parsed deployment config (see the module docstring).

    Attributes:
        source: The file it came from (or ``"<python>"``), for messages.
        name: The deployment's name.
        bus: The supervisor's bus config; nodes join it (:func:`node_bus`).
        supervisor: Supervisor settings.
        alignment: The deployment's frames.
        robots: Robots by name.
        nodes: Capture, retarget and policy nodes by name.
        remote: What other deployments provide.
    """

    source: str
    name: str
    bus: Any
    supervisor: SupervisorConfig
    alignment: AlignmentConfig
    robots: dict[str, RobotConfig]
    nodes: dict[str, NodeSpec]
    remote: RemoteConfig = field(default_factory=RemoteConfig)

    @property
    def keys(self) -> Any:
        """The deployment's key expressions."""
        return self.bus.keys

    def node_specs(self, mock: bool = False) -> list[NodeSpec]:
        """Every node process, drivers first (so robots hold before anything commands them),
        then policy, retarget and capture nodes."""
        specs = [NodeSpec(f"{DRIVER_PREFIX}{r.name}", "driver", r.driver_node(mock), r.restart)
                 for r in self.robots.values()]
        order = {"policy": 0, "retarget": 1, "capture": 2}
        specs += sorted(self.nodes.values(), key=lambda s: order[s.kind])
        return specs

    def with_checkpoints(self, checkpoint: str | Path | None = None,
                         policy: str | Path | None = None) -> RuntimeConfig:
        """A copy whose retarget and policy nodes use these checkpoints (``None``: unchanged).

        Args:
            checkpoint: Latent checkpoint for every retarget and policy node.
            policy: Policy checkpoint for every policy node.
        """
        nodes = {}
        for name, spec in self.nodes.items():
            cfg = spec.config
            if spec.kind in ("retarget", "policy") and checkpoint is not None:
                cfg = dataclasses.replace(cfg, checkpoint=Path(checkpoint))
            if spec.kind == "policy" and policy is not None:
                cfg = dataclasses.replace(cfg, policy=Path(policy))
            nodes[name] = dataclasses.replace(spec, config=cfg)
        return dataclasses.replace(self, nodes=nodes)

    def with_nodes(self, **changes: Mapping[str, Any]) -> RuntimeConfig:
        """A copy with fields of named nodes replaced, e.g. ``with_nodes(pick={"tolerance_m":
        0.5})``; the node config's own validation runs again.

        Raises:
            ConfigError: An unknown node or field.
        """
        nodes = dict(self.nodes)
        for name, fields in changes.items():
            if name not in nodes:
                raise ConfigError(f"{self.source}: no node {name!r}; nodes: "
                                  f"{', '.join(nodes) or 'none'}")
            spec = nodes[name]
            try:
                nodes[name] = dataclasses.replace(spec, config=dataclasses.replace(
                    spec.config, **dict(fields)))
            except TypeError as e:
                raise ConfigError(f"{self.source}: nodes.{name}: {e}") from e
        return dataclasses.replace(self, nodes=nodes)


# ----------------------------------------------------------------------------------- helpers
def _where(source: str, key: str) -> str:
    return f"{source}: {key}"


def _prefixed(e: Exception, where: str) -> ConfigError:
    """``e`` as a ConfigError starting with ``where``: ``"a.b: msg"`` becomes
    ``"<where>.a.b: msg"``, any other message ``"<where>: msg"``."""
    text = str(e)
    if text.startswith(where):
        return ConfigError(text)
    head, sep, _ = text.partition(": ")
    if sep and head and " " not in head and not head.startswith(("/", ".")):
        return ConfigError(f"{where}.{text}")
    return ConfigError(f"{where}: {text}")


def _build(cls: type, data: Any, where: str) -> Any:
    """:func:`xcontrol.schema.build` with every error prefixed by ``where``."""
    try:
        return build(cls, data, where)
    except XControlError as e:
        raise _prefixed(e, where) from e


def _mapping(data: Any, where: str, what: str) -> Mapping[str, Any]:
    if data is None:
        return {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: expected a mapping of {what}, got {data!r}")
    return data


def _unknown(data: Mapping[str, Any], allowed: tuple[str, ...], where: str) -> None:
    bad = sorted(str(k) for k in data if k not in allowed)
    if bad:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(map(repr, bad))}; allowed: "
                          f"{', '.join(allowed)}")


def _resolve(value: Any, base: Path) -> Any:
    if isinstance(value, str) and value and not Path(value).is_absolute():
        return str(base / value)
    return value


def node_bus(bus: Any) -> Any:
    """The bus config a node process opens: it joins the supervisor's session
    (:meth:`BusConfig.joining <xcontrol.bus.session.BusConfig.joining>`) and, in peer mode,
    listens on an ephemeral port of the *same address* as the supervisor's first TCP listen
    endpoint (so nodes of a deployment that listens on a LAN or a second loopback address are
    reachable from the other hosts, not only on 127.0.0.1)."""
    from xcontrol.bus.session import parse_endpoint

    joined = bus.joining()
    if bus.mode != "peer" or not bus.listen:
        return joined
    ep = parse_endpoint(bus.listen[0])
    if ep.protocol != "tcp" or ep.port is None or ep.host in ("127.0.0.1", "localhost"):
        return joined
    host = f"[{ep.host}]" if ":" in ep.host else ep.host
    return dataclasses.replace(joined, listen=(f"tcp/{host}:0",))


# ----------------------------------------------------------------------------------- drivers
def driver_config(section: Mapping[str, Any], where: str) -> Any:
    """Validate a driver section with its registered type's config class.

    Args:
        section: The ``driver:`` mapping (``type`` plus the type's keys).
        where: File and key, for messages.

    Returns:
        The driver's config instance.

    Raises:
        ConfigError: A missing or unknown type (listing the known ones) or a field the type's
            config rejects.
    """
    from xcontrol.control.driver import driver_class, registered_drivers

    if not isinstance(section, Mapping):
        raise ConfigError(f"{where}: expected a mapping with a 'type' key, got {section!r}")
    known = registered_drivers()
    type_name = section.get("type")
    if not isinstance(type_name, str):
        raise ConfigError(f"{where}.type: missing or not a string ({type_name!r}); known types: "
                          f"{', '.join(known)}")
    if type_name not in known:
        raise ConfigError(f"{where}.type: unknown driver type {type_name!r}; known types: "
                          f"{', '.join(known)}")
    config_class = driver_class(type_name, where).config_class
    rest = {k: v for k, v in section.items() if k != "type"}
    try:
        return config_class.from_dict(rest, where=where)
    except XControlError as e:
        raise _prefixed(e, where) from e


def _check_initial_q(values: Any, limits: Any, where: str) -> None:
    for i, (name, v) in enumerate(zip(limits.names, values, strict=False)):
        if not limits.hardware_lower[i] <= v <= limits.hardware_upper[i]:
            hint = (f" (it looks like degrees; joint values are in radians: {v} deg = "
                    f"{math.radians(v):.4f} rad)" if abs(v) > _DEGREES_RAD else "")
            raise ConfigError(f"{where}[{i}]: {v} for {name} is outside its hardware range "
                              f"[{limits.hardware_lower[i]:.4f}, {limits.hardware_upper[i]:.4f}] "
                              f"rad{hint}")


def _parse_robot(name: str, data: Any, source: str, base: Path) -> RobotConfig:
    from xcontrol.bus.keys import is_valid_name
    from xcontrol.drivers.mock import MockDriverConfig
    from xcontrol.errors import RobotModelError
    from xcontrol.nodes.driver import DriverNodeConfig
    from xcontrol.robots.profile import load_profile

    where = _where(source, f"robots.{name}")
    if not is_valid_name(name):
        raise ConfigError(f"{where}: {name!r} is not a valid robot name (letters, digits, '_', "
                          "'-', '.', starting with a letter or digit)")
    data = _mapping(data, where, "robot settings")
    _unknown(data, _ROBOT_KEYS, where)
    profile = data.get("profile", name)
    if not isinstance(profile, str) or not profile:
        raise ConfigError(f"{where}.profile: expected a profile name or file, got {profile!r}")
    if profile.endswith((".yaml", ".yml")):
        profile = _resolve(profile, base)
    try:
        prof = load_profile(profile)
    except RobotModelError as e:
        raise ConfigError(f"{where}.profile: {e}") from e
    if "driver" not in data:
        raise ConfigError(f"{where}: missing required key 'driver' (e.g. {{type: mock}})")
    driver = dict(_mapping(data["driver"], f"{where}.driver", "driver settings"))
    driver_config(driver, f"{where}.driver")
    mock = dict(_mapping(data.get("mock"), f"{where}.mock", "mock driver settings"))
    if "type" in mock:
        raise ConfigError(f"{where}.mock: has a 'type'; it is always the mock driver")
    mock_cfg = MockDriverConfig.from_dict(mock, where=f"{where}.mock")
    if mock_cfg.initial_q is not None:
        if len(mock_cfg.initial_q) != prof.limits.dof:
            raise ConfigError(f"{where}.mock.initial_q: {len(mock_cfg.initial_q)} values, robot "
                              f"{name} has {prof.limits.dof} joints "
                              f"({', '.join(prof.limits.names)})")
        _check_initial_q(mock_cfg.initial_q, prof.limits, f"{where}.mock.initial_q")
    else:
        mock["initial_q"] = [float(prof.home[j]) for j in prof.joint_names]
    mock["type"] = "mock"
    fields = {k: data[k] for k in ("host", "limits", "workspace", "state_rate_hz",
                                   "status_rate_hz", "applied_rate_hz") if k in data}
    node = _build(DriverNodeConfig, {**fields, "robot": name, "profile": profile,
                                     "driver": driver}, where)
    for key in ("command_timeout_s", "state_timeout_s"):
        value = getattr(node.host, key)
        if value > _MAX_TIMEOUT_S:
            raise ConfigError(f"{where}.host.{key}: {value} s is longer than {_MAX_TIMEOUT_S} s; "
                              f"timeouts are in seconds (it looks like milliseconds: {value} ms "
                              f"= {value / 1000:g} s)")
    try:
        node.limits.apply(prof.limits)
    except ConfigError as e:
        raise _prefixed(e, where) from e
    restart = _build(RestartPolicy, data.get("restart"), f"{where}.restart")
    return RobotConfig(name=name, profile=profile, driver=driver, mock=mock, node=node,
                       restart=restart)


# ----------------------------------------------------------------------------------- nodes
def _node_classes() -> dict[str, type]:
    from xcontrol.nodes.capture import CaptureConfig
    from xcontrol.nodes.policy import PolicyNodeConfig
    from xcontrol.nodes.retarget import RetargetConfig

    return {"capture": CaptureConfig, "retarget": RetargetConfig, "policy": PolicyNodeConfig}


#: Path fields of each node type, resolved against the config's folder.
_PATH_FIELDS: dict[str, tuple[str, ...]] = {
    "capture": ("video_path", "motion_path"),
    "retarget": ("checkpoint",),
    "policy": ("checkpoint", "policy", "sequence"),
}


def _parse_node(name: str, data: Any, source: str, base: Path,
                alignment: AlignmentConfig, profiles: dict[str, str],
                velocities: dict[str, tuple[float, ...]]) -> NodeSpec:
    from xcontrol.bus.keys import is_valid_name

    where = _where(source, f"nodes.{name}")
    if not is_valid_name(name):
        raise ConfigError(f"{where}: {name!r} is not a valid node name (letters, digits, '_', "
                          "'-', '.', starting with a letter or digit)")
    if name.startswith(DRIVER_PREFIX):
        raise ConfigError(f"{where}: names starting with {DRIVER_PREFIX!r} are the driver nodes'")
    data = dict(_mapping(data, where, "node settings"))
    kind = data.pop("type", None)
    if kind not in NODE_TYPES:
        raise ConfigError(f"{where}.type: {kind!r} is not a node type; valid: "
                          f"{', '.join(NODE_TYPES)}")
    restart = _build(RestartPolicy, data.pop("restart", None), f"{where}.restart")
    for key in _INJECTED:
        if key in data:
            raise ConfigError(f"{where}.{key}: set by the runtime (the node's name is its key; "
                              "frames come from the top-level alignment section, profiles "
                              "and velocity limits from the robots section)")
    for key in _PATH_FIELDS[kind]:
        if key in data:
            data[key] = _resolve(data[key], base)
    cls = _node_classes()[kind]
    cfg = _build(cls, {**data, "node_name": name}, where)
    if kind in ("retarget", "policy"):
        cfg = dataclasses.replace(cfg, alignment=alignment, profiles=dict(profiles))
    if kind == "retarget":
        cfg = dataclasses.replace(cfg, velocity_limits={r: v for r, v in velocities.items()
                                                        if r in cfg.targets})
    return NodeSpec(name=name, kind=kind, config=cfg, restart=restart)


# ----------------------------------------------------------------------------------- parsing
def parse_config(data: Any, source: str = "<python>", base_dir: str | Path | None = None
                 ) -> RuntimeConfig:
    """Stage 1: build a :class:`RuntimeConfig` from a parsed YAML mapping.

    Args:
        data: The mapping.
        source: Where it came from (the file), prefixed to every error.
        base_dir: Folder relative paths are resolved against (default: the current folder).

    Raises:
        ConfigError: An unknown or missing key, a wrong type, unit or range, a missing file, a
            limit above the hardware's, or a driver section its type rejects; the message names
            the file and the key.
    """
    from xcontrol.bus.session import BusConfig

    base = Path(base_dir) if base_dir is not None else Path.cwd()
    top = _mapping(data, source, "sections")
    _unknown(top, _TOP_KEYS, source)
    name = top.get("name", Path(source).stem)
    if not isinstance(name, str):
        raise ConfigError(f"{_where(source, 'name')}: expected a string, got {name!r}")
    bus = BusConfig.from_mapping(top.get("bus"), source=source)
    supervisor = _build(SupervisorConfig, top.get("supervisor"), _where(source, "supervisor"))
    remote = _build(RemoteConfig, top.get("remote"), _where(source, "remote"))
    raw_align = _mapping(top.get("alignment"), _where(source, "alignment"), "alignment settings")
    if "files" in raw_align and isinstance(raw_align["files"], (list, tuple)):
        raw_align = {**raw_align, "files": [_resolve(f, base) for f in raw_align["files"]]}
    alignment = AlignmentConfig.from_mapping(raw_align or None, _where(source, "alignment"))
    raw_robots = _mapping(top.get("robots"), _where(source, "robots"), "robots")
    if not raw_robots and not remote.robots:
        raise ConfigError(f"{_where(source, 'robots')}: no robots (add at least one under "
                          "robots:, or list remote.robots)")
    robots = {str(n): _parse_robot(str(n), d, source, base) for n, d in raw_robots.items()}
    raw_nodes = _mapping(top.get("nodes"), _where(source, "nodes"), "nodes")
    profiles = {n: r.profile for n, r in robots.items()}
    # The velocity limits each driver host enforces, for the retarget node's step bound.
    from xcontrol.robots.profile import load_profile

    velocities = {n: tuple(float(v) for v in r.node.limits.apply(load_profile(r.profile).limits)
                           .velocity) for n, r in robots.items()}
    nodes = {str(n): _parse_node(str(n), d, source, base, alignment, profiles, velocities)
             for n, d in raw_nodes.items()}
    return RuntimeConfig(source=source, name=name, bus=bus, supervisor=supervisor,
                         alignment=alignment, robots=robots, nodes=nodes, remote=remote)


def _wiring(cfg: RuntimeConfig) -> list[str]:
    """Stage 2a: every input has a producer, names exist, one producer per target."""
    src = cfg.source
    errors: list[str] = []
    local = set(cfg.robots)
    driven = local | set(cfg.remote.robots)
    for r in cfg.remote.robots:
        if r in local:
            errors.append(f"{src}: remote.robots: {r!r} also has a driver here under robots:")
    for r in cfg.remote.targets:
        if r not in local:
            errors.append(f"{src}: remote.targets: {r!r} is not a robot of this config "
                          f"(robots: {', '.join(sorted(local)) or 'none'})")
    poses: dict[str, str] = {}
    for spec in cfg.nodes.values():
        if spec.kind == "capture":
            pose = spec.config.name
            if pose in poses:
                errors.append(f"{src}: nodes.{spec.name}.name: capture source {pose!r} is also "
                              f"published by node {poses[pose]!r}")
            poses[pose] = spec.name
    producers: dict[str, list[str]] = {r: [] for r in driven}
    robots_list = ", ".join(sorted(driven)) or "none"
    for spec in cfg.nodes.values():
        c = spec.config
        at = f"{src}: nodes.{spec.name}"
        if spec.kind == "retarget":
            if c.human is not None and c.human not in poses and c.human not in cfg.remote.sources:
                errors.append(f"{at}.human: no capture node publishes source {c.human!r} "
                              f"(capture sources: {', '.join(sorted(poses)) or 'none'}; list it "
                              "under remote.sources if it runs elsewhere)")
            if c.robot is not None and c.robot not in driven:
                errors.append(f"{at}.robot: no driver publishes the state of {c.robot!r} "
                              f"(robots: {robots_list}; list it under remote.robots if it runs "
                              "elsewhere)")
            for t in c.targets:
                if t not in driven:
                    errors.append(f"{at}.targets: {t!r} is not a robot of this deployment "
                                  f"(robots: {robots_list})")
                else:
                    producers[t].append(spec.name)
        elif spec.kind == "policy":
            if c.robot not in driven:
                errors.append(f"{at}.robot: {c.robot!r} is not a robot of this deployment "
                              f"(robots: {robots_list})")
            else:
                producers[c.robot].append(spec.name)
    for robot, who in producers.items():
        if len(who) > 1:
            errors.append(f"{src}: robots.{robot}: its targets would come from several nodes "
                          f"({', '.join(who)}); a robot follows one producer")
        if robot in local and not who and robot not in cfg.remote.targets:
            errors.append(f"{src}: robots.{robot}: nothing produces its targets (no retarget "
                          "target or policy robot); add a node, or list it under remote.targets "
                          "if they come from elsewhere")
        if robot in local and who and robot in cfg.remote.targets:
            errors.append(f"{src}: remote.targets: {robot!r} already gets targets from "
                          f"{', '.join(who)} here")
    for spec in cfg.nodes.values():
        if spec.name in {f"{DRIVER_PREFIX}{r}" for r in local}:
            errors.append(f"{src}: nodes.{spec.name}: the name of a driver node")
    for i, edge in enumerate(cfg.alignment.frames):
        for key, frame in (("from", edge.from_frame), ("to", edge.to_frame)):
            if "/" not in frame:
                continue
            robot, _, suffix = frame.partition("/")
            at = f"{src}: alignment.frames[{i}].{key}"
            if robot not in driven:
                errors.append(f"{at}: frame {frame!r} names robot {robot!r}, which is not in "
                              f"this deployment (robots: {robots_list})")
            elif suffix not in ROBOT_FRAMES:
                errors.append(f"{at}: frame {frame!r}: robot frames are "
                              f"{', '.join(f'{robot}/{s}' for s in ROBOT_FRAMES)}")
    return errors


def _resources(cfg: RuntimeConfig, mock: bool) -> list[str]:
    """Stage 2b: driver backends, checkpoints and goal sequences."""
    src = cfg.source
    errors: list[str] = []
    for robot in cfg.robots.values():
        at = f"{src}: robots.{robot.name}.driver"
        try:
            driver_config(robot.driver, at)
            if not mock:
                # Build the driver (never connected here: no network, no bus) so that what
                # only the driver can check against the robot's joints is checked now.
                from xcontrol.control.driver import make_driver
                from xcontrol.robots.profile import load_profile

                limits = robot.node.limits.apply(load_profile(robot.profile).limits)
                make_driver(robot.driver, limits=limits, where=at)
        except XControlError as e:
            errors.append(str(_prefixed(e, at)))
    for spec in cfg.nodes.values():
        at = f"{src}: nodes.{spec.name}"
        try:
            if spec.kind == "retarget":
                _check_retarget(spec.config, cfg, at)
            elif spec.kind == "policy":
                _check_policy(spec.config, cfg, at)
        except (XControlError, OSError) as e:
            errors.append(str(_prefixed(e, at)))
    return errors


def _checkpoint_error(e: Exception, at: str, key: str, given: Any) -> ConfigError:
    command = "xcontrol train-policy" if key == "policy" else "xcontrol train"
    hint = "" if given is not None else (f" ({key} omitted: the shipped default; train one "
                                         f"with {command}, or set {key}:)")
    return ConfigError(f"{at}.{key}: {e}{hint}")


def _check_retarget(c: Any, cfg: RuntimeConfig, at: str) -> None:
    from xcontrol.errors import CheckpointError
    from xcontrol.model.checkpoint import load_checkpoint
    from xcontrol.retarget.latent import default_checkpoint
    from xcontrol.robots.catalog import load_robot

    path = Path(c.checkpoint) if c.checkpoint is not None else default_checkpoint()
    need = tuple(c.targets) + ((c.robot,) if c.robot is not None else ())
    models = {n: load_robot(_profile_of(n, cfg)) for n in need}
    try:
        load_checkpoint(path, kind="latent", require_robots=tuple(m.name for m in
                                                                  models.values()))
    except CheckpointError as e:
        raise _checkpoint_error(e, at, "checkpoint", c.checkpoint) from e
    for robot, segs in c.segments.items():
        have = models[robot].segment_names
        missing = [s for s in segs if s not in have]
        if missing:
            raise ConfigError(f"{at}.segments.{robot}: robot {robot} has no segment(s) "
                              f"{', '.join(missing)}; it has {', '.join(have)}")


def _profile_of(robot: str, cfg: RuntimeConfig) -> str:
    return cfg.robots[robot].profile if robot in cfg.robots else robot


def _check_policy(c: Any, cfg: RuntimeConfig, at: str) -> None:
    from xcontrol.errors import CheckpointError, GoalError
    from xcontrol.model.checkpoint import load_checkpoint
    from xcontrol.nodes.policy import build_runners
    from xcontrol.policy.goals import load_goal_sequence, validate_sequence
    from xcontrol.policy.runner import load_policy
    from xcontrol.retarget.latent import default_checkpoint
    from xcontrol.robots.catalog import load_robot

    latent = Path(c.checkpoint) if c.checkpoint is not None else default_checkpoint()
    try:
        model, _ = load_checkpoint(latent, kind="latent",
                                   require_robots=(load_robot(_profile_of(c.robot, cfg)).name,))
    except CheckpointError as e:
        raise _checkpoint_error(e, at, "checkpoint", c.checkpoint) from e
    try:
        policy = load_policy(c.policy)
    except CheckpointError as e:
        raise _checkpoint_error(e, at, "policy", c.policy) from e
    runners = build_runners(c, loaded=(model, policy))
    if c.sequence is not None:
        try:
            seq = load_goal_sequence(c.sequence)
            first = next(iter(runners.values()))
            validate_sequence(seq, runners, first.robot.home, robot=c.robot)
        except GoalError as e:
            raise ConfigError(f"{at}.sequence: {e}") from e


def check_config(cfg: RuntimeConfig, *, mock: bool = False, resources: bool = True) -> None:
    """Stage 2: the wiring and (with ``resources``) the driver backends, checkpoints and goal
    sequences, reporting every problem at once.

    Args:
        cfg: A parsed config.
        mock: Check as ``xcontrol up --mock`` runs (every driver is the mock).
        resources: Also load checkpoints and check backends (the wiring alone otherwise).

    Raises:
        ConfigError: One line per problem, each naming the file and the key.
    """
    errors = _wiring(cfg)
    if resources and not errors:
        errors += _resources(cfg, mock)
    if errors:
        raise ConfigError("\n".join(errors) if len(errors) == 1 else
                          f"{len(errors)} problems:\n" + "\n".join(f"  {e}" for e in errors))


def load_config(path: str | Path, *, mock: bool = False, checkpoint: str | Path | None = None,
                policy: str | Path | None = None, resources: bool = True) -> RuntimeConfig:
    """Load, validate and wire-check a deployment config file.

    Args:
        path: The YAML file.
        mock: Validate as ``--mock`` runs (every driver is the mock).
        checkpoint: Latent checkpoint for every retarget and policy node (overrides the file).
        policy: Policy checkpoint for every policy node (overrides the file).
        resources: Load checkpoints and check driver backends too.

    Returns:
        The config, ready for :func:`xcontrol.runtime.supervisor.up`.

    Raises:
        ConfigError: Any problem, naming the file and the key.
    """
    path = Path(path)
    cfg = parse_config(load_yaml(path), str(path), path.parent)
    if checkpoint is not None or policy is not None:
        cfg = cfg.with_checkpoints(checkpoint, policy)
    check_config(cfg, mock=mock, resources=resources)
    return cfg
