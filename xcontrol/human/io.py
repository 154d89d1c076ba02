"""Opening a human motion file of any supported kind by its extension.

``.bvh`` is read by :func:`xcontrol.human.bvh.load_bvh`, ``.npy`` as a HumanML3D ``new_joints``
array by :func:`xcontrol.human.humanml3d.load_humanml3d`, and ``.npz`` as an xcontrol recording
by :meth:`xcontrol.human.motion.Motion.load_npz`.
"""

from __future__ import annotations

import inspect
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

from xcontrol.errors import MotionFormatError
from xcontrol.human.bvh import load_bvh
from xcontrol.human.humanml3d import load_humanml3d
from xcontrol.human.motion import Motion

#: Loader per lower-case extension, with a description for error messages.
LOADERS: dict[str, tuple[Callable[..., Motion], str]] = {
    ".bvh": (load_bvh, "BVH motion capture"),
    ".npy": (load_humanml3d, "HumanML3D new_joints array"),
    ".npz": (Motion.load_npz, "xcontrol recording"),
}


def supported_extensions() -> str:
    """The supported extensions and what they hold, for messages and ``--help``."""
    return ", ".join(f"{ext} ({what})" for ext, (_, what) in LOADERS.items())


def load_motion(path: str | os.PathLike[str], **opts: Any) -> Motion:
    """Read a motion file, choosing the reader by the file's extension.

    Args:
        path: The file.
        **opts: Keyword options for the reader (e.g. ``scale=0.01`` for a BVH file, ``fps``
            for a HumanML3D array).

    Returns:
        The motion.

    Raises:
        MotionFormatError: If the file is missing, its extension is not supported (listing the
            supported ones), an option does not apply to that reader, or the reader fails.
    """
    p = Path(path)
    ext = p.suffix.lower()
    if ext not in LOADERS:
        raise MotionFormatError(
            f"{p}: unsupported motion file extension {ext or '(none)'!r}; supported: "
            f"{supported_extensions()}")
    if p.is_dir():
        raise MotionFormatError(f"{p}: is a folder, expected a {ext} file")
    if not p.is_file():
        raise MotionFormatError(f"{p}: no such file")
    loader, what = LOADERS[ext]
    sig = inspect.signature(loader)
    try:
        sig.bind(p, **opts)
    except TypeError as e:
        valid = [n for n, prm in sig.parameters.items() if prm.kind is prm.KEYWORD_ONLY]
        raise MotionFormatError(
            f"{p}: bad options {sorted(opts)} for a {what} file; valid options: {valid}"
        ) from e
    return loader(p, **opts)
