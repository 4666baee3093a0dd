"""Scoring tracker output against the sequences' ground truth.

Standard metrics (MOTA, IDF1, ID switches from motmetrics; HOTA from TrackEval), the target's fate
(``target_kept_rate``) and identity by truth per frame (:mod:`follower.eval.identity`: whom the
tracker's target box covers in each frame, wrong-person frames, hijacks).
"""

from __future__ import annotations

import numpy as np

from follower.eval import identity
from follower.eval.tracking.run import SequenceResult
from follower.eval.tracking.sequence import FPS, KINDS, TrackingSequence
from follower.perception.tracker import iou_matrix


def _iou(a, b) -> np.ndarray:
    return iou_matrix(np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4))


def target_kept(seq: TrackingSequence, res: SequenceResult, window: int = int(FPS)) -> tuple[bool, int]:
    """(kept at the end, frames where the tracker's target box was on another person, IoU >= 0.5).

    Kept: the last target box the tracker reported is on the ground-truth target (IoU >= 0.5),
    and it was reported within the final ``window`` frames unless the ground-truth target was
    hidden (< 50 % visible) throughout them. A single missed detection at the end does not count.
    """
    wrong = 0
    last_k = None
    for k in range(len(seq)):
        tb = res.target_boxes[k]
        if tb is None:
            continue
        last_k = k
        gid, gbox = seq.truth(k, 0.0)
        if len(gid):
            iou = _iou(tb, gbox)[0]
            j = int(np.argmax(iou))
            if iou[j] >= 0.5 and gid[j] != seq.target_id:
                wrong += 1
    if last_k is None:
        return False, wrong
    n = len(seq)
    visible_late = any(seq.target_id in seq.truth(k, 0.5)[0].tolist() for k in range(max(0, n - window), n))
    if last_k < n - window and visible_late:
        return False, wrong
    gid, gbox = seq.truth(last_k, 0.0)
    if seq.target_id not in gid.tolist():
        return False, wrong
    ok = _iou(res.target_boxes[last_k], gbox[gid.tolist().index(seq.target_id)])[0, 0] >= 0.5
    return bool(ok), wrong


def sequence_identity(seq: TrackingSequence, res: SequenceResult) -> dict:
    """Identity by truth in every frame of one sequence (every person with a visible pixel counts)."""
    log = identity.IdentityLog(1.0 / FPS)
    for k in range(len(seq)):
        gid, gbox = seq.truth(k, 0.0)
        log.add(float(seq.t[k]), res.target_boxes[k], gid.tolist(), gbox, seq.target_id)
    out = log.summary()
    out["target_id_switches"] = identity.id_switches(res.target_ids)
    out["lookalike_taken"] = bool(set(out["wrong_people"]) & set(np.asarray(seq.lookalike_ids).tolist()))
    return out


def _hota(seqs: list[TrackingSequence], results: list[SequenceResult]) -> float | None:
    try:
        from trackeval.metrics import HOTA  # lazy: optional package
    except ImportError:
        return None
    metric = HOTA()
    per_seq = {}
    for seq, res in zip(seqs, results):
        gt_map: dict[int, int] = {}
        tr_map: dict[int, int] = {}
        gt_ids, tr_ids, sims = [], [], []
        n_gt = n_tr = 0
        for k in range(len(seq)):
            gid, gbox = seq.truth(k)
            hid, hbox = res.hyp[k]
            g = np.array([gt_map.setdefault(int(i), len(gt_map)) for i in gid], dtype=int)
            h = np.array([tr_map.setdefault(int(i), len(tr_map)) for i in hid], dtype=int)
            gt_ids.append(g)
            tr_ids.append(h)
            sims.append(_iou(gbox, hbox))
            n_gt += len(g)
            n_tr += len(h)
        data = {
            "num_timesteps": len(seq), "num_gt_ids": len(gt_map), "num_tracker_ids": len(tr_map),
            "num_gt_dets": n_gt, "num_tracker_dets": n_tr, "gt_ids": gt_ids, "tracker_ids": tr_ids,
            "similarity_scores": sims,
        }
        per_seq[seq.name] = metric.eval_sequence(data)
    combined = metric.combine_sequences(per_seq)
    return float(np.mean(combined["HOTA"]))


def score(seqs: list[TrackingSequence], results: list[SequenceResult]) -> dict:
    """Standard metrics over all sequences (motmetrics for MOTA/IDF1/switches, TrackEval for HOTA)."""
    import motmetrics as mm  # lazy: slow to import (pandas)

    accs, names = [], []
    for seq, res in zip(seqs, results):
        acc = mm.MOTAccumulator(auto_id=True)
        for k in range(len(seq)):
            gid, gbox = seq.truth(k)
            hid, hbox = res.hyp[k]
            dist = 1.0 - _iou(gbox, hbox)
            dist[dist > 0.5] = np.nan
            acc.update(gid.tolist(), hid.tolist(), dist)
        accs.append(acc)
        names.append(seq.name)
    mh = mm.metrics.create()
    summary = mh.compute_many(accs, names=names, metrics=["mota", "idf1", "num_switches", "motp"], generate_overall=True)
    overall = summary.loc["OVERALL"]
    kept = [target_kept(s, r) for s, r in zip(seqs, results)]
    idents = [sequence_identity(s, r) for s, r in zip(seqs, results)]
    ms = np.concatenate([r.ms for r in results])
    cpu = np.concatenate([r.cpu_ms for r in results])
    hota = _hota(seqs, results)
    per_kind: dict[str, dict] = {}
    for kind in KINDS:
        idx = [i for i, s in enumerate(seqs) if s.kind == kind]
        if idx:
            per_kind[kind] = {
                "sequences": len(idx),
                "target_kept_rate": float(np.mean([kept[i][0] for i in idx])),
                "id_switches": int(sum(int(summary.loc[names[i], "num_switches"]) for i in idx)),
                **identity.combine([idents[i] for i in idx]),
                "target_id_switches": int(sum(idents[i]["target_id_switches"] for i in idx)),
            }
    ident = identity.combine(idents)
    return {
        "HOTA": hota,
        "HOTA_note": None if hota is not None else "TrackEval not installed (pip install trackeval): HOTA not computed",
        "MOTA": float(overall["mota"]),
        "IDF1": float(overall["idf1"]),
        "id_switches": int(overall["num_switches"]),
        "target_kept_rate": float(np.mean([k for k, _ in kept])),
        "target_taken_frames": int(sum(w for _, w in kept)),
        **ident,
        "target_id_switches": int(sum(i["target_id_switches"] for i in idents)),
        "hijacked_sequences": [s.name for s, i in zip(seqs, idents) if i["hijacks"]],
        "lookalike_taken_sequences": [s.name for s, i in zip(seqs, idents) if i["lookalike_taken"]],
        "crossers": int(sum(s.crossers for s in seqs)),
        "lookalike_people": int(sum(len(s.lookalike_ids) for s in seqs)),
        "identity_rule": identity.RULE,
        "ms_per_frame": float(ms.mean()),
        "ms_per_frame_p95": float(np.percentile(ms, 95)),
        "cpu_ms_per_frame": float(cpu.mean()),
        "sequences": len(seqs),
        "frames": int(sum(len(s) for s in seqs)),
        "per_kind": per_kind,
        "lost_sequences": [s.name for s, (k, _) in zip(seqs, kept) if not k],
        "id_switches_by_sequence": {n: int(summary.loc[n, "num_switches"]) for n in names if int(summary.loc[n, "num_switches"])},
    }
