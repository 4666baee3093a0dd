"""Tracker cost with five people in view (``bench``-style timing on a crowd sequence)."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from follower.config import Profile
from follower.eval.tracking.generate import generate_sequence
from follower.perception.reid import make_embedder
from follower.perception.tracker import EgoMotion, Tracker


def time_tracking(seconds: float = 10.0, seed: int = 0, profile: Profile | None = None, log: Callable[[str], None] = print) -> dict:
    """Tracker cost with five people in view at 320x240 (target + 4 walkers), per embedder.

    Wall time (``ms``) and this thread's CPU time (``cpu_ms``, a fairer number on a shared
    machine), mean and 95th percentile, and how many crops were embedded per frame.
    """
    profile = profile or Profile()
    seq = generate_sequence(0, seed, profile, kind="crowd", seconds=seconds)
    out: dict[str, Any] = {"frames": len(seq), "detections_per_frame": float(len(seq.dets) / len(seq))}
    images = [seq.image(k) for k in range(len(seq))]
    for name in ("histogram", "cnn"):
        cfg = profile.tracker.model_copy(update={"embedder": name})
        try:
            emb = make_embedder(cfg, profile.resolve)
        except Exception as e:  # no model file: report and go on
            out[name] = {"error": str(e)}
            continue
        trk = Tracker(cfg, emb, seq.camera)
        ms, cpu, crops = [], [], []
        for k in range(len(seq)):
            dets = seq.detections(k)
            t0, c0 = time.perf_counter(), time.thread_time()
            trk.update(dets, images[k], float(seq.t[k]), EgoMotion(*seq.ego[k]))
            ms.append((time.perf_counter() - t0) * 1e3)
            cpu.append((time.thread_time() - c0) * 1e3)
            crops.append(trk.embedded_last)
        out[name] = {
            "ms": float(np.mean(ms)), "ms_p95": float(np.percentile(ms, 95)),
            "cpu_ms": float(np.mean(cpu)), "cpu_ms_p95": float(np.percentile(cpu, 95)),
            "crops_embedded_per_frame": float(np.mean(crops)),
        }
    log(json.dumps(out))
    return out
