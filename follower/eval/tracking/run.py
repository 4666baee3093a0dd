"""Feeding a sequence to a tracker (the project's, or any with the same interface)."""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from follower.eval.tracking.sequence import TrackingSequence
from follower.perception.tracker import EgoMotion, iou_matrix
from follower.types import Detection


@dataclass
class SequenceResult:
    hyp: list[tuple[np.ndarray, np.ndarray]]  # per frame: track ids, boxes
    target_boxes: list[np.ndarray | None]  # per frame: the tracker's target box, if any
    ms: list[float]  # per-frame tracker wall time
    cpu_ms: list[float]
    target_ids: list[int | None] = field(default_factory=list)  # per frame: the target's track id, if seen


TrackerLike = Any  # has update(detections, image, t, ego) -> list[Track], lock(id), target()


XY_NOISE_M = 0.03  # the depth pose's error on a person (README: distance error ~1 cm, more off-axis)
XY_DROPOUT = 0.05  # detections whose depth gives nothing usable
XY_MATCH_IOU = 0.5


def with_positions(seq: TrackingSequence, k: int, dets: list[Detection], rng: np.random.Generator) -> list[Detection]:
    """``dets`` with ``xy`` where a person's true box matches (IoU >= 0.5), with depth-like noise:
    what the Track leaf gives the tracker on the robot. A box on no one (a false positive) gets none."""
    ids, boxes, xy = seq.positions(k)
    if not dets or not len(ids):
        return dets
    iou = iou_matrix(np.array([d.box for d in dets], dtype=np.float64), boxes)
    out = []
    for i, d in enumerate(dets):
        j = int(np.argmax(iou[i]))
        if iou[i, j] < XY_MATCH_IOU or rng.random() < XY_DROPOUT:
            out.append(d)
            continue
        n = rng.normal(0.0, XY_NOISE_M, 2)
        out.append(replace(d, xy=(float(xy[j, 0] + n[0]), float(xy[j, 1] + n[1]))))
    return out


def run_sequence(
    seq: TrackingSequence,
    tracker: TrackerLike,
    detector: Any | None = None,
    use_ego: bool = True,
    lock_target: bool = True,
    depth: bool = True,
    looks: bool = True,
    seed: int = 0,
) -> SequenceResult:
    """Feed a sequence to a tracker; lock the ground-truth target once a confirmed track covers it.

    ``depth``: detections carry odometry-frame positions as the depth pose gives them
    (:func:`with_positions`). ``looks``: while the target is lost the tracker is told it has looked
    around (:meth:`Tracker.looked_around`) every frame, as the search does on the robot once its
    gaze has swept the circle: a sequence's camera sees the whole scripted scene, so a late
    newcomer is judged against everyone it has seen rather than waiting for a search that never comes.
    """
    hyp, tboxes, tids, ms, cpu = [], [], [], [], []
    locked = False
    rng = np.random.default_rng([seed, 7])
    for k in range(len(seq)):
        img = seq.image(k)
        dets = detector.detect(img) if detector is not None else seq.detections(k)
        if depth:
            dets = with_positions(seq, k, list(dets), rng)
        ego = EgoMotion(float(seq.ego[k, 0]), float(seq.ego[k, 1])) if use_ego else None
        t0, c0 = time.perf_counter(), time.thread_time()
        tracks = tracker.update(dets, img, float(seq.t[k]), ego)
        if looks and locked and getattr(tracker, "target_id", None) is not None and tracker.target() is None and hasattr(tracker, "looked_around"):
            tracker.looked_around()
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
