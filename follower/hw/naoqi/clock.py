"""Where a frame was taken, on this computer's clock: image stamps mapped, head angles interpolated."""

from __future__ import annotations

import bisect
import collections
import logging
import threading
import time

log = logging.getLogger(__name__)


class ClockMap:
    """Robot image stamps -> local monotonic time.

    NAOqi stamps images with the robot's wall clock. If that agrees with ours (NTP, or the
    virtual Pepper on this machine), the smallest ``receive - stamp`` is a plausible latency
    (-20 ms .. 250 ms) and stamps map exactly through our wall clock, so ages include the
    robot's own pipeline delay. Otherwise the smallest ``receive - stamp`` itself is taken as
    the offset (ages then exclude the smallest delay), leaking upward by 1 ms/s so a clock
    step on the robot is forgotten within seconds.
    """

    LEAK = 1e-3
    SYNCED = (-0.02, 0.25)

    def __init__(self) -> None:
        self._offset: float | None = None
        self._last = 0.0
        self._lock = threading.Lock()
        self.synced: bool | None = None

    def to_local(self, stamp: float, t_recv: float) -> float:
        with self._lock:
            sample = t_recv - stamp
            if self._offset is None:
                self._offset = sample
            else:
                self._offset = min(sample, self._offset + self.LEAK * max(0.0, t_recv - self._last))
            self._last = t_recv
            wall_to_mono = time.monotonic() - time.time()
            lat = self._offset - wall_to_mono  # smallest delay if the robot's clock were ours
            synced = self.SYNCED[0] <= lat <= self.SYNCED[1]
            if synced != self.synced:
                self.synced = synced
                log.info("robot clock %s", "agrees with ours: exact frame ages" if synced else
                         f"differs from ours by {lat:+.3f} s: frame ages exclude the smallest transfer delay "
                         "(sync both clocks with NTP for exact ages)")
            return min(stamp + (wall_to_mono if synced else self._offset), t_recv)


class HeadHistory:
    """Recent measured head angles, interpolated at a frame's capture time."""

    def __init__(self, maxlen: int = 64) -> None:
        self._t: collections.deque[float] = collections.deque(maxlen=maxlen)
        self._v: collections.deque[tuple[float, float]] = collections.deque(maxlen=maxlen)
        self._lock = threading.Lock()

    def add(self, t: float, yaw: float, pitch: float) -> None:
        with self._lock:
            self._t.append(t)
            self._v.append((yaw, pitch))

    def at(self, t: float) -> tuple[float, float]:
        with self._lock:
            if not self._t:
                return 0.0, 0.0
            ts = list(self._t)
            i = bisect.bisect_left(ts, t)
            if i <= 0:
                return self._v[0]
            if i >= len(ts):
                return self._v[-1]
            t0, t1 = ts[i - 1], ts[i]
            a = 0.0 if t1 <= t0 else (t - t0) / (t1 - t0)
            (y0, p0), (y1, p1) = self._v[i - 1], self._v[i]
            return y0 + a * (y1 - y0), p0 + a * (p1 - p0)


class FrameClock:
    """What a camera needs to place a frame: robot stamp -> (local time, head yaw, head pitch).

    The robot's state poller feeds :meth:`add_head`; the cameras call :meth:`capture`.
    """

    def __init__(self) -> None:
        self.map = ClockMap()
        self.head = HeadHistory()

    def add_head(self, t: float, yaw: float, pitch: float) -> None:
        self.head.add(t, yaw, pitch)

    def capture(self, stamp: float, t_recv: float) -> tuple[float, float, float]:
        t = self.map.to_local(stamp, t_recv)
        yaw, pitch = self.head.at(t)
        return t, yaw, pitch
