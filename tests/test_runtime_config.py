"""The deployment config: every shipped config validates (``--mock`` semantics), and bad configs
are refused before anything starts with an error naming the file and the key."""

from __future__ import annotations

import copy
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from tiny_models import tiny_models

from xcontrol.bus.session import BusConfig
from xcontrol.errors import ConfigError
from xcontrol.nodes.driver import LimitsConfig
from xcontrol.robots.profile import load_profile
from xcontrol.runtime.config import (
    check_config,
    driver_config,
    load_config,
    node_bus,
    parse_config,
)

REPO = Path(__file__).resolve().parents[1]
CONFIGS = sorted(p for p in (REPO / "configs").glob("*.yaml"))
SRC = "test.yaml"


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return tiny_models(tmp_path_factory.getbasetemp())


def demo_dict() -> dict:
    return yaml.safe_load((REPO / "configs" / "demo.yaml").read_text())


def parse(data: dict, base: Path = REPO / "configs"):
    return parse_config(data, SRC, base)


# ------------------------------------------------------------------ the shipped configs
def test_the_four_use_case_configs_are_shipped():
    names = {p.stem for p in CONFIGS}
    assert {"demo", "tiago_teleop", "kinova_to_tiago", "kinova_pick_place"} <= names


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_every_config_loads_and_validates_with_mock_drivers(path, tiny):
    cfg = load_config(path, mock=True, checkpoint=tiny.latent, policy=tiny.policy)
    specs = cfg.node_specs(mock=True)
    drivers = [s for s in specs if s.kind == "driver"]
    assert [s.name for s in drivers] == [f"driver_{r}" for r in cfg.robots]
    assert all(s.config.driver["type"] == "mock" for s in drivers)
    # The mock starts at the profile's home pose unless the config says otherwise.
    for s in drivers:
        prof = load_profile(cfg.robots[s.config.robot].profile)
        assert s.config.driver["initial_q"] == [prof.home[j] for j in prof.joint_names]
    # Drivers start first, so robots hold before anything commands them.
    assert specs[: len(drivers)] == drivers
    for spec in specs:
        if spec.kind in ("retarget", "policy"):
            assert spec.config.checkpoint == tiny.latent


@pytest.mark.parametrize("path", CONFIGS, ids=lambda p: p.name)
def test_the_shipped_configs_validate_without_mock(path, tiny):
    """Every backend is registered: a hardware config is checked completely (each driver is
    built, never connected) without --mock."""
    cfg = load_config(path, checkpoint=tiny.latent, policy=tiny.policy)
    assert cfg.robots


def test_a_driver_section_is_checked_against_the_robots_joints(tmp_path, tiny):
    data = demo_dict()
    data["robots"]["kinova_gen3"]["driver"] = {
        "type": "cia402", "interface": "virtual", "channel": "x",
        "joints": [{"name": "joint_1", "node_id": 1, "counts_per_rad": 1000.0}]}
    path = tmp_path / "cfg.yaml"
    path.write_text(yaml.safe_dump(data))
    with pytest.raises(ConfigError) as e:
        load_config(path, checkpoint=tiny.latent, policy=tiny.policy)
    assert "robots.kinova_gen3.driver" in str(e.value) and "joint" in str(e.value)


def test_the_real_driver_sections_are_validated_by_their_config_classes():
    from xcontrol.control.driver import driver_class

    cfg = parse(demo_dict())
    tiago = driver_config(cfg.robots["tiago_dual"].driver, "x")
    kinova = driver_config(cfg.robots["kinova_gen3"].driver, "x")
    assert isinstance(tiago, driver_class("tiago_ros2").config_class)
    assert tiago.connect == ("tcp/10.68.0.1:7447",)
    assert isinstance(kinova, driver_class("kinova_gen3").config_class)
    assert (kinova.ip, kinova.tcp_port, kinova.udp_port) == ("192.168.1.10", 10000, 10001)


def test_an_omitted_checkpoint_means_the_shipped_default(tiny, tmp_path):
    cfg = parse(demo_dict())
    assert cfg.nodes["retarget"].config.checkpoint is None
    data = demo_dict()
    data["nodes"]["retarget"]["checkpoint"] = str(tmp_path / "missing.pt")
    with pytest.raises(ConfigError, match=r"test\.yaml: nodes\.retarget\.checkpoint: checkpoint "
                                          r".*missing\.pt: file not found"):
        check_config(parse(data), mock=True)


def test_with_checkpoints_and_with_nodes_override_from_python(tiny):
    cfg = parse(yaml.safe_load((REPO / "configs" / "kinova_pick_place.yaml").read_text()))
    cfg2 = cfg.with_checkpoints(tiny.latent, tiny.policy).with_nodes(
        pick_place={"tolerance_m": 0.5})
    node = cfg2.nodes["pick_place"].config
    assert (node.checkpoint, node.policy, node.tolerance_m) == (tiny.latent, tiny.policy, 0.5)
    assert cfg.nodes["pick_place"].config.checkpoint is None   # the original is unchanged
    check_config(cfg2, mock=True)
    with pytest.raises(ConfigError, match="no node 'nope'"):
        cfg.with_nodes(nope={"tolerance_m": 0.5})
    with pytest.raises(ConfigError, match="tolerance_m: must be in"):
        cfg.with_nodes(pick_place={"tolerance_m": -1.0})


def test_relative_paths_are_relative_to_the_config_file(tiny):
    cfg = load_config(REPO / "configs" / "kinova_pick_place.yaml", mock=True,
                      checkpoint=tiny.latent, policy=tiny.policy)
    seq = cfg.nodes["pick_place"].config.sequence
    assert Path(seq) == REPO / "configs" / "goals" / "pick_place_kinova.yaml"


def test_mirroring_config_aligns_the_kinova_base_to_the_tiago_right_shoulder():
    cfg = parse(yaml.safe_load((REPO / "configs" / "kinova_to_tiago.yaml").read_text()))
    (edge,) = cfg.alignment.frames
    assert (edge.from_frame, edge.to_frame) == ("kinova_gen3/base", "tiago_dual/shoulder_RA")
    assert edge.rpy == pytest.approx((0.0, math.pi / 2, 0.0))
    node = cfg.nodes["mirror"].config
    assert node.robot == "kinova_gen3" and node.alignment == cfg.alignment
    assert node.segments == {"tiago_dual": ("RA",)}


def test_node_configs_get_the_robots_profiles(tiny):
    data = demo_dict()
    data["robots"]["arm"] = data["robots"].pop("kinova_gen3")
    data["robots"]["arm"]["profile"] = "kinova_gen3"
    targets = data["nodes"]["retarget"]["targets"]
    data["nodes"]["retarget"]["targets"] = ["arm" if t == "kinova_gen3" else t for t in targets]
    data["nodes"]["retarget"]["checkpoint"] = str(tiny.latent)
    cfg = parse(data)
    assert cfg.nodes["retarget"].config.profiles["arm"] == "kinova_gen3"
    check_config(cfg, mock=True)
    data["nodes"]["retarget"]["profiles"] = {"arm": "g1"}
    with pytest.raises(ConfigError, match=r"test\.yaml: nodes\.retarget\.profiles: set by the "
                                          r"runtime"):
        parse(data)


# ------------------------------------------------------------------ bad configs
def _set(data: dict, path: str, value) -> dict:
    out = copy.deepcopy(data)
    keys = path.split(".")
    node = out
    for k in keys[:-1]:
        node = node.setdefault(k, {})
    node[keys[-1]] = value
    return out


def _drop(data: dict, path: str) -> dict:
    out = copy.deepcopy(data)
    keys = path.split(".")
    node = out
    for k in keys[:-1]:
        node = node[k]
    del node[keys[-1]]
    return out


D = demo_dict()
TIAGO = "robots.tiago_dual"

BAD = [
    ("unknown top-level key", _set(D, "robotz", {}), r"test\.yaml: unknown key\(s\) 'robotz'"),
    ("unknown robot key", _set(D, f"{TIAGO}.speed", 1.0),
     r"test\.yaml: robots\.tiago_dual: unknown key\(s\) 'speed'"),
    ("wrong type", _set(D, f"{TIAGO}.host.rate_hz", "fast"),
     r"test\.yaml: robots\.tiago_dual\.host\.rate_hz: expected a number, got 'fast'"),
    ("rate out of range", _set(D, f"{TIAGO}.host.rate_hz", 5000),
     r"test\.yaml: robots\.tiago_dual(\.host)?: host\.rate_hz must be in \[100, 1000\]"),
    ("timeout in ms", _set(D, f"{TIAGO}.host.command_timeout_s", 100),
     r"test\.yaml: robots\.tiago_dual\.host\.command_timeout_s: 100\.0 s .*looks like "
     r"milliseconds"),
    ("initial pose in degrees", _set(D, f"{TIAGO}.mock.initial_q", [45.0] * 14),
     r"test\.yaml: robots\.tiago_dual\.mock\.initial_q\[0\]: 45\.0 for arm_left_1_joint is "
     r"outside its hardware range .* looks like degrees"),
    ("initial pose wrong length", _set(D, f"{TIAGO}.mock.initial_q", [0.0] * 7),
     r"robots\.tiago_dual\.mock\.initial_q: 7 values, robot tiago_dual has 14 joints"),
    ("velocity scale above hardware", _set(D, f"{TIAGO}.limits.velocity_scale", 1.5),
     r"test\.yaml: robots\.tiago_dual\.limits(\.|: limits\.)velocity_scale: 1\.5 would raise "
     r"the limits "
     r"above the robot's hardware limits"),
    ("joint velocity above hardware", _set(D, f"{TIAGO}.limits.velocity",
                                           {"arm_right_1_joint": 3.0}),
     r"robots\.tiago_dual\.limits\.velocity\.arm_right_1_joint: 3\.0 is above the robot's "
     r"hardware velocity limit 1\.95"),
    ("joint velocity in deg/s", _set(D, f"{TIAGO}.limits.velocity",
                                     {"arm_right_1_joint": 90.0}),
     r"limits\.velocity\.arm_right_1_joint: 90\.0 .* looks like deg/s"),
    ("joint range in degrees", _set(D, f"{TIAGO}.limits.position",
                                    {"arm_right_4_joint": [-20.0, 120.0]}),
     r"robots\.tiago_dual\.limits\.position\.arm_right_4_joint: lower -20\.0 is outside the "
     r"robot's range .* looks like degrees"),
    ("unknown joint", _set(D, f"{TIAGO}.limits.position", {"elbow": [0.0, 1.0]}),
     r"robots\.tiago_dual\.limits\.position\.elbow: unknown joint"),
    ("unknown driver type", _set(D, f"{TIAGO}.driver", {"type": "ur5e"}),
     # (other tests may register extra types in this process: match the shipped ones in order)
     r"test\.yaml: robots\.tiago_dual\.driver\.type: unknown driver type 'ur5e'; known types: "
     r"(\w+, )*cia402, (\w+, )*kinova_gen3, (\w+, )*mock, (\w+, )*tiago_ros2"),
    ("missing driver", _drop(D, f"{TIAGO}.driver"),
     r"test\.yaml: robots\.tiago_dual: missing required key 'driver'"),
    ("bad kinova ip", _set(D, "robots.kinova_gen3.driver.ip", "192.168.1.300"),
     r"robots\.kinova_gen3\.driver: kinova_gen3\.ip: '192\.168\.1\.300' is not an IPv4 address"),
    ("kinova watchdog in seconds", _set(D, "robots.kinova_gen3.driver."
                                        "connection_inactivity_timeout_ms", 2),
     r"connection_inactivity_timeout_ms: .* looks like seconds"),
    ("tiago without endpoint", _set(D, f"{TIAGO}.driver", {"type": "tiago_ros2"}),
     r"robots\.tiago_dual\.driver: missing key\(s\) connect"),
    ("tiago bad namespace", _set(D, f"{TIAGO}.driver.namespace", "tiago"),
     r"robots\.tiago_dual\.driver: tiago_ros2\.namespace: 'tiago' is not a ROS namespace"),
    ("unknown profile", _set(D, f"{TIAGO}.profile", "tiago_triple"),
     r"test\.yaml: robots\.tiago_dual\.profile: .*tiago_triple"),
    ("bad robot name", _set(_drop(D, TIAGO), "robots.tiago dual", {"driver": {"type": "mock"}}),
     r"test\.yaml: robots\.tiago dual: 'tiago dual' is not a valid robot name"),
    ("unknown node type", _set(D, "nodes.retarget.type", "infer"),
     r"test\.yaml: nodes\.retarget\.type: 'infer' is not a node type; valid: capture, "
     r"retarget, policy"),
    ("node sets its name", _set(D, "nodes.retarget.node_name", "x"),
     r"test\.yaml: nodes\.retarget\.node_name: set by the runtime"),
    ("unknown node key", _set(D, "nodes.retarget.model", "big"),
     r"test\.yaml: nodes\.retarget: unknown key\(s\) '?model'?"),
    ("two inputs", _set(D, "nodes.retarget.robot", "kinova_gen3"),
     r"test\.yaml: nodes\.retarget: give exactly one input"),
    ("capture rate negative", _set(D, "nodes.operator.rate_hz", -30),
     r"test\.yaml: nodes\.operator(\.|: )(capture\.)?rate_hz: must be a finite number > 0"),
    ("missing video", _set(D, "nodes.operator", {"type": "capture", "source": "video",
                                                 "video_path": "nowhere.avi"}),
     r"test\.yaml: nodes\.operator(\.|: )(capture\.)?video_path: no such file .*nowhere\.avi"),
    ("missing goal sequence", _set(D, "nodes.pick", {"type": "policy", "robot": "kinova_gen3",
                                                     "sequence": "goals/none.yaml"}),
     r"test\.yaml: nodes\.pick(\.|: )sequence: goal sequence file not found: "
     r".*goals/none\.yaml"),
    ("missing calibration file", _set(D, "alignment", {"files": ["cal/missing.yaml"]}),
     r"test\.yaml: alignment\.files\[0\]: calibration file not found: .*cal/missing\.yaml"),
    ("alignment in degrees", _set(D, "alignment", {"frames": [
        {"from": "kinova_gen3/base", "to": "tiago_dual/shoulder_RA", "rpy": [0, 90, 0]}]}),
     r"test\.yaml: alignment\.frames\[0\]\.rpy\[1\]: 90\.0 rad is beyond 2 pi; .* looks like "
     r"degrees"),
    ("alignment unknown key", _set(D, "alignment", {"frames": [
        {"from": "a", "to": "b", "rotation": [0, 0, 0]}]}),
     r"test\.yaml: alignment\.frames\[0\]: unknown key\(s\) 'rotation'"),
    ("bus endpoint", _set(D, "bus.listen", ["tcp/127.0.0.1:99999"]),
     r"test\.yaml: bus\.listen\[0\]: .* port 99999"),
    ("restart policy", _set(D, "nodes.retarget.restart", {"policy": "sometimes"}),
     r"test\.yaml: nodes\.retarget\.restart\.policy: 'sometimes' is not one of 'never', "
     r"'on-failure', 'always'"),
]


@pytest.mark.parametrize("data, pattern", [(d, p) for _, d, p in BAD],
                         ids=[name for name, _, _ in BAD])
def test_bad_configs_name_the_file_and_key(data, pattern):
    with pytest.raises(ConfigError, match=pattern):
        parse(data)


WIRING = [
    ("pose without producer", _set(D, "nodes.retarget.human", "webcam"),
     r"test\.yaml: nodes\.retarget\.human: no capture node publishes source 'webcam' \(capture "
     r"sources: operator"),
    ("target not a robot", _set(D, "nodes.retarget.targets", ["tiago_dual", "g1"]),
     r"test\.yaml: nodes\.retarget\.targets: 'g1' is not a robot of this deployment"),
    ("robot without producer", _set(D, "nodes.retarget.targets", ["tiago_dual"]),
     r"test\.yaml: robots\.kinova_gen3: nothing produces its targets"),
    ("two producers", _set(D, "nodes.pick", {"type": "policy", "robot": "kinova_gen3"}),
     r"test\.yaml: robots\.kinova_gen3: its targets would come from several nodes "
     r"\(retarget, pick\)"),
    ("mirror source without driver", _set(_set(D, "nodes.retarget.robot", "panda"),
                                          "nodes.retarget.human", None),
     r"test\.yaml: nodes\.retarget\.robot: no driver publishes the state of 'panda'"),
    ("frame of an unknown robot", _set(D, "alignment", {"frames": [
        {"from": "panda/base", "to": "tiago_dual/shoulder_RA"}]}),
     r"test\.yaml: alignment\.frames\[0\]\.from: frame 'panda/base' names robot 'panda'"),
    ("unknown robot frame", _set(D, "alignment", {"frames": [
        {"from": "kinova_gen3/tool", "to": "world"}]}),
     r"alignment\.frames\[0\]\.from: frame 'kinova_gen3/tool': robot frames are "
     r"kinova_gen3/base, kinova_gen3/body"),
    ("remote target not here", _set(D, "remote", {"targets": ["g1"]}),
     r"test\.yaml: remote\.targets: 'g1' is not a robot of this config"),
    ("duplicate capture source", _set(D, "nodes.camera", {"type": "capture",
                                                          "source": "synthetic"}),
     r"test\.yaml: nodes\.camera\.name: capture source 'operator' is also published by node "
     r"'operator'"),
]


@pytest.mark.parametrize("data, pattern", [(d, p) for _, d, p in WIRING],
                         ids=[name for name, _, _ in WIRING])
def test_wiring_errors_name_the_file_and_key(data, pattern):
    cfg = parse(data)
    with pytest.raises(ConfigError, match=pattern):
        check_config(cfg, mock=True, resources=False)


def test_every_wiring_problem_is_reported_at_once():
    data = _set(_set(D, "nodes.retarget.human", "webcam"), "nodes.retarget.targets",
                ["tiago_dual"])
    with pytest.raises(ConfigError) as e:
        check_config(parse(data), mock=True, resources=False)
    text = str(e.value)
    assert text.startswith("2 problems:")
    assert "nodes.retarget.human" in text and "robots.kinova_gen3: nothing produces" in text


def test_a_checkpoint_without_the_target_robot_is_refused(tiny):
    data = _set(D, "robots.g1", {"driver": {"type": "mock"}})
    data = _set(data, "nodes.retarget.targets", ["tiago_dual", "kinova_gen3", "g1"])
    data = _set(data, "nodes.retarget.checkpoint", str(tiny.latent))
    with pytest.raises(ConfigError, match=r"test\.yaml: nodes\.retarget\.checkpoint: checkpoint "
                                          r".* lacks robot\(s\) g1"):
        check_config(parse(data), mock=True)


def test_an_unreachable_goal_sequence_is_refused_before_start(tiny, tmp_path):
    seq = tmp_path / "far.yaml"
    seq.write_text("steps:\n  - {reach: [3.0, 0.0, 0.4], horizon: 2.0}\n")
    data = yaml.safe_load((REPO / "configs" / "kinova_pick_place.yaml").read_text())
    data["nodes"]["pick_place"]["sequence"] = str(seq)
    cfg = parse(data).with_checkpoints(tiny.latent, tiny.policy)
    with pytest.raises(ConfigError, match=r"test\.yaml: nodes\.pick_place\.sequence: .*steps\[0\]"
                                          r".*unreachable"):
        check_config(cfg, mock=True)


def test_a_policy_on_another_latent_space_is_refused(tiny, tmp_path):
    from xcontrol.training.config import BatchConfig, EvalConfig, ModelConfig, TrainConfig
    from xcontrol.training.latent import train_latent
    from xcontrol.training.progress import Progress

    other = tmp_path / "other.pt"
    train_latent(TrainConfig(robots=("kinova_gen3",), steps=1, checkpoint_every=1,
                             batch=BatchConfig(human=16, robot=16, triplets=32, temporal=8),
                             model=ModelConfig(hidden=16, layers=2),
                             eval=EvalConfig(every=1, poses=8)), other,
                 progress=Progress(1, stream=_Null()))
    data = yaml.safe_load((REPO / "configs" / "kinova_pick_place.yaml").read_text())
    cfg = parse(data).with_checkpoints(other, tiny.policy)
    with pytest.raises(ConfigError, match=r"test\.yaml: nodes\.pick_place(\.policy)?: "
                                          r".*another latent space"):
        check_config(cfg, mock=True)


class _Null:
    def write(self, s):
        pass

    def flush(self):
        pass


# ------------------------------------------------------------------ pieces
def test_node_bus_joins_the_hub_and_listens_on_the_hubs_address():
    loop = node_bus(BusConfig(listen=("tcp/127.0.0.1:7450",)))
    assert loop.connect == ("tcp/127.0.0.1:7450",) and loop.listen == ("tcp/127.0.0.1:0",)
    other = node_bus(BusConfig(listen=("tcp/127.0.0.2:7460",), connect=("tcp/127.0.0.1:7450",)))
    assert other.listen == ("tcp/127.0.0.2:0",)
    assert other.connect == ("tcp/127.0.0.2:7460", "tcp/127.0.0.1:7450")
    client = node_bus(BusConfig(mode="client", connect=("tcp/10.0.0.1:7447",)))
    assert client.listen == () and client.connect == ("tcp/10.0.0.1:7447",)


LIMITS = load_profile("kinova_gen3").limits


@pytest.mark.parametrize("cfg, joint, field, expect", [
    (LimitsConfig(velocity_scale=0.5), "joint_1", "velocity", 0.5 * LIMITS.velocity[0]),
    (LimitsConfig(jerk_scale=0.25), "joint_3", "jerk", 0.25 * LIMITS.jerk[2]),
    (LimitsConfig(velocity={"joint_2": 0.3}), "joint_2", "velocity", 0.3),
    (LimitsConfig(velocity_scale=0.1, velocity={"joint_2": 0.9}), "joint_2", "velocity",
     0.1 * LIMITS.velocity[1]),
    (LimitsConfig(position={"joint_4": (-1.0, 1.0)}), "joint_4", "lower", -1.0),
    (LimitsConfig(position={"joint_4": (-1.0, 1.0)}), "joint_4", "upper", 1.0),
    (LimitsConfig(), "joint_6", "upper", LIMITS.upper[5]),
])
def test_limits_only_get_stricter(cfg, joint, field, expect):
    out = cfg.apply(LIMITS)
    i = LIMITS.names.index(joint)
    assert getattr(out, field)[i] == pytest.approx(expect)
    assert (out.hardware_upper == LIMITS.hardware_upper).all()
    for attr in ("velocity", "acceleration", "jerk"):
        assert (getattr(out, attr) <= getattr(LIMITS, attr) + 1e-12).all()
    assert (out.lower >= LIMITS.lower).all() and (out.upper <= LIMITS.upper).all()


@pytest.mark.parametrize("kwargs, pattern", [
    ({"velocity_scale": 0.0}, r"limits\.velocity_scale: must be a finite number > 0"),
    ({"acceleration_scale": 2.0}, r"limits\.acceleration_scale: 2\.0 would raise the limits"),
    ({"position": {"joint_4": (1.0, -1.0)}}, r"limits\.position\.joint_4: lower 1\.0 must be "
                                             r"below upper -1\.0"),
    ({"velocity": {"joint_1": -1.0}}, r"limits\.velocity\.joint_1: must be a finite number > 0"),
])
def test_limits_config_refuses_bad_values(kwargs, pattern):
    with pytest.raises(ConfigError, match=pattern):
        LimitsConfig(**kwargs)


@pytest.mark.parametrize("section, pattern", [
    ({"type": "kinova_gen3", "tcp_port": 10001}, r"tcp_port and udp_port are both 10001"),
    ({"type": "kinova_gen3", "servoing": "torque"}, r"servoing: 'torque' is not one of "
                                                    r"low_level, high_level"),
    ({"type": "kinova_gen3", "password": "admin"}, r"unknown key\(s\) password"),
    ({"type": "kinova_gen3", "password_env": "my password"}, r"not an environment variable"),
    ({"type": "tiago_ros2", "connect": ["tcp/0.0.0.0:7447"]}, r"must name the robot's address"),
    ({"type": "tiago_ros2", "connect": ["tcp/10.68.0.1:7447"], "arms": ["middle"]},
     r"arms: \['middle'\] must be distinct sides"),
    ({"type": "tiago_ros2", "connect": ["tcp/10.68.0.1:7447"], "controller": "arm_ctrl"},
     r"must be a ROS name containing '\{side\}'"),
    ({"type": "tiago_ros2", "connect": ["tcp/10.68.0.1:7447"], "point_time_s": 50},
     r"point_time_s: must be in \(0, 1\.0\] \[s\], got 50\.0 \(it looks like ms"),
])
def test_hardware_driver_configs_validate_their_fields(section, pattern):
    with pytest.raises(ConfigError, match=pattern):
        driver_config(section, "cfg.yaml: robots.r.driver")


def test_the_retarget_node_gets_each_targets_deployment_velocity_limits(tiny):
    """The step bound of temporal consistency is the one the driver host enforces: the
    profile's velocity limits made stricter by the robot's ``limits:``."""
    data = demo_dict()
    data["robots"]["tiago_dual"]["limits"] = {"velocity_scale": 0.5}
    cfg = parse(data)
    got = cfg.nodes["retarget"].config.velocity_limits
    tiago = load_profile("tiago_dual").limits.velocity
    kinova = load_profile("kinova_gen3").limits.velocity
    np.testing.assert_allclose(got["tiago_dual"], 0.5 * tiago)
    np.testing.assert_allclose(got["kinova_gen3"], kinova)
    data["nodes"]["retarget"]["velocity_limits"] = {"tiago_dual": [1.0] * 14}
    with pytest.raises(ConfigError, match="velocity_limits: set by the runtime"):
        parse(data)


@pytest.mark.parametrize("text, key", [
    ("name: x\nrobots:\n  kinova_gen3: {driver: {type: mock}}\n"
     "  kinova_gen3: {driver: {type: mock, lag_s: 0.5}}\n", "kinova_gen3"),
    ("name: x\nname: y\nrobots:\n  kinova_gen3: {driver: {type: mock}}\n", "name"),
    ("name: x\nrobots:\n  kinova_gen3:\n    driver: {type: mock, lag_s: 0.1, lag_s: 0.2}\n",
     "lag_s"),
])
def test_duplicate_keys_are_refused_naming_the_file_key_and_lines(tmp_path, text, key):
    """PyYAML keeps a repeated key's last value silently; xcontrol's loader refuses it."""
    path = tmp_path / "dup.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(path, mock=True)
    msg = str(e.value)
    assert str(path) in msg and f"duplicate key {key!r}" in msg and "first on line" in msg
