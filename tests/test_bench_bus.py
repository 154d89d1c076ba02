"""``xcontrol bench bus`` runs end to end on a small count: every latency figure is measured on
messages that all arrived (no figures asserted: timings belong to the benchmark's run)."""

from __future__ import annotations

import math

from xcontrol.bench.bus import _report, measure


def test_bench_bus_measures_every_hop_kind_without_loss():
    r = measure(count=20, seconds=0.2, paced=10)
    for name in ("JointTarget14", "HumanPose"):
        assert r["latency"][name]["n"] == 20 and r["latency"][name]["lost"] == 0
    for kind in ("in_process", "cross_process"):
        s = r["paced_HumanPose"][kind]
        assert s["n"] == 10 and s["lost"] == 0
        assert 0 < s["p50_ms"] <= s["p99_ms"] <= s["max_ms"]
    raw = r["paced_raw_zenoh"]
    assert raw["n"] == 10 and raw["lost"] == 0 and 0 < raw["p50_ms"] <= raw["max_ms"]
    floor = r["paced_pipe_wake"]
    assert floor["n"] == 10 and math.isfinite(floor["p50_ms"]) and floor["p50_ms"] > 0
    text = _report(r)
    assert "to another process" in text and "plain zenoh-python" in text
    assert "OS floor" in text


def test_paced_hops_can_be_skipped():
    r = measure(count=10, seconds=0.1, paced=0)
    assert "paced_HumanPose" not in r and "paced_pipe_wake" not in r
    assert "paced_raw_zenoh" not in r
    assert "paced hops" not in _report(r)
