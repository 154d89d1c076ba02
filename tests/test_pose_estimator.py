"""MediaPipe Pose on a real photograph of a person (scikit-image's astronaut), model checks.

The astronaut (Eileen Collins, NASA portrait) faces the camera, upper body in view, holding
her helmet in front of her with both hands at the bottom edge of the picture; her left shoulder
is on the image's right. Only ``model_complexity=1`` ships in mediapipe 0.10.21's wheel.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import pytest

from xcontrol.capture import pose_estimator
from xcontrol.capture.pose_estimator import (
    LANDMARK_MODELS,
    PoseEstimate,
    PoseEstimator,
    available_complexities,
    check_model_available,
    mediapipe_dir,
)
from xcontrol.errors import ConfigError
from xcontrol.representation.skeleton import KEYPOINT_INDEX as K

pytest.importorskip("mediapipe", reason="MediaPipe is in the capture extra")
skimage_data = pytest.importorskip("skimage.data", reason="scikit-image is in the test extra")


@pytest.fixture(scope="module")
def astronaut() -> np.ndarray:
    return skimage_data.astronaut()


@pytest.fixture(scope="module")
def estimate(astronaut: np.ndarray) -> PoseEstimate:
    with PoseEstimator(1, static_image_mode=True) as est:
        result = est.estimate(astronaut)
    assert result is not None, "MediaPipe found nobody in the astronaut photograph"
    return result


def _length(kp: np.ndarray, a: str, b: str) -> float:
    return float(np.linalg.norm(kp[K[a]] - kp[K[b]]))


# -- model files -----------------------------------------------------------------------------


def test_the_full_model_ships_and_is_accepted() -> None:
    path = check_model_available(1)
    assert path.is_file() and path.name == "pose_landmark_full.tflite"
    assert path.parent == mediapipe_dir() / "modules" / "pose_landmark"
    assert 1 in available_complexities()


@pytest.mark.parametrize("complexity", [0, 2])
def test_a_model_that_would_be_downloaded_is_refused(complexity: int) -> None:
    model = mediapipe_dir() / "modules" / "pose_landmark" / LANDMARK_MODELS[complexity]
    if model.is_file():
        assert check_model_available(complexity) == model
        return
    with pytest.raises(ConfigError) as info:
        check_model_available(complexity)
    msg = str(info.value)
    assert msg.startswith(f"model_complexity: {complexity} (")
    assert str(model) in msg and "never downloads" in msg and "available: 1 (full)" in msg
    with pytest.raises(ConfigError, match="does not ship"):
        PoseEstimator(complexity)


@pytest.mark.parametrize("bad", [3, -1, True, "1"])
def test_unknown_complexity_is_refused(bad: object) -> None:
    with pytest.raises(ConfigError, match=r"is not one of 0 \(lite\), 1 \(full\), 2 \(heavy\)"):
        check_model_available(bad)  # type: ignore[arg-type]


def test_missing_mediapipe_is_a_config_error_with_the_install_hint(
        monkeypatch: pytest.MonkeyPatch) -> None:
    real = importlib.util.find_spec
    monkeypatch.setattr(pose_estimator.importlib.util, "find_spec",
                        lambda name, *a: None if name == "mediapipe" else real(name, *a))
    with pytest.raises(ConfigError, match=r"MediaPipe is not installed; install the capture "
                                          r"extra: pip install 'xcontrol\[capture\]'"):
        check_model_available(1)


@pytest.mark.parametrize("kwargs", [{"min_detection_confidence": 1.5},
                                    {"min_tracking_confidence": -0.1}])
def test_thresholds_outside_0_1_are_refused(kwargs: dict[str, float]) -> None:
    name = next(iter(kwargs))
    with pytest.raises(ConfigError, match=rf"{name} must be in \[0, 1\]"):
        PoseEstimator(1, **kwargs)


# -- the astronaut ---------------------------------------------------------------------------


def test_limb_lengths_are_plausible(estimate: PoseEstimate) -> None:
    kp = estimate.keypoints
    assert kp.shape == (14, 3) and np.isfinite(kp).all()
    for side in ("l", "r"):
        assert 0.20 <= _length(kp, f"{side}_shoulder", f"{side}_elbow") <= 0.40
        assert 0.15 <= _length(kp, f"{side}_elbow", f"{side}_wrist") <= 0.35
    assert 0.25 <= _length(kp, "l_shoulder", "r_shoulder") <= 0.50
    assert 0.15 <= _length(kp, "l_hip", "r_hip") <= 0.35
    assert 0.35 <= _length(kp, "pelvis", "neck") <= 0.70


def test_world_frame_is_z_up_with_the_pelvis_at_the_origin(estimate: PoseEstimate) -> None:
    kp = estimate.keypoints
    np.testing.assert_allclose(kp[K["pelvis"]], 0.0, atol=0.02)    # MediaPipe's hip centre
    assert kp[K["neck"], 2] > 0.35                                 # upright: neck above
    for side in ("l", "r"):
        assert kp[K[f"{side}_shoulder"], 2] > kp[K[f"{side}_elbow"], 2]
        assert kp[K[f"{side}_elbow"], 2] > kp[K[f"{side}_wrist"], 2]  # arms hang, hands low


def test_handedness_matches_a_person_facing_the_camera(estimate: PoseEstimate) -> None:
    kp, img = estimate.keypoints, estimate.image_landmarks
    # Her left shoulder (MediaPipe landmark 11) is on the image's right.
    assert img[11, 0] > 0.5 > img[12, 0]
    # In the z-up world frame (x towards the camera, y image right) her left is at +y...
    for part in ("shoulder", "elbow", "hip"):
        assert kp[K[f"l_{part}"], 1] > 0.05 > -0.05 > kp[K[f"r_{part}"], 1]
    # ...and she faces +x: both hands hold the helmet in front of her chest.
    for side in ("l", "r"):
        assert kp[K[f"{side}_wrist"], 0] > kp[K[f"{side}_shoulder"], 0] + 0.05


def test_confidence_reflects_what_is_in_view(estimate: PoseEstimate) -> None:
    conf = estimate.confidence
    assert conf.shape == (14,) and ((conf >= 0.0) & (conf <= 1.0)).all()
    assert conf[K["l_shoulder"]] > 0.9 and conf[K["r_shoulder"]] > 0.9
    # The legs are out of the picture.
    for k in ("l_knee", "r_knee", "l_ankle", "r_ankle"):
        assert conf[K[k]] < 0.2
    np.testing.assert_allclose(conf[K["neck"]], min(estimate.visibility[11],
                                                    estimate.visibility[12]))


def test_mirror_on_a_flipped_image_labels_the_same_arms(astronaut: np.ndarray,
                                                        estimate: PoseEstimate) -> None:
    # A selfie view (horizontally flipped frame) with mirror=True must give the operator's own
    # left and right, as the unflipped frame does without mirroring.
    with PoseEstimator(1, static_image_mode=True, mirror=True) as est:
        flipped = est.estimate(np.ascontiguousarray(astronaut[:, ::-1]))
    assert flipped is not None
    a, b = estimate.keypoints, flipped.keypoints
    for part in ("shoulder", "elbow", "wrist"):
        for side, other in (("l", "r"), ("r", "l")):
            same = np.linalg.norm(b[K[f"{side}_{part}"]] - a[K[f"{side}_{part}"]])
            swapped = np.linalg.norm(b[K[f"{side}_{part}"]] - a[K[f"{other}_{part}"]])
            assert same < 0.5 * swapped
    for part in ("shoulder", "elbow"):
        for side in ("l", "r"):
            assert np.linalg.norm(b[K[f"{side}_{part}"]] - a[K[f"{side}_{part}"]]) < 0.07


def test_nobody_in_a_blank_image() -> None:
    with PoseEstimator(1, static_image_mode=True) as est:
        assert est.estimate(np.full((256, 256, 3), 128, dtype=np.uint8)) is None


def test_bad_images_and_use_after_close_are_rejected(astronaut: np.ndarray) -> None:
    est = PoseEstimator(1)
    with pytest.raises(ValueError, match=r"image of shape \(8, 8\) and dtype uint8"):
        est.estimate(np.zeros((8, 8), dtype=np.uint8))
    with pytest.raises(ValueError, match="dtype float64, expected"):
        est.estimate(astronaut.astype(np.float64))
    est.close()
    est.close()                                                     # idempotent
    with pytest.raises(ValueError, match="after close"):
        est.estimate(astronaut)


def test_estimate_arrays_are_read_only(estimate: PoseEstimate) -> None:
    for arr in (estimate.keypoints, estimate.confidence, estimate.world_landmarks,
                estimate.image_landmarks, estimate.visibility):
        assert not arr.flags.writeable
    assert estimate.world_landmarks.shape == (33, 3) == estimate.image_landmarks.shape
