"""Acceptance of the hardware configs: ``configs/kinova_to_tiago.yaml`` and
``configs/kinova_pick_place.yaml`` run end to end through the *real* drivers, without ``--mock``.

Each test loads the shipped config and changes only what points at hardware: every robot's
``driver:`` section (the Gen3 gets ``sdk: simulated`` and a loopback address, the TIAGo++
connects to a fake TIAGo on a free loopback port) and the bus port; the nodes, host settings,
limits and alignment stay the shipped ones, and so do the shipped models and goal sequence.
Nothing here connects anywhere but 127.0.0.1 (:func:`hardware_config` refuses a config that
names another address).

The deployment runs as ``xcontrol up`` in its own process, as a user runs it; the fake
TIAGo (``python -m xcontrol.drivers.tiago_ros2.fake``) is another process that records what its
controllers receive and exits 1 on a protocol error. A probe session on the deployment's bus
records what the nodes publish (states, goal results, gripper commands, node stats), and the
node processes' logs (``xcontrol up``'s stderr) say what each driver did to its robot.
"""

from __future__ import annotations

import ast
import contextlib
import dataclasses
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

from conftest import CONFIGS, REPO, Recorder, probe_session
from xcontrol.bus import messages as msgs
from xcontrol.nodes.retarget import RetargetPlan, RetargetSummary
from xcontrol.policy.goals import GripperStep, ReachStep, load_goal_sequence
from xcontrol.policy.runner import default_policy_checkpoint
from xcontrol.retarget.latent import default_checkpoint
from xcontrol.robots.catalog import load_robot
from xcontrol.testing import free_port, wait_until

pytestmark = [
    pytest.mark.sim,
    pytest.mark.skipif(not (default_checkpoint().exists()
                            and default_policy_checkpoint().exists()),
                       reason="the hardware configs run the shipped default models "
                              f"({default_checkpoint().name}, {default_policy_checkpoint().name} "
                              "in xcontrol/assets)"),
]

KINOVA = load_robot("kinova_gen3")
TIAGO = load_robot("tiago_dual")
#: Where the simulated Gen3 of the mirroring run stands [rad]: away from its home, so the
#: mirrored TIAGo pose differs from the mirror of the Gen3's home as well as from TIAGo's home.
GEN3_MIRROR_Q = tuple(round(float(v), 4) for v in
                      KINOVA.home + np.array([0.6, 0.6, 0.6, -0.9, 0.6, 0.6, 0.6]))
#: Seconds of ``xcontrol up`` for the mirroring run, from every node alive (the TIAGo reaches
#: the mirror within about 3 s, at the config's velocity_scale 0.5).
MIRROR_DURATION_S = 6.0
#: Robot states a clean run never reports.
BAD_STATES = {msgs.RobotState.FAULT, msgs.RobotState.ESTOP, msgs.RobotState.DISCONNECTED}
_IPV4 = re.compile(r"(?<![\d.])\d{1,3}(?:\.\d{1,3}){3}(?![\d.])")


# ----------------------------------------------------------------------------------- configs
def hardware_config(name: str, folder: Path, *, tiago_port: int | None = None,
                    gen3: dict[str, Any] | None = None) -> Path:
    """The shipped ``configs/<name>.yaml`` with its hardware swapped for the fakes, written to
    ``folder``: the Gen3 simulated at 127.0.0.1 (plus ``gen3`` keys), the TIAGo connecting to
    ``tcp/127.0.0.1:<tiago_port>``, the bus on a free port, relative node paths made absolute
    (they are relative to ``configs/``). Everything else is the shipped config's."""
    data = yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())
    data["bus"]["listen"] = [f"tcp/127.0.0.1:{free_port()}"]
    for robot, section in data["robots"].items():
        driver = dict(section["driver"])
        if driver["type"] == "kinova_gen3":
            driver.update(ip="127.0.0.1", sdk="simulated", **(gen3 or {}))
        elif driver["type"] == "tiago_ros2":
            assert tiago_port is not None, f"{name}: {robot} needs the fake TIAGo's port"
            driver["connect"] = [f"tcp/127.0.0.1:{tiago_port}"]
        else:
            raise AssertionError(f"{name}: robots.{robot}: no fake for driver {driver['type']}")
        section["driver"] = driver
    for node in (data.get("nodes") or {}).values():
        for key in ("sequence", "checkpoint", "policy", "video_path", "motion_path"):
            if key in node and not Path(node[key]).is_absolute():
                node[key] = str(CONFIGS / node[key])
    text = yaml.safe_dump(data, sort_keys=False)
    foreign = sorted(set(_IPV4.findall(text)) - {"127.0.0.1"})
    assert not foreign, f"{name}: the test config still names {foreign}"
    path = folder / f"{name}.yaml"
    path.write_text(text)
    return path


def mirror_config(folder: Path, tiago_port: int) -> Path:
    return hardware_config("kinova_to_tiago", folder, tiago_port=tiago_port,
                           gen3={"sim_initial_q": list(GEN3_MIRROR_Q)})


def pick_place_config(folder: Path) -> Path:
    # The simulated arm starts at its default, every joint at 0 (Kortex's zero pose). From the
    # profile's home instead, the shipped policy's grasp rollout dips the gripper tip into the
    # table keep-out on the way down and the host refuses it (the grasp then fails, as the
    # mock's sim_tests/test_pick_place.py shows).
    return hardware_config("kinova_pick_place", folder)


def parsed(path: Path) -> Any:
    from xcontrol.runtime.config import parse_config

    return parse_config(yaml.safe_load(path.read_text()), str(path), path.parent)


# ----------------------------------------------------------------------------------- processes
@dataclasses.dataclass
class FakeRun:
    """The fake TIAGo process and, once it ended, its exit status and log."""

    proc: subprocess.Popen
    log_path: Path
    returncode: int | None = None
    log: str = ""

    def received(self) -> dict[str, int]:
        """Accepted trajectories per controller, from the fake's last log line."""
        m = re.search(r"received (\{[^}]*\})", self.log)
        assert m, self.log[-3000:]
        return dict(ast.literal_eval(m.group(1)))

    def protocol_errors(self) -> int:
        m = re.search(r"(\d+) protocol errors", self.log)
        assert m, self.log[-3000:]
        return int(m.group(1))


@contextlib.contextmanager
def fake_tiago(port: int, folder: Path) -> Iterator[FakeRun]:
    """The fake TIAGo++ as its own process, as the robot's zenoh-bridge-ros2dds would be (a
    router; PAL's joint_state_broadcaster rate, 50 Hz); stopped with SIGINT on exit."""
    log_path = folder / "fake_tiago.log"
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [sys.executable, "-m", "xcontrol.drivers.tiago_ros2.fake",
             "--listen", f"tcp/127.0.0.1:{port}", "--transport", "bridge", "--mode", "router",
             "--rate", "50"], stdout=log, stderr=subprocess.STDOUT, cwd=REPO)
    run = FakeRun(proc, log_path)
    try:
        assert wait_until(lambda: proc.poll() is not None
                          or "listening on" in log_path.read_text(), 60.0, poll_s=0.05)
        assert proc.poll() is None, log_path.read_text()
        yield run
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20.0)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
        run.returncode = proc.returncode
        run.log = log_path.read_text()


@dataclasses.dataclass
class UpRun:
    """An ``xcontrol up`` process and, once it ended, its exit status and output."""

    proc: subprocess.Popen
    out_path: Path
    err_path: Path
    returncode: int | None = None
    stdout: str = ""
    stderr: str = ""

    def stop(self) -> None:
        """Ctrl-C: the supervisor stops every node in order and prints the summary."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)


@contextlib.contextmanager
def xcontrol_up(path: Path, duration_s: float, folder: Path) -> Iterator[UpRun]:
    """``xcontrol up --config path --duration S`` (real drivers); on exit, waits for it to end
    (SIGINT, then SIGKILL, if the block left early) and reads its output."""
    out_path, err_path = folder / "up.out", folder / "up.err"
    with out_path.open("w") as out, err_path.open("w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "xcontrol", "up", "--config", str(path),
                                 "--duration", f"{duration_s:g}"],
                                stdout=out, stderr=err, cwd=REPO)
    run = UpRun(proc, out_path, err_path)
    try:
        yield run
    except BaseException:
        run.stop()
        raise
    finally:
        try:
            proc.wait(duration_s + 90.0)
        except subprocess.TimeoutExpired:
            run.stop()
            try:
                proc.wait(30.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        run.returncode = proc.returncode
        run.stdout, run.stderr = out_path.read_text(), err_path.read_text()


def check(path: Path, *extra: str) -> subprocess.CompletedProcess:
    """``xcontrol check --config path ...`` as its own process."""
    return subprocess.run([sys.executable, "-m", "xcontrol", "check", "--config", str(path),
                           *extra], capture_output=True, text=True, cwd=REPO, timeout=120)


# ----------------------------------------------------------------------------------- summary
@dataclasses.dataclass
class Summary:
    """The run summary ``xcontrol up`` printed, parsed."""

    text: str
    nodes: dict[str, str]                      # node -> ok / FAILED
    messages: dict[str, tuple[int, str]]       # key -> (count, node)
    robots: dict[str, tuple[str, int, int, int]]  # robot -> (state, holds, limit hits, rejected)


def parse_summary(text: str) -> Summary:
    section = ""
    nodes: dict[str, str] = {}
    messages: dict[str, tuple[int, str]] = {}
    robots: dict[str, tuple[str, int, int, int]] = {}
    for line in text.splitlines():
        if not line.startswith("  "):
            section = line.rstrip(":") if line.endswith(":") else ""
            continue
        parts = line.split()
        if section == "nodes" and parts[0] != "name":
            nodes[parts[0]] = parts[-1]
        elif section == "messages per key" and len(parts) == 3:
            messages[parts[0]] = (int(parts[1]), parts[2].strip("()"))
        elif section == "robots" and parts[0] != "robot":
            robots[parts[0]] = (parts[1], int(parts[2]), int(parts[3]), int(parts[4]))
    return Summary(text, nodes, messages, robots)


def assert_clean_run(run: UpRun, name: str, nodes: tuple[str, ...]) -> Summary:
    """Exit 0, every node ok, started once and ended 0, no e-stop, no rejected message."""
    where = f"{run.stdout}\n--- stderr (tail) ---\n{run.stderr[-6000:]}"
    assert run.returncode == 0, where
    summary = parse_summary(run.stdout)
    assert run.stdout.startswith(f"xcontrol up {name}: ran "), where
    assert f"{len(nodes)} nodes, exit status 0" in run.stdout.splitlines()[0], where
    assert summary.nodes == dict.fromkeys(nodes, "ok"), where
    for node in nodes:
        assert re.search(rf"^  {re.escape(node)}\s+\w+\s+1  0\s", run.stdout, re.M), where
    assert "e-stops: 0" in run.stdout and "rejected messages: none" in run.stdout, where
    assert "Traceback" not in run.stderr, where
    return summary


def node_counters(rec: Recorder) -> dict[str, int]:
    """The counters of a node's last NodeStats."""
    stats = rec.messages()
    assert stats, "no NodeStats received"
    return dict(stats[-1].counters)


# ----------------------------------------------------------------------------------- the tests
def test_kinova_to_tiago_mirrors_the_passive_gen3_onto_the_fake_tiago(tmp_path):
    """The Gen3 (passive, simulated, standing away from home) is mirrored onto the fake TIAGo's
    right arm through the real tiago_ros2 driver over the bridge wire format: the right arm
    goes to the retargeting of the Gen3's measured pose, the left arm's controller never gets a
    message, the fake sees no protocol error, and nothing is ever sent to the Gen3."""
    port = free_port()
    path = mirror_config(tmp_path, port)
    cfg = parsed(path)
    keys = cfg.keys
    right, left = TIAGO.segment_slice("RA"), TIAGO.segment_slice("LA")
    with fake_tiago(port, tmp_path) as fake:
        with xcontrol_up(path, MIRROR_DURATION_S, tmp_path) as run, \
                probe_session(cfg) as session:
            tiago = Recorder(session, keys.state("tiago_dual"), msgs.JointState)
            gen3 = Recorder(session, keys.state("kinova_gen3"), msgs.JointState)
            gen3_targets = Recorder(session, keys.target("kinova_gen3"), msgs.JointTarget)
            status = {r: Recorder(session, keys.status(r), msgs.RobotStatus)
                      for r in ("tiago_dual", "kinova_gen3")}
            run.proc.wait(MIRROR_DURATION_S + 90.0)
            for rec in (tiago, gen3, gen3_targets, *status.values()):
                rec.close()
    summary = assert_clean_run(run, "kinova_to_tiago",
                               ("driver_kinova_gen3", "driver_tiago_dual", "mirror"))
    where = f"{run.stdout}\n--- stderr (tail) ---\n{run.stderr[-6000:]}"

    # The fake TIAGo: no protocol error, the right controller followed a stream, the left one
    # never received anything.
    assert fake.returncode == 0, fake.log[-3000:]
    assert fake.protocol_errors() == 0
    received = fake.received()
    assert received["arm_left_controller"] == 0, received
    assert received["arm_right_controller"] >= 50 * MIRROR_DURATION_S, received
    n_targets, producer = summary.messages["robot/tiago_dual/target"]
    assert producer == "mirror" and n_targets >= 10 * MIRROR_DURATION_S, where
    seen = {r: {m.state for m in rec.messages()} for r, rec in status.items()}
    assert msgs.RobotState.OK in seen["tiago_dual"], seen       # it followed the mirror
    assert seen["kinova_gen3"] == {msgs.RobotState.HOLD}, seen   # no targets: it holds
    for states_seen in seen.values():
        assert not states_seen & BAD_STATES, seen
    assert summary.robots["tiago_dual"][2:] == (0, 0), where   # no limit hits, no rejections

    # The passive Gen3 held still where it stood, and nothing commanded it.
    q_gen3 = np.array([m.positions for m in gen3.messages()])
    assert len(q_gen3) >= 50 * MIRROR_DURATION_S, len(q_gen3)
    np.testing.assert_allclose(q_gen3, np.broadcast_to(GEN3_MIRROR_Q, q_gen3.shape), atol=1e-6)
    assert "Kinova Gen3 at 127.0.0.1 connected (passive, sdk simulated)" in run.stderr, where
    assert re.search(r"Kinova Gen3 at 127\.0\.0\.1 disconnected \(passive\): 0 commands sent, "
                     r"\d+ not sent, 0 refused", run.stderr), where
    assert "Kinova Gen3 at 127.0.0.1: gripper" not in run.stderr, where
    assert gen3_targets.messages() == [] and "robot/kinova_gen3/target" not in summary.messages

    # The TIAGo: the right arm left home for the mirror of the Gen3's measured pose and settled
    # there; the left arm stayed at home all along.
    states = tiago.messages()
    assert len(states) >= 50 * MIRROR_DURATION_S, len(states)
    q_tiago = np.array([m.positions for m in states])
    np.testing.assert_allclose(q_tiago[:, left], np.broadcast_to(TIAGO.home[left],
                                                                 q_tiago[:, left].shape),
                               atol=1e-9)
    final = q_tiago[-1]
    plan = RetargetPlan(cfg.nodes["mirror"].config)   # a fresh one: its first frame is final
    expected = plan.robot_frame(q_gen3[-1], RetargetSummary()).targets["tiago_dual"]
    at_home_mirror = plan.robot_frame(KINOVA.home, RetargetSummary()).raw["tiago_dual"]
    moved = float(np.abs(final[right] - TIAGO.home[right]).max())
    sys.stderr.write(f"\nTIAGo right arm moved up to {moved:.3f} rad from home; final error "
                     f"to the mirror {np.abs(final - expected).max():.4f} rad\n")
    assert moved > 0.5, (final, TIAGO.home)
    assert np.abs(expected - at_home_mirror).max() > 0.2    # the Gen3's pose matters
    np.testing.assert_allclose(final, expected, atol=0.02)
    assert np.abs(states[-1].velocities).max() < 0.01, states[-1].velocities


def test_kinova_pick_place_runs_the_sequence_on_the_simulated_gen3(tmp_path):
    """The shipped pick-and-place sequence through the shipped latent policy, the Gen3 in
    low-level servoing through the simulated Kortex arm: every goal is reported reached, each
    reach within the config's 2 cm of the *measured* end effector, and the gripper is closed
    and then opened through the driver."""
    path = pick_place_config(tmp_path)
    cfg = parsed(path)
    keys = cfg.keys
    node = cfg.nodes["pick_place"].config
    seq = load_goal_sequence(node.sequence)
    assert Path(node.sequence) == CONFIGS / "goals" / "pick_place_kinova.yaml"
    n_steps = len(seq.steps)
    # Upper bound; `up` is stopped (Ctrl-C) as soon as every goal has been reported.
    with xcontrol_up(path, 150.0, tmp_path) as run, probe_session(cfg) as session:
        results = Recorder(session, keys.goal_result("kinova_gen3"), msgs.GoalResult)
        grippers = Recorder(session, keys.gripper("kinova_gen3"), msgs.GripperCommand)
        states = Recorder(session, keys.state("kinova_gen3"), msgs.JointState)
        stats = Recorder(session, keys.node_stats("driver_kinova_gen3"), msgs.NodeStats)
        status = Recorder(session, keys.status("kinova_gen3"), msgs.RobotStatus)
        t0 = time.monotonic()
        done = wait_until(lambda: len(results.messages()) >= n_steps or run.proc.poll() is not None,
                          130.0, poll_s=0.05)
        elapsed = time.monotonic() - t0
        run.stop()
        run.proc.wait(60.0)
        for rec in (results, grippers, states, stats, status):
            rec.close()
    summary = assert_clean_run(run, "kinova_pick_place", ("driver_kinova_gen3", "pick_place"))
    where = f"{run.stdout}\n--- stderr (tail) ---\n{run.stderr[-6000:]}"
    got = results.messages()
    assert done and len(got) == n_steps, ([(r.goal_id, r.reached, r.reason) for r in got], where)
    sys.stderr.write(f"\npick and place: {n_steps} goals in {elapsed:.1f} s (from `up`'s "
                     f"start); reach distances "
                     f"{[round(r.final_distance_m, 4) for r in got]} m\n")

    # Every goal reached, in order; reaches within the tolerance, grippers as sequenced.
    assert [r.goal_id for r in got] == list(range(n_steps))
    timed_results, timed_states = results.timed(), states.timed()
    for step, (t_result, r) in zip(seq.steps, timed_results, strict=True):
        assert r.reached, (step, r.final_distance_m, r.reason)
        if isinstance(step, GripperStep):
            assert r.reason == f"gripper {step.action}", r
            continue
        assert isinstance(step, ReachStep)
        assert r.final_distance_m <= node.tolerance_m, (step, r)
        # ... measured independently: the end effector of the last state before the result.
        q = next(m.positions for t, m in reversed(timed_states) if t <= t_result)
        dist = float(np.linalg.norm(_ee_base(np.array(q)) - np.array(step.target)))
        assert dist <= node.tolerance_m + 0.005, (step, dist, r)
        assert abs(dist - r.final_distance_m) < 0.01, (step, dist, r)

    # The gripper: closed, then opened, by the policy; applied by the driver to the arm.
    assert [g.close for g in grippers.messages()] == [True, False]
    counters = node_counters(stats)
    assert counters.get("gripper_close") == 1 and counters.get("gripper_open") == 1, counters
    close_at = run.stderr.find("Kinova Gen3 at 127.0.0.1: gripper close sent (cyclic frame")
    open_at = run.stderr.find("Kinova Gen3 at 127.0.0.1: gripper open sent (cyclic frame")
    assert 0 <= close_at < open_at, where
    assert "gripper command failed" not in run.stderr, where

    # The Gen3 was driven in low-level servoing: frames sent, none refused, no fault.
    assert "Kinova Gen3 at 127.0.0.1 connected (low_level, sdk simulated)" in run.stderr, where
    m = re.search(r"Kinova Gen3 at 127\.0\.0\.1 disconnected \(low_level\): (\d+) commands "
                  r"sent, \d+ not sent, 0 refused, \d+ lost frames", run.stderr)
    assert m and int(m.group(1)) > 1000, where
    assert "FAULT" not in run.stderr, where
    assert summary.messages["robot/kinova_gen3/goal_result"] == (n_steps, "pick_place"), where
    assert summary.messages["robot/kinova_gen3/gripper"] == (2, "pick_place"), where
    seen = {m.state for m in status.messages()}
    assert msgs.RobotState.OK in seen and not seen & BAD_STATES, seen
    assert summary.robots["kinova_gen3"][2:] == (0, 0), where   # no limit hits, no rejections


def _ee_base(q: np.ndarray) -> np.ndarray:
    """The Gen3's flange in its base frame [m] (p_base = R(rpy) p_body)."""
    from xcontrol.control.alignment import rpy_matrix

    return rpy_matrix(*KINOVA.profile.body_rpy) @ KINOVA.ee_single(q, "RA")


@pytest.mark.parametrize("name", ["kinova_to_tiago", "kinova_pick_place"])
def test_xcontrol_check_validates_and_reaches_the_fakes(name, tmp_path, capsys):
    """``xcontrol check`` (real drivers) passes, and ``check --connect`` reaches the fake TIAGo
    and the simulated Gen3, reads their state and says "ok" for each robot, commanding
    nothing."""
    from xcontrol.cli import main

    port = free_port()
    path = mirror_config(tmp_path, port) if name == "kinova_to_tiago" else \
        pick_place_config(tmp_path)
    data = yaml.safe_load(path.read_text())
    robots = {r: s["driver"]["type"] for r, s in data["robots"].items()}

    # The plain check in this process (the CLI's own entry point; it builds every driver and
    # loads the shipped models), the --connect one as a user runs it.
    code = main(["check", "--config", str(path)])
    text = capsys.readouterr().out
    assert code == 0, text
    assert text.startswith(f"{path}: ok (real drivers), {len(robots) + len(data['nodes'])} "
                           "nodes on tcp/127.0.0.1:"), text
    for robot, kind in robots.items():
        assert re.search(rf"^  driver_{robot}\s+driver\s+{robot} \({kind}\)$", text,
                         re.M), text

    with fake_tiago(port, tmp_path) if "tiago_dual" in robots else \
            contextlib.nullcontext() as fake:
        out = check(path, "--connect", "--timeout", "3")
    text = out.stdout
    assert out.returncode == 0, text + out.stderr[-3000:]
    for robot, kind in robots.items():
        assert re.search(rf"^  {robot} \({kind}\): ok, ", text, re.M), text
    assert "NOT reached" not in text
    gen3_q = GEN3_MIRROR_Q if name == "kinova_to_tiago" else np.zeros(KINOVA.dof)
    m = re.search(r"kinova_gen3 \(kinova_gen3\): ok, Kinova Gen3 at 127\.0\.0\.1:10000/10001 "
                  r"\(sdk simulated, .*\): 7 actuators, SINGLE_LEVEL_SERVOING, "
                  r"ARMSTATE_SERVOING_READY, no fault; q \[rad\] = \[([^\]]*)\]", text)
    assert m, text
    np.testing.assert_allclose([float(v) for v in m.group(1).split(",")], gen3_q, atol=1e-4)
    if fake is None:
        return
    assert f"tiago_dual (tiago_ros2): ok, tiago_ros2 over bridge at tcp/127.0.0.1:{port}: " \
           "connected in " in text
    measured = dict(re.findall(r"^  (arm_\w+_joint)\s+([-+]\d+\.\d+) rad$", text, re.M))
    assert list(measured) == list(TIAGO.joint_names), text
    np.testing.assert_allclose([float(v) for v in measured.values()], TIAGO.home, atol=1e-4)
    assert "arm_right_controller: running (subscribes to 'arm_right_controller/" \
           "joint_trajectory'), commanded" in text
    # The probe sent nothing: the fake's controllers received no message, and no error.
    assert fake.returncode == 0, fake.log[-3000:]
    assert fake.protocol_errors() == 0
    assert set(fake.received().values()) == {0}, fake.received()
