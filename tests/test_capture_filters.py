"""The One-Euro filter (step, jitter, ramp lag, irregular times, reset) and segment gating.

Expected figures come from the filter's definition, not from running it: a first-order
low-pass of cutoff ``fc`` sampled every ``dt`` has the smoothing factor
``a = 1 / (1 + 1 / (2 pi fc dt))``; on white noise its output variance is ``a / (2 - a)`` of the
input's; on a ramp of speed ``v`` its steady-state lag is ``v / (2 pi fc)``, and the One-Euro
filter's cutoff on that ramp settles at ``min_cutoff + beta v``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from xcontrol.capture.filters import OneEuroFilter, SegmentGate
from xcontrol.errors import ConfigError
from xcontrol.representation.skeleton import KEYPOINT_INDEX, KEYPOINTS


def _alpha(fc: float, dt: float) -> float:
    return 1.0 / (1.0 + 1.0 / (2.0 * math.pi * fc * dt))


def _run(f: OneEuroFilter, ts: np.ndarray, xs: np.ndarray) -> np.ndarray:
    return np.array([f(t, x) for t, x in zip(ts, xs, strict=True)])


# -- step response ---------------------------------------------------------------------------


@pytest.mark.parametrize("min_cutoff, fps", [(1.0, 30.0), (2.0, 30.0), (1.0, 90.0)])
def test_step_response_of_the_rest_cutoff_is_a_first_order_low_pass(min_cutoff: float,
                                                                    fps: float) -> None:
    # beta = 0: the cutoff never adapts, so the step decays by (1 - a) per sample exactly.
    f = OneEuroFilter(min_cutoff, beta=0.0)
    n = int(3 * fps)
    ts = np.arange(n + 1) / fps
    xs = np.r_[0.0, np.full(n, 0.1)]
    out = _run(f, ts, xs)
    a = _alpha(min_cutoff, 1.0 / fps)
    np.testing.assert_allclose(out[1:], 0.1 * (1.0 - (1.0 - a) ** np.arange(1, n + 1)),
                               rtol=1e-12)


@pytest.mark.parametrize("beta", [1.0, 5.0, 20.0])
def test_step_response_is_monotone_without_overshoot_and_faster_with_beta(beta: float) -> None:
    fps, step = 30.0, 0.1
    ts = np.arange(91) / fps
    xs = np.r_[0.0, np.full(90, step)]
    out = _run(OneEuroFilter(1.0, beta=beta), ts, xs)
    slow = _run(OneEuroFilter(1.0, beta=0.0), ts, xs)
    assert out[0] == 0.0
    assert (np.diff(out) >= 0.0).all() and out.max() <= step
    # The speed raises the cutoff, so the adaptive filter is ahead of the rest cutoff's.
    assert (out[1:] > slow[1:]).all()
    n90 = int(np.argmax(out >= 0.9 * step))
    n90_slow = int(np.argmax(slow >= 0.9 * step))
    assert 0 < n90 < n90_slow
    assert out[-1] == pytest.approx(step, abs=1e-3)   # settled within 1 mm after 3 s


# -- jitter ----------------------------------------------------------------------------------


def test_jitter_reduction_at_rest_matches_the_low_pass_variance_ratio() -> None:
    fps, sigma = 30.0, 0.005
    rng = np.random.default_rng(0)
    xs = 0.3 + rng.normal(0.0, sigma, size=(3000, 14, 3))
    ts = np.arange(len(xs)) / fps
    out = _run(OneEuroFilter(1.0, beta=0.0), ts, xs)[60:]
    a = _alpha(1.0, 1.0 / fps)
    expected = math.sqrt((2.0 - a) / a)                 # 3.25 at 1 Hz, 30 fps
    measured = sigma / out.std()
    assert measured == pytest.approx(expected, rel=0.05)


def test_default_filter_removes_most_camera_jitter() -> None:
    # 5 mm of noise on a still keypoint at 30 fps (MediaPipe world landmarks jitter about as
    # much): the default filter divides it by 3.0 (measured), never by less than 2.5.
    rng = np.random.default_rng(1)
    xs = np.array([0.2, -0.1, 1.3]) + rng.normal(0.0, 0.005, size=(3000, 14, 3))
    ts = np.arange(len(xs)) / 30.0
    out = _run(OneEuroFilter(), ts, xs)[60:]
    assert 0.005 / (out - [0.2, -0.1, 1.3]).std() > 2.5
    np.testing.assert_allclose(out.mean(axis=(0, 1)), [0.2, -0.1, 1.3], atol=1e-3)


# -- lag -------------------------------------------------------------------------------------


@pytest.mark.parametrize("fps", [15.0, 30.0, 90.0])
@pytest.mark.parametrize("v, beta", [(0.5, 5.0), (1.0, 5.0), (1.0, 0.0), (2.0, 10.0)])
def test_ramp_lag_is_bounded_and_independent_of_the_frame_rate(fps: float, v: float,
                                                               beta: float) -> None:
    f = OneEuroFilter(1.0, beta=beta, d_cutoff_hz=1.0)
    ts = np.arange(int(8 * fps)) / fps
    out = _run(f, ts, v * ts)
    lag = v * ts[-1] - out[-1]
    assert lag == pytest.approx(v / (2.0 * math.pi * (1.0 + beta * v)), rel=0.01)


def test_irregular_frame_times_give_the_same_steady_lag() -> None:
    rng = np.random.default_rng(2)
    dts = rng.uniform(0.015, 0.060, size=400)           # a camera with dropped frames
    ts = np.r_[0.0, np.cumsum(dts)]
    v = 1.0
    out = _run(OneEuroFilter(1.0, beta=5.0), ts, v * ts)
    lags = v * ts[-50:] - out[-50:]
    np.testing.assert_allclose(lags, v / (2.0 * math.pi * 6.0), rtol=0.01)


def test_each_coordinate_adapts_to_its_own_speed() -> None:
    ts = np.arange(60) / 30.0
    moving = np.sin(4.0 * ts)
    still = 0.01 * np.cos(40.0 * ts)                    # small fast jitter
    both = _run(OneEuroFilter(), ts, np.stack([moving, still], axis=1))
    alone = _run(OneEuroFilter(), ts, still[:, None])[:, 0]
    np.testing.assert_allclose(both[:, 1], alone, rtol=0, atol=1e-15)


# -- reset and time --------------------------------------------------------------------------


def test_first_sample_and_a_sample_after_reset_pass_through() -> None:
    f = OneEuroFilter()
    assert not f.started
    x0 = np.array([[0.1, 0.2, 0.3]])
    np.testing.assert_array_equal(f(0.0, x0), x0)
    assert f.started
    f(0.033, x0 + 0.05)
    f.reset()
    assert not f.started
    x1 = np.array([[1.0, -1.0, 0.5]])
    np.testing.assert_array_equal(f(0.066, x1), x1)     # no memory of x0


def test_repeated_timestamp_returns_the_last_output_and_going_back_resets() -> None:
    f = OneEuroFilter(beta=0.0)
    f(0.0, np.zeros(3))
    y = f(0.1, np.ones(3))
    np.testing.assert_array_equal(f(0.1, np.full(3, 7.0)), y)   # no time passed
    np.testing.assert_array_equal(f(0.05, np.full(3, 2.0)), np.full(3, 2.0))  # restarted


def test_output_is_a_new_array() -> None:
    f = OneEuroFilter()
    x = np.zeros(3)
    y = f(0.0, x)
    y[0] = 5.0
    assert f(0.1, x)[0] != 5.0 and x[0] == 0.0


@pytest.mark.parametrize("kwargs, match", [
    ({"min_cutoff_hz": 0.0}, "min_cutoff_hz must be a finite number > 0, got 0.0"),
    ({"min_cutoff_hz": float("nan")}, "min_cutoff_hz must be a finite number > 0"),
    ({"d_cutoff_hz": -1.0}, "d_cutoff_hz must be a finite number > 0, got -1.0"),
    ({"beta": -0.1}, "beta must be a finite number >= 0, got -0.1"),
    ({"beta": float("inf")}, "beta must be a finite number >= 0"),
])
def test_bad_parameters_are_config_errors(kwargs: dict[str, float], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        OneEuroFilter(**kwargs)


def test_bad_samples_are_rejected() -> None:
    f = OneEuroFilter()
    with pytest.raises(ValueError, match="NaN or infinite"):
        f(0.0, np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="timestamp must be finite"):
        f(float("inf"), np.zeros(2))
    f(0.0, np.zeros((14, 3)))
    with pytest.raises(ValueError, match=r"shape \(3,\) differs from the filter's \(14, 3\)"):
        f(0.1, np.zeros(3))


# -- segment gating --------------------------------------------------------------------------


def _confidence(low: dict[str, float]) -> np.ndarray:
    c = np.ones(len(KEYPOINTS))
    for k, v in low.items():
        c[KEYPOINT_INDEX[k]] = v
    return c


@pytest.mark.parametrize("segments, low, lost", [
    (("LA", "RA"), {}, ()),
    (("LA", "RA"), {"r_wrist": 0.2}, ("RA",)),
    (("LA", "RA"), {"l_elbow": 0.49, "r_shoulder": 0.1}, ("LA", "RA")),
    (("LA", "RA"), {"l_knee": 0.0, "pelvis": 0.0}, ()),          # unneeded segments ignored
    (("RA", "LA"), {"l_wrist": 0.5}, ()),                        # the threshold itself passes
    (("TK",), {"neck": 0.3}, ("TK",)),
    (("TK", "RL"), {"r_ankle": np.nan}, ("RL",)),                # NaN is never confident
    ((), {"r_wrist": 0.0, "pelvis": 0.0}, ()),                   # nothing needed
])
def test_segment_gate_table(segments: tuple[str, ...], low: dict[str, float],
                            lost: tuple[str, ...]) -> None:
    gate = SegmentGate(segments, 0.5)
    conf = _confidence(low)
    assert gate.lost_segments(conf) == lost
    assert gate.is_valid(conf) == (lost == ())


def test_segment_confidence_is_the_lowest_keypoint_of_each_segment() -> None:
    gate = SegmentGate(("RA", "LA"), 0.5)
    assert gate.segments == ("LA", "RA")                          # SEGMENTS order
    conf = _confidence({"l_shoulder": 0.9, "l_elbow": 0.7, "l_wrist": 0.8, "r_elbow": 0.2})
    assert gate.segment_confidence(conf) == {"LA": pytest.approx(0.7), "RA": pytest.approx(0.2)}
    with pytest.raises(ValueError, match=r"shape \(13,\), expected \(14,\)"):
        gate.segment_confidence(np.ones(13))


@pytest.mark.parametrize("segments, min_conf, match", [
    (("LA", "XX"), 0.5, r"unknown segment\(s\) \['XX'\]; valid: \['LA', 'RA', 'TK', 'LL', 'RL'\]"),
    (("LA", "LA"), 0.5, "lists a segment twice"),
    (("LA",), 1.5, r"min_confidence must be in \[0, 1\], got 1.5"),
    (("LA",), -0.1, r"min_confidence must be in \[0, 1\]"),
])
def test_segment_gate_rejects_bad_config(segments: tuple[str, ...], min_conf: float,
                                         match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        SegmentGate(segments, min_conf)
