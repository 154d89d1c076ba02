"""Training the unified latent space (paper Section II-C) and adding a robot (Section II-D).

``xcontrol train --config configs/train/default.yaml --out runs/latent.pt`` runs
:func:`train_latent`; ``xcontrol add-robot --checkpoint CK --robot talos --out CK2`` runs
:func:`add_robot`. Every step mixes human poses (synthetic generator and configured datasets)
with robot poses sampled uniformly in joint space and passed through FK on the fly; no robot
dataset is stored.

Losses per step (weights from the config; paper values by default):

* contrastive: random triplets per subspace, positive = the one closer to the anchor under S_k;
* reconstruction: ``||u - u_hat||`` of each robot's joints normalized to [-1, 1] by its limits;
* latent consistency: ``||E_h(x) - E_X(D_X(E_h(x)))||``;
* temporal: normalized hand velocity of human pose pairs versus the EE velocity of their decoded
  robot poses (differentiable FK);
* FK consistency (beyond the paper, ``loss.fk_consistency > 0``): S_k between each human pose and
  the FK of its decoded robot pose.

Checkpoints are written atomically; a sibling ``<out>.state`` file keeps the optimizer and RNG
state so that ``--resume`` continues a run where it stopped.
"""

from __future__ import annotations

import logging
import math
import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from xcontrol.errors import CheckpointError, ConfigError
from xcontrol.model.checkpoint import load_checkpoint, save_checkpoint
from xcontrol.model.latent import LatentSpaceModel, RobotSpec
from xcontrol.representation import metrics
from xcontrol.representation.features import BODY_DIM
from xcontrol.robots.catalog import load_robot
from xcontrol.robots.model import RobotModel
from xcontrol.schema import to_dict
from xcontrol.training.config import AdaptConfig, TrainConfig
from xcontrol.training.data import HumanBatch, HumanData, featurize
from xcontrol.training.losses import (
    fk_consistency_loss,
    make_pool,
    triplet_loss_coupled,
    triplet_loss_decoupled,
    velocity_loss,
)
from xcontrol.training.progress import Progress

log = logging.getLogger(__name__)

#: Offset added to the training seed for the held-out evaluation poses.
_HELDOUT_SEED_OFFSET = 7919


def robot_spec(model: RobotModel) -> RobotSpec:
    """The model-layer description of a robot (name, DoF, limits, segments)."""
    return RobotSpec(name=model.name, dof=model.dof, lower=tuple(model.limits.lower.tolist()),
                     upper=tuple(model.limits.upper.tolist()), segments=model.segment_names)


def code_revision() -> str:
    """``git describe`` of the source tree, with ``-dirty`` when it has changes; or unknown."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty"],
                             capture_output=True, text=True, timeout=5, check=True)
        return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"


@dataclass
class StepResult:
    losses: dict[str, float]


class LatentTrainer:
    """One optimisation step and the held-out evaluation.

    Args:
        model: The latent-space model.
        robots: Kinematic models of every robot in ``model`` (name -> model).
        train_robots: Robots whose embeddings (and, unless ``adapt``, the core) are trained.
        cfg: Training or adaptation config.
        human: Human pose source.
        adapt: Only ``train_robots``' E_r / D_r are trained (the core is frozen).
    """

    def __init__(self, model: LatentSpaceModel, robots: dict[str, RobotModel],
                 train_robots: list[str], cfg: TrainConfig | AdaptConfig, human: HumanData,
                 adapt: bool = False) -> None:
        self.model, self.robots, self.cfg, self.human = model, robots, cfg, human
        self.train_robots = list(train_robots)
        self.context_robots = [r for r in model.robot_names if r not in self.train_robots]
        self.adapt = adapt
        self.coupled = model.coupled
        self.generator = torch.Generator().manual_seed(cfg.seed)
        if adapt:
            model.freeze_core(True)
            params = [p for r in self.train_robots for p in model.robot_parameters(r)]
        else:
            params = [p for p in model.parameters() if p.requires_grad]
        self.params = params
        self.optimizer = torch.optim.Adam(params, lr=cfg.lr, foreach=True)
        self.step_count = 0
        self.slices = {s: model.segment_slice(s) for s in model.segments} \
            if not self.coupled else {}
        heldout = HumanData(cfg.human_data, cfg.seed + _HELDOUT_SEED_OFFSET)
        self.heldout = featurize(heldout.poses(cfg.eval.poses))

    def _robot_features(self, name: str, q: torch.Tensor) -> dict:
        return self.robots[name].features(q)

    def learning_rate(self, step: int) -> float:
        """Learning rate of optimisation step ``step`` (0-based): ``cfg.lr``, or a cosine from
        ``cfg.lr`` at step 0 to ``cfg.lr_final`` at the last step. A function of the step
        alone, so a resumed run continues the same schedule."""
        cfg = self.cfg
        if cfg.lr_final is None or cfg.steps <= 1:
            return cfg.lr
        frac = min(step, cfg.steps - 1) / (cfg.steps - 1)
        return cfg.lr_final + 0.5 * (cfg.lr - cfg.lr_final) * (1.0 + math.cos(math.pi * frac))

    def step(self) -> dict[str, float]:
        """Run one optimisation step; returns the (unweighted) losses."""
        cfg, model = self.cfg, self.model
        lr = self.learning_rate(self.step_count)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        w = cfg.loss
        model.train()
        a, b = self.human.pairs(cfg.batch.human)
        ha = featurize(a)
        z_h = model.encode_human(ha.flat)
        parts = [(z_h, ha.feats)]
        losses: dict[str, torch.Tensor] = {}
        rec = []
        for name in self.train_robots + self.context_robots:
            q = self.robots[name].sample(cfg.batch.robot, self.generator)
            with torch.no_grad():
                feats = self._robot_features(name, q)
            if name in self.train_robots:
                z_r = model.encode_robot(name, q)
                u = model.normalize_joints(name, q)
                u_hat = model.decode_robot(name, z_r, normalized=True)
                rec.append((u - u_hat).norm(dim=-1).mean())
            else:
                with torch.no_grad():
                    z_r = model.encode_robot(name, q)
            parts.append((z_r, feats))
        pool = make_pool(parts)
        if self.coupled:
            losses["triplet"] = triplet_loss_coupled(pool, cfg.batch.triplets, w.margin, w.omega,
                                                     self.generator)
        else:
            losses["triplet"] = triplet_loss_decoupled(pool, self.slices, cfg.batch.triplets,
                                                       w.margin, w.omega, self.generator)
        losses["rec"] = torch.stack(rec).mean()
        # D_X runs once per human pose; its output feeds the latent-consistency loss and, for
        # the first `temporal` poses, every robot's decoder.
        n_t = cfg.batch.temporal
        hb = featurize(b[:n_t])
        ha_t = HumanBatch(flat=ha.flat[:n_t], feats={s: _take(f, slice(0, n_t))
                                                    for s, f in ha.feats.items()})
        # D_X of the human pose pairs, once per decoder mask group of the trained robots.
        e_ab: dict[str, torch.Tensor] = {}
        with torch.set_grad_enabled(not self.adapt):
            z_ab = torch.cat([z_h[:n_t], model.encode_human(hb.flat)])
            e_h = None
            if not self.adapt:
                e_h = model.decode_embedding(z_h)
                losses["ltc"] = (z_h - model.cross_encoder(e_h)).norm(dim=-1).mean()
            for mask, names in model.decoder_groups(self.train_robots):
                if mask is None and e_h is not None:
                    e = torch.cat([e_h[:n_t], model.decode_embedding(z_ab[n_t:])])
                else:
                    e = model.decode_embedding(z_ab, mask=mask)
                e_ab.update({n: e for n in names})
        temp, fkc = [], []
        dt = cfg.human_data.pair_dt_s
        for name in self.train_robots:
            q_ab = model.embedding(name).decode(e_ab[name])
            f_ab = self._robot_features(name, q_ab)
            f_a = {s: _take(f, slice(0, n_t)) for s, f in f_ab.items()}
            f_b = {s: _take(f, slice(n_t, 2 * n_t)) for s, f in f_ab.items()}
            temp.append(velocity_loss(ha_t.feats, hb.feats, f_a, f_b, dt))
            if w.fk_consistency > 0:
                fkc.append(fk_consistency_loss(ha_t.feats, f_a, w.fkc_omega))
        losses["temp"] = torch.stack(temp).mean()
        if fkc:
            losses["fkc"] = torch.stack(fkc).mean()
        weights = {"triplet": w.contrastive, "rec": w.reconstruction,
                   "ltc": w.latent_consistency, "temp": w.temporal, "fkc": w.fk_consistency}
        total = sum(weights[k] * v for k, v in losses.items())
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        self.optimizer.step()
        self.step_count += 1
        out = {k: float(v.detach()) for k, v in losses.items()}
        out["total"] = float(total.detach())
        return out

    @torch.no_grad()
    def evaluate(self, robots: list[str] | None = None) -> dict[str, dict[str, float]]:
        """Held-out metrics of human -> robot retargeting on synthetic poses training never saw:
        mean limb angle [deg], RS and NDS per robot."""
        self.model.eval()
        out = {}
        z = self.model.encode_human(self.heldout.flat)
        for name in robots or self.model.robot_names:
            q = self.model.decode_robot(name, z)
            feats = self.robots[name].features(q)
            human = {s: self.heldout.feats[s] for s in feats}
            out[name] = {"limb_deg": round(metrics.limb_angle_deg(human, feats), 4),
                         "rs": round(metrics.rs(human, feats), 5),
                         "nds": round(metrics.nds(human, feats), 5)}
        return out

    # ------------------------------------------------------------------ resumable state
    def state(self) -> dict[str, Any]:
        return {"step": self.step_count, "optimizer": self.optimizer.state_dict(),
                "torch_rng": self.generator.get_state(),
                "numpy_rng": _np_state(self.human.rng)}

    def load_state(self, state: dict[str, Any]) -> None:
        self.step_count = int(state["step"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["torch_rng"])
        self.human.rng.bit_generator.state = _np_state_restore(state["numpy_rng"])


def _take(f, sl: slice):
    from xcontrol.representation.features import SegmentFeatures

    return SegmentFeatures(quats=f.quats[sl], dirs=f.dirs[sl],
                           ee=None if f.ee is None else f.ee[sl],
                           arm_length=None if f.arm_length is None else f.arm_length[sl])


def _np_state(rng: np.random.Generator) -> dict[str, Any]:
    st = rng.bit_generator.state
    return {"bit_generator": st["bit_generator"], "state": {k: int(v) for k, v in
                                                            st["state"].items()},
            "has_uint32": int(st["has_uint32"]), "uinteger": int(st["uinteger"])}


def _np_state_restore(st: dict[str, Any]) -> dict[str, Any]:
    return {"bit_generator": st["bit_generator"], "state": dict(st["state"]),
            "has_uint32": st["has_uint32"], "uinteger": st["uinteger"]}


def _state_path(out: Path) -> Path:
    return out.with_name(out.name + ".state")


def _save_state(path: Path, state: dict[str, Any]) -> None:
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    torch.save(state, tmp)
    os.replace(tmp, path)


def _metadata(cfg: TrainConfig | AdaptConfig, robots: dict[str, RobotModel], human: HumanData,
              trainer: LatentTrainer, wall_s: float, history: list[dict], extra: dict) -> dict:
    return {
        "robots": {n: {"profile_sha256": m.profile.sha256, "dof": m.dof,
                       "segments": list(m.segment_names)} for n, m in robots.items()},
        "config": to_dict(cfg),
        "data_sources": [str(s) for s in human.sources],
        "code_revision": code_revision(),
        "steps": trainer.step_count,
        "wall_s": round(wall_s, 1),
        "heldout": trainer.evaluate(),
        "history": history[-50:],
        **extra,
    }


def _set_threads(threads: int) -> None:
    if threads > 0:
        torch.set_num_threads(threads)


def _run(trainer: LatentTrainer, total_steps: int, out: Path, metadata_fn, progress: Progress,
         checkpoint_every: int, eval_every: int, history: list[dict], t_start: float) -> None:
    losses: dict[str, float] = {}
    ema: dict[str, float] = {}
    while trainer.step_count < total_steps:
        losses = trainer.step()
        for k, v in losses.items():
            ema[k] = v if k not in ema else 0.95 * ema[k] + 0.05 * v
            if not math.isfinite(v):
                raise ConfigError(f"training diverged at step {trainer.step_count}: "
                                  f"loss {k} = {v}; lower lr in the config")
        step = trainer.step_count
        progress.update(step, ema)
        if step % eval_every == 0 or step == total_steps:
            ev = trainer.evaluate()
            history.append({"step": step, "losses": {k: round(v, 5) for k, v in ema.items()},
                            "lr": trainer.learning_rate(step - 1), "heldout": ev})
            progress.message(f"[held-out @ step {step}] " + "  ".join(
                f"{n}: {m['limb_deg']:.2f} deg, NDS {m['nds']:.4f}" for n, m in ev.items()))
        if step % checkpoint_every == 0 or step == total_steps:
            save_checkpoint(out, trainer.model, kind="latent",
                            metadata=metadata_fn(time.monotonic() - t_start), overwrite=True)
            _save_state(_state_path(out), trainer.state())
    progress.update(trainer.step_count, ema, force=True)
    progress.close()


def new_model(cfg: TrainConfig, robots: dict[str, RobotModel]) -> LatentSpaceModel:
    """A randomly initialised latent model of ``cfg.model`` over ``cfg.robots`` (their
    kinematic models in ``robots``)."""
    mc = cfg.model
    return LatentSpaceModel(BODY_DIM, [robot_spec(robots[n]) for n in cfg.robots],
                            coupled=mc.coupled, hidden=mc.hidden, layers=mc.layers,
                            embed_layers=mc.embed_layers, mask_absent=mc.mask_absent)


def adapt_trainer(model: LatentSpaceModel, new: RobotModel, cfg: AdaptConfig, *,
                  fine_tune: bool = False) -> LatentTrainer:
    """Give ``model`` a fresh E_r / D_r for robot ``new`` (replacing the one it has, if any)
    and return the trainer that fits only those (the core is frozen).

    The new embedding's initial weights depend on ``cfg.seed`` alone, not on what the model
    held before: adding a robot and replacing it give the same result. With ``fine_tune``
    the model keeps the E_r / D_r it has for ``new`` and training starts from them.
    """
    torch.manual_seed(cfg.seed)
    if not fine_tune:
        if new.name in model.robot_names:
            model.remove_robot(new.name)
        model.add_robot(robot_spec(new))
    robots = {n: load_robot(n) for n in model.robot_names if n != new.name}
    robots[new.name] = new
    return LatentTrainer(model, robots, [new.name], cfg, HumanData(cfg.human_data, cfg.seed),
                         adapt=True)


def train_latent(cfg: TrainConfig, out: Path, *, force: bool = False, resume: bool = False,
                 progress: Progress | None = None) -> dict:
    """Train a latent space from scratch (or resume) and write the checkpoint ``out``.

    Returns:
        The metadata written with the final checkpoint.

    Raises:
        CheckpointError: ``out`` exists and neither ``force`` nor ``resume`` was given, or
            ``resume`` was given without a resumable state.
    """
    out = Path(out)
    if out.exists() and not (force or resume):
        raise CheckpointError(f"{out} already exists; pass --force to overwrite it or --resume "
                              "to continue its training")
    _set_threads(cfg.threads)
    torch.manual_seed(cfg.seed)
    robots = {n: load_robot(n) for n in cfg.robots}
    human = HumanData(cfg.human_data, cfg.seed)
    if resume:
        state_file = _state_path(out)
        if not out.exists() or not state_file.exists():
            raise CheckpointError(f"cannot resume: {out} or its training state {state_file} "
                                  "is missing")
        model, meta = load_checkpoint(out, kind="latent")
        try:
            # Tensors, numbers, strings and containers only: a state file cannot run code.
            state = torch.load(state_file, map_location="cpu", weights_only=True)
        except Exception as e:  # noqa: BLE001 - torch raises several kinds on foreign bytes
            raise CheckpointError(f"cannot resume: {state_file} is not a training state "
                                  f"xcontrol wrote ({type(e).__name__}: "
                                  f"{str(e).splitlines()[0] if str(e) else ''})") from e
        history = list(meta.get("history", []))
        previous_wall = float(meta.get("wall_s", 0.0))
    else:
        model = new_model(cfg, robots)
        state, history, previous_wall = None, [], 0.0
    trainer = LatentTrainer(model, robots, list(cfg.robots), cfg, human)
    if state is not None:
        trainer.load_state(state)
    progress = progress or Progress(cfg.steps, start=trainer.step_count)
    t_start = time.monotonic() - previous_wall

    def meta_fn(wall: float) -> dict:
        return _metadata(cfg, robots, human, trainer, wall, history, {"kind": "train"})

    if out.exists() and force and not resume:
        log.warning("overwriting %s (--force)", out)
    _run(trainer, cfg.steps, out, meta_fn, progress, cfg.checkpoint_every, cfg.eval.every,
         history, t_start)
    _, meta = load_checkpoint(out, kind="latent")
    return meta


def add_robot(checkpoint: Path, robot: str, out: Path, cfg: AdaptConfig, *, force: bool = False,
              replace: bool = False, fine_tune: bool = False,
              progress: Progress | None = None) -> dict:
    """Add ``robot`` to a trained latent space by training only its E_r / D_r.

    The core (E_h, E_X, D_X) and the other robots' embeddings are frozen and stay bit-identical.
    With ``replace``, a robot the checkpoint already has is fitted again from a fresh E_r / D_r
    (for example after its robot profile changed): the result is the same as adding it to the
    checkpoint without it, and its earlier ``added_robots`` and ``fine_tuned_robots`` entries
    are dropped. With ``fine_tune``, training starts from the E_r / D_r the checkpoint has for
    ``robot`` (an added robot or one trained end to end), whose profile must be unchanged; the
    run is recorded in the metadata's ``fine_tuned_robots``.

    Raises:
        CheckpointError: ``out`` exists without ``force``, ``out`` is the input checkpoint, the
            checkpoint already has ``robot`` and neither ``replace`` nor ``fine_tune`` is on,
            ``replace`` or ``fine_tune`` is on and it does not have ``robot``, both are on, or
            ``fine_tune`` is on and the robot's profile differs from the checkpoint's.
    """
    checkpoint, out = Path(checkpoint), Path(out)
    if out.resolve() == checkpoint.resolve():
        raise CheckpointError(f"--out {out} is the input checkpoint; write to a new file")
    if out.exists() and not force:
        raise CheckpointError(f"{out} already exists; pass --force to overwrite it")
    _set_threads(cfg.threads)
    model, base_meta = load_checkpoint(checkpoint, kind="latent")
    new = load_robot(robot)
    name = new.name
    if replace and fine_tune:
        raise CheckpointError("--replace and --fine-tune exclude each other: --replace starts "
                              "from a fresh embedding, --fine-tune from the one the checkpoint "
                              "has")
    flag = "--replace" if replace else "--fine-tune" if fine_tune else None
    if name in model.robot_names and flag is None:
        raise CheckpointError(f"{checkpoint} already has robot {name!r}; pass --replace to fit "
                              "its embedding again or --fine-tune to train it further")
    if flag and name not in model.robot_names:
        raise CheckpointError(f"{flag}: {checkpoint} has no robot {name!r}; it has "
                              f"{', '.join(model.robot_names)}")
    base_meta = dict(base_meta)
    if replace:
        if len(model.robot_names) == 1:
            raise CheckpointError(f"--replace: {name!r} is the only robot of {checkpoint}")
        for key in ("added_robots", "fine_tuned_robots"):
            base_meta[key] = [a for a in base_meta.get(key, []) if a.get("robot") != name]
    if fine_tune:
        had = base_meta.get("robots", {}).get(name, {}).get("profile_sha256")
        if had != new.profile.sha256:
            raise CheckpointError(
                f"--fine-tune: the profile of {name!r} ({new.profile.sha256[:12]}) is not the "
                f"one {checkpoint} was trained with ({str(had)[:12]}); fit it again with "
                "--replace")
    trainer = adapt_trainer(model, new, cfg, fine_tune=fine_tune)
    robots = trainer.robots
    progress = progress or Progress(cfg.steps)
    history: list[dict] = []
    t_start = time.monotonic()
    record = "fine_tuned_robots" if fine_tune else "added_robots"

    def meta_fn(wall: float) -> dict:
        meta = dict(base_meta)
        meta["robots"] = {n: {"profile_sha256": m.profile.sha256, "dof": m.dof,
                              "segments": list(m.segment_names)} for n, m in robots.items()}
        meta[record] = list(base_meta.get(record, [])) + [{
            "robot": name, "config": to_dict(cfg), "steps": trainer.step_count,
            "wall_s": round(wall, 1), "code_revision": code_revision(),
            "history": history[-20:]}]
        meta["heldout"] = trainer.evaluate()
        return meta

    _run(trainer, cfg.steps, out, meta_fn, progress, max(cfg.steps, 1), cfg.eval.every,
         history, t_start)
    _, meta = load_checkpoint(out, kind="latent")
    return meta
