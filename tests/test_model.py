"""The MLP block, robot specs, the latent space model and its fused inference export."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torch import nn

from xcontrol.errors import RobotModelError
from xcontrol.model import MLP, LatentSpaceModel, Retargeter, RobotSpec
from xcontrol.model.latent import COUPLED_SPACE


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Tiny models run fastest on one thread; two threads on a busy 2-core machine thrash."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)

HUMAN_DIM = 12
# Limits chosen so that their float32 roundings fall *outside* the float64 values for some
# joints (e.g. float32(2.9) > 2.9, float32(-0.1) < -0.1), plus metres and asymmetric ranges.
ARM = RobotSpec("arm", 4, (-2.9, -0.1, 0.0, -3.14159), (2.9, 1.7, 0.35, 0.3),
                ("RA",), joint_names=("j1", "j2", "j3", "j4"))
BIMANUAL = RobotSpec("bimanual", 6, (-1.0,) * 6, (1.3,) * 6, ("TK", "RA", "LA"))
LEGGED = RobotSpec("legged", 9, tuple(np.linspace(-2.0, -0.5, 9)), tuple(np.linspace(0.1, 2.5, 9)),
                   ("LA", "RA", "TK", "LL", "RL"))


def tiny(robots=(ARM, BIMANUAL, LEGGED), **kw) -> LatentSpaceModel:
    torch.manual_seed(0)
    kw = {"hidden": 32, "layers": 3, "embed_dim": 48, **kw}
    return LatentSpaceModel(HUMAN_DIM, list(robots), **kw)


# ---------------------------------------------------------------------------------- MLP
def test_mlp_has_layers_linears_with_elu_between_and_optional_tanh():
    mlp = MLP(10, 5)
    kinds = [type(m) for m in mlp.net]
    assert kinds.count(nn.Linear) == 8 and kinds.count(nn.ELU) == 7
    assert [lin.out_features for lin in mlp.linears()] == [256] * 7 + [5]
    assert kinds[-1] is nn.Linear  # no output activation by default
    bounded = MLP(10, 5, hidden=16, layers=3, out_activation="tanh")
    assert isinstance(bounded.net[-1], nn.Tanh)
    y = bounded(1e4 * torch.randn(64, 10))
    assert y.shape == (64, 5) and y.abs().max() <= 1.0
    assert len(MLP(3, 2, layers=1).linears()) == 1


@pytest.mark.parametrize("kwargs, match", [
    ({"layers": 0}, "layers must be a positive integer"),
    ({"hidden": -4}, "hidden must be a positive integer"),
    ({"out_activation": "relu"}, "out_activation 'relu' is not one of"),
])
def test_mlp_rejects_bad_arguments(kwargs, match):
    with pytest.raises(ValueError, match=match):
        MLP(4, 2, **kwargs)


# ---------------------------------------------------------------------------------- RobotSpec
def test_robot_spec_canonicalises_and_round_trips():
    assert BIMANUAL.segments == ("LA", "RA", "TK")
    assert isinstance(LEGGED.lower[0], float)
    assert RobotSpec.from_dict(ARM.to_dict()) == ARM


@pytest.mark.parametrize("kwargs, match", [
    ({"name": "a.b"}, "not a valid robot name"),
    ({"dof": 0}, "dof must be a positive integer"),
    ({"lower": (0.0, 0.0)}, "lower has 2 values, dof is 3"),
    ({"upper": (1.0, -1.0, 1.0)}, "joint 1 lower limit 0.0 is not below its upper limit -1.0"),
    ({"upper": (1.0, float("nan"), 1.0)}, "upper has non-finite values"),
    ({"segments": ("RA", "XX")}, "must be a non-empty list of distinct names from LA, RA"),
    ({"segments": ()}, "must be a non-empty list"),
    ({"joint_names": ("a", "a", "b")}, "joint_names must be empty or 3 distinct"),
])
def test_robot_spec_rejects_inconsistent_fields(kwargs, match):
    base = {"name": "r", "dof": 3, "lower": (0.0,) * 3, "upper": (1.0,) * 3,
            "segments": ("RA",)}
    with pytest.raises(RobotModelError, match=match):
        RobotSpec(**{**base, **kwargs})


def test_robot_spec_from_dict_names_missing_and_unknown_keys():
    data = ARM.to_dict()
    del data["upper"]
    data["colour"] = "red"
    with pytest.raises(RobotModelError, match=r"missing keys \['upper'\], unknown keys "
                                              r"\['colour'\]"):
        RobotSpec.from_dict(data)


# ---------------------------------------------------------------------------------- shapes
def test_shapes_and_latent_range():
    model = tiny()
    x = torch.randn(7, HUMAN_DIM)
    z = model.encode_human(x)
    assert z.shape == (7, 80) and model.latent_dim == 80
    for spec in model.robots:
        q = torch.rand(7, spec.dof) * 4 - 2
        zr = model.encode_robot(spec.name, q)
        assert zr.shape == (7, 80)
        assert model.decode_robot(spec.name, zr).shape == (7, spec.dof)
        assert model.embed_robot(spec.name, q).shape == (7, 48)
    # Tanh bounds the latent for any finite input, however large.
    for scale in (1.0, 1e3, 1e6):
        assert model.encode_human(scale * torch.randn(64, HUMAN_DIM)).abs().max() <= 1.0
        assert model.encode_robot("legged", scale * torch.randn(64, 9)).abs().max() <= 1.0


def test_full_size_model_matches_the_paper():
    model = LatentSpaceModel(42, [ARM])
    for mlp in (model.human_encoder, model.cross_encoder, model.cross_decoder):
        lins = mlp.linears()
        assert len(lins) == 8 and all(lin.out_features == 256 for lin in lins[:-1])
        assert mlp.out_activation == "tanh"
    assert model.cross_encoder.in_dim == 1024 and model.cross_decoder.out_dim == 1024
    emb = model.embedding("arm")
    assert emb.encoder.linears()[0].weight.shape == (1024, 4)
    assert emb.decoder.linears()[0].weight.shape == (4, 1024)


def test_split_and_join_are_inverse_and_follow_segment_order():
    model = tiny()
    z = torch.arange(2 * 80, dtype=torch.float32).reshape(2, 80)
    parts = model.split(z)
    assert list(parts) == ["LA", "RA", "TK", "LL", "RL"]
    assert torch.equal(parts["TK"], z[:, 32:48])
    assert model.segment_slice("RL") == slice(64, 80)
    assert torch.equal(model.join(parts), z)
    with pytest.raises(ValueError, match="join needs exactly the spaces"):
        model.join({"LA": parts["LA"]})
    with pytest.raises(ValueError, match=r"latent z must have shape \(B, 80\), got \(2, 79\)"):
        model.split(z[:, :79])


def test_coupled_variant_has_one_body_space():
    model = tiny(coupled=True)
    z = model.encode_human(torch.randn(3, HUMAN_DIM))
    parts = model.split(z)
    assert list(parts) == [COUPLED_SPACE] and torch.equal(parts[COUPLED_SPACE], z)
    assert model.space_names == (COUPLED_SPACE,)
    assert model.space_mask("arm").tolist() == [True]
    # The segment mask still says which segments enter the whole-body similarity.
    assert model.segment_mask("arm").tolist() == [False, True, False, False, False]
    assert model.arch()["coupled"] is True


def test_segment_masks():
    model = tiny()
    assert model.segment_mask("bimanual").tolist() == [True, True, True, False, False]
    assert model.segment_mask("legged").tolist() == [True] * 5
    assert model.space_mask("arm").tolist() == [False, True, False, False, False]
    assert model.segment_mask("arm").dtype == torch.bool


def test_a_model_with_fewer_segments():
    model = tiny(robots=(ARM,), segments=("LA", "RA"))
    assert model.latent_dim == 32 and list(model.split(torch.zeros(1, 32))) == ["LA", "RA"]
    with pytest.raises(RobotModelError, match=r"segments \['TK'\] that the latent model does "
                                              "not model; it has LA, RA"):
        model.add_robot(RobotSpec("t", 1, (0.0,), (1.0,), ("TK",)))


# ---------------------------------------------------------------------------------- limits
def _assert_inside(q: torch.Tensor, spec: RobotSpec) -> None:
    q64 = q.detach().double().numpy()
    lo = np.asarray(spec.lower)
    hi = np.asarray(spec.upper)
    assert np.all(np.isfinite(q64))
    # Compared against the float64 profile limits, not their float32 roundings.
    assert np.all(q64 >= lo) and np.all(q64 <= hi), (q64.min(0), q64.max(0), lo, hi)


@pytest.mark.parametrize("scale", [1.0, 10.0, 1e6, 1e30])
def test_decoded_joints_stay_inside_the_limits(scale):
    model = tiny()
    gen = torch.Generator().manual_seed(1)
    z = scale * torch.randn(256, 80, generator=gen)
    for spec in model.robots:
        _assert_inside(model.decode_robot(spec.name, z), spec)
        # Without the latent clamp, and straight into D_r with a huge embedding.
        _assert_inside(model.decode_robot(spec.name, z.clamp(-50, 50), clamp_latent=False),
                       spec)
        emb = model.embedding(spec.name)
        _assert_inside(emb.decode(scale * 1e3 * torch.randn(256, 48, generator=gen)), spec)


def test_saturated_decoder_reaches_exactly_the_inward_limits():
    model = tiny(robots=(ARM,))
    emb = model.embedding("arm")
    last = emb.decoder.linears()[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor([1e4, -1e4, 1e4, -1e4]))
    q = model.decode_robot("arm", torch.zeros(1, 80))[0].detach().double()
    _assert_inside(q[None], ARM)
    assert q[0] == pytest.approx(2.9, abs=1e-6) and q[1] == pytest.approx(-0.1, abs=1e-6)
    u = model.decode_robot("arm", torch.zeros(1, 80), normalized=True)
    assert u.tolist() == [[1.0, -1.0, 1.0, -1.0]]


def test_normalize_joints_maps_limits_to_plus_minus_one():
    model = tiny()
    lo = torch.tensor([LEGGED.lower])
    hi = torch.tensor([LEGGED.upper])
    assert torch.allclose(model.normalize_joints("legged", lo), -torch.ones(1, 9), atol=1e-6)
    assert torch.allclose(model.normalize_joints("legged", hi), torch.ones(1, 9), atol=1e-6)


# ---------------------------------------------------------------------------------- robots
def test_unknown_and_duplicate_robots_are_reported():
    model = tiny()
    with pytest.raises(RobotModelError, match="no robot 'nao'; it has: arm, bimanual, legged"):
        model.decode_robot("nao", torch.zeros(1, 80))
    with pytest.raises(RobotModelError, match="already has a robot 'arm'"):
        model.add_robot(ARM)
    with pytest.raises(ValueError, match=r"joints q of robot 'arm' must have shape \(B, 4\)"):
        model.encode_robot("arm", torch.zeros(2, 5))
    with pytest.raises(ValueError, match=r"human features x_h must have shape \(B, 12\)"):
        model.encode_human(torch.zeros(12))


def test_add_robot_creates_a_working_embedding_on_the_core_dtype():
    model = tiny(robots=(ARM,)).double()
    new = RobotSpec("newbie", 5, (-1.0,) * 5, (2.0,) * 5, ("LA", "RA"))
    emb = model.add_robot(new)
    assert model.robot_names == ("arm", "newbie")
    assert next(emb.parameters()).dtype == torch.float64
    q = model.decode_robot("newbie", model.encode_human(torch.randn(4, HUMAN_DIM).double()))
    assert q.dtype == torch.float64 and q.shape == (4, 5)
    _assert_inside(q, new)
    ids = {id(p) for p in model.robot_parameters("newbie")}
    assert ids == {id(p) for p in emb.parameters()}
    assert not ids & {id(p) for p in model.core_parameters()}


def test_remove_robot_drops_only_its_embedding():
    model = tiny(robots=(ARM,))
    new = RobotSpec("newbie", 5, (-1.0,) * 5, (2.0,) * 5, ("LA", "RA"))
    model.add_robot(new)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    model.remove_robot("newbie")
    after = model.state_dict()
    assert model.robot_names == ("arm",)
    assert set(after) == {k for k in before if "newbie" not in k}
    assert all(torch.equal(after[k], before[k]) for k in after)
    with pytest.raises(RobotModelError, match="no robot 'newbie'"):
        model.remove_robot("newbie")
    with pytest.raises(RobotModelError, match="only robot"):
        model.remove_robot("arm")


def _robot_only_loss(model: LatentSpaceModel, name: str, gen: torch.Generator) -> torch.Tensor:
    """Reconstruction of random joints: it flows through E_X and D_X, not only E_r / D_r."""
    spec = model.spec(name)
    lo, hi = torch.tensor(spec.lower), torch.tensor(spec.upper)
    q = lo + (hi - lo) * torch.rand(64, spec.dof, generator=gen)
    u = model.decode_robot(name, model.encode_robot(name, q), normalized=True)
    return (u - model.normalize_joints(name, q)).pow(2).mean()


def test_freeze_core_keeps_core_bit_identical_through_an_optimizer_step():
    model = tiny()
    gen = torch.Generator().manual_seed(3)
    # Stale core gradients from an earlier unfrozen step must not leak into the next step.
    _robot_only_loss(model, "legged", gen).backward()
    model.freeze_core()
    assert model.core_frozen
    core_before = [p.detach().clone() for p in model.core_parameters()]
    robot_before = [p.detach().clone() for p in model.robot_parameters("arm")]
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    for _ in range(3):
        opt.zero_grad()
        _robot_only_loss(model, "arm", gen).backward()
        opt.step()
    assert all(torch.equal(a, b) for a, b in zip(core_before, model.core_parameters(), strict=True))
    assert all(p.grad is None for p in model.core_parameters())
    assert any(not torch.equal(a, b)
               for a, b in zip(robot_before, model.robot_parameters("arm"), strict=True))


def test_without_freeze_the_same_step_changes_the_core():
    model = tiny()
    gen = torch.Generator().manual_seed(3)
    core_before = [p.detach().clone() for p in model.core_parameters()]
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    opt.zero_grad()
    _robot_only_loss(model, "arm", gen).backward()
    opt.step()
    assert any(not torch.equal(a, b)
               for a, b in zip(core_before, model.core_parameters(), strict=True))
    model.freeze_core()
    model.freeze_core(False)
    assert not model.core_frozen and all(p.requires_grad for p in model.core_parameters())


def test_arch_rebuilds_the_same_structure():
    model = tiny(coupled=True, embed_layers=2, embed_hidden=16)
    clone = LatentSpaceModel.from_arch(model.arch())
    assert clone.arch() == model.arch()
    clone.load_state_dict(model.state_dict(), strict=True)
    x = torch.randn(3, HUMAN_DIM)
    assert torch.equal(clone.retarget(clone.encode_human(x), "legged"),
                       model.retarget(model.encode_human(x), "legged"))
    with pytest.raises(ValueError, match=r"unknown keys \['colour'\]"):
        LatentSpaceModel.from_arch({**model.arch(), "colour": 1})


def test_checkpoints_from_before_mask_absent_load_without_it():
    arch = tiny().arch()
    del arch["mask_absent"]
    assert LatentSpaceModel.from_arch(arch).mask_absent is False


# ---------------------------------------------------------------------------------- masks
def test_masked_decoders_ignore_the_subspaces_of_absent_segments():
    model = tiny(mask_absent=True).eval()
    z = torch.rand(6, model.latent_dim) * 2 - 1
    other = z.clone()
    other[:, model.segment_slice("LA")] = torch.rand(6, 16) * 2 - 1   # arm has no LA
    other[:, model.segment_slice("LL")] = torch.rand(6, 16) * 2 - 1   # arm, bimanual: no LL
    with torch.no_grad():
        assert torch.equal(model.decode_robot("arm", z), model.decode_robot("arm", other))
        bim = model.decode_robot("bimanual", z)
        moved = z.clone()
        moved[:, model.segment_slice("LL")] = -z[:, model.segment_slice("LL")]
        assert torch.equal(bim, model.decode_robot("bimanual", moved))
        # A segment the robot has does change its decoding; every segment of "legged" does.
        assert not torch.equal(bim, model.decode_robot("bimanual", other))
        assert not torch.equal(model.decode_robot("legged", z),
                               model.decode_robot("legged", moved))
    assert model.decoder_mask("legged") is None
    m = model.decoder_mask("arm")
    assert m.sum() == 16 and torch.all(m[model.segment_slice("RA")] == 1)
    groups = model.decoder_groups(["legged", "arm", "bimanual", "arm"])
    assert [names for _, names in groups] == [["legged"], ["arm", "arm"], ["bimanual"]]


def test_the_coupled_model_has_no_decoder_masks():
    model = tiny(coupled=True, mask_absent=True)
    assert not model.mask_absent and model.decoder_mask("arm") is None
    assert model.arch()["mask_absent"] is False


# ---------------------------------------------------------------------------------- inference
@pytest.mark.parametrize(("embed_layers", "mask_absent"), [(1, False), (2, False), (1, True),
                                                           (2, True)])
def test_retargeter_matches_the_model(embed_layers, mask_absent):
    model = tiny(embed_layers=embed_layers, embed_hidden=16, mask_absent=mask_absent).eval()
    targets = ["legged", "arm", "bimanual"]
    ret = model.export_inference(targets)
    assert isinstance(ret, Retargeter) and ret.out_dim == 9 + 4 + 6
    x = torch.randn(5, HUMAN_DIM)
    with torch.inference_mode():
        out = ret(x)
        expect = model.retarget_all(model.encode_human(x), targets)
        for name, part in zip(targets, ret.split(out), strict=True):
            torch.testing.assert_close(part, expect[name], rtol=0, atol=1e-5)
            assert torch.equal(out[:, ret.slices[name]], part)
        # Robot-to-robot: the source's joints go through its E_r and E_X.
        r2r = model.export_inference(["arm"], source="legged")
        q = torch.rand(5, 9) * 2 - 1
        torch.testing.assert_close(r2r(q), model.retarget(model.encode_robot("legged", q), "arm"),
                                   rtol=0, atol=1e-5)
        torch.testing.assert_close(r2r.encode(q), model.encode_robot("legged", q),
                                   rtol=0, atol=1e-5)


@pytest.mark.parametrize("mask_absent", [False, True])
def test_a_robot_sources_absent_segments_take_the_fill(mask_absent):
    model = tiny(mask_absent=mask_absent).eval()
    fill = torch.linspace(-0.9, 0.9, model.latent_dim)
    q = torch.rand(4, 4) * 2 - 1
    with torch.no_grad():
        z = model.encode_robot("arm", q)
        filled = model.fill_absent("arm", z, fill)
        ra = model.segment_slice("RA")
        assert torch.equal(filled[:, ra], z[:, ra])                     # arm has RA only
        for seg in ("LA", "TK", "LL", "RL"):
            sl = model.segment_slice(seg)
            assert torch.equal(filled[:, sl], fill[sl].expand(4, -1))
        rt = model.export_inference(["legged", "bimanual"], source="arm", fill=fill)
        torch.testing.assert_close(rt.encode(q), filled, rtol=0, atol=1e-6)
        expect = model.retarget_all(filled, ["legged", "bimanual"])
        for name, part in zip(rt.targets, rt.split(rt(q)), strict=True):
            torch.testing.assert_close(part, expect[name], rtol=0, atol=1e-5)
    coupled = tiny(coupled=True)
    zc = torch.rand(2, coupled.latent_dim)
    assert torch.equal(coupled.fill_absent("arm", zc, fill), zc)


def test_retargeter_is_a_snapshot_and_moves_with_to():
    model = tiny().eval()
    ret = model.export_inference(["arm"])
    x = torch.randn(2, HUMAN_DIM)
    with torch.inference_mode():
        before = ret(x)
        for p in model.parameters():
            p.add_(1.0)
        assert torch.equal(ret(x), before)
        doubled = ret.double()
        out = doubled(x.double())
    assert out.dtype == torch.float64
    torch.testing.assert_close(out.float(), before, rtol=0, atol=1e-5)
    _assert_inside(doubled.decode(1e9 * torch.randn(64, 80).double()), ARM)


def test_export_inference_rejects_unknown_robots():
    model = tiny()
    with pytest.raises(RobotModelError, match="no robot 'nao'"):
        model.export_inference(["arm", "nao"])
    with pytest.raises(RobotModelError, match="no robot 'atlas'"):
        model.export_inference(["arm"], source="atlas")
    with pytest.raises(RobotModelError, match="at least one target"):
        model.export_inference([])
