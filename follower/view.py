"""Terminal views of a running tree: a rich live panel, or one log line per second.

Both views draw from one per-tick *snapshot* dict (:func:`snapshot`), the same dict the flight
recorder (:mod:`follower.record`) writes as one JSON line, so ``follower replay`` shows exactly
what ``follower run`` showed. The snapshot holds only JSON-native values (lists, not tuples;
``None``, not NaN), so a snapshot read back from a recording equals the live one.
"""

from __future__ import annotations

import io
import math
import time
import weakref
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Status
from rich.console import Console, Group
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from follower.behaviors import keys
from follower.tree import build_tree

DIGITS = 5  # decimals kept for floats in snapshots (and recordings)


def clean(v: Any, digits: int = DIGITS) -> Any:
    """JSON-native copy of ``v``: floats rounded, non-finite -> None, tuples/arrays -> lists."""
    if v is None or isinstance(v, (bool, str)):
        return v
    if isinstance(v, (int, np.integer)) and not isinstance(v, np.bool_):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return round(f, digits) if math.isfinite(f) else None
    if isinstance(v, np.bool_):
        return bool(v)
    if isinstance(v, Status):
        return v.name
    if isinstance(v, dict):
        return {str(k): clean(x, digits) for k, x in v.items()}
    if isinstance(v, (list, tuple, np.ndarray)):
        return [clean(x, digits) for x in v]
    return str(v)


def _box(b) -> list[float]:
    return [round(float(x), 1) for x in b]


class _TickTimer(py_trees.visitors.VisitorBase):
    """Times each tree tick from the visitor hooks BehaviourTree.tick calls around the tick."""

    def __init__(self) -> None:
        super().__init__(full=False)
        self._t0 = 0.0
        self.ms: float | None = None

    def initialise(self) -> None:
        self._t0 = time.perf_counter()

    def run(self, behaviour) -> None:  # noqa: ARG002 - visitor interface
        pass

    def finalise(self) -> None:
        self.ms = (time.perf_counter() - self._t0) * 1000.0


class _Rate:
    """Loop rate over the last full second of wall time."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()
        self.n = 0
        self.hz = 0.0

    def tick(self) -> float:
        self.n += 1
        now = time.perf_counter()
        if now - self.t0 >= 1.0:
            self.hz = self.n / (now - self.t0)
            self.t0, self.n = now, 0
        return self.hz


class Snapshotter:
    """Builds the per-tick snapshot of one app; shared by every view and the recorder of that app.

    Attaching (first use) adds a tick timer to the tree's visitors and wraps the robot's
    ``_send``/``stop`` so the snapshot holds the command that really reached the robot this tick
    (RotateSearch's ``robot.stop()`` when it gives up, and the app's stop on the way out, do not
    go through the blackboard's ``command``).
    """

    _by_app: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

    @classmethod
    def of(cls, app: Any) -> Snapshotter:
        s = cls._by_app.get(app)
        if s is None:
            s = cls._by_app[app] = cls(app)
        return s

    def __init__(self, app: Any) -> None:
        self.timer = _TickTimer()
        app.tree.visitors.append(self.timer)
        self.rate = _Rate()
        self._sent: list[list[float]] = []
        self._wrap_robot(app.robot)
        self._count: int | None = None
        self._snap: dict[str, Any] | None = None
        self._created_at = app.tree.count  # a tick that ended before this: its sends were not seen
        self.t_wall0 = time.perf_counter()

    def _wrap_robot(self, robot: Any) -> None:
        orig_send = getattr(robot, "_send", None)
        orig_stop = getattr(robot, "stop", None)
        if orig_send is None or orig_stop is None:
            return
        sent = self._sent
        depth = [0]

        def _send(cmd):
            sent.append([cmd.vx, cmd.vy, cmd.vtheta, cmd.head_yaw, cmd.head_pitch])
            return orig_send(cmd)

        def stop():
            n = len(sent)
            depth[0] += 1
            try:
                out = orig_stop()
            finally:
                depth[0] -= 1
            if len(sent) == n and depth[0] == 0:  # a backend whose stop bypasses _send (NAOqi)
                # head unknown here; asking the robot could block the watchdog thread that called us
                sent.append([0.0, 0.0, 0.0, None, None])
            return out

        robot._send = _send
        robot.stop = stop

    def take(self, app: Any) -> dict[str, Any]:
        """The snapshot of the tick just run (built once per tick, however many ask)."""
        count = app.tree.count
        if self._snap is not None and count == self._count:
            return self._snap
        sent: list | None = None if count == self._created_at else list(self._sent)
        self._sent.clear()
        self._count = count
        self._snap = build_snapshot(app, self, sent)
        return self._snap


def build_snapshot(app: Any, snapper: Snapshotter | None = None, sent: list | None = None) -> dict[str, Any]:
    """Everything the views and the recorder show of one tick, as JSON-native values."""
    bb = app.blackboard
    visited = app.snapshot.visited
    status: dict[str, str] = {}
    feedback: dict[str, str] = {}
    current: dict[str, str] = {}
    ticked: list[str] = []
    active: list[str] = []
    running_leaf = None
    for node in app.tree.root.iterate():
        # this tick only: py_trees leaves a status (and feedback) on a node that was not ticked,
        # e.g. a lower-priority branch that succeeded once while a higher one now succeeds
        if node.id not in visited:
            status[node.name] = Status.INVALID.name
            continue
        status[node.name] = visited[node.id].name
        if node.feedback_message:
            feedback[node.name] = node.feedback_message
        cc = getattr(node, "current_child", None)
        if cc is not None:
            current[node.name] = cc.name
        ticked.append(node.name)
        if not node.children and visited[node.id] != Status.INVALID:
            active.append(node.name)
            if visited[node.id] == Status.RUNNING:
                running_leaf = node.name
    pose = bb(keys.TARGET_POSE)
    if sent:
        cmd: Any = sent[-1]
    elif sent is None:  # sends not observed: the blackboard's last command
        c = bb(keys.COMMAND)
        cmd = [c.vx, c.vy, c.vtheta, c.head_yaw, c.head_pitch] if c is not None else None
    else:
        cmd = None  # nothing reached the robot this tick
    tracks = bb(keys.TRACKS) or []
    dets = bb(keys.DETECTIONS) or []
    state = bb(keys.ROBOT_STATE)
    obs, action = bb(keys.OBSERVATION), bb(keys.ACTION)
    tick_ms = getattr(app, "last_tick_ms", None)
    if tick_ms is None and snapper is not None:
        tick_ms = snapper.timer.ms
    valid = pose is not None and pose.valid
    out: dict[str, Any] = {
        "i": app.tree.count - 1,
        "t": app.robot.now(),
        "wall_s": time.perf_counter() - snapper.t_wall0 if snapper is not None else None,
        "tick_ms": tick_ms,
        "hz": snapper.rate.tick() if snapper is not None else None,
        "leaf": running_leaf or (active[-1] if active else None),
        "status": status,
        "feedback": feedback,
        "current": current,
        "visited": ticked,
        "target_id": bb(keys.TARGET_ID),
        "people": len(tracks),
        "lost_for_s": bb(keys.LOST_FOR_S),
        "perception_age_s": bb(keys.PERCEPTION_AGE_S),
        "detections": [[*_box(d.box), round(float(d.score), 3)] for d in dets],
        "tracks": [[int(t.track_id), *_box(t.box), round(float(t.score), 3)] for t in tracks],
        "pose": None
        if pose is None
        else {"valid": bool(pose.valid), "distance": pose.distance, "x": pose.x, "y": pose.y, "z": pose.z, "reason": pose.reason},
        "distance_m": pose.distance if valid else None,
        "bearing_deg": math.degrees(pose.bearing) if valid else None,
        "state": None if state is None else [state.vx, state.vy, state.vtheta, state.head_yaw, state.head_pitch],
        "obs": None if obs is None else np.asarray(obs, dtype=np.float64).ravel(),
        "action": None if action is None else np.asarray(action, dtype=np.float64).ravel(),
        "cmd": cmd,
        "sent": len(sent) if sent is not None else None,
        "safety": list(bb(keys.SAFETY_RULES) or ()),
        "search_phase": bb(keys.SEARCH_PHASE),
    }
    world = getattr(app, "world", None)
    if world is not None:
        out["truth"] = _truth(world)
    return clean(out)


def _truth(world: Any) -> dict[str, Any]:
    """Simulator ground truth, cheap (no rendering): robot pose, people, the target's gap."""
    tid = world.target_id
    dist = None
    if tid is not None:
        try:
            if world.person(tid).present:
                dist = world.distance_to(tid)
        except Exception:  # target removed from the world
            dist = None
    people = [[p.person_id, p.state.x, p.state.y, p.state.yaw, bool(p.present)] for p in world.people]
    return {"target_id": tid, "target_distance_m": dist, "robot": list(world.robot_pose()), "people": people}


def snapshot(app: Any) -> dict[str, Any]:
    """The snapshot of the app's last tick (cached: views and recorder share one per tick)."""
    return Snapshotter.of(app).take(app)


def apply_snapshot(tree: py_trees.trees.BehaviourTree, s: dict[str, Any]) -> py_trees.trees.BehaviourTree:
    """Set each node of ``tree`` to the status, feedback and current child recorded in ``s``."""
    by_name = {n.name: n for n in tree.root.iterate()}
    status, feedback, current = s.get("status", {}), s.get("feedback", {}), s.get("current", {})
    for name, node in by_name.items():
        try:
            node.status = Status[status.get(name, "INVALID")]
        except KeyError:
            node.status = Status.INVALID
        node.feedback_message = feedback.get(name, "")
        if isinstance(node, py_trees.composites.Composite):
            node.current_child = by_name.get(current.get(name))  # type: ignore[assignment]
    return tree


def _fmt(v: float | None, spec: str, unit: str = "") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:{spec}}{unit}"


def render_panel(s: dict[str, Any], tree: py_trees.trees.BehaviourTree) -> Group:
    """The live panel for snapshot ``s``; ``tree`` is a display copy (its statuses are overwritten)."""
    apply_snapshot(tree, s)
    tree_txt = py_trees.display.unicode_tree(tree.root, show_status=True)
    table = Table.grid(padding=(0, 2))
    hz = s.get("hz")
    table.add_row("time", _fmt(s["t"], ".1f", " s"), "loop", f"{hz or 0.0:.1f} Hz")
    table.add_row("target", str(s["target_id"]), "people", str(s["people"]))
    table.add_row("distance", _fmt(s["distance_m"], ".2f", " m"), "bearing", _fmt(s["bearing_deg"], "+.0f", "°"))
    c = s["cmd"]
    cmd = "-" if c is None else f"vx {c[0]:+.2f}  vy {c[1]:+.2f}  vθ {c[2]:+.2f}  yaw {_fmt(c[3], '+.2f')}  pitch {_fmt(c[4], '+.2f')}"
    table.add_row("command", cmd, "safety", ", ".join(s["safety"]) or "ok")
    return Group(Panel(Text.from_ansi(tree_txt), title="behaviour tree"), table)


def render_text(s: dict[str, Any], tree: py_trees.trees.BehaviourTree, width: int = 100) -> str:
    """The panel for ``s`` as plain text (what a terminal of ``width`` columns shows, no colours)."""
    console = Console(file=io.StringIO(), width=width, record=True, color_system=None, highlight=False)
    console.print(render_panel(s, tree))
    return console.export_text(styles=False)


def summary_line(s: dict[str, Any]) -> str:
    """The ``--no-live`` line for snapshot ``s``."""
    c = s["cmd"]
    cmd = "-" if c is None else f"vx={c[0]:+.2f} vth={c[2]:+.2f} yaw={_fmt(c[3], '+.2f')}"
    hz = s.get("hz") or 0.0
    return (
        f"t={s['t']:6.1f}s  {hz:5.1f}Hz  leaf={s['leaf'] or '-':<16} target={s['target_id']!s:<4} "
        f"d={_fmt(s['distance_m'], '.2f')}m bearing={_fmt(s['bearing_deg'], '+.0f')}deg  {cmd}"
    )


class LiveView:
    """A rich live panel: the tree with each node's status, the target, the command, the loop rate.

    ``keep_text=True`` keeps the plain text of every panel drawn, by tick index (``.texts``),
    so tests can compare a replay with what the run showed.
    """

    def __init__(self, console: Console | None = None, refresh_hz: float = 8.0, keep_text: bool = False, width: int = 100) -> None:
        self.console = console or Console()
        self.live = Live(console=self.console, refresh_per_second=refresh_hz, transient=False)
        self._last_draw = -math.inf
        self.period = 1.0 / refresh_hz
        self.keep_text = keep_text
        self.width = width
        self.texts: dict[int, str] = {}
        self.tree: py_trees.trees.BehaviourTree | None = None  # display copy, built from the profile

    def __enter__(self) -> LiveView:
        self.live.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.live.__exit__(*exc)

    def show(self, s: dict[str, Any], profile: Any = None, force: bool = False) -> bool:
        """Draw ``s`` if a refresh is due (or ``force``); True when drawn."""
        now = time.perf_counter()
        if not force and now - self._last_draw < self.period:
            return False
        self._last_draw = now
        if self.tree is None:
            self.tree = build_tree(profile)
        self.live.update(render_panel(s, self.tree))
        if self.keep_text:
            self.texts[int(s["i"])] = render_text(s, self.tree, self.width)
        return True

    def __call__(self, app: Any) -> None:
        self.show(snapshot(app), app.profile)


class LogView:
    """One summary line per second of robot time (``--no-live``), for logs and CI."""

    def __init__(self, console: Console | None = None, every_s: float = 1.0) -> None:
        self.console = console or Console(highlight=False, width=200)
        self.every = every_s
        self._next: float | None = None
        self.lines: list[str] = []  # what was printed (last 1000)

    def show(self, s: dict[str, Any]) -> bool:
        t = s["t"]
        if self._next is None or t >= self._next:
            self._next = t + self.every
            line = summary_line(s)
            self.lines = [*self.lines[-999:], line]
            self.console.print(line, markup=False, soft_wrap=True)
            return True
        return False

    def __call__(self, app: Any) -> None:
        self.show(snapshot(app))
