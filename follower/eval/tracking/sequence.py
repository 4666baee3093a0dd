"""A tracking sequence and its ``.npz`` file: frames, ego-motion, ground truth, detections."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from follower.types import CameraInfo, Detection

FPS = 15.0
SEQ_SECONDS = 8.0
KINDS = ("crossing", "occlusion", "turn", "lookalike")
FORMAT_VERSION = 3  # 2: the solid-torso person model; 3: people's positions in the truth
GT_MIN_VISIBLE = 0.3


@dataclass
class TrackingSequence:
    name: str
    kind: str
    frames: list[bytes]  # JPEG
    t: np.ndarray  # (F,)
    ego: np.ndarray  # (F, 2) d_yaw, d_pitch since the previous frame
    gt: np.ndarray  # (G, 9) frame, person_id, x1, y1, x2, y2, visible_fraction, x, y (every person with a visible
    # pixel; x, y: odometry frame, m; the robot only turns in place, so odometry is the world)
    dets: np.ndarray  # (D, 6) frame, x1, y1, x2, y2, score (truth + noise)
    target_id: int
    camera: CameraInfo
    lookalike_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))  # scripted look-alikes (scenes.py)
    crossers: int = 0  # people scripted to cross (crossing and lookalike kinds)

    def image(self, k: int) -> np.ndarray:
        bgr = cv2.imdecode(np.frombuffer(self.frames[k], np.uint8), cv2.IMREAD_COLOR)
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def detections(self, k: int) -> list[Detection]:
        rows = self.dets[self.dets[:, 0] == k]
        return [Detection((float(r[1]), float(r[2]), float(r[3]), float(r[4])), float(r[5])) for r in rows]

    def truth(self, k: int, min_visible: float = GT_MIN_VISIBLE) -> tuple[np.ndarray, np.ndarray]:
        rows = self.gt[(self.gt[:, 0] == k) & (self.gt[:, 6] >= min_visible)]
        return rows[:, 1].astype(np.int64), rows[:, 2:6]

    def positions(self, k: int, min_visible: float = GT_MIN_VISIBLE) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(ids, boxes, xy)`` of the people in frame ``k`` (``xy``: odometry frame, m)."""
        rows = self.gt[(self.gt[:, 0] == k) & (self.gt[:, 6] >= min_visible)]
        return rows[:, 1].astype(np.int64), rows[:, 2:6], rows[:, 7:9]

    def __len__(self) -> int:
        return len(self.frames)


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
        lookalike_ids=np.asarray(seq.lookalike_ids, dtype=np.int64),
        crossers=seq.crossers,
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
        lookalike_ids=z["lookalike_ids"] if "lookalike_ids" in z.files else np.zeros(0, np.int64),
        crossers=int(z["crossers"]) if "crossers" in z.files else 0,
    )
