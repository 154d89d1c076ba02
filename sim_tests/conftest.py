"""Shared pieces of the closed-loop tests: tiny models, the shipped configs on private ports,
and a probe session that records what the deployment publishes.

Every test here starts real node processes (``multiprocessing`` spawn) that talk over real Zenoh
sessions on loopback, with the mock drivers. They never need the shipped default models: a tiny
latent space and policy are trained once per session (a few seconds).
"""

from __future__ import annotations

import io
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
CONFIGS = REPO / "configs"


@dataclass(frozen=True)
class Tiny:
    latent: Path
    policy: Path


@pytest.fixture(scope="session")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> Tiny:
    """A tiny latent space (tiago_dual, kinova_gen3) and a tiny policy in it."""
    import torch

    from xcontrol.training.config import BatchConfig, EvalConfig, ModelConfig, TrainConfig
    from xcontrol.training.latent import train_latent
    from xcontrol.training.policy import (
        PolicyDataConfig,
        PolicyEvalConfig,
        PolicyModelConfig,
        PolicyTrainConfig,
        train_policy,
    )
    from xcontrol.training.progress import Progress

    folder = tmp_path_factory.mktemp("tiny_models")
    latent, policy = folder / "latent.pt", folder / "policy.pt"
    torch.manual_seed(0)
    # 30 steps: about a second, and enough that the outputs follow the inputs visibly.
    train_latent(TrainConfig(robots=("tiago_dual", "kinova_gen3"), steps=30, checkpoint_every=30,
                             batch=BatchConfig(human=64, robot=64, triplets=128, temporal=16),
                             model=ModelConfig(hidden=48, layers=3, mask_absent=True),
                             eval=EvalConfig(every=30, poses=32)),
                 latent, progress=Progress(30, stream=io.StringIO()))
    pcfg = PolicyTrainConfig(steps=20, batch=64, model=PolicyModelConfig(hidden=32, layers=3),
                             data=PolicyDataConfig(synthetic_sequences=40, chunk=40,
                                                   duration_s=(1.0, 2.0)),
                             eval=PolicyEvalConfig(every=20, sequences=10))
    train_policy(pcfg, latent, policy, progress=Progress(pcfg.steps, stream=io.StringIO()))
    return Tiny(latent, policy)


def config_data(name: str, port: int | None = None) -> dict[str, Any]:
    """A shipped config's mapping, listening on ``port`` (a free one by default) instead of
    the default, so a test never meets another deployment."""
    from xcontrol.testing import free_port

    data = yaml.safe_load((CONFIGS / f"{name}.yaml").read_text())
    data.setdefault("bus", {})["listen"] = [f"tcp/127.0.0.1:{port or free_port()}"]
    return data


def deployment(data: dict[str, Any], tiny: Tiny | None, source: str = "test") -> Any:
    """A validated RuntimeConfig (``--mock`` semantics) from a mapping, with the tiny models."""
    from xcontrol.runtime.config import check_config, parse_config

    cfg = parse_config(data, source, CONFIGS)
    if tiny is not None:
        cfg = cfg.with_checkpoints(tiny.latent, tiny.policy)
    check_config(cfg, mock=True)
    return cfg


class Recorder:
    """Every message of one key with its arrival time [ns] (thread-safe)."""

    def __init__(self, session: Any, key: str, msg_type: type) -> None:
        from xcontrol.bus.session import Subscriber

        self._lock = threading.Lock()
        self.items: list[tuple[int, Any]] = []
        self._sub = Subscriber(session, key, msg_type, self._add)

    def _add(self, msg: Any) -> None:
        now = time.monotonic_ns()
        with self._lock:
            self.items.append((now, msg))

    def messages(self) -> list[Any]:
        with self._lock:
            return [m for _, m in self.items]

    def timed(self) -> list[tuple[int, Any]]:
        with self._lock:
            return list(self.items)

    def clear(self) -> None:
        with self._lock:
            self.items.clear()

    def close(self) -> None:
        self._sub.close()


class Running:
    """A Supervisor whose watch loop runs in a background thread (so tests can act meanwhile)."""

    def __init__(self, cfg: Any) -> None:
        from xcontrol.runtime.supervisor import Supervisor

        self.sup = Supervisor(cfg, mock=True)
        self._thread: threading.Thread | None = None

    def __enter__(self) -> Any:
        self.sup.start()
        if not self.sup.wait_alive(180.0):
            self.sup.close()
            raise AssertionError(f"not every node came up: alive {sorted(self.sup.alive())} of "
                                 f"{list(self.sup.node_names)}\n{self.sup.summary().format()}")
        self._thread = threading.Thread(target=self.sup.run, name="supervisor", daemon=True)
        self._thread.start()
        return self.sup

    def __exit__(self, *exc: object) -> None:
        self.sup.request_stop()
        if self._thread is not None:
            self._thread.join(30.0)
        self.sup.close()


def probe_session(cfg: Any) -> Any:
    """A session that joins ``cfg``'s bus as a node would (close it when done)."""
    from xcontrol.bus.session import open_session
    from xcontrol.runtime.config import node_bus

    return open_session(node_bus(cfg.bus))
