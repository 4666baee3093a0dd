"""Detector evaluation on held-out simulator renders: AP50, precision/recall, border-cut recall, speed.

``eval_detector`` renders a split the training never saw (other seeds, so other layouts, clothing
and poses), runs the ONNX detector over it and writes ``metrics.json`` and a PNG grid of
predictions. Matching is VOC-style at IoU 0.5; people under ``min_height`` px and mostly hidden
people (under ``min_visible`` of the body visible) are *ignore* regions: a detection on them is
neither a hit nor a false alarm. The cut follows the pedestrian benchmarks' "reasonable" setting
(Caltech, CityPersons: at least 50 px tall and 65 % visible), here less strict on both counts.
``AP50_visible30`` also counts the people 30-50 % visible (the training labels' cut).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

MIN_HEIGHT = 40.0
MIN_VISIBLE = 0.5  # under half the body visible: "mostly hidden", an ignore region


def iou_matrix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    a = np.asarray(a, np.float64).reshape(-1, 4)
    b = np.asarray(b, np.float64).reshape(-1, 4)
    ix = np.maximum(0, np.minimum(a[:, None, 2], b[None, :, 2]) - np.maximum(a[:, None, 0], b[None, :, 0]))
    iy = np.maximum(0, np.minimum(a[:, None, 3], b[None, :, 3]) - np.maximum(a[:, None, 1], b[None, :, 1]))
    inter = ix * iy
    aa = (a[:, 2] - a[:, 0]) * (a[:, 3] - a[:, 1])
    ab = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1])
    return inter / np.maximum(aa[:, None] + ab[None, :] - inter, 1e-9)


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


def save_grid(ds, preds: list, path: Path, threshold: float, n: int = 24, cols: int = 6) -> None:
    """A PNG of predictions (green: score ≥ threshold) over ground truth (blue; ignore: grey)."""
    import cv2

    idx = np.linspace(0, len(ds) - 1, min(n, len(ds))).astype(int)
    tiles = []
    for i in idx:
        im = ds.images[i].copy()
        sel = ds.img == i
        for b, ig in zip(ds.boxes[sel], ds.ignore[sel]):
            x1, y1, x2, y2 = (int(round(v)) for v in b)
            cv2.rectangle(im, (x1, y1), (x2 - 1, y2 - 1), (150, 150, 150) if ig else (60, 60, 255), 1)
        db, dsc = preds[i]
        for b, s in zip(db, dsc):
            if s < threshold:
                continue
            x1, y1, x2, y2 = (int(round(v)) for v in b)
            cv2.rectangle(im, (x1, y1), (x2 - 1, y2 - 1), (0, 255, 0), 2)
            cv2.putText(im, f"{s:.2f}", (x1 + 2, max(10, y1 + 12)), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 0), 1)
        tiles.append(im)
    while len(tiles) % cols:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.concatenate(tiles[r : r + cols], axis=1) for r in range(0, len(tiles), cols)]
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(np.concatenate(rows, axis=0), cv2.COLOR_RGB2BGR))


def eval_detector(
    images: int = 500,
    seed: int = 0,
    out: Path = Path("out/eval/detector"),
    model: Path = Path("models/detector.onnx"),
    threshold: float | None = None,
    progress: bool = True,
) -> dict:
    """Render ``images`` held-out images, evaluate ``model``, write ``out/metrics.json`` + ``out/predictions.png``."""
    from follower.config import REPO_ROOT, DetectorConfig
    from follower.perception.detector import CenterNetOnnxDetector
    from follower.training.detector_data import generate

    out = Path(out)
    model = Path(model) if Path(model).is_absolute() else REPO_ROOT / model
    thr = DetectorConfig().score_threshold if threshold is None else float(threshold)
    ds = generate(images, seed=seed, split="eval", progress=progress)
    det = CenterNetOnnxDetector(model, score_threshold=0.05, threads=1)
    m = evaluate(det, ds, thr)
    preds = m.pop("_preds")
    # speed: a steady-state median over the set, the detector's own threshold (as deployed)
    fast = CenterNetOnnxDetector(model, score_threshold=thr, threads=1)
    for im in ds.images[:10]:
        fast.detect(im)
    t = []
    for im in ds.images[: min(200, len(ds))]:
        t0 = time.perf_counter()
        fast.detect(im)
        t.append(time.perf_counter() - t0)
    m["ms_per_image"] = 1000.0 * float(np.median(t))
    m["model"] = str(model)
    m["seed"] = seed
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
    save_grid(ds, preds, out / "predictions.png", thr)
    return m
