"""One tick as plain values, for the Rerun and MCAP writers.

The source of truth is the per-tick snapshot of :mod:`follower.view` (what the live view draws
and the flight recorder writes). Live, a :class:`LiveSource` adds what only the running app
holds: the full-size camera image the tracker used, the depth image, the base's laser points,
the odometry pose and the detector / tracker times of this tick. From a recording, a
:class:`RecordingSource` adds the recorded (downscaled) frames and, in simulation, the
scenario's walls and furniture. Boxes are always given in the pixels of the image logged with
them (a recording's frames are scaled by ``frame_scale``).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import pickle
import queue
import re
import signal
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import py_trees

from follower.behaviors import keys
from follower.errors import FollowerError, warn
from follower.record import load_recording
from follower.sim.scenario import load_scenario
from follower.tree import build_tree
from follower.view import Snapshotter, apply_snapshot, snapshot

NOT_TICKED = "INVALID"  # the status of a node this tick did not reach
_ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


@dataclass
class StaticScene:
    """What does not move: walls (segments) and furniture boxes, world frame, metres."""

    walls: list[tuple[float, float, float, float]] = field(default_factory=list)
    boxes: list[tuple[float, float, float, float, float, tuple[float, float, float]]] = field(default_factory=list)  # cx, cy, sx, sy, h, rgb
    wall_height: float = 2.2
    name: str = ""


def static_from_scenario(sc: Any) -> StaticScene | None:
    if sc is None:
        return None
    boxes = [
        (float(b.center[0]), float(b.center[1]), float(b.size[0]), float(b.size[1]), float(b.height), tuple(float(c) for c in (b.color or (0.55, 0.4, 0.25))))
        for b in sc.boxes
    ]
    return StaticScene([tuple(map(float, w)) for w in sc.walls], boxes, float(sc.wall_height), str(sc.name))


@dataclass
class TickScene:
    """Everything the writers log for one tick. Positions: ``*_xy`` robot base frame unless named world."""

    i: int
    t: float
    snapshot: dict[str, Any]
    image: np.ndarray | None = None  # RGB uint8, only on ticks with a new frame
    jpeg: bytes | None = None
    depth_mm: np.ndarray | None = None  # uint16 millimetres (0 = no value), only on new depth frames
    depth_m: np.ndarray | None = None  # the depth frame as taken (metres), until :func:`complete_scene` converts it
    image_size: tuple[int, int] | None = None  # (w, h) of the image boxes are in
    detections: list[tuple[tuple[float, float, float, float], float]] = field(default_factory=list)
    tracks: list[tuple[int, tuple[float, float, float, float], float, bool]] = field(default_factory=list)
    target_id: int | None = None
    target_xy: tuple[float, float] | None = None
    others_xy: list[tuple[float, float]] = field(default_factory=list)
    others_source: str = "perception"  # or "truth" (a recording without perceived positions)
    people_world: list[tuple[int, float, float, bool, bool]] = field(default_factory=list)  # sim truth: id, x, y, present, is target
    robot_pose: tuple[float, float, float] | None = None  # world x, y, yaw
    laser_xy: np.ndarray | None = None  # (N, 2) base frame, finite points only
    head: tuple[float, float] | None = None  # yaw, pitch (rad)
    cmd: list[float | None] | None = None
    safety: list[str] = field(default_factory=list)
    nodes: list[tuple[str, str, str]] = field(default_factory=list)  # name, status this tick, feedback this tick
    tree_text: str = ""
    scalars: dict[str, float] = field(default_factory=dict)
    completed: bool = False  # JPEG, 16-bit depth and the tree's rows filled (:func:`complete_scene`)


CMD_NAMES = ("vx", "vy", "vtheta", "head_yaw", "head_pitch")


def tree_text(tree: Any, s: dict[str, Any]) -> str:
    """The tree as the live view draws it for snapshot ``s`` (plain text, no colours)."""
    apply_snapshot(tree, s)
    return _ANSI.sub("", py_trees.display.unicode_tree(tree.root, show_status=True)).rstrip("\n")


def node_rows(tree: Any, s: dict[str, Any]) -> list[tuple[str, str, str]]:
    """(name, status, feedback) of every node in tree order; nodes this tick did not tick are INVALID."""
    status, feedback = s.get("status") or {}, s.get("feedback") or {}
    visited = s.get("visited")
    seen = set(visited) if isinstance(visited, list) else None
    rows = []
    for node in tree.root.iterate():
        name = node.name
        if seen is not None and name not in seen:
            rows.append((name, NOT_TICKED, ""))
        else:
            rows.append((name, str(status.get(name, NOT_TICKED)), str(feedback.get(name, ""))))
    rows.reverse()  # iterate() is post-order: root last; writers want the root first
    return rows


def _jpeg(img: np.ndarray, quality: int = 85) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    return buf.tobytes() if ok else b""


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    d = np.nan_to_num(np.asarray(depth, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.round(d * 1000.0), 0, 65535).astype(np.uint16)


def complete_scene(sc: TickScene, tree: Any, quality: int = 85) -> TickScene:
    """Fill the costly parts of a live scene once: the JPEG, the 16-bit depth, the tree's rows and
    text. Done where the writer runs, so a writer process takes this work off the run loop."""
    if sc.completed:
        return sc
    if sc.image is not None and sc.jpeg is None:
        sc.jpeg = _jpeg(sc.image, quality)
    if sc.depth_m is not None and sc.depth_mm is None:
        sc.depth_mm, sc.depth_m = depth_to_mm(sc.depth_m), None
    if tree is not None and not sc.nodes:
        sc.nodes = node_rows(tree, sc.snapshot)
        sc.tree_text = tree_text(tree, sc.snapshot)
    sc.completed = True
    return sc


def _to_robot(pose: tuple[float, float, float], x: float, y: float) -> tuple[float, float]:
    rx, ry, th = pose
    dx, dy = x - rx, y - ry
    c, s = math.cos(th), math.sin(th)
    return (c * dx + s * dy, -s * dx + c * dy)


def _num(v: Any) -> float | None:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) else None


def base_scene(s: dict[str, Any], tree: Any, scale: float = 1.0) -> TickScene:
    """The parts of a tick that come from the snapshot alone."""
    tid = s.get("target_id")
    sc = TickScene(i=int(s["i"]), t=float(s["t"]), snapshot=s, target_id=tid)
    for d in s.get("detections") or []:
        sc.detections.append((tuple(float(v) * scale for v in d[:4]), float(d[4]) if len(d) > 4 else 1.0))  # type: ignore[arg-type]
    for tr in s.get("tracks") or []:
        sc.tracks.append((int(tr[0]), tuple(float(v) * scale for v in tr[1:5]), float(tr[5]) if len(tr) > 5 else 1.0, tid is not None and tr[0] == tid))  # type: ignore[arg-type]
    pose = s.get("pose") or {}
    if pose.get("valid") and _num(pose.get("x")) is not None and _num(pose.get("y")) is not None:
        sc.target_xy = (float(pose["x"]), float(pose["y"]))
    if isinstance(s.get("others"), list):
        sc.others_xy = [(float(p[0]), float(p[1])) for p in s["others"] if p is not None and None not in p[:2]]
    st = s.get("state")
    if isinstance(st, list) and len(st) >= 5 and st[3] is not None and st[4] is not None:
        sc.head = (float(st[3]), float(st[4]))
    sc.cmd = s.get("cmd")
    sc.safety = [str(r) for r in (s.get("safety") or [])]
    truth = s.get("truth")
    if isinstance(truth, dict):
        r = truth.get("robot")
        if isinstance(r, list) and len(r) >= 3 and None not in r[:3]:
            sc.robot_pose = (float(r[0]), float(r[1]), float(r[2]))
        ttid = truth.get("target_id")
        for p in truth.get("people") or []:
            if None in p[:3]:
                continue
            sc.people_world.append((int(p[0]), float(p[1]), float(p[2]), bool(p[4]) if len(p) > 4 else True, p[0] == ttid))
    if tree is not None:
        sc.nodes = node_rows(tree, s)
        sc.tree_text = tree_text(tree, s)
    for key, name in (
        ("distance_m", "distance_m"), ("bearing_deg", "bearing_deg"), ("tick_ms", "tick_ms"), ("hz", "loop_hz"),
        ("detector_ms", "detector_ms"), ("tracker_ms", "tracker_ms"), ("lost_for_s", "lost_for_s"), ("people", "people"),
    ):
        v = _num(s.get(key))
        if v is not None:
            sc.scalars[name] = v
    if isinstance(truth, dict) and _num(truth.get("target_distance_m")) is not None:
        sc.scalars["truth_distance_m"] = float(truth["target_distance_m"])
    return sc


class _StageTimes:
    """Milliseconds spent in the detector's ``detect`` and the tracker's ``update`` this tick."""

    _by_id: dict[int, tuple[Any, _StageTimes]] = {}  # id(components) -> (weak ref, timer): one wrap per app

    @classmethod
    def of(cls, components: Any) -> _StageTimes:
        hit = cls._by_id.get(id(components))
        if hit is not None and hit[0]() is components:
            return hit[1]
        st = cls(components)
        try:
            ref = weakref.ref(components)
        except TypeError:
            ref = lambda c=components: c  # noqa: E731 - not weak-referenceable: keep it
        cls._by_id = {k: v for k, v in cls._by_id.items() if v[0]() is not None}
        cls._by_id[id(components)] = (ref, st)
        return st

    def __init__(self, components: Any) -> None:
        self.ms = {"detector_ms": 0.0, "tracker_ms": 0.0}
        self._calls = {"detector_ms": 0, "tracker_ms": 0}
        for obj, method, key in ((components.detector, "detect", "detector_ms"), (components.tracker, "update", "tracker_ms")):
            self._wrap(obj, method, key)

    def _wrap(self, obj: Any, method: str, key: str) -> None:
        orig = getattr(obj, method, None)
        if orig is None:
            return
        ms, calls = self.ms, self._calls

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return orig(*a, **k)
            finally:
                ms[key] += (time.perf_counter() - t0) * 1000.0
                calls[key] += 1

        try:
            setattr(obj, method, timed)
        except AttributeError:  # a slotted or frozen object: no timing for it
            pass

    def take(self) -> dict[str, float]:
        out = {k: v for k, v in self.ms.items() if self._calls[k]}
        for k in self.ms:
            self.ms[k], self._calls[k] = 0.0, 0
        return out


class LiveSource:
    """Builds a :class:`TickScene` from a running :class:`~follower.app.FollowerApp` after each tick.

    Attach before the first tick (the stage timers wrap the detector and the tracker).
    ``image_every`` / ``depth_every``: log every N-th new camera / depth frame (1 = all).
    """

    def __init__(self, app: Any, image_every: int = 1, depth_every: int = 1, jpeg_quality: int = 85) -> None:
        Snapshotter.of(app)
        self.tree = build_tree(app.profile)  # display copy
        self.times = _StageTimes.of(app.components) if app.components is not None else None
        self.image_every, self.depth_every = max(1, int(image_every)), max(1, int(depth_every))
        self.quality = int(jpeg_quality)
        self._rgb_seq: Any = None
        self._depth_seq: Any = None
        self._n_rgb = 0
        self._n_depth = 0
        world = getattr(app, "world", None)
        self.static = static_from_scenario(getattr(world, "scenario", None)) if world is not None else None
        self.images = 0  # images handed to the writers
        self._last: tuple[int, TickScene] | None = None

    def complete(self, sc: TickScene) -> TickScene:
        return complete_scene(sc, self.tree, self.quality)

    _shared: dict[int, tuple[Any, LiveSource]] = {}

    @classmethod
    def shared(cls, app: Any, image_every: int = 1, depth_every: int = 1) -> LiveSource:
        """One source per app, so a Rerun and an MCAP logger of the same run share each tick's work."""
        hit = cls._shared.get(id(app))
        if hit is not None and hit[0]() is app:
            return hit[1]
        src = cls(app, image_every, depth_every)
        cls._shared = {k: v for k, v in cls._shared.items() if v[0]() is not None}
        cls._shared[id(app)] = (weakref.ref(app), src)
        return src

    def scene(self, app: Any) -> TickScene:
        """The scene of the tick just run (built once per tick, however many writers ask)."""
        count = app.tree.count
        if self._last is not None and self._last[0] == count:
            return self._last[1]
        sc = self._build(app)
        self._last = (count, sc)
        return sc

    def _build(self, app: Any) -> TickScene:
        s = snapshot(app)
        sc = base_scene(s, None)  # the tree's rows and text: complete_scene, where the writer runs
        if self.times is not None:
            for k, v in self.times.take().items():
                sc.scalars.setdefault(k, v)
        frame = app.blackboard(keys.RGB_FRAME)
        if frame is not None and frame.seq != self._rgb_seq:
            self._rgb_seq = frame.seq
            if self._n_rgb % self.image_every == 0:
                sc.image = np.ascontiguousarray(frame.image)
                self.images += 1
            self._n_rgb += 1
        if frame is not None:
            sc.image_size = (int(frame.image.shape[1]), int(frame.image.shape[0]))
        depth = app.robot.depth.read_latest()
        if depth is not None and depth.seq != self._depth_seq:
            self._depth_seq = depth.seq
            if self._n_depth % self.depth_every == 0:
                sc.depth_m = depth.image
            self._n_depth += 1
        state = app.blackboard(keys.ROBOT_STATE)
        if sc.robot_pose is None and state is not None:
            sc.robot_pose = (float(state.x), float(state.y), float(state.theta))
        if not sc.others_xy:
            others = app.blackboard(getattr(keys, "OTHERS", "others")) or []
            sc.others_xy = [(float(p[0]), float(p[1])) for p in others if p is not None]
        scan = getattr(state, "obstacles", None) if state is not None else None
        if scan is not None:
            pts = np.asarray(scan.laser_points, dtype=np.float64).reshape(-1, 2)
            sc.laser_xy = pts[np.all(np.isfinite(pts), axis=1)]
        return sc


class RecordingSource:
    """Scenes of a flight recording (``follower.record.load_recording``), one per recorded tick."""

    def __init__(self, rec: Any) -> None:
        self.rec = rec
        self.tree = build_tree(rec.profile)
        cam = rec.meta.get("camera") or [320, 240]
        self.cam = (int(cam[0]), int(cam[1]))
        self.static = None
        scen = rec.meta.get("scenario")
        if rec.meta.get("backend", "sim") == "sim" and scen is not None:
            try:
                self.static = static_from_scenario(load_scenario(scen))
            except Exception:  # a scenario file moved or changed since: no walls then
                self.static = None
        self.images = 0

    def scenes(self):
        for s in self.rec.ticks:
            img = self.rec.frame(s) if s.get("frame") else None
            scale = 1.0
            if img is not None:
                scale = img.shape[1] / self.cam[0]
            else:
                scale = float(self.rec.meta.get("frame_scale") or 1.0) if self.rec.meta.get("frames_every") else 1.0
            sc = base_scene(s, self.tree, scale)
            sc.image_size = (round(self.cam[0] * scale), round(self.cam[1] * scale))
            if img is not None:
                sc.image, sc.jpeg = img, (self.rec.path / s["frame"]).read_bytes()
                sc.image_size = (int(img.shape[1]), int(img.shape[0]))
                self.images += 1
            if not sc.others_xy and sc.robot_pose is not None:  # no perceived positions recorded: the truth's
                sc.others_xy = [_to_robot(sc.robot_pose, x, y) for _pid, x, y, present, is_t in sc.people_world if present and not is_t]
                sc.others_source = "truth"
            yield sc


class VizError(FollowerError):
    """A viewer, an output file or a writer process could not be opened."""


def check_writable(path: Path, what: str) -> Path:
    """``path`` can be created and written (its folder made), or one line saying why not."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "ab"):
            pass
    except OSError as e:
        raise VizError(f"cannot write {what} {path}: {e.strerror or e}") from None
    return path


def _serve(inbox: Any, outbox: Any, make_writer: Callable[[], Any], profile: Any, quality: int) -> None:
    """The writer process: pickled scenes in, the writer's file or viewer out. Answers "ready" or
    the exception that stopped it at the start, and ("closed", CPU seconds spent writing) or what
    went wrong at the end."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C stops the run; the run then closes us (the file stays whole)
    try:
        writer = make_writer()
        tree = build_tree(profile)
    except Exception as e:
        outbox.put(e if isinstance(e, FollowerError) else VizError(f"{type(e).__name__}: {e}"))
        return
    outbox.put("ready")
    cpu0 = time.process_time()
    try:
        while (msg := inbox.get()) is not None:
            kind, payload = pickle.loads(msg)
            if kind == "static":
                writer.log_static(payload)
            else:
                writer.log(complete_scene(payload, tree, quality))
        writer.close()
    except Exception as e:
        outbox.put(f"{type(e).__name__}: {e}")
        return
    outbox.put(("closed", time.process_time() - cpu0))


class WriterProcess:
    """A scene writer (Rerun's, MCAP's) in its own process, with the writer's interface.

    Building the writers' messages is Python work of 2-5 ms a tick, a tenth of the closed loop's
    tick on 2 cores, and the simulator's renderer holds the GIL, so a thread would not take it off
    the run loop; a process does. The loop pickles each scene (images raw, ~0.1 ms); the process
    encodes the JPEG and the depth, draws the tree and writes. The queue is bounded: a writer that
    falls behind slows the run rather than eat memory; one that dies is reported once and the run
    goes on without it.
    """

    remote = True  # scenes are completed in the writer process (SceneLogger skips it here)
    START_S = 60.0
    CLOSE_S = 120.0
    PUT_S = 10.0

    def __init__(self, make_writer: Callable[[], Any], profile: Any, quality: int = 85, maxsize: int = 32) -> None:
        ctx = mp.get_context("spawn")  # never fork a process that holds pybullet or libqi
        self.name = getattr(getattr(make_writer, "func", make_writer), "__name__", "writer")
        self._in, self._out = ctx.Queue(maxsize=maxsize), ctx.Queue()
        self._proc = ctx.Process(target=_serve, args=(self._in, self._out, make_writer, profile, quality), name=f"follower-{self.name}", daemon=True)
        self._proc.start()
        try:
            first = self._out.get(timeout=self.START_S)
        except queue.Empty:
            self._proc.kill()
            raise VizError(f"the {self.name} process did not start within {self.START_S:.0f} s") from None
        if first != "ready":
            self._proc.join(5)
            raise first if isinstance(first, BaseException) else VizError(str(first))
        self.dead = False
        self.cpu_s: float | None = None  # the process's CPU time after its start-up (known after close)

    def _send(self, kind: str, payload: Any) -> None:
        if self.dead:
            return
        try:
            self._in.put(pickle.dumps((kind, payload), protocol=5), timeout=self.PUT_S)
        except queue.Full:
            self._fail(f"the {self.name} process took no tick for {self.PUT_S:.0f} s")
            return
        if not self._proc.is_alive():
            try:
                why = str(self._out.get_nowait())
            except queue.Empty:
                why = f"the {self.name} process exited ({self._proc.exitcode})"
            self._fail(why)

    def _fail(self, why: str) -> None:
        self.dead = True
        self._in.cancel_join_thread()  # what is still queued for a dead reader is dropped, not waited for at exit
        warn(f"{self.name}: {why}; the run goes on without it", key=f"writer-process-{id(self)}")

    def log_static(self, st: StaticScene | None) -> None:
        self._send("static", st)

    def log(self, sc: TickScene) -> None:
        self._send("tick", sc)

    def close(self) -> None:
        """Wait for the writer to write what it was sent and close its file."""
        if not self.dead:
            try:
                self._in.put(None, timeout=self.PUT_S)
                msg = self._out.get(timeout=self.CLOSE_S)
            except (queue.Full, queue.Empty):
                msg = f"the {self.name} process did not finish within {self.CLOSE_S:.0f} s"
            if isinstance(msg, tuple) and msg[0] == "closed":
                self.cpu_s = float(msg[1])
            else:
                self._fail(str(msg))
        self._proc.join(10)
        if self._proc.is_alive():
            self._proc.kill()
        self._in.close()
        self._out.close()


class SceneLogger:
    """``FollowerApp.on_tick`` callback: hands every tick of a live run to the writer that
    ``make_writer`` builds (anything with ``log_static``, ``log`` and ``close``), through the app's
    shared :class:`LiveSource`; in a :class:`WriterProcess` unless ``process=False``."""

    def __init__(self, make_writer: Callable[[], Any], image_every: int = 1, depth_every: int = 1, process: bool = True) -> None:
        self.make_writer = make_writer
        self.process = process
        self.writer: Any = None
        self.image_every, self.depth_every = image_every, depth_every
        self.source: LiveSource | None = None
        self._app: Any = None

    def attach(self, app: Any) -> SceneLogger:
        """Log ``app`` from its next tick (after ``setup()``: the stage timers wrap its detector and tracker)."""
        if self.writer is None:
            self.writer = WriterProcess(self.make_writer, app.profile) if self.process else self.make_writer()
        self._app = app
        self.source = LiveSource.shared(app, self.image_every, self.depth_every)
        self.writer.log_static(self.source.static)
        if self not in app.on_tick:
            app.on_tick.append(self)
        return self

    def __call__(self, app: Any) -> None:
        if self.source is None or self._app is not app:
            self.attach(app)
        assert self.source is not None
        sc = self.source.scene(app)
        self.writer.log(sc if getattr(self.writer, "remote", False) else self.source.complete(sc))

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def write_recording(directory: Any, writer: Any) -> None:
    """Every tick of the flight recording in ``directory`` into ``writer``, which is closed after."""
    src = RecordingSource(load_recording(directory))
    try:
        writer.log_static(src.static)
        for sc in src.scenes():
            writer.log(sc)
    finally:
        writer.close()


__all__ = ["LiveSource", "RecordingSource", "SceneLogger", "StaticScene", "TickScene", "VizError", "WriterProcess", "base_scene", "check_writable", "complete_scene", "node_rows", "tree_text", "write_recording"]
