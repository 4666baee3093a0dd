"""Scenarios: YAML maps of walls, furniture, the robot's start and the people's behaviour.

A scenario file looks like::

    name: corridor
    corridors:                 # polylines turned into two walls each, `width` apart
      - {path: [[-1.5, 0], [10, 0], [10, 7]], width: 2.4}
    walls:                     # extra wall segments [x1, y1, x2, y2]
      - [0, 0, 1, 0]
    boxes:                     # furniture: centre, size, height, colour
      - {center: [3, 1], size: [0.6, 0.6], height: 0.8, color: [0.5, 0.3, 0.2]}
    robot: {x: 0, y: 0, theta: 0}
    target:                    # the followed person
      path: [[1, 0], [10, 0], [10, 6]]
      speed: 0.4
      out_and_back: true
      shirt: [0.8, 0.1, 0.1]
      pants: [0.1, 0.1, 0.4]
    people:                    # others: waypoint or random walkers
      - {behaviour: random, start: [5, 0.5], seed: 3}

``--scenario 1|2|3`` picks the shipped ones (the paper's Fig. 13); any other value is a path.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from follower.errors import ConfigError

SCENARIO_DIR = Path(__file__).resolve().parent / "scenarios"
BUILTIN = {"1": "corridor", "2": "zigzag", "3": "home"}


@dataclass
class BoxSpec:
    center: tuple[float, float]
    size: tuple[float, float]
    height: float = 0.8
    color: tuple[float, float, float] = (0.55, 0.4, 0.25)


@dataclass
class PersonSpec:
    behaviour: str = "waypoints"  # "waypoints" | "random" | "static"
    path: list[tuple[float, float]] = field(default_factory=list)
    start: tuple[float, float] | None = None
    yaw: float = 0.0
    speed: float = 0.4
    out_and_back: bool = False
    loop: bool = False
    height: float = 1.75
    shirt: tuple[float, float, float] | None = None
    pants: tuple[float, float, float] | None = None
    seed: int | None = None
    start_delay_s: float = 0.0


@dataclass
class Scenario:
    name: str
    walls: list[tuple[float, float, float, float]]
    boxes: list[BoxSpec]
    robot: tuple[float, float, float]
    target: PersonSpec | None
    people: list[PersonSpec]
    wall_height: float = 2.2
    wall_color: tuple[float, float, float] = (0.85, 0.85, 0.8)
    floor_color: tuple[float, float, float] = (0.6, 0.6, 0.62)
    source: str = "<dict>"

    def segments(self) -> np.ndarray:
        """All obstacles as 2-D segments (walls, and the four sides of each box), shape (N, 4)."""
        segs = [list(w) for w in self.walls]
        for b in self.boxes:
            (cx, cy), (sx, sy) = b.center, b.size
            x0, x1, y0, y1 = cx - sx / 2, cx + sx / 2, cy - sy / 2, cy + sy / 2
            segs += [[x0, y0, x1, y0], [x1, y0, x1, y1], [x1, y1, x0, y1], [x0, y1, x0, y0]]
        return np.asarray(segs, dtype=np.float64).reshape(-1, 4)


def _offset_polyline(path: np.ndarray, offset: float) -> np.ndarray:
    """Mitred parallel polyline at signed distance ``offset`` (left positive)."""
    n = len(path)
    dirs = np.diff(path, axis=0)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    normals = np.stack([-dirs[:, 1], dirs[:, 0]], axis=1)
    out = np.empty_like(path)
    out[0] = path[0] + normals[0] * offset
    out[-1] = path[-1] + normals[-1] * offset
    for i in range(1, n - 1):
        m = normals[i - 1] + normals[i]
        m /= np.linalg.norm(m)
        out[i] = path[i] + m * offset / max(np.dot(m, normals[i]), 0.2)
    return out


def corridor_walls(path: list, width: float) -> list[tuple[float, float, float, float]]:
    p = np.asarray(path, dtype=np.float64)
    walls = []
    for side in (+1, -1):
        q = _offset_polyline(p, side * width / 2)
        walls += [tuple(map(float, (*q[i], *q[i + 1]))) for i in range(len(q) - 1)]
    # close both ends
    for end in (0, -1):
        a = _offset_polyline(p, width / 2)[end]
        b = _offset_polyline(p, -width / 2)[end]
        walls.append(tuple(map(float, (*a, *b))))
    return walls


def _xy(v: Any, what: str) -> tuple[float, float]:
    try:
        x, y = (float(t) for t in v)
    except (TypeError, ValueError):
        raise ConfigError(f"{what}: expected [x, y], got {v!r}") from None
    return x, y


def _color(v: Any, what: str) -> tuple[float, float, float] | None:
    if v is None:
        return None
    try:
        c = tuple(float(t) for t in v)
    except (TypeError, ValueError):
        raise ConfigError(f"{what}: expected [r, g, b] in 0..1, got {v!r}") from None
    if len(c) != 3 or not all(0.0 <= t <= 1.0 for t in c):
        raise ConfigError(f"{what}: expected [r, g, b] in 0..1, got {v!r}")
    return c  # type: ignore[return-value]


_PERSON_KEYS = {"behaviour", "path", "start", "yaw", "speed", "out_and_back", "loop", "height", "shirt", "pants", "seed", "start_delay_s"}


def _person(d: Any, what: str) -> PersonSpec:
    if not isinstance(d, dict):
        raise ConfigError(f"{what}: expected a mapping")
    unknown = set(d) - _PERSON_KEYS
    if unknown:
        raise ConfigError(f"{what}: unknown field(s) {sorted(unknown)} (allowed: {sorted(_PERSON_KEYS)})")
    beh = d.get("behaviour", "waypoints")
    if beh not in ("waypoints", "random", "static"):
        raise ConfigError(f"{what}.behaviour: must be waypoints, random or static, got {beh!r}")
    path = [_xy(p, f"{what}.path[{i}]") for i, p in enumerate(d.get("path", []) or [])]
    start = _xy(d["start"], f"{what}.start") if d.get("start") is not None else None
    if beh == "waypoints" and len(path) < 1:
        raise ConfigError(f"{what}.path: a waypoint walker needs at least one point")
    if start is None and not path:
        raise ConfigError(f"{what}: give a start point or a path")
    speed = float(d.get("speed", 0.4))
    if not 0.0 < speed <= 2.0:
        raise ConfigError(f"{what}.speed: must be in (0, 2] m/s, got {speed}")
    height = float(d.get("height", 1.75))
    if not 1.0 <= height <= 2.2:
        raise ConfigError(f"{what}.height: must be in [1.0, 2.2] m, got {height}")
    return PersonSpec(
        behaviour=beh,
        path=path,
        start=start,
        yaw=float(d.get("yaw", 0.0)),
        speed=speed,
        out_and_back=bool(d.get("out_and_back", False)),
        loop=bool(d.get("loop", False)),
        height=height,
        shirt=_color(d.get("shirt"), f"{what}.shirt"),
        pants=_color(d.get("pants"), f"{what}.pants"),
        seed=d.get("seed"),
        start_delay_s=float(d.get("start_delay_s", 0.0)),
    )


def scenario_from_dict(d: Any, source: str = "<dict>") -> Scenario:
    if not isinstance(d, dict):
        raise ConfigError(f"scenario {source}: the top level must be a mapping")
    walls: list[tuple[float, float, float, float]] = []
    for i, c in enumerate(d.get("corridors", []) or []):
        if not isinstance(c, dict) or "path" not in c:
            raise ConfigError(f"scenario {source}: corridors[{i}] needs a path")
        pts = [_xy(p, f"corridors[{i}].path") for p in c["path"]]
        if len(pts) < 2:
            raise ConfigError(f"scenario {source}: corridors[{i}].path needs two or more points")
        walls += corridor_walls(pts, float(c.get("width", 2.4)))
    for i, w in enumerate(d.get("walls", []) or []):
        try:
            seg = tuple(float(t) for t in w)
        except (TypeError, ValueError):
            raise ConfigError(f"scenario {source}: walls[{i}] must be [x1, y1, x2, y2], got {w!r}") from None
        if len(seg) != 4:
            raise ConfigError(f"scenario {source}: walls[{i}] must be [x1, y1, x2, y2], got {w!r}")
        walls.append(seg)  # type: ignore[arg-type]
    boxes = []
    for i, b in enumerate(d.get("boxes", []) or []):
        if not isinstance(b, dict):
            raise ConfigError(f"scenario {source}: boxes[{i}] must be a mapping")
        boxes.append(
            BoxSpec(
                center=_xy(b.get("center"), f"boxes[{i}].center"),
                size=_xy(b.get("size", [0.5, 0.5]), f"boxes[{i}].size"),
                height=float(b.get("height", 0.8)),
                color=_color(b.get("color"), f"boxes[{i}].color") or (0.55, 0.4, 0.25),
            )
        )
    r = d.get("robot", {}) or {}
    robot = (float(r.get("x", 0.0)), float(r.get("y", 0.0)), float(r.get("theta", 0.0)))
    target = _person(d["target"], "target") if d.get("target") is not None else None
    people = [_person(p, f"people[{i}]") for i, p in enumerate(d.get("people", []) or [])]
    return Scenario(
        name=str(d.get("name", Path(source).stem)),
        walls=walls,
        boxes=boxes,
        robot=robot,
        target=target,
        people=people,
        wall_height=float(d.get("wall_height", 2.2)),
        wall_color=_color(d.get("wall_color"), "wall_color") or (0.85, 0.85, 0.8),
        floor_color=_color(d.get("floor_color"), "floor_color") or (0.6, 0.6, 0.62),
        source=source,
    )


def load_scenario(name_or_path: str | Path | dict) -> Scenario:
    """``"1"``, ``"corridor"`` or a path to a YAML file; dicts are validated as they are."""
    if isinstance(name_or_path, dict):
        return scenario_from_dict(name_or_path)
    key = str(name_or_path)
    stem = BUILTIN.get(key, key)
    path = SCENARIO_DIR / f"{stem}.yaml"
    if not path.exists():
        path = Path(key).expanduser()
    if not path.exists():
        raise ConfigError(
            f"unknown scenario '{key}': use 1, 2, 3 ({', '.join(BUILTIN.values())}) or a path to a scenario YAML file"
        )
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as e:
        raise ConfigError(f"cannot read scenario {path}: {e}") from None
    return scenario_from_dict(data, str(path))
