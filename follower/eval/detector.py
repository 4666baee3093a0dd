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
from pathlib import Path

import cv2
import numpy as np

from follower.config import REPO_ROOT, DetectorConfig
from follower.perception.detector import CenterNetOnnxDetector
from follower.training.detector_data import generate
from follower.training.detector_metrics import evaluate


def save_grid(ds, preds: list, path: Path, threshold: float, n: int = 24, cols: int = 6) -> None:
    """A PNG of predictions (green: score ≥ threshold) over ground truth (blue; ignore: grey)."""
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
