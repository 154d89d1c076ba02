"""Every Zenoh key expression xcontrol uses, built under one configurable namespace.

Nodes never write key strings themselves; they ask a :class:`Keys` for them, so the layout below
is the single source of truth (``<ns>`` is the namespace, ``xcontrol`` by default)::

    <ns>/human/<source>/pose        HumanPose from a capture source
    <ns>/latent/<source>            LatentPose computed from a source (human or robot)
    <ns>/robot/<robot>/state        JointState measured by the robot's driver
    <ns>/robot/<robot>/target       JointTarget for the robot's driver (latest value)
    <ns>/robot/<robot>/applied      AppliedCommand: what the driver actually sent
    <ns>/robot/<robot>/status       RobotStatus: state and counters
    <ns>/robot/<robot>/goal         Goal for the robot's policy node
    <ns>/robot/<robot>/goal_result  GoalResult reported by the policy node
    <ns>/robot/<robot>/gripper      GripperCommand
    <ns>/robot/<robot>/estop        EStop for one robot
    <ns>/estop                      EStop for every robot
    <ns>/node/<node>/stats          NodeStats
    <ns>/alive/<node>               liveliness token of a running node

Robot, source and node names are single key chunks: letters, digits, ``_``, ``-`` and ``.``,
starting with a letter or digit, at most 64 characters. Zenoh's special characters (``*``, ``$``,
``/``, ``?``, ``#``, ``@``) and spaces are rejected with a :class:`~xcontrol.errors.BusError`
naming the bad value.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from xcontrol.errors import BusError

DEFAULT_NAMESPACE = "xcontrol"

#: Per-robot topics, in the order of the layout above.
ROBOT_TOPICS: tuple[str, ...] = (
    "state", "target", "applied", "status", "goal", "goal_result", "gripper", "estop")

_MAX_NAME_LEN = 64
_NAME_RE = re.compile(rf"[A-Za-z0-9][A-Za-z0-9_.\-]{{0,{_MAX_NAME_LEN - 1}}}")
_RULE = ("letters, digits, '_', '-' and '.', starting with a letter or digit, "
         f"at most {_MAX_NAME_LEN} characters")
_CHAR_NAMES = {" ": "a space", "\t": "a tab", "\n": "a newline", "/": "'/'", "*": "'*'",
               "$": "'$'", "?": "'?'", "#": "'#'", "@": "'@'"}


def _describe_bad(value: str) -> str:
    if not value:
        return "it is empty"
    if len(value) > _MAX_NAME_LEN:
        return f"it has {len(value)} characters"
    if not re.match(r"[A-Za-z0-9]", value[0]):
        return f"it starts with {_CHAR_NAMES.get(value[0], repr(value[0]))}"
    for ch in value:
        if not re.fullmatch(r"[A-Za-z0-9_.\-]", ch):
            return f"it contains {_CHAR_NAMES.get(ch, repr(ch))}"
    return "it is not a valid key chunk"  # pragma: no cover - the regex and the scan agree


def is_valid_name(value: object) -> bool:
    """Whether ``value`` is a valid robot, source or node name (see :func:`validate_name`)."""
    return isinstance(value, str) and _NAME_RE.fullmatch(value) is not None


def validate_name(value: object, what: str = "name") -> str:
    """Check that ``value`` can be one key chunk (a robot, source or node name).

    Args:
        value: The candidate name.
        what: What the name is, for the error message (``"robot name"``, ``"node name"``).

    Returns:
        ``value`` unchanged.

    Raises:
        BusError: ``value`` is not a string, or is empty, too long, or contains a character
            outside letters, digits, ``_``, ``-`` and ``.``.
    """
    if not isinstance(value, str):
        raise BusError(f"{what} must be a string, got {type(value).__name__} {value!r}")
    if not _NAME_RE.fullmatch(value):
        raise BusError(f"{what} {value!r} is invalid: {_describe_bad(value)}; "
                       f"names use {_RULE}")
    return value


def validate_namespace(namespace: object) -> str:
    """Check a namespace: one or more valid names joined by ``/`` (``xcontrol``, ``lab2/xc``).

    Raises:
        BusError: ``namespace`` is empty, has an empty chunk (leading, trailing or doubled
            ``/``) or a chunk that :func:`validate_name` rejects.
    """
    if not isinstance(namespace, str) or not namespace:
        raise BusError(f"namespace must be a non-empty string, got {namespace!r}")
    for chunk in namespace.split("/"):
        if not chunk:
            raise BusError(f"namespace {namespace!r} is invalid: it has an empty chunk "
                           "(leading, trailing or doubled '/')")
        try:
            validate_name(chunk, "namespace chunk")
        except BusError as e:
            raise BusError(f"namespace {namespace!r} is invalid: {e}") from e
    return namespace


@dataclass(frozen=True)
class KeyInfo:
    """What a concrete key names, as returned by :meth:`Keys.parse`.

    Attributes:
        topic: ``"pose"``, ``"latent"``, ``"estop"``, ``"stats"``, ``"alive"`` or one of
            :data:`ROBOT_TOPICS`.
        name: The robot, source or node the key belongs to; ``""`` for the global e-stop.
    """

    topic: str
    name: str


class Keys:
    """Key expressions of one xcontrol deployment.

    Args:
        namespace: Prefix of every key, one or more ``/``-separated names.

    Example:
        >>> Keys().target("tiago_dual")
        'xcontrol/robot/tiago_dual/target'
    """

    def __init__(self, namespace: str = DEFAULT_NAMESPACE) -> None:
        self.namespace = validate_namespace(namespace)

    def __repr__(self) -> str:
        return f"Keys({self.namespace!r})"

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Keys) and other.namespace == self.namespace

    def __hash__(self) -> int:
        return hash(("Keys", self.namespace))

    # -- per-robot --------------------------------------------------------------------------

    def robot(self, robot: str, topic: str) -> str:
        """The key of ``topic`` (one of :data:`ROBOT_TOPICS`) for ``robot``.

        Raises:
            BusError: ``robot`` is not a valid name or ``topic`` is unknown.
        """
        if topic not in ROBOT_TOPICS:
            raise BusError(f"unknown robot topic {topic!r}; topics: {', '.join(ROBOT_TOPICS)}")
        return f"{self.namespace}/robot/{validate_name(robot, 'robot name')}/{topic}"

    def all_robots(self, topic: str) -> str:
        """A key expression matching ``topic`` of every robot, e.g. ``<ns>/robot/*/status``."""
        if topic not in ROBOT_TOPICS:
            raise BusError(f"unknown robot topic {topic!r}; topics: {', '.join(ROBOT_TOPICS)}")
        return f"{self.namespace}/robot/*/{topic}"

    def state(self, robot: str) -> str:
        """JointState measured by ``robot``'s driver."""
        return self.robot(robot, "state")

    def target(self, robot: str) -> str:
        """JointTarget for ``robot``'s driver."""
        return self.robot(robot, "target")

    def applied(self, robot: str) -> str:
        """AppliedCommand published by ``robot``'s driver."""
        return self.robot(robot, "applied")

    def status(self, robot: str) -> str:
        """RobotStatus published by ``robot``'s driver."""
        return self.robot(robot, "status")

    def goal(self, robot: str) -> str:
        """Goal for ``robot``'s policy node."""
        return self.robot(robot, "goal")

    def goal_result(self, robot: str) -> str:
        """GoalResult reported for ``robot``."""
        return self.robot(robot, "goal_result")

    def gripper(self, robot: str) -> str:
        """GripperCommand for ``robot``."""
        return self.robot(robot, "gripper")

    def estop(self, robot: str | None = None) -> str:
        """The global e-stop key, or ``robot``'s own e-stop key when ``robot`` is given."""
        if robot is None:
            return f"{self.namespace}/estop"
        return self.robot(robot, "estop")

    def estop_keys(self, robot: str) -> tuple[str, str]:
        """The two e-stop keys a driver of ``robot`` listens to: (global, per-robot)."""
        return self.estop(), self.estop(robot)

    # -- sources and nodes ------------------------------------------------------------------

    def human_pose(self, source: str) -> str:
        """HumanPose published by capture source ``source``."""
        return f"{self.namespace}/human/{validate_name(source, 'source name')}/pose"

    def all_human_poses(self) -> str:
        """A key expression matching every capture source's HumanPose."""
        return f"{self.namespace}/human/*/pose"

    def latent(self, source: str) -> str:
        """LatentPose computed from ``source`` (a capture source or a robot)."""
        return f"{self.namespace}/latent/{validate_name(source, 'source name')}"

    def node_stats(self, node: str) -> str:
        """NodeStats published by node ``node``."""
        return f"{self.namespace}/node/{validate_name(node, 'node name')}/stats"

    def all_node_stats(self) -> str:
        """A key expression matching every node's NodeStats."""
        return f"{self.namespace}/node/*/stats"

    def liveliness(self, node: str) -> str:
        """The liveliness token key of node ``node``."""
        return f"{self.namespace}/alive/{validate_name(node, 'node name')}"

    def all_liveliness(self) -> str:
        """A key expression matching every node's liveliness token."""
        return f"{self.namespace}/alive/*"

    def everything(self) -> str:
        """A key expression matching every key of this namespace."""
        return f"{self.namespace}/**"

    # -- parsing ----------------------------------------------------------------------------

    def parse(self, key: str) -> KeyInfo:
        """Say which topic and name a concrete key (a received sample's key) belongs to.

        Args:
            key: A key built by this class, e.g. ``"xcontrol/robot/tiago_dual/status"``.

        Returns:
            The topic and the robot, source or node name.

        Raises:
            BusError: ``key`` is outside this namespace or does not follow the layout.
        """
        prefix = self.namespace + "/"
        if not key.startswith(prefix):
            raise BusError(f"key {key!r} is outside namespace {self.namespace!r}")
        parts = key[len(prefix):].split("/")
        info: KeyInfo | None = None
        if parts == ["estop"]:
            info = KeyInfo("estop", "")
        elif len(parts) == 3 and parts[0] == "robot" and parts[2] in ROBOT_TOPICS:
            info = KeyInfo(parts[2], parts[1])
        elif len(parts) == 3 and parts[0] == "human" and parts[2] == "pose":
            info = KeyInfo("pose", parts[1])
        elif len(parts) == 3 and parts[0] == "node" and parts[2] == "stats":
            info = KeyInfo("stats", parts[1])
        elif len(parts) == 2 and parts[0] in ("latent", "alive"):
            info = KeyInfo(parts[0], parts[1])
        if info is None:
            raise BusError(f"key {key!r} does not follow the xcontrol key layout "
                           f"(see xcontrol.bus.keys)")
        if info.name:
            try:
                validate_name(info.name)
            except BusError as e:
                raise BusError(f"key {key!r}: {e}") from e
        return info
