"""Noisy detections made from the ground-truth boxes (the ``--boxes noisy-truth`` mode)."""

from __future__ import annotations

import numpy as np

from follower.eval.tracking.sequence import GT_MIN_VISIBLE


def noisy_detections(k: int, gts: list[tuple[int, tuple, float]], rng: np.random.Generator, W: int, H: int) -> list[list[float]]:
    """Rows ``[frame, x1, y1, x2, y2, score]``: jitter, misses (more when occluded), a rare false positive."""
    out = []
    for _, box, vis in gts:
        if vis < GT_MIN_VISIBLE:
            continue
        miss = 0.04 if vis > 0.6 else 0.2
        if rng.random() < miss:
            continue
        x1, y1, x2, y2 = box
        w, h = x2 - x1, y2 - y1
        j = rng.normal(0.0, 1.0, 4) * np.array([0.04 * w, 0.025 * h, 0.04 * w, 0.025 * h])
        b = np.clip([x1 + j[0], y1 + j[1], x2 + j[2], y2 + j[3]], [0, 0, 0, 0], [W, H, W, H])
        if b[2] - b[0] < 3 or b[3] - b[1] < 6:
            continue
        score = float(np.clip(0.5 + 0.45 * vis + rng.normal(0, 0.06), 0.3, 0.99))
        out.append([k, *b.tolist(), score])
    if rng.random() < 0.03:  # a false positive of a person's size
        h = float(rng.uniform(40, 160))
        x, y = float(rng.uniform(0, W - 0.4 * h)), float(rng.uniform(0, max(1.0, H - h)))
        out.append([k, x, y, x + 0.4 * h, min(H, y + h), float(rng.uniform(0.35, 0.55))])
    return out
