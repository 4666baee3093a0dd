"""Terminal views of a running tree: a rich live panel, or one log line per second."""

from __future__ import annotations

import math
import time
from typing import Any

import py_trees
from rich.console import Console, Group
from rich.live import Live
from rich.panel import Panel
from rich.table import Table
from rich.text import Text

from follower.behaviors import keys


def snapshot(app: Any) -> dict[str, Any]:
    """What the views (and the flight recorder) show of one tick."""
    pose = app.blackboard(keys.TARGET_POSE)
    cmd = app.blackboard(keys.COMMAND)
    tracks = app.blackboard(keys.TRACKS) or []
    out: dict[str, Any] = {
        "t": app.robot.now(),
        "target_id": app.blackboard(keys.TARGET_ID),
        "people": len(tracks),
        "lost_for_s": app.blackboard(keys.LOST_FOR_S),
        "distance_m": pose.distance if pose is not None and pose.valid else None,
        "bearing_deg": math.degrees(pose.bearing) if pose is not None and pose.valid else None,
        "cmd": (cmd.vx, cmd.vy, cmd.vtheta, cmd.head_yaw, cmd.head_pitch) if cmd is not None else None,
        "safety": app.blackboard(keys.SAFETY_RULES) or (),
    }
    return out


def _fmt(v: float | None, spec: str, unit: str = "") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:{spec}}{unit}"


class _Rate:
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


class LiveView:
    """A rich live panel: the tree with each node's status, the target, the command, the loop rate."""

    def __init__(self, console: Console | None = None, refresh_hz: float = 8.0) -> None:
        self.console = console or Console()
        self.live = Live(console=self.console, refresh_per_second=refresh_hz, transient=False)
        self.rate = _Rate()
        self._last_draw = 0.0
        self.period = 1.0 / refresh_hz

    def __enter__(self) -> LiveView:
        self.live.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        self.live.__exit__(*exc)

    def render(self, app: Any, hz: float) -> Group:
        tree_txt = py_trees.display.unicode_tree(app.tree.root, show_status=True)
        s = snapshot(app)
        table = Table.grid(padding=(0, 2))
        table.add_row("time", _fmt(s["t"], ".1f", " s"), "loop", f"{hz:.1f} Hz")
        table.add_row("target", str(s["target_id"]), "people", str(s["people"]))
        table.add_row("distance", _fmt(s["distance_m"], ".2f", " m"), "bearing", _fmt(s["bearing_deg"], "+.0f", "°"))
        c = s["cmd"]
        cmd = "-" if c is None else f"vx {c[0]:+.2f}  vy {c[1]:+.2f}  vθ {c[2]:+.2f}  yaw {c[3]:+.2f}  pitch {c[4]:+.2f}"
        table.add_row("command", cmd, "safety", ", ".join(s["safety"]) or "ok")
        return Group(Panel(Text(tree_txt), title="behaviour tree"), table)

    def __call__(self, app: Any) -> None:
        hz = self.rate.tick()
        now = time.perf_counter()
        if now - self._last_draw >= self.period:
            self._last_draw = now
            self.live.update(self.render(app, hz))


class LogView:
    """One summary line per second of robot time (``--no-live``), for logs and CI."""

    def __init__(self, console: Console | None = None, every_s: float = 1.0) -> None:
        self.console = console or Console(highlight=False, width=200)
        self.every = every_s
        self._next: float | None = None
        self.rate = _Rate()

    def line(self, app: Any, hz: float) -> str:
        s = snapshot(app)
        statuses = app.leaf_statuses()
        active = [n for n, st in statuses.items() if st != py_trees.common.Status.INVALID]
        running = next((n for n in reversed(active) if statuses[n] == py_trees.common.Status.RUNNING), None)
        branch = running or (active[-1] if active else "-")
        c = s["cmd"]
        cmd = "-" if c is None else f"vx={c[0]:+.2f} vth={c[2]:+.2f} yaw={c[3]:+.2f}"
        return (
            f"t={s['t']:6.1f}s  {hz:5.1f}Hz  leaf={branch:<16} target={s['target_id']!s:<4} "
            f"d={_fmt(s['distance_m'], '.2f')}m bearing={_fmt(s['bearing_deg'], '+.0f')}deg  {cmd}"
        )

    def __call__(self, app: Any) -> None:
        hz = self.rate.tick()
        t = app.robot.now()
        if self._next is None or t >= self._next:
            self._next = t + self.every
            self.console.print(self.line(app, hz))
