"""``xcontrol bench train`` on tiny configs: it times real steps of both runs and projects the
wall time from them."""

from __future__ import annotations

import io
import json

import pytest
import yaml

from xcontrol.cli import main
from xcontrol.training.config import BatchConfig, EvalConfig, ModelConfig, TrainConfig
from xcontrol.training.latent import train_latent
from xcontrol.training.progress import Progress

_BATCH = {"human": 48, "robot": 48, "triplets": 64, "temporal": 16}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bench_train")
    train = folder / "train.yaml"
    train.write_text(yaml.safe_dump({
        "robots": ["kinova_gen3"], "steps": 600, "threads": 1, "batch": _BATCH,
        "model": {"hidden": 32, "layers": 3}, "eval": {"every": 200, "poses": 32},
        "loss": {"fk_consistency": 1.0}}))
    adapt = folder / "adapt.yaml"
    adapt.write_text(yaml.safe_dump({"steps": 300, "threads": 1, "batch": _BATCH,
                                     "eval": {"every": 300, "poses": 32}}))
    ck = folder / "ck.pt"
    train_latent(TrainConfig(robots=("kinova_gen3",), steps=2, checkpoint_every=2,
                             batch=BatchConfig(**_BATCH), model=ModelConfig(hidden=32, layers=3),
                             eval=EvalConfig(every=2, poses=32)),
                 ck, progress=Progress(2, stream=io.StringIO()))
    return train, adapt, ck


def test_bench_train_projects_both_runs_from_timed_steps(tiny, capsys):
    train, adapt, ck = tiny
    assert main(["bench", "train", "--config", str(train), "--adapt-config", str(adapt),
                 "--checkpoint", str(ck), "--robot", "panda", "--steps", "3", "--warmup", "1",
                 "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["benchmark"] == "train" and out["timed_steps"] == 3
    for key, steps, evals, target in (("train", 600, 4, 45.0), ("add_robot", 300, 2, 10.0)):
        r = out[key]
        assert r["steps"] == steps and r["threads"] == 1 and r["target_min"] == target
        assert 0 < r["s_per_step_p50"] <= r["s_per_step_max"]
        expect = r["s_per_step_p50"] * steps + r["eval_s"] * evals
        # The fields are rounded (seconds per step to 1e-4, evaluation seconds to 1e-3).
        assert r["projected_wall_s"] == pytest.approx(expect, abs=0.04)
        assert r["projected_wall_min"] == pytest.approx(r["projected_wall_s"] / 60, abs=0.006)
        assert r["within_target"] == (r["projected_wall_min"] <= target)
        # FLOPs of a real step, and the floor they give at the measured matmul rate.
        assert r["gflop_per_step"] > 0 and r["matmul_gflop_per_s"] > 0
        assert r["gflop_per_s"] == pytest.approx(r["gflop_per_step"] / r["s_per_step_p50"],
                                                 rel=0.01)
        floor = r["gflop_per_step"] * steps / r["matmul_gflop_per_s"] / 60
        assert r["compute_floor_min"] == pytest.approx(floor, rel=0.01)
        assert r["floor_within_target"] == (r["compute_floor_min"] <= target)
    assert out["add_robot"]["robot"] == "panda"
    # Text form, train only.
    assert main(["bench", "train", "--config", str(train), "--steps", "1", "--warmup", "0",
                 "--no-add-robot"]) == 0
    text = capsys.readouterr().out
    assert text.startswith("train: ") and "add_robot" not in text and "x 600 steps" in text
    assert "GFLOP/step" in text and "compute floor" in text


def test_bench_train_names_a_missing_config(tmp_path, capsys):
    missing = tmp_path / "nope.yaml"
    assert main(["bench", "train", "--config", str(missing), "--no-add-robot"]) == 2
    assert "nope.yaml: no such config file" in capsys.readouterr().err
