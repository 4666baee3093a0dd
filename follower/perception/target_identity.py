"""Who the target is: where it can be, what it looks like, and what the others look like.

Used by :class:`follower.perception.tracker.Tracker`; no state of the tracker's Kalman filters.

* :class:`PlanarMotion`: a person's odometry-frame position (m, from depth: ``Detection.xy``)
  and a least-squares velocity over the last ``window_s``; :meth:`PlanarMotion.region` is where
  they can be ``t`` later: a centre that coasts on the velocity for at most ``coast_s`` and a
  radius ``margin + max_speed * time since the last fix``. A person cannot be outside it.
* :class:`Galleries`: the target's long-term gallery and a gallery of *negatives* (features of
  people seen at the same time as the target, so provably someone else). A candidate is the
  target only when it is within ``reacquire_distance`` of the target's gallery and clearly
  nearer to it than to any negative (``d_target <= negative_ratio * d_negative``).
* :class:`Ambiguity`: what the tracker reports when two candidates pass every gate and the
  ratio test between them fails (it then does not pick either).
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Ambiguity:
    """The tracker cannot tell which of several candidates is the target (it picks none)."""

    candidates: int  # how many tracks/detections match the target and cannot be told apart
    since_t: float  # frame time when this ambiguity started
    reason: str  # e.g. "2 candidates, cannot tell"


class PlanarMotion:
    """Odometry-frame position fixes of one person and a constant-velocity estimate."""

    def __init__(self, window_s: float = 0.6, max_speed: float = 1.5) -> None:
        self.window_s = window_s
        self.max_speed = max_speed
        self._fixes: deque[tuple[float, float, float]] = deque(maxlen=32)
        self.velocity = np.zeros(2)

    def __bool__(self) -> bool:
        return bool(self._fixes)

    @property
    def last(self) -> tuple[float, np.ndarray] | None:
        """``(t, xy)`` of the latest fix."""
        if not self._fixes:
            return None
        t, x, y = self._fixes[-1]
        return t, np.array([x, y])

    def add(self, t: float, xy: tuple[float, float]) -> None:
        if self._fixes and t <= self._fixes[-1][0]:
            self._fixes.pop()  # same frame time again: keep the newer fix
        self._fixes.append((float(t), float(xy[0]), float(xy[1])))
        while len(self._fixes) > 2 and t - self._fixes[0][0] > self.window_s:
            self._fixes.popleft()
        a = np.asarray(self._fixes)
        if len(a) < 3 or a[-1, 0] - a[0, 0] < 0.15:
            self.velocity = np.zeros(2)
            return
        tt = a[:, 0] - a[:, 0].mean()
        v = (tt @ (a[:, 1:] - a[:, 1:].mean(axis=0))) / max(float(tt @ tt), 1e-9)
        speed = float(np.hypot(*v))
        self.velocity = v * (min(speed, self.max_speed) / speed) if speed > 1e-9 else np.zeros(2)

    def copy_from(self, other: PlanarMotion) -> None:
        self._fixes = deque(other._fixes, maxlen=other._fixes.maxlen)
        self.velocity = other.velocity.copy()

    def clear(self) -> None:
        self._fixes.clear()
        self.velocity = np.zeros(2)

    def region(self, t: float, margin: float, coast_s: float, grace_s: float = 0.0) -> tuple[np.ndarray, float] | None:
        """``(centre, radius)`` of where the person can be at ``t``; ``None`` without a fix.

        The centre coasts on the velocity for at most ``coast_s``; the radius is ``margin`` plus
        ``max_speed`` times the time since the last fix beyond ``grace_s`` (one frame period for
        a track's association gate, so a track matched in the previous frame is gated at
        ``margin`` around its prediction)."""
        last = self.last
        if last is None:
            return None
        t0, xy = last
        gap = max(0.0, t - t0)
        centre = xy + self.velocity * min(gap, coast_s)
        return centre, margin + self.max_speed * max(0.0, gap - grace_s)


class Galleries:
    """The target's gallery and the negatives' (people seen beside the target)."""

    K_NEAREST = 5

    def __init__(self, size: int, negative_size: int) -> None:
        self.target: deque[np.ndarray] = deque(maxlen=size)
        self.negatives: deque[np.ndarray] = deque(maxlen=negative_size)
        self._tmat: np.ndarray | None = None
        self._nmat: np.ndarray | None = None

    def __bool__(self) -> bool:
        return bool(self.target)

    def clear(self) -> None:
        self.target.clear()
        self.negatives.clear()
        self._tmat = self._nmat = None

    def add_target(self, f: np.ndarray) -> None:
        self.target.append(np.asarray(f, dtype=np.float32).copy())
        self._tmat = None

    def add_negative(self, f: np.ndarray) -> None:
        self.negatives.append(np.asarray(f, dtype=np.float32).copy())
        self._nmat = None

    @classmethod
    def _knn(cls, mat: np.ndarray, f: np.ndarray) -> float:
        d = 1.0 - mat @ f
        k = min(cls.K_NEAREST, len(d))
        return float(np.mean(np.partition(d, k - 1)[:k]))

    def target_distance(self, f: np.ndarray) -> float:
        """Cosine distance of ``f`` to the target gallery: mean of the 5 nearest entries."""
        if not self.target:
            return float("inf")
        if self._tmat is None:
            self._tmat = np.stack(self.target)
        return self._knn(self._tmat, f)

    def negative_distance(self, f: np.ndarray) -> float:
        """The same against the negatives (``inf`` when there are none)."""
        if not self.negatives:
            return float("inf")
        if self._nmat is None:
            self._nmat = np.stack(self.negatives)
        return self._knn(self._nmat, f)


def ratio_ok(best: float, second: float, ratio: float) -> bool:
    """Lowe's ratio test on distances: ``best`` is clearly smaller than ``second``."""
    return not np.isfinite(second) or best <= ratio * second
