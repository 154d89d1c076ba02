"""The c-VAE policy network: architecture, loss, sampling, normalization, and that it learns."""

from __future__ import annotations

import pytest
import torch
from torch import nn
from torch.distributions import Normal, kl_divergence

from xcontrol.model import CVAEPolicy


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Tiny models run fastest on one thread; two threads on a busy 2-core machine thrash."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_architecture_follows_the_paper():
    policy = CVAEPolicy()
    for mlp, in_dim, out_dim in ((policy.encoder, 16 + 3 + 16, 64),
                                 (policy.decoder, 16 + 3 + 32, 16)):
        lins = mlp.linears()
        assert len(lins) == 8 and lins[0].in_features == in_dim
        assert lins[-1].out_features == out_dim
        assert all(lin.out_features == 256 for lin in lins[:-1])
        assert sum(isinstance(m, nn.ELU) for m in mlp.net) == 7
        assert isinstance(mlp.net[-1], nn.Linear)  # no output activation


def test_shapes():
    policy = CVAEPolicy(hidden=16)
    z, v, d = torch.randn(6, 16), torch.randn(6, 3), torch.randn(6, 16)
    mu, logvar = policy.encode(z, v, d)
    assert mu.shape == logvar.shape == (6, 32)
    d_hat, mu2, logvar2 = policy(z, v, d)
    assert d_hat.shape == (6, 16) and torch.equal(mu, mu2) and torch.equal(logvar, logvar2)
    assert policy.sample(z, v).shape == (6, 16)
    assert policy.loss(d, d_hat, mu, logvar).shape == ()


@pytest.mark.parametrize("call, match", [
    (lambda p: p.sample(torch.zeros(2, 15), torch.zeros(2, 3)),
     r"z_t must have shape \(B, 16\), got \(2, 15\)"),
    (lambda p: p.sample(torch.zeros(2, 16), torch.zeros(3, 3)), "batch sizes 2 and 3"),
    (lambda p: p.encode(torch.zeros(2, 16), torch.zeros(2, 3), torch.zeros(2, 3)),
     r"d must have shape \(2, 16\)"),
    (lambda p: p.decode(torch.zeros(2, 16), torch.zeros(2, 3), torch.zeros(2, 8)),
     r"noise must have shape \(2, 32\)"),
])
def test_rejects_bad_shapes(call, match):
    with pytest.raises(ValueError, match=match):
        call(CVAEPolicy(hidden=8, layers=2))


def test_kl_is_the_standard_direction():
    policy = CVAEPolicy(hidden=8, layers=2)
    gen = torch.Generator().manual_seed(0)
    mu = torch.randn(5, 32, generator=gen)
    logvar = torch.randn(5, 32, generator=gen)
    d = torch.zeros(5, 16)
    _, kl = policy.loss_terms(d, d, mu, logvar)
    sigma = torch.exp(0.5 * logvar)
    expect = kl_divergence(Normal(mu, sigma), Normal(0.0, 1.0)).sum(1).mean()
    reverse = kl_divergence(Normal(0.0, 1.0), Normal(mu, sigma)).sum(1).mean()
    torch.testing.assert_close(kl, expect)
    assert not torch.isclose(kl, reverse)
    _, kl0 = policy.loss_terms(d, d, torch.zeros(5, 32), torch.zeros(5, 32))
    assert kl0.item() == 0.0


def test_loss_is_squared_error_plus_weighted_kl():
    policy = CVAEPolicy(hidden=8, layers=2)
    d = torch.tensor([[1.0] + [0.0] * 15, [0.0] * 15 + [2.0]])
    d_hat = torch.zeros(2, 16)
    mu, logvar = torch.ones(2, 32), torch.zeros(2, 32)  # KL = 0.5 * 32 = 16 per sample
    recon, kl = policy.loss_terms(d, d_hat, mu, logvar)
    assert recon.item() == pytest.approx((1.0 + 4.0) / 2)
    assert kl.item() == pytest.approx(16.0)
    assert policy.loss(d, d_hat, mu, logvar).item() == pytest.approx(2.5 + 1e-4 * 16.0)
    assert policy.loss(d, d_hat, mu, logvar, kl_weight=0.5).item() == pytest.approx(10.5)
    policy.set_normalization(d_std=torch.full((16,), 0.5))
    recon_n, _ = policy.loss_terms(d, d_hat, mu, logvar, normalized=True)
    assert recon_n.item() == pytest.approx(4 * 2.5)


def test_sample_is_deterministic_when_asked_and_seeded_otherwise():
    policy = CVAEPolicy(hidden=16)
    z, v = torch.randn(4, 16), torch.randn(4, 3)
    a = policy.sample(z, v, deterministic=True)
    b = policy.sample(z, v, generator=torch.Generator().manual_seed(1), deterministic=True)
    assert torch.equal(a, b)
    torch.testing.assert_close(a, policy.decode(z, v, torch.zeros(4, 32)), rtol=0, atol=0)
    s1 = policy.sample(z, v, generator=torch.Generator().manual_seed(7))
    s2 = policy.sample(z, v, generator=torch.Generator().manual_seed(7))
    s3 = policy.sample(z, v, generator=torch.Generator().manual_seed(8))
    assert torch.equal(s1, s2) and not torch.equal(s1, s3)


def test_normalization_buffers_standardise_inputs_and_unscale_outputs():
    policy = CVAEPolicy(hidden=16, layers=3)
    last = policy.decoder.linears()[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.fill_(1.0)
    policy.set_normalization(d_mean=torch.full((16,), 0.25), d_std=torch.full((16,), 0.01))
    d_hat = policy.sample(torch.randn(3, 16), torch.randn(3, 3))
    torch.testing.assert_close(d_hat, torch.full((3, 16), 0.26))
    # Inputs: shifting z_t and z_mean together leaves the encoder's output unchanged.
    policy = CVAEPolicy(hidden=16, layers=3)
    z, v, d = torch.randn(3, 16), torch.randn(3, 3), torch.randn(3, 16)
    mu, _ = policy.encode(z, v, d)
    policy.set_normalization(z_mean=torch.full((16,), 5.0), v_mean=[1.0, 2.0, 3.0],
                             v_std=[2.0, 2.0, 2.0])
    mu2, _ = policy.encode(z + 5.0, 2.0 * v + torch.tensor([1.0, 2.0, 3.0]), d)
    torch.testing.assert_close(mu, mu2, rtol=0, atol=1e-6)
    assert {"z_mean", "z_std", "v_mean", "v_std", "d_mean", "d_std"} <= set(policy.state_dict())


@pytest.mark.parametrize("stats, match", [
    ({"v_std": [1.0, 0.0, 1.0]}, "normalization v_std must be > 0"),
    ({"z_mean": torch.zeros(15)}, r"z_mean must have shape \(16,\), got \(15,\)"),
    ({"d_mean": torch.full((16,), float("nan"))}, "d_mean has non-finite values"),
    ({"q_mean": torch.zeros(3)}, "unknown normalization statistic 'q_mean'"),
])
def test_set_normalization_rejects_bad_statistics(stats, match):
    with pytest.raises(ValueError, match=match):
        CVAEPolicy(hidden=8, layers=2).set_normalization(**stats)


def _synthetic(n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """d depends on both the latent and the intention: a step towards v, shaped by z."""
    z = torch.rand(n, 16, generator=gen) * 2 - 1
    v = torch.randn(n, 3, generator=gen)
    mix = torch.linspace(-1, 1, 48).reshape(3, 16)
    d = 0.05 * torch.tanh(v @ mix + 0.5 * z.roll(1, dims=1))
    return z, v, d


def test_loss_decreases_when_fitting_a_synthetic_mapping():
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    policy = CVAEPolicy(hidden=32)
    z_tr, v_tr, d_tr = _synthetic(2048, gen)
    z_te, v_te, d_te = _synthetic(512, gen)
    policy.set_normalization(d_mean=d_tr.mean(0), d_std=d_tr.std(0))
    opt = torch.optim.Adam(policy.parameters(), lr=1e-3)

    def held_out_error() -> float:
        with torch.no_grad():
            d_hat = policy.sample(z_te, v_te, deterministic=True)
            return (d_hat - d_te).pow(2).sum(1).mean().item()

    baseline = (d_te - d_tr.mean(0)).pow(2).sum(1).mean().item()  # predict the mean
    start = held_out_error()
    losses = []
    for _ in range(300):
        idx = torch.randint(0, 2048, (128,), generator=gen)
        d_hat, mu, logvar = policy(z_tr[idx], v_tr[idx], d_tr[idx], generator=gen)
        loss = policy.loss(d_tr[idx], d_hat, mu, logvar)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    first, last = sum(losses[:20]) / 20, sum(losses[-20:]) / 20
    assert last < 0.3 * first, (first, last)
    end = held_out_error()
    assert end < 0.3 * start and end < 0.3 * baseline, (start, end, baseline)
