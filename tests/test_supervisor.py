"""The supervisor: real node processes (light mock drivers), the run summary, restarts, failures,
signals, and no process left behind, also when a node or the supervisor itself is killed."""

from __future__ import annotations

import contextlib
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from xcontrol.runtime.config import parse_config
from xcontrol.runtime.supervisor import Supervisor, up
from xcontrol.testing import free_port, wait_until

REPO = Path(__file__).resolve().parents[1]


def light(port: int, *, robots: tuple[str, ...] = ("kinova_gen3",), **extra) -> dict:
    """Mock drivers only (no workspace FK, so no torch in the children: they start fast)."""
    data = {"name": "light", "bus": {"listen": [f"tcp/127.0.0.1:{port}"]},
            "supervisor": {"grace_s": 1.0, "startup_timeout_s": 60.0},
            "robots": {r: {"driver": {"type": "mock"}, "workspace": False,
                           "host": {"rate_hz": 100}, "state_rate_hz": 20.0,
                           "status_rate_hz": 5.0} for r in robots},
            "remote": {"targets": list(robots)}}
    for key, value in extra.items():
        data[key] = value
    return data


def alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie counts as gone)."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


def descendants(pid: int) -> list[int]:
    """Every live process below ``pid`` (from /proc)."""
    parents: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if fields[0] != "Z":
                parents[int(d.name)] = int(fields[1])
    out, todo = [], [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out += kids
        todo += kids
    return out


def node_pids(pid: int) -> list[int]:
    """The node processes of a supervisor (its spawned children, not the resource tracker)."""
    out = []
    for child in descendants(pid):
        try:
            cmd = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in cmd:
            out.append(child)
    return out


def test_up_runs_for_the_duration_and_prints_the_summary():
    cfg = parse_config(light(free_port()), "light.yaml")
    t0 = time.monotonic()
    summary = up(cfg, mock=True, duration=1.0)
    assert time.monotonic() - t0 < 30.0
    assert summary.exit_code == 0
    rep = summary.nodes["driver_kinova_gen3"]
    assert (rep.starts, rep.exits, rep.failed) == (1, [0], False)
    assert not alive(rep.pid)
    count, node = summary.messages["robot/kinova_gen3/state"]
    assert node == "driver_kinova_gen3" and count >= 15   # 20 Hz for >= 1 s
    assert summary.robots["kinova_gen3"].state.name == "HOLD"   # nothing commanded it
    text = summary.format()
    for section in ("nodes:", "messages per key:", "robots:", "holds: 0", "limit hits: 0",
                    "e-stops: 0", "rejected messages: none", "events:",
                    "duration 1 s reached"):
        assert section in text, section


def test_a_killed_node_is_reported_restarted_and_fails_the_run():
    data = light(free_port())
    data["robots"]["kinova_gen3"]["restart"] = {"policy": "on-failure", "max_restarts": 1,
                                                "backoff_s": 0.2}
    cfg = parse_config(data, "light.yaml")
    with Supervisor(cfg, mock=True) as sup:
        assert sup.wait_alive(60.0)
        first = sup.pid("driver_kinova_gen3")
        os.kill(first, signal.SIGKILL)
        assert wait_until(lambda: sup.poll() is None and sup.pid("driver_kinova_gen3") != first
                          and "driver_kinova_gen3" in sup.alive(), 60.0, poll_s=0.02)
        second = sup.pid("driver_kinova_gen3")
    summary = sup.result
    rep = summary.nodes["driver_kinova_gen3"]
    assert rep.starts == 2 and rep.exits == [-signal.SIGKILL, 0] and rep.failed
    assert summary.exit_code == 1
    texts = [text for _, node, text in summary.events if node == "driver_kinova_gen3"]
    assert "ended: killed by SIGKILL" in texts
    assert "liveliness lost" in texts
    assert "restarting in 0.2 s (1/1)" in texts
    assert not alive(first) and not alive(second)


def test_a_node_that_fails_at_start_stops_the_run(tmp_path):
    profile = tmp_path / "kinova_gen3.yaml"
    text = (REPO / "configs" / "robots" / "kinova_gen3.yaml").read_text()
    urdf = REPO / "xcontrol" / "robots" / "descriptions" / "kinova_gen3.urdf"
    profile.write_text(text.replace("file: kinova_gen3.urdf", f"file: {urdf}"))
    data = light(free_port(), robots=("kinova_gen3", "tiago_dual"),
                 supervisor={"on_failure": "stop", "grace_s": 1.0})
    data["robots"]["kinova_gen3"]["profile"] = str(profile)
    cfg = parse_config(data, "light.yaml")
    profile.unlink()   # valid when checked, gone when the node starts
    with Supervisor(cfg, mock=True) as sup:
        sup.run(duration_s=30.0)
    summary = sup.result
    bad = summary.nodes["driver_kinova_gen3"]
    assert bad.exits == [1] and bad.failed
    assert summary.exit_code == 1
    texts = [t for _, n, t in summary.events]
    assert "ended: exit status 1" in texts
    assert any("failed; stopping (supervisor.on_failure: stop)" in t for t in texts)
    for rep in summary.nodes.values():
        assert not alive(rep.pid)


def _write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "light.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _xcontrol_up(path: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "xcontrol", "up", "--config", str(path),
                             "--mock"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, cwd=REPO)


def test_xcontrol_up_stops_on_sigint_and_leaves_no_process_after_a_crash(tmp_path):
    path = _write(tmp_path, light(free_port(), robots=("kinova_gen3", "tiago_dual")))
    proc = _xcontrol_up(path)
    try:
        assert wait_until(lambda: len(node_pids(proc.pid)) == 2, 60.0, poll_s=0.05)
        time.sleep(1.0)
        victim = node_pids(proc.pid)[0]
        os.kill(victim, signal.SIGKILL)                  # a node crashes
        time.sleep(0.5)
        everyone = descendants(proc.pid)
        proc.send_signal(signal.SIGINT)                  # Ctrl-C
        out, err = proc.communicate(timeout=30.0)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1, err[-2000:]             # a node failed
    assert "xcontrol up light: ran" in out and "killed by SIGKILL" in out
    assert "messages per key:" in out
    assert wait_until(lambda: not any(alive(p) for p in everyone + [victim]), 10.0)


def test_children_exit_on_their_own_when_the_supervisor_is_killed(tmp_path):
    path = _write(tmp_path, light(free_port()))
    log = tmp_path / "up.log"
    with log.open("w") as sink:
        # Output to a file, not a pipe: the orphaned children hold the pipe's write end, so
        # reading it to EOF would time the children's exit, not the supervisor's.
        proc = subprocess.Popen([sys.executable, "-m", "xcontrol", "up", "--config", str(path),
                                 "--mock"], stdout=sink, stderr=sink, cwd=REPO)
        everyone: list[int] = []
        try:
            assert wait_until(lambda: len(node_pids(proc.pid)) == 1, 60.0, poll_s=0.05)
            time.sleep(1.0)
            everyone = descendants(proc.pid)
            proc.kill()                                  # SIGKILL: no clean-up runs
            proc.wait(timeout=10.0)
            gone = wait_until(lambda: not any(alive(p) for p in everyone), 15.0)
            left = {p: _cmdline(p) for p in everyone if alive(p)}
        finally:
            if proc.poll() is None:
                proc.kill()
            for pid in everyone:                         # never leak into later tests
                with contextlib.suppress(OSError):
                    os.kill(pid, signal.SIGKILL)
    assert gone, f"still alive after the supervisor died: {left}\n{log.read_text()[-3000:]}"


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()[:200]
    except OSError:
        return "?"


def test_up_refuses_a_non_positive_duration():
    from xcontrol.errors import ConfigError

    cfg = parse_config(light(free_port()), "light.yaml")
    with pytest.raises(ConfigError, match=r"--duration must be > 0 \[s\], got 0"):
        up(cfg, mock=True, duration=0)
