"""The models that ship with the package are the ones the README's commands make: the default
latent space (four robots end to end, talos added by embedding-only training, TIAGo++'s
embedding fine-tuned; at most 30 MB) from ``configs/train/default.yaml``, and a policy trained
on that latent space."""

from __future__ import annotations

from pathlib import Path

from xcontrol.model.checkpoint import load_checkpoint
from xcontrol.policy.runner import latent_core_sha256, load_policy
from xcontrol.retarget.latent import default_checkpoint
from xcontrol.schema import load_yaml
from xcontrol.training.config import load_train_config

_CONFIGS = Path(__file__).resolve().parents[1] / "configs" / "train"


def test_the_default_latent_space_is_the_default_config_plus_talos_and_a_tuned_tiago():
    path = default_checkpoint()
    assert path.stat().st_size <= 30 * 2**20
    model, meta = load_checkpoint(path, kind="latent")
    cfg = load_train_config(_CONFIGS / "default.yaml")
    assert tuple(meta["config"]["robots"]) == cfg.robots
    assert meta["steps"] == cfg.steps
    assert meta["config"]["loss"]["fk_consistency"] == cfg.loss.fk_consistency
    assert meta["config"]["loss"]["fk_omega"] == cfg.loss.fk_omega
    assert meta["config"]["model"]["embed_layers"] == cfg.model.embed_layers == \
        model.embed_layers
    assert [a["robot"] for a in meta["added_robots"]] == ["talos"]
    added = meta["added_robots"][0]["config"]
    adapt = load_yaml(_CONFIGS / "add_robot.yaml")
    assert added["steps"] == adapt["steps"]
    assert all(added["loss"][k] == v for k, v in adapt["loss"].items())
    assert model.robot_names == (*cfg.robots, "talos")
    # TIAGo++'s embedding is fine-tuned afterwards (README, "Default models").
    assert [a["robot"] for a in meta["fine_tuned_robots"]] == ["tiago_dual"]
    tuned = meta["fine_tuned_robots"][0]["config"]
    fine = load_yaml(_CONFIGS / "fine_tune_tiago.yaml")
    assert tuned["steps"] == fine["steps"] and tuned["lr_final"] == fine["lr_final"]
    assert all(tuned["loss"][k] == v for k, v in fine["loss"].items())


def test_the_shipped_policy_was_trained_on_the_shipped_latent_space():
    model, _ = load_checkpoint(default_checkpoint(), kind="latent")
    _, spec, _ = load_policy()
    assert spec.latent_core_sha256 == latent_core_sha256(model)
