"""``follower replay DIR``: play a flight recording back in the run's terminal view, or as a video.

The views draw from the recorded snapshots exactly as they drew from the live ones, with the
tree from ``build_tree(recorded profile)``: no robot, simulator or model is needed.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from rich.console import Console

from follower.errors import warn
from follower.record import Recording, RecordingError, load_recording
from follower.tree import build_tree
from follower.view import LiveView, LogView, render_text

MAX_GAP_S = 2.0  # a longer gap in the recorded robot clock is played as this long (and said)


def _number(v: Any) -> float | None:
    """A finite real number, else None (bools, strings, NaN and infinities are not numbers here)."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return None
    f = float(v)
    return f if math.isfinite(f) else None


def _numbers(v: Any, n: int) -> list[float] | None:
    """The first ``n``+ entries of a list, all finite numbers, else None."""
    if not isinstance(v, list) or len(v) < n:
        return None
    out = [_number(x) for x in v]
    return None if any(x is None for x in out[:n]) else out  # type: ignore[return-value]


def _str_map(v: Any) -> dict[str, str]:
    if not isinstance(v, dict):
        return {}
    return {str(k): x if isinstance(x, str) else str(x) for k, x in v.items() if x is not None}


def clean_tick(s: dict[str, Any], index: int) -> tuple[dict[str, Any] | None, bool]:
    """A recorded tick the views can draw: (tick, whether a field had to be dropped), or (None, _)
    when it has no usable robot time ``t`` (missing, null, not a number): such a tick is skipped."""
    t = _number(s.get("t"))
    if t is None:
        return None, True
    out = dict(s)
    fixed = False

    def put(key: str, value: Any) -> None:
        nonlocal fixed
        if s.get(key) is not None and value is None:
            fixed = True
        out[key] = value

    out["t"] = t
    i = s.get("i")
    out["i"] = i if isinstance(i, int) and not isinstance(i, bool) else index
    fixed = fixed or ("i" in s and out["i"] != i)
    for key in ("hz", "distance_m", "bearing_deg"):
        put(key, _number(s.get(key)))
    for key in ("leaf", "frame"):
        v = s.get(key)
        put(key, v if isinstance(v, str) else None)
    tid = s.get("target_id")
    put("target_id", tid if isinstance(tid, (int, str)) and not isinstance(tid, bool) else None)
    people = s.get("people")
    put("people", people if isinstance(people, int) and not isinstance(people, bool) else None)
    cmd = s.get("cmd")
    c = None
    if isinstance(cmd, list) and len(cmd) >= 5 and _numbers(cmd, 3) is not None:
        c = [_number(x) for x in cmd[:5]]
    put("cmd", c)
    safety = s.get("safety")
    out["safety"] = [str(r) for r in safety] if isinstance(safety, list) else []
    fixed = fixed or (safety is not None and not isinstance(safety, list))
    for key in ("status", "feedback", "current"):
        v = s.get(key)
        out[key] = _str_map(v)
        fixed = fixed or (v is not None and not isinstance(v, dict))
    for key, n in (("tracks", 5), ("detections", 4)):
        v = s.get(key)
        rows = [r for r in (v if isinstance(v, list) else []) if _numbers(r, n) is not None]
        fixed = fixed or (v is not None and (not isinstance(v, list) or len(rows) != len(v)))
        out[key] = rows
    return out, fixed


def clean_ticks(ticks: list[dict[str, Any]]) -> tuple[list[dict[str, Any]], list[str]]:
    """The ticks a replay can play, in robot-clock order, and one warning per kind of problem:
    ticks without a usable ``t`` are skipped, a clock going back is held, odd fields are dropped."""
    out: list[dict[str, Any]] = []
    skipped, fixed, back = [], 0, 0
    last_t: float | None = None
    for k, s in enumerate(ticks):
        c, was_fixed = clean_tick(s, k) if isinstance(s, dict) else (None, True)
        if c is None:
            skipped.append(k + 1)
            continue
        fixed += was_fixed
        if last_t is not None and c["t"] < last_t:
            c["t"] = last_t
            back += 1
        last_t = c["t"]
        out.append(c)
    warnings = []
    if skipped:
        first = ", ".join(map(str, skipped[:5])) + (", ..." if len(skipped) > 5 else "")
        warnings.append(f"skipped {len(skipped)} tick(s) without a usable robot time 't' (a finite number): tick(s) {first}")
    if back:
        warnings.append(f"{back} tick(s) go back in robot time: held at the previous time")
    if fixed:
        warnings.append(f"{fixed} tick(s) had fields of the wrong type: shown as '-'")
    return out, warnings


def _warn(console: Console, rec: Recording) -> None:
    if rec.truncated:
        console.print(f"note: {rec.path} ends in a torn line (the recorder was killed); replaying its {len(rec.ticks)} complete ticks", markup=False)
    if rec.bad_lines:
        console.print(f"note: skipped {len(rec.bad_lines)} unreadable line(s) in {rec.path}", markup=False)


def replay(
    dir: Path,
    live: bool = True,
    speed: float = 1.0,
    fast: bool = False,
    video: Path | None = None,
    console: Console | None = None,
) -> None:
    """Play ``dir`` back: at the recorded robot-clock pace x ``speed`` (``fast``: no waiting).

    With ``video`` only the video is written. ``live=False`` (or a non-terminal console) prints
    the ``--no-live`` summary lines instead of the panel.
    """
    if not speed > 0:
        raise RecordingError(f"--speed must be > 0, got {speed}")
    rec = load_recording(dir)
    console = console or Console(highlight=False, soft_wrap=True)
    _warn(console, rec)
    if isinstance(rec.meta.get("format"), str):
        warn(f"{rec.path}: meta.json's format is the text {rec.meta['format']!r}, read as the number {int(rec.meta['format'])}")
    rec.ticks, problems = clean_ticks(rec.ticks)
    for problem in problems:
        warn(f"{rec.path}: {problem}")
    if video is not None:
        out, n = render_video(rec, Path(video))  # the cleaned ticks
        console.print(f"wrote {out} ({n} frames)", markup=False)
        return
    if not rec.ticks:
        console.print(f"{rec.path}: no ticks recorded", markup=False)
        return
    profile = rec.profile
    use_live = live and console.is_terminal
    view: Any = LiveView(console) if use_live else LogView(console)
    t0_rec = rec.ticks[0]["t"]
    t0_wall = time.perf_counter()

    def play() -> None:
        last = len(rec.ticks) - 1
        played = 0.0  # robot time played so far, with long gaps shortened to MAX_GAP_S
        prev = t0_rec
        gaps = 0
        undrawable = 0
        for k, s in enumerate(rec.ticks):
            gap = s["t"] - prev
            prev = s["t"]
            if gap > MAX_GAP_S:
                gaps += 1
                if gaps == 1:
                    warn(f"{rec.path}: a gap of {gap:.1f} s in robot time before tick {s['i']}: played as {MAX_GAP_S:g} s (so are any later ones)")
                gap = MAX_GAP_S
            played += gap
            if not fast:
                wait = played / speed - (time.perf_counter() - t0_wall)
                if wait > 0:
                    time.sleep(min(wait, MAX_GAP_S))
            try:
                if use_live:
                    view.show(s, profile, force=(k == last))
                else:
                    view.show(s)
            except (TypeError, ValueError, KeyError, IndexError, AttributeError) as e:
                undrawable += 1
                if undrawable == 1:
                    warn(f"{rec.path}: tick {s.get('i')} cannot be shown ({type(e).__name__}: {e}); skipping such ticks")

    try:
        if use_live:
            with view:
                play()
        else:
            play()
    except KeyboardInterrupt:
        console.print("replay stopped", markup=False)
        return
    end = "clean stop" if rec.clean_end else "no clean stop (killed or crashed)"
    console.print(f"replayed {len(rec.ticks)} ticks, {rec.ticks[-1]['t'] - t0_rec:.1f} s of robot time; {end}", markup=False)


# ---------------------------------------------------------------- video
GREEN, YELLOW, GREY, WHITE, RED = (0, 220, 0), (0, 220, 255), (160, 160, 160), (255, 255, 255), (0, 0, 255)  # BGR


def _open_writer(out: Path, fps: float, size: tuple[int, int]):
    """An mp4v writer for .mp4, else (or when mp4v is missing) MJPG in an .avi next to it."""
    if out.suffix.lower() == ".mp4":
        w = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, size)
        if w.isOpened():
            return w, out, None
        w.release()
        note = "mp4v encoder not available in this OpenCV build; wrote MJPG"
    else:
        note = None
    avi = out.with_suffix(".avi")
    w = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"MJPG"), fps, size)
    if not w.isOpened():
        raise RecordingError(f"cannot write a video at {out} (no mp4v or MJPG encoder in OpenCV)")
    return w, avi, note


def draw_boxes(img: np.ndarray, detections: Any, tracks: Any, target_id: Any, pt: Callable[[float, float], tuple[int, int]], font_scale: float) -> None:
    """Draw, in place on BGR ``img``, the detector's boxes (grey) and the tracks (``[id, x1, y1, x2, y2, ...]``):
    the target's thick green and labelled TARGET, the others yellow; ``pt`` maps camera pixels to ``img``'s."""
    for d in detections:
        cv2.rectangle(img, pt(d[0], d[1]), pt(d[2], d[3]), GREY, 1)
    for t in tracks:
        is_target = target_id is not None and t[0] == target_id
        color = GREEN if is_target else YELLOW
        p1, p2 = pt(t[1], t[2]), pt(t[3], t[4])
        cv2.rectangle(img, p1, p2, color, 3 if is_target else 1)
        label = f"TARGET {t[0]}" if is_target else f"id {t[0]}"
        ly = p1[1] - 4 if p1[1] >= 16 else p1[1] + 14
        cv2.putText(img, label, (p1[0] + 3, ly), cv2.FONT_HERSHEY_SIMPLEX, font_scale, color, 1, cv2.LINE_AA)


def _num(v: Any, spec: str) -> str:
    return "-" if v is None else f"{v:{spec}}"


def draw_overlay(img_rgb: np.ndarray, s: dict[str, Any], cam_size: tuple[int, int], out_width: int = 480) -> np.ndarray:
    """One video frame (BGR): the recorded image with boxes, track ids, the target, the tree's state."""
    h0, w0 = img_rgb.shape[:2]
    k = max(1.0, out_width / w0)
    img = cv2.cvtColor(img_rgb, cv2.COLOR_RGB2BGR)
    if k != 1.0:
        img = cv2.resize(img, (round(w0 * k), round(h0 * k)), interpolation=cv2.INTER_LINEAR)
    sx = img.shape[1] / cam_size[0]
    sy = img.shape[0] / cam_size[1]

    def pt(x, y):
        return int(round(x * sx)), int(round(y * sy))

    tid = s.get("target_id")
    draw_boxes(img, s.get("detections") or [], s.get("tracks") or [], tid, pt, 0.45)
    leaf = s.get("leaf") or "-"
    fb = (s.get("feedback") or {}).get(leaf, "")
    state = (s.get("status") or {}).get(leaf, "")
    d, b, c = s.get("distance_m"), s.get("bearing_deg"), s.get("cmd")
    lines = [
        (f"t={s['t']:.1f}s  {leaf} [{state}]  {fb}"[:70], WHITE),
        (f"target={tid}  people={s.get('people')}  d={_num(d, '.2f')} m  bearing={_num(b, '+.0f')} deg", WHITE),
        ("cmd -" if c is None else f"cmd vx={_num(c[0], '+.2f')} vy={_num(c[1], '+.2f')} vth={_num(c[2], '+.2f')} yaw={_num(c[3], '+.2f')}", WHITE),
    ]
    rules = s.get("safety") or []
    lines.append(("safety: " + (", ".join(rules) if rules else "ok"), RED if rules else WHITE))  # fixed height
    bar = np.zeros((16 * len(lines) + 6, img.shape[1], 3), np.uint8)
    for k, (line, color) in enumerate(lines):
        cv2.putText(bar, line, (6, 16 * k + 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, color, 1, cv2.LINE_AA)
    img = np.vstack([img, bar])
    return img


def render_video(rec: Recording, out: Path) -> tuple[Path, int]:
    """Write the recorded frames with overlays; returns (path written, frame count)."""
    with_frames = [s for s in rec.ticks if s.get("frame")]
    if not with_frames:
        raise RecordingError(f"{rec.path} has no frames: record with `follower run --record DIR --record-frames N`")
    cam = rec.meta.get("camera") or [320, 240]
    rate = float(rec.meta.get("control_rate_hz") or 15.0)
    every = max(1, int(rec.meta.get("frames_every") or 1))
    fps = max(1.0, rate / every)
    out.parent.mkdir(parents=True, exist_ok=True)
    writer = None
    size: tuple[int, int] | None = None
    n = 0
    path = out
    try:
        for s in with_frames:
            img = rec.frame(s)
            if img is None:  # killed while writing this frame: it was never renamed into place
                continue
            frame = draw_overlay(img, s, (int(cam[0]), int(cam[1])))
            if writer is None:
                writer, path, note = _open_writer(out, fps, (frame.shape[1], frame.shape[0]))
                if note:
                    Console(stderr=True, highlight=False).print(f"note: {note} to {path}", markup=False)
            elif (frame.shape[1], frame.shape[0]) != size:
                continue
            size = (frame.shape[1], frame.shape[0])
            writer.write(frame)
            n += 1
    finally:
        if writer is not None:
            writer.release()
    if n == 0:
        raise RecordingError(f"{rec.path}: none of the recorded frames could be read")
    return path, n


def tree_for(rec: Recording):
    """A display tree of the recording's profile (for tests and tools that render one tick)."""
    return build_tree(rec.profile)


def render_tick(rec: Recording, index: int, width: int = 100) -> str:
    """Plain text of the live panel for tick ``index`` (its ``i``) of ``rec``."""
    for s in rec.ticks:
        if s.get("i") == index:
            return render_text(s, tree_for(rec), width)
    raise RecordingError(f"{rec.path} has no tick {index}")


__all__ = ["draw_overlay", "render_tick", "render_video", "replay"]
