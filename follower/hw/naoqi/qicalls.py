"""Small helpers around libqi calls: timeouts, liveness, one-line error text."""

from __future__ import annotations

import threading
from typing import Any

# libqi messages of calls that died with the connection (the signal may come a moment later)
DEAD_CONNECTION = ("socket is not connected", "service removed", "disconnected", "connection reset",
                   "broken pipe", "connection refused", "endpoint")


class SoftFailure(Exception):
    """A call failed but the connection is alive (e.g. a remote error); the caller may retry."""


def timed(method: Any, *args: Any, timeout_s: float) -> Any:
    """A qi call that gives up (RuntimeError) after ``timeout_s``."""
    return method(*args, _async=True).value(max(1, int(timeout_s * 1000)))


def is_connected(session: Any) -> bool:
    try:
        return bool(session.isConnected())
    except RuntimeError:
        return False


def one_line(e: BaseException) -> str:
    s = str(e).strip().splitlines()
    return s[0] if s else e.__class__.__name__


def close_quietly(session: Any) -> None:
    try:
        session.close()
    except RuntimeError:
        pass


def close_bounded(session: Any, timeout_s: float) -> bool:
    """Close ``session`` from a daemon thread, waiting at most ``timeout_s`` (a frozen peer can
    hold ``close()``; the process must still be able to exit). True if it closed in time."""
    t = threading.Thread(target=close_quietly, args=(session,), name="naoqi-close", daemon=True)
    t.start()
    t.join(timeout_s)
    return not t.is_alive()
