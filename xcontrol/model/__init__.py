"""Layer 3: the learned networks (``nn.Module`` s) and their checkpoint files.

No training loops and no robot/URDF code live here: robots are described to the model by
:class:`RobotSpec` (name, joint count, joint limits, segments present).

- :mod:`xcontrol.model.mlp`: the MLP block all networks are built from.
- :mod:`xcontrol.model.latent`: the unified latent space (E_h, E_X, D_X, per-robot E_r / D_r)
  and the fused :class:`Retargeter` for real-time inference.
- :mod:`xcontrol.model.policy`: the goal-conditioned c-VAE policy over an arm subspace.
- :mod:`xcontrol.model.checkpoint`: atomic checkpoint writes and checked reads.
"""

from __future__ import annotations

from xcontrol.model.checkpoint import (
    FORMAT_TAG,
    FORMAT_VERSION,
    load_checkpoint,
    read_checkpoint,
    save_checkpoint,
)
from xcontrol.model.latent import COUPLED_SPACE, LatentSpaceModel, Retargeter, RobotSpec
from xcontrol.model.mlp import MLP
from xcontrol.model.policy import CVAEPolicy

__all__ = [
    "COUPLED_SPACE",
    "CVAEPolicy",
    "FORMAT_TAG",
    "FORMAT_VERSION",
    "LatentSpaceModel",
    "MLP",
    "Retargeter",
    "RobotSpec",
    "load_checkpoint",
    "read_checkpoint",
    "save_checkpoint",
]
