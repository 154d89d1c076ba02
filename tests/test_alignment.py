"""Similarity transforms and the named-frame graph."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from xcontrol.calibration.store import calibrate, save_calibration

from xcontrol.control.alignment import FrameGraph, Transform, rpy_matrix
from xcontrol.errors import CalibrationError, ConfigError


def test_rpy_matrix_matches_elementary_rotations() -> None:
    a = 0.3
    np.testing.assert_allclose(rpy_matrix(0, 0, a) @ [1, 0, 0], [math.cos(a), math.sin(a), 0])
    np.testing.assert_allclose(rpy_matrix(a, 0, 0) @ [0, 1, 0], [0, math.cos(a), math.sin(a)])
    np.testing.assert_allclose(rpy_matrix(0, a, 0) @ [0, 0, 1], [math.sin(a), 0, math.cos(a)])


def test_apply_single_and_batched_points() -> None:
    T = Transform.from_rpy((0.0, 0.0, math.pi / 2), (1.0, 2.0, 3.0), scale=2.0)
    np.testing.assert_allclose(T.apply([1.0, 0.0, 0.0]), [1.0, 4.0, 3.0], atol=1e-12)
    pts = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.5]])
    np.testing.assert_allclose(T.apply(pts), [[1, 4, 3], [-1, 2, 3], [1, 2, 4]], atol=1e-12)
    with pytest.raises(CalibrationError, match=r"shape \(3,\) or \(N, 3\)"):
        T.apply(np.zeros((2, 2)))


def test_compose_applies_the_right_one_first() -> None:
    A = Transform.from_rpy((0, 0, math.pi / 2), (1, 0, 0))
    B = Transform.from_rpy((0, 0, 0), (0, 0, 1), scale=3.0)
    p = np.array([0.5, -1.0, 2.0])
    np.testing.assert_allclose((A @ B).apply(p), A.apply(B.apply(p)), atol=1e-12)
    np.testing.assert_allclose(A.compose(B).matrix, A.matrix @ B.matrix, atol=1e-12)


def test_matrix_roundtrip() -> None:
    T = Transform.from_rpy((0.1, -0.2, 0.3), (0.4, 0.5, -0.6), scale=0.7)
    assert Transform.from_matrix(T.matrix).is_close(T)
    with pytest.raises(CalibrationError, match="4x4 homogeneous"):
        Transform.from_matrix(np.eye(3))


@pytest.mark.parametrize("R, t, scale, message", [
    (np.eye(3) * 1.1, np.zeros(3), 1.0, "R is not a rotation"),
    (np.diag([1.0, 1.0, -1.0]), np.zeros(3), 1.0, "R is not a rotation"),   # a reflection
    (np.eye(3), np.zeros(2), 1.0, r"R must be \(3, 3\) and t \(3,\)"),
    (np.eye(3), np.array([0.0, np.nan, 0.0]), 1.0, "non-finite"),
    (np.eye(3), np.zeros(3), 0.0, "scale must be a finite number > 0"),
    (np.eye(3), np.zeros(3), math.inf, "scale must be a finite number > 0"),
])
def test_transform_validation(R, t, scale, message) -> None:
    with pytest.raises(CalibrationError, match=message):
        Transform(R, t, scale)


def test_transform_arrays_are_read_only() -> None:
    T = Transform.identity()
    assert not T.R.flags.writeable and not T.t.flags.writeable


angles = st.floats(-math.pi, math.pi)
coords = st.floats(-10.0, 10.0)
scales = st.floats(0.1, 10.0)


@settings(max_examples=200, deadline=None, derandomize=True, database=None)
@given(st.tuples(angles, angles, angles), st.tuples(coords, coords, coords), scales,
       st.lists(st.tuples(coords, coords, coords), min_size=1, max_size=8))
def test_inverse_undoes_the_transform(rpy, t, scale, pts) -> None:
    T = Transform.from_rpy(rpy, t, scale)
    p = np.array(pts)
    np.testing.assert_allclose(T.inverse().apply(T.apply(p)), p, atol=1e-9)
    assert (T @ T.inverse()).is_close(Transform.identity(), atol=1e-9)
    # A similarity scales distances uniformly.
    if len(pts) > 1:
        d0 = np.linalg.norm(p[1] - p[0])
        d1 = np.linalg.norm(T.apply(p[1]) - T.apply(p[0]))
        assert d1 == pytest.approx(scale * d0, rel=1e-9, abs=1e-9)


def paper_like_graph() -> FrameGraph:
    """camera -> world, world -> kinova base, world -> tiago base -> tiago shoulder."""
    g = FrameGraph()
    g.add("camera", "world", Transform.from_rpy((-math.pi / 2, 0, 0), (0, -2.0, 1.5)))
    g.add("kinova_gen3/base", "world", Transform.from_rpy((0, 0, math.pi), (1.0, 0.5, 0.8)))
    g.add("tiago_dual/base", "world", Transform.from_rpy((0, 0, 0), (-1.0, 0.0, 0.0)))
    g.add("tiago_dual/shoulder_RA", "tiago_dual/base",
          Transform.from_rpy((0, 0, -math.pi / 2), (0.03, -0.19, 1.0)))
    return g


def test_frame_graph_resolves_chains_both_ways() -> None:
    g = paper_like_graph()
    p_cam = np.array([0.2, -0.1, 1.3])
    T = g.transform("camera", "tiago_dual/shoulder_RA")
    manual = g.transform("tiago_dual/base", "tiago_dual/shoulder_RA") @ \
        g.transform("world", "tiago_dual/base") @ g.transform("camera", "world")
    np.testing.assert_allclose(T.apply(p_cam), manual.apply(p_cam), atol=1e-12)
    back = g.transform("tiago_dual/shoulder_RA", "camera")
    np.testing.assert_allclose(back.apply(T.apply(p_cam)), p_cam, atol=1e-12)
    # Mirroring: the Kinova base onto TIAGo's right shoulder (the paper's hardware setup).
    k2t = g.transform("kinova_gen3/base", "tiago_dual/shoulder_RA")
    np.testing.assert_allclose(g.apply("kinova_gen3/base", "tiago_dual/shoulder_RA", p_cam),
                               k2t.apply(p_cam))
    assert g.transform("world", "world").is_close(Transform.identity())


def test_frame_graph_errors_list_the_known_frames() -> None:
    g = paper_like_graph()
    g.add("lab_marker", "table", Transform.identity())
    with pytest.raises(ConfigError) as e:
        g.transform("camera", "tiago/base")
    assert str(e.value) == (
        "unknown frame 'tiago/base'; known: camera, kinova_gen3/base, lab_marker, table, "
        "tiago_dual/base, tiago_dual/shoulder_RA, world")
    with pytest.raises(ConfigError, match="no chain of transforms from 'camera' to 'table'"):
        g.transform("camera", "table")
    with pytest.raises(ConfigError, match="already connected"):
        g.add("world", "camera", Transform.identity())
    g.add("world", "camera", Transform.identity(), replace=True)
    assert g.transform("camera", "world").is_close(Transform.identity())
    with pytest.raises(ConfigError, match="two different frames"):
        g.add("world", "world", Transform.identity())
    with pytest.raises(ConfigError, match="without spaces"):
        g.add("my frame", "world", Transform.identity())


def test_frame_graph_loads_calibration_files(tmp_path) -> None:
    rng = np.random.default_rng(0)
    true = Transform.from_rpy((0.1, 0.2, -0.3), (0.5, -0.2, 1.0))
    pts = rng.uniform(-1, 1, (10, 3))
    cal = calibrate(pts, true.apply(pts), "camera", "world")
    path = save_calibration(cal, tmp_path / "camera_world.yaml")
    g = FrameGraph.from_files([path])
    assert g.frames() == ("camera", "world")
    assert g.transform("camera", "world").is_close(true, atol=1e-9)
    with pytest.raises(ConfigError, match=r"already connected \(from .*camera_world.yaml\)"):
        g.load(path)
