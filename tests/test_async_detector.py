"""detector.async: detection in a worker thread, the tracker predicting between results.

No test times anything: the worker is gated with events, so each step is deterministic.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from follower.perception.async_detector import AsyncDetector, Detections, PredictingTracker, wrap_async
from follower.types import Detection, Track


class GatedDetector:
    """Returns one box per call, only when the test lets it (``go``)."""

    name = "gated"

    def __init__(self) -> None:
        self.go = threading.Semaphore(0)
        self.calls = 0
        self.fail = False
        self.closed = False

    def detect(self, image):
        self.go.acquire()
        self.calls += 1
        if self.fail:
            raise RuntimeError("model crashed")
        v = float(image[0, 0, 0])
        return [Detection((v, 10.0, v + 20.0, 60.0), 0.9)]

    def close(self):
        self.closed = True


class FakeTracker:
    """Records updates; one confirmed track moving at 30 px/s."""

    def __init__(self) -> None:
        self.updates: list[tuple[list, float, object]] = []
        self.target_id = None

    def update(self, detections, image, t, ego=None):
        self.updates.append((list(detections), t, image))
        self.target_id = 1
        if not detections:
            return []
        return [Track(1, detections[0].box, velocity=(30.0, 0.0))]

    def target_lost_for(self, t):
        return 0.0


def img(v: int) -> np.ndarray:
    return np.full((8, 8, 3), v, np.uint8)


def test_latest_in_latest_out():
    inner = GatedDetector()
    d = AsyncDetector(inner)
    try:
        first = d.detect(img(1))
        assert isinstance(first, Detections) and not first.fresh and first == []
        inner.go.release()
        assert d.wait_idle()
        r = d.detect(img(2))  # hands frame 2 over, returns frame 1's result
        assert r.fresh and r.seq == 1 and r[0].box[0] == 1.0 and r.image[0, 0, 0] == 1
        again = d.detect(img(3))  # frame 2 not done: the same result, not fresh; 3 replaces 2
        assert not again.fresh and again.seq == 1
        inner.go.release()
        assert d.wait_idle()
        r = d.detect(img(4))
        assert r.fresh and r[0].box[0] == 3.0  # frame 2 was never run: latest in
        assert inner.calls == 2
    finally:
        inner.go.release()
        d.close()
    assert inner.closed


def test_worker_error_reaches_the_control_thread():
    inner = GatedDetector()
    inner.fail = True
    d = AsyncDetector(inner)
    d.detect(img(1))
    inner.go.release()
    d._thread.join(timeout=5)
    with pytest.raises(RuntimeError, match="model crashed"):
        d.detect(img(2))
    d.close()


def test_wait_budget_gives_this_frames_boxes_when_fast():
    inner = GatedDetector()
    d = AsyncDetector(inner, wait_s=5.0)
    inner.go.release()
    r = d.detect(img(7))  # waits (the gate is open): its own frame's result
    assert r.fresh and r.seq == r.submitted and r[0].box[0] == 7.0
    d.close()


def test_predicting_tracker_applies_fresh_results_at_their_frame_time_and_predicts_between():
    inner = GatedDetector()
    det, trk = wrap_async(inner, FakeTracker(), hold_s=0.5)
    try:
        trk.update(det.detect(img(1)), img(1), 1.0)  # nothing finished yet: predicted (empty)
        assert trk.inner.updates == [] and trk.detection_age_s(1.0) == float("inf")
        inner.go.release()
        det.wait_idle()
        # the Track leaf may rebuild the list (xy filled): where it came from is read from the detector
        dets = list(det.detect(img(2)))
        tracks = trk.update(dets, img(2), 1.1)
        dets_u, t_u, image_u = trk.inner.updates[-1]
        assert t_u == 1.0 and image_u[0, 0, 0] == 1  # frame 1's time and image, not the tick's
        assert tracks[0].box[0] == pytest.approx(1.0 + 30.0 * 0.1)  # moved to the tick's time
        assert trk.detection_age_s(1.1) == pytest.approx(0.1)
        tracks = trk.update(list(det.detect(img(3))), img(3), 1.3)  # frame 2 not done: predict only
        assert len(trk.inner.updates) == 1 and trk.predicted == 2
        assert tracks[0].box[0] == pytest.approx(1.0 + 30.0 * 0.3)
        assert trk.target() is not None and trk.target().track_id == 1
        assert trk.update(list(det.detect(img(4))), img(4), 1.6) == []  # older than hold_s: nothing seen
        assert trk.target() is None and trk.detection_age_s(1.6) == pytest.approx(0.6)
        assert trk.target_lost_for(1.6) == 0.0  # everything else is the inner tracker's
    finally:
        inner.go.release()
        inner.go.release()
        det.close()


def test_profile_switch_and_components():
    from follower.config import load_profile

    p = load_profile("sim", ["detector.async=true"])
    assert p.detector.async_ is True
    assert load_profile("sim").detector.async_ is False
    from follower.config import Profile

    assert Profile.model_validate(p.model_dump(mode="json")).detector.async_ is True  # a recording's dump reloads


@pytest.mark.parametrize("use_async", [True])
def test_sim_run_with_async_detection(use_async):
    """The whole tree in the simulator with detection in the worker thread: it follows."""
    from follower.app import FollowerApp
    from follower.config import load_profile

    prof = load_profile("sim", ["perception=camera", f"detector.async={str(use_async).lower()}", "controller.kind=proportional"])
    app = FollowerApp(prof, scenario="1", seed=0)
    app.setup()
    try:
        assert isinstance(app.components.tracker, PredictingTracker)
        m = app.run(4.0, fast=True).as_dict()
    finally:
        app.shutdown()
    assert m["ticks"] >= 50
    assert app.components.tracker.applied > 0
