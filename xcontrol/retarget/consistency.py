"""Temporal consistency: from the latent model's per-frame output to targets a robot can follow.

The latent decoder maps each frame on its own. Joints the features leave free (a wrist roll that
moves no keypoint) then sweep with every frame, redundant arms swap between solutions with the
same keypoints (Kinova joints 1 and 3 counter-rotating near joint 2 = 0), and a fast human move
asks for steps no servo can make. :class:`TargetFollower` turns the stream into one the robot
can take, per target robot and frame:

1. **Keypoints, on the previous branch.** A few damped Gauss-Newton iterations, started from the
   previous published target, minimise

   ``w_kp^2 |K(q) - K(q_lat)|^2 + w_step^2 |q - q_prev|^2 + w_prior^2 |q - q_lat|^2
   + w_ko^2 sum(depth(q)^2)``

   over the commanded joints: ``K`` are the keypoints of the followed segments [m] (what the
   features see), ``q_lat`` the latent output, ``depth`` how deep each checked arm point is
   inside a keep-out volume [m] (:mod:`xcontrol.robots.keepout`). Directions the keypoints
   constrain follow the latent output; null-space joints stay near their previous value and drift
   towards the latent output with the small prior (a first-order smoother with the per-frame
   factor ``w_prior^2 / (w_step^2 + w_prior^2)``); a redundant arm stays on the branch it is on.
   A pose the latent output puts inside a keep-out volume (a Gen3 hand behind the operator's back
   maps below the table) is pushed to the nearest pose outside it.
2. **Within the velocity limits.** Each followed segment's step is shortened along its
   direction to at most ``velocity_fraction * v_max * dt`` per joint, ``dt`` the time since the
   previous frame (at most ``max_dt_s``), and the result is clamped into the position limits.
3. **Feasible.** If the result still has an arm point inside a keep-out volume, the step is cut
   back to its feasible part (bisection along the step from the previous target, which was
   feasible).

The first frame has no previous target: it is the latent output pushed out of any keep-out
volume (where a deep start holds the push in a local minimum, the feasible part of the way
from the robot's home pose to it); the driver host engages from the measured state and moves
there within its limits.

The method is local. Near the body it finds the nearest feasible pose it can slide to, not
always the globally nearest one, and a hand that must go around the torso to reach the
operator's pose behind the back waits at the torso (the driver host would refuse the way
through). A follower held in such a local minimum while the latent pose itself is feasible
(a joint at its limit between it and the goal) gets a stronger pull towards the latent joints
(``recover_weight``), within the same step bound.
Pure numpy on one pose, no torch; about 0.2-0.5 ms per robot per frame on one core (``xcontrol
bench retarget`` measures the whole per-frame path).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from xcontrol.errors import ConfigError
from xcontrol.representation.skeleton import segment_keypoints
from xcontrol.robots.keepout import arm_point_jacobian, arm_points, arm_rows, penetration

#: Bisection steps cutting an infeasible step back (resolution 2^-10 of the step).
_CUT_ITERS = 10
#: Levenberg-Marquardt: the smallest damping (relative to the mean curvature) and the tries
#: with growing damping before an iteration gives up.
_LM_DAMPING = 1e-4
_LM_TRIES = 4
#: Iterations of the first frame's solve and of a keep-out push (both start far from it).
_PUSH_ITERS = 12
#: Keep-out weight factor of that second pass.
_PUSH_GAIN = 10.0


@dataclass(frozen=True, kw_only=True)
class ConsistencyConfig:
    """Weights and bounds of :class:`TargetFollower` (see the module docstring).

    Attributes:
        iterations: Gauss-Newton iterations per frame [-].
        keypoint_weight: ``w_kp`` [1/m]: a 1 cm keypoint error costs 1.
        step_weight: ``w_step`` [1/rad]: the joint-step penalty.
        prior_weight: ``w_prior`` [1/rad]: the pull towards the latent output's joints.
        keep_out_weight: ``w_ko`` [1/m]: the push out of keep-out volumes.
        keep_out_slack_m: The push aims this far outside the keep-out volumes [m], so that the
            optimum (where the push and the keypoint pull balance) lies outside the volumes the
            driver host checks.
        switch_margin_m: The latent output's branch is taken only when it comes this much
            closer in keypoints than the previous branch [m].
        recover_weight: The prior weight reached when the previous target's keypoints are
            ``recover_full_m`` or more from the latent output's [1/rad]: a follower held in a
            local minimum (a joint at its limit between it and the goal) then moves towards
            the latent output's joints, within the same step bound, until the keypoints agree.
        recover_start_m: Keypoint distance where the recovery starts [m].
        recover_full_m: Keypoint distance where it is at full weight [m].
        recover_keypoint_scale: The keypoint weight's factor at full recovery [-]: far from
            the goal the follower moves in joint space towards the latent output (around the
            keep-out volumes, which keep their full weight) rather than down a keypoint
            gradient that leads into the same local minimum.
        velocity_fraction: Published steps are at most this fraction of ``v_max * dt`` [-].
        max_dt_s: Longest frame interval the step bound uses [s] (after a pause in the input
            the target moves on at the robot's speed, not in one jump).
    """

    iterations: int = 3
    keypoint_weight: float = 100.0
    step_weight: float = 1.0
    prior_weight: float = 0.25
    keep_out_weight: float = 1000.0
    keep_out_slack_m: float = 0.01
    switch_margin_m: float = 0.01
    recover_weight: float = 30.0
    recover_start_m: float = 0.03
    recover_full_m: float = 0.15
    recover_keypoint_scale: float = 0.1
    velocity_fraction: float = 0.9
    max_dt_s: float = 0.1

    def __post_init__(self) -> None:
        if (isinstance(self.iterations, bool) or not isinstance(self.iterations, int)
                or not 0 <= self.iterations <= 20):
            raise ConfigError(f"consistency.iterations: must be an integer in [0, 20], got "
                              f"{self.iterations!r}")
        for key in ("keypoint_weight", "step_weight", "prior_weight", "keep_out_weight"):
            v = getattr(self, key)
            if not (math.isfinite(v) and 0.0 <= v <= 1e6):
                raise ConfigError(f"consistency.{key}: must be in [0, 1e6], got {v!r}")
        if not (math.isfinite(self.switch_margin_m) and 0.0 <= self.switch_margin_m <= 1.0):
            raise ConfigError(f"consistency.switch_margin_m: must be in [0, 1] [m], got "
                              f"{self.switch_margin_m!r}")
        if not (math.isfinite(self.recover_weight) and 0.0 <= self.recover_weight <= 1e3):
            raise ConfigError(f"consistency.recover_weight: must be in [0, 1000], got "
                              f"{self.recover_weight!r}")
        if not (math.isfinite(self.recover_keypoint_scale)
                and 0.0 < self.recover_keypoint_scale <= 1.0):
            raise ConfigError(f"consistency.recover_keypoint_scale: must be in (0, 1], got "
                              f"{self.recover_keypoint_scale!r}")
        if not (0.0 <= self.recover_start_m < self.recover_full_m <= 1.0):
            raise ConfigError(f"consistency: need 0 <= recover_start_m < recover_full_m <= 1 "
                              f"[m], got {self.recover_start_m!r}, {self.recover_full_m!r}")
        if self.step_weight + self.prior_weight <= 0.0:
            raise ConfigError("consistency: step_weight and prior_weight cannot both be 0 (the "
                              "null-space joints would be undetermined)")
        if not (math.isfinite(self.keep_out_slack_m) and 0.0 <= self.keep_out_slack_m <= 0.1):
            raise ConfigError(f"consistency.keep_out_slack_m: must be in [0, 0.1] [m], got "
                              f"{self.keep_out_slack_m!r}")
        if not (math.isfinite(self.velocity_fraction) and 0.0 < self.velocity_fraction <= 1.0):
            raise ConfigError(f"consistency.velocity_fraction: must be in (0, 1], got "
                              f"{self.velocity_fraction!r}")
        if not (math.isfinite(self.max_dt_s) and 0.0 < self.max_dt_s <= 10.0):
            raise ConfigError(f"consistency.max_dt_s: must be in (0, 10] [s], got "
                              f"{self.max_dt_s!r}")


class TargetFollower:
    """Temporal consistency for one target robot (see the module docstring).

    Args:
        model: The robot's :class:`~xcontrol.robots.model.RobotModel`.
        segments: The segments it follows.
        velocity: Velocity limits per joint, shape ``(dof,)`` [rad/s] (the deployment's).
        config: Weights and bounds.
    """

    def __init__(self, model: object, segments: Sequence[str], velocity: np.ndarray,
                 config: ConsistencyConfig | None = None) -> None:
        self.model = model
        self.cfg = config if config is not None else ConsistencyConfig()
        m = model
        names = m.keypoint_names  # type: ignore[attr-defined]
        self.segments = tuple(segments)
        self.blocks = [np.arange(m.dof)[m.segment_slice(s)]  # type: ignore[attr-defined]
                       for s in self.segments]
        self.idx = np.sort(np.concatenate(self.blocks)) if self.blocks else np.zeros(0, int)
        kp_rows = sorted({names.index(k) for s in self.segments for k in segment_keypoints(s)
                          if k in names})
        self.kp_rows = np.array(kp_rows, dtype=np.int64)
        keep_out = m.profile.keep_out  # type: ignore[attr-defined]
        self.keep_out = keep_out
        slack = self.cfg.keep_out_slack_m
        self._push_lower = keep_out.lower - slack
        self._push_upper = keep_out.upper + slack
        self.rows, _ = arm_rows(names, [s for s in m.segment_names  # type: ignore[attr-defined]
                                        if s in self.segments])
        self.lower = np.asarray(m.limits.lower, dtype=np.float64)  # type: ignore[attr-defined]
        self.upper = np.asarray(m.limits.upper, dtype=np.float64)  # type: ignore[attr-defined]
        v = np.asarray(velocity, dtype=np.float64)
        if v.shape != (m.dof,) or not (np.isfinite(v).all() and (v > 0).all()):  # type: ignore
            raise ConfigError(f"{m.name}: velocity limits must be {m.dof} positive numbers")  # type: ignore
        self.velocity = v
        self.home = np.asarray(m.home, dtype=np.float64)  # type: ignore[attr-defined]
        self.prev: np.ndarray | None = None
        self._goal = np.zeros((0, 3))     # the current frame's keypoint goal (set by step)
        #: Frames whose step was shortened to the velocity bound, and cut back for keep-out.
        self.shortened = 0
        self.cut = 0
        #: Frames whose prior was raised to pull the follower out of a local minimum.
        self.recovering = 0
        #: Frames that took the latent output's branch (candidate B).
        self.switched = 0

    def reset(self) -> None:
        """Forget the previous target (the next frame starts afresh)."""
        self.prev = None

    # ------------------------------------------------------------------ per frame
    def step(self, q_lat: np.ndarray, dt_s: float) -> np.ndarray:
        """The target to publish for the latent output ``q_lat`` (dof,) [rad]/[m], ``dt_s``
        [s] after the previous frame; returns a new (dof,) array."""
        q_lat = np.asarray(q_lat, dtype=np.float64)
        if self.idx.size == 0:
            return q_lat.copy()
        # The latent output's keypoints: the goal of every solve of this frame, computed once.
        self._goal = self.model.keypoints_single(q_lat)[self.kp_rows]  # type: ignore
        if self.prev is None:
            q = self._solve(q_lat, q_lat, q_lat, step_weight=0.0, iterations=_PUSH_ITERS)
            if self.keep_out and self._depth(q) > 0.0:
                q = self._solve(q, q_lat, q_lat, step_weight=0.0, iterations=_PUSH_ITERS,
                                push_gain=_PUSH_GAIN)
            if self.keep_out and self._depth(q) > 0.0:
                # Still inside (a deep start can hold the push in a local minimum): the
                # feasible part of the way from home, which is feasible by construction.
                q = self._cut(self.home, q)
            self.prev = q
            return q.copy()
        prev = self.prev
        dt = min(max(float(dt_s), 1e-3), self.cfg.max_dt_s)
        bound = self.cfg.velocity_fraction * self.velocity * dt
        lo = np.maximum(self.lower, prev - bound)
        hi = np.minimum(self.upper, prev + bound)
        prior, kp_scale = self._recovery(prev, q_lat)
        goal = self._goal
        # Candidate A stays on the previous branch; candidate B starts from the point of the
        # step box nearest the latent output (its branch, as far as the robot can go in dt).
        # B wins only if it is clearly closer in keypoints: a latent branch swap with the same
        # keypoints never wins, a follower held in a local minimum (a joint at its limit) is
        # led out along the latent output's branch.
        q = self._boxed(prev, q_lat, prev, lo, hi, prior, kp_scale)
        err_a = self._kp_error(q, goal)
        if err_a > self.cfg.switch_margin_m:   # B cannot win by the margin otherwise
            cand_b = self._boxed(np.clip(q_lat, lo, hi), q_lat, prev, lo, hi, prior,
                                 kp_scale)
            if self._kp_error(cand_b, goal) < err_a - self.cfg.switch_margin_m:
                q = cand_b
                self.switched += 1
        q = np.clip(q, lo, hi)
        if self.keep_out and self._depth(q) > 0.0:
            # Slightly inside after the step bound: push out along the volumes' normals.
            q = self._solve(q, q_lat, prev, step_weight=self.cfg.step_weight, lower=lo,
                            upper=hi, prior=prior, iterations=_PUSH_ITERS,
                            push_gain=_PUSH_GAIN)
        if self.keep_out and self._depth(q) > 0.0 and self._depth(prev) <= 0.0:
            q = self._cut(prev, q)
        self.prev = q
        return q.copy()

    # ------------------------------------------------------------------ internals
    def _cut(self, feasible: np.ndarray, q: np.ndarray) -> np.ndarray:
        """The feasible part of the straight joint-space way from ``feasible`` to ``q``
        (bisection)."""
        lo, hi, d = 0.0, 1.0, q - feasible
        for _ in range(_CUT_ITERS):
            mid = 0.5 * (lo + hi)
            if self._depth(feasible + mid * d) > 0.0:
                hi = mid
            else:
                lo = mid
        self.cut += 1
        return feasible + lo * d

    def _boxed(self, start: np.ndarray, q_lat: np.ndarray, prev: np.ndarray, lo: np.ndarray,
               hi: np.ndarray, prior: float, kp_scale: float = 1.0) -> np.ndarray:
        """The objective's minimiser from ``start`` within the step box ``[lo, hi]``: solved
        freely, projected onto the box per joint, then solved again over the joints not at
        their bound."""
        q = self._solve(start, q_lat, prev, step_weight=self.cfg.step_weight, prior=prior,
                        kp_scale=kp_scale)
        over = (q < lo) | (q > hi)
        if over.any():
            self.shortened += 1
            q = np.clip(q, lo, hi)
            if (~over)[self.idx].any():
                q = self._solve(q, q_lat, prev, step_weight=self.cfg.step_weight,
                                prior=prior, fixed=over, lower=lo, upper=hi,
                                kp_scale=kp_scale)
        return q

    def _kp_error(self, q: np.ndarray, goal: np.ndarray) -> float:
        """Largest keypoint distance of ``q`` from ``goal`` (k, 3) [m]."""
        kp = self.model.keypoints_single(q)[self.kp_rows]  # type: ignore[attr-defined]
        return float(np.linalg.norm(kp - goal, axis=1).max()) if len(kp) else 0.0

    def _recovery(self, prev: np.ndarray, q_lat: np.ndarray) -> tuple[float, float]:
        """``(w_prior, keypoint weight factor)``: the prior raised towards ``recover_weight``,
        and the keypoint weight lowered to ``recover_keypoint_scale`` of itself, while the
        previous target's keypoints are far from a feasible latent output's (see
        :class:`ConsistencyConfig`)."""
        cfg = self.cfg
        if self.keep_out and self._depth(q_lat) > 0.0:
            return cfg.prior_weight, 1.0   # the latent pose is infeasible: a gap is expected
        a = self.model.keypoints_single(prev)[self.kp_rows]  # type: ignore[attr-defined]
        b = self._goal
        err = float(np.linalg.norm(a - b, axis=1).max()) if len(a) else 0.0
        f = min(max((err - cfg.recover_start_m) / (cfg.recover_full_m - cfg.recover_start_m),
                    0.0), 1.0)
        if f > 0.0:
            self.recovering += 1
        return (cfg.prior_weight + f * (cfg.recover_weight - cfg.prior_weight),
                1.0 - f * (1.0 - cfg.recover_keypoint_scale))

    def _depth(self, q: np.ndarray) -> float:
        kp = self.model.keypoints_single(q)  # type: ignore[attr-defined]
        pts = arm_points(kp, self.rows, self.keep_out.hand_m)
        depth, _, _ = penetration(pts, self.keep_out.lower, self.keep_out.upper)
        return float(depth.max()) if depth.size else 0.0

    def _solve(self, start: np.ndarray, q_lat: np.ndarray, prev: np.ndarray, *,
               step_weight: float, fixed: np.ndarray | None = None,
               lower: np.ndarray | None = None, upper: np.ndarray | None = None,
               prior: float | None = None, iterations: int | None = None,
               push_gain: float = 1.0, kp_scale: float = 1.0) -> np.ndarray:
        """Levenberg-Marquardt on the module docstring's objective over the commanded joints
        (less the ``fixed`` ones), from ``start``, each iterate clamped into ``[lower, upper]``
        (default: the position limits) and kept only if it lowers the objective (the keep-out
        term is one-sided, so a plain Gauss-Newton step can overshoot across a boundary and
        back); ``push_gain`` multiplies the keep-out weight (a second pass where the first
        left a point inside)."""
        cfg = self.cfg
        idx = self.idx if fixed is None else self.idx[~fixed[self.idx]]
        if idx.size == 0:
            return start.copy()
        lower = self.lower if lower is None else lower
        upper = self.upper if upper is None else upper
        goal = self._goal
        w_kp2 = (kp_scale * cfg.keypoint_weight) ** 2
        w_s2 = step_weight ** 2
        w_p2 = (cfg.prior_weight if prior is None else prior) ** 2
        w_ko2 = (push_gain * cfg.keep_out_weight) ** 2
        ko = self.keep_out
        push = bool(ko) and bool(self.rows)
        eye = np.eye(idx.size)

        def cost(q: np.ndarray, kp: np.ndarray) -> float:
            c = w_kp2 * float(np.sum((kp[self.kp_rows] - goal) ** 2))
            c += w_s2 * float(np.sum((q[idx] - prev[idx]) ** 2))
            c += w_p2 * float(np.sum((q[idx] - q_lat[idx]) ** 2))
            if push:
                depth, _, _ = penetration(arm_points(kp, self.rows, ko.hand_m),
                                          self._push_lower, self._push_upper)
                c += w_ko2 * float(np.sum(depth ** 2))
            return c

        q = np.clip(start, self.lower, self.upper)
        mu = _LM_DAMPING
        for _ in range(cfg.iterations if iterations is None else iterations):
            kp, jac = self.model.keypoint_jacobian_single(q)  # type: ignore[attr-defined]
            c0 = cost(q, kp)
            J = jac[self.kp_rows][..., idx].reshape(-1, idx.size)      # (3k, m)
            r = (kp[self.kp_rows] - goal).reshape(-1)                  # (3k,)
            H = w_kp2 * (J.T @ J) + (w_s2 + w_p2) * eye
            g = w_kp2 * (J.T @ r) + w_s2 * (q[idx] - prev[idx]) + w_p2 * (q[idx] - q_lat[idx])
            if push:
                depth, normal, _ = penetration(arm_points(kp, self.rows, ko.hand_m),
                                               self._push_lower, self._push_upper)
                inside = np.flatnonzero(depth > 0.0)
                if inside.size:
                    pj = arm_point_jacobian(kp, jac, self.rows, ko.hand_m)[inside][..., idx]
                    # Residual w_ko * depth; d depth / d q = -n . J_p.
                    Jd = -np.einsum("pd,pdm->pm", normal[inside], pj)
                    H = H + w_ko2 * (Jd.T @ Jd)
                    g = g + w_ko2 * (Jd.T @ depth[inside])
            scale = float(np.trace(H)) / idx.size
            for _ in range(_LM_TRIES):
                try:
                    dq = np.linalg.solve(H + mu * scale * eye, -g)
                except np.linalg.LinAlgError:
                    return q
                if not np.isfinite(dq).all():
                    return q
                cand = q.copy()
                cand[idx] = np.clip(q[idx] + dq, lower[idx], upper[idx])
                if cost(cand, self.model.keypoints_single(cand)) < c0:  # type: ignore
                    q = cand
                    mu = max(mu / 3.0, _LM_DAMPING)
                    break
                mu *= 4.0
            else:
                break   # no step lowers the objective: a (local) minimum
        return q


def follow_sequence(model: object, q: np.ndarray, fps: float,
                    segments: Sequence[str] | None = None,
                    velocity: np.ndarray | None = None,
                    config: ConsistencyConfig | None = None) -> np.ndarray:
    """A whole trajectory through :class:`TargetFollower`, as the retarget node would publish
    it at the motion's frame rate.

    Args:
        model: The robot's model.
        q: Per-frame model output, shape ``(T, dof)`` [rad]/[m].
        fps: Frame rate [1/s].
        segments: Segments followed (default: all the robot has).
        velocity: Velocity limits ``(dof,)`` [rad/s] (default: the profile's).
        config: Weights and bounds.

    Returns:
        Shape ``(T, dof)``.
    """
    if not (math.isfinite(fps) and fps > 0.0):
        raise ConfigError(f"frame rate must be finite and > 0, got {fps}")
    segs = tuple(segments) if segments is not None else model.segment_names  # type: ignore
    vel = velocity if velocity is not None else np.asarray(model.limits.velocity)  # type: ignore
    cfg = config if config is not None else ConsistencyConfig()
    if 1.0 / fps > cfg.max_dt_s:   # a slow motion's frames are no pauses
        from dataclasses import replace

        cfg = replace(cfg, max_dt_s=1.0 / fps)
    follower = TargetFollower(model, segs, vel, cfg)
    q = np.asarray(q, dtype=np.float64)
    return np.stack([follower.step(row, 1.0 / fps) for row in q]) if len(q) else q.copy()
