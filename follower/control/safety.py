"""The safety layer between every controller and the robot.

Whatever a controller asks for, the command that reaches the robot

* never moves the base on non-finite numbers (NaN/inf become zero velocity, head held),
* never moves the base when perception is older than ``safety.max_perception_age_s``,
* never approaches the target faster than the robot could brake before ``distances.min_m``,
* moves toward or past a person closer than ``safety.slow_zone_m`` at ``safety.slow_speed`` at
  most; backing away is never slowed (that is how the robot gives way).

Each rule that fires is reported by name so the tree's view and the recorder can show it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from follower.config import DistanceConfig, LimitsConfig, SafetyConfig
from follower.types import Command, RobotState, TargetPose

MARGIN_M = 0.05


@dataclass(frozen=True)
class SafetyResult:
    command: Command
    rules: tuple[str, ...] = ()


class SafetyFilter:
    def __init__(self, cfg: SafetyConfig, distances: DistanceConfig, limits: LimitsConfig) -> None:
        self.cfg = cfg
        self.distances = distances
        self.limits = limits

    def allowed_approach_speed(self, gap: float) -> float:
        """Fastest approach from which the base can still stop before the minimum distance."""
        room = gap - self.distances.min_m - MARGIN_M
        if room <= 0.0:
            return 0.0
        return float(min(np.sqrt(2.0 * self.limits.max_acc * room), 2.0 * room))

    def filter(
        self,
        cmd: Command,
        state: RobotState,
        target: TargetPose | None,
        perception_age_s: float,
        others: list[tuple[float, float]] | None = None,
    ) -> SafetyResult:
        """Return the safe version of ``cmd``; ``others`` are other people's (x, y) in the base frame."""
        if not self.cfg.enabled:
            return SafetyResult(cmd)
        rules: list[str] = []
        a = cmd.as_array()
        if not np.all(np.isfinite(a)):
            return SafetyResult(Command(0.0, 0.0, 0.0, state.head_yaw, state.head_pitch), ("non_finite",))
        if not np.isfinite(perception_age_s) or perception_age_s > self.cfg.max_perception_age_s:
            return SafetyResult(Command(0.0, 0.0, 0.0, cmd.head_yaw, cmd.head_pitch), ("stale_perception",))
        v = a[:2].copy()
        people: list[tuple[float, float, float]] = []  # (ux, uy, gap)
        if target is not None and target.valid and np.isfinite(target.x) and np.isfinite(target.y):
            people.append((target.x, target.y, target.distance))
        for x, y in others or []:
            r = float(np.hypot(x, y))  # (x, y) is the measured front surface, like the target's
            if r > 1e-6:
                people.append((x, y, r))
        nearest = float("inf")
        nearest_u: np.ndarray | None = None
        for x, y, gap in people:
            r = float(np.hypot(x, y))
            if r < 1e-6:
                continue
            u = np.array([x, y]) / r
            if gap < nearest:
                nearest, nearest_u = gap, u
            toward = float(v @ u)
            limit = self.allowed_approach_speed(gap)
            if toward > limit:
                v -= (toward - limit) * u
                rules.append("min_distance")
        if nearest < self.cfg.slow_zone_m and nearest_u is not None:
            # near someone: cap motion toward them and sideways, never the retreat away from them
            along = float(v @ nearest_u)
            side = v - along * nearest_u
            capped = False
            if along > self.cfg.slow_speed:
                along, capped = self.cfg.slow_speed, True
            side_speed = float(np.hypot(*side))
            if side_speed > self.cfg.slow_speed:
                side *= self.cfg.slow_speed / side_speed
                capped = True
            if capped:
                v = along * nearest_u + side
                rules.append("slow_zone")
        return SafetyResult(Command(float(v[0]), float(v[1]), cmd.vtheta, cmd.head_yaw, cmd.head_pitch), tuple(rules))


class Watchdog:
    """Stops the base if the tree stops ticking (a hung model, a stalled loop) on a real robot.

    ``kick()`` on every tick; a daemon thread calls ``stop()`` once when no kick came for
    ``timeout_s`` of wall-clock time, and again after every further silence.
    """

    def __init__(self, stop, timeout_s: float) -> None:
        import threading
        import time

        self._stop_fn = stop
        self.timeout_s = timeout_s
        self._time = time.monotonic
        self._last = self._time()
        self._fired = False
        self.fired_count = 0
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="follower-watchdog", daemon=True)

    def start(self) -> Watchdog:
        self._last = self._time()
        self._thread.start()
        return self

    def kick(self) -> None:
        self._last = self._time()
        self._fired = False

    def _watch(self) -> None:
        while not self._halt.wait(self.timeout_s / 4):
            if not self._fired and self._time() - self._last > self.timeout_s:
                self._fired = True
                self.fired_count += 1
                try:
                    self._stop_fn()
                except Exception:  # the robot may be gone; nothing more to do here
                    pass

    def close(self) -> None:
        self._halt.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
