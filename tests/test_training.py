"""Training the latent space on tiny configs: real behaviour, in seconds."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from xcontrol.errors import CheckpointError, ConfigError
from xcontrol.model.checkpoint import load_checkpoint
from xcontrol.retarget.latent import LatentRetargeter
from xcontrol.robots.catalog import load_robot
from xcontrol.training.config import (
    AdaptConfig,
    BatchConfig,
    EvalConfig,
    LossConfig,
    ModelConfig,
    TrainConfig,
    load_train_config,
)
from xcontrol.training.data import HumanData, featurize
from xcontrol.training.latent import LatentTrainer, add_robot, robot_spec, train_latent
from xcontrol.training.progress import Progress

_BATCH = BatchConfig(human=96, robot=96, triplets=256, temporal=32)
_MODEL = ModelConfig(hidden=48, layers=3)


class _Quiet:
    def write(self, s):
        pass

    def flush(self):
        pass


def _cfg(steps: int, **kw) -> TrainConfig:
    return TrainConfig(robots=("tiago_dual", "kinova_gen3"), steps=steps, checkpoint_every=steps,
                       batch=_BATCH, model=_MODEL, eval=EvalConfig(every=steps, poses=64),
                       loss=LossConfig(fk_consistency=1.0), **kw)


def _progress(total: int) -> Progress:
    return Progress(total, stream=_Quiet())


@pytest.mark.parametrize("mask_absent", [False, True])
def test_training_lowers_every_loss(mask_absent):
    from xcontrol.model.latent import LatentSpaceModel
    from xcontrol.representation.features import BODY_DIM
    from xcontrol.robots.catalog import load_robot

    torch.manual_seed(0)
    cfg = _cfg(80)
    robots = {n: load_robot(n) for n in cfg.robots}
    model = LatentSpaceModel(BODY_DIM, [robot_spec(robots[n]) for n in cfg.robots],
                             hidden=48, layers=3, mask_absent=mask_absent)
    trainer = LatentTrainer(model, robots, list(cfg.robots), cfg, HumanData(cfg.human_data, 0))
    history = [trainer.step() for _ in range(cfg.steps)]
    for key in ("triplet", "rec", "ltc", "temp", "fkc", "total"):
        first = np.mean([h[key] for h in history[:10]])
        last = np.mean([h[key] for h in history[-10:]])
        assert last < first, f"{key}: {first:.4f} -> {last:.4f}"
    ev = trainer.evaluate()
    assert set(ev) == {"tiago_dual", "kinova_gen3"}
    assert all(np.isfinite(v["limb_deg"]) for v in ev.values())


def test_fk_omega_weighs_the_ee_term_of_the_fk_consistency_loss_only():
    from dataclasses import replace

    from xcontrol.model.latent import LatentSpaceModel
    from xcontrol.representation.features import BODY_DIM

    def first_step(fk_omega):
        torch.manual_seed(0)
        cfg = _cfg(1)
        cfg = replace(cfg, loss=replace(cfg.loss, fk_omega=fk_omega))
        robots = {n: load_robot(n) for n in cfg.robots}
        model = LatentSpaceModel(BODY_DIM, [robot_spec(robots[n]) for n in cfg.robots],
                                 hidden=48, layers=3)
        return LatentTrainer(model, robots, list(cfg.robots), cfg,
                             HumanData(cfg.human_data, 0)).step()

    rot_only, paper, tripled = first_step(0.0), first_step(None), first_step(3.0)
    # fkc = rotation + fk_omega * EE on the same poses; None means the paper's omega (1).
    ee = paper["fkc"] - rot_only["fkc"]
    assert ee > 0
    assert tripled["fkc"] == pytest.approx(rot_only["fkc"] + 3.0 * ee, rel=1e-5)
    # The triplet loss keeps omega: the same poses give the same value.
    assert tripled["triplet"] == pytest.approx(paper["triplet"], rel=1e-6)
    assert LossConfig(omega=0.5).fkc_omega == 0.5 and LossConfig(fk_omega=2.0).fkc_omega == 2.0
    with pytest.raises(ConfigError, match="loss.fk_omega"):
        LossConfig(fk_omega=-1.0)


def test_cosine_schedule_runs_from_lr_to_lr_final_and_is_constant_without_it():
    from xcontrol.model.latent import LatentSpaceModel

    def trainer(**kw):
        cfg = TrainConfig(robots=("kinova_gen3",), steps=101, batch=_BATCH, model=_MODEL,
                          eval=EvalConfig(every=101, poses=8), **kw)
        model = LatentSpaceModel(42, [robot_spec(load_robot("kinova_gen3"))], hidden=8,
                                 layers=2)
        return LatentTrainer(model, {"kinova_gen3": load_robot("kinova_gen3")},
                             ["kinova_gen3"], cfg, HumanData(cfg.human_data, 0))

    t = trainer(lr=1e-3, lr_final=1e-4)
    lrs = [t.learning_rate(i) for i in range(101)]
    assert lrs[0] == pytest.approx(1e-3) and lrs[-1] == pytest.approx(1e-4)
    assert lrs[50] == pytest.approx(5.5e-4) and all(a >= b for a, b in
                                                    zip(lrs, lrs[1:], strict=False))
    t.step()
    assert t.optimizer.param_groups[0]["lr"] == pytest.approx(1e-3)
    assert {trainer().learning_rate(i) for i in (0, 50, 100)} == {1e-3}
    with pytest.raises(ConfigError, match=r"lr_final must be in \(0, lr = 0.001\]"):
        trainer(lr=1e-3, lr_final=2e-3)
    with pytest.raises(ConfigError, match=r"lr_final must be in \(0, lr = 0.001\]"):
        AdaptConfig(lr=1e-3, lr_final=2e-3)                       # add-robot checks it too


def test_checkpoint_round_trip_and_decoded_joints_inside_limits(tmp_path):
    out = tmp_path / "ck.pt"
    meta = train_latent(_cfg(6), out, progress=_progress(6))
    assert meta["steps"] == 6 and set(meta["robots"]) == {"tiago_dual", "kinova_gen3"}
    assert meta["config"]["robots"] == ["tiago_dual", "kinova_gen3"]
    assert "heldout" in meta and "code_revision" in meta
    rt = LatentRetargeter.from_checkpoint(out)
    x = featurize(HumanData(_cfg(1).human_data, 5).poses(200)).flat
    a = rt.human_to(x, ["tiago_dual", "kinova_gen3"])
    b = LatentRetargeter.from_checkpoint(out).human_to(x, ["tiago_dual", "kinova_gen3"])
    for name in a:
        np.testing.assert_array_equal(a[name], b[name])
        lim = rt.robots[name].limits
        assert (a[name] >= lim.lower - 1e-9).all() and (a[name] <= lim.upper + 1e-9).all()
    # Huge latents (a policy can leave [-1, 1]) still decode inside the limits.
    z = torch.full((4, rt.model.latent_dim), 50.0)
    with torch.no_grad():
        q = rt.model.decode_robot("kinova_gen3", z).double().numpy()
    lim = rt.robots["kinova_gen3"].limits
    assert (q >= lim.lower - 1e-9).all() and (q <= lim.upper + 1e-9).all()


def test_existing_checkpoint_is_never_overwritten_without_force(tmp_path):
    out = tmp_path / "ck.pt"
    out.write_bytes(b"user data")
    with pytest.raises(CheckpointError, match="already exists; pass --force"):
        train_latent(_cfg(2), out, progress=_progress(2))
    assert out.read_bytes() == b"user data"


def test_resume_continues_from_the_saved_step(tmp_path):
    out = tmp_path / "ck.pt"
    train_latent(_cfg(4), out, progress=_progress(4))
    meta = train_latent(_cfg(7), out, resume=True, progress=_progress(7))
    assert meta["steps"] == 7


class _Payload:
    """Unpickling this runs code (``__reduce__``): a resume must never do that."""

    def __reduce__(self):
        return (print, ("code ran while loading the state",))


def test_resume_refuses_a_state_file_that_would_run_code(tmp_path, capsys):
    out = tmp_path / "ck.pt"
    train_latent(_cfg(2), out, progress=_progress(2))
    state = out.with_name(out.name + ".state")
    torch.save({"step": 2, "payload": _Payload()}, state)
    with pytest.raises(CheckpointError, match="is not a training state xcontrol wrote"):
        train_latent(_cfg(4), out, resume=True, progress=_progress(4))
    assert "code ran" not in capsys.readouterr().out


def test_add_robot_trains_only_the_new_embedding(tmp_path):
    base = tmp_path / "base.pt"
    train_latent(_cfg(4), base, progress=_progress(4))
    before, _ = load_checkpoint(base, kind="latent")
    out = tmp_path / "plus.pt"
    cfg = AdaptConfig(steps=5, batch=_BATCH, eval=EvalConfig(every=5, poses=64),
                      loss=LossConfig(fk_consistency=1.0))
    meta = add_robot(base, "panda", out, cfg, progress=_progress(5))
    after, _ = load_checkpoint(out, kind="latent")
    assert "panda" in after.robot_names and "panda" in meta["robots"]
    sa, sb = before.state_dict(), after.state_dict()
    for key, value in sa.items():
        assert torch.equal(value, sb[key]), f"{key} changed during add-robot"
    new = [k for k in sb if k not in sa]
    assert new and all("panda" in k for k in new)
    with pytest.raises(CheckpointError,
                       match="already has robot .panda.; pass --replace .* or --fine-tune"):
        add_robot(out, "panda", tmp_path / "again.pt", cfg, progress=_progress(5))
    with pytest.raises(CheckpointError, match="is the input checkpoint"):
        add_robot(base, "panda", base, cfg, progress=_progress(5))


def test_replace_fits_a_robot_again_as_if_it_were_added_afresh(tmp_path):
    base = tmp_path / "base.pt"
    train_latent(_cfg(4), base, progress=_progress(4))
    cfg = AdaptConfig(steps=3, batch=_BATCH, eval=EvalConfig(every=3, poses=64),
                      loss=LossConfig(fk_consistency=1.0))
    added = tmp_path / "plus.pt"
    add_robot(base, "panda", added, cfg, progress=_progress(3))
    # Replacing panda in `added` (with a different config first, so its embedding differs)
    # gives the same weights as adding it to the base: the fresh embedding depends on the seed.
    other = tmp_path / "other.pt"
    add_robot(added, "panda", other, AdaptConfig(steps=2, seed=5, batch=_BATCH,
                                                   eval=EvalConfig(every=2, poses=64)),
              replace=True, progress=_progress(2))
    again = tmp_path / "again.pt"
    meta = add_robot(other, "panda", again, cfg, replace=True, progress=_progress(3))
    sa = load_checkpoint(added, kind="latent")[0].state_dict()
    so = load_checkpoint(other, kind="latent")[0].state_dict()
    sg = load_checkpoint(again, kind="latent")[0].state_dict()
    assert sa.keys() == sg.keys()
    assert all(torch.equal(sa[k], sg[k]) for k in sa)
    assert any(not torch.equal(sa[k], so[k]) for k in sa if "panda" in k)
    assert [a["robot"] for a in meta["added_robots"]] == ["panda"]
    assert meta["added_robots"][0]["config"]["steps"] == 3
    with pytest.raises(CheckpointError, match="--replace: .* has no robot 'baxter'"):
        add_robot(base, "baxter", tmp_path / "x.pt", cfg, replace=True, progress=_progress(3))


def test_fine_tune_starts_from_the_robot_embedding_and_freezes_the_rest(tmp_path):
    from xcontrol.model.checkpoint import save_checkpoint

    base = tmp_path / "base.pt"
    train_latent(_cfg(4), base, progress=_progress(4))
    before = load_checkpoint(base, kind="latent")[0].state_dict()
    out = tmp_path / "tuned.pt"
    cfg = AdaptConfig(steps=3, lr=1e-5, batch=_BATCH, eval=EvalConfig(every=3, poses=64),
                      loss=LossConfig(fk_consistency=1.0))
    meta = add_robot(base, "kinova_gen3", out, cfg, fine_tune=True, progress=_progress(3))
    after = load_checkpoint(out, kind="latent")[0].state_dict()
    assert after.keys() == before.keys()
    mine = [k for k in before if "kinova_gen3" in k]
    assert mine
    for key in before:
        if key in mine:
            continue
        assert torch.equal(before[key], after[key]), f"{key} changed during --fine-tune"
    # Trained (it moved) from the weights it had (at lr 1e-5, three Adam steps move each
    # weight by at most 3e-5), not from a fresh initialisation.
    assert any(not torch.equal(before[k], after[k]) for k in mine)
    for k in mine:
        assert (before[k] - after[k]).abs().max() <= 3.1e-5, k
    assert [a["robot"] for a in meta["fine_tuned_robots"]] == ["kinova_gen3"]
    assert meta["fine_tuned_robots"][0]["steps"] == 3
    assert "added_robots" not in meta or not meta["added_robots"]

    with pytest.raises(CheckpointError, match="exclude each other"):
        add_robot(base, "kinova_gen3", tmp_path / "x.pt", cfg, fine_tune=True, replace=True,
                  progress=_progress(3))
    with pytest.raises(CheckpointError, match=r"--fine-tune: .*base\.pt has no robot 'panda'"):
        add_robot(base, "panda", tmp_path / "x.pt", cfg, fine_tune=True, progress=_progress(3))
    # A profile that changed since training is refused: the embedding was fitted to the old one.
    model, m = load_checkpoint(base, kind="latent")
    m = dict(m)
    m["robots"] = dict(m["robots"])
    m["robots"]["kinova_gen3"] = dict(m["robots"]["kinova_gen3"], profile_sha256="0" * 64)
    stale = tmp_path / "stale.pt"
    save_checkpoint(stale, model, kind="latent", metadata=m)
    with pytest.raises(CheckpointError, match=r"profile of 'kinova_gen3' .* fit it again with "
                                              r"--replace"):
        add_robot(stale, "kinova_gen3", tmp_path / "x.pt", cfg, fine_tune=True,
                  progress=_progress(3))
    assert not (tmp_path / "x.pt").exists()


def test_cli_fine_tune_writes_a_new_checkpoint_and_rejects_conflicting_flags(tmp_path, capsys):
    import json

    from xcontrol.cli import main

    base = tmp_path / "base.pt"
    train_latent(_cfg(4), base, progress=_progress(4))
    cfg = tmp_path / "tune.yaml"
    cfg.write_text("steps: 2\nlr: 1.0e-4\nbatch: {human: 64, robot: 64, triplets: 128, "
                   "temporal: 16}\neval: {every: 2, poses: 32}\n")
    out = tmp_path / "tuned.pt"
    args = ["add-robot", "--checkpoint", str(base), "--robot", "tiago_dual", "--config",
            str(cfg), "--out", str(out)]
    assert main(args + ["--fine-tune"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["fine_tuned"] == "tiago_dual" and report["checkpoint"] == str(out)
    assert load_checkpoint(out, kind="latent")[1]["fine_tuned_robots"][0]["steps"] == 2
    assert main(args + ["--fine-tune", "--replace", "--force"]) == 2
    assert "exclude each other" in capsys.readouterr().err
    assert main(args + ["--fine-tune"]) == 2
    assert "already exists; pass --force" in capsys.readouterr().err


def test_train_config_errors_name_file_and_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("robots: [tiago_dual]\nloss: {margn: 0.1}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: loss: unknown key\(s\) margn"):
        load_train_config(bad)
    bad.write_text("robots: [tiago_dual]\nbatch: {human: many}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: batch\.human: expected an integer"):
        load_train_config(bad)
    bad.write_text("robots: [tiago_dual]\nhuman_data: {bvh: [missing.bvh]}\n")
    with pytest.raises(ConfigError, match="missing.bvh does not exist"):
        load_train_config(bad)


def test_shipped_training_configs_load():
    from pathlib import Path

    folder = Path(__file__).resolve().parents[1] / "configs" / "train"
    files = [folder / f"{n}.yaml" for n in ("default", "coupled", "no_fkc")]
    default = load_train_config(files[0])
    assert default.model.mask_absent and default.loss.fk_consistency > 0
    for f in files:
        cfg = load_train_config(f)
        assert cfg.robots == ("tiago_dual", "kinova_gen3", "g1", "jvrc")
        assert cfg.model.coupled == (f.stem == "coupled")
        # An ablation changes one thing and nothing else.
        changed = {"coupled": {"model"}, "no_fkc": {"loss"}, "default": set()}[f.stem]
        assert {k for k in ("model", "loss", "batch", "steps", "lr", "seed", "human_data")
                if getattr(cfg, k) != getattr(default, k)} == changed
