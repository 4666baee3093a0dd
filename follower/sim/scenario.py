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

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)

from follower.config import format_validation_error, load_yaml
from follower.errors import ConfigError
from follower.geometry import BASE_RADIUS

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


# ----------------------------------------------------------------------------- the typed model
# Like a profile: every field is typed and bounded, unknown fields are refused, and an error names
# the field, the value given and what is allowed (one line, via follower.config's formatter).

Finite = Annotated[float, Field(allow_inf_nan=False)]
Coord = Annotated[float, Field(allow_inf_nan=False, ge=-1000.0, le=1000.0)]
XY = tuple[Coord, Coord]
Unit = Annotated[float, Field(ge=0.0, le=1.0)]
Color = tuple[Unit, Unit, Unit]
MIN_CORRIDOR_WIDTH_M = 0.8  # the robot's base is 0.48 m across; a person needs about as much
PERSON_RADIUS_M = 0.2  # a person's footprint, for "inside a wall" checks
MIN_START_GAP_M = 0.6  # a person starting closer than this to the robot's centre stands on it


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _distinct_consecutive(path: list[tuple[float, float]]) -> None:
    for i, (a, b) in enumerate(zip(path, path[1:])):
        if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-3:
            raise ValueError(f"points {i} and {i + 1} are the same point {list(a)}: consecutive points must differ")


class CorridorModel(_Model):
    path: list[XY] = Field(min_length=2)
    width: Annotated[float, Field(allow_inf_nan=False, ge=MIN_CORRIDOR_WIDTH_M, le=100.0)] = 2.4

    @field_validator("path")
    @classmethod
    def _no_repeats(cls, v: list[tuple[float, float]]) -> list[tuple[float, float]]:
        _distinct_consecutive(v)
        return v


class BoxModel(_Model):
    center: XY
    size: tuple[Annotated[float, Field(gt=0.0, le=100.0)], Annotated[float, Field(gt=0.0, le=100.0)]] = (0.5, 0.5)
    height: Annotated[float, Field(gt=0.0, le=10.0)] = 0.8
    color: Color | None = None


class RobotModel(_Model):
    x: Coord = 0.0
    y: Coord = 0.0
    theta: Finite = 0.0


class PersonModel(_Model):
    behaviour: Literal["waypoints", "random", "static"] = "waypoints"
    path: list[XY] = Field(default_factory=list, max_length=10000)
    start: XY | None = None
    yaw: Finite = 0.0
    speed: Annotated[float, Field(gt=0.0, le=2.0)] = 0.4
    out_and_back: bool = False
    loop: bool = False
    height: Annotated[float, Field(ge=1.0, le=2.2)] = 1.75
    shirt: Color | None = None
    pants: Color | None = None
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] | None = None
    start_delay_s: Annotated[float, Field(ge=0.0, le=3600.0)] = 0.0

    @field_validator("path")
    @classmethod
    def _no_repeats(cls, v: list[tuple[float, float]]) -> list[tuple[float, float]]:
        _distinct_consecutive(v)
        return v

    @model_validator(mode="after")
    def _has_somewhere_to_be(self) -> PersonModel:
        if self.behaviour == "waypoints" and not self.path:
            raise ValueError("a waypoint walker needs a path of at least one point")
        if self.start is None and not self.path:
            raise ValueError("give a start point or a path")
        return self


class ScenarioModel(_Model):
    name: str | None = None
    corridors: list[CorridorModel] = Field(default_factory=list, max_length=1000)
    walls: list[tuple[Coord, Coord, Coord, Coord]] = Field(default_factory=list, max_length=10000)
    boxes: list[BoxModel] = Field(default_factory=list, max_length=1000)
    robot: RobotModel = RobotModel()
    target: PersonModel | None = None
    people: list[PersonModel] = Field(default_factory=list, max_length=100)
    wall_height: Annotated[float, Field(gt=0.0, le=10.0)] = 2.2
    wall_color: Color | None = None
    floor_color: Color | None = None

    @field_validator("corridors", "walls", "boxes", "people", mode="before")
    @classmethod
    def _null_is_empty(cls, v: Any) -> Any:
        return [] if v is None else v

    @field_validator("robot", mode="before")
    @classmethod
    def _null_robot(cls, v: Any) -> Any:
        return {} if v is None else v

    @field_validator("walls")
    @classmethod
    def _walls_have_length(cls, v: list) -> list:
        for i, (x1, y1, x2, y2) in enumerate(v):
            if math.hypot(x2 - x1, y2 - y1) < 1e-3:
                raise ValueError(f"wall {i} has zero length ({[x1, y1, x2, y2]}): give two different end points")
        return v


def _point_segment_distance(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
    a, b = segs[:, :2], segs[:, 2:]
    ab = b - a
    denom = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12)
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / denom, 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * ab - p, axis=1)


def _check_layout(sc: Scenario, m: ScenarioModel) -> None:
    """Refuse layouts the simulator would run silently and wrongly: a person inside a wall or a
    piece of furniture, on top of the robot, or the robot inside a wall; a target with nowhere to walk."""
    walls = np.asarray(sc.walls, dtype=np.float64).reshape(-1, 4)
    robot = np.array(sc.robot[:2])
    if len(walls) and float(_point_segment_distance(robot, walls).min()) < BASE_RADIUS:
        raise ValueError(f"robot: its base at {robot.tolist()} overlaps a wall (it is {BASE_RADIUS} m in radius)")
    for b in sc.boxes:
        if abs(robot[0] - b.center[0]) < b.size[0] / 2 + BASE_RADIUS and abs(robot[1] - b.center[1]) < b.size[1] / 2 + BASE_RADIUS:
            raise ValueError(f"robot: its base at {robot.tolist()} overlaps the box at {list(b.center)}")
    persons = ([("target", sc.target, m.target)] if sc.target is not None else []) + [
        (f"people[{i}]", p, pm) for i, (p, pm) in enumerate(zip(sc.people, m.people))
    ]
    for what, spec, _ in persons:
        start = np.array(spec.start if spec.start is not None else spec.path[0], dtype=np.float64)
        field_name = f"{what}.start" if spec.start is not None else f"{what}.path[0]"
        gap = float(np.linalg.norm(start - robot))
        if gap < MIN_START_GAP_M:
            raise ValueError(
                f"{field_name}: {start.tolist()} is {gap:.2f} m from the robot at {robot.tolist()}: a person must start >= {MIN_START_GAP_M} m away"
            )
        if len(walls):
            d = float(_point_segment_distance(start, walls).min())
            if d < PERSON_RADIUS_M:
                raise ValueError(f"{field_name}: {start.tolist()} is inside a wall ({d:.2f} m from one; a person needs {PERSON_RADIUS_M} m)")
        for b in sc.boxes:
            if abs(start[0] - b.center[0]) < b.size[0] / 2 and abs(start[1] - b.center[1]) < b.size[1] / 2:
                raise ValueError(f"{field_name}: {start.tolist()} is inside the box at {list(b.center)}")
    if sc.target is not None and sc.target.behaviour == "waypoints" and len(sc.target.path) < 2:
        raise ValueError(
            f"target.path: a followed person needs a path of two or more points to walk (given {[list(p) for p in sc.target.path]})"
        )


def scenario_from_dict(d: Any, source: str = "<dict>", check_layout: bool = True) -> Scenario:
    """Validate a scenario mapping; every problem is a one-line :class:`ConfigError`.

    ``check_layout=False`` skips the placement checks (people clear of walls, furniture and the
    robot), for scenes the program generates itself (training renders, evaluation set-ups)."""
    if not isinstance(d, dict):
        got = "nothing (an empty file)" if d is None else type(d).__name__
        raise ConfigError(f"invalid scenario {source}: the top level must be a mapping of fields (name, corridors, walls, boxes, robot, target, people), got {got}")
    try:
        m = ScenarioModel.model_validate(d)
    except ValidationError as err:
        raise ConfigError(
            format_validation_error(err, source, "scenario", "allowed: see the docstring of follower/sim/scenario.py")
        ) from None
    walls: list[tuple[float, float, float, float]] = []
    with np.errstate(all="ignore"):  # a corridor folding back on itself: refused below
        for c in m.corridors:
            walls += corridor_walls([list(p) for p in c.path], c.width)
    walls += [tuple(map(float, w)) for w in m.walls]  # type: ignore[misc]

    def person(pm: PersonModel) -> PersonSpec:
        return PersonSpec(
            behaviour=pm.behaviour,
            path=[(float(x), float(y)) for x, y in pm.path],
            start=None if pm.start is None else (float(pm.start[0]), float(pm.start[1])),
            yaw=pm.yaw,
            speed=pm.speed,
            out_and_back=pm.out_and_back,
            loop=pm.loop,
            height=pm.height,
            shirt=pm.shirt,
            pants=pm.pants,
            seed=pm.seed,
            start_delay_s=pm.start_delay_s,
        )

    sc = Scenario(
        name=m.name if m.name is not None else Path(source).stem,
        walls=walls,
        boxes=[BoxSpec(center=b.center, size=b.size, height=b.height, color=b.color or (0.55, 0.4, 0.25)) for b in m.boxes],
        robot=(m.robot.x, m.robot.y, m.robot.theta),
        target=person(m.target) if m.target is not None else None,
        people=[person(p) for p in m.people],
        wall_height=m.wall_height,
        wall_color=m.wall_color or (0.85, 0.85, 0.8),
        floor_color=m.floor_color or (0.6, 0.6, 0.62),
        source=source,
    )
    if not all(math.isfinite(v) for w in walls for v in w):
        raise ConfigError(f"invalid scenario {source}: corridors: a turn too sharp to build walls for (the corridor folds back on itself)")
    try:
        if check_layout:
            _check_layout(sc, m)
    except ValueError as e:
        raise ConfigError(f"invalid scenario {source}: {e}") from None
    return sc


def load_scenario(name_or_path: str | Path | dict) -> Scenario:
    """``"1"``, ``"corridor"`` or a path to a YAML file; dicts are validated as they are."""
    if isinstance(name_or_path, dict):  # made by the program (renders, evaluations): types checked, placement not
        return scenario_from_dict(name_or_path, check_layout=False)
    key = str(name_or_path)
    stem = BUILTIN.get(key, key)
    path = SCENARIO_DIR / f"{stem}.yaml"
    if not path.exists():
        path = Path(key).expanduser()
    if not path.exists():
        raise ConfigError(
            f"unknown scenario '{key}': use 1, 2, 3 ({', '.join(BUILTIN.values())}) or a path to a scenario YAML file"
        )
    if path.is_dir():
        raise ConfigError(f"scenario {path} is a directory, not a scenario YAML file")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read scenario {path}: {getattr(e, 'strerror', None) or e}") from None
    return scenario_from_dict(load_yaml(text, path, "scenario"), str(path))
