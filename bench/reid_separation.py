"""Re-id separation: same-person vs different-person cosine distances and ROC AUC.

Two sources of labelled crops:

* ``sim``: held-out simulator identities (``render_reid_data`` with a seed the training never
  uses), a third of them look-alikes of another identity (the AUC of look-alike pairs is the
  hard figure).
* ``real``: a real pedestrian video (Debian's ``opencv-doc`` ships ``vtest.avi``:
  ``apt-get download opencv-doc && dpkg -x opencv-doc_*.deb /tmp/ocvdoc``). OpenCV's HOG people
  detector gives boxes; detections linked frame to frame by a strict IoU (> 0.6, unambiguous)
  form short tracklets. Same-person pairs: two crops of one tracklet at least 10 frames apart.
  Different-person pairs: two non-overlapping detections of the same frame. (The linking can be
  wrong where people cross; the strict, one-to-one rule keeps that rare.)

    .venv/bin/python bench/reid_separation.py --video /tmp/ocvdoc/.../vtest.avi --models models/reid.onnx other.onnx

Prints, per embedder (each ONNX model, the histogram, and each model + histogram), the mean
same / different distance, ROC AUC, and the fraction of different pairs under 0.25 / 0.35.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np

from follower.perception.reid import HistogramEmbedder, OnnxEmbedder, PartColourEmbedder
from follower.perception.tracker import iou_matrix


def roc_auc(same: np.ndarray, diff: np.ndarray) -> float:
    """P(a different-person distance > a same-person distance), ties half."""
    if len(same) == 0 or len(diff) == 0:
        return float("nan")
    allv = np.r_[same, diff]
    ranks = np.argsort(np.argsort(allv, kind="mergesort"), kind="mergesort") + 1.0
    # average ranks for ties
    _, inv, cnt = np.unique(allv, return_inverse=True, return_counts=True)
    sums = np.bincount(inv, weights=ranks)
    ranks = (sums / cnt)[inv]
    r_diff = ranks[len(same):].sum()
    return float((r_diff - len(diff) * (len(diff) + 1) / 2) / (len(same) * len(diff)))


def real_crops(video: Path, frames: int, step: int, cache: Path | None):
    if cache is not None and cache.exists():
        z = np.load(cache)
        return z["images"], z["boxes"], z["frame"], z["tracklet"]
    cap = cv2.VideoCapture(str(video))
    hog = cv2.HOGDescriptor()
    hog.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
    crops, boxes, frame_of, tracklet = [], [], [], []
    prev_boxes, prev_ids = np.zeros((0, 4)), []
    next_tid = 0
    for k in range(frames):
        ok, bgr = cap.read()
        if not ok:
            break
        if k % step:
            continue
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        rects, weights = hog.detectMultiScale(bgr, winStride=(8, 8), padding=(8, 8), scale=1.05)
        b = np.array([[x, y, x + w, y + h] for (x, y, w, h), s in zip(rects, np.ravel(weights)) if s > 0.5], dtype=np.float64).reshape(-1, 4)
        iou = iou_matrix(b, prev_boxes)
        ids = []
        for i in range(len(b)):
            j = int(np.argmax(iou[i])) if iou.shape[1] else -1
            if j >= 0 and iou[i, j] > 0.6 and np.count_nonzero(iou[i] > 0.3) == 1 and np.count_nonzero(iou[:, j] > 0.3) == 1:
                ids.append(prev_ids[j])
            else:
                ids.append(next_tid)
                next_tid += 1
        for i in range(len(b)):
            x1, y1, x2, y2 = b[i]
            # HOG boxes have a margin around the person: shrink to the body (as a CNN detector's)
            w, h = x2 - x1, y2 - y1
            bb = (x1 + 0.2 * w, y1 + 0.1 * h, x2 - 0.2 * w, y2 - 0.05 * h)
            c = rgb[int(bb[1]) : int(bb[3]), int(bb[0]) : int(bb[2])]
            crops.append(cv2.resize(c, (32, 64), interpolation=cv2.INTER_AREA))
            boxes.append(bb)
            frame_of.append(k)
            tracklet.append(ids[i])
        prev_boxes, prev_ids = b, ids
    out = (np.stack(crops), np.array(boxes), np.array(frame_of), np.array(tracklet))
    if cache is not None:
        np.savez_compressed(cache, images=out[0], boxes=out[1], frame=out[2], tracklet=out[3])
    return out


def real_pairs(boxes, frame, tracklet, rng, max_pairs=4000):
    same, diff = [], []
    for t in np.unique(tracklet):
        idx = np.nonzero(tracklet == t)[0]
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                if frame[idx[b]] - frame[idx[a]] >= 10:
                    same.append((idx[a], idx[b]))
    for f in np.unique(frame):
        idx = np.nonzero(frame == f)[0]
        if len(idx) < 2:
            continue
        iou = iou_matrix(boxes[idx], boxes[idx])
        for a in range(len(idx)):
            for b in range(a + 1, len(idx)):
                if iou[a, b] == 0.0:
                    diff.append((idx[a], idx[b]))
    same, diff = np.array(same).reshape(-1, 2), np.array(diff).reshape(-1, 2)
    if len(same) > max_pairs:
        same = same[rng.choice(len(same), max_pairs, replace=False)]
    if len(diff) > max_pairs:
        diff = diff[rng.choice(len(diff), max_pairs, replace=False)]
    return same, diff


def embed_all(emb, crops):
    return np.concatenate([emb.embed(c, [(0, 0, c.shape[1], c.shape[0])]) for c in crops])


def report(name, feats, same, diff, extra=None):
    d = lambda p: 1.0 - np.einsum("nd,nd->n", feats[p[:, 0]], feats[p[:, 1]])
    ds, dd = d(same), d(diff)
    row = {
        "same": round(float(ds.mean()), 3), "different": round(float(dd.mean()), 3), "auc": round(roc_auc(ds, dd), 3),
        "diff<0.25": round(float(np.mean(dd < 0.25)), 3), "diff<0.35": round(float(np.mean(dd < 0.35)), 3),
        "same<0.25": round(float(np.mean(ds < 0.25)), 3),
    }
    if extra is not None:
        row.update(extra)
    print(f"{name:40s} " + " ".join(f"{k} {v}" for k, v in row.items()))
    return row


def sim_set(n_ids: int, views: int, seed: int, cache: Path | None):
    if cache is not None and cache.exists():
        z = np.load(cache, allow_pickle=True)
        return z["crops"], z["labels"], z["lookalike"].item()
    from follower.training.reid import center_crops, render_reid_data

    data = render_reid_data(n_ids, views, seed, log=lambda s: None)
    crops = center_crops(data.crops)
    if cache is not None:
        np.savez_compressed(cache, crops=crops, labels=data.labels, lookalike=np.array(data.lookalike_of, dtype=object))
    return crops, data.labels, data.lookalike_of


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--models", nargs="*", default=["models/reid.onnx"])
    ap.add_argument("--video", type=Path, default=None)
    ap.add_argument("--frames", type=int, default=700)
    ap.add_argument("--step", type=int, default=2)
    ap.add_argument("--sim-ids", type=int, default=40)
    ap.add_argument("--sim-seed", type=int, default=1000)  # training uses seed 0's stream
    ap.add_argument("--cache", type=Path, default=Path("/tmp/reid_sep"))
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    args.cache.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    embedders = {Path(m).stem if Path(m).stem != "reid" else str(m): OnnxEmbedder(m) for m in args.models}
    embedders["histogram"] = HistogramEmbedder()
    for m in args.models:
        embedders[f"{m}+parts"] = PartColourEmbedder(OnnxEmbedder(m))
    results: dict = {}
    crops, labels, like = sim_set(args.sim_ids, 8, args.sim_seed, args.cache / f"sim_{args.sim_ids}_{args.sim_seed}.npz")
    same = np.array([(a, b) for a in range(len(labels)) for b in range(a + 1, len(labels)) if labels[a] == labels[b]])
    diff_all = np.array([(a, b) for a in range(len(labels)) for b in range(a + 1, len(labels)) if labels[a] != labels[b]])
    look = np.array([(a, b) for a, b in diff_all if like.get(int(labels[a])) == int(labels[b]) or like.get(int(labels[b])) == int(labels[a])]).reshape(-1, 2)
    print(f"sim: {len(crops)} crops of {len(np.unique(labels))} held-out identities, {len(same)} same, {len(diff_all)} different ({len(look)} look-alike) pairs")
    results["sim"] = {}
    for name, emb in embedders.items():
        f = embed_all(emb, crops)
        r = report(f"sim {name}", f, same, diff_all)
        r["lookalike_auc"] = report(f"sim {name} (look-alike pairs)", f, same, look)["auc"]
        results["sim"][name] = r
    if args.video is not None:
        imgs, boxes, frame, tracklet = real_crops(args.video, args.frames, args.step, args.cache / f"real_{args.frames}_{args.step}.npz")
        same_r, diff_r = real_pairs(boxes, frame, tracklet, rng)
        print(f"real: {len(imgs)} HOG crops, {len(np.unique(tracklet))} tracklets, {len(same_r)} same, {len(diff_r)} different pairs")
        results["real"] = {}
        for name, emb in embedders.items():
            results["real"][name] = report(f"real {name}", embed_all(emb, imgs), same_r, diff_r)
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
