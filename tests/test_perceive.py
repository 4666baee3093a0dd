"""`follower perceive`: image folders, videos and recordings in; annotated frames and perception.json out.

tests/data/real/ holds six frames of OpenCV's vtest.avi (Debian's opencv-doc examples data,
Apache-2.0 / BSD-3-Clause), downscaled to 320×240: real footage, a few KB each.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from follower.config import load_profile
from follower.perceive import PerceiveError, open_source, perceive, segments
from follower.types import Detection

REAL = Path(__file__).parent / "data" / "real"
KEYS = ("frames", "boxes_per_frame", "detector_ms_p50", "detector_ms_p95", "tracker_ms_p50", "tracker_ms_p95",
        "distinct_track_ids", "target_id", "target_segments", "abstained_frames")


class WalkerDetector:
    """One person walking right, a second standing still: deterministic boxes for any image."""

    name = "fake"

    def __init__(self) -> None:
        self.n = 0

    def detect(self, image: np.ndarray) -> list[Detection]:
        self.n += 1
        x = 60.0 + 6.0 * self.n
        return [Detection((x, 60.0, x + 40.0, 180.0), 0.9), Detection((230.0, 70.0, 265.0, 175.0), 0.8)]

    def close(self) -> None:
        pass


@pytest.fixture(scope="module")
def profile():
    return load_profile("sim", ["tracker.embedder=histogram"])


def test_segments_are_inclusive_runs():
    assert segments([None, 3, 3, None, 3, 5, 5]) == [
        {"id": 3, "start": 1, "end": 2}, {"id": 3, "start": 4, "end": 4}, {"id": 5, "start": 5, "end": 6}]


def _image_folder(tmp_path: Path, n: int, depth_m: float | None = None) -> Path:
    """``n`` copies of a real frame as PNGs in a new folder; with ``depth_m``, a 16-bit depth PNG beside each (mm)."""
    folder = tmp_path / "imgs"
    folder.mkdir()
    img = cv2.imread(str(REAL / "vtest_000.jpg"))
    for k in range(n):
        cv2.imwrite(str(folder / f"{k:03d}.png"), img)
        if depth_m is not None:
            cv2.imwrite(str(folder / f"{k:03d}_depth.png"), np.full((240, 320), round(depth_m * 1000), np.uint16))
    return folder


def test_image_folder_writes_pngs_and_summary(tmp_path, profile):
    folder = _image_folder(tmp_path, 8)
    s = perceive(profile, folder, tmp_path / "out", progress=False, detector=WalkerDetector())
    for k in KEYS:
        assert k in s
    assert s["frames"] == 8 and s["boxes_per_frame"] == [2] * 8
    assert s["distinct_track_ids"] == 2
    assert s["target_id"] is not None
    seg = s["target_segments"]
    assert seg and seg[-1]["end"] == 7 and seg[0]["id"] == s["target_id"]
    assert len(list((tmp_path / "out" / "frames").glob("*.png"))) == 8
    on_disk = json.loads((tmp_path / "out" / "perception.json").read_text())
    assert on_disk["frames"] == 8
    lines = (tmp_path / "out" / "frames.jsonl").read_text().splitlines()
    assert len(lines) == 8 and json.loads(lines[-1])["state"] == "Follow"


def test_depth_beside_images_gives_the_pose(tmp_path, profile):
    folder = _image_folder(tmp_path, 6, depth_m=2.0)
    s = perceive(profile, folder, tmp_path / "out", progress=False, detector=WalkerDetector(), write_frames="none")
    assert s["frames"] == 6 and s["pose_frames"] == 6
    assert s["pose_valid_frames"] >= 1
    assert 1.5 < s["target_distance_m_p50"] < 2.5


def test_video_source_writes_a_video(tmp_path, profile):
    video = tmp_path / "clip.avi"
    w = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (320, 240))
    for f in sorted(REAL.glob("*.jpg")):
        w.write(cv2.imread(str(f)))
    w.release()
    src = open_source(video)
    assert src.kind == "video" and src.total == 6
    s = perceive(profile, video, tmp_path / "out", progress=False, detector=WalkerDetector())
    assert s["frames"] == 6 and s["source_kind"] == "video"
    out = Path(s["output"])
    assert out.is_file() and out.stat().st_size > 0
    cap = cv2.VideoCapture(str(out))
    assert int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 6
    cap.release()


def test_recording_source(tmp_path, profile):
    rec = tmp_path / "rec"
    (rec / "frames").mkdir(parents=True)
    (rec / "meta.json").write_text(json.dumps({"format": 1, "profile": profile.model_dump(mode="json")}))
    lines = []
    for k, f in enumerate(sorted(REAL.glob("*.jpg"))):
        name = f"frames/{k:08d}.jpg"
        cv2.imwrite(str(rec / name), cv2.imread(str(f)))
        lines.append(json.dumps({"i": k, "t": 0.1 * k, "frame": name}))
    lines.append(json.dumps({"i": 99, "t": 9.9}))  # a tick without a frame is skipped
    (rec / "ticks.jsonl").write_text("\n".join(lines) + "\n")
    s = perceive(profile, rec, tmp_path / "out", progress=False, detector=WalkerDetector(), every=2)
    assert s["source_kind"] == "recording" and s["frames"] == 3


def test_real_frames_with_the_profile_detector(tmp_path, profile):
    """End to end with the profile's own detector (the shipped CNN) on the real frames."""
    s = perceive(profile, REAL, tmp_path / "out", progress=False)
    assert s["frames"] == 6 and s["detector"] == "cnn"
    assert s["detector_ms_p50"] is not None and len(s["boxes_per_frame"]) == 6


def test_bad_sources(tmp_path, profile):
    with pytest.raises(PerceiveError, match="no such file"):
        open_source(tmp_path / "nope.mp4")
    (tmp_path / "empty").mkdir()
    with pytest.raises(PerceiveError, match="no images"):
        open_source(tmp_path / "empty")
    (tmp_path / "x.mp4").write_bytes(b"not a video")
    with pytest.raises(PerceiveError, match="cannot open"):
        open_source(tmp_path / "x.mp4")


def test_cli_perceive(tmp_path):
    from typer.testing import CliRunner

    from follower.cli import app

    r = CliRunner().invoke(app, ["perceive", str(REAL), "--out", str(tmp_path / "o"), "--no-progress", "--max-frames", "3",
                                 "--set", "tracker.embedder=histogram", "--frames", "none"])
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "o" / "perception.json").read_text())
    assert s["frames"] == 3
