"""Kabsch/Umeyama fitting, calibration files and ``xcontrol calibrate``."""

from __future__ import annotations

import math

import numpy as np
import pytest
import yaml
from xcontrol.calibration.store import (
    calibrate,
    load_calibration,
    load_point_pairs,
    save_calibration,
)
from xcontrol.calibration.umeyama import umeyama

from xcontrol.cli import main
from xcontrol.control.alignment import Transform
from xcontrol.errors import CalibrationError

TRUE = Transform.from_rpy((0.4, -0.3, 2.0), (0.8, -1.2, 0.35))


def noisy_pairs(n: int, sigma: float, seed: int = 0, T: Transform = TRUE):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-0.5, 0.5, (n, 3))                       # a 1 m cube of markers
    dst = T.apply(src) + rng.normal(0.0, sigma, (n, 3))
    return src, dst


def test_exact_points_are_recovered_exactly() -> None:
    src, dst = noisy_pairs(6, 0.0)
    fit = umeyama(src, dst)
    assert Transform(fit.rotation, fit.translation).is_close(TRUE, atol=1e-12)
    assert fit.rms_m < 1e-12 and fit.max_m < 1e-12 and fit.n_points == 6


@pytest.mark.parametrize("seed", range(5))
def test_noisy_points_are_recovered_within_the_noise(seed) -> None:
    sigma = 0.002                                               # 2 mm per axis
    src, dst = noisy_pairs(40, sigma, seed)
    fit = umeyama(src, dst)
    T = Transform(fit.rotation, fit.translation)
    # Residual RMS is the 3-D noise (sqrt(3) sigma) less the 6 fitted degrees of freedom.
    expected_rms = sigma * math.sqrt(3.0 * (40 - 2) / 40)
    assert fit.rms_m == pytest.approx(expected_rms, rel=0.25)
    # The transform error is below the noise level over the marker volume.
    pts = np.random.default_rng(99).uniform(-0.5, 0.5, (200, 3))
    err = np.linalg.norm(T.apply(pts) - TRUE.apply(pts), axis=1)
    assert err.max() < sigma
    assert T.inverse().compose(TRUE).rotation_angle < sigma / 0.5


def test_scale_is_recovered_with_umeyama() -> None:
    T = Transform(TRUE.R, TRUE.t, scale=1.7)
    src, dst = noisy_pairs(30, 0.001, T=T)
    fit = umeyama(src, dst, with_scale=True)
    assert fit.scale == pytest.approx(1.7, rel=0.005)
    rigid = umeyama(src, dst)
    assert rigid.scale == 1.0 and rigid.rms_m > 10 * fit.rms_m


def test_reflection_is_never_returned() -> None:
    # Points mirrored through a plane: the best proper rotation, never det = -1.
    src, _ = noisy_pairs(10, 0.0)
    dst = src * np.array([1.0, 1.0, -1.0])
    fit = umeyama(src, dst)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0)
    assert fit.rms_m > 0.01


@pytest.mark.parametrize("src, dst, message", [
    (np.zeros((2, 3)), np.zeros((2, 3)), "need at least 3 point pairs (not on one line) to fix a "
                                         "transform, got 2"),
    ([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], [[0, 0, 0], [0, 1, 0], [0, 2, 0], [0, 3, 0]],
     "the from points are collinear"),
    ([[0, 0, 0], [1, 1, 1], [2, 2, 2]], [[0, 0, 0], [1, 0, 0], [0, 1, 0]],
     "the from points are collinear"),
    ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, 0], [1, 0, 0], [2, 0, 0]],
     "the to points are collinear"),
    (np.ones((4, 3)), np.ones((4, 3)), "the from points all coincide"),
    ([[0, 0, 0], [1, 0, 0], [0, np.nan, 0]], np.eye(3), "non-finite values (NaN/inf) in "
                                                         "row(s) [2]"),
    ([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 0, np.inf], [1, 0, 0], [0, 1, 0]],
     "to points have non-finite values"),
    (np.eye(3), np.eye(4)[:, :3], "differ in size: 3 vs 4 pairs"),
    (np.zeros((3, 2)), np.zeros((3, 2)), "must have shape (N, 3) [m], got (3, 2)"),
])
def test_degenerate_point_sets_are_refused(src, dst, message) -> None:
    with pytest.raises(CalibrationError) as e:
        umeyama(np.asarray(src, dtype=float), np.asarray(dst, dtype=float))
    assert message in str(e.value)


def test_store_roundtrip_with_provenance(tmp_path) -> None:
    src, dst = noisy_pairs(12, 0.001)
    cal = calibrate(src, dst, "camera", "world", note="4 markers, 3 poses")
    path = save_calibration(cal, tmp_path / "sub" / "cam.yaml")
    doc = yaml.safe_load(path.read_text())
    assert doc["format"] == "xcontrol-calibration/1" and doc["from_frame"] == "camera"
    assert doc["residual"]["n_points"] == 12 and len(doc["points"]["from"]) == 12
    assert doc["date"].endswith("+00:00")
    back = load_calibration(path)
    np.testing.assert_allclose(back.rotation, cal.rotation, atol=1e-15)
    np.testing.assert_allclose(back.translation, cal.translation, atol=1e-15)
    assert back.rms_m == cal.rms_m and back.note == "4 markers, 3 poses"
    np.testing.assert_array_equal(back.points_to, dst)


def test_store_never_overwrites_unless_asked(tmp_path) -> None:
    src, dst = noisy_pairs(5, 0.0)
    cal = calibrate(src, dst, "camera", "world")
    path = save_calibration(cal, tmp_path / "c.yaml")
    original = path.read_text()
    cal2 = calibrate(src, dst, "camera", "world", note="second")
    with pytest.raises(CalibrationError, match="already exists; refusing to overwrite"):
        save_calibration(cal2, path)
    assert path.read_text() == original
    save_calibration(cal2, path, overwrite=True)
    assert load_calibration(path).note == "second"


def _edit(path, change) -> None:
    doc = yaml.safe_load(path.read_text())
    change(doc)
    path.write_text(yaml.safe_dump(doc))


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(extra=1), r"unknown key\(s\) \['extra'\]"),
    (lambda d: d.pop("date"), r"missing key\(s\) \['date'\]"),
    (lambda d: d.update(format="v0"), "format is 'v0'"),
    (lambda d: d["transform"].update(rotation=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]),
     "transform.rotation is not a rotation"),
    (lambda d: d["transform"]["translation"].__setitem__(0, 5.0),
     "the stored transform does not fit the stored points"),
    (lambda d: d["transform"].update(scale=2.0), "scale is 2.0 but with_scale is false"),
    (lambda d: d["points"]["to"].pop(), "points.from has 6 rows, points.to 5"),
    (lambda d: d.update(from_frame="my camera"), "from_frame must be a frame name"),
    (lambda d: d["transform"].update(translation=[0, 0]), r"must have shape \(3,\)"),
    (lambda d: d["residual"].update(rms_m="small"), "rms_m must be a finite number"),
])
def test_load_validates(tmp_path, change, message) -> None:
    src, dst = noisy_pairs(6, 0.001)
    path = save_calibration(calibrate(src, dst, "camera", "world"), tmp_path / "c.yaml")
    _edit(path, change)
    with pytest.raises(CalibrationError, match=message):
        load_calibration(path)


def test_load_point_pairs_formats(tmp_path) -> None:
    src, dst = noisy_pairs(4, 0.0)
    y1 = tmp_path / "a.yaml"
    y1.write_text(yaml.safe_dump({"from": src.tolist(), "to": dst.tolist()}))
    y2 = tmp_path / "b.yml"
    y2.write_text(yaml.safe_dump({"pairs": [{"from": a.tolist(), "to": b.tolist()}
                                            for a, b in zip(src, dst, strict=True)]}))
    c = tmp_path / "c.csv"
    c.write_text("from_x,from_y,from_z,to_x,to_y,to_z\n" + "\n".join(
        ",".join(f"{v:.17g}" for v in np.r_[a, b]) for a, b in zip(src, dst, strict=True)) + "\n")
    for p in (y1, y2, c):
        pf, pt = load_point_pairs(p)
        np.testing.assert_array_equal(pf, src)
        np.testing.assert_array_equal(pt, dst)
    bad = tmp_path / "d.csv"
    bad.write_text("x,y,z\n1,2,3\n")
    with pytest.raises(CalibrationError, match="needs the header"):
        load_point_pairs(bad)
    bad.write_text("from_x,from_y,from_z,to_x,to_y,to_z\n1,2,3,4,five,6\n")
    with pytest.raises(CalibrationError, match="row 2, column to_y: not a number"):
        load_point_pairs(bad)
    txt = tmp_path / "e.txt"
    txt.write_text("1 2 3")
    with pytest.raises(CalibrationError, match=r"must be \.yaml, \.yml or \.csv"):
        load_point_pairs(txt)


def test_cli_calibrate_end_to_end(tmp_path, capsys) -> None:
    src, dst = noisy_pairs(10, 0.0005, T=Transform(TRUE.R, TRUE.t, 1.25))
    pts = tmp_path / "pts.yaml"
    pts.write_text(yaml.safe_dump({"from": src.tolist(), "to": dst.tolist()}))
    out = tmp_path / "cam_world.yaml"
    argv = ["calibrate", "--points", str(pts), "--from", "camera", "--to", "world", "--scale",
            "--out", str(out)]
    assert main(argv) == 0
    text = capsys.readouterr().out
    assert "camera -> world: 10 point pairs, residual rms" in text and "scale 1.24" in text
    cal = load_calibration(out)
    assert cal.with_scale and cal.scale == pytest.approx(1.25, rel=1e-3)
    assert main(argv) == 2                                      # exists: refused
    assert "already exists; refusing to overwrite" in capsys.readouterr().err
    assert main(argv + ["--force"]) == 0
    line = tmp_path / "line.yaml"
    line.write_text(yaml.safe_dump({"from": [[0, 0, 0], [1, 0, 0], [2, 0, 0]],
                                    "to": [[0, 0, 0], [0, 1, 0], [0, 2, 0]]}))
    assert main(["calibrate", "--points", str(line), "--from", "a", "--to", "b", "--out",
                 str(tmp_path / "x.yaml")]) == 2
    assert "collinear" in capsys.readouterr().err
