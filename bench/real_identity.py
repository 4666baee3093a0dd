"""Who carries the target id on real footage: a contact sheet of the target's crops, and counts.

Why: the tracker's identity figures elsewhere come from simulator renders; this measures the same
stack on real pedestrians (issue #14). It runs ``follower perceive``'s Python API
(:func:`follower.perceive.perceive`: the profile's detector, the tracker with its auto-lock on the
most central confirmed person, its ``ambiguity()``), unchanged, over a video, e.g. OpenCV's
``vtest.avi`` (Debian's ``opencv-doc``: ``apt-get download opencv-doc && dpkg -x opencv-doc_*.deb
/tmp/ocvdoc``)::

    .venv/bin/python bench/real_identity.py /tmp/ocvdoc/x/usr/share/doc/opencv-doc/examples/data/vtest.avi \\
        --detector hog --every 20 --out out/real_identity_hog

How: the only addition to ``perceive`` is a thin subclass of the tracker, swapped in for the run,
that after each ``update`` notes the target's box, the never-reused ``uid`` of the internal track
carrying the target id (it changes when the tracker re-acquires the target on another track) and
the ambiguity, and keeps a crop of the target. Every frame is tracked; the sheet shows every
``--every``-th frame. Written into ``--out``:

* ``sheet.png``: the target's crop every N frames, labelled with the frame number and the internal
  track uid (``new`` and a green edge: another uid than the previous crop's); a frame without a
  target box is a plain tile saying why: ``abstain`` (orange: the tracker's ``ambiguity()`` is set,
  it cannot tell candidates apart, so it re-acquires nobody), ``lost`` (grey: locked but not
  matched this frame, and nobody re-acquired) or ``no lock`` (grey: before the first lock);
* ``target_sheet.png``: only the frames with a target box (all of them, or evenly thinned to
  ``--target-tiles``): where the sheet above is mostly grey, this one shows who held the id;
* ``real_identity.json``: frames, frames with a target box, frames lost, frames abstained (with
  segments), target id changes, re-acquisitions (frame, uid before and after), the detector, the
  commit and whether ``follower/perception`` had uncommitted changes;
* ``perceive/``: ``perceive``'s own ``perception.json`` and ``frames.jsonl``;
* ``crops/`` (with ``--crops``): every frame's target crop as a JPEG, to check a sheet closely.

The number of distinct people carrying the target id is not computed: count it by eye on the
sheet (the tracker's uids only say when it *thinks* it switched track).
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import follower.perceive as perceive_mod
from follower.config import REPO_ROOT, load_profile
from follower.perceive import segments

DEFAULT_VIDEO = "/tmp/ocvdoc/x/usr/share/doc/opencv-doc/examples/data/vtest.avi"
TILE_W, CROP_H, LABEL_H = 72, 144, 30
GREY, ORANGE_BGR, GREEN_BGR = (110, 110, 110), (0, 140, 255), (0, 200, 0)


# ----------------------------------------------------------------------------- instrumentation


def _crop(rgb: np.ndarray, box: tuple[float, float, float, float], margin: float = 0.1) -> np.ndarray:
    h, w = rgb.shape[:2]
    x1, y1, x2, y2 = box
    mx, my = (x2 - x1) * margin, (y2 - y1) * margin
    a, b = max(0, int(np.floor(x1 - mx))), max(0, int(np.floor(y1 - my)))
    c, d = min(w, int(np.ceil(x2 + mx))), min(h, int(np.ceil(y2 + my)))
    if c <= a or d <= b:
        return np.zeros((2, 2, 3), np.uint8)
    return rgb[b:d, a:c].copy()


@contextlib.contextmanager
def recording_tracker(log: list[dict[str, Any]]):
    """Swap ``follower.perceive.Tracker`` for a subclass that notes the target after each update."""
    base = perceive_mod.Tracker

    class RecordingTracker(base):  # type: ignore[misc, valid-type]
        def update(self, detections, image, t, *args, **kwargs):
            out = super().update(detections, image, t, *args, **kwargs)
            target = self.target()
            amb = None
            fn = getattr(self, "ambiguity", None)
            if callable(fn):
                try:
                    amb = fn()
                except TypeError:
                    amb = fn(t)
            uid = None
            find = getattr(self, "_find", None)
            if target is not None and callable(find):
                inner = find(self.target_id)
                uid = getattr(inner, "uid", None)
            log.append({
                "t": float(t),
                "target_id": self.target_id,
                "box": None if target is None else [float(v) for v in target.box],
                "uid": uid,
                "ambiguity": None if not amb else str(getattr(amb, "reason", amb)),
                "crop": None if target is None else _crop(image, target.box),
            })
            return out

    perceive_mod.Tracker = RecordingTracker
    try:
        yield
    finally:
        perceive_mod.Tracker = base


# ----------------------------------------------------------------------------- sheet


def _status(rec: dict[str, Any]) -> str:
    if rec["box"] is not None:
        return "target"
    if rec["ambiguity"]:
        return "abstain"
    return "lost" if rec["target_id"] is not None else "no lock"


def _tile(rec: dict[str, Any], frame: int, uid_changed: bool) -> np.ndarray:
    tile = np.full((CROP_H + LABEL_H, TILE_W, 3), 30, np.uint8)
    st = _status(rec)
    if st == "target":
        crop = cv2.cvtColor(rec["crop"], cv2.COLOR_RGB2BGR)
        ch, cw = crop.shape[:2]
        k = min(TILE_W / cw, CROP_H / ch)
        nw, nh = max(1, round(cw * k)), max(1, round(ch * k))
        crop = cv2.resize(crop, (nw, nh), interpolation=cv2.INTER_AREA if k < 1 else cv2.INTER_LINEAR)
        y0, x0 = (CROP_H - nh) // 2, (TILE_W - nw) // 2
        tile[y0:y0 + nh, x0:x0 + nw] = crop
        if uid_changed:
            cv2.rectangle(tile, (1, 1), (TILE_W - 2, CROP_H - 2), GREEN_BGR, 3)
        sub = "" if rec["uid"] is None else f"u{rec['uid']}" + (" new" if uid_changed else "")
    else:
        tile[:CROP_H] = ORANGE_BGR if st == "abstain" else GREY
        cv2.putText(tile, st, (4, CROP_H // 2 + 4), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        sub = ""
    cv2.putText(tile, f"f{frame}", (3, CROP_H + 13), cv2.FONT_HERSHEY_SIMPLEX, 0.4, (255, 255, 255), 1, cv2.LINE_AA)
    if sub:
        cv2.putText(tile, sub, (3, CROP_H + 26), cv2.FONT_HERSHEY_SIMPLEX, 0.37, (200, 200, 200), 1, cv2.LINE_AA)
    return tile


def contact_sheet(
    log: list[dict[str, Any]], picks: list[int], title: str, cols: int = 10
) -> tuple[np.ndarray, list[dict[str, Any]]]:
    """The sheet (BGR) of the frames ``picks`` and what each tile shows."""
    tiles, shown, last_uid = [], [], None
    for i in picks:
        rec = log[i]
        changed = rec["uid"] is not None and last_uid is not None and rec["uid"] != last_uid
        tiles.append(_tile(rec, i, changed))
        shown.append({"frame": i, "status": _status(rec), "uid": rec["uid"]})
        if rec["uid"] is not None:
            last_uid = rec["uid"]
    cols = max(1, min(cols, len(tiles)))
    rows = (len(tiles) + cols - 1) // cols
    th, tw = CROP_H + LABEL_H, TILE_W
    gap = 2
    W = cols * tw + (cols + 1) * gap
    head = 22
    sheet = np.full((head + rows * th + (rows + 1) * gap, W, 3), 15, np.uint8)
    cv2.putText(sheet, title, (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    for k, tile in enumerate(tiles):
        r, c = divmod(k, cols)
        y, x = head + gap + r * (th + gap), gap + c * (tw + gap)
        sheet[y:y + th, x:x + tw] = tile
    return sheet, shown


def write_png(path: Path, bgr: np.ndarray, max_kb: int) -> str:
    """Write ``bgr`` as PNG; above ``max_kb`` shrink it by 0.85 steps until it fits. How it was written."""
    scale = 1.0
    img = bgr
    while True:
        cv2.imwrite(str(path), img, [cv2.IMWRITE_PNG_COMPRESSION, 9])
        if max_kb <= 0 or path.stat().st_size <= max_kb * 1024 or scale < 0.3:
            return "full size" if scale == 1.0 else f"scaled {scale:.2f} to fit {max_kb} KB"
        scale *= 0.85
        img = cv2.resize(bgr, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA)


# ----------------------------------------------------------------------------- figures


def _git(*args: str) -> str:
    try:
        r = subprocess.run(["git", *args], check=False, cwd=REPO_ROOT, capture_output=True, text=True, timeout=10)
        return r.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def figures(log: list[dict[str, Any]], summary: dict[str, Any], kind: str, every: int) -> dict[str, Any]:
    st = [_status(r) for r in log]
    ids = [r["target_id"] for r in log if r["target_id"] is not None]
    id_changes = sum(1 for a, b in itertools.pairwise(ids) if a != b)
    reacq, last_uid, last_seen = [], None, None
    for i, r in enumerate(log):
        if r["uid"] is None:
            continue
        if last_uid is not None and r["uid"] != last_uid:
            reacq.append({"frame": i, "from_uid": last_uid, "to_uid": r["uid"], "gap_frames": i - last_seen - 1})
        last_uid, last_seen = r["uid"], i
    lock = next((i for i, r in enumerate(log) if r["target_id"] is not None), None)
    n_lost = st.count("lost") + st.count("abstain")
    locked = len(log) - lock if lock is not None else 0

    def runs(keep: tuple[str, ...]) -> list[dict[str, int]]:
        return [{"start": s["start"], "end": s["end"]} for s in segments([1 if s in keep else None for s in st])]

    reasons: dict[str, int] = {}
    for r in log:
        if r["ambiguity"]:
            reasons[r["ambiguity"]] = reasons.get(r["ambiguity"], 0) + 1
    return {
        "source": summary.get("source"),
        "detector": summary.get("detector"),
        "detector_kind": kind,
        "embedder": summary.get("embedder"),
        "image_size": summary.get("image_size"),
        "frames": len(log),
        "lock_frame": lock,
        "target_id": ids[0] if ids else None,
        "frames_with_target_box": st.count("target"),
        "frames_target_lost": n_lost,  # locked, no target box (abstained ones included)
        "frames_lost_not_abstained": st.count("lost"),
        "frames_abstained": st.count("abstain"),
        "abstained_fraction_of_locked": round(st.count("abstain") / locked, 4) if locked else None,
        "abstained_segments": runs(("abstain",)),
        "ambiguity_reasons": reasons,
        "lost_segments": runs(("lost", "abstain")),
        "target_id_changes": id_changes,
        "target_reacquisitions": reacq,  # the target id moved to another internal track (uid)
        "target_uid_segments": segments([r["uid"] for r in log]),
        "mean_boxes_per_frame": summary.get("mean_boxes_per_frame"),
        "distinct_track_ids": summary.get("distinct_track_ids"),
        "detector_ms_p50": summary.get("detector_ms_p50"),
        "tracker_ms_p50": summary.get("tracker_ms_p50"),
        "sheet_every": every,
    }


def code_state() -> dict[str, Any]:
    """The commit and ``follower/perception``'s uncommitted changes (taken before the run)."""
    return {
        "commit": _git("rev-parse", "--short", "HEAD"),
        "perception_modified": _git("status", "--short", "--", "follower/perception").splitlines(),
    }


def print_table(fig: dict[str, Any], sheet_path: Path) -> None:
    try:
        from rich.console import Console
        from rich.table import Table
    except ImportError:
        print(json.dumps({k: v for k, v in fig.items() if not isinstance(v, list)}, indent=1))
        return
    t = Table(title=f"target identity on {Path(str(fig['source'])).name}, {fig['detector']}")
    t.add_column("figure")
    t.add_column("value", justify="right")
    n = fig["frames"]
    def pct(v: int) -> str:
        return f"{v} ({100.0 * v / max(1, n):.1f} %)"
    t.add_row("frames", str(n))
    t.add_row("locked at frame", str(fig["lock_frame"]))
    t.add_row("frames with a target box", pct(fig["frames_with_target_box"]))
    t.add_row("frames target lost (all)", pct(fig["frames_target_lost"]))
    t.add_row("  of which abstained", pct(fig["frames_abstained"]))
    t.add_row("abstain episodes", str(len(fig["abstained_segments"])))
    t.add_row("target id changes", str(fig["target_id_changes"]))
    t.add_row("re-acquisitions (uid changes)", str(len(fig["target_reacquisitions"])))
    t.add_row("mean boxes / frame", str(fig["mean_boxes_per_frame"]))
    t.add_row("detector / tracker ms p50", f"{fig['detector_ms_p50']} / {fig['tracker_ms_p50']}")
    t.add_row("commit (perception modified?)", f"{fig['commit']} ({'yes' if fig['perception_modified'] else 'no'})")
    Console().print(t)
    print(f"sheet: {sheet_path}")


# ----------------------------------------------------------------------------- main


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description="Run follower perceive's detector + tracker over a real video; a contact sheet of the "
        "target's crops every N frames and identity figures (frames with a target box, lost, abstained, "
        "id changes, re-acquisitions).",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    ap.add_argument("video", nargs="?", default=DEFAULT_VIDEO, help="video file (or image folder / recording perceive reads)")
    ap.add_argument("--detector", choices=("hog", "cnn"), default="hog",
                    help="detector.kind: OpenCV HOG or the project's CenterNet")
    ap.add_argument("--every", type=int, default=20, help="one sheet tile every N frames (every frame is tracked)")
    ap.add_argument("--width", type=int, default=None, help="rescale frames to this width first (default: native)")
    ap.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    ap.add_argument("--profile", default="sim", help="profile name or YAML path")
    ap.add_argument("--set", dest="sets", action="append", default=[], help="profile override (repeatable), as follower --set")
    ap.add_argument("--cols", type=int, default=10, help="tiles per sheet row")
    ap.add_argument("--target-tiles", type=int, default=96,
                    help="at most this many tiles in target_sheet.png (the frames with a target box, evenly thinned; 0: none)")
    ap.add_argument("--target-cols", type=int, default=14, help="tiles per target_sheet.png row")
    ap.add_argument("--max-kb", type=int, default=380,
                    help="a sheet PNG over this size is written smaller (0: never)")
    ap.add_argument("--crops", action="store_true", help="also write every frame's target crop to OUT/crops/")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("--out", type=Path, default=Path("out/bench/real_identity"), help="output folder")
    ap.add_argument("--json", type=Path, default=None, help="also write the figures to this JSON file (make bench)")
    a = ap.parse_args(argv)
    if a.every < 1:
        ap.error("--every must be >= 1")
    if not Path(a.video).exists():
        why = (f"{a.video} not found: the real footage is Debian's opencv-doc examples "
               "(apt-get download opencv-doc && dpkg -x opencv-doc_*.deb /tmp/ocvdoc/x); skipped")
        print(why)
        if a.json:
            a.json.parent.mkdir(parents=True, exist_ok=True)
            a.json.write_text(json.dumps({"skipped": why}) + "\n", encoding="utf-8")
        return 0

    code = code_state()  # before the run: the code it imports is this
    prof = load_profile(a.profile, [f"detector.kind={a.detector}", *a.sets])
    log: list[dict[str, Any]] = []
    a.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with recording_tracker(log):
        summary = perceive_mod.perceive(
            prof, a.video, a.out / "perceive", max_frames=a.max_frames, width=a.width,
            write_frames="none", progress=not a.no_progress,
        )
    wall = time.perf_counter() - t0
    if len(log) != summary["frames"]:
        print(f"warning: {len(log)} tracker updates for {summary['frames']} frames", file=sys.stderr)
    fig = figures(log, summary, a.detector, a.every)
    fig.update(code)
    fig["wall_s"] = round(wall, 1)
    title = (f"{Path(str(fig['source'])).name} {fig['detector']} {fig['image_size'][0]}x{fig['image_size'][1]}: "
             f"target {fig['target_id']} every {a.every} frames; grey=lost, orange=abstain, new=another track (uid)")
    sheet, shown = contact_sheet(log, list(range(0, len(log), a.every)), title, a.cols)
    fig["sheet_tiles"] = shown
    sheet_path = a.out / "sheet.png"
    fig["sheet_png"] = write_png(sheet_path, sheet, a.max_kb)
    seen = [i for i, r in enumerate(log) if r["box"] is not None]
    if seen and a.target_tiles > 0:
        step = max(1, -(-len(seen) // a.target_tiles))
        title2 = (f"{Path(str(fig['source'])).name} {fig['detector']}: every {'' if step == 1 else f'{step}-th '}frame "
                  f"with a target box ({len(seen)} of {len(log)}); new=another internal track (uid)")
        sheet2, _ = contact_sheet(log, seen[::step], title2, a.target_cols)
        fig["target_sheet_png"] = write_png(a.out / "target_sheet.png", sheet2, a.max_kb)
    if a.crops:
        cdir = a.out / "crops"
        cdir.mkdir(exist_ok=True)
        for i, r in enumerate(log):
            if r["crop"] is not None:
                cv2.imwrite(str(cdir / f"{i:04d}_u{r['uid']}.jpg"), cv2.cvtColor(r["crop"], cv2.COLOR_RGB2BGR))
    (a.out / "real_identity.json").write_text(json.dumps(fig, indent=1) + "\n", encoding="utf-8")
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps(fig, indent=1) + "\n", encoding="utf-8")
    print_table(fig, sheet_path)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
