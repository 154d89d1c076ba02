"""The unified latent space: the human encoder, the cross-embodiment encoder and decoder, and the
per-robot embeddings (paper Sections II-C, II-D and IV-A).

Networks, with the paper's symbols::

    human features x_h (B, human_dim) --E_h--> z (B, 80) in [-1, 1]
    robot joints q (B, dof) --normalize--> [-1, 1] --E_r--> e (B, 1024) --E_X--> z (B, 80)
    z (B, 80) --clamp [-1, 1]--> --D_X--> e (B, 1024) --D_r--> tanh --scale--> q in [lower, upper]

E_h, E_X and D_X (the *core*) are :class:`~xcontrol.model.mlp.MLP` s of 8 linear layers of 256
units with ELU between and Tanh at the output. The latent is five 16-D subspaces, one per body
segment (LA, RA, TK, LL, RL), concatenated in that order; :meth:`LatentSpaceModel.split` cuts it.

Robot embeddings (our choice where the paper only says "an embedding layer"): by default E_r is
a single ``Linear(dof, 1024)`` followed by Tanh, and D_r a single ``Linear(1024, dof)`` whose
output goes through tanh and is scaled into the joint limits. The Tanh on E_r puts the robot
embedding in the same [-1, 1]^1024 space that D_X writes and E_X reads in the latent-consistency
loss E_X(D_X(E_h(x))); without it Linear(dof, 1024) followed by E_X's first Linear(1024, 256)
would collapse into one linear map and the 1024-D space would carry nothing. ``embed_layers=2``
gives each of E_r and D_r one hidden layer of ``embed_hidden`` units (ELU) instead: a robot's
own share of the capacity, which is all a robot added to a frozen core gets to learn with. The
shipped default uses 2 (measured in the README, "Default models").

Decoded joints are always inside the robot's limits: the limits are rounded *inward* to float32
once (so a float32 joint inside them is inside the float64 profile limits too), the decoder's
tanh is scaled into them and the result is clamped against floating-point rounding.

Coupled variant (``coupled=True``, the paper's ablation): the same networks, but the 80 latent
dimensions form one whole-body space named ``"body"``. Masks then cannot drop latent dimensions;
:meth:`LatentSpaceModel.segment_mask` still says which segments a robot has, and the trainer uses
it to restrict the whole-body similarity to the segments both embodiments have
(S = sum of S_k over k in mask_A & mask_B), while :meth:`LatentSpaceModel.space_mask` is all
True (every embodiment lives in the body space). In the decoupled model a triplet in subspace k
is used only when all three embodiments have segment k (the AND of their masks at k).

Absent segments (``mask_absent=True``, beyond the paper): a robot's decoder reads the latent
with the subspaces of the segments it lacks set to zero, in training and at inference. Without
it, D_X sees a robot's own encodings there in reconstruction, but a human's values (the left arm,
the legs, ...) when retargeting, and the decoded arm of a single-arm robot moved with the
human's legs. Robots with the same segments share one D_X pass.

For real-time use, :meth:`LatentSpaceModel.export_inference` builds a :class:`Retargeter`: a
frozen snapshot that maps one source (human features or a robot's joints) to several robots with
one fused matrix product per layer for all target heads and no dict look-ups per call.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from xcontrol.errors import RobotModelError
from xcontrol.model.mlp import ACT_ELU, ACT_NONE, MLP, FusedStep, fused_steps, run_fused
from xcontrol.representation.skeleton import SEGMENTS

#: The name of the single latent space of the coupled variant.
COUPLED_SPACE = "body"

_ROBOT_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")
_ARCH_KEYS = ("human_dim", "coupled", "embed_dim", "subspace_dim", "segments", "hidden",
              "layers", "embed_layers", "embed_hidden", "robots", "mask_absent")
#: Arch keys that checkpoints written before they existed may lack, with the value they imply.
_ARCH_DEFAULTS = {"mask_absent": False}


@dataclass(frozen=True)
class RobotSpec:
    """What the latent model needs to know about one robot: its joint vector and its segments.

    Attributes:
        name: Robot name, the key of its embedding (letters, digits, ``_``, ``-``).
        dof: Length of the joint vector (the robot's command joints, in profile order).
        lower: Lowest joint position per joint [rad] or [m], length ``dof``.
        upper: Highest joint position per joint [rad] or [m], length ``dof``, > ``lower``.
        segments: The body segments the robot has, a non-empty subset of
            ``("LA", "RA", "TK", "LL", "RL")``; stored in that canonical order.
        joint_names: Optional joint names, length ``dof`` when given; recorded in checkpoints
            so that a consumer can check the joint order against the robot's profile.

    Raises:
        RobotModelError: Any field is inconsistent (the message names the robot and field).
    """

    name: str
    dof: int
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    segments: tuple[str, ...]
    joint_names: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not _ROBOT_NAME.match(self.name):
            raise RobotModelError(f"RobotSpec.name {self.name!r} is not a valid robot name "
                                  "(letters, digits, '_' and '-', non-empty)")
        who = f"RobotSpec {self.name!r}"
        if isinstance(self.dof, bool) or not isinstance(self.dof, int) or self.dof < 1:
            raise RobotModelError(f"{who}: dof must be a positive integer, got {self.dof!r}")
        for attr in ("lower", "upper"):
            try:
                values = tuple(float(v) for v in getattr(self, attr))
            except (TypeError, ValueError) as e:
                raise RobotModelError(f"{who}: {attr} must be a sequence of numbers [rad]/[m], "
                                      f"got {getattr(self, attr)!r}") from e
            if len(values) != self.dof:
                raise RobotModelError(f"{who}: {attr} has {len(values)} values, dof is "
                                      f"{self.dof}")
            if not all(math.isfinite(v) for v in values):
                raise RobotModelError(f"{who}: {attr} has non-finite values {list(values)}")
            object.__setattr__(self, attr, values)
        for i, (lo, hi) in enumerate(zip(self.lower, self.upper, strict=True)):
            if not lo < hi:
                raise RobotModelError(f"{who}: joint {i} lower limit {lo} is not below its "
                                      f"upper limit {hi}")
        segments = tuple(self.segments) if not isinstance(self.segments, str) \
            else (self.segments,)
        unknown = [s for s in segments if s not in SEGMENTS]
        if unknown or not segments or len(set(segments)) != len(segments):
            raise RobotModelError(f"{who}: segments {list(segments)} must be a non-empty list "
                                  f"of distinct names from {', '.join(SEGMENTS)}")
        object.__setattr__(self, "segments", tuple(s for s in SEGMENTS if s in segments))
        names = tuple(self.joint_names)
        if names and (len(names) != self.dof or len(set(names)) != len(names)
                      or not all(isinstance(n, str) and n for n in names)):
            raise RobotModelError(f"{who}: joint_names must be empty or {self.dof} distinct "
                                  f"non-empty strings, got {list(names)}")
        object.__setattr__(self, "joint_names", names)

    def to_dict(self) -> dict[str, Any]:
        """Plain-type form (for checkpoints): lists of floats and strings."""
        return {"name": self.name, "dof": self.dof, "lower": list(self.lower),
                "upper": list(self.upper), "segments": list(self.segments),
                "joint_names": list(self.joint_names)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> RobotSpec:
        """Inverse of :meth:`to_dict`.

        Raises:
            RobotModelError: A key is missing or unknown, or a value is invalid.
        """
        if not isinstance(data, Mapping):
            raise RobotModelError(f"robot spec must be a mapping, got {type(data).__name__}")
        required = {"name", "dof", "lower", "upper", "segments"}
        allowed = required | {"joint_names"}
        missing = sorted(required - set(data))
        extra = sorted(set(data) - allowed)
        if missing or extra:
            raise RobotModelError(f"robot spec {data.get('name')!r}: missing keys {missing}, "
                                  f"unknown keys {extra}; expected {sorted(allowed)}")
        return cls(name=data["name"], dof=data["dof"], lower=tuple(data["lower"]),
                   upper=tuple(data["upper"]), segments=tuple(data["segments"]),
                   joint_names=tuple(data.get("joint_names", ())))


def _inward_float32(spec: RobotSpec) -> tuple[np.ndarray, np.ndarray]:
    """The spec's limits as float32, each rounded towards the inside of its interval."""
    lo = np.asarray(spec.lower, dtype=np.float64)
    hi = np.asarray(spec.upper, dtype=np.float64)
    lo32 = lo.astype(np.float32)
    hi32 = hi.astype(np.float32)
    lo32 = np.where(lo32.astype(np.float64) < lo, np.nextafter(lo32, np.float32(np.inf)), lo32)
    hi32 = np.where(hi32.astype(np.float64) > hi, np.nextafter(hi32, np.float32(-np.inf)), hi32)
    if not np.all(lo32 < hi32):
        bad = int(np.argmax(~(lo32 < hi32)))
        raise RobotModelError(f"robot {spec.name!r}: joint {bad} range [{lo[bad]}, {hi[bad]}] "
                              "is too narrow to represent in float32")
    return lo32.astype(np.float32), hi32.astype(np.float32)


class RobotEmbedding(nn.Module):
    """One robot's embedding E_r, its inverse D_r and its joint limits.

    Args:
        spec: The robot.
        embed_dim: Size of the shared embedding space (1024 in the paper).
        layers: Linear layers of each of E_r and D_r (1: a single Linear; 2: one hidden layer).
        hidden: Hidden units when ``layers > 1``.
    """

    def __init__(self, spec: RobotSpec, embed_dim: int, layers: int = 1,
                 hidden: int = 256) -> None:
        super().__init__()
        self.spec = spec
        self.encoder = MLP(spec.dof, embed_dim, hidden=hidden, layers=layers,
                           out_activation="tanh")
        self.decoder = MLP(embed_dim, spec.dof, hidden=hidden, layers=layers)
        lo32, hi32 = _inward_float32(spec)
        lo = np.asarray(spec.lower, dtype=np.float64)
        hi = np.asarray(spec.upper, dtype=np.float64)
        # Limits come from the spec (the checkpoint's arch), never from a state_dict.
        self.register_buffer("q_lower", torch.from_numpy(lo32), persistent=False)
        self.register_buffer("q_upper", torch.from_numpy(hi32), persistent=False)
        self.register_buffer("q_mid", torch.from_numpy(((lo + hi) / 2).astype(np.float32)),
                             persistent=False)
        self.register_buffer("q_half", torch.from_numpy(((hi - lo) / 2).astype(np.float32)),
                             persistent=False)

    def normalize(self, q: torch.Tensor) -> torch.Tensor:
        """Joints [rad]/[m], shape ``(B, dof)`` -> [-1, 1] at the limits (linear, unclamped)."""
        return (q - self.q_mid) / self.q_half

    def denormalize(self, u: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`normalize`, clamped into the limits: ``(B, dof)`` -> [rad]/[m]."""
        return torch.clamp(self.q_mid + self.q_half * u, min=self.q_lower, max=self.q_upper)

    def encode(self, q: torch.Tensor) -> torch.Tensor:
        """E_r: joints ``(B, dof)`` [rad]/[m] -> embedding ``(B, embed_dim)`` in [-1, 1]."""
        return self.encoder(self.normalize(q))

    def decode_normalized(self, e: torch.Tensor) -> torch.Tensor:
        """D_r up to the scaling: embedding ``(B, embed_dim)`` -> tanh output ``(B, dof)``."""
        return torch.tanh(self.decoder(e))

    def decode(self, e: torch.Tensor) -> torch.Tensor:
        """D_r: embedding ``(B, embed_dim)`` -> joints ``(B, dof)`` inside [lower, upper]."""
        return self.denormalize(self.decode_normalized(e))


class LatentSpaceModel(nn.Module):
    """The unified latent space of humans and robots.

    Args:
        human_dim: Size of the human feature vector that E_h reads (defined by the feature code,
            42 for the full body).
        robots: Robots to create embeddings for (more can be added with :meth:`add_robot`).
        coupled: One 80-D whole-body space instead of five 16-D segment subspaces.
        embed_dim: Size of the shared robot embedding space (1024 in the paper).
        subspace_dim: Dimensions per segment subspace (16 in the paper).
        segments: Segment subspaces, in latent order; a subset of SEGMENTS.
        hidden: Units per hidden layer of E_h, E_X, D_X (256 in the paper).
        layers: Linear layers of E_h, E_X, D_X (8 in the paper).
        embed_layers: Linear layers of each robot's E_r and D_r (1 or more; see module doc).
        embed_hidden: Hidden units of E_r and D_r when ``embed_layers > 1``.
        mask_absent: Decoupled model only: a robot's decoder reads the latent with the
            subspaces of its absent segments set to zero (see module doc). Ignored (False) in
            the coupled model.

    Raises:
        ValueError: A size is not a positive integer or ``segments`` is invalid.
        RobotModelError: A robot spec is invalid, duplicated or uses a segment not modelled.
    """

    def __init__(self, human_dim: int, robots: Sequence[RobotSpec] = (), coupled: bool = False,
                 embed_dim: int = 1024, subspace_dim: int = 16,
                 segments: Sequence[str] = SEGMENTS, hidden: int = 256, layers: int = 8,
                 embed_layers: int = 1, embed_hidden: int = 256,
                 mask_absent: bool = False) -> None:
        super().__init__()
        segments = tuple(segments)
        if (not segments or len(set(segments)) != len(segments)
                or any(s not in SEGMENTS for s in segments)):
            raise ValueError(f"LatentSpaceModel segments {list(segments)} must be a non-empty "
                             f"list of distinct names from {', '.join(SEGMENTS)}")
        for field, value in (("subspace_dim", subspace_dim), ("embed_dim", embed_dim),
                             ("human_dim", human_dim), ("embed_layers", embed_layers),
                             ("embed_hidden", embed_hidden)):
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"LatentSpaceModel {field} must be a positive integer, "
                                 f"got {value!r}")
        self.human_dim = human_dim
        self.coupled = bool(coupled)
        self.embed_dim = embed_dim
        self.subspace_dim = subspace_dim
        self.segments: tuple[str, ...] = segments
        self.hidden = hidden
        self.layers = layers
        self.embed_layers = embed_layers
        self.embed_hidden = embed_hidden
        self.mask_absent = bool(mask_absent) and not self.coupled
        self.latent_dim = len(segments) * subspace_dim
        #: E_h: human features -> latent.
        self.human_encoder = MLP(human_dim, self.latent_dim, hidden, layers,
                                 out_activation="tanh")
        #: E_X: shared robot embedding -> latent.
        self.cross_encoder = MLP(embed_dim, self.latent_dim, hidden, layers,
                                 out_activation="tanh")
        #: D_X: latent -> shared robot embedding.
        self.cross_decoder = MLP(self.latent_dim, embed_dim, hidden, layers,
                                 out_activation="tanh")
        #: Per-robot E_r / D_r, keyed by robot name.
        self.embeddings = nn.ModuleDict()
        self._core_frozen = False
        for spec in robots:
            self.add_robot(spec)

    # ------------------------------------------------------------------ robots and structure
    @property
    def robots(self) -> tuple[RobotSpec, ...]:
        """The robots with an embedding, in the order they were added."""
        return tuple(emb.spec for emb in self.embeddings.values())

    @property
    def robot_names(self) -> tuple[str, ...]:
        """Names of the robots with an embedding, in the order they were added."""
        return tuple(self.embeddings.keys())

    @property
    def space_names(self) -> tuple[str, ...]:
        """Names of the latent spaces :meth:`split` returns: the segments, or ``("body",)``."""
        return (COUPLED_SPACE,) if self.coupled else self.segments

    @property
    def core_frozen(self) -> bool:
        """Whether :meth:`freeze_core` froze E_h, E_X and D_X."""
        return self._core_frozen

    def embedding(self, name: str) -> RobotEmbedding:
        """The embedding module of robot ``name``.

        Raises:
            RobotModelError: The model has no robot of that name (the message lists them).
        """
        if name not in self.embeddings:
            known = ", ".join(self.embeddings.keys()) or "none"
            raise RobotModelError(f"the latent model has no robot {name!r}; it has: {known}")
        return self.embeddings[name]  # type: ignore[return-value]

    def spec(self, name: str) -> RobotSpec:
        """The :class:`RobotSpec` of robot ``name`` (raises like :meth:`embedding`)."""
        return self.embedding(name).spec

    def add_robot(self, spec: RobotSpec) -> RobotEmbedding:
        """Create a randomly initialised E_r / D_r for a new robot (paper Section II-D).

        The new modules get the device and dtype of the core. The core is left as it is; call
        :meth:`freeze_core` to train only the new embedding.

        Args:
            spec: The new robot.

        Returns:
            The new robot's embedding module (its parameters are :meth:`robot_parameters`).

        Raises:
            RobotModelError: A robot of that name exists, or the spec uses a segment the model
                does not have.
        """
        if not isinstance(spec, RobotSpec):
            raise RobotModelError(f"add_robot needs a RobotSpec, got {type(spec).__name__}")
        if spec.name in self.embeddings:
            raise RobotModelError(f"the latent model already has a robot {spec.name!r}; "
                                  f"robots: {', '.join(self.embeddings.keys())}")
        extra = [s for s in spec.segments if s not in self.segments]
        if extra:
            raise RobotModelError(f"robot {spec.name!r} has segments {extra} that the latent "
                                  f"model does not model; it has {', '.join(self.segments)}")
        ref = next(self.human_encoder.parameters())
        emb = RobotEmbedding(spec, self.embed_dim, layers=self.embed_layers,
                             hidden=self.embed_hidden).to(device=ref.device, dtype=ref.dtype)
        self.embeddings[spec.name] = emb
        return emb

    def remove_robot(self, name: str) -> None:
        """Drop robot ``name``'s E_r / D_r (the core and the other robots are untouched).

        Raises:
            RobotModelError: No robot of that name, or it is the model's only robot.
        """
        self.embedding(name)
        if len(self.embeddings) == 1:
            raise RobotModelError(f"cannot remove {name!r}: it is the latent model's only robot")
        del self.embeddings[name]

    def segment_mask(self, name: str) -> torch.Tensor:
        """Which of :attr:`segments` robot ``name`` has.

        Args:
            name: Robot name.

        Returns:
            Bool tensor ``(len(segments),)`` (``(5,)`` for the default segments), on the
            model's device. Applies to losses in both variants; see the module docstring.
        """
        spec = self.spec(name)
        ref = next(self.human_encoder.parameters())
        return torch.tensor([s in spec.segments for s in self.segments], dtype=torch.bool,
                            device=ref.device)

    def space_mask(self, name: str) -> torch.Tensor:
        """Which of :attr:`space_names` robot ``name`` takes part in: its segment mask in the
        decoupled model, ``[True]`` in the coupled one. Bool tensor ``(len(space_names),)``."""
        if not self.coupled:
            return self.segment_mask(name)
        self.spec(name)
        ref = next(self.human_encoder.parameters())
        return torch.ones(1, dtype=torch.bool, device=ref.device)

    def subspace_mask(self, name: str) -> torch.Tensor:
        """``(latent_dim,)`` float, in the model's dtype: 1 on the subspaces of the segments
        robot ``name`` has, 0 on the others (decoupled model; see :meth:`segment_mask`)."""
        ref = next(self.human_encoder.parameters())
        return self.segment_mask(name).repeat_interleave(self.subspace_dim).to(ref.dtype)

    def decoder_mask(self, name: str) -> torch.Tensor | None:
        """What robot ``name``'s decoder multiplies the latent by (:meth:`subspace_mask`);
        ``None`` when every subspace is read (``mask_absent`` off, the coupled model, or a
        robot with every segment)."""
        if not self.mask_absent or all(s in self.spec(name).segments for s in self.segments):
            return None
        return self.subspace_mask(name)

    def decoder_groups(self, names: Sequence[str]) -> list[tuple[torch.Tensor | None, list[str]]]:
        """``names`` grouped by :meth:`decoder_mask` (robots of one group share one D_X pass),
        in order of first appearance: ``[(mask or None, [names])]``."""
        groups: dict[frozenset[str] | None, tuple[torch.Tensor | None, list[str]]] = {}
        for n in names:
            m = self.decoder_mask(n)
            key = None if m is None else frozenset(self.spec(n).segments)
            if key not in groups:
                groups[key] = (m, [])
            groups[key][1].append(n)
        return list(groups.values())

    def fill_absent(self, name: str, z: torch.Tensor, fill: torch.Tensor) -> torch.Tensor:
        """``z`` with the subspaces of the segments robot ``name`` lacks set to ``fill``'s.

        A robot's encoding says nothing about segments it does not have; before decoding it to
        a robot that has them (robot-to-robot retargeting), they take a neutral value, e.g. a
        standing human's latent (:meth:`xcontrol.retarget.latent.LatentRetargeter.neutral`).
        The coupled model has no subspaces to fill: ``z`` is returned unchanged.

        Args:
            name: The source robot.
            z: Latents ``(B, latent_dim)``.
            fill: ``(latent_dim,)`` values to take.
        """
        if self.coupled:
            return z
        keep = self.subspace_mask(name).to(z.dtype)
        return z * keep + fill.to(z.dtype) * (1.0 - keep)

    # ------------------------------------------------------------------ parameters
    def core_parameters(self) -> Iterator[nn.Parameter]:
        """Parameters of E_h, E_X and D_X."""
        for module in (self.human_encoder, self.cross_encoder, self.cross_decoder):
            yield from module.parameters()

    def robot_parameters(self, name: str) -> Iterator[nn.Parameter]:
        """Parameters of robot ``name``'s E_r and D_r (raises like :meth:`embedding`)."""
        yield from self.embedding(name).parameters()

    def freeze_core(self, frozen: bool = True) -> None:
        """Stop (or, with ``frozen=False``, resume) gradient updates of E_h, E_X and D_X.

        Freezing also drops any gradient already stored on the core, so an optimizer that holds
        the core's parameters skips them (PyTorch optimizers skip parameters whose ``grad`` is
        ``None``) and they stay bit-identical; gradients still flow *through* the core to the
        robot embeddings.
        """
        for p in self.core_parameters():
            p.requires_grad_(not frozen)
            if frozen:
                p.grad = None
        self._core_frozen = bool(frozen)

    # ------------------------------------------------------------------ latent layout
    def _check(self, x: torch.Tensor, width: int, what: str) -> None:
        if not isinstance(x, torch.Tensor) or x.ndim != 2 or x.shape[1] != width:
            shape = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
            raise ValueError(f"{what} must have shape (B, {width}), got {shape}")

    def split(self, z: torch.Tensor) -> dict[str, torch.Tensor]:
        """Cut a latent into its spaces.

        Args:
            z: Latent, shape ``(B, latent_dim)``.

        Returns:
            ``{segment: (B, subspace_dim)}`` in segment order (views of ``z``), or
            ``{"body": z}`` in the coupled variant.
        """
        self._check(z, self.latent_dim, "latent z")
        if self.coupled:
            return {COUPLED_SPACE: z}
        parts = torch.split(z, self.subspace_dim, dim=1)
        return dict(zip(self.segments, parts, strict=True))

    def segment_slice(self, segment: str) -> slice:
        """Columns of segment ``segment`` in a latent ``(B, latent_dim)`` (both variants: in
        the coupled one the slice is a position in the vector, not a separate space).

        Raises:
            ValueError: ``segment`` is not one of :attr:`segments`.
        """
        if segment not in self.segments:
            raise ValueError(f"unknown segment {segment!r}; the model has "
                             f"{', '.join(self.segments)}")
        i = self.segments.index(segment)
        return slice(i * self.subspace_dim, (i + 1) * self.subspace_dim)

    def join(self, parts: Mapping[str, torch.Tensor]) -> torch.Tensor:
        """Inverse of :meth:`split`: concatenate the spaces into ``(B, latent_dim)``.

        Raises:
            ValueError: ``parts`` does not hold exactly :attr:`space_names`.
        """
        if set(parts) != set(self.space_names):
            raise ValueError(f"join needs exactly the spaces {list(self.space_names)}, got "
                             f"{sorted(parts)}")
        return torch.cat([parts[name] for name in self.space_names], dim=1)

    # ------------------------------------------------------------------ encode / decode
    def encode_human(self, x_h: torch.Tensor) -> torch.Tensor:
        """E_h.

        Args:
            x_h: Human features, shape ``(B, human_dim)``.

        Returns:
            Latent ``(B, latent_dim)`` in [-1, 1].
        """
        self._check(x_h, self.human_dim, "human features x_h")
        return self.human_encoder(x_h)

    def embed_robot(self, name: str, q: torch.Tensor) -> torch.Tensor:
        """E_r of robot ``name``: joints ``(B, dof)`` [rad]/[m] -> ``(B, embed_dim)``."""
        emb = self.embedding(name)
        self._check(q, emb.spec.dof, f"joints q of robot {name!r}")
        return emb.encode(q)

    def encode_robot(self, name: str, q: torch.Tensor) -> torch.Tensor:
        """E_X(E_r(q)).

        Args:
            name: Robot name.
            q: Joint positions, shape ``(B, dof)`` [rad]/[m], in profile order.

        Returns:
            Latent ``(B, latent_dim)`` in [-1, 1].
        """
        return self.cross_encoder(self.embed_robot(name, q))

    def decode_embedding(self, z: torch.Tensor, clamp_latent: bool = True,
                         mask: torch.Tensor | None = None) -> torch.Tensor:
        """D_X: latent ``(B, latent_dim)`` -> shared embedding ``(B, embed_dim)`` in [-1, 1].

        Args:
            z: Latent.
            clamp_latent: Clamp ``z`` into [-1, 1] first (the range D_X is trained on; a
                policy integrating displacements can leave it).
            mask: A robot's :meth:`decoder_mask` (``(latent_dim,)``), applied after the clamp;
                ``None`` reads every subspace.
        """
        self._check(z, self.latent_dim, "latent z")
        if clamp_latent:
            z = torch.clamp(z, -1.0, 1.0)
        if mask is not None:
            z = z * mask
        return self.cross_decoder(z)

    def decode_robot(self, name: str, z: torch.Tensor, *, normalized: bool = False,
                     clamp_latent: bool = True) -> torch.Tensor:
        """D_r(D_X(z)).

        Args:
            name: Robot name.
            z: Latent, shape ``(B, latent_dim)``.
            normalized: Return the tanh output in [-1, 1] (``-1`` at ``lower``, ``1`` at
                ``upper``) instead of joint positions, e.g. for a loss in normalized units.
            clamp_latent: See :meth:`decode_embedding`.

        Returns:
            Joints ``(B, dof)`` [rad]/[m], inside [lower, upper] for any finite ``z``.
        """
        emb = self.embedding(name)
        e = self.decode_embedding(z, clamp_latent=clamp_latent, mask=self.decoder_mask(name))
        u = emb.decode_normalized(e)
        return u if normalized else emb.denormalize(u)

    def normalize_joints(self, name: str, q: torch.Tensor) -> torch.Tensor:
        """Robot ``name``'s joints ``(B, dof)`` [rad]/[m] -> [-1, 1] at the limits."""
        emb = self.embedding(name)
        self._check(q, emb.spec.dof, f"joints q of robot {name!r}")
        return emb.normalize(q)

    def retarget(self, z: torch.Tensor, name: str) -> torch.Tensor:
        """Joints of robot ``name`` for latent ``z`` (same as :meth:`decode_robot`)."""
        return self.decode_robot(name, z)

    def retarget_all(self, z: torch.Tensor,
                     names: Sequence[str] | None = None) -> dict[str, torch.Tensor]:
        """Joints of several robots for one latent, running D_X once.

        Args:
            z: Latent ``(B, latent_dim)``.
            names: Target robots; all robots when ``None``.

        Returns:
            ``{name: (B, dof)}`` joints [rad]/[m].
        """
        names = self.robot_names if names is None else tuple(names)
        out = {}
        for mask, group in self.decoder_groups(names):
            e = self.decode_embedding(z, mask=mask)
            for n in group:
                out[n] = self.embedding(n).decode(e)
        return {n: out[n] for n in names}

    def forward(self, x_h: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`encode_human`."""
        return self.encode_human(x_h)

    # ------------------------------------------------------------------ inference export
    def export_inference(self, targets: Sequence[str] | None = None,
                         source: str = "human", fill: torch.Tensor | None = None) -> Retargeter:
        """A fused, frozen :class:`Retargeter` from ``source`` to ``targets``.

        Args:
            targets: Target robots, in output order; all robots when ``None``.
            source: ``"human"`` (input: human features ``(B, human_dim)``) or a robot name
                (input: that robot's joints ``(B, dof)``).
            fill: A robot source only: ``(latent_dim,)`` values for the subspaces of segments
                the source lacks (see :meth:`fill_absent`); ``None`` keeps its encoding.

        Returns:
            A snapshot on the model's device and dtype; later training does not change it.

        Raises:
            RobotModelError: An unknown robot, or no targets.
        """
        return Retargeter.from_model(self, targets, source, fill)

    # ------------------------------------------------------------------ architecture
    def arch(self) -> dict[str, Any]:
        """Everything needed to rebuild this model, in plain types (for checkpoints)."""
        return {"human_dim": self.human_dim, "coupled": self.coupled,
                "embed_dim": self.embed_dim, "subspace_dim": self.subspace_dim,
                "segments": list(self.segments), "hidden": self.hidden, "layers": self.layers,
                "embed_layers": self.embed_layers, "embed_hidden": self.embed_hidden,
                "mask_absent": self.mask_absent,
                "robots": [spec.to_dict() for spec in self.robots]}

    @classmethod
    def from_arch(cls, arch: Mapping[str, Any]) -> LatentSpaceModel:
        """Build a randomly initialised model from :meth:`arch` output.

        Raises:
            ValueError: A key is missing or unknown, or a size is invalid.
            RobotModelError: A robot spec is invalid.
        """
        if not isinstance(arch, Mapping):
            raise ValueError(f"latent arch must be a mapping, got {type(arch).__name__}")
        arch = {**_ARCH_DEFAULTS, **arch}
        missing = [k for k in _ARCH_KEYS if k not in arch]
        extra = sorted(set(arch) - set(_ARCH_KEYS))
        if missing or extra:
            raise ValueError(f"latent arch: missing keys {missing}, unknown keys {extra}")
        robots = arch["robots"]
        if not isinstance(robots, (list, tuple)):
            raise ValueError(f"latent arch robots must be a list, got {type(robots).__name__}")
        return cls(human_dim=arch["human_dim"], robots=[RobotSpec.from_dict(r) for r in robots],
                   coupled=bool(arch["coupled"]), embed_dim=arch["embed_dim"],
                   subspace_dim=arch["subspace_dim"], segments=tuple(arch["segments"]),
                   hidden=arch["hidden"], layers=arch["layers"],
                   embed_layers=arch["embed_layers"], embed_hidden=arch["embed_hidden"],
                   mask_absent=bool(arch["mask_absent"]))


def _mlp_steps(mlp: MLP) -> list[FusedStep]:
    try:
        return fused_steps(mlp)
    except ValueError as e:
        raise RobotModelError(f"Retargeter: {e}") from e


def _stack_heads(heads: Sequence[MLP]) -> tuple[list[tuple[torch.Tensor, torch.Tensor, int]],
                                                  torch.Tensor]:
    """Stack parallel MLPs of equal depth and hidden width (all of one model's D_r heads) for
    one batched product per layer.

    Layer ``i`` becomes ``(W, b, act)`` with ``W`` of shape ``(H, in_i, out_i)`` (transposed,
    for ``torch.baddbmm``) and ``b`` of shape ``(H, 1, out_i)``. Heads with fewer outputs than
    the widest are zero-padded at the last layer; the returned ``(sum(out),)`` index picks each
    head's real columns from the flattened ``(B, H * max_out)`` result. The last layer has no
    activation (the caller applies tanh and scaling).
    """
    per_head = [h.linears() for h in heads]
    steps = []
    n_layers = len(per_head[0])
    width = max(lins[-1].out_features for lins in per_head)
    for i in range(n_layers):
        last = i == n_layers - 1
        ws, bs = [], []
        for lins in per_head:
            w, b = lins[i].weight.detach(), lins[i].bias.detach()
            if last and w.shape[0] < width:
                pad = width - w.shape[0]
                w = torch.cat([w, w.new_zeros(pad, w.shape[1])])
                b = torch.cat([b, b.new_zeros(pad)])
            ws.append(w.t())
            bs.append(b[None])
        steps.append((torch.stack(ws).contiguous(), torch.stack(bs).contiguous(),
                      ACT_NONE if last else ACT_ELU))
    pick = torch.cat([h * width + torch.arange(lins[-1].out_features)
                      for h, lins in enumerate(per_head)])
    return steps, pick


def _run_stacked(h: torch.Tensor, steps: list[tuple[torch.Tensor, torch.Tensor, int]]
                 ) -> torch.Tensor:
    """Apply :func:`_stack_heads` layers to ``h`` (H, B, in) -> (H, B, out)."""
    for w, b, act in steps:
        h = torch.baddbmm(b, h, w)
        if act == ACT_ELU:
            h = F.elu(h)
    return h


class Retargeter(nn.Module):
    """A frozen, fused forward path from one source embodiment to several robots.

    Built by :meth:`LatentSpaceModel.export_inference`. One call runs the source encoder once,
    D_X once (on one row per decoder mask group of the targets, see
    :meth:`LatentSpaceModel.decoder_groups`) and all target D_r heads as one batched matrix
    product per layer (each head reads its own group's embedding), with no dict look-ups and
    no shape checks (callers pass ``(B, in_dim)`` float tensors of the model's dtype). Call it
    under ``torch.inference_mode()``. Per-robot joints are ``out[:, retargeter.slices[name]]``
    or ``retargeter.split(out)``.

    Attributes:
        source: ``"human"`` or the source robot's name.
        targets: Target robot names, in output column order.
        dofs: Joints per target.
        slices: ``{name: slice}`` of each target's columns in the output.
        in_dim: Input width.
        out_dim: Output width, ``sum(dofs)``.
    """

    def __init__(self, source: str, targets: Sequence[str], dofs: Sequence[int], in_dim: int,
                 encoder: list[tuple[torch.Tensor, torch.Tensor, int]],
                 decoder: list[tuple[torch.Tensor, torch.Tensor, int]],
                 heads: list[tuple[torch.Tensor, torch.Tensor, int]],
                 head_group: torch.Tensor, head_pick: torch.Tensor,
                 src_mid: torch.Tensor | None, src_half: torch.Tensor | None,
                 mid: torch.Tensor, half: torch.Tensor, lower: torch.Tensor,
                 upper: torch.Tensor, masks: torch.Tensor | None = None,
                 src_keep: torch.Tensor | None = None,
                 src_fill: torch.Tensor | None = None) -> None:
        super().__init__()
        self.source = source
        self.targets = tuple(targets)
        self.dofs = tuple(int(d) for d in dofs)
        self.in_dim = int(in_dim)
        self.out_dim = sum(self.dofs)
        offsets = np.cumsum((0,) + self.dofs)
        self.slices = {n: slice(int(a), int(b))
                       for n, a, b in zip(self.targets, offsets[:-1], offsets[1:], strict=False)}
        self._acts = {"enc": [a for _, _, a in encoder], "dec": [a for _, _, a in decoder],
                      "head": [a for _, _, a in heads]}
        for prefix, steps in (("enc", encoder), ("dec", decoder), ("head", heads)):
            for i, (w, b, _) in enumerate(steps):
                self.register_buffer(f"{prefix}_w{i}", w)
                self.register_buffer(f"{prefix}_b{i}", b)
        self.has_source_norm = src_mid is not None
        self.register_buffer("src_mid", src_mid if src_mid is not None else torch.zeros(0))
        self.register_buffer("src_half", src_half if src_half is not None else torch.ones(0))
        self.register_buffer("q_mid", mid)
        self.register_buffer("q_half", half)
        self.register_buffer("q_lower", lower)
        self.register_buffer("q_upper", upper)
        #: (G, latent_dim) decoder masks, one per group; G = 1 and no mask when None.
        self.n_groups = 1 if masks is None else int(masks.shape[0])
        #: (H,) the decoder group each target head reads; (out_dim,) its real output columns.
        self.register_buffer("head_group", head_group)
        self.register_buffer("head_pick", head_pick)
        #: A robot source's kept subspaces (1) and the fill of the others, both (latent_dim,).
        self.has_fill = src_keep is not None
        self.register_buffer("src_keep", src_keep if src_keep is not None else torch.ones(0))
        self.register_buffer("src_fill", src_fill if src_fill is not None else torch.zeros(0))
        self.register_buffer("dec_masks", masks if masks is not None else torch.ones(0))
        self._refresh()

    def _refresh(self) -> None:
        # Plain lists of the layer tensors: the hot loop avoids Module.__getattr__ look-ups.
        self._enc, self._dec, self._heads = (
            [(getattr(self, f"{p}_w{i}"), getattr(self, f"{p}_b{i}"), a)
             for i, a in enumerate(self._acts[p])] for p in ("enc", "dec", "head"))

    def _apply(self, fn: Any, recurse: bool = True) -> Retargeter:
        # .to() / .double() replace the buffers; re-point the lists at the new tensors.
        super()._apply(fn, recurse)
        self._refresh()
        return self

    @classmethod
    def from_model(cls, model: LatentSpaceModel, targets: Sequence[str] | None,
                   source: str, fill: torch.Tensor | None = None) -> Retargeter:
        """See :meth:`LatentSpaceModel.export_inference`."""
        targets = model.robot_names if targets is None else tuple(targets)
        if not targets:
            raise RobotModelError("export_inference needs at least one target robot")
        embs = [model.embedding(n) for n in targets]
        if source == "human":
            encoder = _mlp_steps(model.human_encoder)
            src_mid = src_half = None
            in_dim = model.human_dim
        else:
            src = model.embedding(source)
            encoder = _mlp_steps(src.encoder) + _mlp_steps(model.cross_encoder)
            src_mid, src_half = src.q_mid.clone(), src.q_half.clone()
            in_dim = src.spec.dof
        groups = model.decoder_groups(targets)
        group_of = {n: g for g, (_, names) in enumerate(groups) for n in names}
        masks = None
        if len(groups) > 1 or groups[0][0] is not None:
            # A group without a mask holds robots with every segment: all ones.
            masks = torch.stack([model.subspace_mask(names[0]) for _, names in groups])
        heads, pick = _stack_heads([e.decoder for e in embs])
        head_group = torch.tensor([group_of[n] for n in targets], dtype=torch.long)

        def cat(attr: str) -> torch.Tensor:
            return torch.cat([getattr(e, attr) for e in embs]).clone()

        keep = part = None
        if source != "human" and fill is not None and not model.coupled:
            keep = model.subspace_mask(source)
            part = (fill.detach().to(keep.dtype) * (1.0 - keep)).clone()
        return cls(source, targets, [e.spec.dof for e in embs], in_dim, encoder,
                   _mlp_steps(model.cross_decoder), heads, head_group, pick, src_mid, src_half,
                   cat("q_mid"), cat("q_half"), cat("q_lower"), cat("q_upper"), masks, keep,
                   part)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """Source input ``(B, in_dim)`` (human features, or source joints [rad]/[m]) ->
        latent ``(B, latent_dim)`` in [-1, 1]."""
        if self.has_source_norm:
            x = (x - self.src_mid) / self.src_half
        z = run_fused(x, self._enc)
        return z * self.src_keep + self.src_fill if self.has_fill else z

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        """Latent ``(B, latent_dim)`` (clamped into [-1, 1]) -> all targets' joints
        ``(B, out_dim)`` [rad]/[m], each inside its limits."""
        z = torch.clamp(z, -1.0, 1.0)
        b = z.shape[0]
        if self.dec_masks.numel():
            # (G*B, latent) rows through D_X, one block of B per decoder mask group.
            z = (z[None] * self.dec_masks[:, None]).reshape(self.n_groups * b, -1)
        e = run_fused(z, self._dec).reshape(self.n_groups, b, -1)
        # Every head reads its group's (B, embed) block: (H, B, embed) -> (H, B, max_dof).
        h = _run_stacked(e.index_select(0, self.head_group), self._heads)
        u = torch.tanh(h.transpose(0, 1).reshape(b, -1).index_select(1, self.head_pick))
        return torch.clamp(self.q_mid + self.q_half * u, min=self.q_lower, max=self.q_upper)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """``decode(encode(x))``: source input ``(B, in_dim)`` -> joints ``(B, out_dim)``."""
        return self.decode(self.encode(x))

    def split(self, q: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Cut ``(B, out_dim)`` joints into one ``(B, dof)`` view per target, in order."""
        return torch.split(q, self.dofs, dim=1)
