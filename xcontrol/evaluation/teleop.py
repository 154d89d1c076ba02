"""``xcontrol eval teleop``: does the robot follow the person, end to end, on a simulated clock?

A motion is replayed at a deployment's input rate (30 Hz by default) through the retarget node's
own per-frame code (:class:`~xcontrol.nodes.retarget.RetargetPlan`, with its temporal
consistency), and every published target goes to a :class:`~xcontrol.control.host.DriverHost`
built exactly as a driver node builds it (:func:`~xcontrol.nodes.driver.build_host`: the
profile's limits, the safety shield with the robot's keep-out volumes, Ruckig) over the mock
driver, ticking at the host rate (250 Hz by default). Nothing runs in real time: one
:class:`~xcontrol.control.timing.FakeClock` drives the host, the mock and the frame times, so the
figures are the same on every machine.

Per (motion, robot) it reports:

* ``targets``: targets offered to the host (one per input frame with a retarget output).
* ``applied_pct``: targets the host took, as they were or projected onto the feasible set [%].
* ``projected_pct``: targets the shield projected (a little outside the keep-out margin or a
  little over a step bound) [%].
* ``refused``: refused targets by reason (``jump``, ``workspace``, ``stale``, ...).
* ``stale_holds``: times the host went STALE between the first accepted target and the last.
* ``held_pct``: host ticks after the first accepted target that were not following [%].
* ``max_step_over_vmax``: the largest per-frame joint step of the published targets as a
  multiple of the joint's velocity limit times the frame period (<= 1: followable) [-].
* ``wrist_err_rms_m`` / ``wrist_err_p95_m``: wrist (end-effector keypoint) distance between the
  published target and the unconstrained retarget output of the same frame, over the arms the
  robot follows [m].
* ``applied_err_rms_m``: wrist distance between the command the host applied each tick and an
  ideal follower (Ruckig on the unconstrained targets, limited only by velocity, acceleration
  and jerk, no shield) [m].
* ``reached_s``: from the first target until the robot's commanded wrist is within 5 cm of
  the published target: the approach from where the robot stood [s]. The error figures below
  and the two above count from then.
* ``limb_deg_model`` / ``nds_model``, ``limb_deg_applied`` / ``nds_applied``: limb angle [deg]
  and NDS [arm lengths] against the human over the followed segments, of the model's own
  per-frame output and of the command the robot was at each frame (``xcontrol eval retarget``'s
  metrics).
* ``applied_lag_rms_m`` / ``ideal_lag_rms_m``: how far behind the latest unconstrained target
  the applied command and the ideal follower are, wrist distance [m]. An operator faster than
  the robot makes both large; the first is what xcontrol adds on top of the robot's own limits.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from xcontrol.errors import XControlError
from xcontrol.human.motion import Motion
from xcontrol.representation.skeleton import ARM_KEYPOINTS

#: Input (camera or replay) rate of the deployments [Hz].
DEFAULT_INPUT_HZ = 30.0
#: Driver host rate of the shipped deployments [Hz].
DEFAULT_HOST_HZ = 250.0
#: The robot has reached the operator once its commanded wrist is this close to the published
#: target [m]; error figures start from then (before it, the robot is approaching from home).
REACHED_M = 0.05
#: The shipped deployments' mock servo (configs/demo.yaml).
DEFAULT_MOCK = {"lag_s": 0.02, "latency_ticks": 1}


@dataclass
class TeleopResult:
    """One (motion, robot) row of ``xcontrol eval teleop`` (see the module docstring)."""

    motion: str
    robot: str
    targets: int
    applied_pct: float
    projected_pct: float
    refused: dict[str, int]
    stale_holds: int
    held_pct: float
    max_step_over_vmax: float
    wrist_err_rms_m: float
    wrist_err_p95_m: float
    applied_err_rms_m: float
    applied_lag_rms_m: float = 0.0
    ideal_lag_rms_m: float = 0.0
    reached_s: float = math.nan
    limb_deg_model: float = math.nan
    nds_model: float = math.nan
    limb_deg_applied: float = math.nan
    nds_applied: float = math.nan
    segments: tuple[str, ...] = field(default_factory=tuple)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["segments"] = list(self.segments)
        for k in ("applied_pct", "projected_pct", "held_pct"):
            d[k] = round(float(d[k]), 2)
        for k in ("max_step_over_vmax", "wrist_err_rms_m", "wrist_err_p95_m",
                  "applied_err_rms_m", "applied_lag_rms_m", "ideal_lag_rms_m", "reached_s",
                  "limb_deg_model", "nds_model", "limb_deg_applied", "nds_applied"):
            d[k] = round(float(d[k]), 4)
        return d


def load_teleop_motion(spec: str) -> Motion:
    """A motion file, or ``synthetic`` (the demo's generated operator: the capture node's
    synthetic source with its defaults, 8 reaches, seed 0) or ``synthetic:SEED``."""
    from xcontrol.human.io import load_motion
    from xcontrol.human.synthetic import reaching_motion

    if spec == "synthetic" or spec.startswith("synthetic:"):
        _, _, seed = spec.partition(":")
        try:
            n = int(seed) if seed else 0
        except ValueError as e:
            raise XControlError(f"{spec!r}: the seed after 'synthetic:' must be an integer") from e
        return reaching_motion(8, DEFAULT_INPUT_HZ, n)
    return load_motion(spec)


def _wrists(model: object, q: np.ndarray, segments: Sequence[str]) -> np.ndarray:
    """(len(segments), 3) wrist keypoints of one pose [m], body frame."""
    kp = model.keypoints_single(q)  # type: ignore[attr-defined]
    names = model.keypoint_names  # type: ignore[attr-defined]
    return np.stack([kp[names.index(ARM_KEYPOINTS[s][2])] for s in segments])


def evaluate_teleop(motion: Motion, robots: Sequence[str], *,
                    segments: dict[str, tuple[str, ...]] | None = None,
                    input_hz: float = DEFAULT_INPUT_HZ, host_hz: float = DEFAULT_HOST_HZ,
                    checkpoint: Path | None = None, velocity_scale: float = 1.0
                    ) -> list[TeleopResult]:
    """Replay ``motion`` to ``robots`` through the retarget node and driver hosts.

    Args:
        motion: The human motion (resampled to ``input_hz``).
        robots: Target robots (profile names).
        segments: Per robot, the segments it follows (default: every segment it has).
        input_hz: The retarget node's input rate [Hz].
        host_hz: The driver hosts' rate [Hz].
        checkpoint: Latent checkpoint (default: the shipped one).
        velocity_scale: The deployment's ``limits.velocity_scale`` for every robot, in (0, 1].

    Returns:
        One :class:`TeleopResult` per robot.
    """
    import torch

    from xcontrol.capture.sources import MotionSource
    from xcontrol.control.host import HostConfig
    from xcontrol.control.smoothing import Smoother
    from xcontrol.control.timing import FakeClock
    from xcontrol.control.types import HostStatus, JointTarget
    from xcontrol.nodes.driver import DriverNodeConfig, LimitsConfig, build_host
    from xcontrol.nodes.retarget import RetargetConfig, RetargetPlan, RetargetSummary
    from xcontrol.robots.catalog import load_robot

    torch.set_num_threads(1)  # as the retarget node runs (one core, no spinning workers)
    if not (math.isfinite(input_hz) and 1.0 <= input_hz <= 1000.0):
        raise XControlError(f"input rate must be in [1, 1000] Hz, got {input_hz}")
    robots = tuple(robots)
    segments = dict(segments or {})
    limits = {r: LimitsConfig(velocity_scale=velocity_scale).apply(load_robot(r).limits)
              for r in robots}
    cfg = RetargetConfig(targets=robots, human="operator", checkpoint=checkpoint,
                         segments=segments,
                         velocity_limits={r: tuple(lim.velocity) for r, lim in limits.items()})
    plan = RetargetPlan(cfg)
    clock = FakeClock(0.0)
    hosts, models, ideal, followed, arms = {}, {}, {}, {}, {}
    for r in robots:
        ncfg = DriverNodeConfig(robot=r, driver={"type": "mock", **DEFAULT_MOCK},
                                host=HostConfig(rate_hz=host_hz, command_timeout_s=0.1),
                                limits=LimitsConfig(velocity_scale=velocity_scale))
        host, driver = build_host(ncfg, clock=clock)
        driver.connect()
        hosts[r] = host
        models[r] = load_robot(r)
        followed[r] = plan.followed[r]
        arms[r] = tuple(s for s in plan.followed[r] if s in ARM_KEYPOINTS)
        ideal[r] = Smoother(host.limits, host.dt)
    source = MotionSource(motion, rate_hz=input_hz)
    summary = RetargetSummary(published={r: 0 for r in robots})
    dt_in = 1.0 / input_hz
    ticks_per_frame = host_hz / input_hz
    stats = {r: {"targets": 0, "held": 0, "after": 0, "engaged": False, "holds0": 0,
                 "steps": [], "werr": [], "aerr": [], "alag": [], "ilag": [], "prev": None,
                 "raw_w": None, "ideal_seeded": False, "frames": [], "raw_q": [], "pub_q": [],
                 "app_q": [], "pub_w": None, "reached_s": math.nan, "reached": False,
                 "first_s": math.nan, "frame_reached": []}
             for r in robots}
    tick_budget = 0.0
    seq = 0
    while True:
        sample = source.read()
        if sample is None:
            break
        seq += 1
        got = set()
        frame = plan.human_frame(np.asarray(sample.keypoints), np.asarray(sample.confidence),
                                 summary, clock.now())
        if frame is not None:
            for r, q in frame.targets.items():
                st = stats[r]
                st["targets"] += 1
                got.add(r)
                st["frames"].append(seq - 1)
                st["raw_q"].append(frame.raw.get(r, q))
                st["pub_q"].append(q.copy())
                hosts[r].set_target(JointTarget(q=q, seq=seq))
                lim = hosts[r].limits
                if st["prev"] is not None:
                    st["steps"].append(float(np.max(np.abs(q - st["prev"])
                                                    / (lim.velocity * dt_in))))
                st["prev"] = q.copy()
                raw = frame.raw.get(r, q)
                if math.isnan(st["first_s"]):
                    st["first_s"] = clock.now()
                if arms[r]:
                    st["pub_w"] = _wrists(models[r], q, arms[r])
                    st["raw_w"] = _wrists(models[r], raw, arms[r])
                    st["werr"].extend(np.linalg.norm(
                        _wrists(models[r], q, arms[r]) - st["raw_w"], axis=1).tolist())
                sm = ideal[r]
                if not st["ideal_seeded"]:
                    sm.reset(hosts[r].driver.true_position)  # type: ignore[attr-defined]
                    st["ideal_seeded"] = True
                sm.set_target(np.clip(raw, lim.lower, lim.upper))
        tick_budget += ticks_per_frame
        n_ticks = int(tick_budget)
        tick_budget -= n_ticks
        for _ in range(n_ticks):
            for r in robots:
                host, st = hosts[r], stats[r]
                status = host.step()
                if st["ideal_seeded"]:
                    ideal[r].track()
                if not st["engaged"] and status is HostStatus.OK:
                    st["engaged"] = True
                    st["holds0"] = host.events["holds"]
                if st["engaged"]:
                    st["after"] += 1
                    if status is not HostStatus.OK:
                        st["held"] += 1
                    if arms[r]:
                        applied = _wrists(models[r], host.commanded[0], arms[r])
                        if not st["reached"] and np.linalg.norm(
                                applied - st["pub_w"], axis=1).max() < REACHED_M:
                            st["reached"] = True
                            st["reached_s"] = clock.now() - st["first_s"]
                        if not st["reached"]:
                            continue
                        best = _wrists(models[r], ideal[r].p, arms[r])
                        st["aerr"].extend(np.linalg.norm(applied - best, axis=1).tolist())
                        if st["raw_w"] is not None:
                            st["alag"].extend(np.linalg.norm(applied - st["raw_w"],
                                                             axis=1).tolist())
                            st["ilag"].extend(np.linalg.norm(best - st["raw_w"],
                                                             axis=1).tolist())
            clock.advance(1.0 / host_hz)
        for r in got:
            stats[r]["app_q"].append(hosts[r].commanded[0])
            stats[r]["frame_reached"].append(stats[r]["reached"] or not arms[r])
    human = source.motion
    results = []
    for r in robots:
        host, st = hosts[r], stats[r]
        n = max(st["targets"], 1)
        counters = host.counters()
        projected = counters.get("projected", 0)
        werr, aerr, alag, ilag = (np.asarray(st[k]) if st[k] else np.zeros(1)
                                  for k in ("werr", "aerr", "alag", "ilag"))
        acc = _accuracy(human, models[r], followed[r], st)
        results.append(TeleopResult(
            motion=motion.source, robot=r, targets=st["targets"],
            applied_pct=100.0 * counters["accepted"] / n,
            projected_pct=100.0 * projected / n,
            refused={k: v for k, v in host.rejected.items() if v},
            stale_holds=host.events["holds"] - st["holds0"] if st["engaged"] else 0,
            held_pct=100.0 * st["held"] / max(st["after"], 1),
            max_step_over_vmax=max(st["steps"], default=0.0),
            wrist_err_rms_m=float(np.sqrt(np.mean(werr ** 2))),
            wrist_err_p95_m=float(np.percentile(werr, 95)),
            applied_err_rms_m=float(np.sqrt(np.mean(aerr ** 2))),
            applied_lag_rms_m=float(np.sqrt(np.mean(alag ** 2))),
            ideal_lag_rms_m=float(np.sqrt(np.mean(ilag ** 2))),
            reached_s=st["reached_s"], segments=followed[r], **acc))
    return results


def _accuracy(human: Motion, model: object, segments: tuple[str, ...], st: dict
              ) -> dict[str, float]:
    """Limb angle [deg] and NDS [arm lengths] against the human, over the followed segments,
    of the model's own per-frame output and of what the robot was commanded at each frame."""
    import torch

    from xcontrol.representation import metrics
    from xcontrol.retarget.latent import human_motion_features

    nan = {"limb_deg_model": math.nan, "nds_model": math.nan, "limb_deg_applied": math.nan,
           "nds_applied": math.nan}
    keep = np.asarray(st["frame_reached"], dtype=bool)
    if not keep.any() or len(st["app_q"]) != len(st["frames"]):
        return nan
    idx = np.asarray(st["frames"])[keep]
    _, ref = human_motion_features(human.keypoints[idx], human.names, segments, human.source)
    ref = {s: f for s, f in ref.items() if s in segments}
    out = {}
    for key, rows in (("model", st["raw_q"]), ("applied", st["app_q"])):
        with torch.no_grad():
            feats = model.features(torch.as_tensor(  # type: ignore[attr-defined]
                np.stack(rows)[keep], dtype=torch.float32))
        feats = {s: f for s, f in feats.items() if s in ref}
        out[f"limb_deg_{key}"] = metrics.limb_angle_deg(ref, feats)
        out[f"nds_{key}"] = metrics.nds(ref, feats)
    return out


def _label(source: str) -> str:
    """A short name of a motion for the table: the file name, or ``synthetic:SEED``."""
    if source.startswith("synthetic reaching (seed="):
        return "synthetic:" + source[len("synthetic reaching (seed="):].split(",")[0]
    return Path(source).name if "/" in source else source[:28]


def format_table(results: Sequence[TeleopResult]) -> str:
    """The results as an aligned text table (one row per motion and robot)."""
    head = ("motion", "robot", "targets", "applied %", "projected %", "refused", "STALE",
            "held %", "step/vmax", "wrist rms m", "wrist p95 m", "applied rms m",
            "lag m (ideal)", "reached s", "limb deg model/applied", "NDS model/applied")
    rows = [head]
    for r in results:
        refused = ", ".join(f"{k} {v}" for k, v in sorted(r.refused.items())) or "-"
        rows.append((_label(r.motion), r.robot,
                     str(r.targets), f"{r.applied_pct:.1f}", f"{r.projected_pct:.1f}", refused,
                     str(r.stale_holds), f"{r.held_pct:.1f}", f"{r.max_step_over_vmax:.2f}",
                     f"{r.wrist_err_rms_m:.4f}", f"{r.wrist_err_p95_m:.4f}",
                     f"{r.applied_err_rms_m:.4f}",
                     f"{r.applied_lag_rms_m:.3f} ({r.ideal_lag_rms_m:.3f})",
                     f"{r.reached_s:.2f}",
                     f"{r.limb_deg_model:.1f} / {r.limb_deg_applied:.1f}",
                     f"{r.nds_model:.3f} / {r.nds_applied:.3f}"))
    widths = [max(len(row[i]) for row in rows) for i in range(len(head))]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True))
                     for row in rows)
