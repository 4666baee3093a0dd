"""Oracle perception: the simulator's true person boxes and identities, for ablations.

Named for what it is. It stands in for detector + tracker (and, with :class:`OraclePose`, for
the depth pose) so that control and the tree can be measured apart from perception errors. Its
target lock behaves like the real tracker's: the same person is re-acquired after a loss and
nobody else takes over the target's identity.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from follower.geometry import BODY_HALF_DEPTH, MIN_VISIBLE_PIXELS
from follower.perception.target_identity import PlanarMotion
from follower.types import Detection, PersonTruth, TargetPose, Track


class OracleTracker:
    """Same interface as :class:`follower.perception.tracker.Tracker`, fed by simulator truth."""

    def __init__(self, truth: Callable[[], list[PersonTruth]], width: int) -> None:
        self._truth = truth
        self.width = width
        self.target_id: int | None = None
        self._seen: dict[int, Track] = {}
        self._target_seen: tuple[float, tuple, tuple] | None = None
        self._prev_center: dict[int, tuple[float, float, float]] = {}
        self._motion: dict[int, PlanarMotion] = {}  # person -> true positions, last 0.6 s
        self.last_truth: list[PersonTruth] = []

    def update(self, detections: list[Detection], image: np.ndarray, t: float, ego=None) -> list[Track]:
        self.last_truth = self._truth()
        tracks = []
        for pt in self.last_truth:
            if pt.box is None or pt.extra.get("pixels", 0) < MIN_VISIBLE_PIXELS:
                continue
            c = ((pt.box[0] + pt.box[2]) / 2, (pt.box[1] + pt.box[3]) / 2)
            prev = self._prev_center.get(pt.person_id)
            vel = (0.0, 0.0)
            if prev is not None and t > prev[2]:
                vel = ((c[0] - prev[0]) / (t - prev[2]), (c[1] - prev[1]) / (t - prev[2]))
            self._prev_center[pt.person_id] = (c[0], c[1], t)
            tracks.append(Track(pt.person_id, pt.box, 1.0, True, 0, vel, xy_velocity=self._xy_velocity(pt, t)))
        self._seen = {tr.track_id: tr for tr in tracks}
        if self.target_id is None and tracks:
            self.lock_most_central()
        if self.target_id in self._seen:
            tr = self._seen[self.target_id]
            self._target_seen = (t, tr.box, tr.velocity)
        return tracks

    def _xy_velocity(self, pt: PersonTruth, t: float) -> tuple[float, float] | None:
        """The person's true velocity over the last 0.6 s, fitted as the tracker fits its depth
        fixes (None until 0.15 s of them)."""
        m = self._motion.setdefault(pt.person_id, PlanarMotion())
        m.add(t, (pt.x, pt.y))
        return (float(m.velocity[0]), float(m.velocity[1])) if m.fitted else None

    def tracks(self, include_lost: bool = False, include_tentative: bool = False) -> list[Track]:
        return list(self._seen.values())

    def target(self) -> Track | None:
        return self._seen.get(self.target_id) if self.target_id is not None else None

    def lock(self, track_id: int) -> None:
        self.target_id = track_id

    def lock_most_central(self) -> Track | None:
        if not self._seen:
            return None
        best = min(self._seen.values(), key=lambda tr: abs(tr.center[0] - self.width / 2))
        self.target_id = best.track_id
        return best

    def release(self) -> None:
        self.target_id = None
        self._target_seen = None

    def target_lost_for(self, t: float) -> float:
        if self.target() is not None:
            return 0.0
        return float("inf") if self._target_seen is None else max(0.0, t - self._target_seen[0])

    def target_last_seen(self):
        return self._target_seen

    # the truth never confuses anyone: no ambiguity, nothing to decide after a look around
    def ambiguity(self) -> None:
        return None

    def looked_around(self) -> None:
        pass

    def asked_for_help(self) -> None:
        pass  # the oracle is never unsure

    def chosen_candidate(self) -> None:
        return None

    def most_like_target(self, track_ids) -> None:
        return None  # no appearance model: the head touch's own rules decide

    def poorly_seen(self) -> list[tuple[float, float]]:
        return []


class OraclePose:
    """The target's true position in the base frame, measured to its front surface like a depth camera."""


    def __init__(self, tracker: OracleTracker) -> None:
        self.tracker = tracker

    def estimate(self, box, depth_image, head_yaw: float, head_pitch: float) -> TargetPose:
        """The person whose true box is ``box`` (any tracked person), else the locked target."""
        tid = self.tracker.target_id
        if box is not None:
            for pt in self.tracker.last_truth:
                if pt.box is not None and tuple(pt.box) == tuple(box):
                    tid = pt.person_id
                    break
        for pt in self.tracker.last_truth:
            if pt.person_id == tid:
                cx, cy = pt.base_xy
                r = float(np.hypot(cx, cy))
                k = max(r - BODY_HALF_DEPTH, 0.0) / max(r, 1e-9)
                x, y = cx * k, cy * k
                return TargetPose(True, r - BODY_HALF_DEPTH, x, y, pt.height * 0.55, valid_pixels=int(pt.extra.get("pixels", 0)))
        return TargetPose.invalid("target not in ground truth")
