"""``xcontrol bench bus``: message codec cost, per-hop latency and throughput on loopback.

Two Zenoh peer sessions in this process, meshed on 127.0.0.1 with multicast off, exactly as
nodes are. A hop is one :class:`~xcontrol.bus.session.Publisher.put` (stamp + encode + send) until
the receiving :class:`~xcontrol.bus.session.Subscriber` has the decoded message; both ends read the
same monotonic clock, so the latency is ``receive time - t_ns``. Measured:

* codec: encode and decode time of a 14-DoF :class:`JointTarget` and a :class:`HumanPose` [µs];
* latency: one message in flight at a time, p50/p99/max [ms], per message type;
* throughput: JointTargets published back to back for ``--seconds`` with the target preset
  (congestion control DROP): puts per second, and messages per second received and decoded;
* e-stop under a flood: EStops (preset ESTOP) every 10 ms while another thread floods targets,
  p50/p99/max [ms];
* paced hops, as nodes see them: a HumanPose every 1/30 s with both ends asleep in between,
  (a) to a subscriber in this process and (b) to a probe *process* of its own (the
  pipeline's hop probe, :func:`hop_probe`); (c) Zenoh's own floor for that hop: the same
  paced puts of a payload of the same size through plain zenoh-python (a publisher with the
  pose's QoS, a callback subscriber in a probe process; no xcontrol code on either side); and
  (d) the operating system's floor for any cross-process hop: an 8-byte write to a pipe that
  another process is blocked reading, paced the same way.

The back-to-back latency (both sessions in one process, the next message sent as soon as the
last arrived) is the bus's best case. Between node processes that sleep between messages each
hop also pays for waking the receiving process and Zenoh's runtime threads in it: the paced
cross-process figure, which (c) and (d) bound from below: what (b) costs above (c) is
xcontrol's, what (c) costs above (d) is Zenoh's.

Example: ``xcontrol bench bus --json``
"""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
import threading
import time
import timeit
from collections.abc import Iterator
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:  # The CLI imports every bench module; zenoh and numpy load in run().
    from xcontrol.bus.keys import Keys
    from xcontrol.bus.messages import EStop, HumanPose, JointTarget, Message
    from xcontrol.bus.qos import QoS
    from xcontrol.bus.session import Publisher

HELP = "bus: codec cost, per-hop latency p50/p99 and throughput between two loopback sessions"

_N_DOF = 14


def _at_least_10(text: str) -> int:
    value = int(text)
    if value < 10:
        raise argparse.ArgumentTypeError(f"must be >= 10, got {value}")
    return value


def _non_negative(text: str) -> int:
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--count", type=_at_least_10, default=2000,
                        help="latency samples per message type (default 2000)")
    parser.add_argument("--paced", type=_non_negative, default=150,
                        help="paced-hop samples (in process, to another process, plain "
                             "zenoh-python, pipe floor) "
                             "at 30 Hz; 0 skips them (default 150, about 5 s each)")
    parser.add_argument("--seconds", type=_positive, default=1.0,
                        help="duration of the throughput and flood runs [s] (default 1)")


def _target() -> JointTarget:
    import numpy as np

    from xcontrol.bus.messages import JointTarget

    return JointTarget(robot="tiago_dual", positions=np.linspace(-1.0, 1.0, _N_DOF),
                       velocities=np.zeros(_N_DOF), names_hash=0x5EED)


def _pose() -> HumanPose:
    import numpy as np

    from xcontrol.bus.messages import HumanPose

    rng = np.random.default_rng(0)
    return HumanPose(source="cam0", keypoints=rng.normal(size=(14, 3)),
                     confidence=rng.uniform(size=14))


def _codec_us(msg: Message) -> dict[str, float]:
    from xcontrol.bus.messages import decode, encode

    stamped = encode(msg, t_ns=time.monotonic_ns(), seq=1, sender="bench")
    number = 5000
    enc = min(timeit.repeat(lambda: encode(msg, t_ns=1, seq=1, sender="bench"),
                            number=number, repeat=5)) / number
    dec = min(timeit.repeat(lambda: decode(stamped, type(msg)), number=number,
                            repeat=5)) / number
    return {"encode_us": enc * 1e6, "decode_us": dec * 1e6, "total_us": (enc + dec) * 1e6,
            "bytes": float(len(stamped))}


def _percentiles(samples_ns: list[int]) -> dict[str, float]:
    import numpy as np

    if not samples_ns:
        return {"n": 0.0, "p50_ms": float("nan"), "p99_ms": float("nan"),
                "max_ms": float("nan")}
    a = np.asarray(samples_ns, dtype=np.float64) / 1e6
    return {"n": float(a.size), "p50_ms": float(np.percentile(a, 50)),
            "p99_ms": float(np.percentile(a, 99)), "max_ms": float(a.max())}


def _latency(tx: Any, rx: Any, key: str, msg: Message, qos: QoS, count: int) -> dict[str, float]:
    from xcontrol.bus.session import Publisher, Subscriber

    samples: list[int] = []
    arrived = threading.Event()

    def on_message(m: Message) -> None:
        samples.append(time.monotonic_ns() - m.t_ns)
        arrived.set()

    lost = 0
    with Subscriber(rx, key, type(msg), on_message), \
            Publisher(tx, key, type(msg), sender="bench", qos=qos) as pub:
        pub.wait_matched(2.0)
        for i in range(count + count // 10):
            arrived.clear()
            pub.put(msg)
            if not arrived.wait(1.0):
                lost += 1
            if i == count // 10 - 1:
                samples.clear()  # The first tenth warms up.
    out = _percentiles(samples)
    out["lost"] = float(lost)
    return out


def _throughput(tx: Any, rx: Any, key: str, seconds: float) -> dict[str, float]:
    from xcontrol.bus.messages import JointTarget
    from xcontrol.bus.qos import TARGET
    from xcontrol.bus.session import Publisher, Subscriber

    received = [0]

    def on_message(m: Message) -> None:
        del m  # Counted only.
        received[0] += 1

    msg = _target()
    with Subscriber(rx, key, JointTarget, on_message), \
            Publisher(tx, key, JointTarget, sender="bench", qos=TARGET) as pub:
        pub.wait_matched(2.0)
        sent = 0
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            pub.put(msg)
            sent += 1
        elapsed = time.perf_counter() - t0
        time.sleep(0.2)  # Let the last messages arrive.
    return {"sent_per_s": sent / elapsed, "received_per_s": received[0] / elapsed,
            "delivered_fraction": received[0] / max(sent, 1)}


def _estop_under_flood(tx: Any, rx: Any, keys: Keys, seconds: float) -> dict[str, float]:
    from xcontrol.bus.messages import EStop, JointTarget
    from xcontrol.bus.qos import ESTOP, TARGET
    from xcontrol.bus.session import Publisher, Subscriber

    samples: list[int] = []
    flood_key = keys.target("tiago_dual")
    stop = threading.Event()
    flooded = [0]

    def on_estop(m: EStop) -> None:
        samples.append(time.monotonic_ns() - m.t_ns)

    def on_target(m: JointTarget) -> None:
        del m  # The flood only loads the receiver.

    def flood(pub: Publisher[JointTarget]) -> None:
        msg = _target()
        while not stop.is_set():
            pub.put(msg)
            flooded[0] += 1

    with Subscriber(rx, keys.estop(), EStop, on_estop), \
            Subscriber(rx, flood_key, JointTarget, on_target), \
            Publisher(tx, keys.estop(), EStop, sender="bench", qos=ESTOP) as estop, \
            Publisher(tx, flood_key, JointTarget, sender="bench", qos=TARGET) as targets:
        estop.wait_matched(2.0)
        targets.wait_matched(2.0)
        thread = threading.Thread(target=flood, args=(targets,), daemon=True)
        thread.start()
        sent = 0
        try:
            t0 = time.perf_counter()
            while time.perf_counter() - t0 < seconds:
                estop.put(EStop(engage=sent % 2 == 0, reason="bench"))
                sent += 1
                time.sleep(0.01)
            elapsed = time.perf_counter() - t0
        finally:
            stop.set()
            thread.join(2.0)
        time.sleep(0.1)
    out = _percentiles(samples)
    out["lost"] = float(sent - len(samples))
    out["flood_per_s"] = flooded[0] / elapsed
    return out


def hop_probe(bus: Any, keys: dict[str, str], conn: Any) -> None:
    """The hop probe (run as a spawned process): record ``rx - t_ns`` [ns] of every message on
    ``keys`` (``pose``/``target``/``applied`` -> key) until ``conn`` says stop, then send
    ``{kind: [ns, ...]}`` back. Sends ``"ready"`` once subscribed."""
    from xcontrol.bus import messages as msgs
    from xcontrol.bus.session import Subscriber, open_session

    types = {"pose": msgs.HumanPose, "target": msgs.JointTarget,
             "applied": msgs.AppliedCommand}
    got: dict[str, list[int]] = {k: [] for k in keys}

    def recorder(kind: str) -> Any:
        out = got[kind]

        def on_message(m: Any) -> None:
            out.append(time.monotonic_ns() - m.t_ns)
        return on_message

    with open_session(bus) as session:
        subs = [Subscriber(session, key, types[kind], recorder(kind))
                for kind, key in keys.items()]
        conn.send("ready")
        conn.recv()
        for sub in subs:
            sub.close()
    conn.send(got)


#: Rate of the paced measurements [Hz] (a camera's).
PACED_HZ = 30.0


@contextlib.contextmanager
def _child(target: Any, args: tuple, name: str) -> Iterator[Any]:
    """A spawned daemon process ``target(*args, conn)``; yields this end of ``conn`` and joins
    (or kills) the process on the way out."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    conn, child = ctx.Pipe()
    proc = ctx.Process(target=target, name=name, daemon=True, args=(*args, child))
    proc.start()
    try:
        yield conn
    finally:
        proc.join(5.0)
        if proc.is_alive():
            proc.kill()
            proc.join()


def _expect(conn: Any, timeout_s: float, what: str, ready: bool = False) -> Any:
    """The next message on ``conn`` (``"ready"`` when ``ready``), or RuntimeError naming
    ``what`` after ``timeout_s`` [s]."""
    if not conn.poll(timeout_s):
        raise RuntimeError(f"the {what} process did not {'start' if ready else 'report'}")
    got = conn.recv()
    if ready and got != "ready":
        raise RuntimeError(f"the {what} process did not start")
    return got


def _lost(samples: list[int], sent: int, warm: int) -> dict[str, float]:
    """Percentiles of ``samples`` [ns] after the first ``warm``, and how many of ``sent`` never
    arrived."""
    out = _percentiles(samples[warm:])
    out["lost"] = float(sent - len(samples))
    return out


def _paced(tx: Any, rx: Any, port: int, keys: Keys, count: int) -> dict[str, dict[str, float]]:
    """HumanPose hops every 1/PACED_HZ s: to ``rx`` in this process and to a probe process
    joining the sessions on ``port``, both recording every message."""
    from xcontrol.bus.qos import POSE
    from xcontrol.bus.session import Publisher, Subscriber
    from xcontrol.testing import loopback_config

    key = keys.human_pose("paced")
    warm = count // 10
    local: list[int] = []
    bus = loopback_config(port, listen=False, namespace="bench")
    with _child(hop_probe, (bus, {"pose": key}), "xcontrol-bench-bus-probe") as conn:
        _expect(conn, 60.0, "bus probe", ready=True)
        msg = _pose()
        with Subscriber(rx, key, type(msg),
                        lambda m: local.append(time.monotonic_ns() - m.t_ns)), \
                Publisher(tx, key, type(msg), sender="bench", qos=POSE) as pub:
            pub.wait_matched(5.0)
            time.sleep(0.5)      # the probe's subscription reaches every session
            for _ in range(count + warm):
                pub.put(msg)
                time.sleep(1.0 / PACED_HZ)
        conn.send("stop")
        remote = _expect(conn, 30.0, "bus probe")["pose"]
    return {"in_process": _lost(local, count + warm, warm),
            "cross_process": _lost(remote, count + warm, warm)}


def _raw_probe(bus: Any, key: str, conn: Any) -> None:
    """Child of :func:`_raw_zenoh`: a plain zenoh-python callback subscriber on ``key`` that
    records ``rx - t_ns`` [ns], ``t_ns`` being the payload's first 8 bytes (little endian)."""
    import zenoh

    got: list[int] = []

    def on_sample(sample: Any) -> None:
        now = time.monotonic_ns()
        got.append(now - int.from_bytes(sample.payload.to_bytes()[:8], "little"))

    session = zenoh.open(bus.to_zenoh())
    try:
        sub = session.declare_subscriber(key, on_sample)
        conn.send("ready")
        conn.recv()
        sub.undeclare()
    finally:
        session.close()
    conn.send(got)


def _raw_zenoh(tx: Any, port: int, keys: Keys, count: int, size: int) -> dict[str, float]:
    """Zenoh's floor for a paced cross-process hop: ``size``-byte payloads stamped with
    ``time.monotonic_ns()`` put every 1/PACED_HZ s by a plain zenoh publisher (the pose QoS)
    on session ``tx`` to a plain callback subscriber in a probe process joining on ``port``."""
    from xcontrol.bus.qos import POSE
    from xcontrol.testing import loopback_config

    key = keys.human_pose("raw")
    warm = count // 10
    bus = loopback_config(port, listen=False, namespace="bench")
    with _child(_raw_probe, (bus, key), "xcontrol-bench-bus-raw") as conn:
        _expect(conn, 60.0, "raw zenoh probe", ready=True)
        pub = tx.declare_publisher(key, **POSE.publisher_options())
        try:
            time.sleep(1.0)      # the probe's subscription reaches this session
            pad = bytes(max(size - 8, 0))
            for _ in range(count + warm):
                pub.put(time.monotonic_ns().to_bytes(8, "little") + pad)
                time.sleep(1.0 / PACED_HZ)
        finally:
            pub.undeclare()
        conn.send("stop")
        got = _expect(conn, 30.0, "raw zenoh probe")
    return _lost(got, count + warm, warm)


def _pipe_reader(data: Any, conn: Any) -> None:
    """Child of :func:`_pipe_wake`: read 8-byte send times until a zero, report the delays."""
    got: list[int] = []
    while True:
        raw = data.recv_bytes()
        now = time.monotonic_ns()
        sent = int.from_bytes(raw, "little")
        if not sent:
            break
        got.append(now - sent)
    conn.send(got)


def _pipe_wake(count: int) -> dict[str, float]:
    """The OS floor of a paced cross-process hop: an 8-byte pipe write to a reader process
    blocked in ``read``."""
    import multiprocessing as mp

    ctx = mp.get_context("spawn")
    data_r, data_w = ctx.Pipe(duplex=False)
    with _child(_pipe_reader, (data_r,), "xcontrol-bench-bus-pipe") as conn:
        time.sleep(0.3)
        warm = count // 10
        for _ in range(count + warm):
            data_w.send_bytes(time.monotonic_ns().to_bytes(8, "little"))
            time.sleep(1.0 / PACED_HZ)
        data_w.send_bytes((0).to_bytes(8, "little"))
        got = _expect(conn, 30.0, "pipe reader")
    return _percentiles(got[warm:])


def measure(count: int, seconds: float, paced: int = 150) -> dict[str, Any]:
    """Run every measurement and return the results (see the module docstring)."""
    from xcontrol.bus.keys import Keys
    from xcontrol.bus.qos import POSE, TARGET
    from xcontrol.testing import free_port, loopback_sessions

    keys = Keys("bench")
    result: dict[str, Any] = {
        "codec": {"JointTarget14": _codec_us(_target()), "HumanPose": _codec_us(_pose())}}
    port = free_port()
    with loopback_sessions(2, namespace="bench", port=port) as (tx, rx):
        result["latency"] = {
            "JointTarget14": _latency(tx, rx, keys.target("tiago_dual"), _target(), TARGET,
                                      count),
            "HumanPose": _latency(tx, rx, keys.human_pose("cam0"), _pose(), POSE, count)}
        result["throughput_JointTarget14"] = _throughput(tx, rx, keys.target("kinova_gen3"),
                                                         seconds)
        result["estop_under_flood"] = _estop_under_flood(tx, rx, keys, seconds)
        if paced:
            result["paced_HumanPose"] = _paced(tx, rx, port, keys, paced)
            result["paced_raw_zenoh"] = _raw_zenoh(
                tx, port, keys, paced, int(result["codec"]["HumanPose"]["bytes"]))
    if paced:
        result["paced_pipe_wake"] = _pipe_wake(paced)
    return result


def _report(r: dict[str, Any]) -> str:
    lines = ["bus benchmark (two sessions in one process, loopback TCP)", "codec [µs]:"]
    for name, c in r["codec"].items():
        lines.append(f"  {name:14s} encode {c['encode_us']:6.2f}  decode {c['decode_us']:6.2f}  "
                     f"total {c['total_us']:6.2f}  ({c['bytes']:.0f} bytes)")
    lines.append("per-hop latency, one in flight [ms]:")
    for name, s in r["latency"].items():
        lines.append(f"  {name:14s} p50 {s['p50_ms']:.3f}  p99 {s['p99_ms']:.3f}  "
                     f"max {s['max_ms']:.3f}  (n={s['n']:.0f}, lost {s['lost']:.0f})")
    t = r["throughput_JointTarget14"]
    lines.append(f"throughput JointTarget14: {t['sent_per_s']:.0f} puts/s, "
                 f"{t['received_per_s']:.0f} received/s ({100 * t['delivered_fraction']:.1f} %)")
    e = r["estop_under_flood"]
    lines.append(f"e-stop under a flood of {e['flood_per_s']:.0f} targets/s [ms]: "
                 f"p50 {e['p50_ms']:.3f}  p99 {e['p99_ms']:.3f}  max {e['max_ms']:.3f}  "
                 f"(n={e['n']:.0f}, lost {e['lost']:.0f})")
    if "paced_HumanPose" in r:
        lines.append(f"paced hops, one HumanPose every {1000 / PACED_HZ:.1f} ms, receivers asleep "
                     "in between [ms]:")
        for label, s in (("in this process", r["paced_HumanPose"]["in_process"]),
                         ("to another process", r["paced_HumanPose"]["cross_process"]),
                         ("plain zenoh-python", r["paced_raw_zenoh"]),
                         ("OS floor (pipe wake)", r["paced_pipe_wake"])):
            lost = f", lost {s['lost']:.0f}" if "lost" in s else ""
            lines.append(f"  {label:20s} p50 {s['p50_ms']:.3f}  p99 {s['p99_ms']:.3f}  "
                         f"max {s['max_ms']:.3f}  (n={s['n']:.0f}{lost})")
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    """Entry point of ``xcontrol bench bus``."""
    result = measure(args.count, args.seconds, args.paced)
    sys.stdout.write(json.dumps(result) + "\n" if args.json else _report(result))
    return 0
