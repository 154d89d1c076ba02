"""Checkpoint files: round trips, atomic no-clobber writes, and every way a file can be bad."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from xcontrol.errors import CheckpointError
from xcontrol.model import (
    FORMAT_TAG,
    CVAEPolicy,
    LatentSpaceModel,
    RobotSpec,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Tiny models run fastest on one thread; two threads on a busy 2-core machine thrash."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)

HUMAN_DIM = 10
ARM = RobotSpec("arm", 3, (-2.0, -1.0, 0.0), (2.0, 1.5, 0.3), ("RA",))
BODY = RobotSpec("body_bot", 7, (-1.5,) * 7, (1.5,) * 7, ("LA", "RA", "TK", "LL", "RL"))
META = {"robots": {"arm": "sha256:ab12", "body_bot": "sha256:cd34"},
        "training": {"steps": 10, "lr": 1e-3, "config": "configs/train/tiny.yaml"},
        "data_sources": ["synthetic"], "code_revision": "deadbeef",
        "held_out": {"nds": 0.05, "limb_deg": [1.0, 2.0]}, "note": None}


def tiny_latent(coupled: bool = False) -> LatentSpaceModel:
    torch.manual_seed(0)
    return LatentSpaceModel(HUMAN_DIM, [ARM, BODY], coupled=coupled, hidden=16, layers=3,
                            embed_dim=24)


def tiny_policy() -> CVAEPolicy:
    torch.manual_seed(0)
    return CVAEPolicy(hidden=16, layers=3)


@pytest.fixture()
def latent_file(tmp_path: Path) -> Path:
    return save_checkpoint(tmp_path / "latent.pt", tiny_latent(), kind="latent", metadata=META)


# ---------------------------------------------------------------------------------- round trips
@pytest.mark.parametrize("coupled", [False, True])
def test_latent_round_trip_gives_identical_outputs(tmp_path, coupled):
    model = tiny_latent(coupled).eval()
    path = save_checkpoint(tmp_path / "ck.pt", model, kind="latent", arch=model.arch(),
                           metadata=META)
    loaded, meta = load_checkpoint(path, kind="latent", require_robots=("arm",))
    assert isinstance(loaded, LatentSpaceModel) and not loaded.training
    assert meta == META and loaded.arch() == model.arch() and loaded.coupled is coupled
    x = torch.randn(5, HUMAN_DIM)
    q = torch.rand(5, 7) * 2 - 1
    with torch.no_grad():
        assert torch.equal(loaded.encode_human(x), model.encode_human(x))
        for name in ("arm", "body_bot"):
            assert torch.equal(loaded.retarget(loaded.encode_human(x), name),
                               model.retarget(model.encode_human(x), name))
        assert torch.equal(loaded.encode_robot("body_bot", q), model.encode_robot("body_bot", q))


def test_file_is_plain_and_loads_with_weights_only(latent_file):
    data = torch.load(latent_file, weights_only=True)
    assert data["format"] == FORMAT_TAG and data["format_version"] == 1
    assert data["kind"] == "latent" and data["arch"]["robots"][0]["name"] == "arm"
    assert all(isinstance(t, torch.Tensor) for t in data["state_dict"].values())
    assert read_checkpoint(latent_file, kind="latent")["metadata"] == META


def test_policy_round_trip_keeps_weights_and_normalization(tmp_path):
    policy = tiny_policy()
    policy.set_normalization(z_mean=torch.full((16,), 0.2), d_std=torch.full((16,), 0.01),
                             v_std=[0.5, 0.6, 0.7])
    path = save_checkpoint(tmp_path / "policy.pt", policy, kind="policy",
                           metadata={"robots": []})
    loaded, meta = load_checkpoint(path, kind="policy")
    assert isinstance(loaded, CVAEPolicy) and meta == {"robots": []}
    assert torch.equal(loaded.v_std, torch.tensor([0.5, 0.6, 0.7]))
    z, v = torch.randn(4, 16), torch.randn(4, 3)
    with torch.no_grad():
        assert torch.equal(loaded.sample(z, v, deterministic=True),
                           policy.sample(z, v, deterministic=True))


def test_add_robot_on_a_loaded_checkpoint(tmp_path, latent_file):
    model, meta = load_checkpoint(latent_file, kind="latent")
    core = [p.detach().clone() for p in model.core_parameters()]
    new = RobotSpec("newbie", 4, (-1.0,) * 4, (1.0,) * 4, ("LA", "RA"))
    model.add_robot(new)
    model.freeze_core()
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    q = torch.rand(32, 4) * 2 - 1
    u = model.decode_robot("newbie", model.encode_robot("newbie", q), normalized=True)
    (u - q).pow(2).mean().backward()
    opt.step()
    out = save_checkpoint(tmp_path / "added.pt", model, kind="latent",
                          metadata={**meta, "added": "newbie"})
    again, meta2 = load_checkpoint(out, kind="latent", require_robots=("arm", "newbie"))
    assert again.robot_names == ("arm", "body_bot", "newbie") and meta2["added"] == "newbie"
    assert all(torch.equal(a, b) for a, b in zip(core, again.core_parameters(), strict=True))
    with torch.no_grad():
        assert torch.equal(again.encode_robot("newbie", q), model.encode_robot("newbie", q))


def test_save_accepts_a_state_dict_with_its_arch(tmp_path):
    model = tiny_latent()
    path = save_checkpoint(tmp_path / "sd.pt", model.state_dict(), kind="latent",
                           arch=model.arch(), metadata={})
    loaded, _ = load_checkpoint(path, kind="latent")
    assert all(torch.equal(a, b)
               for a, b in zip(loaded.parameters(), model.parameters(), strict=True))
    with pytest.raises(CheckpointError, match="arch is required when saving a state_dict"):
        save_checkpoint(tmp_path / "x.pt", model.state_dict(), kind="latent")


# ---------------------------------------------------------------------------------- writing
def test_refuses_to_overwrite_unless_asked(tmp_path, latent_file):
    before = latent_file.read_bytes()
    with pytest.raises(CheckpointError, match=f"{latent_file} already exists; pass --force"):
        save_checkpoint(latent_file, tiny_policy(), kind="policy")
    assert latent_file.read_bytes() == before
    save_checkpoint(latent_file, tiny_policy(), kind="policy", overwrite=True)
    model, _ = load_checkpoint(latent_file, kind="policy")
    assert isinstance(model, CVAEPolicy)
    assert sorted(os.listdir(tmp_path)) == ["latent.pt"]  # no temporary files left behind


def test_creates_parent_directories(tmp_path):
    path = save_checkpoint(tmp_path / "a" / "b" / "ck.pt", tiny_policy(), kind="policy")
    assert path.is_file()


def test_rejects_non_plain_metadata_and_writes_nothing(tmp_path):
    path = tmp_path / "ck.pt"
    with pytest.raises(CheckpointError, match=r"metadata\.training\.config is a PosixPath"):
        save_checkpoint(path, tiny_policy(), kind="policy",
                        metadata={"training": {"config": Path("x.yaml")}})
    with pytest.raises(CheckpointError, match="non-string key 3"):
        save_checkpoint(path, tiny_policy(), kind="policy", metadata={"m": {3: "x"}})
    assert not path.exists() and os.listdir(tmp_path) == []


def test_rejects_a_state_that_does_not_fit_the_arch(tmp_path):
    model = tiny_latent()
    arch = {**model.arch(), "hidden": 17}
    path = tmp_path / "ck.pt"
    with pytest.raises(CheckpointError, match="does not fit the latent arch, not written"):
        save_checkpoint(path, model, kind="latent", arch=arch)
    with pytest.raises(CheckpointError, match="unknown kind 'vae'; valid kinds: latent, policy"):
        save_checkpoint(path, model, kind="vae")
    assert not path.exists()


# ---------------------------------------------------------------------------------- bad files
def test_missing_file(tmp_path):
    path = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match=f"checkpoint {path}: file not found"):
        load_checkpoint(path, kind="latent")


def test_truncated_file(tmp_path, latent_file):
    data = latent_file.read_bytes()
    half = tmp_path / "half.pt"
    half.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match=f"checkpoint {half}: truncated or corrupt"):
        load_checkpoint(half, kind="latent")
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(CheckpointError, match=f"checkpoint {empty}: empty file"):
        load_checkpoint(empty, kind="latent")


def test_random_binary_and_text_files(tmp_path):
    for name, payload in (("random.pt", os.urandom(4096)), ("notes.pt", b"hello world\n")):
        path = tmp_path / name
        path.write_bytes(payload)
        with pytest.raises(CheckpointError,
                           match=f"checkpoint {path}: not a torch checkpoint file"):
            load_checkpoint(path, kind="latent")


def test_foreign_torch_files(tmp_path):
    cases = {"state_dict.pt": tiny_latent().state_dict(), "list.pt": [1, 2, 3],
             "other_tag.pt": {"format": "someone-else", "state_dict": {}}}
    for name, obj in cases.items():
        path = tmp_path / name
        torch.save(obj, path)
        with pytest.raises(CheckpointError,
                           match=f"checkpoint {path}: a torch file but not an xcontrol "
                                 "checkpoint"):
            load_checkpoint(path, kind="latent")


def test_wrong_kind(latent_file):
    with pytest.raises(CheckpointError, match=f"checkpoint {latent_file}: is a 'latent' "
                                              "checkpoint, expected a 'policy' checkpoint"):
        load_checkpoint(latent_file, kind="policy")


def test_unsupported_format_version(tmp_path, latent_file):
    data = torch.load(latent_file, weights_only=True)
    data["format_version"] = 99
    path = tmp_path / "future.pt"
    torch.save(data, path)
    with pytest.raises(CheckpointError, match=f"checkpoint {path}: unsupported format version "
                                              "99; this xcontrol reads versions 1"):
        load_checkpoint(path, kind="latent")


def test_missing_robot_lists_the_robots_it_has(latent_file):
    with pytest.raises(CheckpointError, match=f"checkpoint {latent_file}: lacks robot\\(s\\) "
                                              "talos, nao; it has: arm, body_bot"):
        load_checkpoint(latent_file, kind="latent", require_robots=("arm", "talos", "nao"))


def test_tampered_contents(tmp_path, latent_file):
    data = torch.load(latent_file, weights_only=True)
    bad_arch = dict(data, arch={**data["arch"], "layers": 4})
    path = tmp_path / "arch.pt"
    torch.save(bad_arch, path)
    with pytest.raises(CheckpointError, match=f"checkpoint {path}: weights do not match its "
                                              "arch"):
        load_checkpoint(path, kind="latent")
    bad_robot = dict(data, arch={**data["arch"], "robots": [{"name": "arm"}]})
    torch.save(bad_robot, path)
    with pytest.raises(CheckpointError, match=f"checkpoint {path}: invalid latent arch: robot "
                                              "spec 'arm': missing keys"):
        load_checkpoint(path, kind="latent")
    no_state = {k: v for k, v in data.items() if k != "state_dict"}
    torch.save(no_state, path)
    with pytest.raises(CheckpointError, match=r"corrupt, missing entries \['state_dict'\]"):
        load_checkpoint(path, kind="latent")
