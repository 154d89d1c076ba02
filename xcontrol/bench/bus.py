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
  p50/p99/max [ms].

Both sessions share one Python process (and its GIL), so the figures are an upper bound for the
latency between two node processes.

Example: ``xcontrol bench bus --json``
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time
import timeit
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


def _positive(text: str) -> float:
    value = float(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {value}")
    return value


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--count", type=_at_least_10, default=2000,
                        help="latency samples per message type (default 2000)")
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


def measure(count: int, seconds: float) -> dict[str, Any]:
    """Run every measurement and return the results (see the module docstring)."""
    from xcontrol.bus.keys import Keys
    from xcontrol.bus.qos import POSE, TARGET
    from xcontrol.testing import loopback_sessions

    keys = Keys("bench")
    result: dict[str, Any] = {
        "codec": {"JointTarget14": _codec_us(_target()), "HumanPose": _codec_us(_pose())}}
    with loopback_sessions(2, namespace="bench") as (tx, rx):
        result["latency"] = {
            "JointTarget14": _latency(tx, rx, keys.target("tiago_dual"), _target(), TARGET,
                                      count),
            "HumanPose": _latency(tx, rx, keys.human_pose("cam0"), _pose(), POSE, count)}
        result["throughput_JointTarget14"] = _throughput(tx, rx, keys.target("kinova_gen3"),
                                                         seconds)
        result["estop_under_flood"] = _estop_under_flood(tx, rx, keys, seconds)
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
    return "\n".join(lines) + "\n"


def run(args: argparse.Namespace) -> int:
    """Entry point of ``xcontrol bench bus``."""
    result = measure(args.count, args.seconds)
    sys.stdout.write(json.dumps(result) + "\n" if args.json else _report(result))
    return 0
