"""Calibration files: an alignment between two named frames, with its provenance, as YAML.

A file written by ``xcontrol calibrate`` (:func:`save_calibration`) looks like::

    format: xcontrol-calibration/1
    from_frame: camera
    to_frame: world
    date: '2025-06-01T12:00:00+00:00'     # when it was computed (UTC, ISO 8601)
    with_scale: false
    transform:
      rotation: [[...], [...], [...]]      # R, p_to = scale * R p_from + t
      translation: [x, y, z]               # t [m]
      scale: 1.0
    residual: {rms_m: 0.0012, max_m: 0.0021, n_points: 8}
    points:                                # the correspondences it was computed from [m]
      from: [[x, y, z], ...]
      to: [[x, y, z], ...]
    note: ''

:func:`load_calibration` validates every field (a rotation, finite values, matching point
counts) and recomputes the residual from the stored points, so a hand-edited transform that no
longer fits its points is refused. Saving never overwrites an existing file unless asked.
:func:`load_point_pairs` reads correspondences from YAML or CSV for the CLI.
"""

from __future__ import annotations

import csv
import datetime as _dt
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from xcontrol.calibration.umeyama import umeyama

from xcontrol.errors import CalibrationError
from xcontrol.schema import safe_load

#: The ``format`` value of calibration files this module reads and writes.
FORMAT = "xcontrol-calibration/1"
_KEYS = {"format", "from_frame", "to_frame", "date", "with_scale", "transform", "residual",
         "points", "note"}
#: Allowed disagreement between the stored and the recomputed residual [m].
_RESIDUAL_TOL_M = 1e-6


@dataclass(frozen=True)
class Calibration:
    """An alignment ``p_to = scale * rotation @ p_from + translation`` and its provenance.

    Attributes:
        from_frame: Frame of ``points_from`` (e.g. ``camera``).
        to_frame: Frame of ``points_to`` (e.g. ``world``).
        rotation: Shape ``(3, 3)``, det +1.
        translation: Shape ``(3,)`` [m].
        scale: Uniform scale (1 for a rigid alignment).
        with_scale: Whether the scale was fitted.
        rms_m: RMS residual over the points [m].
        max_m: Largest residual [m].
        points_from: Shape ``(N, 3)`` [m].
        points_to: Shape ``(N, 3)`` [m].
        date: When it was computed, ISO 8601 (UTC).
        note: Free text (who measured, how).
    """

    from_frame: str
    to_frame: str
    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    with_scale: bool
    rms_m: float
    max_m: float
    points_from: np.ndarray
    points_to: np.ndarray
    date: str
    note: str = ""

    @property
    def n_points(self) -> int:
        """Number of point pairs."""
        return int(self.points_from.shape[0])


def calibrate(points_from: np.ndarray, points_to: np.ndarray, from_frame: str, to_frame: str,
              *, with_scale: bool = False, note: str = "",
              date: str | None = None) -> Calibration:
    """Fit the alignment from correspondences (see :func:`~xcontrol.calibration.umeyama.umeyama`).

    Args:
        points_from: Points in ``from_frame``, shape ``(N, 3)`` [m].
        points_to: The same points in ``to_frame``, shape ``(N, 3)`` [m].
        from_frame: Source frame name.
        to_frame: Target frame name.
        with_scale: Also fit a uniform scale.
        note: Free text stored with it.
        date: ISO 8601 timestamp (default: now, UTC).

    Returns:
        The calibration.
    """
    _frame(from_frame, "from_frame")
    _frame(to_frame, "to_frame")
    if from_frame == to_frame:
        raise CalibrationError(f"from and to frames must differ, got {from_frame!r} twice")
    fit = umeyama(points_from, points_to, with_scale=with_scale)
    pf = np.array(points_from, dtype=np.float64)
    pt = np.array(points_to, dtype=np.float64)
    for a in (pf, pt):
        a.setflags(write=False)
    return Calibration(
        from_frame=from_frame, to_frame=to_frame, rotation=fit.rotation,
        translation=fit.translation, scale=fit.scale, with_scale=with_scale, rms_m=fit.rms_m,
        max_m=fit.max_m, points_from=pf, points_to=pt,
        date=date or _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        note=note)


def save_calibration(cal: Calibration, path: str | Path, *, overwrite: bool = False) -> Path:
    """Write ``cal`` as YAML.

    Args:
        cal: The calibration.
        path: Destination file.
        overwrite: Replace an existing file (otherwise an existing file is an error).

    Returns:
        The path written.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise CalibrationError(f"{path} already exists; refusing to overwrite it (use --force / "
                               "overwrite=True to replace it)")
    doc = {
        "format": FORMAT,
        "from_frame": cal.from_frame,
        "to_frame": cal.to_frame,
        "date": cal.date,
        "with_scale": bool(cal.with_scale),
        "transform": {"rotation": cal.rotation.tolist(), "translation": cal.translation.tolist(),
                      "scale": float(cal.scale)},
        "residual": {"rms_m": float(cal.rms_m), "max_m": float(cal.max_m),
                     "n_points": cal.n_points},
        "points": {"from": cal.points_from.tolist(), "to": cal.points_to.tolist()},
        "note": cal.note,
    }
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("w" if overwrite else "x", encoding="utf-8") as f:
            yaml.safe_dump(doc, f, sort_keys=False, default_flow_style=None)
    except FileExistsError as e:
        raise CalibrationError(f"{path} already exists; refusing to overwrite it") from e
    except OSError as e:
        raise CalibrationError(f"cannot write calibration {path}: {e}") from e
    return path


def load_calibration(path: str | Path) -> Calibration:
    """Read and validate a calibration file (see the module docstring for the layout)."""
    path = Path(path)
    try:
        doc = safe_load(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise CalibrationError(f"cannot read calibration {path}: {e}") from e
    except yaml.YAMLError as e:
        raise CalibrationError(f"{path}: not valid YAML: {e}") from e
    where = str(path)
    if not isinstance(doc, dict):
        raise CalibrationError(f"{where}: expected a mapping at the top level")
    unknown = sorted(set(doc) - _KEYS)
    missing = sorted(_KEYS - set(doc) - {"note"})
    if unknown or missing:
        raise CalibrationError(f"{where}: unknown key(s) {unknown}, missing key(s) {missing}; "
                               f"expected {sorted(_KEYS)}")
    if doc["format"] != FORMAT:
        raise CalibrationError(f"{where}: format is {doc['format']!r}, expected {FORMAT!r}")
    from_frame = _frame(doc["from_frame"], f"{where}: from_frame")
    to_frame = _frame(doc["to_frame"], f"{where}: to_frame")
    date = doc["date"]
    if isinstance(date, (_dt.date, _dt.datetime)):
        date = date.isoformat()
    if not isinstance(date, str) or not date:
        raise CalibrationError(f"{where}: date must be an ISO 8601 string, got {date!r}")
    with_scale = doc["with_scale"]
    if not isinstance(with_scale, bool):
        raise CalibrationError(f"{where}: with_scale must be true or false, got {with_scale!r}")
    tf = _mapping(doc["transform"], f"{where}: transform", {"rotation", "translation", "scale"})
    rot = _array(tf["rotation"], (3, 3), f"{where}: transform.rotation")
    err = float(np.abs(rot.T @ rot - np.eye(3)).max())
    if err > 1e-6 or np.linalg.det(rot) <= 0.0:
        raise CalibrationError(f"{where}: transform.rotation is not a rotation "
                               f"(|R^T R - I| = {err:.2e}, det {np.linalg.det(rot):.6f})")
    trans = _array(tf["translation"], (3,), f"{where}: transform.translation")
    scale = _number(tf["scale"], f"{where}: transform.scale")
    if not scale > 0.0:
        raise CalibrationError(f"{where}: transform.scale must be > 0, got {scale}")
    if not with_scale and scale != 1.0:
        raise CalibrationError(f"{where}: transform.scale is {scale} but with_scale is false")
    res = _mapping(doc["residual"], f"{where}: residual", {"rms_m", "max_m", "n_points"})
    rms = _number(res["rms_m"], f"{where}: residual.rms_m")
    mx = _number(res["max_m"], f"{where}: residual.max_m")
    pts = _mapping(doc["points"], f"{where}: points", {"from", "to"})
    pf = _array(pts["from"], (-1, 3), f"{where}: points.from")
    pt = _array(pts["to"], (-1, 3), f"{where}: points.to")
    if pf.shape != pt.shape or pf.shape[0] != res["n_points"]:
        raise CalibrationError(f"{where}: points.from has {pf.shape[0]} rows, points.to "
                               f"{pt.shape[0]}, residual.n_points says {res['n_points']}")
    r = np.linalg.norm(pt - (scale * pf @ rot.T + trans), axis=1)
    rms_now = float(np.sqrt(np.mean(r ** 2))) if r.size else 0.0
    if abs(rms_now - rms) > _RESIDUAL_TOL_M + 1e-3 * rms:
        raise CalibrationError(f"{where}: the stored transform does not fit the stored points "
                               f"(residual rms {rms_now:.6g} m, file says {rms:.6g} m); was the "
                               "file edited? Re-run xcontrol calibrate")
    note = doc.get("note", "")
    if note is None:
        note = ""
    if not isinstance(note, str):
        raise CalibrationError(f"{where}: note must be a string, got {note!r}")
    for a in (rot, trans, pf, pt):
        a.setflags(write=False)
    return Calibration(from_frame=from_frame, to_frame=to_frame, rotation=rot,
                       translation=trans, scale=scale, with_scale=with_scale, rms_m=rms,
                       max_m=mx, points_from=pf, points_to=pt, date=date, note=note)


def load_point_pairs(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read point correspondences for ``xcontrol calibrate``.

    Accepted layouts:

    * YAML ``{from: [[x, y, z], ...], to: [[x, y, z], ...]}`` or
      ``{pairs: [{from: [x, y, z], to: [x, y, z]}, ...]}``;
    * CSV with the header ``from_x,from_y,from_z,to_x,to_y,to_z`` (one pair per row).

    Args:
        path: The file (``.yaml``/``.yml`` or ``.csv``).

    Returns:
        ``(points_from, points_to)``, each shape ``(N, 3)`` [m].
    """
    path = Path(path)
    suffix = path.suffix.lower()
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise CalibrationError(f"cannot read points file {path}: {e}") from e
    if suffix == ".csv":
        rows = list(csv.DictReader(text.splitlines()))
        cols = ["from_x", "from_y", "from_z", "to_x", "to_y", "to_z"]
        if not rows or any(c not in rows[0] for c in cols):
            raise CalibrationError(f"{path}: a CSV points file needs the header "
                                   f"{','.join(cols)} and at least one row")
        data = np.empty((len(rows), 6))
        for i, row in enumerate(rows):
            for j, c in enumerate(cols):
                try:
                    data[i, j] = float(row[c])
                except (TypeError, ValueError) as e:
                    raise CalibrationError(f"{path}: row {i + 2}, column {c}: not a number "
                                           f"({row[c]!r})") from e
        return data[:, :3], data[:, 3:]
    if suffix not in (".yaml", ".yml"):
        raise CalibrationError(f"{path}: points file must be .yaml, .yml or .csv")
    try:
        doc = safe_load(text)
    except yaml.YAMLError as e:
        raise CalibrationError(f"{path}: not valid YAML: {e}") from e
    if isinstance(doc, dict) and set(doc) == {"pairs"}:
        pairs = doc["pairs"]
        if not isinstance(pairs, list) or not all(isinstance(p, dict) and set(p) == {"from", "to"}
                                                  for p in pairs):
            raise CalibrationError(f"{path}: 'pairs' must be a list of {{from: [x, y, z], "
                                   "to: [x, y, z]}")
        pf = _array([p["from"] for p in pairs], (-1, 3), f"{path}: pairs[].from")
        pt = _array([p["to"] for p in pairs], (-1, 3), f"{path}: pairs[].to")
        return pf, pt
    if isinstance(doc, dict) and set(doc) == {"from", "to"}:
        return (_array(doc["from"], (-1, 3), f"{path}: from"),
                _array(doc["to"], (-1, 3), f"{path}: to"))
    raise CalibrationError(f"{path}: expected the keys 'from' and 'to' (lists of [x, y, z]) or "
                           f"'pairs', got {sorted(doc) if isinstance(doc, dict) else type(doc)}")


# ---------------------------------------------------------------------- helpers
def _frame(name: Any, where: str) -> str:
    if not isinstance(name, str) or not name or any(c.isspace() for c in name):
        raise CalibrationError(f"{where} must be a frame name without spaces (e.g. 'world'), "
                               f"got {name!r}")
    return name


def _mapping(value: Any, where: str, keys: set[str]) -> dict[str, Any]:
    if not isinstance(value, dict) or set(value) != keys:
        got = sorted(value) if isinstance(value, dict) else type(value).__name__
        raise CalibrationError(f"{where} must be a mapping with keys {sorted(keys)}, got {got}")
    return value


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise CalibrationError(f"{where} must be a finite number, got {value!r}")
    return float(value)


def _array(value: Any, shape: tuple[int, ...], where: str) -> np.ndarray:
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise CalibrationError(f"{where} must be numbers of shape {shape}: {e}") from e
    ok = a.ndim == len(shape) and all(s == -1 or s == d
                                      for s, d in zip(shape, a.shape, strict=False))
    if not ok:
        want = str(shape).replace("-1", "N")
        raise CalibrationError(f"{where} must have shape {want}, got {a.shape}")
    if not np.isfinite(a).all():
        raise CalibrationError(f"{where} has non-finite values")
    return a
