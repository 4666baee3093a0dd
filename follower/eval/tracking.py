"""Tracking evaluation on scripted simulator sequences (``follower eval tracking``).

Each sequence is 8 s at 15 fps in a room: a target (locked at the start) and 1-3 other people, one
of four kinds cycling with the index:

* ``crossing``: people walk across between the robot and the target (and some behind it);
* ``occlusion``: the target walks behind a pillar or a standing person (hidden ~0.5-3 s);
* ``turn``: the robot's base and head turn quickly while people walk;
* ``lookalike``: someone in the target's shirt (trousers a little different) crosses it.

In half the non-turn sequences the head follows the target as the app would (more ego-motion).
A sequence is stored as ``.npz``: JPEG frames, the robot's ego-motion per frame, ground truth
boxes from the segmentation (with visible fraction), and detections. **Detections** are the truth
boxes with noise (jitter, misses, false positives, lower scores when occluded) unless a project
detector is given, in which case it runs on the stored frames.

Metrics: MOTA, IDF1 and ID switches from motmetrics, HOTA from TrackEval (``trackeval`` package,
a packaging of the original TrackEval), ``target_kept_rate`` (the tracker's target at the end is
the ground-truth target) and ``ms_per_frame`` of the tracker alone (embedding included).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from follower.config import Profile
from follower.types import CameraInfo, Command, Detection

FPS = 15.0
SEQ_SECONDS = 8.0
KINDS = ("crossing", "occlusion", "turn", "lookalike")
FORMAT_VERSION = 2  # 2: the solid-torso person model
GT_MIN_VISIBLE = 0.3


@dataclass
class TrackingSequence:
    name: str
    kind: str
    frames: list[bytes]  # JPEG
    t: np.ndarray  # (F,)
    ego: np.ndarray  # (F, 2) d_yaw, d_pitch since the previous frame
    gt: np.ndarray  # (G, 7) frame, person_id, x1, y1, x2, y2, visible_fraction
    dets: np.ndarray  # (D, 6) frame, x1, y1, x2, y2, score (truth + noise)
    target_id: int
    camera: CameraInfo

    def image(self, k: int) -> np.ndarray:
        bgr = cv2.imdecode(np.frombuffer(self.frames[k], np.uint8), cv2.IMREAD_COLOR)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def detections(self, k: int) -> list[Detection]:
        rows = self.dets[self.dets[:, 0] == k]
        return [Detection((float(r[1]), float(r[2]), float(r[3]), float(r[4])), float(r[5])) for r in rows]

    def truth(self, k: int, min_visible: float = GT_MIN_VISIBLE) -> tuple[np.ndarray, np.ndarray]:
        rows = self.gt[(self.gt[:, 0] == k) & (self.gt[:, 6] >= min_visible)]
        return rows[:, 1].astype(np.int64), rows[:, 2:6]

    def __len__(self) -> int:
        return len(self.frames)


# ---------------------------------------------------------------------------- generation


def _palette(rng: np.random.Generator) -> tuple[tuple[float, ...], tuple[float, ...]]:
    return tuple(float(v) for v in rng.uniform(0.05, 0.95, 3)), tuple(float(v) for v in rng.uniform(0.05, 0.6, 3))


def _scene(kind: str, rng: np.random.Generator) -> tuple[dict, list[dict], dict]:
    """Scenario dict (walls, pillar), people specs and robot motion script for one sequence."""
    from follower.sim.people import RandomWalker, Static, WaypointWalker

    walls = [[-3, -6, 14, -6], [-3, 6, 14, 6], [14, -6, 14, 6], [-3, -6, -3, 6]]
    sc: dict[str, Any] = {
        "name": f"track_{kind}",
        "walls": walls,
        "robot": {"x": 0, "y": 0, "theta": 0},
        "wall_color": [float(v) for v in rng.uniform(0.4, 0.95, 3)],
        "floor_color": [float(v) for v in rng.uniform(0.3, 0.75, 3)],
        "boxes": [],
    }
    d0 = float(rng.uniform(2.6, 4.0))
    y0 = float(rng.uniform(-0.3, 0.3))
    shirt, pants = _palette(rng)
    people: list[dict] = []
    robot: dict[str, Any] = {"follow_head": kind != "turn" and rng.random() < 0.5, "turns": []}

    def walker(path, speed, delay=0.0):
        return WaypointWalker([tuple(p) for p in path], speed, False, False, delay)

    side = float(rng.choice([-1.0, 1.0]))
    if kind == "crowd":  # timing: the target and four others walking back and forth, all in view
        tgt_beh = walker([(d0, -0.6), (d0, 0.6)], 0.3)
        tgt_beh.loop = True
        tgt_start = (d0, -0.6)
        for i in range(4):
            x = 2.2 + 0.7 * i
            half = 0.35 * x
            s2, p2 = _palette(rng)
            beh = walker([(x, half), (x, -half)], float(rng.uniform(0.3, 0.6)))
            beh.loop = True
            people.append({"start": (x, half * (1 if i % 2 else -1)), "yaw": 0.0, "shirt": s2, "pants": p2, "behaviour": beh})
        target = {"start": tgt_start, "yaw": np.pi, "shirt": shirt, "pants": pants, "behaviour": tgt_beh}
        return sc, [target, *people], robot
    if kind == "occlusion":
        v = float(rng.uniform(0.35, 0.8))
        span = 1.3
        tgt_beh = walker([(d0, side * span), (d0, -side * span)], v, delay=float(rng.uniform(0.3, 1.0)))
        tgt_start = (d0, side * span)
        xo = d0 - float(rng.uniform(0.9, 1.4))
        if rng.random() < 0.5:
            w = float(rng.uniform(0.4, 1.0))
            sc["boxes"].append({"center": [xo, 0.0], "size": [0.3, w], "height": 2.2, "color": [float(c) for c in rng.uniform(0.2, 0.8, 3)]})
        else:
            s2, p2 = _palette(rng)
            people.append({"start": (xo, float(rng.uniform(-0.2, 0.2))), "yaw": np.pi, "shirt": s2, "pants": p2, "behaviour": Static()})
        s3, p3 = _palette(rng)
        people.append({"start": (d0 + 1.5, -side * 1.8), "yaw": np.pi, "shirt": s3, "pants": p3, "behaviour": RandomWalker(np.random.default_rng(int(rng.integers(1 << 30))), 0.4)})
    else:
        if rng.random() < 0.5:
            tgt_beh = Static()
            tgt_start = (d0, y0)
        else:
            ty = float(rng.uniform(0.4, 0.9)) * side
            tgt_beh = walker([(d0, ty), (d0 + 0.4, -ty), (d0, ty)], float(rng.uniform(0.2, 0.45)))
            tgt_start = (d0, ty)
        n_cross = int(rng.integers(1, 4)) if kind in ("crossing", "lookalike") else int(rng.integers(1, 3))
        for i in range(n_cross):
            front = kind == "lookalike" or rng.random() < 0.7
            x = float(rng.uniform(1.5, d0 - 0.6)) if front else d0 + float(rng.uniform(0.8, 2.0))
            s = float(rng.choice([-1.0, 1.0]))
            speed = float(rng.uniform(0.6, 1.1))
            delay = float(rng.uniform(0.3, 3.5))
            s2, p2 = _palette(rng)
            if kind == "lookalike" and i == 0:
                s2 = shirt
                p2 = tuple(float(c) for c in np.clip(np.array(pants) + rng.uniform(0.12, 0.25) * rng.choice([-1, 1], 3), 0.03, 0.97))
            if kind == "turn":
                people.append({"start": (x, s * 2.0), "yaw": 0.0, "shirt": s2, "pants": p2, "behaviour": RandomWalker(np.random.default_rng(int(rng.integers(1 << 30))), 0.5)})
            else:
                people.append({"start": (x, s * 3.0), "yaw": -s * np.pi / 2, "shirt": s2, "pants": p2, "behaviour": walker([(x, s * 3.0), (x, -s * 3.0)], speed, delay)})
        if kind == "turn":
            # fast base turns away and back and head sweeps, keeping the target in view mostly
            t = float(rng.uniform(0.8, 2.0))
            for _ in range(3):
                vth = float(rng.uniform(0.5, 1.0)) * float(rng.choice([-1.0, 1.0]))
                dur = float(rng.uniform(0.3, 0.6))
                head = float(rng.uniform(-0.35, 0.35))
                robot["turns"].append((t, t + dur, vth, head))
                robot["turns"].append((t + dur, t + 2 * dur, -vth, 0.0))
                t += 2 * dur + float(rng.uniform(0.4, 1.0))
    target = {"start": tgt_start, "yaw": np.pi, "shirt": shirt, "pants": pants, "behaviour": tgt_beh}
    return sc, [target, *people], robot


def _noisy_detections(k: int, gts: list[tuple[int, tuple, float]], rng: np.random.Generator, W: int, H: int) -> list[list[float]]:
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


def generate_sequence(index: int, seed: int, profile: Profile | None = None, kind: str | None = None, seconds: float = SEQ_SECONDS) -> TrackingSequence:
    """Run one scripted sequence in the simulator (``kind`` defaults to the index's in KINDS)."""
    from follower.sim.world import SimWorld

    profile = profile or Profile()
    profile = profile.model_copy(update={"sim": profile.sim.model_copy(update={"render_depth": False})})
    kind = kind or KINDS[index % len(KINDS)]
    rng = np.random.default_rng([seed, index])
    sc, people, robot = _scene(kind, rng)
    world = SimWorld(profile, sc, seed=int(rng.integers(1 << 30)), distractors=0)
    try:
        ids = []
        for p in people:
            ids.append(
                world.spawn_person(
                    p["start"][0], p["start"][1], float(p["yaw"]), float(rng.uniform(1.6, 1.85)), p["shirt"], p["pants"], p["behaviour"]
                )
            )
        target_id = ids[0]
        world.light_direction = [float(v) for v in rng.uniform([-2, -2, 1], [2, 2, 4])]
        info = world.rgb_info
        n = int(seconds * FPS)
        frames, ts, ego, gt, dets = [], [], [], [], []
        prev = None
        for k in range(n):
            if k > 0:
                now = world.t
                vth, head = 0.0, 0.0
                for a, b, v, hd in robot["turns"]:
                    if a <= now < b:
                        vth, head = v, hd
                if robot["follow_head"]:
                    tb = world.to_base(world.person(target_id).xy)
                    head = float(np.clip(np.arctan2(tb[1], tb[0]), -1.0, 1.0))
                world.set_command(Command(vtheta=vth, head_yaw=head, head_pitch=0.0))
                world.step(1.0 / FPS)
            st = world.robot_state()
            cam = (st.theta + st.head_yaw, st.head_pitch)
            if prev is None:
                ego.append((0.0, 0.0))
            else:
                ego.append((float(np.angle(np.exp(1j * (cam[0] - prev[0])))), cam[1] - prev[1]))
            prev = cam
            rgb, _, _ = world.render(depth=False)
            ok, jpg = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 90])
            frames.append(jpg.tobytes())
            ts.append(k / FPS)
            gts = []
            for tr in world.truth():
                if tr.box is None:
                    continue
                gt.append([k, tr.person_id, *tr.box, tr.visible_fraction])
                gts.append((tr.person_id, tr.box, tr.visible_fraction))
            dets += _noisy_detections(k, gts, rng, info.width, info.height)
    finally:
        world.close()
    return TrackingSequence(
        name=f"seq_{seed}_{index:03d}_{kind}",
        kind=kind,
        frames=frames,
        t=np.asarray(ts),
        ego=np.asarray(ego, dtype=np.float64),
        gt=np.asarray(gt, dtype=np.float64).reshape(-1, 7),
        dets=np.asarray(dets, dtype=np.float64).reshape(-1, 6),
        target_id=int(target_id),
        camera=info,
    )


def save_sequence(seq: TrackingSequence, path: Path) -> None:
    lengths = np.array([len(f) for f in seq.frames], dtype=np.int64)
    c = seq.camera
    np.savez_compressed(
        path,
        version=FORMAT_VERSION,
        name=seq.name,
        kind=seq.kind,
        jpeg=np.frombuffer(b"".join(seq.frames), np.uint8),
        jpeg_lengths=lengths,
        t=seq.t,
        ego=seq.ego,
        gt=seq.gt,
        dets=seq.dets,
        target_id=seq.target_id,
        camera=np.array([c.width, c.height, c.hfov_deg, c.vfov_deg]),
    )


def load_sequence(path: Path) -> TrackingSequence:
    z = np.load(path, allow_pickle=False)
    buf = z["jpeg"].tobytes()
    ends = np.cumsum(z["jpeg_lengths"])
    starts = np.r_[0, ends[:-1]]
    frames = [buf[a:b] for a, b in zip(starts, ends)]
    w, h, hf, vf = z["camera"]
    return TrackingSequence(
        name=str(z["name"]), kind=str(z["kind"]), frames=frames, t=z["t"], ego=z["ego"], gt=z["gt"], dets=z["dets"],
        target_id=int(z["target_id"]), camera=CameraInfo("top", int(w), int(h), float(hf), float(vf)),
    )


def ensure_sequences(n: int, seed: int, folder: Path, profile: Profile | None = None, log: Callable[[str], None] = print) -> list[Path]:
    """Generate (or reuse) ``n`` sequences in ``folder``; returns their paths."""
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(n):
        p = folder / f"seq_{seed}_{i:03d}.npz"
        if p.exists():
            try:
                with np.load(p) as z:
                    if int(z["version"]) == FORMAT_VERSION:
                        paths.append(p)
                        continue
            except Exception:  # a corrupt or half-written file: make it again
                pass
        t0 = time.perf_counter()
        seq = generate_sequence(i, seed, profile)
        tmp = p.with_suffix(".tmp.npz")
        save_sequence(seq, tmp)
        tmp.replace(p)
        log(f"sequence {i + 1}/{n} ({seq.kind}) written in {time.perf_counter() - t0:.1f} s")
        paths.append(p)
    return paths


# ---------------------------------------------------------------------------- running and scoring


def _iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    from follower.perception.tracker import iou_matrix

    return iou_matrix(np.asarray(a, float).reshape(-1, 4), np.asarray(b, float).reshape(-1, 4))


@dataclass
class SequenceResult:
    hyp: list[tuple[np.ndarray, np.ndarray]]  # per frame: track ids, boxes
    target_boxes: list[np.ndarray | None]  # per frame: the tracker's target box, if any
    ms: list[float]  # per-frame tracker wall time
    cpu_ms: list[float]


TrackerLike = Any  # has update(detections, image, t, ego) -> list[Track], lock(id), target()


def run_sequence(
    seq: TrackingSequence,
    tracker: TrackerLike,
    detector: Any | None = None,
    use_ego: bool = True,
    lock_target: bool = True,
) -> SequenceResult:
    """Feed a sequence to a tracker; lock the ground-truth target once a confirmed track covers it."""
    from follower.perception.tracker import EgoMotion

    hyp, tboxes, ms, cpu = [], [], [], []
    locked = False
    for k in range(len(seq)):
        img = seq.image(k)
        dets = detector.detect(img) if detector is not None else seq.detections(k)
        ego = EgoMotion(float(seq.ego[k, 0]), float(seq.ego[k, 1])) if use_ego else None
        t0, c0 = time.perf_counter(), time.thread_time()
        tracks = tracker.update(dets, img, float(seq.t[k]), ego)
        ms.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
        ids = np.array([tr.track_id for tr in tracks], dtype=np.int64)
        boxes = np.array([tr.box for tr in tracks], dtype=np.float64).reshape(-1, 4)
        hyp.append((ids, boxes))
        if lock_target and not locked and len(ids):
            gid, gbox = seq.truth(k, 0.6)
            if seq.target_id in gid.tolist():
                iou = _iou(gbox[gid.tolist().index(seq.target_id)], boxes)[0]
                if iou.max() >= 0.5:
                    tracker.lock(int(ids[int(np.argmax(iou))]))
                    locked = True
        tgt = tracker.target() if hasattr(tracker, "target") else None
        tboxes.append(np.asarray(tgt.box, dtype=np.float64) if tgt is not None else None)
    return SequenceResult(hyp, tboxes, ms, cpu)


def target_kept(seq: TrackingSequence, res: SequenceResult, window: int = int(FPS)) -> tuple[bool, int]:
    """(kept at the end, frames where the tracker's target box was on another person).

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


def _hota(seqs: list[TrackingSequence], results: list[SequenceResult]) -> float | None:
    try:
        from trackeval.metrics import HOTA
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
    import motmetrics as mm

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
            }
    return {
        "HOTA": hota,
        "HOTA_note": None if hota is not None else "TrackEval not installed (pip install trackeval): HOTA not computed",
        "MOTA": float(overall["mota"]),
        "IDF1": float(overall["idf1"]),
        "id_switches": int(overall["num_switches"]),
        "target_kept_rate": float(np.mean([k for k, _ in kept])),
        "target_taken_frames": int(sum(w for _, w in kept)),
        "ms_per_frame": float(ms.mean()),
        "ms_per_frame_p95": float(np.percentile(ms, 95)),
        "cpu_ms_per_frame": float(cpu.mean()),
        "sequences": len(seqs),
        "frames": int(sum(len(s) for s in seqs)),
        "per_kind": per_kind,
        "lost_sequences": [s.name for s, (k, _) in zip(seqs, kept) if not k],
        "id_switches_by_sequence": {n: int(summary.loc[n, "num_switches"]) for n in names if int(summary.loc[n, "num_switches"])},
    }


def eval_tracking(
    sequences: int = 50,
    seed: int = 0,
    out: Path = Path("runs/eval_tracking"),
    profile: Profile | None = None,
    embedder: str | None = None,
    detector: Any | None = None,
    use_ego: bool = True,
    log: Callable[[str], None] = print,
) -> dict:
    """Generate/reuse ``sequences`` sequences under ``out/sequences``, track, write ``out/metrics.json``.

    ``embedder`` overrides ``profile.tracker.embedder`` (``cnn`` or ``histogram``); ``detector`` (a
    project Detector) replaces the noisy truth boxes.
    """
    from follower.perception.reid import make_embedder
    from follower.perception.tracker import Tracker

    profile = profile or Profile()
    cfg = profile.tracker if embedder is None else profile.tracker.model_copy(update={"embedder": embedder})
    out = Path(out)
    paths = ensure_sequences(sequences, seed, out / "sequences", profile, log)
    emb = make_embedder(cfg, profile.resolve)
    seqs, results = [], []
    for p in paths:
        seq = load_sequence(p)
        trk = Tracker(cfg, emb, seq.camera, auto_lock=False)
        seqs.append(seq)
        results.append(run_sequence(seq, trk, detector, use_ego))
    metrics = score(seqs, results)
    metrics.update({
        "seed": seed,
        "embedder": cfg.embedder,
        "detections": "project detector" if detector is not None else "ground-truth boxes with noise",
        "ego_motion_compensation": use_ego,
    })
    out.mkdir(parents=True, exist_ok=True)
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    log(json.dumps({k: metrics[k] for k in ("HOTA", "MOTA", "IDF1", "id_switches", "target_kept_rate", "ms_per_frame")}))
    return metrics


def time_tracking(seconds: float = 10.0, seed: int = 0, profile: Profile | None = None, log: Callable[[str], None] = print) -> dict:
    """Tracker cost with five people in view at 320x240 (target + 4 walkers), per embedder.

    Wall time (``ms``) and this thread's CPU time (``cpu_ms``, a fairer number on a shared
    machine), mean and 95th percentile, and how many crops were embedded per frame.
    """
    from follower.perception.reid import make_embedder
    from follower.perception.tracker import Tracker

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
        from follower.perception.tracker import EgoMotion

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
