"""Faults on the running demo (real processes, loopback Zenoh, mock drivers): an e-stop reaches
every driver promptly during a 10x target flood (within a bound a loaded 2-core CI machine
meets; the tight figure, 10 ms at p99, is a benchmark target, not a pass/fail test), and killing
the retarget node makes every driver hold within 150 ms, which the supervisor reports."""

from __future__ import annotations

import multiprocessing
import os
import signal
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest
import yaml

from conftest import REPO, Recorder, Running, config_data, deployment, probe_session
from xcontrol.bus import messages as msgs
from xcontrol.bus import qos
from xcontrol.bus.messages import joint_names_hash
from xcontrol.bus.session import Publisher, publisher_for
from xcontrol.robots.catalog import load_robot
from xcontrol.runtime.config import node_bus
from xcontrol.testing import wait_until

pytestmark = pytest.mark.sim

ROBOTS = ("tiago_dual", "kinova_gen3")
#: The retarget node publishes targets at the capture's 30 Hz; the flood is 10 times that.
FLOOD_HZ = 300.0
#: E-stop engage/release cycles measured during the flood: 2 deliveries each, so that the p99
#: is a percentile (1 % of 200 is 2 deliveries) and not the largest of a few dozen samples.
CYCLES = 100


@pytest.fixture(scope="module")
def demo(tiny, tmp_path_factory):
    data = config_data("demo")
    path = tmp_path_factory.mktemp("demo") / "demo.yaml"
    path.write_text(yaml.safe_dump(data))          # for the command-line tools
    cfg = deployment(data, tiny, "demo.yaml")
    with Running(cfg) as sup, probe_session(cfg) as session:
        yield cfg, sup, session, path


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "xcontrol", *args], capture_output=True,
                          text=True, cwd=REPO, timeout=60)


def test_status_and_estop_from_the_command_line(demo):
    cfg, sup, session, path = demo
    out = _cli("status", "--config", str(path), "--listen", "1.5")
    assert out.returncode == 0, out.stderr[-2000:]
    for name in sup.node_names:
        assert name in out.stdout
    assert "4 nodes alive" in out.stdout and "tiago_dual" in out.stdout
    status = {r: Recorder(session, cfg.keys.status(r), msgs.RobotStatus) for r in ROBOTS}
    out = _cli("estop", "--config", str(path), "--robot", "kinova_gen3", "--reason", "cli test")
    assert out.returncode == 0, out.stderr[-2000:]
    assert "e-stop ENGAGED for kinova_gen3" in out.stdout
    assert wait_until(lambda: any(m.state is msgs.RobotState.ESTOP and m.detail ==
                                  "robot e-stop: cli test"
                                  for m in status["kinova_gen3"].messages()), 3.0)
    assert not any(m.state is msgs.RobotState.ESTOP for m in status["tiago_dual"].messages())
    out = _cli("estop", "--config", str(path), "--robot", "kinova_gen3", "--release")
    assert out.returncode == 0 and "released" in out.stdout
    assert wait_until(lambda: status["kinova_gen3"].messages()[-1].state is not
                      msgs.RobotState.ESTOP, 3.0)
    for rec in status.values():
        rec.close()


def _flood(bus: Any, keys: Any, stop: Any, sent: Any) -> None:
    """Child process: JointTargets to every robot at FLOOD_HZ until ``stop`` is set.

    It runs in its own process, as a misbehaving node would: a flood thread inside the test
    process would share the GIL with the e-stop publisher and delay its put after the stamp.
    """
    from xcontrol.bus.session import open_session

    session = open_session(bus)
    pubs = {r: publisher_for(session, keys, r, "target", sender="flood") for r in ROBOTS}
    models = {r: load_robot(r) for r in ROBOTS}
    period = 1.0 / FLOOD_HZ
    next_t = time.monotonic()
    while not stop.is_set():
        for r, pub in pubs.items():
            m = models[r]
            pub.put(msgs.JointTarget(robot=r, positions=m.home,
                                     names_hash=joint_names_hash(m.joint_names)))
            with sent.get_lock():
                sent.value += 1
        next_t += period
        time.sleep(max(0.0, next_t - time.monotonic()))
    for pub in pubs.values():
        pub.close()
    session.close()


#: The e-stop delivery bound this test asserts at p99 [ms]. On an idle machine the p99 is a few
#: ms; CI shares its 2 cores with other work, and stalls of 15-45 ms were seen there, so a
#: tighter bound here would fail at random rather than find a fault.
ESTOP_P99_BOUND_MS = 100.0


def test_estop_reaches_every_driver_promptly_during_a_flood(demo):
    cfg, sup, session, _ = demo
    status = {r: Recorder(session, cfg.keys.status(r), msgs.RobotStatus) for r in ROBOTS}
    stamps: list[int] = []

    def stamp() -> int:                 # the e-stop's own t_ns, taken inside the put
        stamps.append(time.monotonic_ns())
        return stamps[-1]

    estop = Publisher(session, cfg.keys.estop(), msgs.EStop, sender="operator_panel",
                      qos=qos.ESTOP, clock_ns=stamp)
    assert estop.wait_matched(10.0)
    ctx = multiprocessing.get_context("spawn")
    stop, sent = ctx.Event(), ctx.Value("q", 0)
    flood = ctx.Process(target=_flood, args=(node_bus(cfg.bus), cfg.keys, stop, sent),
                        daemon=True)
    flood.start()
    latencies: list[float] = []
    try:
        assert wait_until(lambda: sent.value > 0, 30.0), "the flood process did not start"
        time.sleep(0.5)
        flooded_from = sent.value
        for _ in range(CYCLES):
            estop.put(msgs.EStop(engage=True, reason="flood test"))
            t_sent = stamps[-1]
            assert wait_until(lambda t_sent=t_sent: all(any(
                m.state is msgs.RobotState.ESTOP and m.t_ns > t_sent
                for m in rec.messages()) for rec in status.values()), 2.0)
            for rec in status.values():
                first = next(m for m in rec.messages()
                             if m.state is msgs.RobotState.ESTOP and m.t_ns > t_sent)
                latencies.append((first.t_ns - t_sent) * 1e-6)
            estop.put(msgs.EStop(engage=False, reason="flood test"))
            t_rel = stamps[-1]
            assert wait_until(lambda t_rel=t_rel: all(
                rec.messages()[-1].state is not msgs.RobotState.ESTOP
                and rec.messages()[-1].t_ns > t_rel
                                          for rec in status.values()), 2.0)
            for rec in status.values():
                rec.clear()
            time.sleep(0.03)
        flooded = (sent.value - flooded_from) / len(ROBOTS)
    finally:
        stop.set()
        flood.join(5.0)
        if flood.is_alive():
            flood.kill()
        for rec in status.values():
            rec.close()
        estop.close()
    # The flood ran throughout: at least half its rate over the cycles' 30 ms pauses alone.
    assert flooded > CYCLES * 0.03 * FLOOD_HZ * 0.5, flooded
    p99 = float(np.percentile(latencies, 99))
    sys.stderr.write(f"\ne-stop delivery under a {FLOOD_HZ:g} Hz target flood: p50 "
                     f"{np.percentile(latencies, 50):.2f} ms, p99 {p99:.2f} ms, max "
                     f"{max(latencies):.2f} ms over {len(latencies)} deliveries\n")
    assert len(latencies) == CYCLES * len(ROBOTS)
    assert p99 <= ESTOP_P99_BOUND_MS, sorted(latencies)[-5:]
    # Every latch is counted by its driver (NodeStats, once a second) for the run summary
    # (plus the command-line test's one).
    assert wait_until(lambda: sup.summary().estops >= CYCLES * len(ROBOTS), 3.0), \
        sup.summary().estops


def test_killing_the_retarget_node_makes_every_driver_hold_within_150ms(demo):
    cfg, sup, session, _ = demo
    status = {r: Recorder(session, cfg.keys.status(r), msgs.RobotStatus) for r in ROBOTS}
    # Following again after the e-stop test (a fresh target re-engages).
    assert wait_until(lambda: all(rec.messages() and rec.messages()[-1].state is
                                  msgs.RobotState.OK for rec in status.values()), 10.0)
    pid = sup.pid("retarget")
    t_kill = time.monotonic_ns()
    os.kill(pid, signal.SIGKILL)
    assert wait_until(lambda: all(any(m.state is msgs.RobotState.HOLD and m.t_ns > t_kill
                                      for m in rec.messages()) for rec in status.values()), 2.0)
    holds = {}
    for robot, rec in status.items():
        first = next(m for m in rec.messages()
                     if m.state is msgs.RobotState.HOLD and m.t_ns > t_kill)
        holds[robot] = (first.t_ns - t_kill) * 1e-6
        rec.close()
    sys.stderr.write(f"\nhold after killing the retarget node: {holds} ms\n")
    for robot, ms in holds.items():
        assert ms <= 150.0, (robot, ms)
    assert wait_until(lambda: any(n == "retarget" and "killed by SIGKILL" in text
                                  for _, n, text in sup.summary().events), 5.0)
    events = [text for _, n, text in sup.summary().events if n == "retarget"]
    assert "liveliness lost" in events
    summary = sup.summary()
    assert summary.nodes["retarget"].failed and summary.exit_code == 1
    assert all(summary.nodes[f"driver_{r}"].exits == [] for r in ROBOTS)   # drivers go on
