"""``follower perceive SOURCE``: the perception stack (detector -> tracker -> pose) on footage.

SOURCE is a video file (anything OpenCV reads: .mp4, .avi, ...), a folder of images (sorted by
name; ``NAME_depth.png`` 16-bit millimetres or ``NAME_depth.npy`` float metres beside
``NAME.png`` add depth, and then the target's pose), or a flight recording directory
(``follower run --record DIR --record-frames N``: the recorded frames at their recorded times).

Writes into ``--out``:

* ``perception.mp4`` (a video source) or ``frames/NNNNNN.png`` (images, a recording), each frame
  with the detector's boxes (grey), the confirmed tracks and their ids (yellow), the target (green,
  thick) and, in a bar below, the lock state the tree would act on: ``Follow`` (target seen),
  ``HoldOn`` (lost for less than ``recovery.lost_timeout_s``), ``Recover`` (lost longer, or never
  locked), ``abstain`` (the tracker cannot tell look-alikes apart);
* ``perception.json``: the summary (:func:`summarise`);
* ``frames.jsonl``: one line per frame (boxes, tracks, target, state, timings).
"""

from __future__ import annotations

import inspect
import json
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from follower.config import Profile
from follower.errors import FollowerError
from follower.perception.detector import make_detector
from follower.perception.pose import PoseEstimator
from follower.perception.reid import make_embedder
from follower.perception.tracker import Tracker
from follower.progress import ProgressBar
from follower.record import load_recording
from follower.replay import GREEN, RED, WHITE, YELLOW, _open_writer, draw_boxes
from follower.types import CameraInfo

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".ppm", ".tif", ".tiff", ".webp")
VIDEO_EXTS = (".mp4", ".avi", ".mov", ".mkv", ".webm", ".m4v", ".mpg", ".mpeg")
ORANGE = (0, 140, 255)  # BGR, beside replay's colours


class PerceiveError(FollowerError):
    """The source cannot be read or the output cannot be written."""


@dataclass
class SourceFrame:
    index: int
    t: float
    rgb: np.ndarray  # H×W×3 uint8 RGB
    depth: np.ndarray | None = None  # H×W float32 metres, or None
    name: str = ""


@dataclass
class Source:
    kind: str  # "video", "images", "recording"
    path: Path
    total: int | None
    fps: float
    frames: Iterator[SourceFrame] = field(repr=False, default=iter(()))


# ----------------------------------------------------------------------------- sources


def _read_depth(stem_path: Path) -> np.ndarray | None:
    npy = stem_path.with_name(stem_path.stem + "_depth.npy")
    png = stem_path.with_name(stem_path.stem + "_depth.png")
    if npy.is_file():
        return np.asarray(np.load(npy), dtype=np.float32)
    if png.is_file():
        d = cv2.imread(str(png), cv2.IMREAD_UNCHANGED)
        if d is not None and d.ndim == 2:
            return d.astype(np.float32) / 1000.0  # 16-bit millimetres, as depth cameras save them
    return None


def _read_rgb(path: Path) -> np.ndarray | None:
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    return None if img is None else cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def open_source(path: Path | str, fps: float = 15.0, every: int = 1, max_frames: int | None = None) -> Source:
    """The frames of ``path`` (video, image folder or recording), every ``every``-th, at most ``max_frames``."""
    p = Path(path)
    every = max(1, int(every))
    if not p.exists():
        raise PerceiveError(f"no such file or folder: {p}")

    def cap(n: int | None) -> int | None:
        if n is None:
            return max_frames
        n = (n + every - 1) // every
        return n if max_frames is None else min(n, max_frames)

    if p.is_dir() and (p / "ticks.jsonl").is_file() and (p / "meta.json").is_file():
        rec = load_recording(p)
        ticks = [s for s in rec.ticks if s.get("frame")][::every]
        if not ticks:
            raise PerceiveError(f"{p} is a recording without frames; record with `follower run --record DIR --record-frames 1`")
        if max_frames is not None:
            ticks = ticks[:max_frames]
        ts = [float(s.get("t", 0.0)) for s in ticks]
        rate = (len(ts) - 1) / (ts[-1] - ts[0]) if len(ts) > 1 and ts[-1] > ts[0] else fps

        def gen_rec() -> Iterator[SourceFrame]:
            for k, s in enumerate(ticks):
                img = rec.frame(s)
                if img is not None:
                    yield SourceFrame(k, float(s.get("t", k / rate)), img, None, str(s.get("frame")))

        return Source("recording", p, len(ticks), float(rate), gen_rec())

    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix.lower() in IMAGE_EXTS and not f.stem.endswith("_depth"))
        files = files[::every]
        if max_frames is not None:
            files = files[:max_frames]
        if not files:
            raise PerceiveError(f"{p} holds no images ({', '.join(IMAGE_EXTS)}) and is not a recording")

        def gen_img() -> Iterator[SourceFrame]:
            for k, f in enumerate(files):
                img = _read_rgb(f)
                if img is None:
                    raise PerceiveError(f"cannot read the image {f}")
                yield SourceFrame(k, k * every / fps, img, _read_depth(f), f.name)

        return Source("images", p, len(files), fps / every, gen_img())

    vc = cv2.VideoCapture(str(p))
    if not vc.isOpened():
        vc.release()
        raise PerceiveError(f"cannot open {p} as a video (OpenCV has no reader for it), and it is not a folder of images")
    vfps = float(vc.get(cv2.CAP_PROP_FPS) or 0.0)
    vfps = vfps if np.isfinite(vfps) and 0.5 < vfps < 1000 else fps
    n = int(vc.get(cv2.CAP_PROP_FRAME_COUNT) or 0)

    def gen_vid() -> Iterator[SourceFrame]:
        k = i = 0
        try:
            while max_frames is None or k < max_frames:
                ok, bgr = vc.read()
                if not ok:
                    break
                if i % every == 0:
                    yield SourceFrame(k, i / vfps, cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), None, f"frame {i}")
                    k += 1
                i += 1
        finally:
            vc.release()

    return Source("video", p, cap(n if n > 0 else None), vfps / every, gen_vid())


# ----------------------------------------------------------------------------- drawing


def draw(rgb: np.ndarray, rec: dict[str, Any], out_width: int | None = None) -> np.ndarray:
    """One annotated frame (BGR) for the frame record ``rec`` (see :func:`perceive`)."""
    img = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    h0, w0 = img.shape[:2]
    k = 1.0 if not out_width else out_width / w0
    if k != 1.0:
        img = cv2.resize(img, (round(w0 * k), round(h0 * k)), interpolation=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR)

    def pt(x: float, y: float) -> tuple[int, int]:
        return int(round(x * k)), int(round(y * k))

    fs = max(0.4, min(0.8, img.shape[1] / 900.0))
    draw_boxes(img, rec["detections"], rec["tracks"], rec["target_id"] if rec["target_seen"] else None, pt, fs)
    state = rec["state"]
    scol = {"Follow": GREEN, "HoldOn": YELLOW, "abstain": ORANGE}.get(state, RED)
    dist = rec.get("distance_m")
    lines = [
        (f"frame {rec['i']}  t={rec['t']:.2f}s  state: {state}  target={rec['target_id']}", scol),
        (f"boxes={len(rec['detections'])}  tracks={len(rec['tracks'])}  detector {rec['detector_ms']:.0f} ms  "
         f"tracker {rec['tracker_ms']:.0f} ms" + ("" if dist is None else f"  d={dist:.2f} m"), WHITE),
    ]
    lh = int(22 * fs / 0.5)
    bar = np.zeros((lh * len(lines) + 8, img.shape[1], 3), np.uint8)
    for j, (line, color) in enumerate(lines):
        cv2.putText(bar, line, (6, lh * j + lh - 4), cv2.FONT_HERSHEY_SIMPLEX, fs, color, 1, cv2.LINE_AA)
    return np.vstack([img, bar])


# ----------------------------------------------------------------------------- summary


def segments(values: list[Any]) -> list[dict[str, Any]]:
    """Runs of equal, non-None values: ``[{"id": v, "start": i0, "end": i1}]`` (inclusive frame ranges)."""
    out: list[dict[str, Any]] = []
    for i, v in enumerate(values):
        if v is None:
            continue
        if out and out[-1]["id"] == v and out[-1]["end"] == i - 1:
            out[-1]["end"] = i
        else:
            out.append({"id": v, "start": i, "end": i})
    return out


def _pct(v: list[float], q: float) -> float | None:
    return round(float(np.percentile(v, q)), 3) if v else None


def summarise(records: list[dict[str, Any]], meta: dict[str, Any]) -> dict[str, Any]:
    """``perception.json``: counts, timings, track ids and the target's segments."""
    seen = [r["target_id"] if r["target_seen"] else None for r in records]
    ids = sorted({t[0] for r in records for t in r["tracks"]})
    counts: dict[int, int] = {}
    for v in seen:
        if v is not None:
            counts[v] = counts.get(v, 0) + 1
    det_ms = [r["detector_ms"] for r in records]
    trk_ms = [r["tracker_ms"] for r in records]
    boxes = [len(r["detections"]) for r in records]
    abst = [r["i"] for r in records if r["abstained"]]
    states: dict[str, int] = {}
    for r in records:
        states[r["state"]] = states.get(r["state"], 0) + 1
    dists = [r["distance_m"] for r in records if r.get("distance_m") is not None]
    out = dict(meta)
    out.update({
        "frames": len(records),
        "boxes_per_frame": boxes,
        "mean_boxes_per_frame": round(float(np.mean(boxes)), 3) if boxes else 0.0,
        "frames_with_boxes": int(sum(1 for b in boxes if b)),
        "detector_ms_p50": _pct(det_ms, 50),
        "detector_ms_p95": _pct(det_ms, 95),
        "tracker_ms_p50": _pct(trk_ms, 50),
        "tracker_ms_p95": _pct(trk_ms, 95),
        "distinct_track_ids": len(ids),
        "track_ids": ids,
        # the target followed longest; target_segments has every one and when
        "target_id": max(counts, key=lambda k: counts[k]) if counts else None,
        "target_ids": sorted(counts),
        "target_frames": int(sum(counts.values())),
        "target_segments": segments(seen),
        "abstained_frames": len(abst),
        "abstained_segments": [{"start": s["start"], "end": s["end"]} for s in segments([1 if r["abstained"] else None for r in records])],
        "state_counts": states,
        "pose_frames": int(sum(1 for r in records if r.get("has_depth"))),
        "pose_valid_frames": len(dists),
        "target_distance_m_p50": _pct(dists, 50),
    })
    return out


# ----------------------------------------------------------------------------- the run


def _ambiguity_fn(tracker: Any):
    """The tracker's ``ambiguity`` method (another part of the project may not have it yet) as f(t)."""
    fn = getattr(tracker, "ambiguity", None)
    if not callable(fn):
        return None
    try:
        n = len([p for p in inspect.signature(fn).parameters.values() if p.default is inspect.Parameter.empty
                 and p.kind in (p.POSITIONAL_ONLY, p.POSITIONAL_OR_KEYWORD)])
    except (TypeError, ValueError):
        n = 0
    return (lambda t: fn(t)) if n >= 1 else (lambda t: fn())


def _state(tracker: Any, target_seen: bool, abstained: bool, t: float, lost_timeout_s: float) -> str:
    if abstained:
        return "abstain"
    if target_seen:
        return "Follow"
    lost = tracker.target_lost_for(t) if hasattr(tracker, "target_lost_for") else float("inf")
    return "HoldOn" if lost < lost_timeout_s else "Recover"


def perceive(
    profile: Profile,
    source: Path | str,
    out: Path | str,
    fps: float = 15.0,
    every: int = 1,
    max_frames: int | None = None,
    width: int | None = None,
    write_frames: str = "auto",
    progress: bool = True,
    detector: Any = None,
    look_around: bool = True,
) -> dict[str, Any]:
    """Run detector -> tracker (-> pose with depth) over ``source``; write the outputs; the summary.

    ``look_around``: footage has no search, so while the target is lost the tracker is told every
    frame that it has seen all there is to see (:meth:`Tracker.looked_around`): a person first seen
    after the loss is then judged against everyone it has noted, instead of waiting forever for a
    sweep of the robot's gaze (False: the robot's rule without its search, never re-acquired late).

    ``width`` rescales every input frame to that width first (e.g. 320: what Pepper's top camera
    gives); ``write_frames``: ``auto`` (video for a video source, PNGs otherwise), ``video``,
    ``png`` or ``none``. ``detector`` replaces the profile's (tests, benchmarks).
    """
    src = open_source(source, fps=fps, every=every, max_frames=max_frames)
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise PerceiveError(f"cannot write into {out}: {e.strerror or e}") from None
    mode = write_frames if write_frames != "auto" else ("video" if src.kind == "video" else "png")
    if mode not in ("video", "png", "none"):
        raise PerceiveError(f"frames output must be auto, video, png or none, got {write_frames}")

    cam = profile.camera
    rgb_info = CameraInfo("top", cam.width, cam.height, cam.rgb_hfov_deg, cam.rgb_vfov_deg)
    depth_info = CameraInfo("depth", cam.width, cam.height, cam.depth_hfov_deg, cam.depth_vfov_deg)
    det = detector if detector is not None else make_detector(profile.detector, profile.resolve)
    tracker = Tracker(profile.tracker, make_embedder(profile.tracker, profile.resolve), rgb_info)
    amb_fn = _ambiguity_fn(tracker)
    pose_est = None
    lost_timeout = float(profile.recovery.lost_timeout_s)

    writer = None
    video_path: Path | None = None
    note = None
    frames_dir = out / "frames"
    if mode == "png":
        frames_dir.mkdir(exist_ok=True)
    records: list[dict[str, Any]] = []
    jl = open(out / "frames.jsonl", "w", encoding="utf-8")
    try:
        with ProgressBar(progress, f"perceive {src.path.name}", src.total) as bar:
            for fr in src.frames:
                rgb = fr.rgb
                if width and rgb.shape[1] != width:
                    h = max(2, round(rgb.shape[0] * width / rgb.shape[1]))
                    rgb = cv2.resize(rgb, (int(width), h), interpolation=cv2.INTER_AREA)
                t0 = time.perf_counter()
                dets = det.detect(rgb)
                t1 = time.perf_counter()
                tracker.update(dets, rgb, fr.t)
                if look_around and tracker.target_id is not None and tracker.target() is None:
                    tracker.looked_around()
                t2 = time.perf_counter()
                tracks = tracker.tracks()
                target = tracker.target()
                abstained = False
                if amb_fn is not None:
                    try:
                        abstained = bool(amb_fn(fr.t))
                    except Exception:  # another part's method; a failure there must not stop the run
                        amb_fn = None
                rec: dict[str, Any] = {
                    "i": fr.index,
                    "t": round(fr.t, 4),
                    "name": fr.name,
                    "detections": [[round(v, 1) for v in d.box] + [round(d.score, 3)] for d in dets],
                    "tracks": [[tr.track_id] + [round(v, 1) for v in tr.box] for tr in tracks],
                    "target_id": tracker.target_id,
                    "target_seen": target is not None,
                    "abstained": abstained,
                    "state": _state(tracker, target is not None, abstained, fr.t, lost_timeout),
                    "detector_ms": round((t1 - t0) * 1e3, 3),
                    "tracker_ms": round((t2 - t1) * 1e3, 3),
                    "has_depth": fr.depth is not None,
                    "distance_m": None,
                }
                if fr.depth is not None and target is not None:
                    if pose_est is None:
                        h, w = rgb.shape[:2]
                        rgb_i = CameraInfo("top", w, h, cam.rgb_hfov_deg, cam.rgb_vfov_deg)
                        dh, dw = fr.depth.shape[:2]
                        dep_i = CameraInfo("depth", dw, dh, depth_info.hfov_deg, depth_info.vfov_deg)
                        pose_est = PoseEstimator(profile.pose, profile.depth, rgb_i, dep_i)
                    tp = pose_est.estimate(target.box, fr.depth, 0.0, 0.0)
                    if tp.valid:
                        rec["distance_m"] = round(float(tp.distance), 3)
                records.append(rec)
                jl.write(json.dumps(rec) + "\n")
                if mode != "none":
                    img = draw(rgb, rec, out_width=max(480, rgb.shape[1]) if rgb.shape[1] < 480 else None)
                    if mode == "png":
                        cv2.imwrite(str(frames_dir / f"{fr.index:06d}.png"), img)
                    else:
                        if writer is None:
                            writer, video_path, note = _open_writer(out / "perception.mp4", max(1.0, src.fps), (img.shape[1], img.shape[0]))
                        writer.write(img)
                bar.advance(1, info=f"{len(dets)} boxes, target {rec['target_id']}")
    finally:
        jl.close()
        if writer is not None:
            writer.release()
        det.close() if detector is None else None
    if not records:
        raise PerceiveError(f"{src.path}: no frames could be read")
    meta = {
        "source": str(src.path),
        "source_kind": src.kind,
        "fps": round(src.fps, 3),
        "image_size": [int(records and rgb.shape[1]), int(records and rgb.shape[0])],
        "detector": getattr(det, "name", type(det).__name__),
        "detector_kind": profile.detector.kind,
        "detector_model": None if profile.detector.kind == "hog" else profile.detector.model,
        "embedder": profile.tracker.embedder,
        "ambiguity_available": amb_fn is not None,
        "output": str(video_path) if video_path else (str(frames_dir) if mode == "png" else None),
    }
    if note:
        meta["note"] = note
    summary = summarise(records, meta)
    (out / "perception.json").write_text(json.dumps(summary, indent=1) + "\n", encoding="utf-8")
    return summary


__all__ = ["PerceiveError", "Source", "SourceFrame", "draw", "open_source", "perceive", "segments", "summarise"]
