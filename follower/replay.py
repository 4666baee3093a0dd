"""``follower replay DIR``: play a flight recording back in the run's terminal view, or as a video.

The views draw from the recorded snapshots exactly as they drew from the live ones, with the
tree from ``build_tree(recorded profile)``: no robot, simulator or model is needed.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console

from follower.record import Recording, RecordingError, load_recording
from follower.tree import build_tree
from follower.view import LiveView, LogView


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
    console = console or Console(highlight=False)
    _warn(console, rec)
    if video is not None:
        out, n = render_video(rec, Path(video))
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
        for k, s in enumerate(rec.ticks):
            if not fast:
                wait = (s["t"] - t0_rec) / speed - (time.perf_counter() - t0_wall)
                if wait > 0:
                    time.sleep(wait)
            if use_live:
                view.show(s, profile, force=(k == last))
            else:
                view.show(s)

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
    import cv2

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


def _num(v: Any, spec: str) -> str:
    return "-" if v is None else f"{v:{spec}}"


def draw_overlay(img_rgb: np.ndarray, s: dict[str, Any], cam_size: tuple[int, int], out_width: int = 480) -> np.ndarray:
    """One video frame (BGR): the recorded image with boxes, track ids, the target, the tree's state."""
    import cv2

    h0, w0 = img_rgb.shape[:2]
    k = max(1.0, out_width / w0)
    img = cv2.cvtColor(img_rgb, cv2.COLOR_RGB2BGR)
    if k != 1.0:
        img = cv2.resize(img, (round(w0 * k), round(h0 * k)), interpolation=cv2.INTER_LINEAR)
    sx = img.shape[1] / cam_size[0]
    sy = img.shape[0] / cam_size[1]

    def pt(x, y):
        return int(round(x * sx)), int(round(y * sy))

    for d in s.get("detections") or []:
        cv2.rectangle(img, pt(d[0], d[1]), pt(d[2], d[3]), GREY, 1)
    tid = s.get("target_id")
    for t in s.get("tracks") or []:
        is_target = tid is not None and t[0] == tid
        color = GREEN if is_target else YELLOW
        p1, p2 = pt(t[1], t[2]), pt(t[3], t[4])
        cv2.rectangle(img, p1, p2, color, 3 if is_target else 1)
        label = f"TARGET {t[0]}" if is_target else f"id {t[0]}"
        ly = p1[1] - 4 if p1[1] >= 16 else p1[1] + 14
        cv2.putText(img, label, (p1[0] + 3, ly), cv2.FONT_HERSHEY_SIMPLEX, 0.45, color, 1, cv2.LINE_AA)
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
    from follower.view import render_text

    for s in rec.ticks:
        if s.get("i") == index:
            return render_text(s, tree_for(rec), width)
    raise RecordingError(f"{rec.path} has no tick {index}")


__all__ = ["draw_overlay", "render_tick", "render_video", "replay"]
