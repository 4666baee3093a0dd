"""This project's tracker against boxmot's ByteTrack, OC-SORT, BoT-SORT and StrongSORT.

Same simulator sequences, same detections (``follower.eval.tracking``), same appearance embedder
for the trackers that use one (this project's, so nothing is downloaded), one table of HOTA /
IDF1 / ID switches / target kept / ms per frame.

boxmot is a benchmark-only dependency, pinned to 25.0.0. Installing it into the project's venv
would replace filterpy, click and opencv, so install it beside it, without dependencies::

    .venv/bin/pip install --no-deps --target .venv/boxmot-bench boxmot==25.0.0 lapx
    .venv/bin/python bench/trackers.py --sequences 52 --out runs/bench_trackers [--boxes detector]

(the script puts ``.venv/boxmot-bench`` on ``sys.path``; boxmot imports torchvision lazily and
its trackers run without it). BLAS/torch are single-threaded, as on the robot's 2 cores.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
BOXMOT_DIR = ROOT / ".venv" / "boxmot-bench"
if BOXMOT_DIR.is_dir():
    sys.path.append(str(BOXMOT_DIR))

import numpy as np  # noqa: E402

from follower.config import Profile  # noqa: E402
from follower.eval.tracking import ensure_sequences, load_sequence, run_sequence, score  # noqa: E402
from follower.perception.reid import Embedder, make_embedder  # noqa: E402
from follower.perception.tracker import Tracker  # noqa: E402
from follower.types import Track  # noqa: E402


class ReidAdapter:
    """This project's embedder behind boxmot's ``get_features(xyxy, image_bgr)``."""

    def __init__(self, embedder: Embedder) -> None:
        self.embedder = embedder

    def get_features(self, xyxys: np.ndarray, img: np.ndarray) -> np.ndarray:
        boxes = [tuple(float(v) for v in b[:4]) for b in np.asarray(xyxys).reshape(-1, 4)]
        return self.embedder.embed(np.ascontiguousarray(img[:, :, ::-1]), boxes)


class BoxmotTracker:
    """A boxmot tracker behind this project's tracker interface (the target is a fixed id)."""

    def __init__(self, tracker) -> None:
        self.tracker = tracker
        self.target_id: int | None = None
        self._last: list[Track] = []

    def update(self, detections, image, t, ego=None) -> list[Track]:
        dets = np.array([[*d.box, d.score, 0.0] for d in detections], dtype=np.float32).reshape(-1, 6)
        out = self.tracker.update(dets, np.ascontiguousarray(image[:, :, ::-1]))
        out = np.asarray(out).reshape(-1, out.shape[1] if np.ndim(out) == 2 and len(out) else 8)
        self._last = [Track(int(r[4]), (float(r[0]), float(r[1]), float(r[2]), float(r[3])), float(r[5])) for r in out]
        return self._last

    def lock(self, track_id: int) -> None:
        self.target_id = track_id

    def target(self) -> Track | None:
        return next((tr for tr in self._last if tr.track_id == self.target_id), None)


def boxmot_factories(embedder: Embedder) -> dict:
    import boxmot

    reid = ReidAdapter(embedder)
    common = {"min_hits": 3, "max_age": 45}
    return {
        "boxmot ByteTrack": lambda: boxmot.ByteTrack(frame_rate=15, **common),
        "boxmot OC-SORT": lambda: boxmot.OcSort(**common),
        "boxmot BoT-SORT": lambda: boxmot.BotSort(reid_model=reid, frame_rate=15, cmc_method="ecc", **common),
        "boxmot StrongSORT": lambda: boxmot.StrongSort(reid_model=reid, **common),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sequences", type=int, default=52)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("runs/bench_trackers"))
    ap.add_argument("--embedder", choices=["cnn", "histogram"], default=None)
    ap.add_argument("--only", default="", help="comma-separated substrings of tracker names to run")
    ap.add_argument("--boxes", choices=["noisy-truth", "detector"], default="noisy-truth",
                    help="detections for every tracker: segmentation boxes with noise, or the project's CNN detector")
    ap.add_argument("--sequence-dir", type=Path, default=None, help="where the sequences are (or go); default OUT/sequences")
    ap.add_argument("--json", type=Path, default=None, help="also write the table as JSON here (what `make bench` passes)")
    args = ap.parse_args()
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass
    profile = Profile()
    cfg = profile.tracker if args.embedder is None else profile.tracker.model_copy(update={"embedder": args.embedder})
    embedder = make_embedder(cfg, profile.resolve)
    seq_dir = args.sequence_dir or args.out / "sequences"
    detector = None
    if args.boxes == "detector":
        from follower.perception.detector import make_detector

        detector = make_detector(profile.detector, profile.resolve, threads=1)
    seqs = [load_sequence(p) for p in ensure_sequences(args.sequences, args.seed, seq_dir, profile)]
    factories = {"follower (this project)": None}
    try:
        factories.update(boxmot_factories(embedder))
    except ImportError as e:
        print(f"boxmot not importable ({e}); see the module docstring to install it. Only this project's tracker runs.")
    only = [s.strip().lower() for s in args.only.split(",") if s.strip()]
    rows = {}
    for name, make in factories.items():
        if only and not any(o in name.lower() for o in only):
            continue
        t0 = time.perf_counter()
        results = []
        for seq in seqs:
            trk = Tracker(cfg, embedder, seq.camera, auto_lock=False) if make is None else BoxmotTracker(make())
            results.append(run_sequence(seq, trk, detector))
        m = score(seqs, results)
        m["wall_s"] = time.perf_counter() - t0
        rows[name] = m
        print(f"{name}: done in {m['wall_s']:.0f} s", flush=True)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench.json").write_text(json.dumps(rows, indent=2))
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"sequences": len(seqs), "boxes": args.boxes, "embedder": cfg.embedder, "rows": rows}, indent=2) + "\n")
    hdr = f"{'tracker':26s} {'HOTA':>6s} {'IDF1':>6s} {'MOTA':>6s} {'IDsw':>5s} {'kept':>5s} {'ms/frame':>9s} {'cpu ms':>7s}"
    print(f"\n{len(seqs)} sequences, {sum(len(s) for s in seqs)} frames, embedder {cfg.embedder}, detections: {args.boxes}")
    print(hdr)
    for name, m in rows.items():
        hota = f"{m['HOTA']:.3f}" if m["HOTA"] is not None else "  n/a"
        print(
            f"{name:26s} {hota:>6s} {m['IDF1']:6.3f} {m['MOTA']:6.3f} {m['id_switches']:5d} "
            f"{m['target_kept_rate']:5.2f} {m['ms_per_frame']:9.2f} {m['cpu_ms_per_frame']:7.2f}"
        )


if __name__ == "__main__":
    main()
