"""``xcontrol bench train``: what a training run costs on this machine, without running it.

Times ``--steps`` optimisation steps (after ``--warmup``) of ``xcontrol train`` on a fresh model
of ``--config``, and of ``xcontrol add-robot`` fitting ``--robot`` into ``--checkpoint`` (afresh
when the checkpoint has it, as ``--replace`` does), each at its config's thread count. It also
times one held-out evaluation. The projected wall time is the median step time x the config's
steps plus one evaluation per ``eval.every`` steps; checkpoint writes are not counted.
It also counts the floating-point operations of one step (``torch.utils.flop_counter``) and
times a large float32 matrix product at the same thread count: their ratio, times the steps, is
the compute floor, the wall time if every operation ran at that rate. A floor above a target
means no code change meets it on this CPU; only a cheaper recipe or a faster CPU does.
Targets: the default config trains in <= 45 min and ``add-robot`` runs in <= 10 min
on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

HELP = "seconds per training step and the projected wall time of train and add-robot"

_CONFIGS = Path(__file__).resolve().parents[2] / "configs" / "train"
#: Issue 3's training-time targets [min].
TARGET_TRAIN_MIN = 45.0
TARGET_ADD_ROBOT_MIN = 10.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", type=Path, default=_CONFIGS / "default.yaml",
                   help="training config (default: configs/train/default.yaml)")
    p.add_argument("--adapt-config", type=Path, default=_CONFIGS / "add_robot.yaml",
                   help="add-robot config (default: configs/train/add_robot.yaml)")
    p.add_argument("--checkpoint", type=Path, help="latent checkpoint for add-robot "
                   "(default: shipped)")
    p.add_argument("--robot", default="talos", help="robot add-robot fits (default: talos)")
    p.add_argument("--steps", type=int, default=10, help="timed steps per run (default 10)")
    p.add_argument("--warmup", type=int, default=2, help="untimed steps first (default 2)")
    p.add_argument("--no-add-robot", action="store_true", help="time xcontrol train only")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _time_steps(trainer: Any, steps: int, warmup: int) -> dict[str, float]:
    for _ in range(warmup):
        trainer.step()
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        trainer.step()
        times.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    trainer.evaluate()
    return {"s_per_step_p50": statistics.median(times), "s_per_step_max": max(times),
            "eval_s": time.perf_counter() - t0}


def _step_gflop(trainer: Any) -> float:
    """Floating-point operations of one more optimisation step [GFLOP] (forward + backward)."""
    from torch.utils.flop_counter import FlopCounterMode

    with FlopCounterMode(display=False) as counter:
        trainer.step()
    return counter.get_total_flops() / 1e9


def matmul_gflop_s(repeats: int = 5) -> float:
    """Median rate of a (2048 x 1024) @ (1024 x 1024) float32 product at the current torch
    thread count [GFLOP/s]: about what this CPU's dense layers can reach."""
    import torch

    a, b = torch.randn(2048, 1024), torch.randn(1024, 1024)
    a @ b
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2 * 2048 * 1024 * 1024 / statistics.median(times) / 1e9


def _projection(timed: dict[str, float], cfg: Any, target_min: float, gflop: float,
                peak: float) -> dict[str, Any]:
    evals = cfg.steps // cfg.eval.every + 1
    wall_s = timed["s_per_step_p50"] * cfg.steps + timed["eval_s"] * evals
    floor_min = gflop * cfg.steps / peak / 60.0
    return {"steps": cfg.steps, "threads": cfg.threads,
            "s_per_step_p50": round(timed["s_per_step_p50"], 4),
            "s_per_step_max": round(timed["s_per_step_max"], 4),
            "eval_s": round(timed["eval_s"], 3),
            "projected_wall_s": round(wall_s, 3),
            "projected_wall_min": round(wall_s / 60.0, 2), "target_min": target_min,
            "within_target": wall_s / 60.0 <= target_min,
            "gflop_per_step": _sig(gflop),
            "gflop_per_s": _sig(gflop / timed["s_per_step_p50"]),
            "matmul_gflop_per_s": _sig(peak),
            "compute_floor_min": _sig(floor_min),
            "floor_within_target": floor_min <= target_min}


def _sig(x: float) -> float:
    """``x`` to 4 significant digits (tiny configs do a few MFLOP per step)."""
    return float(f"{x:.4g}")


def _measure(trainer: Any, cfg: Any, target_min: float, steps: int, warmup: int
             ) -> dict[str, Any]:
    timed = _time_steps(trainer, steps, warmup)
    return _projection(timed, cfg, target_min, _step_gflop(trainer), matmul_gflop_s())


def run(args: argparse.Namespace) -> int:
    import torch

    from xcontrol.errors import ConfigError
    from xcontrol.model.checkpoint import load_checkpoint
    from xcontrol.retarget.latent import default_checkpoint
    from xcontrol.robots.catalog import load_robot
    from xcontrol.schema import build, load_yaml
    from xcontrol.training.config import AdaptConfig, load_train_config
    from xcontrol.training.data import HumanData
    from xcontrol.training.latent import LatentTrainer, adapt_trainer, new_model

    if args.steps < 1 or args.warmup < 0:
        raise ConfigError(f"--steps must be >= 1 and --warmup >= 0, got {args.steps} and "
                          f"{args.warmup}")
    for path in [args.config] + ([] if args.no_add_robot else [args.adapt_config]):
        if not path.is_file():
            raise ConfigError(f"{path}: no such config file")
    out: dict[str, Any] = {"benchmark": "train", "timed_steps": args.steps}

    cfg = load_train_config(args.config)
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    robots = {n: load_robot(n) for n in cfg.robots}
    trainer = LatentTrainer(new_model(cfg, robots), robots, list(cfg.robots), cfg,
                            HumanData(cfg.human_data, cfg.seed))
    out["train"] = {"config": str(args.config),
                    **_measure(trainer, cfg, TARGET_TRAIN_MIN, args.steps, args.warmup)}

    if not args.no_add_robot:
        acfg = build(AdaptConfig, load_yaml(args.adapt_config), f"{args.adapt_config}:")
        if acfg.threads > 0:
            torch.set_num_threads(acfg.threads)
        ck = args.checkpoint or default_checkpoint()
        new = load_robot(args.robot)
        adapt = adapt_trainer(load_checkpoint(ck, kind="latent")[0], new, acfg)
        out["add_robot"] = {"config": str(args.adapt_config), "checkpoint": str(ck),
                            "robot": new.name,
                            **_measure(adapt, acfg, TARGET_ADD_ROBOT_MIN, args.steps,
                                       args.warmup)}

    if args.json:
        sys.stdout.write(json.dumps(out, indent=2) + "\n")
    else:
        for key in ("train", "add_robot"):
            if key in out:
                r = out[key]
                sys.stdout.write(
                    f"{key}: {r['s_per_step_p50']:.3f} s/step (median of {args.steps}, "
                    f"{r['threads']} thread(s)) x {r['steps']} steps -> "
                    f"{r['projected_wall_min']:.1f} min projected (target <= "
                    f"{r['target_min']:g} min: {'met' if r['within_target'] else 'NOT met'})\n"
                    f"  {r['gflop_per_step']:.1f} GFLOP/step at {r['gflop_per_s']:.1f} GFLOP/s; "
                    f"a large matmul runs at {r['matmul_gflop_per_s']:.1f} GFLOP/s here, so "
                    f"the compute floor is {r['compute_floor_min']:.1f} min\n")
    return 0
