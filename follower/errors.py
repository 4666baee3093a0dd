"""The project's small error hierarchy.

Every error a *user* can cause (bad profile, missing model, unreachable robot) is a
``FollowerError``; the CLI prints its message on one line and exits non-zero, never a traceback.
"""


class FollowerError(Exception):
    """Base class: a problem the user can fix, described in one line."""

    exit_code = 2


class ConfigError(FollowerError):
    """A profile, scenario or ``--set`` override is malformed."""


class ModelFileError(FollowerError):
    """A learned artifact is missing or unreadable; the message names the command that makes it."""


class RobotConnectionError(FollowerError):
    """The robot (real or virtual) cannot be reached or the connection was lost."""

    exit_code = 3


class FrameError(FollowerError):
    """A camera frame could not be decoded (malformed buffer, wrong size)."""
