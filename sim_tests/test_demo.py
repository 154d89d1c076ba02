"""``demo.yaml`` closed loop: a replayed human motion drives the mock TIAGo and the mock Kinova
through real processes on loopback Zenoh; ``xcontrol up`` prints its summary; and a deployment
split over two loopback endpoints (as on two hosts) works with explicit listen/connect."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest
import yaml

from conftest import REPO, Recorder, Running, config_data, deployment, probe_session
from xcontrol.bus import messages as msgs
from xcontrol.testing import free_port, wait_until

pytestmark = pytest.mark.sim

ROBOTS = ("tiago_dual", "kinova_gen3")


def tracking(targets: list, states: list) -> tuple[float, float]:
    """(RMS of each state minus the target received 0.2 s before it, largest peak-to-peak
    motion of a joint's targets) [rad]."""
    t_times = np.array([t for t, _ in targets])
    errors = [m.positions - targets[i][1].positions for t, m in states
              if (i := int(np.searchsorted(t_times, t - 200_000_000)) - 1) >= 0]
    q = np.stack([m.positions for _, m in targets])
    return float(np.sqrt(np.mean(np.square(errors)))), float(np.ptp(q, axis=0).max())


def latest(rec: Recorder) -> np.ndarray | None:
    msgs_ = rec.messages()
    return np.array(msgs_[-1].positions) if msgs_ else None


def test_demo_robots_follow_the_retargeted_targets():
    """With the shipped models, each mock robot starts at home, travels to the retargeted
    targets (within its jerk limits) and then tracks them: over the last second, the states'
    RMS distance to the target received 0.2 s before is a small fraction of how far the targets
    moved."""
    cfg = deployment(config_data("demo"), None, "demo.yaml")
    keys = cfg.keys
    with Running(cfg) as sup, probe_session(cfg) as session:
        rec = {r: (Recorder(session, keys.target(r), msgs.JointTarget),
                   Recorder(session, keys.state(r), msgs.JointState),
                   Recorder(session, keys.status(r), msgs.RobotStatus)) for r in ROBOTS}
        assert wait_until(lambda: all(latest(t) is not None and latest(s) is not None
                                      for t, s, _ in rec.values()), 10.0)
        first_gap = {r: float(np.abs(latest(s) - latest(t)).max())
                     for r, (t, s, _) in rec.items()}
        assert wait_until(lambda: all(np.abs(latest(s) - latest(t)).max() < 0.05
                                      for t, s, _ in rec.values()), 15.0), first_gap
        for t, s, _ in rec.values():
            t.clear()
            s.clear()
        time.sleep(1.0)
        for target, state, status in rec.values():
            for r in (target, state, status):
                r.close()
    summary = sup.result
    assert summary.exit_code == 0, summary.format()
    for robot, (target, state, status) in rec.items():
        assert first_gap[robot] > 0.1, f"{robot} started at its targets: nothing to follow"
        targets, states = target.timed(), state.timed()
        # 30 Hz for 1 s; the node takes the latest pose, so on a loaded machine a slow frame
        # of the shipped model's path (about 9 ms for two robots) can skip the next pose.
        assert len(targets) >= 20, (robot, len(targets))
        assert len(states) >= 80, (robot, len(states))         # 100 Hz for 1 s
        err, motion = tracking(targets, states)
        sys.stderr.write(f"\n{robot}: tracking error {err:.4f} rad RMS over 1 s, targets "
                         f"moved {motion:.4f} rad\n")
        assert err < 0.01 or err < 0.25 * motion, (robot, err, motion)
        assert summary.messages[f"robot/{robot}/target"][1] == "retarget"
        assert summary.robots[robot].rejected_total == 0
        # At most one hit, of the braking guard (see below): no target was refused or clamped.
        assert summary.robots[robot].limit_hits <= 1
        states_seen = [s.state for s in status.messages()]
        assert msgs.RobotState.OK in states_seen, (robot, states_seen)
    assert summary.messages["human/operator/pose"][0] > 0


def test_xcontrol_up_demo_with_the_shipped_models_applies_every_target(tmp_path):
    """What ``make demo`` runs (shipped models, 10 s): both robots apply at least 99 % of their
    targets and no limit warning is logged after they engage. (A loaded machine can delay a
    target past the 0.1 s watchdog, which holds the robot once: that is the watchdog working,
    not a limit, so holds are not asserted here.)"""
    path = tmp_path / "demo.yaml"
    path.write_text(yaml.safe_dump(config_data("demo")))
    out = subprocess.run([sys.executable, "-m", "xcontrol", "up", "--config", str(path),
                          "--mock", "--duration", "10"],
                         capture_output=True, text=True, cwd=REPO, timeout=240)
    assert out.returncode == 0, out.stderr[-3000:]
    text = out.stdout
    assert text.startswith("xcontrol up demo: ran")
    for line in ("messages per key:", "robot/tiago_dual/target", "robot/kinova_gen3/state",
                 "human/operator/pose", "e-stops: 0", "duration 10 s reached"):
        assert line in text, line
    rows = {line.split()[0]: line.split() for line in text.splitlines()
            if line.strip().startswith(ROBOTS)}
    for robot in ROBOTS:
        row = rows[robot]
        applied = float(row[row.index("%") - 1])
        assert applied >= 99.0, text
        assert "LOW" not in " ".join(row), text
    engaged = [i for i, line in enumerate(out.stderr.splitlines())
               if "start-up done" in line]
    assert engaged, out.stderr[-3000:]
    after = out.stderr.splitlines()[engaged[0]:]
    # The smoother's braking guard (stop_distance: a sample whose fastest stop would end a
    # hair past a position limit is replaced by braking) fired once in one loaded CI run with a
    # joint approaching its limit time-optimally; it is the backstop working, not a refused or
    # clamped target, so it is tolerated here and only here.
    warnings = [line for line in after if ("limit" in line or "refused" in line
                                           or "keep-out" in line or "workspace" in line)
                and (" WARNING " in line or " ERROR " in line)
                and "stop_distance limit hit" not in line]
    assert warnings == [], "\n".join(warnings)


def test_two_hosts_with_explicit_endpoints(tiny):
    """Host A runs the drivers (listening on 127.0.0.1); host B runs capture and retarget,
    listening on 127.0.0.2 and connecting to A explicitly."""
    port_a, port_b = free_port(), free_port()
    a = config_data("demo", port_a)
    a["nodes"] = {}
    a["remote"] = {"targets": list(ROBOTS)}
    b = config_data("demo")
    b["bus"] = {"listen": [f"tcp/127.0.0.2:{port_b}"], "connect": [f"tcp/127.0.0.1:{port_a}"]}
    del b["robots"]
    b["remote"] = {"robots": list(ROBOTS)}
    cfg_a = deployment(a, None, "host_a.yaml")
    cfg_b = deployment(b, tiny, "host_b.yaml")
    assert cfg_b.node_specs()[0].name == "retarget"
    with Running(cfg_a) as sup_a, Running(cfg_b) as sup_b, probe_session(cfg_a) as session:
        states = {r: Recorder(session, cfg_a.keys.state(r), msgs.JointState) for r in ROBOTS}
        assert wait_until(lambda: all(
            s.state is msgs.RobotState.OK for s in sup_a.summary().robots.values()), 20.0), \
            sup_a.summary().format()
        time.sleep(1.0)
        moved = {r: np.ptp(np.stack([m.positions for m in rec.messages()]), axis=0).max()
                 for r, rec in states.items()}
        for rec in states.values():
            rec.close()
    assert sup_a.result.exit_code == 0 and sup_b.result.exit_code == 0
    for robot in ROBOTS:
        assert moved[robot] > 1e-4, moved
        # The drivers on host A received host B's targets.
        counters = dict(sup_a.result.nodes[f"driver_{robot}"].stats.counters)
        assert counters[f"recv/robot/{robot}/target"] > 0
        assert sup_b.result.messages[f"robot/{robot}/target"][0] > 0
