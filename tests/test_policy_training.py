"""Training the latent policy on human motion: triplets, normalization, checkpoint, CLI.

The tiny models come from :mod:`tiny_models` (shared with the other policy test files).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from tiny_models import TINY_POLICY, TinyModels, _quiet, tiny_models

from xcontrol.errors import CheckpointError, ConfigError
from xcontrol.human.synthetic import reaching_motion
from xcontrol.model.checkpoint import load_checkpoint
from xcontrol.policy.runner import PolicySpec, latent_core_sha256, load_policy
from xcontrol.training.policy import (
    PolicyTrainConfig,
    ReachData,
    _mirror,
    file_sha256,
    load_policy_config,
    train_policy,
)

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def tiny(tmp_path_factory) -> TinyModels:
    return tiny_models(tmp_path_factory.getbasetemp())


def test_checkpoint_metadata_names_its_latent_space_and_data(tiny):
    meta = tiny.meta
    assert meta["latent_checkpoint"] == str(tiny.latent)
    assert meta["latent_sha256"] == file_sha256(tiny.latent)
    latent, _ = load_checkpoint(tiny.latent, kind="latent")
    assert meta["latent_core_sha256"] == latent_core_sha256(latent)
    assert meta["arms"] == ["LA", "RA"] and meta["arm_code"] is True
    assert meta["condition"] == ["v_x", "v_y", "v_z", "arm"]
    assert meta["fps"] == 50.0 and meta["steps"] == 300
    assert meta["config"]["model"]["hidden"] == 64
    assert meta["data_sources"] and "synthetic reaching" in meta["data_sources"][0]
    assert "code_revision" in meta and meta["v_max"] > 0
    assert {"recon", "kl", "recon_prior", "recon_zero"} <= set(meta["heldout"])
    policy, spec, _ = load_policy(tiny.policy)
    assert spec == PolicySpec(arms=("LA", "RA"), arm_code=True, fps=50.0,
                              latent_core_sha256=meta["latent_core_sha256"])
    assert policy.v_dim == 4 and policy.z_dim == 16
    # Normalization came from the data: the arm code is balanced, d is small.
    assert abs(float(policy.v_mean[3])) < 0.2 and float(policy.v_std[3]) > 0.8
    assert float(policy.d_std.max()) < 0.5


def test_trained_policy_predicts_steps_better_than_zero(tiny):
    held = tiny.meta["heldout"]
    # Decoding from the prior (what the deterministic runner does) beats predicting d = 0.
    assert held["recon_prior"] < 0.9 * held["recon_zero"], held


def _toy_data(spec_arms=("LA", "RA")) -> ReachData:
    """Sequences whose latents encode (frame, arm) and whose hands move as frame^2."""
    lengths = np.array([5, 9, 3])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    n = int(lengths.sum())
    frame = torch.arange(n, dtype=torch.float32)
    arms = len(spec_arms)
    z = frame[:, None, None] + 1000.0 * torch.arange(arms)[None, :, None] + torch.zeros(n, arms, 16)
    ee = (frame ** 2)[:, None, None] * torch.tensor([1.0, 2.0, 3.0]) + torch.zeros(n, arms, 3)
    return ReachData(z=z, ee=ee, starts=starts, lengths=lengths,
                     synthetic=np.array([True, True, False]), arms=tuple(spec_arms), fps=10.0,
                     sources=["toy"])


def test_triplets_follow_the_paper_definition():
    data = _toy_data()
    spec = PolicySpec(arms=("LA", "RA"), arm_code=True, fps=10.0)
    rng = np.random.default_rng(0)
    z, v, d = data.sample(4000, rng, max_goal_frames=3, weights=data.weights(0.5), spec=spec)
    assert z.shape == (4000, 16) and v.shape == (4000, 4) and d.shape == (4000, 16)
    # d = z_{t+1} - z_t: one frame later, same arm.
    torch.testing.assert_close(d, torch.ones_like(d))
    arm = (z[:, 0] >= 1000).long()
    t = z[:, 0] - 1000.0 * arm
    # The arm code: +1 for RA (index 1), -1 for LA.
    torch.testing.assert_close(v[:, 3], torch.where(arm == 1, 1.0, -1.0))
    # v = (ee(t_G) - ee(t)) * fps / (t_G - t) = (t_G + t) * fps * [1, 2, 3] here.
    tg = v[:, 0] / data.fps - t
    torch.testing.assert_close(v[:, :3], ((tg + t) * data.fps)[:, None]
                               * torch.tensor([1.0, 2.0, 3.0]))
    seq = np.searchsorted(data.starts, t.numpy(), side="right") - 1
    end = data.starts[seq] + data.lengths[seq] - 1
    tg_n = np.round(tg.numpy()).astype(int)
    t_n = t.numpy().astype(int)
    assert np.all(tg_n > t_n) and np.all(tg_n <= np.minimum(end, t_n + 3))
    assert np.all(t_n < end)  # t + 1 stays inside the sequence
    # Every triplet lies within one sequence, and every sequence is used.
    assert set(seq.tolist()) == {0, 1, 2}


def test_sampling_weights_mix_synthetic_and_files():
    data = _toy_data()
    w = data.weights(0.25)
    assert w[data.synthetic].sum() == pytest.approx(0.25)
    assert w[0] / w[1] == pytest.approx((5 - 1) / (9 - 1))


def test_single_arm_policy_has_no_arm_code():
    data = _toy_data(("RA",))
    spec = PolicySpec(arms=("RA",), arm_code=False, fps=10.0)
    _, v, _ = data.sample(10, np.random.default_rng(1), 3, data.weights(0.5), spec)
    assert v.shape == (10, 3)


def test_mirror_swaps_arms_and_negates_y():
    m = reaching_motion(1, fps=20.0, seed=3)
    mm = _mirror(m)
    names = list(m.names)
    a = m.keypoints[:, names.index("l_wrist")]
    b = mm.keypoints[:, list(mm.names).index("r_wrist")]
    np.testing.assert_allclose(b, a * np.array([1.0, -1.0, 1.0]))
    assert mm.names == m.names and "mirrored" in mm.source


def test_existing_output_is_never_overwritten(tiny, tmp_path):
    out = tmp_path / "policy.pt"
    out.write_bytes(b"keep me")
    with pytest.raises(CheckpointError, match="already exists; pass --force"):
        train_policy(TINY_POLICY, tiny.latent, out, progress=_quiet(1))
    assert out.read_bytes() == b"keep me"
    with pytest.raises(CheckpointError, match="is the latent checkpoint"):
        train_policy(TINY_POLICY, tiny.latent, tiny.latent, force=True, progress=_quiet(1))


def test_cli_refuses_existing_output_and_bad_checkpoint(tiny, tmp_path, capsys):
    from xcontrol.cli import main

    out = tmp_path / "p.pt"
    out.write_bytes(b"x")
    assert main(["train-policy", "--checkpoint", str(tiny.latent), "--out", str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["train-policy", "--checkpoint", str(tiny.policy), "--out",
                 str(tmp_path / "q.pt")]) == 2
    assert "expected a 'latent' checkpoint" in capsys.readouterr().err


def test_config_file_errors_name_file_and_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("steps: 10\nmodel: {hiden: 3}\n")
    with pytest.raises(ConfigError, match=r"bad\.yaml: model: unknown key\(s\) '?hiden"):
        load_policy_config(bad)
    bad.write_text("arms: [RA, XX]\n")
    with pytest.raises(ConfigError, match="arms must be distinct names from LA, RA"):
        load_policy_config(bad)
    bad.write_text("data: {duration_s: [2.0, 1.0]}\n")
    with pytest.raises(ConfigError, match="duration_s must satisfy"):
        load_policy_config(bad)
    bad.write_text("data: {bvh: [missing.bvh]}\n")
    with pytest.raises(ConfigError, match="missing.bvh does not exist"):
        load_policy_config(bad)


def test_shipped_config_is_the_builtin_default():
    cfg = load_policy_config(REPO / "configs" / "train" / "policy.yaml")
    assert replace(cfg, threads=0) == PolicyTrainConfig()
