"""Training the goal-conditioned latent policy on human motion only (paper Section II-E).

    xcontrol train-policy --checkpoint xcontrol/assets/latent_default.pt \
        --out xcontrol/assets/policy_default.pt [--config configs/train/policy.yaml]

Data: human reaching sequences from the synthetic generator
(:meth:`~xcontrol.human.synthetic.HumanPoseGenerator.reaching_batch`: random start and target
poses of both arms, a minimum-jerk move, then a hold) plus any configured motion files
(HumanML3D ``.npy`` files or folders, BVH), all at the policy's frame rate ``fps``. Every frame is
encoded once with the frozen human encoder E_h of the latent checkpoint; only each arm's 16-D
subspace latent and its normalized hand position (wrist relative to the shoulder, in the body
frame, divided by the arm length: the ``ee`` of the segment features) are kept.

Training triplets, as in the paper: frames ``t``, ``t + 1`` and ``t_G`` (``t < t_G``, at most
``max_goal_s`` apart) of one sequence and one arm give

* ``z_t``: the arm latent of ``E_h(x_t)``;
* ``d_t = z_{t+1} - z_t``: the latent step per frame (``1 / fps`` seconds);
* ``v̄ = (p_hand(t_G) - p_hand(t)) / (t_G - t)`` [arm lengths/s].

Arms: one network serves both arms. The LA and RA subspaces are separate 16-D spaces whose
geometry the latent training chose independently, so mirroring one arm's data onto the other
would feed the network latents of the wrong space; instead both arms' triplets are pooled and
the condition carries an arm code (``v̄`` plus ``a`` = +1 for RA, -1 for LA: ``v_dim`` 4,
normalized with the rest of the condition). Intentions stay in each arm's own body-frame
coordinates. ``arms: [RA]`` trains the paper's right-arm-only policy (``v_dim`` 3). Motion files
can also be added mirrored (``data.mirror``: left and right swapped, y negated), which balances
handedness; the synthetic generator is symmetric already.

Loss: the paper's ``||d - d̂||^2 + kl_weight * KL`` in raw latent units. Raw latent steps are
small (~1e-2 per frame), so with the paper's weight 1e-4 the KL term keeps the posterior close to
the prior and the decoder learns to predict d from (z_t, v̄) — what inference with prior noise
(or w = 0) needs. Measuring the reconstruction in units of ``d_std`` instead
(``normalized_recon: true``) makes the KL term negligible: the decoder then reads d from w and
decoding from the prior is no better than predicting zero (held-out ``recon_prior`` versus
``recon_zero``, both reported). Normalization statistics (z, v̄, d) are set from the training data
before the first step. The checkpoint is written once, atomically, at the end, with its metadata
(latent checkpoint path, file hash and core hash, config, data sources, code revision, held-out
losses); an existing file is never replaced without ``force``.
"""

from __future__ import annotations

import hashlib
import logging
import math
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from xcontrol.errors import CheckpointError, ConfigError, MotionFormatError
from xcontrol.human.motion import Motion
from xcontrol.model.checkpoint import load_checkpoint, save_checkpoint
from xcontrol.model.latent import LatentSpaceModel
from xcontrol.model.policy import CVAEPolicy
from xcontrol.policy.runner import ARM_CODE, PolicySpec, latent_core_sha256
from xcontrol.representation.features import BODY_DIM
from xcontrol.representation.skeleton import ARM_SEGMENTS, KEYPOINTS
from xcontrol.schema import build, load_yaml, to_dict
from xcontrol.training.data import featurize
from xcontrol.training.latent import code_revision
from xcontrol.training.progress import Progress

log = logging.getLogger(__name__)

#: Offset added to the seed for the held-out sequences.
_HELDOUT_SEED_OFFSET = 104729
#: Triplets used to set the normalization statistics and the v_max statistic.
_NORM_TRIPLETS = 100_000
#: Held-out triplets.
_HELDOUT_TRIPLETS = 8192
#: Frames encoded per E_h call.
_ENCODE_CHUNK = 8192
#: The percentile of training intention speeds recorded as ``v_max`` (metadata).
_V_MAX_PERCENTILE = 99.9


# ---------------------------------------------------------------------------------- config
@dataclass(frozen=True, kw_only=True)
class PolicyModelConfig:
    hidden: int = 256        # units per hidden layer of the c-VAE encoder and decoder (paper)
    layers: int = 8          # linear layers per network (paper)
    latent_dim: int = 32     # size of the c-VAE latent w (paper)

    def __post_init__(self) -> None:
        for name in ("hidden", "layers", "latent_dim"):
            if getattr(self, name) < 1:
                raise ConfigError(f"model.{name} must be >= 1, got {getattr(self, name)}")


@dataclass(frozen=True, kw_only=True)
class PolicyDataConfig:
    synthetic_sequences: int = 6000             # synthetic reaching sequences (0 = none)
    duration_s: tuple[float, float] = (1.0, 3.0)  # [s] range of a synthetic sequence's length
    hold_fraction: tuple[float, float] = (0.1, 0.4)  # share of a sequence holding the target
    straight_paths: bool = True                 # straight-line wrist paths where IK allows
    chunk: int = 250                            # sequences per generator call (one length each)
    humanml3d: tuple[Path, ...] = ()            # HumanML3D new_joints .npy files or folders
    bvh: tuple[Path, ...] = ()                  # BVH files
    mirror: bool = True                         # also use mirrored copies of the motion files
    synthetic_fraction: float = 0.5             # share of synthetic triplets when files given
    max_goal_s: float = 3.0                     # [s] largest t_G - t of a triplet

    def __post_init__(self) -> None:
        if self.synthetic_sequences < 0 or self.chunk < 1:
            raise ConfigError(f"data.synthetic_sequences must be >= 0 and data.chunk >= 1, got "
                              f"{self.synthetic_sequences} and {self.chunk}")
        if self.synthetic_sequences == 0 and not self.humanml3d and not self.bvh:
            raise ConfigError("data: no source (synthetic_sequences is 0 and no files given)")
        lo, hi = self.duration_s
        if not 0 < lo <= hi:
            raise ConfigError(f"data.duration_s must satisfy 0 < lo <= hi [s], got "
                              f"{list(self.duration_s)}")
        lo, hi = self.hold_fraction
        if not 0 <= lo <= hi < 1:
            raise ConfigError(f"data.hold_fraction must satisfy 0 <= lo <= hi < 1, got "
                              f"{list(self.hold_fraction)}")
        if not 0.0 <= self.synthetic_fraction <= 1.0:
            raise ConfigError(f"data.synthetic_fraction must be in [0, 1], got "
                              f"{self.synthetic_fraction}")
        if not self.max_goal_s > 0:
            raise ConfigError(f"data.max_goal_s must be > 0 [s], got {self.max_goal_s}")


@dataclass(frozen=True, kw_only=True)
class PolicyEvalConfig:
    every: int = 500            # steps between held-out evaluations
    sequences: int = 200        # held-out synthetic sequences (a seed training never uses)

    def __post_init__(self) -> None:
        if self.every < 1 or self.sequences < 1:
            raise ConfigError(f"eval.every and eval.sequences must be >= 1, got {self.every} "
                              f"and {self.sequences}")


@dataclass(frozen=True, kw_only=True)
class PolicyTrainConfig:
    arms: tuple[str, ...] = ("LA", "RA")   # arm subspaces the policy serves (see module doc)
    fps: float = 50.0                      # [Hz] frame rate of the data = the control rate
    steps: int = 4000
    batch: int = 1024                      # triplets per step
    lr: float = 1e-3                       # Adam, constant (paper)
    kl_weight: float = 1e-4                # lambda_KL (paper)
    normalized_recon: bool = False         # reconstruction in units of d_std (else raw, paper)
    seed: int = 0
    threads: int = 0                       # torch threads; 0 = leave torch's default
    model: PolicyModelConfig = field(default_factory=PolicyModelConfig)
    data: PolicyDataConfig = field(default_factory=PolicyDataConfig)
    eval: PolicyEvalConfig = field(default_factory=PolicyEvalConfig)

    def __post_init__(self) -> None:
        arms = tuple(self.arms)
        if not arms or any(a not in ARM_SEGMENTS for a in arms) or len(set(arms)) != len(arms):
            raise ConfigError(f"arms must be distinct names from {', '.join(ARM_SEGMENTS)}, got "
                              f"{list(arms)}")
        object.__setattr__(self, "arms", tuple(a for a in ARM_SEGMENTS if a in arms))
        if not (math.isfinite(self.fps) and self.fps > 0):
            raise ConfigError(f"fps must be > 0 [Hz], got {self.fps}")
        if self.steps < 1 or self.batch < 1:
            raise ConfigError(f"steps and batch must be >= 1, got {self.steps} and {self.batch}")
        if not self.lr > 0 or not self.kl_weight >= 0:
            raise ConfigError(f"lr must be > 0 and kl_weight >= 0, got {self.lr} and "
                              f"{self.kl_weight}")
        if self.threads < 0:
            raise ConfigError(f"threads must be >= 0, got {self.threads}")


def load_policy_config(path: str | Path) -> PolicyTrainConfig:
    """Read and validate a policy training config; errors name the file and the key. Motion
    file paths are resolved relative to the config's folder and must exist."""
    data = load_yaml(path)
    cfg = build(PolicyTrainConfig, data, f"{path}:")
    base = Path(path).parent
    dc = cfg.data
    resolved = {}
    for key in ("humanml3d", "bvh"):
        paths = tuple(p if p.is_absolute() else base / p for p in getattr(dc, key))
        for p in paths:
            if not p.exists():
                raise ConfigError(f"{path}: data.{key}: {p} does not exist")
        resolved[key] = paths
    return replace(cfg, data=replace(dc, **resolved))


# ---------------------------------------------------------------------------------- data
@dataclass
class ReachData:
    """Encoded human sequences: per frame, each arm's latent and normalized hand position.

    Attributes:
        z: (N, A, z_dim) arm latents of E_h, float32, arms in ``arms`` order.
        ee: (N, A, 3) normalized hand positions [arm lengths], float32.
        starts: (S,) first frame of each sequence in ``z``.
        lengths: (S,) frames per sequence (>= 2).
        synthetic: (S,) whether each sequence is synthetic.
        arms: The arm segments.
        fps: Frame rate [Hz].
        sources: Human data sources (for the metadata).
    """

    z: torch.Tensor
    ee: torch.Tensor
    starts: np.ndarray
    lengths: np.ndarray
    synthetic: np.ndarray
    arms: tuple[str, ...]
    fps: float
    sources: list[str]

    @property
    def frames(self) -> int:
        return int(self.z.shape[0])

    def weights(self, synthetic_fraction: float) -> np.ndarray:
        """Sampling probability of each sequence: by frame count, with ``synthetic_fraction``
        of the mass on synthetic sequences when both kinds are present."""
        w = (self.lengths - 1).astype(np.float64)
        syn, real = self.synthetic, ~self.synthetic
        if syn.any() and real.any():
            w = np.where(syn, w / w[syn].sum() * synthetic_fraction,
                         w / w[real].sum() * (1.0 - synthetic_fraction))
        return w / w.sum()

    def sample(self, n: int, rng: np.random.Generator, max_goal_frames: int,
               weights: np.ndarray, spec: PolicySpec
               ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``n`` random triplets.

        Returns:
            ``(z_t (n, z_dim), condition (n, spec.v_dim), d (n, z_dim))``; the condition is
            v̄ [arm lengths/s] plus the arm code when the spec has one.
        """
        seq = rng.choice(len(self.starts), size=n, p=weights)
        length = self.lengths[seq]
        t = np.floor(rng.random(n) * (length - 1)).astype(np.int64)          # 0 .. L-2
        last = np.minimum(length - 1, t + max_goal_frames)
        tg = t + 1 + np.floor(rng.random(n) * (last - t)).astype(np.int64)   # t+1 .. last
        arm = rng.integers(0, len(self.arms), n)
        i = torch.from_numpy(self.starts[seq] + t)
        g = torch.from_numpy(self.starts[seq] + tg)
        a = torch.from_numpy(arm)
        z_t = self.z[i, a]
        d = self.z[i + 1, a] - z_t
        v = (self.ee[g, a] - self.ee[i, a]) * (self.fps / torch.from_numpy(tg - t)
                                                 .to(torch.float32))[:, None]
        if spec.arm_code:
            code = torch.tensor([ARM_CODE[s] for s in self.arms])[a]
            v = torch.cat([v, code[:, None]], dim=1)
        return z_t, v, d


def _mirror(motion: Motion) -> Motion:
    """Left and right swapped, y negated (the subject's mirror image)."""
    swap = {n: ("r_" + n[2:] if n.startswith("l_") else "l_" + n[2:] if n.startswith("r_")
                else n) for n in motion.names}
    names = tuple(k for k in KEYPOINTS if k in swap.values())
    col = {swap[n]: i for i, n in enumerate(motion.names)}
    kp = motion.keypoints[:, [col[n] for n in names]] * np.array([1.0, -1.0, 1.0])
    return Motion(kp, names, motion.fps, f"{motion.source} (mirrored)", motion.timestamps)


def _load_motions(cfg: PolicyDataConfig) -> list[Motion]:
    from xcontrol.human.bvh import load_bvh
    from xcontrol.human.humanml3d import load_humanml3d, load_humanml3d_folder

    motions: list[Motion] = []
    for p in cfg.humanml3d:
        motions += load_humanml3d_folder(p) if Path(p).is_dir() else [load_humanml3d(p)]
    for p in cfg.bvh:
        motions.append(load_bvh(p))
    return motions


class _Encoder:
    """Frames -> (arm latents, normalized hands) with the frozen E_h."""

    def __init__(self, latent: LatentSpaceModel, arms: tuple[str, ...]) -> None:
        self.latent = latent
        self.arms = arms
        self.slices = [latent.segment_slice(a) for a in arms]

    @torch.no_grad()
    def flat(self, flat: torch.Tensor, ee: list[torch.Tensor]) -> tuple[torch.Tensor, ...]:
        zs = []
        for start in range(0, flat.shape[0], _ENCODE_CHUNK):
            zs.append(self.latent.encode_human(flat[start:start + _ENCODE_CHUNK]))
        z = torch.cat(zs)
        za = torch.stack([z[:, s] for s in self.slices], dim=1)
        return za, torch.stack(ee, dim=1).to(torch.float32)

    def world(self, kp: np.ndarray) -> tuple[torch.Tensor, ...]:
        """(F, 14, 3) keypoints [m] in KEYPOINTS order."""
        hb = featurize(kp)
        return self.flat(hb.flat, [hb.feats[a].ee for a in self.arms])

    def motion(self, m: Motion) -> tuple[torch.Tensor, ...]:
        from xcontrol.retarget.latent import human_motion_features

        flat, feats = human_motion_features(m.keypoints, m.names, self.arms, m.source)
        return self.flat(flat, [feats[a].ee for a in self.arms])


def build_reach_data(latent: LatentSpaceModel, cfg: PolicyTrainConfig, seed: int,
                     synthetic_sequences: int, use_files: bool = True,
                     progress: Progress | None = None) -> ReachData:
    """Generate / load the human sequences and encode every frame.

    Args:
        latent: The latent space (its E_h is used, frozen).
        cfg: The training config (arms, fps, data).
        seed: Seed of the synthetic generator.
        synthetic_sequences: How many synthetic sequences to make.
        use_files: Also load the configured motion files.
        progress: For status messages.

    Returns:
        The encoded :class:`ReachData`.

    Raises:
        MotionFormatError: A motion file cannot be read; ConfigError: no usable sequence.
    """
    from xcontrol.human.synthetic import HumanPoseGenerator

    dc = cfg.data
    enc = _Encoder(latent, cfg.arms)
    rng = np.random.default_rng(seed)
    gen = HumanPoseGenerator(seed)
    zs, ees, lengths, synthetic, sources = [], [], [], [], []
    done = 0
    while done < synthetic_sequences:
        n = min(dc.chunk, synthetic_sequences - done)
        frames = max(2, int(round(rng.uniform(*dc.duration_s) * cfg.fps)) + 1)
        batch = gen.reaching_batch(n, frames, cfg.fps, hold_fraction=dc.hold_fraction,
                                   straight_paths=dc.straight_paths)
        z, ee = enc.world(batch.keypoints.reshape(n * frames, len(KEYPOINTS), 3))
        zs.append(z)
        ees.append(ee)
        lengths += [frames] * n
        synthetic += [True] * n
        done += n
    if synthetic_sequences:
        sources.append(f"synthetic reaching (seed={seed}, sequences={synthetic_sequences}, "
                       f"duration={list(dc.duration_s)} s)")
    if use_files and (dc.humanml3d or dc.bvh):
        motions = _load_motions(dc)
        if dc.mirror:
            motions = motions + [_mirror(m) for m in motions]
        skipped = 0
        for m in motions:
            if abs(m.fps - cfg.fps) > 1e-9:
                m = m.resample(cfg.fps)
            try:
                z, ee = enc.motion(m)
            except MotionFormatError as e:
                log.warning("skipping %s: %s", m.source, e)
                skipped += 1
                continue
            if m.frames < 2 or not (torch.all(torch.isfinite(z)) and torch.all(torch.isfinite(ee))):
                skipped += 1
                continue
            zs.append(z)
            ees.append(ee)
            lengths.append(m.frames)
            synthetic.append(False)
            sources.append(m.source)
        if skipped:
            log.warning("skipped %d motion(s) without finite arm keypoints", skipped)
    if not lengths:
        raise ConfigError("policy training: no usable human sequence")
    lengths_a = np.asarray(lengths, dtype=np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths_a)[:-1]]).astype(np.int64)
    data = ReachData(z=torch.cat(zs), ee=torch.cat(ees), starts=starts, lengths=lengths_a,
                     synthetic=np.asarray(synthetic, dtype=bool), arms=cfg.arms,
                     fps=cfg.fps, sources=sources)
    if progress is not None:
        progress.message(f"[data] {len(lengths)} sequences, {data.frames} frames encoded")
    return data


# ---------------------------------------------------------------------------------- training
def file_sha256(path: str | Path) -> str:
    """SHA-256 of a file's bytes."""
    h = hashlib.sha256()
    with Path(path).open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _set_normalization(policy: CVAEPolicy, z: torch.Tensor, v: torch.Tensor,
                       d: torch.Tensor) -> None:
    def std(x: torch.Tensor) -> torch.Tensor:
        return x.std(dim=0).clamp_min(1e-6)

    policy.set_normalization(z_mean=z.mean(0), z_std=std(z), v_mean=v.mean(0), v_std=std(v),
                             d_mean=d.mean(0), d_std=std(d))


@torch.no_grad()
def evaluate_policy(policy: CVAEPolicy, batch: tuple[torch.Tensor, ...],
                    generator: torch.Generator) -> dict[str, float]:
    """Held-out losses: ``recon`` and ``kl`` (decoding a posterior sample),
    ``recon_prior`` (decoding with w = 0, what the deterministic runner does) and
    ``recon_zero`` (predicting d = 0), all in units of d_std per dimension."""
    policy.eval()
    z, v, d = batch
    d_hat, mu, logvar = policy(z, v, d, generator=generator)
    recon, kl = policy.loss_terms(d, d_hat, mu, logvar, normalized=True)
    prior = policy.sample(z, v, deterministic=True)
    recon_prior = (((d - prior) / policy.d_std) ** 2).sum(1).mean()
    recon_zero = ((d / policy.d_std) ** 2).sum(1).mean()
    return {"recon": round(float(recon), 5), "kl": round(float(kl), 4),
            "recon_prior": round(float(recon_prior), 5),
            "recon_zero": round(float(recon_zero), 5)}


def train_policy(cfg: PolicyTrainConfig, checkpoint: str | Path, out: str | Path, *,
                 force: bool = False, progress: Progress | None = None) -> dict[str, Any]:
    """Train a policy in the latent space of ``checkpoint`` and write it to ``out``.

    Args:
        cfg: The training config.
        checkpoint: The latent checkpoint (its E_h encodes the human data).
        out: The policy checkpoint to write.
        force: Replace an existing ``out``.
        progress: Live display (default: stderr).

    Returns:
        The metadata written with the checkpoint.

    Raises:
        CheckpointError: ``out`` exists without ``force`` or is the latent checkpoint, or the
            latent checkpoint is unusable (coupled, or lacking an arm subspace).
        ConfigError: Training diverged, or no data.
    """
    checkpoint, out = Path(checkpoint), Path(out)
    if out.exists() and not force:
        raise CheckpointError(f"{out} already exists; pass --force to overwrite it")
    if out.resolve() == checkpoint.resolve():
        raise CheckpointError(f"--out {out} is the latent checkpoint; write to another file")
    t_start = time.monotonic()
    if cfg.threads > 0:
        torch.set_num_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    latent, latent_meta = load_checkpoint(checkpoint, kind="latent")
    if latent.coupled:
        raise CheckpointError(f"{checkpoint}: a coupled latent space has no arm subspaces; the "
                              "policy needs the decoupled model")
    if latent.human_dim != BODY_DIM:
        raise CheckpointError(f"{checkpoint}: E_h reads {latent.human_dim} features, this "
                              f"xcontrol computes {BODY_DIM}")
    missing = [a for a in cfg.arms if a not in latent.segments]
    if missing:
        raise CheckpointError(f"{checkpoint}: no latent subspace for arm(s) {missing}")
    progress = progress or Progress(cfg.steps)
    t_data = time.monotonic()
    data = build_reach_data(latent, cfg, cfg.seed, cfg.data.synthetic_sequences,
                            progress=progress)
    # Held-out chunks are small so that they span the durations like the training data.
    held_chunk = min(cfg.data.chunk, max(1, cfg.eval.sequences // 8))
    held = build_reach_data(latent, replace(cfg, data=replace(cfg.data, chunk=held_chunk)),
                            cfg.seed + _HELDOUT_SEED_OFFSET, cfg.eval.sequences, use_files=False)
    data_s = time.monotonic() - t_data
    progress.message(f"[data] built in {data_s:.0f} s")
    rng = np.random.default_rng(cfg.seed)
    max_goal = max(1, int(round(cfg.data.max_goal_s * cfg.fps)))
    weights = data.weights(cfg.data.synthetic_fraction)
    spec0 = PolicySpec(arms=cfg.arms, arm_code=len(cfg.arms) > 1, fps=cfg.fps)
    z_n, v_n, d_n = data.sample(_NORM_TRIPLETS, rng, max_goal, weights, spec0)
    speed = v_n[:, :3].norm(dim=1).numpy()
    v_max = float(np.percentile(speed, _V_MAX_PERCENTILE))
    spec = replace(spec0, latent_core_sha256=latent_core_sha256(latent))
    mc = cfg.model
    policy = CVAEPolicy(z_dim=latent.subspace_dim, v_dim=spec.v_dim, latent_dim=mc.latent_dim,
                        hidden=mc.hidden, layers=mc.layers)
    _set_normalization(policy, z_n, v_n, d_n)
    held_rng = np.random.default_rng(cfg.seed + _HELDOUT_SEED_OFFSET)
    held_batch = held.sample(_HELDOUT_TRIPLETS, held_rng, max_goal,
                             held.weights(cfg.data.synthetic_fraction), spec)
    gen = torch.Generator().manual_seed(cfg.seed)
    eval_gen_seed = cfg.seed + 1
    optimizer = torch.optim.Adam(policy.parameters(), lr=cfg.lr)
    history: list[dict[str, Any]] = []
    ema: dict[str, float] = {}
    for step in range(1, cfg.steps + 1):
        policy.train()
        z, v, d = data.sample(cfg.batch, rng, max_goal, weights, spec)
        d_hat, mu, logvar = policy(z, v, d, generator=gen)
        recon, kl = policy.loss_terms(d, d_hat, mu, logvar, normalized=cfg.normalized_recon)
        loss = recon + cfg.kl_weight * kl
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        with torch.no_grad():
            recon_n = (((d - d_hat) / policy.d_std) ** 2).sum(1).mean()
        # Displayed: the reconstruction in units of d_std (raw values are ~1e-5), as held out.
        values = {"recon_n": float(recon_n), "kl": float(kl.detach()),
                  "loss": float(loss.detach())}
        for k, val in values.items():
            if not math.isfinite(val):
                raise ConfigError(f"policy training diverged at step {step}: {k} = {val}; "
                                  "lower lr in the config")
            ema[k] = val if k not in ema else 0.95 * ema[k] + 0.05 * val
        progress.update(step, ema)
        if step % cfg.eval.every == 0 or step == cfg.steps:
            ev = evaluate_policy(policy, held_batch, torch.Generator().manual_seed(eval_gen_seed))
            history.append({"step": step, "losses": {k: round(x, 5) for k, x in ema.items()},
                            "heldout": ev})
            progress.message(f"[held-out @ step {step}] recon {ev['recon']:.4f}  prior "
                             f"{ev['recon_prior']:.4f}  zero {ev['recon_zero']:.4f}  "
                             f"kl {ev['kl']:.2f}")
    progress.update(cfg.steps, ema, force=True)
    progress.close()
    policy.eval()
    meta = {
        "kind": "policy",
        **spec.to_metadata(),
        "v_max": v_max,
        "latent_checkpoint": str(checkpoint),
        "latent_sha256": file_sha256(checkpoint),
        "latent_robots": list(latent.robot_names),
        "latent_code_revision": str(latent_meta.get("code_revision", "unknown")),
        "config": to_dict(cfg),
        "data_sources": [str(s) for s in data.sources],
        "frames": data.frames,
        "code_revision": code_revision(),
        "steps": cfg.steps,
        "wall_s": round(time.monotonic() - t_start, 1),
        "data_wall_s": round(data_s, 1),
        "heldout": history[-1]["heldout"],
        "history": history[-50:],
    }
    save_checkpoint(out, policy, kind="policy", metadata=meta, overwrite=force)
    return meta
