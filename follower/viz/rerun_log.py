"""Rerun: a live viewer of a run (``follower run --rerun``), an ``.rrd`` recording
(``--rerun-save FILE.rrd``), or a flight recording converted (``follower replay DIR --rerun-save``).

Two timelines: ``robot_time`` (the robot's clock, seconds) and ``tick``. Entity paths (the
README lists them; :data:`ENTITIES` is the same list, and the default blueprint lays them out):

    camera/top                     the top camera image (JPEG)
    camera/top/detections          every detector box (grey)
    camera/top/tracks              tracked boxes, labelled ``id N``; the target ``TARGET N``, green and thicker
    camera/depth                   the depth image (16-bit PNG, millimetres)
    world/walls, world/furniture   the scenario's walls and furniture (simulation; static)
    world/robot                    the robot's pose (transform: world -> base)
    world/robot/body               the base footprint and heading
    world/robot/target             the target's position, robot frame (from the depth pose)
    world/robot/others             the other people's positions, robot frame
    world/robot/laser              the base's laser points, robot frame (where the backend has them)
    world/path                     the robot's path so far
    world/people_truth             simulator ground truth of every person (world frame)
    robot/head                     head yaw and pitch (rad; two series)
    command                        the command that reached the robot this tick (vx, vy, vtheta, head_yaw, head_pitch)
    safety                         the safety rules that changed the command (a log line when any fired)
    tree                           the tree as the live view drew it this tick (text document)
    tree/nodes/<Name>              each node's status (the log level) and feedback: a line whenever they
                                   change, so the latest line at a tick is that tick's (INVALID: not ticked)
    metrics/distance_m, metrics/bearing_deg   the target as the depth pose saw it
    metrics/truth_distance_m       the simulator's true distance
    metrics/timing_ms              tick, detector and tracker milliseconds (three series)
"""

from __future__ import annotations

import math
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
from rerun.chunk import RrdReader

from follower.viz.scene import (
    CMD_NAMES,
    SceneLogger,
    StaticScene,
    TickScene,
    VizError,
    check_writable,
    write_recording,
)

APP_ID = "follower"
TIMELINE = "robot_time"
TICK_TIMELINE = "tick"

ENTITIES = (
    "camera/top", "camera/top/detections", "camera/top/tracks", "camera/depth",
    "world/robot", "world/robot/body", "world/robot/target", "world/robot/others", "world/path",
    "robot/head", "command", "tree", "tree/nodes",
    "metrics/distance_m", "metrics/bearing_deg", "metrics/timing_ms",
)
TIMING = ("tick_ms", "detector_ms", "tracker_ms")
SIM_ENTITIES = ("world/walls", "world/people_truth")

GREEN, YELLOW, GREY, RED, BLUE = (0, 200, 0), (255, 200, 0), (170, 170, 170), (230, 40, 40), (60, 120, 255)
STATUS_COLORS = {"SUCCESS": (0, 180, 0), "RUNNING": (60, 120, 255), "FAILURE": (230, 40, 40), "INVALID": (150, 150, 150)}
PATH_EVERY = 5  # ticks between path updates (a growing strip logged every tick would be quadratic)
SERIES_EVERY = 8  # ticks of time series sent as one column batch (one call instead of one per tick and series)


def blueprint() -> rrb.Blueprint:
    """The default layout: camera and depth | top-down world and time series | tree and logs."""
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="top camera", origin="camera/top"),
                rrb.Spatial2DView(name="depth", origin="camera/depth"),
            ),
            rrb.Vertical(
                rrb.Spatial3DView(name="world (top-down)", origin="world"),
                rrb.TimeSeriesView(name="distance, bearing", origin="metrics", contents=["metrics/distance_m", "metrics/truth_distance_m", "metrics/bearing_deg"]),
                rrb.TimeSeriesView(name="command, head", contents=["command", "robot/head"]),
                row_shares=[3, 1, 1],
            ),
            rrb.Vertical(
                rrb.TextDocumentView(name="behaviour tree", origin="tree"),
                rrb.TextLogView(name="nodes and safety", contents=["tree/nodes/**", "safety"]),
                rrb.TimeSeriesView(name="timing (ms)", contents=["metrics/timing_ms"]),
            ),
            column_shares=[3, 3, 2],
        ),
        rrb.TimePanel(state="collapsed"),
        collapse_panels=True,
    )


def _path_part(name: str) -> str:
    return rr.escape_entity_path_part(name) if hasattr(rr, "escape_entity_path_part") else name.replace("/", "_")


class RerunWriter:
    """Logs :class:`TickScene` s to one Rerun recording stream (a viewer, a file, or both)."""

    def __init__(self, save: Path | None = None, spawn: bool = False, connect: str | None = None, recording_id: str | None = None) -> None:
        self.rec = rr.RecordingStream(APP_ID, recording_id=recording_id)
        bp = blueprint()
        sinks: list[Any] = []
        if save is not None:
            save = check_writable(Path(save), "the Rerun recording")
            sinks.append(rr.FileSink(str(save)))
        if spawn:
            try:
                self.rec.spawn(connect=False)
            except Exception as e:
                raise VizError(f"cannot start the Rerun viewer: {e}") from None
            sinks.append(rr.GrpcSink())
        elif connect:
            sinks.append(rr.GrpcSink(connect))
        if not sinks:
            raise VizError("rerun: nothing to log to (give --rerun or --rerun-save FILE.rrd)")
        self.rec.set_sinks(*sinks, default_blueprint=bp)
        self.path = save
        self.ticks = 0
        self.images = 0
        self.depth_images = 0
        self._path: list[list[float]] = []
        self._static_done = False
        self._shown: set[str] = set()  # entities holding data now (cleared when it goes away)
        self._nodes: dict[str, tuple[str, str]] = {}
        self._series: dict[str, list[tuple[int, float, list[float]]]] = {}  # entity -> (tick, t, values) not yet sent
        self.rec.log("command", rr.SeriesLines(names=list(CMD_NAMES)), static=True)
        self.rec.log("robot/head", rr.SeriesLines(names=["yaw", "pitch"]), static=True)
        self.rec.log("metrics/timing_ms", rr.SeriesLines(names=[n.removesuffix("_ms") for n in TIMING]), static=True)
        self.rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.rec.log(
            "world/robot/body",
            rr.Boxes3D(centers=[[0.0, 0.0, 0.6]], half_sizes=[[0.24, 0.24, 0.6]], colors=[(200, 200, 220)], fill_mode="solid"),
            rr.Arrows3D(origins=[[0.0, 0.0, 0.05]], vectors=[[0.5, 0.0, 0.0]], colors=[BLUE]),
            static=True,
        )

    def log_static(self, st: StaticScene | None) -> None:
        if st is None or self._static_done:
            return
        self._static_done = True
        if st.walls:
            strips = [[[x1, y1, 0.0], [x2, y2, 0.0], [x2, y2, st.wall_height], [x1, y1, st.wall_height], [x1, y1, 0.0]] for x1, y1, x2, y2 in st.walls]
            self.rec.log("world/walls", rr.LineStrips3D(strips, colors=[(120, 120, 110)], radii=0.02), static=True)
        if st.boxes:
            self.rec.log(
                "world/furniture",
                rr.Boxes3D(
                    centers=[[b[0], b[1], b[4] / 2] for b in st.boxes],
                    half_sizes=[[b[2] / 2, b[3] / 2, b[4] / 2] for b in st.boxes],
                    colors=[tuple(int(255 * c) for c in b[5]) for b in st.boxes],
                    fill_mode="solid",
                ),
                static=True,
            )

    def _scalars(self, path: str, i: int, t: float, values: list[float]) -> None:
        self._series.setdefault(path, []).append((i, t, values))

    def _send_series(self) -> None:
        """The buffered time series, one ``send_columns`` per entity: per-tick ``rr.log`` calls of
        scalars were a third of the writer's cost; a viewer shows them at most ``SERIES_EVERY`` ticks late."""
        for path, rows in self._series.items():
            if rows:
                self.rec.send_columns(
                    path,
                    indexes=[rr.TimeColumn(TICK_TIMELINE, sequence=[r[0] for r in rows]), rr.TimeColumn(TIMELINE, duration=[r[1] for r in rows])],
                    columns=rr.Scalars.columns(scalars=np.asarray([r[2] for r in rows], dtype=np.float64)),
                )
                rows.clear()

    def _clear(self, path: str) -> None:
        if path in self._shown:
            self._shown.discard(path)
            self.rec.log(path, rr.Clear(recursive=False))

    def log(self, sc: TickScene) -> None:
        rec = self.rec
        shown = self._shown
        rec.set_time(TICK_TIMELINE, sequence=sc.i)
        rec.set_time(TIMELINE, duration=sc.t)
        if sc.jpeg:
            rec.log("camera/top", rr.EncodedImage(contents=sc.jpeg, media_type="image/jpeg"))
            self.images += 1
        if sc.detections:
            rec.log("camera/top/detections", rr.Boxes2D(array=[d[0] for d in sc.detections], array_format=rr.Box2DFormat.XYXY, colors=[GREY], radii=0.5))
            shown.add("camera/top/detections")
        else:
            self._clear("camera/top/detections")
        if sc.tracks:
            rec.log(
                "camera/top/tracks",
                rr.Boxes2D(
                    array=[t[1] for t in sc.tracks],
                    array_format=rr.Box2DFormat.XYXY,
                    labels=[f"TARGET {t[0]}" if t[3] else f"id {t[0]}" for t in sc.tracks],
                    colors=[GREEN if t[3] else YELLOW for t in sc.tracks],
                    radii=[2.0 if t[3] else 1.0 for t in sc.tracks],
                    class_ids=[t[0] for t in sc.tracks],
                    show_labels=True,
                ),
            )
            shown.add("camera/top/tracks")
        else:
            self._clear("camera/top/tracks")
        if sc.depth_mm is not None:  # raw 16-bit: encoding it (PNG) would cost more than the rest of the tick's logging
            rec.log("camera/depth", rr.DepthImage(sc.depth_mm, meter=1000.0, colormap="turbo"))
            self.depth_images += 1
        if sc.robot_pose is not None:
            x, y, yaw = sc.robot_pose
            rec.log("world/robot", rr.Transform3D(translation=[x, y, 0.0], rotation=rr.RotationAxisAngle(axis=[0, 0, 1], radians=yaw)))
            if not self._path or math.hypot(x - self._path[-1][0], y - self._path[-1][1]) > 0.01:
                self._path.append([x, y, 0.01])
            if self.ticks % PATH_EVERY == 0 and len(self._path) >= 2:
                rec.log("world/path", rr.LineStrips3D([self._path], colors=[BLUE], radii=0.015))
        if sc.target_xy is not None:
            rec.log("world/robot/target", rr.Points3D([[*sc.target_xy, 0.9]], colors=[GREEN], radii=0.18, labels=[f"TARGET {sc.target_id}"]))
            shown.add("world/robot/target")
        else:
            self._clear("world/robot/target")
        if sc.others_xy:
            rec.log("world/robot/others", rr.Points3D([[x, y, 0.9] for x, y in sc.others_xy], colors=[YELLOW], radii=0.15))
            shown.add("world/robot/others")
        else:
            self._clear("world/robot/others")
        if sc.laser_xy is not None:
            rec.log("world/robot/laser", rr.Points3D(np.column_stack([sc.laser_xy, np.full(len(sc.laser_xy), 0.034)]), colors=[RED], radii=0.02))
        if sc.people_world:
            rec.log(
                "world/people_truth",
                rr.Points3D(
                    [[x, y, 0.02] for _pid, x, y, present, _t in sc.people_world if present],
                    labels=[f"person {pid}" + (" (target)" if t else "") for pid, _x, _y, present, t in sc.people_world if present],
                    colors=[(0, 120, 0) if t else (140, 110, 0) for _pid, _x, _y, present, t in sc.people_world if present],
                    radii=0.22,
                ),
            )
        if sc.head is not None:
            self._scalars("robot/head", sc.i, sc.t, [float(v) for v in sc.head])
        if sc.cmd is not None:
            self._scalars("command", sc.i, sc.t, [math.nan if v is None else float(v) for v in sc.cmd])
        if sc.safety:
            rec.log("safety", rr.TextLog("safety: " + ", ".join(sc.safety), level="WARN"))
        if sc.tree_text:
            rec.log("tree", rr.TextDocument(sc.tree_text))
        for name, status, fb in sc.nodes:
            if self._nodes.get(name) != (status, fb):
                self._nodes[name] = (status, fb)
                rec.log(f"tree/nodes/{_path_part(name)}", rr.TextLog(f"{status}  {fb}".rstrip(), level=status, color=STATUS_COLORS.get(status)))
        for name in ("distance_m", "bearing_deg", "truth_distance_m"):
            if name in sc.scalars:
                self._scalars(f"metrics/{name}", sc.i, sc.t, [sc.scalars[name]])
        if any(k in sc.scalars for k in TIMING):
            self._scalars("metrics/timing_ms", sc.i, sc.t, [sc.scalars.get(k, math.nan) for k in TIMING])
        self.ticks += 1
        if self.ticks % SERIES_EVERY == 0:
            self._send_series()

    def close(self) -> None:
        self._send_series()
        if self._path and len(self._path) >= 2:
            self.rec.log("world/path", rr.LineStrips3D([self._path], colors=[BLUE], radii=0.015))
        self.rec.flush()
        self.rec.disconnect()


class RerunLogger(SceneLogger):
    """``FollowerApp.on_tick`` callback: logs every tick of a live run to Rerun (from a writer
    process unless ``process=False``; :class:`~follower.viz.scene.WriterProcess` says why)."""

    def __init__(self, save: Path | None = None, spawn: bool = False, connect: str | None = None, image_every: int = 1, depth_every: int = 1, process: bool = True) -> None:
        if save is not None:
            check_writable(Path(save), "the Rerun recording")
        super().__init__(partial(RerunWriter, save=save, spawn=spawn, connect=connect), image_every, depth_every, process=process)


def convert_recording(directory: Path, out: Path) -> tuple[Path, int, int]:
    """A flight recording as an ``.rrd``; returns (path, ticks, images)."""
    w = RerunWriter(save=out)
    write_recording(directory, w)
    return Path(out), w.ticks, w.images


def read_rrd(path: Path | str, index: str = TIMELINE):
    """An ``.rrd`` read back with Rerun's own reader, as a pyarrow Table (one row per index value)."""
    store = RrdReader(str(path)).stream().collect()
    return store, store.reader(index).to_arrow_table()


__all__ = ["ENTITIES", "RerunLogger", "RerunWriter", "VizError", "blueprint", "convert_recording", "read_rrd"]
