"""MCAP for Foxglove (and ROS 2 tooling): ``follower run --record-mcap FILE.mcap`` and
``follower replay DIR --mcap FILE.mcap``.

Written with the ``mcap`` library, messages JSON-encoded and described by JSON schemas named
after Foxglove's well-known schemas (``foxglove.CompressedImage``, ``foxglove.ImageAnnotations``,
``foxglove.RawImage``, ``foxglove.FrameTransform``, ``foxglove.SceneUpdate``, ``foxglove.Log``),
so Foxglove shows images, boxes, the 3-D scene and logs without configuration; the rest is plain
JSON (``follower.*`` schemas) that Foxglove plots and tabulates. Byte fields are base64 strings,
as Foxglove's JSON encoding of those schemas expects. No protobuf or flatbuffers dependency.

Every message's log and publish time is the robot's clock (``robot_time``, ns). Topics
(:data:`TOPICS`; the README lists them):

    /camera/top/image         foxglove.CompressedImage  (JPEG, frame camera_top)
    /camera/top/annotations   foxglove.ImageAnnotations (boxes; the target green and labelled)
    /camera/depth/image       foxglove.RawImage         (16UC1, millimetres)
    /tf                       foxglove.FrameTransform   (world -> base_link, each tick)
    /scene/static             foxglove.SceneUpdate      (walls, furniture; simulation)
    /scene/people             foxglove.SceneUpdate      (target, others, laser; base_link)
    /scene/path               foxglove.SceneUpdate      (the robot's path; world)
    /log                      foxglove.Log              (node status changes, safety rules)
    /follower/tree            JSON: each node's status and feedback this tick, and the tree as text
    /follower/command         JSON: the command sent, the safety rules that fired
    /follower/metrics         JSON: distance, bearing, tick / detector / tracker ms, head angles
    /follower/snapshot        JSON: the whole per-tick snapshot (what the flight recorder writes)
"""

from __future__ import annotations

import base64
import json
import math
from functools import partial
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from follower.viz.scene import (
    CMD_NAMES,
    SceneLogger,
    StaticScene,
    TickScene,
    VizError,
    check_writable,
    write_recording,
)

TOPICS = {
    "/camera/top/image": "foxglove.CompressedImage",
    "/camera/top/annotations": "foxglove.ImageAnnotations",
    "/camera/depth/image": "foxglove.RawImage",
    "/tf": "foxglove.FrameTransform",
    "/scene/static": "foxglove.SceneUpdate",
    "/scene/people": "foxglove.SceneUpdate",
    "/scene/path": "foxglove.SceneUpdate",
    "/log": "foxglove.Log",
    "/follower/tree": "follower.Tree",
    "/follower/command": "follower.Command",
    "/follower/metrics": "follower.Metrics",
    "/follower/snapshot": "follower.Snapshot",
}
PATH_EVERY = 5


class McapError(VizError):
    """The MCAP file could not be written."""


# ---------------------------------------------------------------- JSON schemas (field names as Foxglove's)
def _o(title: str | None = None, **props: Any) -> dict[str, Any]:
    d: dict[str, Any] = {"type": "object", "properties": props}
    if title:
        d["title"] = title
    return d


def _arr(item: dict[str, Any]) -> dict[str, Any]:
    return {"type": "array", "items": item}


NUM, INT, STR, BOOL = {"type": "number"}, {"type": "integer"}, {"type": "string"}, {"type": "boolean"}
BYTES = {"type": "string", "contentEncoding": "base64"}
TIME = _o("time", sec={"type": "integer", "minimum": 0}, nsec={"type": "integer", "minimum": 0, "maximum": 999999999})
DURATION = _o("duration", sec=INT, nsec={"type": "integer", "minimum": 0, "maximum": 999999999})
VEC3 = _o("foxglove.Vector3", x=NUM, y=NUM, z=NUM)
QUAT = _o("foxglove.Quaternion", x=NUM, y=NUM, z=NUM, w=NUM)
COLOR = _o("foxglove.Color", r=NUM, g=NUM, b=NUM, a=NUM)
POSE = _o("foxglove.Pose", position=VEC3, orientation=QUAT)
POINT2 = _o("foxglove.Point2", x=NUM, y=NUM)
POINT3 = _o("foxglove.Point3", x=NUM, y=NUM, z=NUM)


def _schema(title: str, description: str, **props: Any) -> dict[str, Any]:
    return {"title": title, "description": description, **_o(None, **props)}


SCHEMAS: dict[str, dict[str, Any]] = {
    "foxglove.CompressedImage": _schema("foxglove.CompressedImage", "A compressed image", timestamp=TIME, frame_id=STR, data=BYTES, format=STR),
    "foxglove.RawImage": _schema(
        "foxglove.RawImage", "A raw image", timestamp=TIME, frame_id=STR, width=INT, height=INT, encoding=STR, step=INT, data=BYTES
    ),
    "foxglove.ImageAnnotations": _schema(
        "foxglove.ImageAnnotations",
        "Array of annotations for a 2D image",
        circles=_arr(_o("foxglove.CircleAnnotation", timestamp=TIME, position=POINT2, diameter=NUM, thickness=NUM, fill_color=COLOR, outline_color=COLOR)),
        points=_arr(
            _o(
                "foxglove.PointsAnnotation", timestamp=TIME, type={"type": "integer", "description": "0 UNKNOWN, 1 POINTS, 2 LINE_LOOP, 3 LINE_STRIP, 4 LINE_LIST"},
                points=_arr(POINT2), outline_color=COLOR, outline_colors=_arr(COLOR), fill_color=COLOR, thickness=NUM,
            )
        ),
        texts=_arr(_o("foxglove.TextAnnotation", timestamp=TIME, position=POINT2, text=STR, font_size=NUM, text_color=COLOR, background_color=COLOR)),
    ),
    "foxglove.FrameTransform": _schema(
        "foxglove.FrameTransform", "A transform between two reference frames in 3D space",
        timestamp=TIME, parent_frame_id=STR, child_frame_id=STR, translation=VEC3, rotation=QUAT,
    ),
    "foxglove.SceneUpdate": _schema(
        "foxglove.SceneUpdate",
        "An update to the entities displayed in a 3D scene",
        deletions=_arr(_o("foxglove.SceneEntityDeletion", timestamp=TIME, type={"type": "integer", "description": "0 MATCHING_ID, 1 ALL"}, id=STR)),
        entities=_arr(
            _o(
                "foxglove.SceneEntity",
                timestamp=TIME, frame_id=STR, id=STR, lifetime=DURATION, frame_locked=BOOL,
                metadata=_arr(_o("foxglove.KeyValuePair", key=STR, value=STR)),
                cubes=_arr(_o("foxglove.CubePrimitive", pose=POSE, size=VEC3, color=COLOR)),
                spheres=_arr(_o("foxglove.SpherePrimitive", pose=POSE, size=VEC3, color=COLOR)),
                lines=_arr(
                    _o(
                        "foxglove.LinePrimitive", type={"type": "integer", "description": "0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST"},
                        pose=POSE, thickness=NUM, scale_invariant=BOOL, points=_arr(POINT3), color=COLOR, colors=_arr(COLOR), indices=_arr(INT),
                    )
                ),
                texts=_arr(_o("foxglove.TextPrimitive", pose=POSE, billboard=BOOL, font_size=NUM, scale_invariant=BOOL, color=COLOR, text=STR)),
            )
        ),
    ),
    "foxglove.Log": _schema(
        "foxglove.Log", "A log message",
        timestamp=TIME, level={"type": "integer", "description": "0 UNKNOWN, 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL"},
        message=STR, name=STR, file=STR, line=INT,
    ),
    "follower.Tree": _schema(
        "follower.Tree", "Each behaviour-tree node's status and feedback this tick (INVALID: not ticked), and the tree as the live view drew it",
        tick=INT, t=NUM, nodes=_arr(_o(None, name=STR, status=STR, feedback=STR)), text=STR,
    ),
    "follower.Command": _schema(
        "follower.Command", "The command that reached the robot this tick and the safety rules that changed it",
        tick=INT, **{n: NUM for n in CMD_NAMES}, safety=_arr(STR), sent=BOOL,
    ),
    "follower.Metrics": _schema(
        "follower.Metrics", "Per-tick figures",
        tick=INT, t=NUM, distance_m=NUM, bearing_deg=NUM, tick_ms=NUM, detector_ms=NUM, tracker_ms=NUM, loop_hz=NUM,
        truth_distance_m=NUM, head_yaw=NUM, head_pitch=NUM, target_id=INT, people=INT,
    ),
    "follower.Snapshot": {"title": "follower.Snapshot", "description": "The per-tick snapshot of follower.view (one flight-recorder line)", "type": "object"},
}


# ---------------------------------------------------------------- message helpers
def _time(t: float) -> dict[str, int]:
    ns = max(0, int(round(t * 1e9)))
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _rgba(rgb: tuple[int, int, int], a: float = 1.0) -> dict[str, float]:
    return {"r": rgb[0] / 255.0, "g": rgb[1] / 255.0, "b": rgb[2] / 255.0, "a": a}


def _yaw_quat(yaw: float) -> dict[str, float]:
    return {"x": 0.0, "y": 0.0, "z": math.sin(yaw / 2.0), "w": math.cos(yaw / 2.0)}


def _pose(x: float, y: float, z: float, yaw: float = 0.0) -> dict[str, Any]:
    return {"position": {"x": x, "y": y, "z": z}, "orientation": _yaw_quat(yaw)}


GREEN, YELLOW, GREY, RED, BLUE = (0, 200, 0), (255, 200, 0), (170, 170, 170), (230, 40, 40), (60, 120, 255)
LOG_INFO, LOG_WARNING = 2, 3


class McapWriter:
    """Writes :class:`TickScene` s to one MCAP file."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._f = open(self.path, "wb")  # noqa: SIM115 - closed in close()
        except OSError as e:
            raise McapError(f"cannot write the MCAP file {self.path}: {e.strerror or e}") from None
        self.w = Writer(self._f, compression=CompressionType.ZSTD)
        self.w.start(profile="", library="follower")
        self._schema_ids = {name: self.w.register_schema(name=name, encoding="jsonschema", data=json.dumps(s).encode()) for name, s in SCHEMAS.items()}
        self.channels = {
            topic: self.w.register_channel(topic=topic, message_encoding="json", schema_id=self._schema_ids[schema]) for topic, schema in TOPICS.items()
        }
        self.counts = {topic: 0 for topic in TOPICS}
        self._seq = 0
        self._path: list[dict[str, float]] = []
        self._last_status: dict[str, str] = {}
        self._static: StaticScene | None = None
        self._static_written = False
        self.ticks = 0
        self.last_time_ns = -1
        self.closed = False

    def _put(self, topic: str, t: float, msg: dict[str, Any]) -> None:
        ns = max(0, int(round(t * 1e9)))
        self.last_time_ns = ns
        self._seq += 1
        self.w.add_message(self.channels[topic], log_time=ns, publish_time=ns, sequence=self._seq, data=json.dumps(msg, separators=(",", ":"), allow_nan=False).encode())
        self.counts[topic] += 1

    def log_static(self, st: StaticScene | None) -> None:
        self._static = st

    def _write_static(self, t: float) -> None:
        self._static_written = True
        st = self._static
        if st is None:
            return
        ts = _time(t)
        ents = []
        if st.walls:
            pts = []
            for x1, y1, x2, y2 in st.walls:
                pts += [{"x": x1, "y": y1, "z": 0.0}, {"x": x2, "y": y2, "z": 0.0}]
            ents.append(
                {
                    "timestamp": ts, "frame_id": "world", "id": "walls", "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
                    "lines": [{"type": 2, "pose": _pose(0, 0, 0), "thickness": 0.05, "scale_invariant": False, "points": pts, "color": _rgba((120, 120, 110)), "colors": [], "indices": []}],
                    "cubes": [{"pose": _pose((x1 + x2) / 2, (y1 + y2) / 2, st.wall_height / 2, math.atan2(y2 - y1, x2 - x1)), "size": {"x": math.hypot(x2 - x1, y2 - y1), "y": 0.05, "z": st.wall_height}, "color": _rgba((200, 200, 190), 0.35)} for x1, y1, x2, y2 in st.walls],
                    "spheres": [], "texts": [],
                }
            )
        if st.boxes:
            ents.append(
                {
                    "timestamp": ts, "frame_id": "world", "id": "furniture", "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [],
                    "cubes": [{"pose": _pose(b[0], b[1], b[4] / 2), "size": {"x": b[2], "y": b[3], "z": b[4]}, "color": {"r": b[5][0], "g": b[5][1], "b": b[5][2], "a": 1.0}} for b in st.boxes],
                    "lines": [], "spheres": [], "texts": [],
                }
            )
        if ents:
            self._put("/scene/static", t, {"deletions": [], "entities": ents})

    def log(self, sc: TickScene) -> None:
        t = sc.t
        ts = _time(t)
        if not self._static_written:
            self._write_static(t)
        if sc.jpeg:
            self._put("/camera/top/image", t, {"timestamp": ts, "frame_id": "camera_top", "data": base64.b64encode(sc.jpeg).decode(), "format": "jpeg"})
        boxes = []
        texts = []
        for box, _score in sc.detections:
            boxes.append(self._rect(ts, box, GREY, 1.0))
        for tid, box, _score, is_target in sc.tracks:
            color = GREEN if is_target else YELLOW
            boxes.append(self._rect(ts, box, color, 3.0 if is_target else 1.5))
            texts.append(
                {
                    "timestamp": ts, "position": {"x": box[0] + 2, "y": max(box[1] - 2, 10.0)}, "text": f"TARGET {tid}" if is_target else f"id {tid}",
                    "font_size": 10.0, "text_color": _rgba(color), "background_color": _rgba((0, 0, 0), 0.6),
                }
            )
        self._put("/camera/top/annotations", t, {"circles": [], "points": boxes, "texts": texts})
        if sc.depth_mm is not None:
            h, w = sc.depth_mm.shape[:2]
            self._put(
                "/camera/depth/image", t,
                {"timestamp": ts, "frame_id": "camera_depth", "width": int(w), "height": int(h), "encoding": "16UC1", "step": int(w) * 2, "data": base64.b64encode(sc.depth_mm.astype("<u2").tobytes()).decode()},
            )
        if sc.robot_pose is not None:
            x, y, yaw = sc.robot_pose
            self._put("/tf", t, {"timestamp": ts, "parent_frame_id": "world", "child_frame_id": "base_link", "translation": {"x": x, "y": y, "z": 0.0}, "rotation": _yaw_quat(yaw)})
            if not self._path or math.hypot(x - self._path[-1]["x"], y - self._path[-1]["y"]) > 0.01:
                self._path.append({"x": x, "y": y, "z": 0.01})
            if self.ticks % PATH_EVERY == 0 and len(self._path) >= 2:
                self._put_path(t)
        spheres = [{"pose": _pose(0.0, 0.0, 0.6), "size": {"x": 0.48, "y": 0.48, "z": 1.2}, "color": _rgba((200, 200, 220), 0.6)}]
        labels = []
        if sc.target_xy is not None:
            spheres.append({"pose": _pose(sc.target_xy[0], sc.target_xy[1], 0.9), "size": {"x": 0.36, "y": 0.36, "z": 0.36}, "color": _rgba(GREEN)})
            labels.append({"pose": _pose(sc.target_xy[0], sc.target_xy[1], 1.3), "billboard": True, "font_size": 14.0, "scale_invariant": True, "color": _rgba(GREEN), "text": f"TARGET {sc.target_id}"})
        for ox, oy in sc.others_xy:
            spheres.append({"pose": _pose(ox, oy, 0.9), "size": {"x": 0.3, "y": 0.3, "z": 0.3}, "color": _rgba(YELLOW)})
        if sc.laser_xy is not None:
            spheres += [{"pose": _pose(float(px), float(py), 0.034), "size": {"x": 0.04, "y": 0.04, "z": 0.04}, "color": _rgba(RED)} for px, py in sc.laser_xy]
        self._put(
            "/scene/people", t,
            {"deletions": [], "entities": [{"timestamp": ts, "frame_id": "base_link", "id": "people", "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": True, "metadata": [{"key": "others_source", "value": sc.others_source}], "spheres": spheres, "texts": labels, "cubes": [], "lines": []}]},
        )
        for name, status, fb in sc.nodes:
            if self._last_status.get(name) != status:
                self._last_status[name] = status
                self._put("/log", t, {"timestamp": ts, "level": LOG_INFO, "message": f"{name}: {status}" + (f" ({fb})" if fb else ""), "name": "tree", "file": "", "line": 0})
        if sc.safety:
            self._put("/log", t, {"timestamp": ts, "level": LOG_WARNING, "message": "safety: " + ", ".join(sc.safety), "name": "safety", "file": "", "line": 0})
        self._put("/follower/tree", t, {"tick": sc.i, "t": t, "nodes": [{"name": n, "status": s, "feedback": f} for n, s, f in sc.nodes], "text": sc.tree_text})
        cmd = {n: (float(v) if v is not None else None) for n, v in zip(CMD_NAMES, sc.cmd or [None] * 5)}
        self._put("/follower/command", t, {"tick": sc.i, **cmd, "safety": sc.safety, "sent": sc.cmd is not None})
        metrics: dict[str, Any] = {"tick": sc.i, "t": t, **sc.scalars, "target_id": sc.target_id}
        if sc.head is not None:
            metrics["head_yaw"], metrics["head_pitch"] = sc.head
        self._put("/follower/metrics", t, metrics)
        self._put("/follower/snapshot", t, sc.snapshot)
        self.ticks += 1

    @staticmethod
    def _rect(ts: dict[str, int], box: tuple[float, float, float, float], color: tuple[int, int, int], thickness: float) -> dict[str, Any]:
        x1, y1, x2, y2 = box
        return {
            "timestamp": ts, "type": 2, "points": [{"x": x1, "y": y1}, {"x": x2, "y": y1}, {"x": x2, "y": y2}, {"x": x1, "y": y2}],
            "outline_color": _rgba(color), "outline_colors": [], "fill_color": _rgba(color, 0.0), "thickness": thickness,
        }

    def _put_path(self, t: float) -> None:
        self._put(
            "/scene/path", t,
            {"deletions": [], "entities": [{"timestamp": _time(t), "frame_id": "world", "id": "path", "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False, "metadata": [], "lines": [{"type": 0, "pose": _pose(0, 0, 0), "thickness": 0.03, "scale_invariant": False, "points": list(self._path), "color": _rgba(BLUE), "colors": [], "indices": []}], "cubes": [], "spheres": [], "texts": []}]},
        )

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        try:
            self.w.finish()
        finally:
            self._f.close()


class McapLogger(SceneLogger):
    """``FollowerApp.on_tick`` callback: writes every tick of a live run to an MCAP file."""

    def __init__(self, path: Path, image_every: int = 1, depth_every: int = 1, process: bool = True) -> None:
        check_writable(Path(path), "the MCAP file")  # the error now, in this process
        super().__init__(partial(McapWriter, path), image_every, depth_every, process=process)


def convert_recording(directory: Path, out: Path) -> tuple[Path, int, int]:
    """A flight recording as an MCAP file; returns (path, ticks, images)."""
    w = McapWriter(out)
    write_recording(directory, w)
    return Path(out), w.ticks, w.counts["/camera/top/image"]


def read_mcap(path: Path | str):
    """Every message of an MCAP file, read back with the ``mcap`` reader: list of (topic, schema name, log_time ns, decoded JSON)."""
    out = []
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.append((channel.topic, schema.name if schema is not None else None, message.log_time, json.loads(message.data)))
    return out


__all__ = ["SCHEMAS", "TOPICS", "McapLogger", "McapWriter", "convert_recording", "read_mcap"]
