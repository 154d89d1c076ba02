"""The safety shield: pure limit functions between a validated target and the trajectory.

Every function here is pure (arrays in, arrays or masks out) and table-tested. The driver host
(:mod:`xcontrol.control.host`) calls them once per *received target*:

* :func:`clamp_positions`: clamp into ``[limits.lower, limits.upper]`` (the hardware range
  minus the profile's margin). Community Ruckig has no position limits, so the target must be
  clamped before it reaches Ruckig; :class:`~xcontrol.control.smoothing.Smoother` also checks
  that its output never leaves the range (:func:`stop_extent_ok`).
* :func:`jump_mask`: the implied speed of a target from the reference (the previous accepted
  target while following, the measured state after a hold), ``|dq| / max(elapsed,
  jump_window_s)``, against ``jump_speed_factor * velocity``. A step a little over that bound is
  projected onto it (:func:`scale_step`: the same direction, shortened); one over
  ``teleport_factor * velocity`` while following is refused as a teleport.
* :class:`FeasibleSet`: the robot's keep-out volumes (from its own geometry, see
  :mod:`xcontrol.robots.keepout`) and any workspace boxes. A target a little inside them (up to
  ``max_projection_m``) is projected back along the way it came (:func:`feasible_fraction`);
  deeper is refused.
* :func:`workspace_violations`: how far an end effector is outside its box.

and once per *tick* on the trajectory output:

* :func:`difference_bounds` / :func:`difference_excess`: the velocity, acceleration and jerk
  limits as bounds on the first, second and third finite differences of the commanded positions
  at the tick period, with a tolerance of ``rel_tol`` plus float64 rounding.
* :func:`stop_extent_ok`: the braking trajectory from a state stays inside the position range.

:class:`LimitLatch` logs every limit hit once, when it starts, and once when it clears.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from xcontrol.errors import ConfigError
from xcontrol.robots.limits import JointLimits

logger = logging.getLogger(__name__)

#: Relative tolerance on the velocity, acceleration and jerk limits of the output.
REL_TOL = 1e-9
#: Float64 rounding allowance per commanded position, in units of eps * position scale.
_ROUND_ULPS = 16.0
#: Tolerance of the braking-extent check beyond the position limits [rad] or [m].
EXTENT_TOL = 1e-12
#: Upper bound of ``jump_speed_factor`` [-] (beyond it the check would never fire).
MAX_JUMP_FACTOR = 20.0
#: Upper bound of ``max_projection_m`` [m].
MAX_PROJECTION_M = 0.5
#: Bisection steps of :func:`feasible_fraction` (resolution 2^-10 of the step).
PROJECTION_ITERS = 10

Box = tuple[tuple[float, float, float], tuple[float, float, float]]
EeFn = Callable[[np.ndarray], Mapping[str, np.ndarray]]


@dataclass(frozen=True, kw_only=True)
class ShieldConfig:
    """Target checks of the safety shield.

    Attributes:
        jump_speed_factor: A target whose implied speed from the reference exceeds this many
            times the joint's velocity limit is projected onto that bound (shortened along the
            same direction) [-].
        jump_window_s: The implied speed is ``|dq| / max(elapsed, jump_window_s)`` [s]; the floor
            keeps bursts of targets received close together from looking fast.
        teleport_factor: While following, a target over this many times the velocity limit is
            refused as a teleport (bad data, a tracking swap) rather than projected [-].
        max_projection_m: A target whose arm is at most this deep inside a keep-out volume (or
            outside a workspace box) is projected back onto the feasible set; deeper is refused
            [m].
        workspace: End-effector boxes per segment in the body frame,
            ``{"RA": ((xmin, ymin, zmin), (xmax, ymax, zmax))}`` [m]. Empty: no workspace check.
    """

    jump_speed_factor: float = 3.0
    jump_window_s: float = 0.1
    teleport_factor: float = 10.0
    max_projection_m: float = 0.10
    workspace: dict[str, Box] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (np.isfinite(self.jump_speed_factor)
                and 1.0 <= self.jump_speed_factor <= MAX_JUMP_FACTOR):
            raise ConfigError(f"shield.jump_speed_factor must be in [1, {MAX_JUMP_FACTOR:g}] "
                              f"[-], got {self.jump_speed_factor}")
        if not (np.isfinite(self.teleport_factor)
                and self.jump_speed_factor <= self.teleport_factor <= 10 * MAX_JUMP_FACTOR):
            raise ConfigError(f"shield.teleport_factor must be in [jump_speed_factor "
                              f"({self.jump_speed_factor:g}), {10 * MAX_JUMP_FACTOR:g}] [-], got "
                              f"{self.teleport_factor}")
        if not (np.isfinite(self.max_projection_m)
                and 0.0 <= self.max_projection_m <= MAX_PROJECTION_M):
            raise ConfigError(f"shield.max_projection_m must be in [0, {MAX_PROJECTION_M:g}] "
                              f"[m], got {self.max_projection_m}")
        if not (np.isfinite(self.jump_window_s) and self.jump_window_s > 0.0):
            raise ConfigError(f"shield.jump_window_s must be > 0 [s], got {self.jump_window_s}")
        boxes: dict[str, Box] = {}
        for seg, box in dict(self.workspace).items():
            try:
                lo = tuple(float(x) for x in box[0])
                hi = tuple(float(x) for x in box[1])
            except (TypeError, ValueError, IndexError) as e:
                raise ConfigError(f"shield.workspace.{seg} must be ((xmin, ymin, zmin), "
                                  f"(xmax, ymax, zmax)) [m], got {box!r}") from e
            if (len(box) != 2 or len(lo) != 3 or len(hi) != 3 or not all(np.isfinite(lo + hi))
                    or not all(a < b for a, b in zip(lo, hi, strict=True))):
                raise ConfigError(f"shield.workspace.{seg} must be two finite 3-vectors with "
                                  f"min < max [m], got {box!r}")
            boxes[str(seg)] = (lo, hi)
        object.__setattr__(self, "workspace", boxes)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], where: str = "shield") -> ShieldConfig:
        """Build from a YAML mapping, rejecting unknown keys and wrong types (naming the key).

        ``workspace`` may use the profile layout ``{"RA": {"min": [...], "max": [...]}}``.
        """
        from xcontrol.control.driver import config_from_dict

        d = dict(d)
        ws = d.get("workspace")
        if isinstance(ws, Mapping):
            conv = {}
            for seg, box in ws.items():
                if isinstance(box, Mapping):
                    if set(box) != {"min", "max"}:
                        raise ConfigError(f"{where}.workspace.{seg}: needs exactly 'min' and "
                                          f"'max', got {sorted(box)}")
                    box = (box["min"], box["max"])
                conv[seg] = box
            d["workspace"] = conv
        return config_from_dict(cls, d, where)


def clamp_positions(q: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                    out: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Clamp positions into ``[lower, upper]``.

    Args:
        q: Positions, shape ``(n,)``, finite.
        lower: Lower limits, shape ``(n,)`` (already inside the hardware range).
        upper: Upper limits, shape ``(n,)``.
        out: Optional output array, shape ``(n,)`` (may be ``q`` itself).

    Returns:
        ``(clamped, hit)``: the clamped positions and a bool mask of the joints that moved.
    """
    hit = (q < lower) | (q > upper)
    if out is None:
        out = np.empty_like(q, dtype=np.float64)
    np.maximum(q, lower, out=out)
    np.minimum(out, upper, out=out)
    return out, hit


def jump_mask(q_new: np.ndarray, q_ref: np.ndarray, elapsed_s: float, velocity: np.ndarray,
              factor: float, window_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Which joints a target moves teleport-fast from the previous accepted target.

    Args:
        q_new: The new (clamped) target, shape ``(n,)``.
        q_ref: The previous accepted (clamped) target, shape ``(n,)``.
        elapsed_s: Time between their arrivals on the receiver's clock [s].
        velocity: Velocity limits, shape ``(n,)`` [per s].
        factor: Allowed multiple of the velocity limit [-].
        window_s: Floor of the elapsed time [s].

    Returns:
        ``(mask, speed)``: joints over ``factor * velocity`` and the implied speeds [per s].
    """
    speed = np.abs(q_new - q_ref) / max(float(elapsed_s), float(window_s))
    return speed > factor * velocity, speed


def scale_step(q_new: np.ndarray, q_ref: np.ndarray, max_step: np.ndarray
               ) -> tuple[np.ndarray, float]:
    """Shorten the step ``q_ref -> q_new`` along its direction until every joint is within
    ``max_step``.

    Args:
        q_new: The target, shape ``(n,)``.
        q_ref: The reference, shape ``(n,)``.
        max_step: Largest allowed ``|q - q_ref|`` per joint, shape ``(n,)``, > 0.

    Returns:
        ``(q, scale)``: the (possibly shortened) target and the factor applied to the step, in
        ``(0, 1]`` (1: unchanged).
    """
    step = q_new - q_ref
    ratio = float(np.max(np.abs(step) / max_step))
    if ratio <= 1.0:
        return q_new, 1.0
    scale = 1.0 / ratio
    return q_ref + scale * step, scale


def feasible_fraction(q_from: np.ndarray, q_to: np.ndarray,
                      violation: Callable[[np.ndarray], float],
                      iters: int = PROJECTION_ITERS) -> float:
    """The largest ``a`` in [0, 1] found by bisection with ``q_from + a (q_to - q_from)``
    feasible (``violation`` 0), ``q_from`` taken as feasible.

    Args:
        q_from: A feasible pose, shape ``(n,)``.
        q_to: The target, shape ``(n,)``.
        violation: How far a pose is outside the feasible set [m] (0 inside).
        iters: Bisection steps.

    Returns:
        The fraction of the step that stays feasible (1 when ``q_to`` is).
    """
    if violation(q_to) <= 0.0:
        return 1.0
    lo, hi = 0.0, 1.0
    step = q_to - q_from
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        if violation(q_from + mid * step) <= 0.0:
            lo = mid
        else:
            hi = mid
    return lo


class FeasibleSet:
    """Where a robot's arms may be: outside its keep-out volumes and inside any workspace box.

    Args:
        points_fn: ``q (n,) -> points (P, 3)`` [m] in the body frame: the checked arm points
            (:func:`xcontrol.robots.keepout.arm_points`), arm after arm.
        point_labels: ``(P,)`` what each point is, e.g. ``"RA wrist"``.
        keep_out: The robot's keep-out volumes (inflated by their margin).
        ee_fn: End effectors per segment for the workspace boxes (needed with ``boxes``).
        boxes: Workspace boxes per segment (see :class:`ShieldConfig`).
    """

    def __init__(self, points_fn: Callable[[np.ndarray], np.ndarray] | None,
                 point_labels: tuple[str, ...], keep_out: Any,
                 ee_fn: EeFn | None = None, boxes: Mapping[str, Box] | None = None) -> None:
        from xcontrol.robots.keepout import penetration

        self._penetration = penetration
        self.points_fn = points_fn
        self.labels = point_labels
        self.keep_out = keep_out
        self.ee_fn = ee_fn
        self.boxes = dict(boxes or {})
        if self.boxes and ee_fn is None:
            raise ConfigError(f"workspace boxes ({', '.join(self.boxes)}) need an ee_fn")

    def __bool__(self) -> bool:
        return bool(self.boxes) or (self.points_fn is not None and bool(self.keep_out))

    def check(self, q: np.ndarray) -> tuple[float, str]:
        """How far ``q`` is outside the feasible set [m] (0 inside; ``inf`` for bad data) and
        what is outside, e.g. ``"RA wrist 0.043 m inside the keep-out volume 'base'"``."""
        worst, what = 0.0, ""
        if self.points_fn is not None and self.keep_out:
            pts = self.points_fn(q)
            depth, _, box = self._penetration(pts, self.keep_out.lower, self.keep_out.upper)
            i = int(np.argmax(depth))
            if depth[i] > 0.0:
                worst = float(depth[i])
                name = self.keep_out.names[box[i]] if box[i] >= 0 else "?"
                what = (f"{self.labels[i]} {worst:.3f} m inside the keep-out volume {name!r} "
                        f"(margin {self.keep_out.margin_m:.3f} m)")
        if self.boxes and self.ee_fn is not None:
            for seg, dist in workspace_violations(self.ee_fn(q), self.boxes):
                if dist > worst:
                    worst, what = dist, f"{seg} end effector {dist:.3f} m outside its workspace box"
        return worst, what

    def violation(self, q: np.ndarray) -> float:
        """:meth:`check`'s distance only [m]."""
        return self.check(q)[0]


def workspace_violations(ee: Mapping[str, np.ndarray],
                         boxes: Mapping[str, Box]) -> list[tuple[str, float]]:
    """The segments whose end effector is outside its box.

    Args:
        ee: End-effector positions per segment, each shape ``(3,)`` [m] in the body frame.
        boxes: Boxes per segment (see :class:`ShieldConfig`); a segment without a box is free,
            a box whose segment is missing from ``ee`` (or non-finite) is a violation.

    Returns:
        ``[(segment, distance)]``: how far outside the box each violating end effector is
        [m] (``inf`` when missing or non-finite), in box order.
    """
    out: list[tuple[str, float]] = []
    for seg, (lo, hi) in boxes.items():
        p = ee.get(seg)
        if p is None:
            out.append((seg, float("inf")))
            continue
        p = np.asarray(p, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            out.append((seg, float("inf")))
            continue
        below = np.maximum(np.asarray(lo) - p, 0.0)
        above = np.maximum(p - np.asarray(hi), 0.0)
        dist = float(np.linalg.norm(below + above))
        if dist > 0.0:
            out.append((seg, dist))
    return out


def hardware_refusal(q: np.ndarray, dt_s: float, limits: JointLimits, mid: np.ndarray,
                     half: np.ndarray) -> str:
    """Why a backend refuses command ``q`` the way the robot itself would, or ``""``.

    Checks, in order: the shape, finiteness and the hardware position range (one comparison,
    ``|q - mid| <= half``), and a positive command period. Backends call it on every command,
    so the range's middle and half-width are passed in, computed once.

    Args:
        q: Commanded positions, shape ``(n,)`` [rad] or [m].
        dt_s: The command's period [s].
        limits: The robot's limits (``hardware_lower`` / ``hardware_upper``).
        mid: ``(hardware_lower + hardware_upper) / 2``, shape ``(n,)``.
        half: ``(hardware_upper - hardware_lower) / 2``, shape ``(n,)``.

    Returns:
        The reason, naming the joint and the numbers, or ``""`` when the command is valid.
    """
    n = limits.dof
    if q.shape != (n,):
        return f"malformed command (shape {q.shape}, expected ({n},))"
    if np.count_nonzero(np.abs(q - mid) <= half) != n:
        if not np.isfinite(q).all():
            return f"non-finite command {q.tolist()}"
        j = int(np.flatnonzero(np.abs(q - mid) > half)[0])
        return (f"position {q[j]:.6f} of {limits.names[j]} outside the hardware range "
                f"[{limits.hardware_lower[j]:.4f}, {limits.hardware_upper[j]:.4f}]")
    if not dt_s > 0.0:
        return f"command period dt_s={dt_s} is not positive"
    return ""


def difference_bounds(limits: JointLimits, dt: float, rel_tol: float = REL_TOL) -> np.ndarray:
    """Bounds on the finite differences of commanded positions at period ``dt``.

    A trajectory with ``|v| <= v_max``, ``|a| <= a_max``, ``|j| <= j_max`` sampled every ``dt``
    has ``|Δp| <= v_max dt``, ``|Δ²p| <= a_max dt²`` and ``|Δ³p| <= j_max dt³`` (each difference
    is a weighted average of the derivative). Each bound gets ``rel_tol`` relative slack plus
    the float64 rounding of a k-th difference of positions of the joint's magnitude.

    Args:
        limits: The joint limits.
        dt: Sample period [s].
        rel_tol: Relative tolerance on the limits.

    Returns:
        Shape ``(3, n)``: bounds on ``|Δp|``, ``|Δ²p|``, ``|Δ³p|`` in position units.
    """
    scale = np.maximum(np.maximum(np.abs(limits.hardware_lower), np.abs(limits.hardware_upper)),
                       1.0) + 1.0
    rounding = _ROUND_ULPS * np.finfo(np.float64).eps * scale
    b = np.empty((3, limits.dof))
    for k, lim in enumerate((limits.velocity, limits.acceleration, limits.jerk)):
        b[k] = lim * dt ** (k + 1) * (1.0 + rel_tol) + rounding * 2.0 ** (k + 1)
    b.setflags(write=False)
    return b


def difference_excess(positions: np.ndarray, dt: float, limits: JointLimits,
                      rel_tol: float = REL_TOL) -> dict[str, np.ndarray]:
    """How far a commanded position sequence exceeds each limit, per sample and joint.

    The sequence is taken to start at rest (the samples before the first one equal it), as
    every trajectory epoch of the driver host does.

    Args:
        positions: Commanded positions, shape ``(T, n)``, one row per tick.
        dt: Tick period [s].
        limits: The joint limits.
        rel_tol: Relative tolerance (see :func:`difference_bounds`).

    Returns:
        ``{"position", "velocity", "acceleration", "jerk"}`` -> excess ``(T, n)`` in position
        units (0 where within the limit; the position excess is beyond ``[lower, upper]``).
    """
    p = np.asarray(positions, dtype=np.float64)
    padded = np.concatenate([np.repeat(p[:1], 3, axis=0), p], axis=0)
    bounds = difference_bounds(limits, dt, rel_tol)
    out = {"position": np.maximum(np.maximum(limits.lower - p, p - limits.upper)
                                  - EXTENT_TOL, 0.0)}
    d = padded
    for k, name in enumerate(("velocity", "acceleration", "jerk")):
        d = np.diff(d, axis=0)
        out[name] = np.maximum(np.abs(d[2 - k:]) - bounds[k], 0.0)
    return out


def stop_extent_ok(ext_min: np.ndarray, ext_max: np.ndarray, lower: np.ndarray,
                   upper: np.ndarray, current: np.ndarray) -> np.ndarray:
    """Whether a braking trajectory's position extremes stay inside the position range.

    A joint that is already outside the range (for instance the robot was switched on there)
    may brake anywhere between its current position and the range, never further out.

    Args:
        ext_min: Lowest position of the braking trajectory, shape ``(n,)``.
        ext_max: Highest position, shape ``(n,)``.
        lower: Lower limits, shape ``(n,)``.
        upper: Upper limits, shape ``(n,)``.
        current: The current commanded positions, shape ``(n,)``.

    Returns:
        Bool mask, shape ``(n,)``: ``True`` where the joint's braking extent is allowed.
    """
    lo = np.minimum(lower, current) - EXTENT_TOL
    hi = np.maximum(upper, current) + EXTENT_TOL
    return (ext_min >= lo) & (ext_max <= hi)


class LimitLatch:
    """Logs each limit hit once when it starts and once when it clears.

    Args:
        log: Where to log (default: this module's logger).
        prefix: Text put before every message (e.g. the robot name).
    """

    def __init__(self, log: logging.Logger | None = None, prefix: str = "") -> None:
        self._log = log or logger
        self._prefix = prefix
        self._active: dict[str, set[str]] = {}
        #: Hits that started, per kind (a hit held over many ticks counts once).
        self.started: dict[str, int] = {}

    def active(self, kind: str) -> tuple[str, ...]:
        """Names currently hitting limit ``kind``, sorted."""
        return tuple(sorted(self._active.get(kind, ())))

    def update(self, kind: str, names: tuple[str, ...], mask: np.ndarray | None,
               values: np.ndarray | None = None, limits: np.ndarray | None = None,
               unit: str = "") -> int:
        """Report which of ``names`` hit limit ``kind`` now.

        Args:
            kind: The limit kind (see :class:`~xcontrol.control.types.LimitHit`).
            names: Joint (or segment) names, shape ``(n,)``.
            mask: Bool mask of the names hitting the limit now (``None``: none).
            values: Optional offending values for the log, shape ``(n,)``.
            limits: Optional limits for the log, shape ``(n,)``.
            unit: The unit of ``values`` and ``limits`` for the log, e.g. ``"rad"``.

        Returns:
            How many hits started with this call.
        """
        active = self._active.get(kind)
        if not active and (mask is None or not mask.any()):
            return 0
        if active is None:
            active = self._active[kind] = set()
        now = set() if mask is None else {names[i] for i in np.flatnonzero(mask)}
        started = now - active
        cleared = active - now
        for name in sorted(started):
            i = names.index(name)
            detail = ""
            if values is not None and limits is not None:
                u = f" {unit}" if unit else ""
                detail = f": {float(values[i]):.6g}{u} vs limit {float(limits[i]):.6g}{u}"
            self._log.warning("%s%s limit hit on %s%s (logged once until it clears)",
                              self._prefix, kind, name, detail)
        for name in sorted(cleared):
            self._log.info("%s%s limit on %s cleared", self._prefix, kind, name)
        active -= cleared
        active |= started
        if started:
            self.started[kind] = self.started.get(kind, 0) + len(started)
        return len(started)
