"""Jitter filtering and confidence gating of estimated keypoints (pure numpy).

:class:`OneEuroFilter` is the One-Euro filter of Casiez, Roussel and Vogel ("1€ Filter: A Simple
Speed-based Low-pass Filter for Noisy Input in Interactive Systems", CHI 2012), applied to every
coordinate of an array independently. Each update is an exponential smoothing step whose cutoff
frequency grows with the (smoothed) speed of that coordinate::

    dt     = t - t_prev                                  [s], from the samples' own timestamps
    a(fc)  = 1 / (1 + 1 / (2 pi fc dt))                  smoothing factor of cutoff fc [Hz]
    dx     = a(d_cutoff) * (x - x_prev) / dt + (1 - a(d_cutoff)) * dx_prev
    fc     = min_cutoff + beta * |dx|
    x_hat  = a(fc) * x + (1 - a(fc)) * x_hat_prev

The speed is estimated from the previous *raw* sample ``x_prev``, as in the authors' reference
implementation (``lastRawValue``), so on a ramp it converges to the true speed.
Slow motion (a resting hand) is smoothed hard at ``min_cutoff``; fast motion raises the cutoff
so the lag stays small. Because ``a`` is computed from each sample's ``dt``, irregular frame times
(a camera dropping frames, a slow inference) are handled exactly: on a ramp of speed ``v`` [m/s]
the steady-state lag is ``v / (2 pi (min_cutoff + beta v))`` [m] whatever the frame rate.

:class:`SegmentGate` decides whether a pose is usable for the segments a deployment needs: a
segment (see :data:`~xcontrol.representation.skeleton.SEGMENTS`) is *tracked* when every keypoint
it needs (:func:`~xcontrol.representation.skeleton.segment_keypoints`, e.g. ``RA`` = right
shoulder, elbow and wrist; ``TK`` = pelvis and neck) has a confidence of at least
``min_confidence``; the pose is valid only when every needed segment is tracked. Segments the
deployment does not need are not checked, so a seated operator whose legs are out of view still
drives both arms.
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np

from xcontrol.errors import ConfigError
from xcontrol.representation.skeleton import (
    KEYPOINT_INDEX,
    KEYPOINTS,
    SEGMENTS,
    segment_keypoints,
)

_TWO_PI = 2.0 * math.pi


def _positive(name: str, value: float) -> float:
    v = float(value)
    if not (math.isfinite(v) and v > 0.0):
        raise ConfigError(f"One-Euro filter: {name} must be a finite number > 0, got {value!r}")
    return v


def _alpha(cutoff_hz: np.ndarray | float, dt: float) -> np.ndarray | float:
    """Smoothing factor of a first-order low-pass of cutoff ``cutoff_hz`` over ``dt`` [s]."""
    return 1.0 / (1.0 + 1.0 / (_TWO_PI * cutoff_hz * dt))


class OneEuroFilter:
    """A One-Euro filter over every element of an array (see the module docstring).

    The first sample after construction or :meth:`reset` passes through unchanged and starts the
    filter at rest. A sample whose timestamp equals the previous one returns the previous output
    unchanged (no time passed); a timestamp before the previous one (a source that restarted)
    resets the filter and passes the sample through.

    Args:
        min_cutoff_hz: Cutoff at rest [Hz]; lower smooths more and lags more when slow.
        beta: Cutoff increase per unit of speed [Hz per (unit/s)], e.g. [1/m] for positions
            in metres; higher lags less when fast.
        d_cutoff_hz: Cutoff of the speed estimate [Hz].

    Raises:
        ConfigError: ``min_cutoff_hz`` or ``d_cutoff_hz`` not finite and > 0, or ``beta`` not
            finite and >= 0.
    """

    def __init__(self, min_cutoff_hz: float = 1.0, beta: float = 5.0,
                 d_cutoff_hz: float = 1.0) -> None:
        self.min_cutoff_hz = _positive("min_cutoff_hz", min_cutoff_hz)
        self.d_cutoff_hz = _positive("d_cutoff_hz", d_cutoff_hz)
        b = float(beta)
        if not (math.isfinite(b) and b >= 0.0):
            raise ConfigError(f"One-Euro filter: beta must be a finite number >= 0, got {beta!r}")
        self.beta = b
        self._t: float | None = None
        self._raw: np.ndarray | None = None
        self._x: np.ndarray | None = None
        self._dx: np.ndarray | None = None

    @property
    def started(self) -> bool:
        """Whether the filter holds a state (a sample arrived since the last reset)."""
        return self._t is not None

    def reset(self) -> None:
        """Forget the state; the next sample passes through unchanged."""
        self._t = None
        self._raw = None
        self._x = None
        self._dx = None

    def __call__(self, t: float, x: np.ndarray) -> np.ndarray:
        """Filter one sample.

        Args:
            t: The sample's timestamp [s] (any monotonic origin).
            x: The sample, any shape (e.g. keypoints (14, 3) [m]), finite; the shape must stay
                the same until :meth:`reset`.

        Returns:
            The filtered sample, a new float64 array of the shape of ``x``.

        Raises:
            ValueError: ``t`` or ``x`` is not finite, or ``x`` changed shape.
        """
        t = float(t)
        xs = np.array(x, dtype=np.float64, copy=True)
        if not math.isfinite(t):
            raise ValueError(f"One-Euro filter: timestamp must be finite, got {t}")
        if not np.isfinite(xs).all():
            raise ValueError("One-Euro filter: sample contains NaN or infinite values")
        if (self._t is None or self._raw is None or self._x is None or self._dx is None
                or t < self._t):
            self._t, self._raw, self._x, self._dx = t, xs, xs.copy(), np.zeros_like(xs)
            return xs.copy()
        if xs.shape != self._x.shape:
            raise ValueError(f"One-Euro filter: sample shape {xs.shape} differs from the "
                             f"filter's {self._x.shape}; reset() before changing it")
        dt = t - self._t
        if dt == 0.0:
            return self._x.copy()
        a_d = _alpha(self.d_cutoff_hz, dt)
        dx = a_d * (xs - self._raw) / dt + (1.0 - a_d) * self._dx
        a = _alpha(self.min_cutoff_hz + self.beta * np.abs(dx), dt)
        out = a * xs + (1.0 - a) * self._x
        self._t, self._raw, self._x, self._dx = t, xs, out, dx
        return out.copy()


def _check_segments(segments: Iterable[str]) -> tuple[str, ...]:
    segs = tuple(segments)
    unknown = [s for s in segs if s not in SEGMENTS]
    if unknown:
        raise ConfigError(f"segments: unknown segment(s) {unknown}; valid: {list(SEGMENTS)}")
    if len(set(segs)) != len(segs):
        raise ConfigError(f"segments: {list(segs)} lists a segment twice")
    return tuple(s for s in SEGMENTS if s in segs)


class SegmentGate:
    """Per-segment confidence gating (see the module docstring).

    Args:
        segments: The segments the deployment needs (names from ``SEGMENTS``; may be empty,
            then every detected pose is valid).
        min_confidence: Lowest keypoint confidence a tracked segment may have, in [0, 1].

    Raises:
        ConfigError: An unknown or repeated segment, or ``min_confidence`` outside [0, 1].
    """

    def __init__(self, segments: Iterable[str], min_confidence: float) -> None:
        self.segments = _check_segments(segments)
        c = float(min_confidence)
        if not (0.0 <= c <= 1.0):
            raise ConfigError(f"min_confidence must be in [0, 1], got {min_confidence!r}")
        self.min_confidence = c
        self._index = {s: np.array([KEYPOINT_INDEX[k] for k in segment_keypoints(s)])
                       for s in self.segments}

    def segment_confidence(self, confidence: np.ndarray) -> dict[str, float]:
        """The lowest keypoint confidence of each needed segment.

        Args:
            confidence: Per-keypoint confidence, shape (14,), in ``KEYPOINTS`` order.

        Returns:
            ``{segment: confidence}`` for the needed segments, in ``SEGMENTS`` order.

        Raises:
            ValueError: ``confidence`` has the wrong shape.
        """
        conf = np.asarray(confidence, dtype=np.float64)
        if conf.shape != (len(KEYPOINTS),):
            raise ValueError(f"confidence: shape {conf.shape}, expected ({len(KEYPOINTS)},)")
        # NaN compares false below, so a NaN confidence gates its segment out.
        return {s: float(np.min(np.nan_to_num(conf[idx], nan=-1.0)))
                for s, idx in self._index.items()}

    def lost_segments(self, confidence: np.ndarray) -> tuple[str, ...]:
        """Needed segments with a keypoint below ``min_confidence``, in ``SEGMENTS`` order."""
        return tuple(s for s, c in self.segment_confidence(confidence).items()
                     if c < self.min_confidence)

    def is_valid(self, confidence: np.ndarray) -> bool:
        """Whether every needed segment is tracked."""
        return not self.lost_segments(confidence)
