"""The project's small error hierarchy.

Every error a *user* can cause (bad profile, missing model, unreachable robot) is a
``FollowerError``; the CLI prints its message on one line and exits non-zero, never a traceback.
"""

import sys
import time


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


class RobotBusyError(RobotConnectionError):
    """Another follower holds the robot's lease (one follower per robot)."""


class FrameError(FollowerError):
    """A camera frame could not be decoded (malformed buffer, wrong size)."""


class Interrupted(FollowerError):
    """The run was stopped by a signal (Ctrl-C: 130, SIGTERM: 143) before it finished."""

    def __init__(self, message: str, signum: int = 2) -> None:
        super().__init__(message)
        self.exit_code = 128 + int(signum)


def one_line(text: object) -> str:
    """``text`` on one line: newlines and runs of blanks become single spaces."""
    return " ".join(str(text).split())


_last_warned: dict[str, float] = {}


def warn(message: str, key: str | None = None, every_s: float = 0.0) -> bool:
    """Print ``warning: message`` on one line to stderr (never wrapped, never rich markup).

    With ``key`` and ``every_s`` the same warning is printed at most once per ``every_s`` seconds
    (wall clock); returns True when printed.
    """
    if key is not None and every_s > 0:
        now = time.monotonic()
        last = _last_warned.get(key)
        if last is not None and now - last < every_s:
            return False
        _last_warned[key] = now
    try:
        sys.stderr.write(f"warning: {one_line(message)}\n")
        sys.stderr.flush()
    except (OSError, ValueError):  # stderr closed: a warning must never end the run
        return False
    return True
