"""The one root exception type of xcontrol and its narrow subclasses.

Every error a user can cause (a bad file, field, message or argument) is raised as a subclass of
:class:`XControlError` whose message names the file, field or message and what is wrong with it,
with the valid range or options where there are any. The CLI turns these into a one-line error
and a non-zero exit status, never a bare traceback.
"""

from __future__ import annotations

from typing import Any


class XControlError(Exception):
    """Root of every error xcontrol raises on purpose."""


class ConfigError(XControlError):
    """A configuration file or field is missing, malformed or out of range."""


class RobotModelError(XControlError):
    """A robot profile or URDF is inconsistent (unknown robot, link, joint, limit)."""


class MotionFormatError(XControlError):
    """A motion file (BVH, HumanML3D array, recording) cannot be read or lacks keypoints."""


class CheckpointError(XControlError):
    """A model checkpoint is missing, truncated, foreign or lacks a requested robot."""


class SafetyViolation(XControlError):
    """A safety limit was violated in a way that cannot be resolved by clamping.

    Attributes:
        log: The last (state, command) records before the violation, newest last.
    """

    def __init__(self, message: str, log: list[Any] | None = None) -> None:
        super().__init__(message)
        self.log = list(log or [])


class DriverError(XControlError):
    """A driver failed to connect, read state or send a command."""


class DriverNotConnected(DriverError):
    """A driver method that needs a connection was called while disconnected."""


class BusError(XControlError):
    """A bus message could not be encoded or decoded, or the session failed."""


class CalibrationError(XControlError):
    """A calibration cannot be computed (degenerate points) or its file is invalid."""


class GoalError(XControlError):
    """A goal or goal sequence is invalid or unreachable."""
