"""Feeding a sequence to a tracker (the project's, or any with the same interface)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from follower.eval.tracking.sequence import TrackingSequence
from follower.perception.tracker import EgoMotion, iou_matrix


@dataclass
class SequenceResult:
    hyp: list[tuple[np.ndarray, np.ndarray]]  # per frame: track ids, boxes
    target_boxes: list[np.ndarray | None]  # per frame: the tracker's target box, if any
    ms: list[float]  # per-frame tracker wall time
    cpu_ms: list[float]
    target_ids: list[int | None] = field(default_factory=list)  # per frame: the target's track id, if seen


TrackerLike = Any  # has update(detections, image, t, ego) -> list[Track], lock(id), target()


def run_sequence(
    seq: TrackingSequence,
    tracker: TrackerLike,
    detector: Any | None = None,
    use_ego: bool = True,
    lock_target: bool = True,
) -> SequenceResult:
    """Feed a sequence to a tracker; lock the ground-truth target once a confirmed track covers it."""
    hyp, tboxes, tids, ms, cpu = [], [], [], [], []
    locked = False
    for k in range(len(seq)):
        img = seq.image(k)
        dets = detector.detect(img) if detector is not None else seq.detections(k)
        ego = EgoMotion(float(seq.ego[k, 0]), float(seq.ego[k, 1])) if use_ego else None
        t0, c0 = time.perf_counter(), time.thread_time()
        tracks = tracker.update(dets, img, float(seq.t[k]), ego)
        ms.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
        ids = np.array([tr.track_id for tr in tracks], dtype=np.int64)
        boxes = np.array([tr.box for tr in tracks], dtype=np.float64).reshape(-1, 4)
        hyp.append((ids, boxes))
        if lock_target and not locked and len(ids):
            gid, gbox = seq.truth(k, 0.6)
            if seq.target_id in gid.tolist():
                iou = iou_matrix(gbox[gid.tolist().index(seq.target_id)].reshape(1, 4), boxes)[0]
                if iou.max() >= 0.5:
                    tracker.lock(int(ids[int(np.argmax(iou))]))
                    locked = True
        tgt = tracker.target() if hasattr(tracker, "target") else None
        tboxes.append(np.asarray(tgt.box, dtype=np.float64) if tgt is not None else None)
        tids.append(int(tgt.track_id) if tgt is not None else None)
    return SequenceResult(hyp, tboxes, ms, cpu, tids)
