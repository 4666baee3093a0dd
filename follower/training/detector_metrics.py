"""Detector metrics: VOC-style AP at IoU 0.5 with ignore regions, precision/recall, border-cut recall.

Shared by training (model selection on the validation split, every epoch) and by
``follower eval detector`` (held-out renders). People under ``min_height`` px and mostly hidden
people (under ``min_visible`` of the body visible) are *ignore* regions: a detection on them is
neither a hit nor a false alarm.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from follower.perception.tracker import iou_matrix

MIN_HEIGHT = 40.0
MIN_VISIBLE = 0.5  # under half the body visible: "mostly hidden", an ignore region


def ioa_matrix(det: np.ndarray, region: np.ndarray) -> np.ndarray:
    """Share of each detection's area inside each region."""
    a = np.asarray(det, np.float64).reshape(-1, 4)
    b = np.asarray(region, np.float64).reshape(-1, 4)
    ix = np.maximum(0, np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]))
    iy = np.maximum(0, np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]))
    aa = np.maximum((a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1]), 1e-9)
    return ix * iy / aa[:, None]


@dataclass
class ImageResult:
    scores: np.ndarray  # per detection
    tp: np.ndarray  # per detection: 1 hit, 0 false alarm, -1 ignored
    gt_hit: np.ndarray  # per ground-truth positive: matched at the threshold the detections had
    n_gt: int


def match_image(
    det_boxes: np.ndarray, det_scores: np.ndarray, gt: np.ndarray, ignore: np.ndarray, iou: float = 0.5
) -> ImageResult:
    """Greedy matching by decreasing score; duplicates are false alarms, ignore hits are dropped."""
    order = np.argsort(-det_scores, kind="stable")
    det_boxes, det_scores = det_boxes[order], det_scores[order]
    tp = np.zeros(len(det_boxes), np.int8)
    hit = np.zeros(len(gt), bool)
    ious = iou_matrix(det_boxes, gt) if len(gt) and len(det_boxes) else np.zeros((len(det_boxes), len(gt)))
    ign_iou = iou_matrix(det_boxes, ignore) if len(ignore) and len(det_boxes) else np.zeros((len(det_boxes), 0))
    ign_ioa = ioa_matrix(det_boxes, ignore) if len(ignore) and len(det_boxes) else np.zeros((len(det_boxes), 0))
    for k in range(len(det_boxes)):
        if len(gt):
            cand = np.where(~hit, ious[k], -1.0)
            j = int(np.argmax(cand))
            if cand[j] >= iou:
                hit[j] = True
                tp[k] = 1
                continue
        if ign_iou.shape[1] and (ign_iou[k].max() >= iou or ign_ioa[k].max() >= 0.5):
            tp[k] = -1
            continue
        if len(gt) and ious[k].max() >= iou:  # a duplicate of a matched person
            tp[k] = 0
            continue
        tp[k] = 0
    return ImageResult(det_scores, tp, hit, len(gt))


def average_precision(results: list[ImageResult]) -> float:
    """All-point interpolated AP over a data set (VOC 2010+)."""
    scores = np.concatenate([r.scores for r in results]) if results else np.zeros(0)
    tp = np.concatenate([r.tp for r in results]) if results else np.zeros(0)
    n_gt = sum(r.n_gt for r in results)
    keep = tp >= 0
    scores, tp = scores[keep], tp[keep]
    if n_gt == 0:
        return float("nan")
    order = np.argsort(-scores, kind="stable")
    tp = tp[order].astype(np.float64)
    ctp = np.cumsum(tp)
    cfp = np.cumsum(1 - tp)
    rec = ctp / n_gt
    prec = ctp / np.maximum(ctp + cfp, 1e-9)
    mrec = np.concatenate([[0.0], rec, [1.0]])
    mpre = np.concatenate([[1.0], prec, [0.0]])
    for i in range(len(mpre) - 2, -1, -1):
        mpre[i] = max(mpre[i], mpre[i + 1])
    idx = np.where(mrec[1:] != mrec[:-1])[0]
    return float(np.sum((mrec[idx + 1] - mrec[idx]) * mpre[idx + 1]))


def evaluate(detector, ds, threshold: float, min_height: float = MIN_HEIGHT, min_visible: float = MIN_VISIBLE) -> dict:
    """Metrics of ``detector`` (its own threshold should be low, e.g. 0.05, for AP) on a DetDataset."""
    all_res, thr_res, v30_res = [], [], []
    border_hit = border_n = 0
    times = []
    preds = []
    for i in range(len(ds)):
        sel = ds.img == i
        boxes, ign, dist, border = ds.boxes[sel], ds.ignore[sel], ds.distance[sel], ds.border[sel]
        h = boxes[:, 3] - boxes[:, 1]
        pos30 = ~ign & (h >= min_height)  # the training labels' positives (>= 30 % visible)
        pos = pos30 & (ds.visible[sel] >= min_visible)
        gt, ignore = boxes[pos], boxes[~pos]
        t0 = time.perf_counter()
        dets = detector.detect(ds.images[i])
        times.append(time.perf_counter() - t0)
        db = np.array([d.box for d in dets], np.float64).reshape(-1, 4)
        dsc = np.array([d.score for d in dets], np.float64)
        preds.append((db, dsc))
        all_res.append(match_image(db, dsc, gt, ignore))
        v30_res.append(match_image(db, dsc, boxes[pos30], boxes[~pos30]))
        k = dsc >= threshold
        thr_res.append(match_image(db[k], dsc[k], gt, ignore))
        # border-cut people close to the robot, at the default threshold
        bsel = ~ign & border & (dist >= 0.5) & (dist <= 1.0)
        if bsel.any():
            r = match_image(db[k], dsc[k], boxes[bsel], boxes[~bsel & ign])
            border_hit += int(r.gt_hit.sum())
            border_n += int(bsel.sum())
    tp = sum(int((r.tp == 1).sum()) for r in thr_res)
    fp = sum(int((r.tp == 0).sum()) for r in thr_res)
    n_gt = sum(r.n_gt for r in thr_res)
    return {
        "AP50": average_precision(all_res),
        "AP50_visible30": average_precision(v30_res),
        "precision": tp / max(tp + fp, 1),
        "recall": tp / max(n_gt, 1),
        "recall_border_close": border_hit / border_n if border_n else float("nan"),
        "n_images": len(ds),
        "n_people": n_gt,
        "n_people_visible30": sum(r.n_gt for r in v30_res),
        "n_border_close": border_n,
        "threshold": threshold,
        "min_height_px": min_height,
        "min_visible": min_visible,
        "ms_per_image": 1000.0 * float(np.median(times)) if times else float("nan"),
        "_preds": preds,
    }
