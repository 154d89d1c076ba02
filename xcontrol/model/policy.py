"""The goal-conditioned latent policy: a conditional VAE over latent displacements (paper
Sections II-E and IV-A).

Conditioned on the current arm-subspace latent z_t (16-D) and the intention
v̄_ee = (p_goal - p_t) / (t_G - t) (3-D, in normalized arm lengths per second, shoulder frame),
the policy predicts the latent displacement d_t = z_{t+1} - z_t (16-D)::

    encoder  q(w | z_t, v̄_ee, d_t):  MLP(16 + 3 + 16 -> 2 * 32) -> (mu, log sigma^2)
    decoder  p(d | z_t, v̄_ee, w):    MLP(16 + 3 + 32 -> 16)     -> d̂_t

Both are 8 linear layers of 256 units with ELU between and no output activation.

Normalization: the buffers ``z_mean``/``z_std``, ``v_mean``/``v_std`` and ``d_mean``/``d_std``
(identity by default, saved with the state_dict) are set by the trainer from its data with
:meth:`CVAEPolicy.set_normalization`. Inputs are standardized inside the networks and d̂ is
returned in raw latent units, so callers never see normalized values.

KL direction: the paper writes KL(N(0, I) || N(mu, sigma)); we implement the standard VAE term
KL(N(mu, sigma^2) || N(0, I)) = 1/2 sum(mu^2 + sigma^2 - log sigma^2 - 1), summed over the 32
latent dimensions and averaged over the batch.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch
from torch import nn

from xcontrol.model.mlp import MLP

#: Clamp range of the predicted log-variance, against exp() overflow early in training.
_LOGVAR_MIN, _LOGVAR_MAX = -30.0, 20.0
_ARCH_KEYS = ("z_dim", "v_dim", "latent_dim", "hidden", "layers")
_NORM_SIZES = {"z": "z_dim", "v": "v_dim", "d": "z_dim"}


class CVAEPolicy(nn.Module):
    """The c-VAE policy over one arm subspace.

    Args:
        z_dim: Size of the arm subspace latent z_t and of the displacement d_t (16).
        v_dim: Size of the intention v̄_ee (3) [arm lengths/s].
        latent_dim: Size of the c-VAE latent w (32).
        hidden: Units per hidden layer (256).
        layers: Linear layers of the encoder and of the decoder (8).

    Raises:
        ValueError: A size is not a positive integer.
    """

    def __init__(self, z_dim: int = 16, v_dim: int = 3, latent_dim: int = 32,
                 hidden: int = 256, layers: int = 8) -> None:
        super().__init__()
        for field, value in (("z_dim", z_dim), ("v_dim", v_dim), ("latent_dim", latent_dim)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"CVAEPolicy {field} must be a positive integer, got {value!r}")
        self.z_dim = z_dim
        self.v_dim = v_dim
        self.latent_dim = latent_dim
        self.hidden = hidden
        self.layers = layers
        self.encoder = MLP(z_dim + v_dim + z_dim, 2 * latent_dim, hidden, layers)
        self.decoder = MLP(z_dim + v_dim + latent_dim, z_dim, hidden, layers)
        for key, size_attr in _NORM_SIZES.items():
            size = getattr(self, size_attr)
            self.register_buffer(f"{key}_mean", torch.zeros(size))
            self.register_buffer(f"{key}_std", torch.ones(size))

    # ------------------------------------------------------------------ normalization
    def set_normalization(self, **stats: torch.Tensor) -> None:
        """Set input/output normalization statistics.

        Args:
            **stats: Any of ``z_mean``, ``z_std`` (``(z_dim,)``), ``v_mean``, ``v_std``
                (``(v_dim,)``) [arm lengths/s], ``d_mean``, ``d_std`` (``(z_dim,)``); values
                are tensors or sequences of floats. Standard deviations must be > 0.

        Raises:
            ValueError: An unknown name, a wrong shape, a non-finite value or a std <= 0.
        """
        valid = [f"{k}_{s}" for k in _NORM_SIZES for s in ("mean", "std")]
        for name, value in stats.items():
            if name not in valid:
                raise ValueError(f"unknown normalization statistic {name!r}; valid: "
                                 f"{', '.join(valid)}")
            buf: torch.Tensor = getattr(self, name)
            t = torch.as_tensor(value, dtype=buf.dtype, device=buf.device).detach()
            if t.shape != buf.shape:
                raise ValueError(f"normalization {name} must have shape {tuple(buf.shape)}, "
                                 f"got {tuple(t.shape)}")
            if not torch.all(torch.isfinite(t)):
                raise ValueError(f"normalization {name} has non-finite values {t.tolist()}")
            if name.endswith("_std") and not torch.all(t > 0):
                raise ValueError(f"normalization {name} must be > 0, got {t.tolist()}")
            buf.copy_(t)

    def _inputs(self, z_t: torch.Tensor, v: torch.Tensor) -> list[torch.Tensor]:
        for what, x, width in (("z_t", z_t, self.z_dim), ("v_ee", v, self.v_dim)):
            if not isinstance(x, torch.Tensor) or x.ndim != 2 or x.shape[1] != width:
                shape = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
                raise ValueError(f"policy input {what} must have shape (B, {width}), "
                                 f"got {shape}")
        if z_t.shape[0] != v.shape[0]:
            raise ValueError(f"policy inputs z_t and v_ee have batch sizes {z_t.shape[0]} and "
                             f"{v.shape[0]}")
        return [(z_t - self.z_mean) / self.z_std, (v - self.v_mean) / self.v_std]

    # ------------------------------------------------------------------ networks
    def encode(self, z_t: torch.Tensor, v: torch.Tensor,
               d: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Posterior q(w | z_t, v̄_ee, d_t).

        Args:
            z_t: Arm latent ``(B, z_dim)``.
            v: Intention v̄_ee ``(B, v_dim)`` [arm lengths/s].
            d: Latent displacement d_t ``(B, z_dim)``.

        Returns:
            ``(mu, logvar)``, each ``(B, latent_dim)``; logvar is log sigma^2, clamped to
            [-30, 20].
        """
        cond = self._inputs(z_t, v)
        if not isinstance(d, torch.Tensor) or d.shape != z_t.shape:
            shape = tuple(d.shape) if isinstance(d, torch.Tensor) else type(d).__name__
            raise ValueError(f"policy input d must have shape {tuple(z_t.shape)}, got {shape}")
        out = self.encoder(torch.cat(cond + [(d - self.d_mean) / self.d_std], dim=1))
        mu, logvar = out.split(self.latent_dim, dim=1)
        return mu, torch.clamp(logvar, _LOGVAR_MIN, _LOGVAR_MAX)

    def decode(self, z_t: torch.Tensor, v: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """Decoder p(d | z_t, v̄_ee, w).

        Args:
            z_t: Arm latent ``(B, z_dim)``.
            v: Intention v̄_ee ``(B, v_dim)`` [arm lengths/s].
            w: c-VAE latent ``(B, latent_dim)`` (a posterior sample, or prior noise).

        Returns:
            Predicted displacement d̂_t ``(B, z_dim)`` in raw latent units.
        """
        cond = self._inputs(z_t, v)
        if not isinstance(w, torch.Tensor) or w.shape != (z_t.shape[0], self.latent_dim):
            shape = tuple(w.shape) if isinstance(w, torch.Tensor) else type(w).__name__
            raise ValueError(f"policy noise must have shape ({z_t.shape[0]}, "
                             f"{self.latent_dim}), got {shape}")
        return self.decoder(torch.cat(cond + [w], dim=1)) * self.d_std + self.d_mean

    def forward(self, z_t: torch.Tensor, v: torch.Tensor, d: torch.Tensor,
                generator: torch.Generator | None = None
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Training pass: encode, reparametrize, decode.

        Args:
            z_t: Arm latent ``(B, z_dim)``.
            v: Intention v̄_ee ``(B, v_dim)`` [arm lengths/s].
            d: Target displacement d_t ``(B, z_dim)``.
            generator: Random generator for the reparametrization noise.

        Returns:
            ``(d_hat, mu, logvar)``: ``(B, z_dim)``, ``(B, latent_dim)``, ``(B, latent_dim)``.
        """
        mu, logvar = self.encode(z_t, v, d)
        eps = torch.randn(mu.shape, generator=generator, dtype=mu.dtype, device=mu.device)
        w = mu + torch.exp(0.5 * logvar) * eps
        return self.decode(z_t, v, w), mu, logvar

    def sample(self, z_t: torch.Tensor, v: torch.Tensor, generator: torch.Generator | None = None,
               deterministic: bool = False) -> torch.Tensor:
        """Inference: a displacement from the prior, w ~ N(0, I) (or w = 0).

        Args:
            z_t: Arm latent ``(B, z_dim)``.
            v: Intention v̄_ee ``(B, v_dim)`` [arm lengths/s].
            generator: Random generator for w (ignored when ``deterministic``).
            deterministic: Use w = 0, the prior's mean.

        Returns:
            d̂_t ``(B, z_dim)``; the next arm latent is ``z_t + d̂_t``.
        """
        shape = (z_t.shape[0], self.latent_dim)
        if deterministic:
            w = torch.zeros(shape, dtype=z_t.dtype, device=z_t.device)
        else:
            w = torch.randn(shape, generator=generator, dtype=z_t.dtype, device=z_t.device)
        return self.decode(z_t, v, w)

    # ------------------------------------------------------------------ loss
    def loss_terms(self, d: torch.Tensor, d_hat: torch.Tensor, mu: torch.Tensor,
                   logvar: torch.Tensor, normalized: bool = False
                   ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reconstruction and KL terms, each a scalar averaged over the batch.

        Args:
            d: Target displacements ``(B, z_dim)``.
            d_hat: Predicted displacements ``(B, z_dim)``.
            mu: Posterior means ``(B, latent_dim)``.
            logvar: Posterior log-variances ``(B, latent_dim)``.
            normalized: Measure the reconstruction error in units of ``d_std`` per dimension
                instead of raw latent units.

        Returns:
            ``(recon, kl)``: mean over the batch of ||d - d̂||^2 (summed over dimensions) and
            of KL(N(mu, sigma^2) || N(0, I)) (summed over latent dimensions).
        """
        if d.shape != d_hat.shape:
            raise ValueError(f"loss: d has shape {tuple(d.shape)}, d_hat {tuple(d_hat.shape)}")
        err = d - d_hat
        if normalized:
            err = err / self.d_std
        recon = err.pow(2).sum(dim=1).mean()
        kl = 0.5 * (mu.pow(2) + logvar.exp() - logvar - 1.0).sum(dim=1).mean()
        return recon, kl

    def loss(self, d: torch.Tensor, d_hat: torch.Tensor, mu: torch.Tensor,
             logvar: torch.Tensor, kl_weight: float = 1e-4,
             normalized: bool = False) -> torch.Tensor:
        """The c-VAE objective ||d - d̂||^2 + kl_weight * KL (see :meth:`loss_terms`).

        Returns:
            Scalar loss.
        """
        recon, kl = self.loss_terms(d, d_hat, mu, logvar, normalized=normalized)
        return recon + kl_weight * kl

    # ------------------------------------------------------------------ architecture
    def arch(self) -> dict[str, Any]:
        """Everything needed to rebuild this policy, in plain types (for checkpoints)."""
        return {"z_dim": self.z_dim, "v_dim": self.v_dim, "latent_dim": self.latent_dim,
                "hidden": self.hidden, "layers": self.layers}

    @classmethod
    def from_arch(cls, arch: Mapping[str, Any]) -> CVAEPolicy:
        """Build a randomly initialised policy from :meth:`arch` output.

        Raises:
            ValueError: A key is missing or unknown, or a size is invalid.
        """
        if not isinstance(arch, Mapping):
            raise ValueError(f"policy arch must be a mapping, got {type(arch).__name__}")
        missing = [k for k in _ARCH_KEYS if k not in arch]
        extra = sorted(set(arch) - set(_ARCH_KEYS))
        if missing or extra:
            raise ValueError(f"policy arch: missing keys {missing}, unknown keys {extra}")
        return cls(**{k: arch[k] for k in _ARCH_KEYS})
