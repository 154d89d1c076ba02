"""A recorded or generated human motion: named keypoints over time, in world z-up metres.

:class:`Motion` is what every human motion reader (BVH, HumanML3D, MediaPipe landmarks) and the
synthetic generator produce, and what xcontrol's own recordings store (``.npz``, see
:meth:`Motion.save_npz`). Keypoints use the names and order of
:data:`xcontrol.representation.skeleton.KEYPOINTS`; world coordinates are metres, z up,
right-handed, and ``l_*`` is the subject's own left.
"""

from __future__ import annotations

import logging
import math
import os
import tempfile
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import cast

import numpy as np

from xcontrol.errors import MotionFormatError
from xcontrol.representation.skeleton import (
    KEYPOINT_INDEX,
    KEYPOINTS,
    SEGMENTS,
    segment_keypoints,
)

logger = logging.getLogger(__name__)

#: Format tag and version written into every ``.npz`` recording.
NPZ_FORMAT = "xcontrol.motion"
NPZ_VERSION = 1
_NPZ_KEYS = ("format", "version", "keypoints", "names", "fps", "source", "timestamps")


def _readonly(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Motion:
    """Keypoint trajectories of one subject.

    Attributes:
        keypoints: World positions [m], shape (T, K, 3), float64, z up, read-only. NaN marks a
            keypoint that was not observed in a frame; infinities are rejected.
        names: The K keypoint names, a subset of ``KEYPOINTS`` in ``KEYPOINTS`` order.
        fps: Nominal frame rate [1/s], finite and > 0.
        source: Where the motion comes from (file path or generator description).
        timestamps: Frame times [s], shape (T,), strictly increasing, read-only; ``i / fps``
            when not given.

    Raises:
        MotionFormatError: On a bad shape, fps, name or timestamp; the message names ``source``.
    """

    keypoints: np.ndarray
    names: tuple[str, ...]
    fps: float
    source: str
    timestamps: np.ndarray | None = field(default=None)

    def __post_init__(self) -> None:
        src = self.source
        try:
            kp = np.array(self.keypoints, dtype=np.float64, copy=True)
        except (TypeError, ValueError) as e:
            raise MotionFormatError(f"{src}: keypoints are not numeric: {e}") from e
        names = tuple(self.names)
        if kp.ndim != 3 or kp.shape[2] != 3:
            raise MotionFormatError(
                f"{src}: keypoints have shape {kp.shape}, expected (T, K, 3)")
        if kp.shape[0] < 1:
            raise MotionFormatError(f"{src}: motion has no frames (shape {kp.shape})")
        unknown = [n for n in names if n not in KEYPOINT_INDEX]
        if unknown:
            raise MotionFormatError(
                f"{src}: unknown keypoint names {unknown}; valid names: {list(KEYPOINTS)}")
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise MotionFormatError(f"{src}: duplicate keypoint names {dup}")
        order = [KEYPOINT_INDEX[n] for n in names]
        if order != sorted(order):
            expected = tuple(k for k in KEYPOINTS if k in names)
            raise MotionFormatError(
                f"{src}: keypoint names {list(names)} are not in KEYPOINTS order; "
                f"expected {list(expected)}")
        if kp.shape[1] != len(names):
            raise MotionFormatError(
                f"{src}: keypoints have {kp.shape[1]} keypoints (shape {kp.shape}) but "
                f"{len(names)} names {list(names)}")
        if np.isinf(kp).any():
            raise MotionFormatError(f"{src}: keypoints contain infinite values")
        try:
            fps = float(self.fps)
        except (TypeError, ValueError) as e:
            raise MotionFormatError(f"{src}: fps {self.fps!r} is not a number") from e
        if not math.isfinite(fps) or fps <= 0.0:
            raise MotionFormatError(f"{src}: fps {fps} must be finite and > 0")
        t_count = kp.shape[0]
        if self.timestamps is None:
            ts = np.arange(t_count, dtype=np.float64) / fps
        else:
            ts = np.array(self.timestamps, dtype=np.float64, copy=True)
            if ts.shape != (t_count,):
                raise MotionFormatError(
                    f"{src}: timestamps have shape {ts.shape}, expected ({t_count},)")
            if not np.isfinite(ts).all():
                raise MotionFormatError(f"{src}: timestamps contain NaN or infinite values")
            if t_count > 1 and not (np.diff(ts) > 0.0).all():
                bad = int(np.argmin(np.diff(ts) > 0.0))
                raise MotionFormatError(
                    f"{src}: timestamps must be strictly increasing; frame {bad + 1} has "
                    f"t={ts[bad + 1]} after t={ts[bad]}")
        object.__setattr__(self, "keypoints", _readonly(kp))
        object.__setattr__(self, "names", names)
        object.__setattr__(self, "fps", fps)
        object.__setattr__(self, "source", str(src))
        object.__setattr__(self, "timestamps", _readonly(ts))

    # ------------------------------------------------------------------ accessors
    def _times(self) -> np.ndarray:
        # __post_init__ always sets timestamps; the cast only narrows the Optional type.
        return cast(np.ndarray, self.timestamps)

    @property
    def T(self) -> int:  # noqa: N802 - the conventional name for a frame count
        """Number of frames."""
        return int(self.keypoints.shape[0])

    @property
    def frames(self) -> int:
        """Number of frames (same as :attr:`T`)."""
        return self.T

    @property
    def duration_s(self) -> float:
        """Time from the first to the last frame [s] (0 for a single frame)."""
        ts = self._times()
        return float(ts[-1] - ts[0])

    def get(self, name: str) -> np.ndarray:
        """The trajectory of one keypoint.

        Args:
            name: A keypoint name from ``KEYPOINTS``.

        Returns:
            Read-only positions [m], shape (T, 3).

        Raises:
            MotionFormatError: If the motion has no such keypoint.
        """
        if name not in self.names:
            raise MotionFormatError(
                f"{self.source}: no keypoint {name!r}; this motion has {list(self.names)}")
        return self.keypoints[:, self.names.index(name)]

    def canonical(self) -> np.ndarray:
        """All keypoints in ``KEYPOINTS`` order, NaN where missing.

        Returns:
            Positions [m], shape (T, 14, 3), a new writable array.
        """
        out = np.full((self.T, len(KEYPOINTS), 3), np.nan)
        out[:, [KEYPOINT_INDEX[n] for n in self.names]] = self.keypoints
        return out

    def _finite_names(self) -> set[str]:
        ok = np.isfinite(self.keypoints).all(axis=(0, 2))
        return {n for n, good in zip(self.names, ok, strict=True) if good}

    def segments_present(self) -> tuple[str, ...]:
        """Segments whose keypoints are all present and finite in every frame, in SEGMENTS order."""
        finite = self._finite_names()
        return tuple(s for s in SEGMENTS if all(k in finite for k in segment_keypoints(s)))

    def missing_keypoints(self) -> tuple[str, ...]:
        """Keypoints of ``KEYPOINTS`` that are absent or non-finite in at least one frame."""
        finite = self._finite_names()
        return tuple(k for k in KEYPOINTS if k not in finite)

    # ------------------------------------------------------------------ transforms
    def slice(self, start: int, stop: int | None = None) -> Motion:
        """Frames ``start`` to ``stop`` (exclusive), with Python slice semantics for negatives.

        Args:
            start: First frame index.
            stop: One past the last frame index; ``None`` for the end.

        Returns:
            A new motion with the same fps and the original timestamps of those frames.

        Raises:
            MotionFormatError: If the range selects no frame.
        """
        sl = slice(start, stop)
        lo, hi, _ = sl.indices(self.T)
        if hi <= lo:
            raise MotionFormatError(
                f"{self.source}: slice [{start}:{stop}] selects no frame of {self.T}")
        ts = self._times()
        return Motion(self.keypoints[lo:hi], self.names, self.fps,
                      f"{self.source}[{lo}:{hi}]", ts[lo:hi])

    def resample(self, fps: float) -> Motion:
        """Linear interpolation onto a uniform time grid at ``fps``.

        The new frames start at the first timestamp and step by ``1 / fps`` up to the last
        timestamp (inclusive within 1e-9 s). NaN in either neighbouring frame gives NaN.

        Args:
            fps: New frame rate [1/s], finite and > 0.

        Returns:
            The resampled motion.

        Raises:
            MotionFormatError: If ``fps`` is not finite and > 0.
        """
        fps = float(fps)
        if not math.isfinite(fps) or fps <= 0.0:
            raise MotionFormatError(f"{self.source}: resample fps {fps} must be finite and > 0")
        ts = self._times()
        n_new = int(math.floor(self.duration_s * fps + 1e-9)) + 1
        t_new = ts[0] + np.arange(n_new, dtype=np.float64) / fps
        if self.T == 1:
            kp = np.repeat(self.keypoints, n_new, axis=0)
        else:
            hi = np.clip(np.searchsorted(ts, t_new, side="right"), 1, self.T - 1)
            lo = hi - 1
            w = np.clip((t_new - ts[lo]) / (ts[hi] - ts[lo]), 0.0, 1.0)[:, None, None]
            kp = (1.0 - w) * self.keypoints[lo] + w * self.keypoints[hi]
        return Motion(kp, self.names, fps, f"{self.source}@{fps:g}fps", t_new)

    # ------------------------------------------------------------------ npz recordings
    def save_npz(self, path: str | os.PathLike[str], *, overwrite: bool = False) -> Path:
        """Write the motion as an xcontrol ``.npz`` recording, atomically.

        The file holds ``keypoints``, ``names``, ``fps``, ``source``, ``timestamps`` and the
        format tag ``format`` = ``"xcontrol.motion"`` with ``version`` = 1. It is written to a
        temporary file in the same folder and moved into place with ``os.replace`` (or linked
        when ``overwrite`` is false, so an existing file is never replaced).

        Args:
            path: Destination file.
            overwrite: Replace an existing file.

        Returns:
            The path written.

        Raises:
            MotionFormatError: If the file exists and ``overwrite`` is false, or it cannot be
                written.
        """
        path = Path(path)
        if path.exists() and not overwrite:
            raise MotionFormatError(
                f"{path}: file exists; refusing to overwrite it (pass overwrite=True)")
        folder = path.parent if str(path.parent) else Path(".")
        if not folder.is_dir():
            raise MotionFormatError(f"{path}: folder {folder} does not exist")
        fd, tmp_name = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=folder)
        tmp = Path(tmp_name)
        try:
            with os.fdopen(fd, "wb") as f:
                np.savez(f, format=np.array(NPZ_FORMAT), version=np.array(NPZ_VERSION),
                         keypoints=self.keypoints, names=np.array(self.names, dtype=str),
                         fps=np.array(self.fps), source=np.array(self.source),
                         timestamps=self._times())
                f.flush()
                os.fsync(f.fileno())
            if overwrite:
                os.replace(tmp, path)
            else:
                try:
                    os.link(tmp, path)  # fails if path appeared meanwhile: never clobbers
                except FileExistsError as e:
                    raise MotionFormatError(
                        f"{path}: file exists; refusing to overwrite it (pass overwrite=True)"
                    ) from e
                except OSError:  # filesystem without hard links
                    if path.exists():
                        raise MotionFormatError(
                            f"{path}: file exists; refusing to overwrite it "
                            "(pass overwrite=True)") from None
                    os.replace(tmp, path)
        except OSError as e:
            raise MotionFormatError(f"{path}: cannot write recording: {e}") from e
        finally:
            if tmp.exists():
                tmp.unlink()
        logger.debug("wrote %s (%d frames)", path, self.T)
        return path

    @classmethod
    def load_npz(cls, path: str | os.PathLike[str]) -> Motion:
        """Read an xcontrol ``.npz`` recording written by :meth:`save_npz`.

        Args:
            path: The ``.npz`` file.

        Returns:
            The motion; ``source`` is the source stored in the file.

        Raises:
            MotionFormatError: If the file is missing, not an npz archive, lacks a key, has a
                foreign format tag or an unsupported version, or holds invalid arrays.
        """
        path = Path(path)
        if not path.is_file():
            raise MotionFormatError(f"{path}: no such file")
        try:
            with np.load(path, allow_pickle=False) as z:
                missing = [k for k in _NPZ_KEYS if k not in z.files]
                if missing:
                    raise MotionFormatError(
                        f"{path}: not an xcontrol motion recording: missing keys {missing} "
                        f"(found {sorted(z.files)})")
                tag = str(z["format"])
                if tag != NPZ_FORMAT:
                    raise MotionFormatError(
                        f"{path}: format tag {tag!r}, expected {NPZ_FORMAT!r}")
                version = int(z["version"])
                if version != NPZ_VERSION:
                    raise MotionFormatError(
                        f"{path}: recording version {version} is not supported "
                        f"(supported: {NPZ_VERSION})")
                keypoints = z["keypoints"]
                names = tuple(str(n) for n in z["names"].reshape(-1))
                fps = float(z["fps"])
                source = str(z["source"])
                timestamps = z["timestamps"]
        except (OSError, ValueError, zipfile.BadZipFile) as e:
            raise MotionFormatError(f"{path}: cannot read recording: {e}") from e
        try:
            return cls(keypoints, names, fps, source, timestamps)
        except MotionFormatError as e:
            raise MotionFormatError(f"{path}: invalid recording: {e}") from e
