"""The driver interface, config loading, the registry and the mock driver's simulated robot."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from xcontrol.drivers.mock import MockDriver, MockDriverConfig

from xcontrol.control.driver import (
    Driver,
    DriverConfig,
    config_from_dict,
    driver_class,
    make_driver,
    register_driver,
    registered_drivers,
    requires_connected,
)
from xcontrol.control.timing import FakeClock
from xcontrol.control.types import AppliedCommand, HostStatus, JointState
from xcontrol.errors import ConfigError, DriverError, DriverNotConnected
from xcontrol.robots.limits import JointLimits

DT = 0.001


def limits3() -> JointLimits:
    lo = np.array([-1.0, -2.0, -0.5])
    hi = np.array([1.0, 2.0, 0.5])
    return JointLimits(names=("j1", "j2", "j3"), lower=lo, upper=hi, velocity=[1.0, 1.0, 2.0],
                       acceleration=[5.0, 5.0, 5.0], jerk=[50.0, 50.0, 50.0],
                       hardware_lower=lo - 0.1, hardware_upper=hi + 0.1,
                       hardware_velocity=[1.0, 1.0, 2.0])


def cmd(q, dt: float = DT) -> AppliedCommand:
    q = np.asarray(q, dtype=float)
    z = np.zeros_like(q)
    return AppliedCommand(t_s=0.0, q=q, dq=z, ddq=z, dt_s=dt, status=HostStatus.OK)


def mock(clock: FakeClock, **cfg) -> MockDriver:
    d = make_driver({"type": "mock", **cfg}, limits=limits3(), clock=clock)
    assert isinstance(d, MockDriver)
    return d


# ---------------------------------------------------------------------- registry and configs
def test_registry_knows_the_mock() -> None:
    assert "mock" in registered_drivers()
    assert driver_class("mock") is MockDriver
    assert MockDriver.name == "mock" and MockDriver.config_class is MockDriverConfig


def test_make_driver_unknown_type_lists_known() -> None:
    with pytest.raises(ConfigError) as e:
        make_driver({"type": "kinova_gen4"}, limits=limits3(), where="r.yaml:robots.arm.driver")
    assert str(e.value).startswith("r.yaml:robots.arm.driver.type: unknown driver type "
                                   "'kinova_gen4'; known: ")
    assert "mock" in str(e.value)


@pytest.mark.parametrize("cfg, message", [
    ({}, "d: missing key 'type'; known types: "),
    ({"type": 3}, "d.type: expected a string, got 3"),
    ({"type": "mock", "lagg_s": 0.1}, "d: unknown key(s) lagg_s; known: gripper, initial_q, "
                                      "lag_s, latency_ticks, noise, seed, velocity_tolerance"),
    ({"type": "mock", "lag_s": "fast"}, "d.lag_s: expected a number, got 'fast'"),
    ({"type": "mock", "latency_ticks": 1.5}, "d.latency_ticks: expected an integer, got 1.5"),
    ({"type": "mock", "latency_ticks": True}, "d.latency_ticks: expected an integer, got True"),
    ({"type": "mock", "gripper": "yes"}, "d.gripper: expected true or false, got 'yes'"),
    ({"type": "mock", "initial_q": [0, "a", 0]}, "d.initial_q[1]: expected a number"),
    ({"type": "mock", "lag_s": -0.1}, "d: mock.lag_s must be in [0, 1] [s], got -0.1"),
    ({"type": "mock", "noise": 1.0}, "mock.noise must be in [0, 0.1] [rad], got 1.0"),
    ({"type": "mock", "initial_q": [0.0, 0.0]}, "mock.initial_q has 2 values, the robot has 3"),
    ([("type", "mock")], "d: expected a mapping with a 'type' key"),
])
def test_make_driver_rejects_bad_configs(cfg, message) -> None:
    with pytest.raises(ConfigError) as e:
        make_driver(cfg, limits=limits3(), where="d")
    assert message in str(e.value)


def test_config_is_frozen_and_typed() -> None:
    c = MockDriverConfig.from_dict({"lag_s": 0, "initial_q": [0, 1, 0], "seed": 3})
    assert c.lag_s == 0.0 and isinstance(c.lag_s, float)
    assert c.initial_q == (0.0, 1.0, 0.0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.seed = 4  # type: ignore[misc]
    with pytest.raises(TypeError):
        MockDriverConfig(0.1)  # type: ignore[misc]  # keyword-only


@dataclasses.dataclass(frozen=True, kw_only=True)
class Inner:
    k: float = 1.0


@dataclasses.dataclass(frozen=True, kw_only=True)
class Outer:
    name: str
    limit: float | None = None
    inner: Inner = dataclasses.field(default_factory=Inner)
    table: dict[str, tuple[float, float]] = dataclasses.field(default_factory=dict)


def test_config_from_dict_nested_optional_and_dict() -> None:
    o = config_from_dict(Outer, {"name": "x", "limit": None, "inner": {"k": 2},
                                 "table": {"a": [1, 2]}}, "f.yaml")
    assert o == Outer(name="x", limit=None, inner=Inner(k=2.0), table={"a": (1.0, 2.0)})
    with pytest.raises(ConfigError, match=r"f.yaml: missing key\(s\) name"):
        config_from_dict(Outer, {}, "f.yaml")
    with pytest.raises(ConfigError, match=r"f.yaml.inner.k: expected a number"):
        config_from_dict(Outer, {"name": "x", "inner": {"k": "big"}}, "f.yaml")
    with pytest.raises(ConfigError, match=r"f.yaml.table.a: expected 2 items, got 3"):
        config_from_dict(Outer, {"name": "x", "table": {"a": [1, 2, 3]}}, "f.yaml")
    with pytest.raises(ConfigError, match=r"f.yaml.limit: expected a number, got 'none'"):
        config_from_dict(Outer, {"name": "x", "limit": "none"}, "f.yaml")


@dataclasses.dataclass(frozen=True, kw_only=True)
class _NullConfig(DriverConfig):
    pass


class _NullDriver(Driver):
    """A minimal driver used to test the base class."""

    config_class = _NullConfig

    def __init__(self, *a, **k) -> None:
        super().__init__(*a, **k)
        self._c = False

    @property
    def is_connected(self) -> bool:
        return self._c

    def connect(self) -> None:
        self._c = True

    def disconnect(self) -> None:
        self._c = False

    @requires_connected
    def read_state(self) -> JointState:
        return JointState(t_s=self.clock.now(), q=np.zeros(3))

    @requires_connected
    def send_command(self, cmd: AppliedCommand) -> AppliedCommand:
        return cmd


def test_register_driver_refuses_duplicates_and_non_drivers() -> None:
    register_driver("test_null")(_NullDriver)
    register_driver("test_null")(_NullDriver)          # the same class again is fine
    assert _NullDriver.name == "test_null"

    class Other(_NullDriver):
        pass

    with pytest.raises(ConfigError, match="driver type 'test_null' is already registered by "
                                          "test_mock_driver._NullDriver"):
        register_driver("test_null")(Other)
    with pytest.raises(ConfigError, match="needs a Driver subclass"):
        register_driver("x")(int)  # type: ignore[arg-type]

    class NoConfig(Driver):
        pass

    with pytest.raises(ConfigError, match="must set config_class"):
        register_driver("no_config")(NoConfig)  # type: ignore[type-abstract]


def test_requires_connected_and_context_manager() -> None:
    d = _NullDriver(_NullConfig(), limits=limits3(), clock=FakeClock())
    with pytest.raises(DriverNotConnected, match=r"_NullDriver.read_state: driver .* is not "
                                                 r"connected \(call connect\(\) first\)"):
        d.read_state()
    with d as same:
        assert same is d and d.is_connected
        assert d.read_state().q.shape == (3,)
    assert not d.is_connected
    with pytest.raises(DriverError, match="has no gripper"):
        d.set_gripper(True)
    with pytest.raises(ConfigError, match="needs a _NullConfig"):
        _NullDriver(MockDriverConfig(), limits=limits3())


# ---------------------------------------------------------------------- the simulated robot
def test_mock_starts_mid_range_at_rest() -> None:
    clock = FakeClock()
    with mock(clock) as d:
        clock.advance(DT)
        s = d.read_state()
        np.testing.assert_array_equal(s.q, [0.0, 0.0, 0.0])
        np.testing.assert_array_equal(s.dq, [0.0, 0.0, 0.0])
        assert s.seq == 1 and s.fault == "" and s.t_s == clock.now()
        assert not s.q.flags.writeable
        assert d.read_state().seq == 2


def test_mock_first_order_lag() -> None:
    clock = FakeClock()
    d = mock(clock, lag_s=0.05, latency_ticks=0)
    d.connect()
    d.read_state()
    # One 0.05 rad step, sent as a 0.1 s command period (0.5 rad/s: within the hardware limit).
    assert d.send_command(cmd([0.05, 0.0, 0.0], dt=0.1)).refused == ""
    clock.advance(0.05)                      # one time constant
    s = d.read_state()
    assert 0.05 - s.q[0] == pytest.approx(0.05 * math.exp(-1.0), rel=1e-9)
    assert s.dq[0] == pytest.approx(0.05 * (1 - math.exp(-1.0)) / 0.05, rel=1e-9)
    clock.advance(0.1)                       # two more
    assert 0.05 - d.read_state().q[0] == pytest.approx(0.05 * math.exp(-3.0), rel=1e-9)


def test_mock_without_lag_follows_exactly() -> None:
    clock = FakeClock()
    d = mock(clock, lag_s=0.0, latency_ticks=0)
    d.connect()
    d.send_command(cmd([0.0007, -0.0003, 0.0]))
    clock.advance(DT)
    np.testing.assert_array_equal(d.read_state().q, [0.0007, -0.0003, 0.0])


def test_mock_latency_in_commands() -> None:
    clock = FakeClock()
    d = mock(clock, lag_s=0.0, latency_ticks=3)
    d.connect()
    seen = []
    for k in range(1, 8):
        d.send_command(cmd([k * 0.0005, 0.0, 0.0]))
        clock.advance(DT)
        seen.append(d.read_state().q[0])
    # The command sent k sends ago takes effect: 3 ticks of delay.
    np.testing.assert_allclose(seen, [0.0, 0.0, 0.0, 0.0005, 0.001, 0.0015, 0.002])


def test_mock_noise_has_the_configured_std() -> None:
    clock = FakeClock()
    d = mock(clock, noise=0.001, seed=7)
    d.connect()
    qs = []
    for _ in range(4000):
        clock.advance(DT)
        qs.append(d.read_state().q)
    std = np.std(np.array(qs), axis=0)
    np.testing.assert_allclose(std, 0.001, rtol=0.05)
    np.testing.assert_array_equal(d.true_position, [0.0, 0.0, 0.0])


@pytest.mark.parametrize("q, dt, reason", [
    ([1.2, 0.0, 0.0], DT, "position 1.200000 of j1 outside the hardware range [-1.1000, 1.1000]"),
    ([0.0, -2.11, 0.0], DT, "position -2.110000 of j2 outside the hardware range"),
    ([math.nan, 0.0, 0.0], DT, "non-finite command"),
    ([0.0, 0.0], DT, "malformed command (shape (2,), expected (3,))"),
    ([0.0011, 0.0, 0.0], DT, "start of j1 implies 1.1000/s, over the hardware velocity limit "
                             "1.0000/s"),
    ([0.0, 0.0, 0.001], 0.0, "command period dt_s=0.0 is not positive"),
])
def test_mock_refuses_what_a_robot_would(q, dt, reason) -> None:
    clock = FakeClock()
    d = mock(clock)
    d.connect()
    applied = d.send_command(cmd(q, dt))
    assert reason in applied.refused
    np.testing.assert_array_equal(applied.q, [0.0, 0.0, 0.0])       # what it holds
    assert d.refusals == [applied.refused]
    clock.advance(DT)
    assert reason in d.read_state().fault                            # and it reports it
    # Latched: even a good command is refused until the fault is cleared.
    assert "robot in fault" in d.send_command(cmd([0.0, 0.0, 0.0])).refused
    d.clear_fault()
    assert d.send_command(cmd([0.0005, 0.0, 0.0])).refused == ""
    clock.advance(DT)
    assert d.read_state().fault == ""


def test_mock_refuses_a_step_over_the_velocity_limit() -> None:
    clock = FakeClock()
    d = mock(clock)
    d.connect()
    assert d.send_command(cmd([0.001, 0.0, 0.0])).refused == ""      # exactly 1 rad/s
    assert d.send_command(cmd([0.002, 0.0, 0.002])).refused == ""    # j3 allows 2 rad/s
    r = d.send_command(cmd([0.0031, 0.0, 0.002])).refused
    assert r.startswith("step of j1 implies 1.1000/s")
    assert d.commands == 2


def test_mock_fault_injection_drop_freeze_fault() -> None:
    clock = FakeClock()
    d = mock(clock, lag_s=0.0, latency_ticks=0)
    d.connect()
    clock.advance(DT)
    s1 = d.read_state()
    d.inject_drop(2)
    clock.advance(DT)
    assert d.read_state() is s1
    clock.advance(DT)
    assert d.read_state().seq == s1.seq
    clock.advance(DT)
    assert d.read_state().seq == s1.seq + 1                          # back
    d.inject_freeze(-1)
    for k in range(1, 5):
        d.send_command(cmd([k * 0.001, 0.0, 0.0]))
        clock.advance(DT)
        s = d.read_state()
        assert s.q[0] == 0.0                                         # stuck encoder
    assert d.true_position[0] == pytest.approx(0.004)
    d.inject_freeze(0)
    clock.advance(DT)
    assert d.read_state().q[0] == pytest.approx(0.004)
    d.inject_fault("over-temperature j2")
    clock.advance(DT)
    assert d.read_state().fault == "over-temperature j2"
    assert "robot in fault" in d.send_command(cmd([0.004, 0.0, 0.0])).refused


def test_mock_gripper_and_connection() -> None:
    clock = FakeClock()
    d = mock(clock, gripper=True)
    with pytest.raises(DriverNotConnected):
        d.read_state()
    with pytest.raises(DriverNotConnected):
        d.send_command(cmd([0.0, 0.0, 0.0]))
    with pytest.raises(DriverError, match="not connected"):
        d.set_gripper(True)
    d.connect()
    d.set_gripper(False)
    assert d.gripper_open is False
    no_grip = mock(clock)
    no_grip.connect()
    with pytest.raises(DriverError, match="has no gripper"):
        no_grip.set_gripper(True)


def test_mock_has_a_readme_naming_its_files() -> None:
    import xcontrol.drivers.mock as pkg

    folder = Path(pkg.__file__).parent
    assert {"config_mock.py", "mock.py", "README.md"} <= {p.name for p in folder.iterdir()}
    text = (folder / "README.md").read_text()
    assert "hardware_velocity" in text and "type: mock" in text


def test_mock_accepts_a_command_at_the_actual_position() -> None:
    clock = FakeClock()
    d = mock(clock, lag_s=0.2, latency_ticks=0)
    d.connect()
    d.read_state()
    d.send_command(cmd([0.05, 0.0, 0.0], dt=0.1))   # a setpoint the slow servo lags behind
    clock.advance(0.02)
    d.read_state()
    actual = d.true_position
    assert 0.05 - actual[0] > 0.04                  # 40 rad/s away from the last command ...
    assert d.send_command(cmd(actual)).refused == ""  # ... but exactly where the robot is
    assert d.send_command(cmd(actual + [0.0011, 0, 0])).refused.startswith("step of j1")
