"""A tick-by-tick record of a simulated run, and what it says about each wrong-person episode.

``eval follow --trace`` (and ``eval suite --trace``) write ``trace.jsonl`` beside the run's
metrics: one JSON object per tick with the world's truth (robot pose, every person), whom the
followed box covers (:mod:`follower.eval.identity`'s rule), whom every confirmed track covers,
the leaves ticked, the command sent and the safety rules that shaped it, the tracker's ambiguity
and events (:class:`~follower.perception.tracker.TrackerEvent`), and after a head touch whom
the sensors say touched it, and the simulator steps in which the base touched a wall or
furniture. ``follower eval trace FILE`` reads it back: each wrong-person
episode with how it began (a re-acquisition, a head-touch lock, a contest, or the target's own
track drifting onto someone else) and what the tree was doing, and each tick the base moved
toward someone closer than ``distances.min_m`` (the suite's ``person_distance_violations``) with
what could have kept it off: whether the command still closed on them or the base was braking,
whether they walked at it, whether the camera or a laser could see them. Kept in the project so that
tracing a failure is one flag, not a script rebuilt each time.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from follower.behaviors import keys
from follower.errors import ConfigError
from follower.eval.identity import ABSENT, MAX_GAP_S, RIGHT, WRONG, classify, truth_boxes
from follower.eval.motion import too_close
from follower.control.safety import LASER_RAYS_HALF_SPAN
from follower.types import LASERS

TRACE_FILE = "trace.jsonl"
CONTEXT_S = 3.0  # how far before an episode its cause is looked for
WALKING_AT_MPS = 0.1  # a person closing on the base faster than this walked at it
COMMANDED_MPS = 0.02  # a command closing on them faster than this drove at them (else the base was braking)


class TraceLog:
    """An ``eval follow`` hook writing one JSON line per tick to ``path``."""

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._fh = self.path.open("w")
        self._events_seen = 0  # the tracker's events_total when last written
        self._contacts_seen = 0  # the world's contact_steps when last written

    def __call__(self, app) -> None:
        w = app.world
        x, y, th = w.robot_pose()
        ids, boxes = truth_boxes(w.truth())  # cached render: the same frame the tick used
        target = app.blackboard(keys.TARGET)
        label, who = classify(getattr(target, "box", None), ids, boxes, w.target_id)
        tracks = []
        for tr in app.blackboard(keys.TRACKS) or []:
            _, covers = classify(tr.box, ids, boxes, None)
            tracks.append([tr.track_id, covers])
        cmd = app.blackboard(keys.COMMAND)
        amb = app.blackboard(keys.AMBIGUITY)
        tracker = getattr(getattr(app, "components", None), "tracker", None)
        events = list(getattr(tracker, "events", ()))
        total = int(getattr(tracker, "events_total", 0))
        new = events[len(events) - min(len(events), total - self._events_seen):]
        self._events_seen = total
        row = {
            "t": round(w.t, 3),
            "robot": [round(x, 3), round(y, 3), round(th, 3)],
            "people": [[p.person_id, round(float(p.state.x), 3), round(float(p.state.y), 3)] for p in w.people if p.present],
            "target": w.target_id,
            "followed": app.blackboard(keys.TARGET_ID),
            "label": label,
            "covers": who,
            "tracks": tracks,
            "leaves": {name: st.name[0] for name, st in app.leaf_statuses().items()},
            "cmd": None if cmd is None else [round(cmd.vx, 3), round(cmd.vy, 3), round(cmd.vtheta, 3)],
            "rules": list(app.blackboard(keys.SAFETY_RULES) or ()),
            "ambiguity": None if amb is None else amb.reason,
            "helper": _helper(app.blackboard(keys.HELPER)),
            "lost_for_s": _finite(app.blackboard(keys.LOST_FOR_S)),
            "events": [asdict(e) for e in new],
            # simulator steps since the last row in which the base touched a wall or furniture
            "contacts": int(getattr(w, "contact_steps", 0)) - self._contacts_seen,
            # the suite's too-close test: [person, gap m, base's speed toward them, theirs toward the base]
            "too_close": [[pid, round(gap, 3), round(v, 3), round(vp, 3)] for pid, gap, v, vp in too_close(w, app.profile.distances.min_m)],
        }
        self._contacts_seen = int(getattr(w, "contact_steps", 0))
        self._fh.write(json.dumps(row) + "\n")

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()

    def summary(self) -> dict[str, Any]:
        self.close()
        return {"trace": str(self.path)}


def _helper(answer: Any) -> dict[str, Any] | None:
    """WaitForHeadTouch's Answer: the helper's legs (lasers), whom the camera saw walk up and whom stand by all along."""
    if answer is None:
        return None
    place = getattr(answer, "place", None)
    return {"place": None if place is None else [round(float(v), 3) for v in place], "walked_up": list(getattr(answer, "walked_up", ())),
            "stood_by": list(getattr(answer, "stood_by", ()))}


def _finite(v: Any) -> float | None:
    return round(float(v), 3) if isinstance(v, (int, float)) and math.isfinite(v) else None


def read(path: Path) -> Iterator[dict[str, Any]]:
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"no trace at {path}: write one with `follower eval follow --trace` (or `eval suite --trace`)")
    with path.open() as fh:
        for n, line in enumerate(fh, 1):
            try:
                yield json.loads(line)
            except json.JSONDecodeError as e:
                raise ConfigError(f"{path}:{n}: not a trace line ({e.msg}); was the run stopped while writing?") from None


@dataclass
class TracedEpisode:
    """One wrong-person episode of a trace and how it began."""

    t_start: float
    t_end: float
    ticks: int
    people: list[int]
    cause: str  # reacquire | lock | contest_target | drift | start
    root: str  # the cause of the first episode since the target was last followed (the lock that began a chain)
    event: dict[str, Any] | None  # the tracker event blamed, if any
    before: str  # the label sequence just before (e.g. "right>absent")
    leaves: list[str] = field(default_factory=list)  # leaves running or succeeding at the start
    ambiguity: str | None = None
    robot_to_target_m: float | None = None
    robot_to_covered_m: float | None = None


def episodes(rows: list[dict[str, Any]]) -> list[TracedEpisode]:
    """The wrong-person episodes (identity's rule: gaps of at most ``MAX_GAP_S`` bridged), each
    with the tracker event that gave the target to that track: within ``CONTEXT_S`` before it
    and after the last tick the target itself was followed."""
    out: list[TracedEpisode] = []
    cur: TracedEpisode | None = None
    root: str | None = None  # the first episode's cause since the last right tick
    last_wrong = -math.inf
    for i, r in enumerate(rows):
        if r["label"] == WRONG:
            if cur is not None and r["t"] - last_wrong <= MAX_GAP_S + 1e-9:
                cur.t_end, cur.ticks = r["t"], cur.ticks + 1
                if r["covers"] not in cur.people:
                    cur.people.append(r["covers"])
            else:
                cur = _begin(rows, i, root)
                root = cur.root
                out.append(cur)
            last_wrong = r["t"]
        elif r["label"] == RIGHT:
            cur, root = None, None
    return out


def _ran(row: dict[str, Any]) -> list[str]:
    """The leaves a trace row shows running or succeeding, in tick order."""
    return [k for k, v in row["leaves"].items() if v in ("R", "S")]


def _begin(rows: list[dict[str, Any]], i: int, root: str | None) -> TracedEpisode:
    r = rows[i]
    t0 = r["t"]
    event = None
    j = i
    while j >= 0 and rows[j]["t"] >= t0 - CONTEXT_S and rows[j]["label"] != RIGHT:  # not before the target was last followed
        for e in reversed(rows[j]["events"]):
            if e["kind"] in ("reacquire", "lock", "contest_target") and event is None:
                event = e
        if event is not None:
            break
        j -= 1
    labels: list[str] = []
    for k in range(i - 1, -1, -1):
        lb = rows[k]["label"]
        if not labels or labels[-1] != lb:
            labels.append(lb)
        if len(labels) == 3 or rows[k]["t"] < t0 - 2 * CONTEXT_S:
            break
    if event is not None:
        cause = event["kind"]
    elif not labels:
        cause = "start"
    else:
        cause = "drift" if labels[0] in (RIGHT, "ambiguous") else "drift_after_" + labels[0]
    people = {p[0]: (p[1], p[2]) for p in r["people"]}
    rx, ry = r["robot"][:2]

    def dist(pid: int | None) -> float | None:
        return None if pid not in people else round(math.hypot(people[pid][0] - rx, people[pid][1] - ry), 2)

    return TracedEpisode(
        t_start=t0, t_end=t0, ticks=1, people=[r["covers"]], cause=cause, root=root or cause, event=event,
        before=">".join(reversed(labels)) or "-",
        leaves=_ran(r),
        ambiguity=r["ambiguity"], robot_to_target_m=dist(r["target"]), robot_to_covered_m=dist(r["covers"]),
    )


@dataclass
class TooClose:
    """One tick of the suite's too-close test, and what could have kept the base off."""

    t: float
    person: int
    target: bool
    gap_m: float
    base_toward_mps: float  # measured
    command_toward_mps: float | None  # the command sent this tick, toward them
    person_toward_mps: float
    cause: str  # commanded | braking (the command no longer closed on them), + walking at the base or not
    camera: bool  # a confirmed track covered them
    sensor: str  # where they were for the base's range sensors: front/left/right laser, gap (between fields), behind
    rules: list[str]
    leaf: str


def _sensor(bx: float, by: float) -> str:
    """Which laser's rays a base-frame place is between (seen from the laser), else a gap or behind."""
    for name, (ox, oy, _z, yaw) in LASERS.items():
        if abs((math.atan2(by - oy, bx - ox) - yaw + math.pi) % (2 * math.pi) - math.pi) <= LASER_RAYS_HALF_SPAN:
            return f"{name.lower()} laser"
    return "behind" if bx < 0.0 else "gap"


def too_close_ticks(rows: list[dict[str, Any]]) -> list[TooClose]:
    """Each too-close tick of a trace (rows from before the field have none), classified: did the
    command still close on the person or was the base braking, were they walking at it, could the
    camera or a laser see them."""
    out = []
    for r in rows:
        if not r.get("too_close"):
            continue
        x, y, th = r["robot"]
        c, s = math.cos(th), math.sin(th)
        people = {p[0]: (p[1], p[2]) for p in r["people"]}
        cam = {covers for _tid, covers in r["tracks"]}
        ran = _ran(r)
        for pid, gap, v, vp in r["too_close"]:
            if pid not in people:
                continue
            dx, dy = people[pid][0] - x, people[pid][1] - y
            bx, by = c * dx + s * dy, -s * dx + c * dy
            n = max(math.hypot(bx, by), 1e-9)
            cmd = None if r["cmd"] is None else (r["cmd"][0] * bx + r["cmd"][1] * by) / n
            drove = cmd is not None and cmd > COMMANDED_MPS
            cause = ("commanded" if drove else "braking") + (", walking at the base" if vp > WALKING_AT_MPS else "")
            out.append(TooClose(r["t"], pid, pid == r["target"], gap, v, None if cmd is None else round(cmd, 3), vp, cause,
                                pid in cam, _sensor(bx, by), list(r["rules"]), ran[-1] if ran else ""))
    return out


def _count(items: list[str]) -> dict[str, int]:
    out: dict[str, int] = {}
    for k in items:
        out[k] = out.get(k, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def summarise(path: Path) -> dict[str, Any]:
    """Figures of one trace: ticks by label, and its wrong-person episodes with their causes
    (``wrong_ticks_by_cause`` counts each chain of episodes under the cause of its first)."""
    rows = list(read(path))
    if not rows:
        raise ConfigError(f"{path} is empty: the run wrote no tick")
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["label"]] = counts.get(r["label"], 0) + 1
    eps = episodes(rows)
    causes: dict[str, int] = {}
    for e in eps:
        causes[e.root] = causes.get(e.root, 0) + e.ticks
    # when the base touched walls (traces from before the field have none)
    touched = [r["t"] for r in rows if r.get("contacts")]
    close = too_close_ticks(rows)
    return {
        "trace": str(path),
        "ticks": len(rows),
        "sim_time_s": rows[-1]["t"],
        "labels": counts,
        "wall_contact_steps": sum(int(r.get("contacts") or 0) for r in rows),
        "wall_contact_times_s": touched,
        "wrong_person_ticks": counts.get(WRONG, 0),
        "wrong_ticks_by_cause": causes,
        "episodes": [asdict(e) for e in eps],
        "absent_ticks": counts.get(ABSENT, 0),
        "too_close_ticks": len(close),
        "too_close_by_cause": _count([c.cause for c in close]),
        "too_close_by_sensor": _count([("camera" if c.camera else "no camera") + ", " + c.sensor for c in close]),
        "too_close": [asdict(c) for c in close],
    }


def summarise_many(root: Path) -> dict[str, Any]:
    """:func:`summarise` for every ``trace.jsonl`` under ``root`` (an ``eval suite --trace``
    folder), with the wrong-person ticks by cause added up over the runs."""
    paths = sorted(Path(root).rglob(TRACE_FILE))
    if not paths:
        raise ConfigError(f"no {TRACE_FILE} under {root}: write them with `follower eval suite --trace`")
    runs = [summarise(p) for p in paths]

    def added(key: str) -> dict[str, int]:
        out: dict[str, int] = {}
        for r in runs:
            for k, v in r[key].items():
                out[k] = out.get(k, 0) + v
        return dict(sorted(out.items(), key=lambda kv: -kv[1]))

    keep = ("trace", "ticks", "sim_time_s", "wrong_person_ticks", "wrong_ticks_by_cause", "too_close_ticks", "too_close_by_cause")
    return {
        "root": str(root),
        "runs": [{k: r[k] for k in keep} | {"episodes": len(r["episodes"])} for r in runs],
        "wrong_person_ticks": sum(r["wrong_person_ticks"] for r in runs),
        "wrong_ticks_by_cause": added("wrong_ticks_by_cause"),
        "too_close_ticks": sum(r["too_close_ticks"] for r in runs),
        "too_close_by_cause": added("too_close_by_cause"),
        "too_close_by_sensor": added("too_close_by_sensor"),
    }
