"""Autonomous life and basic awareness: quieted while following, put back as found.

Both would turn the head and the base on their own. What was found is kept as a small dict
(:func:`quiet_autonomy`'s result), so it can be restored over any session to the robot,
including a fresh one after the first was lost (:func:`restore_autonomy`).
"""

from __future__ import annotations

import logging
from typing import Any

from follower.hw.naoqi.qicalls import one_line, timed

log = logging.getLogger(__name__)


def quiet_autonomy(life: Any | None, aware: Any | None) -> dict[str, Any]:
    """Pause awareness, disable life; returns what to restore."""
    found: dict[str, Any] = {}
    if aware is not None:
        try:
            found["awareness"] = bool(timed(aware.isEnabled, timeout_s=5.0))
            timed(aware.setEnabled, False, timeout_s=5.0)
        except RuntimeError:
            found.pop("awareness", None)
            try:  # NAOqi 2.1-2.4 API
                timed(aware.pauseAwareness, timeout_s=5.0)
                found["awareness_paused"] = True
            except RuntimeError as e:
                log.warning("could not pause ALBasicAwareness: %s", one_line(e))
    if life is not None:
        try:
            state = str(timed(life.getState, timeout_s=5.0))
            found["life"] = state
            if state != "disabled":
                timed(life.setState, "disabled", timeout_s=15.0)
        except RuntimeError as e:
            log.warning("could not disable ALAutonomousLife: %s", one_line(e))
    return found


def restore_autonomy(life: Any | None, aware: Any | None, found: dict[str, Any], timeout_s: float = 5.0) -> bool:
    """Put back what :func:`quiet_autonomy` found (each call within ``timeout_s``); raises RuntimeError."""
    if aware is not None and "awareness" in found:
        timed(aware.setEnabled, found["awareness"], timeout_s=min(3.0, timeout_s))
    if aware is not None and found.get("awareness_paused"):
        timed(aware.resumeAwareness, timeout_s=min(3.0, timeout_s))
    if life is not None and found.get("life") not in (None, "disabled"):
        timed(life.setState, found["life"], timeout_s=timeout_s)
    return True
