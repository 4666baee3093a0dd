"""Tracking evaluation on scripted simulator sequences (``follower eval tracking``).

Each sequence is 8 s at 15 fps in a room: a target (locked at the start) and 1-3 other people, one
of four kinds cycling with the index (crossing, occlusion, turn, lookalike; :mod:`.scenes`). In
half the non-turn sequences the head follows the target as the app would (more ego-motion).
``lookalike_fraction`` makes a fraction of the crossers look-alikes of the target (clothes within
CIE76 ΔE < 15, same height).

The seams, one module each:

* :mod:`.scenes` scene scripting (room, people, robot motion);
* :mod:`.generate` rendering it in the simulator into a sequence, and the cache of sequences;
* :mod:`.detections` noisy detections from the truth boxes;
* :mod:`.sequence` the sequence and its ``.npz`` file (JPEG frames, ego-motion, ground truth
  boxes from the segmentation with visible fraction, detections);
* :mod:`.run` feeding a sequence to a tracker;
* :mod:`.scoring` MOTA, IDF1 and ID switches (motmetrics), HOTA (TrackEval), ``target_kept_rate``,
  and identity by truth per frame (``wrong_person_ticks``, ``wrong_person_s``, ``hijacks``,
  ``target_id_switches``; :mod:`follower.eval.identity`);
* :mod:`.timing` the tracker's cost in a crowd.

**Detections** are the truth boxes with noise unless a project detector is given, in which case
it runs on the stored frames.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

from follower.config import Profile
from follower.errors import ConfigError
from follower.eval.tracking.detections import noisy_detections
from follower.eval.tracking.generate import ensure_sequences, generate_sequence
from follower.eval.tracking.run import SequenceResult, TrackerLike, run_sequence
from follower.eval.tracking.scenes import script_scene
from follower.eval.tracking.scoring import score, sequence_identity, target_kept
from follower.eval.tracking.sequence import (
    FORMAT_VERSION,
    FPS,
    GT_MIN_VISIBLE,
    KINDS,
    SEQ_SECONDS,
    TrackingSequence,
    load_sequence,
    save_sequence,
)
from follower.eval.tracking.timing import time_tracking
from follower.perception.reid import make_embedder
from follower.perception.tracker import Tracker

SUMMARY_KEYS = ("HOTA", "MOTA", "IDF1", "id_switches", "target_kept_rate", "wrong_person_ticks", "wrong_person_s", "hijacks",
                "target_id_switches", "ms_per_frame")


def eval_tracking(
    sequences: int = 50,
    seed: int = 0,
    out: Path = Path("runs/eval_tracking"),
    profile: Profile | None = None,
    embedder: str | None = None,
    detector: Any | None = None,
    use_ego: bool = True,
    log: Callable[[str], None] = print,
    lookalike_fraction: float = 0.0,
    depth: bool = True,
) -> dict:
    """Generate/reuse ``sequences`` sequences under ``out/sequences``, track, write ``out/metrics.json``.

    ``embedder`` overrides ``profile.tracker.embedder`` (``cnn`` or ``histogram``); ``detector`` (a
    project Detector) replaces the noisy truth boxes. ``depth``: detections carry their
    odometry-frame positions (:func:`~follower.eval.tracking.run.with_positions`).
    """
    if not 0.0 <= lookalike_fraction <= 1.0:
        raise ConfigError(f"lookalike fraction must be in [0, 1], got {lookalike_fraction}")
    profile = profile or Profile()
    cfg = profile.tracker if embedder is None else profile.tracker.model_copy(update={"embedder": embedder})
    out = Path(out)
    paths = ensure_sequences(sequences, seed, out / "sequences", profile, log, lookalike_fraction)
    emb = make_embedder(cfg, profile.resolve)
    seqs, results = [], []
    for i, p in enumerate(paths):
        seq = load_sequence(p)
        trk = Tracker(cfg, emb, seq.camera, auto_lock=False)
        seqs.append(seq)
        results.append(run_sequence(seq, trk, detector, use_ego, depth=depth, seed=seed * 1000 + i))
    metrics = score(seqs, results)
    metrics.update({
        "seed": seed,
        "embedder": cfg.embedder,
        "detections": "project detector" if detector is not None else "ground-truth boxes with noise",
        "ego_motion_compensation": use_ego,
        "lookalike_fraction": lookalike_fraction,
        "depth": "truth + 3 cm noise, 5 % missing (run.with_positions)" if depth else None,
        "looked_around": "every frame while the target is lost (the scripted camera sees the whole scene)",
    })
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    log(json.dumps({k: metrics[k] for k in SUMMARY_KEYS}))
    return metrics


__all__ = [
    "FORMAT_VERSION", "FPS", "GT_MIN_VISIBLE", "KINDS", "SEQ_SECONDS", "SequenceResult", "TrackerLike", "TrackingSequence",
    "ensure_sequences", "eval_tracking", "generate_sequence", "load_sequence", "noisy_detections", "run_sequence",
    "save_sequence", "score", "script_scene", "sequence_identity", "target_kept", "time_tracking",
]
