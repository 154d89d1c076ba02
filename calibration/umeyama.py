"""Rigid (or similarity) alignment of point correspondences: Kabsch / Umeyama.

:func:`umeyama` finds ``R, t`` (and optionally a uniform ``scale``) minimising
``sum |dst_i - (scale R src_i + t)|²`` (S. Umeyama, "Least-squares estimation of transformation
parameters between two point patterns", IEEE TPAMI 13(4), 1991), with the reflection fix that
keeps ``det R = +1``, and reports the residuals. Degenerate point sets (fewer than 3 pairs,
non-finite values, all points on one line or one point) leave the rotation undetermined and are
refused with a :class:`~xcontrol.errors.CalibrationError` saying why.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from xcontrol.errors import CalibrationError

#: Smallest ratio of the second to the first singular value of a centred point set; below it the
#: points are (numerically) on a line and the rotation about that line is undetermined.
COLLINEAR_RATIO = 1e-6
#: Smallest spread of a point set [m]; below it the points coincide.
MIN_SPREAD_M = 1e-9


@dataclass(frozen=True)
class Fit:
    """The result of :func:`umeyama`.

    Attributes:
        rotation: ``R``, shape ``(3, 3)``, det +1.
        translation: ``t``, shape ``(3,)`` [m].
        scale: Uniform scale (1 unless fitted).
        residuals: ``|dst_i - (scale R src_i + t)|`` per pair, shape ``(N,)`` [m].
        rms_m: Root mean square of the residuals [m].
        max_m: Largest residual [m].
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    residuals: np.ndarray
    rms_m: float
    max_m: float

    @property
    def n_points(self) -> int:
        """Number of point pairs."""
        return int(self.residuals.shape[0])


def _points(name: str, a: np.ndarray) -> np.ndarray:
    try:
        p = np.array(a, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise CalibrationError(f"{name} points are not numbers: {e}") from e
    if p.ndim != 2 or p.shape[1] != 3:
        raise CalibrationError(f"{name} points must have shape (N, 3) [m], got {p.shape}")
    bad = ~np.isfinite(p).all(axis=1)
    if bad.any():
        raise CalibrationError(f"{name} points have non-finite values (NaN/inf) in row(s) "
                               f"{np.flatnonzero(bad).tolist()}")
    return p


def check_spread(name: str, points: np.ndarray) -> np.ndarray:
    """Refuse a point set that cannot fix a rotation; returns its singular values.

    Args:
        name: Which set (for the message), e.g. ``"from"``.
        points: Shape ``(N, 3)`` [m].

    Returns:
        Singular values of the centred points, descending, shape ``(3,)`` (or fewer).
    """
    c = points - points.mean(axis=0)
    s = np.linalg.svd(c, compute_uv=False)
    if s[0] < MIN_SPREAD_M:
        raise CalibrationError(f"the {name} points all coincide (spread {s[0]:.3g} m): they "
                               "cannot fix a transform; measure at least 3 distinct points")
    if s.shape[0] < 2 or s[1] < COLLINEAR_RATIO * s[0]:
        second = float(s[1]) if s.shape[0] > 1 else 0.0
        raise CalibrationError(
            f"the {name} points are collinear (second singular value {second:.3g} < "
            f"{COLLINEAR_RATIO} x first {s[0]:.3g}): the rotation about their line is "
            "undetermined; add points off that line")
    return s


def umeyama(src: np.ndarray, dst: np.ndarray, *, with_scale: bool = False) -> Fit:
    """The transform taking ``src`` points onto ``dst`` points in the least-squares sense.

    Args:
        src: Points in the "from" frame, shape ``(N, 3)`` [m], N >= 3.
        dst: The same points measured in the "to" frame, shape ``(N, 3)`` [m].
        with_scale: Also fit a uniform scale (Umeyama); otherwise rigid (Kabsch).

    Returns:
        The :class:`Fit` with ``dst ≈ scale * src @ R.T + t``.

    Raises:
        CalibrationError: Fewer than 3 pairs, mismatched shapes, non-finite values, or a
            degenerate (coincident or collinear) point set.
    """
    src = _points("from", src)
    dst = _points("to", dst)
    if src.shape != dst.shape:
        raise CalibrationError(f"from and to point sets differ in size: {src.shape[0]} vs "
                               f"{dst.shape[0]} pairs")
    n = src.shape[0]
    if n < 3:
        raise CalibrationError(f"need at least 3 point pairs (not on one line) to fix a "
                               f"transform, got {n}")
    check_spread("from", src)
    check_spread("to", dst)
    mu_s = src.mean(axis=0)
    mu_d = dst.mean(axis=0)
    sc = src - mu_s
    dc = dst - mu_d
    cov = dc.T @ sc / n
    u, d, vt = np.linalg.svd(cov)
    fix = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0.0:
        fix[2] = -1.0
    rot = u @ np.diag(fix) @ vt
    if with_scale:
        var_s = float((sc ** 2).sum() / n)
        scale = float((d * fix).sum() / var_s)
        if not scale > 0.0:
            raise CalibrationError(f"fitted scale {scale} is not positive: the point sets do not "
                                   "correspond")
    else:
        scale = 1.0
    t = mu_d - scale * rot @ mu_s
    res = np.linalg.norm(dst - (scale * src @ rot.T + t), axis=1)
    for a in (rot, t, res):
        a.setflags(write=False)
    return Fit(rotation=rot, translation=t, scale=scale, residuals=res,
               rms_m=float(np.sqrt(np.mean(res ** 2))), max_m=float(res.max()))
