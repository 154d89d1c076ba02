"""The per-frame IK-optimization baseline (what optimization retargeters do).

For each frame, minimize the paper's similarity ``sum_k S_k(source, FK(q))`` over the target's
segments, over joints ``q`` within the limits (parametrized as ``q = mid + half * tanh(u)``), with
L-BFGS and differentiable FK, warm-started from the previous frame's solution. It is the
quality and speed reference for the latent model.

With ``seeds`` (method ``latent+ik``, ours) every frame also starts from a given pose, the latent
model's retargeting of that frame: the latent model picks the basin (a warm start from the last
frame can stay in a poor local minimum for the rest of a clip), the optimization polishes within
it, and the lower S of the two candidates wins. The polish weighs the EE term by
:data:`LATENT_IK_OMEGA`, not the paper's 1: S's rotation term ``1 - <q_A, q_B>^2`` is
quadratic in a small angle while the EE term is linear in the distance, so at omega = 1 the
optimum buys hand position with limb direction (on the held-out clips, human -> tiago_dual right
arm with the shipped model: 11.6 deg / NDS 0.020 at omega 1, 8.3 deg / NDS 0.043 at 0.5; README,
"What you can run").
"""

from __future__ import annotations

import numpy as np
import torch

from xcontrol.errors import XControlError
from xcontrol.representation.features import SegmentFeatures
from xcontrol.representation.metrics import similarity
from xcontrol.robots.model import RobotModel

#: The EE weight of the ``latent+ik`` polish (the IK baseline keeps the paper's omega = 1).
LATENT_IK_OMEGA = 0.5


def method_omega(method: str) -> float:
    """The EE weight of a method's IK objective: :data:`LATENT_IK_OMEGA` for ``latent+ik``,
    the paper's 1 for the ``ik`` baseline."""
    return LATENT_IK_OMEGA if method == "latent+ik" else 1.0


class IKRetargeter:
    """Per-frame optimization of S_k for one robot.

    Args:
        robot: Target robot (its FK dtype is used; float64 recommended).
        omega: Weight of the EE term for arms (as in training, paper: 1.0).
        iters_first: L-BFGS iterations for the first frame.
        iters: L-BFGS iterations for each later frame (warm-started).
        starts: Candidates optimized in parallel for the first frame (home plus seeded uniform
            samples); the best is kept, so the sequence does not start in a poor local minimum.
    """

    def __init__(self, robot: RobotModel, omega: float = 1.0, iters_first: int = 100,
                 iters: int = 20, starts: int = 32) -> None:
        self.robot, self.omega = robot, omega
        self.iters_first, self.iters, self.starts = iters_first, iters, starts
        dt = robot.dtype
        lo = torch.tensor(robot.limits.lower, dtype=dt)
        hi = torch.tensor(robot.limits.upper, dtype=dt)
        self.mid, self.half = (hi + lo) / 2, (hi - lo) / 2 * (1 - 1e-6)

    def _q(self, u: torch.Tensor) -> torch.Tensor:
        return self.mid + self.half * torch.tanh(u)

    def _u(self, q: np.ndarray) -> torch.Tensor:
        x = (torch.tensor(np.asarray(q), dtype=self.mid.dtype) - self.mid) / self.half
        return torch.atanh(x.clamp(-0.999999, 0.999999))

    def solve_frame(self, target: dict[str, SegmentFeatures], q0: np.ndarray, iters: int
                    ) -> np.ndarray:
        """Joints (dof,) minimizing S for one frame's features, started from ``q0`` — (dof,) or
        (K, dof) candidates optimized together (their losses are independent); the best wins."""
        q0 = np.atleast_2d(np.asarray(q0, dtype=np.float64))
        u = self._u(q0).clone().requires_grad_(True)
        opt = torch.optim.LBFGS([u], lr=1.0, max_iter=iters, line_search_fn="strong_wolfe",
                                tolerance_grad=1e-9, tolerance_change=1e-12)
        # Segments the source lacks (a single-arm robot source) leave those joints free, and
        # untouched by the optimization: they stay at their start.
        segs = [s for s in self.robot.segment_names if s in target]
        if not segs:
            raise XControlError(f"{self.robot.name}: the target features share no segment "
                                f"with the robot ({', '.join(self.robot.segment_names)})")

        def per_candidate() -> torch.Tensor:
            feats = self.robot.features(self._q(u))
            return sum(similarity(target, feats, s, self.omega) for s in segs)

        def closure() -> torch.Tensor:
            opt.zero_grad()
            loss = per_candidate().sum()
            loss.backward()
            return loss

        opt.step(closure)
        with torch.no_grad():
            best = int(torch.argmin(per_candidate()))
        return self._q(u.detach())[best].double().numpy()

    def solve_sequence(self, target: dict[str, SegmentFeatures],
                       seeds: np.ndarray | None = None) -> np.ndarray:
        """(T, dof) joints for T frames of target features, warm-started frame to frame.

        Args:
            target: Per segment, features with T frames.
            seeds: (T, dof) [rad]/[m] a start pose per frame (e.g. the latent model's output),
                optimized beside the previous frame's solution; the first frame then needs no
                random starts. ``None``: the plain baseline.

        Raises:
            XControlError: ``seeds`` is not (T, dof).
        """
        frames = next(iter(target.values())).quats.shape[0]
        if seeds is not None:
            seeds = np.asarray(seeds, dtype=np.float64)
            if seeds.shape != (frames, self.robot.dof):
                raise XControlError(f"seeds must be ({frames}, {self.robot.dof}), got "
                                    f"{seeds.shape}")
        dt = self.mid.dtype
        out = np.empty((frames, self.robot.dof))
        q = np.asarray(self.robot.home, dtype=np.float64)
        for t in range(frames):
            f_t = {s: SegmentFeatures(quats=f.quats[t:t + 1].to(dt), dirs=f.dirs[t:t + 1].to(dt),
                                      ee=None if f.ee is None else f.ee[t:t + 1].to(dt))
                   for s, f in target.items() if s in self.robot.segment_names}
            if seeds is not None:
                starts = np.vstack([seeds[t], q])
                q = self.solve_frame(f_t, starts, self.iters_first if t == 0 else self.iters)
            elif t == 0:
                starts = [self.robot.home[None]]
                if self.starts > 1:
                    g = torch.Generator().manual_seed(0)
                    starts.append(self.robot.sample(self.starts - 1, g).double().numpy())
                q = self.solve_frame(f_t, np.vstack(starts), self.iters_first)
            else:
                q = self.solve_frame(f_t, q, self.iters)
            out[t] = q
        return out
