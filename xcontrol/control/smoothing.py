"""Jerk-limited smoothing with Ruckig at the driver rate, and the braking profile behind it.

:class:`Smoother` owns every Ruckig object of one robot (created once, before the loop) and the
*committed* state ``(p, v, a)``: the last command the host sent. Each tick it either follows a
target (Ruckig position interface, one online update per tick) or continues a stop. The stop is
a Ruckig velocity-interface trajectory to ``v = 0, a = 0``, each joint time-optimal under its
acceleration and jerk limits (``Synchronization.No``): the fastest stop the limits allow, used for
holds, e-stops and every fallback.

Invariant: the committed state always has a *braking plan*, a stop trajectory computed from it
and checked to stay inside the position limits. A Ruckig output is committed only if

1. Ruckig returned no error,
2. its first, second and third finite differences against the committed positions respect the
   velocity, acceleration and jerk limits (:func:`~xcontrol.control.safety.difference_bounds`),
3. a braking plan from it exists and stays inside the position limits
   (:func:`~xcontrol.control.safety.stop_extent_ok`; community Ruckig has no position limits).

Otherwise the smoother takes the next sample of the committed state's braking plan, never the raw
target. Every committed sample therefore lies on one twice-differentiable trajectory whose
velocity, acceleration and jerk stay within the limits, so the commanded positions respect them at
tick level too. ``intermediate_positions`` is never set (in the community build it calls a cloud
API).
"""

from __future__ import annotations

import enum
import logging

import numpy as np
from ruckig import (
    ControlInterface,
    InputParameter,
    OutputParameter,
    Result,
    Ruckig,
    RuckigError,
    Synchronization,
    Trajectory,
)

from xcontrol.control.safety import EXTENT_TOL, difference_bounds, stop_extent_ok
from xcontrol.errors import ConfigError
from xcontrol.robots.limits import JointLimits

logger = logging.getLogger(__name__)

#: Below this |v| and |a| a joint counts as at rest.
REST_EPS = 1e-9


class Outcome(enum.IntEnum):
    """What one :class:`Smoother` step did."""

    TRACK = 0         # followed the target (Ruckig output committed)
    FINISHED = 1      # at the target, at rest
    HOLD = 2          # continued the stop, as asked
    BRAKE_ERROR = 3   # Ruckig failed: continued the braking plan from the last good state
    BRAKE_LIMIT = 4   # the output could not stop inside the position limits: braking
    BRAKE_CHECK = 5   # the output broke a finite-difference limit: braking


class Smoother:
    """Ruckig online smoothing with a verified braking plan (see the module docstring).

    Args:
        limits: Joint limits; positions ``lower``/``upper``, ``velocity``, ``acceleration`` and
            ``jerk`` are all enforced.
        dt: Control period [s] (the host's ``1 / rate_hz``).
    """

    def __init__(self, limits: JointLimits, dt: float) -> None:
        if not (np.isfinite(dt) and dt > 0.0):
            raise ConfigError(f"Smoother dt must be > 0 [s], got {dt}")
        n = limits.dof
        self.limits = limits
        self.dt = float(dt)
        self.dof = n
        self._lower = limits.lower
        self._upper = limits.upper
        self._lower_tol_list = (limits.lower - EXTENT_TOL).tolist()
        self._upper_tol_list = (limits.upper + EXTENT_TOL).tolist()

        self._otg = Ruckig(n, self.dt)
        self._inp = InputParameter(n)
        self._out = OutputParameter(n)
        inp = self._inp
        inp.max_velocity = limits.velocity.tolist()
        inp.max_acceleration = limits.acceleration.tolist()
        inp.max_jerk = limits.jerk.tolist()
        inp.control_interface = ControlInterface.Position
        inp.target_velocity = [0.0] * n
        inp.target_acceleration = [0.0] * n

        self._brake_otg = Ruckig(n)
        binp = self._binp = InputParameter(n)
        binp.control_interface = ControlInterface.Velocity
        binp.synchronization = Synchronization.No
        binp.max_velocity = limits.velocity.tolist()
        binp.max_acceleration = limits.acceleration.tolist()
        binp.max_jerk = limits.jerk.tolist()
        binp.target_velocity = [0.0] * n
        binp.target_acceleration = [0.0] * n
        self._plan = Trajectory(n)     # braking plan of the committed state
        self._spare = Trajectory(n)    # braking plan of a candidate
        self._plan_t = 0.0             # time of the committed state along self._plan [s]

        self._bounds = difference_bounds(limits, self.dt)
        self.p = np.zeros(n)
        self.v = np.zeros(n)
        self.a = np.zeros(n)
        self._dprev = np.zeros((2, n))   # last first and second differences of p
        self._cand = np.zeros(n)
        self._d = np.zeros((3, n))
        self._absd = np.zeros((3, n))
        self._okd = np.zeros((3, n), dtype=bool)
        self._n3 = 3 * n
        self._emin = np.zeros(n)
        self._emax = np.zeros(n)
        self._inp_stale = True
        self._seeded = False

        #: Ruckig errors (exceptions or negative results) of the tracking update.
        self.ruckig_errors = 0
        #: Ticks braked because the output could not stop inside the position limits.
        self.limit_brakes = 0
        #: Ticks braked because the output broke a finite-difference limit.
        self.check_brakes = 0
        #: Braking samples that themselves failed the finite-difference check (never expected).
        self.check_failures = 0
        #: Braking plans that Ruckig could not compute (the candidate was then refused).
        self.plan_errors = 0
        #: The last Ruckig error text.
        self.last_error = ""
        #: Joints whose braking extent left the position range at the last BRAKE_LIMIT.
        self.stop_mask = np.zeros(n, dtype=bool)
        #: Which finite difference (0 velocity, 1 acceleration, 2 jerk) failed at BRAKE_CHECK.
        self.check_mask = np.zeros((3, n), dtype=bool)

    # ------------------------------------------------------------------ state
    @property
    def seeded(self) -> bool:
        """Whether :meth:`reset` has been called (there is a committed state)."""
        return self._seeded

    @property
    def at_rest(self) -> bool:
        """Whether the committed state has (numerically) zero velocity and acceleration."""
        return bool(np.abs(self.v).max() <= REST_EPS and np.abs(self.a).max() <= REST_EPS)

    @property
    def stop_time_left(self) -> float:
        """Time the braking plan of the committed state needs to reach rest [s]."""
        return max(0.0, float(self._plan.duration) - self._plan_t)

    def reset(self, q: np.ndarray) -> None:
        """Seed the committed state at rest at ``q`` (engage / re-seed from the measured state).

        Args:
            q: Positions, shape ``(n,)``, finite.
        """
        q = np.asarray(q, dtype=np.float64)
        if q.shape != (self.dof,) or not np.all(np.isfinite(q)):
            raise ValueError(f"Smoother.reset needs {self.dof} finite positions, got {q!r}")
        self.p[:] = q
        self.v[:] = 0.0
        self.a[:] = 0.0
        self._dprev[:] = 0.0
        self._plan_from(self.p, self.v, self.a, self._plan)
        self._plan_t = 0.0
        self._inp.target_position = q
        self._inp_stale = True
        self._seeded = True

    def set_target(self, q: np.ndarray) -> None:
        """Set the position target (already clamped into the position limits).

        Args:
            q: Target positions, shape ``(n,)``.
        """
        self._inp.target_position = q

    # ------------------------------------------------------------------ steps
    def track(self) -> Outcome:
        """One tick toward the target (Ruckig position interface), or braking on any problem."""
        inp = self._inp
        if self._inp_stale:
            inp.current_position = self.p
            inp.current_velocity = self.v
            inp.current_acceleration = self.a
            self._inp_stale = False
        try:
            res = self._otg.update(inp, self._out)
        except RuckigError as e:
            return self._error_brake(str(e))
        if int(res) < 0:
            return self._error_brake(f"ruckig result {res!r}")
        out = self._out
        verdict = self._try_commit(out.new_position, out.new_velocity, out.new_acceleration)
        if verdict is not Outcome.TRACK:
            self._brake_step()
            return verdict
        out.pass_to_input(inp)
        return Outcome.FINISHED if res == Result.Finished else Outcome.TRACK

    def hold(self) -> Outcome:
        """One tick along the stop (velocity interface to rest), then holding at rest."""
        self._brake_step()
        return Outcome.HOLD

    # ------------------------------------------------------------------ internals
    def _error_brake(self, text: str) -> Outcome:
        self.ruckig_errors += 1
        if text != self.last_error:
            logger.warning("Ruckig error, braking from the last good state: %s",
                           text.strip().splitlines()[0] if text.strip() else text)
        self.last_error = text
        self._brake_step()
        return Outcome.BRAKE_ERROR

    def _plan_from(self, p: object, v: object, a: object, traj: Trajectory) -> bool:
        binp = self._binp
        binp.current_position = p
        binp.current_velocity = v
        binp.current_acceleration = a
        try:
            res = self._brake_otg.calculate(binp, traj)
        except RuckigError as e:
            self.plan_errors += 1
            self.last_error = str(e)
            return False
        if int(res) < 0:
            self.plan_errors += 1
            return False
        return True

    def _differences_ok(self, p: list[float]) -> bool:
        """Put candidate ``p`` in ``_cand`` and its first three finite differences against the
        committed state in ``_d``; True when all are within their bounds, else the joints over
        a bound are in ``check_mask``."""
        c = self._cand
        c[:] = p
        d = self._d
        np.subtract(c, self.p, out=d[0])
        np.subtract(d[0], self._dprev[0], out=d[1])
        np.subtract(d[1], self._dprev[1], out=d[2])
        np.abs(d, out=self._absd)
        # count_nonzero is the cheapest reduction for small arrays; NaN fails "<=".
        if np.count_nonzero(np.less_equal(self._absd, self._bounds, out=self._okd)) == self._n3:
            return True
        np.greater(self._absd, self._bounds, out=self.check_mask)
        return False

    def _try_commit(self, p: list[float], v: list[float], a: list[float]) -> Outcome:
        """Check a candidate state and commit it (with its braking plan) if it passes."""
        c = self._cand
        d = self._d
        if not self._differences_ok(p):
            self.check_brakes += 1
            return Outcome.BRAKE_CHECK
        if not self._plan_from(p, v, a, self._spare):
            return Outcome.BRAKE_ERROR
        ext = self._spare.position_extrema
        # A plain loop beats numpy for a handful of joints; "not (>= and <=)" also fails NaN.
        inside = True
        for e, lo, hi in zip(ext, self._lower_tol_list, self._upper_tol_list, strict=True):
            if not (e.min >= lo and e.max <= hi):
                inside = False
                break
        if not inside:
            # Slow path: a joint outside the range may still brake back toward it.
            self._emin[:] = [e.min for e in ext]
            self._emax[:] = [e.max for e in ext]
            ok = stop_extent_ok(self._emin, self._emax, self._lower, self._upper, self.p)
            if not ok.all():
                self.limit_brakes += 1
                np.logical_not(ok, out=self.stop_mask)
                return Outcome.BRAKE_LIMIT
        self._dprev[:] = d[:2]
        self.p[:] = c
        self.v[:] = v
        self.a[:] = a
        self._plan, self._spare = self._spare, self._plan
        self._plan_t = 0.0
        return Outcome.TRACK

    def _brake_step(self) -> None:
        """Commit the next sample of the committed state's braking plan."""
        plan = self._plan
        t = min(self._plan_t + self.dt, plan.duration)
        p, v, a = plan.at_time(t)
        c = self._cand
        d = self._d
        if not self._differences_ok(p):
            # Never expected: the plan starts at the committed state. Committed anyway (there is
            # no safer sample) and counted so tests and the host can see it.
            self.check_failures += 1
        self._dprev[:] = d[:2]
        self.p[:] = c
        if t >= plan.duration:
            # At rest: Ruckig's end state carries rounding (|v| ~ 1e-17); report exact zeros.
            self.v[:] = 0.0
            self.a[:] = 0.0
        else:
            self.v[:] = v
            self.a[:] = a
        self._plan_t = t
        self._inp_stale = True
