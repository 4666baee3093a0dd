"""Detection off the control thread (``detector.async: true``): the loop keeps its rate with a slow CNN.

A real CNN on a workstation CPU costs 40 ms or more a frame; run inline, it caps the tree below
``control_rate_hz``. Here the detector runs in a worker thread (onnxruntime releases the GIL):

* :class:`AsyncDetector` wraps any detector. ``detect(image)`` hands the frame over (the newest
  frame replaces one not yet started: latest in) and returns at once with the newest *finished*
  result (latest out), as :class:`Detections`: a list that also says whether it is new since the
  last call (``fresh``), which image and time it was computed on, and its age.
* :class:`PredictingTracker` wraps the tracker. It applies a fresh result with the image and the
  time it was computed on (re-id crops and the Kalman filters see a consistent frame), and between
  results only predicts: the tracks' boxes are moved by their velocity to the tick's time, and
  the target stays "seen" while the last result that saw it is younger than ``hold_s``.
  ``detection_age_s(now)`` is the age of the detections the tracks rest on: the Track leaf reports
  it as the perception age, so the safety layer's ``max_perception_age_s`` rule stops the base
  when the detector stalls, whatever the camera's frame rate.

Nothing here changes the synchronous path (``detector.async: false``, the default).
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np

from follower.types import Track

log = logging.getLogger(__name__)


class Detections(list):
    """Detections with where they come from: ``fresh`` (new since the last ``detect``), ``image``
    and ``t`` (the frame they were computed on), ``done_at`` (wall clock, ``time.monotonic``)."""

    fresh: bool = True
    image: Any = None
    t: float | None = None
    done_at: float | None = None
    seq: int = -1  # the submission these detections were computed on
    submitted: int = -1  # the submission the call that returned them made


class AsyncDetector:
    """Runs ``inner.detect`` in a worker thread; latest frame in, latest detections out."""

    def __init__(self, inner: Any, clock: Callable[[], float] = time.monotonic, wait_s: float = 0.0) -> None:
        self.inner = inner
        self.wait_s = float(wait_s)  # how long detect() may wait for the frame it just handed over
        self.name = f"async:{getattr(inner, 'name', type(inner).__name__)}"
        self.clock = clock
        self._cv = threading.Condition()
        self._pending: tuple[int, np.ndarray, float | None] | None = None
        self._result: Detections | None = None
        self._delivered_seq = -1
        self._seq = 0
        self._stop = False
        self.error: BaseException | None = None
        self.busy_ms: list[float] = []
        self.last_call: Detections | None = None  # what the last detect() returned (the tracker's side channel)
        self._thread = threading.Thread(target=self._work, name="detector", daemon=True)
        self._thread.start()

    def submit(self, image: np.ndarray, t: float | None = None) -> None:
        with self._cv:
            self._seq += 1
            self._pending = (self._seq, image, t)  # replaces a frame not started yet
            self._cv.notify()

    def latest(self) -> Detections | None:
        with self._cv:
            return self._result

    def detect(self, image: np.ndarray, t: float | None = None) -> Detections:
        """Hand ``image`` over; the newest finished result (empty and not fresh before the first)."""
        if self.error is not None:
            raise self.error
        self.submit(image, t)
        with self._cv:
            if self.wait_s > 0:  # a detector faster than the budget gives this frame's boxes, as inline
                end = time.monotonic() + self.wait_s
                while (self._result is None or self._result.seq != self._seq) and self.error is None:
                    left = end - time.monotonic()
                    if left <= 0:
                        break
                    self._cv.wait(left)
            r = self._result
            if r is None:
                out = Detections()
                out.fresh = False
                out.submitted = self._seq
                self.last_call = out
                return out
            out = Detections(r)
            out.image, out.t, out.done_at, out.seq = r.image, r.t, r.done_at, r.seq
            out.fresh = r.seq != self._delivered_seq
            out.submitted = self._seq
            self._delivered_seq = r.seq
            self.last_call = out
            return out

    def wait_idle(self, timeout: float = 5.0) -> bool:
        """Block until the submitted frame has been processed (tests, benchmarks)."""
        end = time.monotonic() + timeout
        with self._cv:
            while self._pending is not None or (self._result is None or self._result.seq != self._seq):
                left = end - time.monotonic()
                if left <= 0 or self._stop:
                    return False
                self._cv.wait(left)
        return True

    def _work(self) -> None:
        while True:
            with self._cv:
                while self._pending is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                seq, image, t = self._pending  # type: ignore[misc]
                self._pending = None
            t0 = time.perf_counter()
            try:
                dets = self.inner.detect(image)
            except BaseException as e:  # surfaced on the control thread by the next detect()
                log.error("detector thread: %s", e)
                with self._cv:
                    self.error = e
                    self._cv.notify_all()
                return
            self.busy_ms.append((time.perf_counter() - t0) * 1e3)
            r = Detections(dets)
            r.image, r.t, r.seq, r.done_at = image, t, seq, self.clock()
            with self._cv:
                self._result = r
                self._cv.notify_all()

    def close(self) -> None:
        with self._cv:
            self._stop = True
            self._cv.notify_all()
        self._thread.join(timeout=5.0)
        close = getattr(self.inner, "close", None)
        if callable(close):
            close()


class PredictingTracker:
    """A tracker fed by an :class:`AsyncDetector`: updates on fresh results, predicts in between.

    Every attribute not defined here is the inner tracker's (``target_id``, ``lock``, ``release``,
    ``ambiguity``, ...). ``hold_s``: how long after the last result that saw the target it still
    counts as seen (a stalled detector then shows as a lost target, and as stale perception).
    """

    def __init__(self, inner: Any, hold_s: float = 0.3, source: AsyncDetector | None = None) -> None:
        self.inner = inner
        self.source = source
        self.hold_s = float(hold_s)
        self._last_tracks: list[Track] = []
        self._last_t: float | None = None  # frame time of the detections applied last
        self._now: float | None = None
        self._ego: list[float] = [0.0, 0.0]  # camera rotation since the last applied frame
        self._submitted: deque[tuple[int, float]] = deque(maxlen=256)  # (submission, its frame time)
        self.applied = 0
        self.predicted = 0

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    def update(self, detections: Any, image: Any, t: float, ego: Any = None) -> list[Track]:
        # the Track leaf may rebuild the list (filling each detection's xy): where the boxes come
        # from is read from the detector's last call when there is one
        meta = self.source.last_call if self.source is not None and self.source.last_call is not None else detections
        self._now = float(t)
        sub = getattr(meta, "submitted", -1)
        if sub >= 0:
            self._submitted.append((sub, float(t)))
        if ego is not None:
            self._ego[0] += float(getattr(ego, "d_yaw", 0.0))
            self._ego[1] += float(getattr(ego, "d_pitch", 0.0))
        fresh = getattr(meta, "fresh", True)
        if fresh:
            img = getattr(meta, "image", None)
            ft = getattr(meta, "t", None)
            if ft is None:  # the frame time of the image it was computed on (handed over on an earlier tick)
                seq = getattr(meta, "seq", -1)
                ft = next((tt for sq, tt in reversed(self._submitted) if sq == seq), float(t))
            ft = float(ft)
            acc = None  # the turn since the frame last handed over, and where the camera is now
            if ego is not None:
                acc = replace(ego, d_yaw=self._ego[0], d_pitch=self._ego[1]) if hasattr(ego, "__dataclass_fields__") else ego
            self._ego = [0.0, 0.0]
            self._last_tracks = self.inner.update(list(detections), img if img is not None else image, ft, acc)
            self._last_t = ft
            self.applied += 1
        else:
            self.predicted += 1
        return self._predicted(self._last_tracks)

    def _predicted(self, tracks: list[Track]) -> list[Track]:
        if self._last_t is None or self._now is None:
            return list(tracks)
        dt = self._now - self._last_t
        if dt > self.hold_s:
            return []
        if dt <= 0.0:
            return list(tracks)
        out = []
        for tr in tracks:
            vx, vy = tr.velocity
            x1, y1, x2, y2 = tr.box
            out.append(replace(tr, box=(x1 + vx * dt, y1 + vy * dt, x2 + vx * dt, y2 + vy * dt)))
        return out

    def target(self) -> Track | None:
        tid = self.inner.target_id
        if tid is None:
            return None
        for tr in self._predicted(self._last_tracks):
            if tr.track_id == tid:
                return tr
        return None

    def tracks(self, include_lost: bool = False, include_tentative: bool = False) -> list[Track]:
        if include_lost or include_tentative:
            return self.inner.tracks(include_lost, include_tentative)
        return self._predicted(self._last_tracks)

    def detection_age_s(self, now: float) -> float:
        """Seconds from the frame the current tracks were detected on to ``now`` (inf before any)."""
        return float("inf") if self._last_t is None else max(0.0, float(now) - self._last_t)


def wrap_async(detector: Any, tracker: Any, hold_s: float, wait_s: float = 0.0) -> tuple[AsyncDetector, PredictingTracker]:
    """The async pair for ``make_components`` (``detector.async: true``); ``wait_s``: see :class:`AsyncDetector`."""
    det = AsyncDetector(detector, wait_s=wait_s)
    return det, PredictingTracker(tracker, hold_s=hold_s, source=det)


__all__ = ["AsyncDetector", "Detections", "PredictingTracker", "wrap_async"]
