"""Random layouts in the scenario format, reproducible from a seed: ``follower sim generate``.

Two families, half each:

* **corridor**: one corridor 1.2-3 m wide with 1-4 right-angle turns, legs 3-7 m; where it is
  wide enough, a partition across it with a doorway (0.8-1.2 m) and benches along its walls;
* **rooms**: 2-4 rectangular rooms (3-6 m by 3-5 m), each joined to the next by a doorway of
  0.8-1.2 m in their shared wall, with 1-2 pieces of furniture each.

The target walks a path through it at 0.3-0.8 m/s (never above ``max_target_speed``, the
profile's base speed limit: a person faster than the robot can move cannot be followed) out and
back, sometimes turning back for a few metres on the way (a turn-back). 0-4 other people: people
crossing the target's way, standing, random walkers, and look-alikes (the target's clothes).

Every layout is checked feasible before it is returned: on a 5 cm grid, the free space of a
0.5 m wide robot (its centre at least ``BASE_RADIUS`` from every wall and box) connects the
robot's start to every point of the target's path, and the target's path keeps a person clear
of walls and furniture. A draw that fails is redrawn from the same generator, so the result is
still a function of the seed alone.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.ndimage import distance_transform_edt, label

from follower.geometry import BASE_RADIUS
from follower.sim.scenario import Scenario, scenario_from_dict

GRID_M = 0.05
WALL_HALF_M = 0.05  # the simulator's walls are 0.1 m thick
PERSON_CLEAR_M = 0.25  # the target's path keeps this from walls and furniture
DOOR_M = (0.8, 1.2)
TARGET_SPEED = (0.3, 0.8)


def _r(v: float) -> float:
    return round(float(v), 3)


def _pt(p) -> list[float]:
    return [_r(p[0]), _r(p[1])]


def _seg_dist(a0: np.ndarray, a1: np.ndarray, b0: np.ndarray, b1: np.ndarray) -> float:
    """Distance between two 2-D segments (sampled finely enough for layout checks)."""
    t = np.linspace(0.0, 1.0, 41)[:, None]
    pa = a0 + t * (a1 - a0)
    pb = b0 + t * (b1 - b0)
    return float(np.min(np.linalg.norm(pa[:, None, :] - pb[None, :, :], axis=2)))


def _colours(rng: np.random.Generator) -> tuple[list[float], list[float]]:
    shirt = [_r(v) for v in rng.uniform(0.05, 0.95, 3)]
    pants = [_r(v) for v in rng.uniform(0.05, 0.6, 3)]
    return shirt, pants


# ----------------------------------------------------------------------------- families
def _random_leg(rng: np.random.Generator, pts: list[np.ndarray], min_len: float) -> tuple[np.ndarray, np.ndarray, float] | None:
    """A random leg of the polyline ``pts``: (start, unit direction, length); None if shorter than ``min_len``."""
    i = int(rng.integers(0, len(pts) - 1))
    a, b = pts[i], pts[i + 1]
    L = float(np.linalg.norm(b - a))
    if L < min_len:
        return None
    return a, (b - a) / L, L


def _corridor(rng: np.random.Generator) -> dict[str, Any]:
    width = float(rng.uniform(1.2, 3.0))
    for _ in range(100):
        n_turns = int(rng.integers(1, 5))
        pts = [np.array([0.0, 0.0])]
        heading = 0.0
        for k in range(n_turns + 1):
            length = float(rng.uniform(4.0, 7.0) if k == 0 else rng.uniform(3.0, 7.0))
            pts.append(pts[-1] + length * np.array([math.cos(heading), math.sin(heading)]))
            heading += float(rng.choice([-1.0, 1.0])) * math.pi / 2
        segs = list(zip(pts[:-1], pts[1:]))
        ok = all(_seg_dist(*segs[i], *segs[j]) > width + 0.8 for i in range(len(segs)) for j in range(i + 2, len(segs)))
        if ok:
            break
    else:  # pragma: no cover - 100 failed draws in a row do not happen in practice
        pts = [np.array([0.0, 0.0]), np.array([6.0, 0.0]), np.array([6.0, 5.0])]
    start = pts[0] - np.array([1.5, 0.0])
    walls: list[list[float]] = []
    boxes: list[dict[str, Any]] = []
    doors = []
    # a partition with a doorway across a leg, where the corridor is wider than the door
    door = float(rng.uniform(*DOOR_M))
    if width > door + 0.4 and rng.random() < 0.6:
        i = int(rng.integers(0, len(pts) - 1))
        a, b = pts[i], pts[i + 1]
        d = (b - a) / np.linalg.norm(b - a)
        n = np.array([-d[1], d[0]])
        at = a + d * float(rng.uniform(1.5, np.linalg.norm(b - a) - 1.5)) if np.linalg.norm(b - a) > 3.2 else None
        if at is not None:
            off = float(rng.uniform(-(width - door) / 2 + 0.05, (width - door) / 2 - 0.05))
            lo, hi = off - door / 2, off + door / 2
            for s0, s1 in ((-width / 2, lo), (hi, width / 2)):
                if s1 - s0 > 0.05:
                    walls.append([*_pt(at + n * s0), *_pt(at + n * s1)])
            doors.append((at + n * off, d))
    # benches along the walls where there is room beside the walker's line
    if width >= 2.3:
        for _ in range(int(rng.integers(1, 3))):
            leg = _random_leg(rng, pts, 3.0)
            if leg is None:
                continue
            a, d, L = leg
            n = np.array([-d[1], d[0]]) * float(rng.choice([-1.0, 1.0]))
            depth = float(rng.uniform(0.3, min(0.6, width / 2 - 0.75)))
            length = float(rng.uniform(0.8, 1.6))
            c = a + d * float(rng.uniform(1.2, L - 1.2)) + n * (width / 2 - WALL_HALF_M - depth / 2 - 0.02)
            size = (length, depth) if abs(d[0]) > 0.5 else (depth, length)
            boxes.append({"center": _pt(c), "size": [_r(size[0]), _r(size[1])], "height": _r(rng.uniform(0.45, 0.9))})
    path = [pts[0] + np.array([1.0, 0.0])] + pts[1:-1] + [pts[-1] - (pts[-1] - pts[-2]) / np.linalg.norm(pts[-1] - pts[-2]) * 1.0]
    # the walker keeps to the middle of the corridor, and to the middle of a doorway
    path = _through_doors(path, doors)
    return {
        "kind": "corridor",
        "notes": {"width_m": _r(width), "turns": len(pts) - 2, "doors_m": [_r(door)] if doors else []},
        "corridors": [{"path": [_pt(p) for p in [start] + pts[1:]], "width": _r(width)}],
        "walls": walls,
        "boxes": boxes,
        "robot": {"x": _r(pts[0][0]), "y": _r(pts[0][1]), "theta": 0.0},
        "path": path,
        "width": width,
    }


def _through_doors(path: list[np.ndarray], doors: list[tuple[np.ndarray, np.ndarray]]) -> list[np.ndarray]:
    """Insert, for each doorway, a point before and after it on the leg that crosses it."""
    out = [path[0]]
    for a, b in zip(path[:-1], path[1:]):
        leg = b - a
        L = float(np.linalg.norm(leg))
        crossings = []
        for centre, d in doors:
            t = float(np.dot(centre - a, leg) / max(L * L, 1e-9))
            lateral = float(np.linalg.norm(a + t * leg - centre))
            if 0.0 < t < 1.0 and lateral < 2.0 and abs(float(np.dot(leg / max(L, 1e-9), d))) > 0.9:
                crossings.append((t, centre, leg / max(L, 1e-9)))
        for _t, centre, u in sorted(crossings, key=lambda c: c[0]):
            out += [centre - 0.7 * u, centre + 0.7 * u]
        out.append(b)
    return out


def _rooms(rng: np.random.Generator) -> dict[str, Any]:
    for _ in range(200):
        n = int(rng.integers(2, 5))
        rooms = [(0.0, 0.0, float(rng.uniform(3.0, 6.0)), float(rng.uniform(3.0, 5.0)))]  # x0, y0, w, h
        doors: list[tuple[np.ndarray, np.ndarray, float]] = []  # centre, normal (into the next room), width
        ok = True
        for _k in range(n - 1):
            x0, y0, w, h = rooms[-1]
            nw, nh = float(rng.uniform(3.0, 6.0)), float(rng.uniform(3.0, 5.0))
            door = float(rng.uniform(*DOOR_M))
            if rng.random() < 0.5:  # next room to the east, sharing x = x0 + w
                lo = float(rng.uniform(y0 - nh + 1.6, y0 + h - 1.6))
                nr = (x0 + w, lo, nw, nh)
                o0, o1 = max(y0, lo), min(y0 + h, lo + nh)
                if o1 - o0 < door + 0.8:
                    ok = False
                    break
                c = np.array([x0 + w, float(rng.uniform(o0 + 0.4 + door / 2, o1 - 0.4 - door / 2))])
                normal = np.array([1.0, 0.0])
            else:  # to the north, sharing y = y0 + h
                lo = float(rng.uniform(x0 - nw + 1.6, x0 + w - 1.6))
                nr = (lo, y0 + h, nw, nh)
                o0, o1 = max(x0, lo), min(x0 + w, lo + nw)
                if o1 - o0 < door + 0.8:
                    ok = False
                    break
                c = np.array([float(rng.uniform(o0 + 0.4 + door / 2, o1 - 0.4 - door / 2)), y0 + h])
                normal = np.array([0.0, 1.0])
            if any(nr[0] < r[0] + r[2] - 0.01 and r[0] < nr[0] + nr[2] - 0.01 and nr[1] < r[1] + r[3] - 0.01 and r[1] < nr[1] + nr[3] - 0.01 for r in rooms):
                ok = False
                break
            rooms.append(nr)
            doors.append((c, normal, door))
        if ok:
            break
    else:  # pragma: no cover
        rooms, doors = [(0.0, 0.0, 5.0, 4.0), (5.0, 0.0, 5.0, 4.0)], [(np.array([5.0, 2.0]), np.array([1.0, 0.0]), 1.0)]
    # walls: each room's four sides, doorways cut out of every wall on the doorway's line
    walls: list[tuple[np.ndarray, np.ndarray]] = []
    for x0, y0, w, h in rooms:
        corners = [np.array(p) for p in ((x0, y0), (x0 + w, y0), (x0 + w, y0 + h), (x0, y0 + h))]
        walls += [(corners[i], corners[(i + 1) % 4]) for i in range(4)]
    for c, normal, door in doors:
        along = np.array([-normal[1], normal[0]])
        cut = []
        for a, b in walls:
            on_line = abs(float(np.dot(a - c, normal))) < 1e-6 and abs(float(np.dot(b - c, normal))) < 1e-6
            if not on_line:
                cut.append((a, b))
                continue
            ta, tb = float(np.dot(a - c, along)), float(np.dot(b - c, along))
            lo, hi = min(ta, tb), max(ta, tb)
            for s0, s1 in ((lo, min(hi, -door / 2)), (max(lo, door / 2), hi)):
                if s1 - s0 > 0.05:
                    cut.append((c + along * s0, c + along * s1))
        walls = cut
    # the target's path: a point in the first room, through each doorway, a point in the last room
    x0, y0, w, h = rooms[0]
    start_room = np.array([x0 + 0.9, y0 + float(rng.uniform(1.0, h - 1.0))])
    path = [start_room + np.array([1.2, 0.0])]
    for c, normal, _door in doors:
        path += [c - 0.8 * normal, c + 0.8 * normal]
    xl, yl, wl, hl = rooms[-1]
    path.append(np.array([float(rng.uniform(xl + 1.0, xl + wl - 1.0)), float(rng.uniform(yl + 1.0, yl + hl - 1.0))]))
    boxes = []
    P = np.asarray(path)
    for x0, y0, w, h in rooms:
        for _ in range(int(rng.integers(1, 3))):
            for _try in range(20):  # clear of the walker's line (room for the robot beside it), doors, the start
                size = (float(rng.uniform(0.5, 1.6)), float(rng.uniform(0.4, 1.0)))
                c = np.array([float(rng.uniform(x0 + size[0] / 2 + 0.1, x0 + w - size[0] / 2 - 0.1)), float(rng.uniform(y0 + size[1] / 2 + 0.1, y0 + h - size[1] / 2 - 0.1))])
                half = np.hypot(*size) / 2
                near_path = min(_seg_dist(P[k], P[k + 1], c, c + 1e-6) for k in range(len(P) - 1)) < half + 0.8
                near_door = any(np.linalg.norm(c - dc) < half + 1.2 for dc, _n, _d in doors)
                if not near_path and not near_door and np.linalg.norm(c - start_room) > half + 0.9:
                    boxes.append({"center": _pt(c), "size": [_r(size[0]), _r(size[1])], "height": _r(rng.uniform(0.4, 0.9))})
                    break
    return {
        "kind": "rooms",
        "notes": {"rooms": len(rooms), "doors_m": [_r(dw) for _c, _n, dw in doors]},
        "corridors": [],
        "walls": [[*_pt(a), *_pt(b)] for a, b in walls],
        "boxes": boxes,
        "robot": {"x": _r(start_room[0]), "y": _r(start_room[1]), "theta": 0.0},
        "path": path,
        "width": None,
    }


# ----------------------------------------------------------------------------- checks
class Grid:
    """A raster of the layout: clearance (m) from every cell centre to the nearest wall or box."""

    def __init__(self, sc: Scenario, res: float = GRID_M) -> None:
        segs = sc.segments()
        walls = np.asarray(sc.walls, dtype=np.float64).reshape(-1, 4)
        pts = segs.reshape(-1, 2)
        self.lo = pts.min(axis=0) - 1.0
        hi = pts.max(axis=0) + 1.0
        self.res = res
        nx, ny = (np.ceil((hi - self.lo) / res).astype(int) + 1).tolist()
        xs = self.lo[0] + res * np.arange(nx)
        ys = self.lo[1] + res * np.arange(ny)
        X, Y = np.meshgrid(xs, ys, indexing="ij")
        P = np.stack([X.ravel(), Y.ravel()], axis=1)
        occ = np.zeros(len(P), dtype=bool)
        for x1, y1, x2, y2 in walls:
            a, b = np.array([x1, y1]), np.array([x2, y2])
            ab = b - a
            t = np.clip(((P - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
            occ |= np.linalg.norm(a + t[:, None] * ab - P, axis=1) <= WALL_HALF_M + res / 2
        for bx in sc.boxes:
            (cx, cy), (sx, sy) = bx.center, bx.size
            occ |= (np.abs(P[:, 0] - cx) <= sx / 2 + res / 2) & (np.abs(P[:, 1] - cy) <= sy / 2 + res / 2)
        self.occ = occ.reshape(nx, ny)
        self.clear = distance_transform_edt(~self.occ) * res

    def cell(self, p) -> tuple[int, int]:
        i, j = np.round((np.asarray(p, dtype=np.float64) - self.lo) / self.res).astype(int)
        return int(np.clip(i, 0, self.occ.shape[0] - 1)), int(np.clip(j, 0, self.occ.shape[1] - 1))

    def clearance(self, p) -> float:
        return float(self.clear[self.cell(p)])

    def reachable(self, start, radius: float) -> np.ndarray:
        """Cells a disc of ``radius`` can reach from ``start`` (4-connected free space)."""
        free = self.clear > radius
        lab, _ = label(free)
        s = lab[self.cell(start)]
        return lab == s if s > 0 else np.zeros_like(free)


def check_feasible(sc: Scenario, max_target_speed: float | None = None) -> list[str]:
    """Why a layout cannot be followed ([] when it can): the robot's start not free, a point of
    the target's path out of the robot's reach, the target's path through a wall or furniture, the
    target faster than ``max_target_speed``."""
    problems = []
    g = Grid(sc)
    start = sc.robot[:2]
    if g.clearance(start) <= BASE_RADIUS:
        problems.append(f"robot start {list(start)} is within {BASE_RADIUS} m of an obstacle")
    reach = g.reachable(start, BASE_RADIUS)
    target = sc.target
    if target is None or len(target.path) < 2:
        return problems + ["no target path"]
    for k, p in enumerate(target.path):
        if not reach[g.cell(p)]:
            problems.append(f"target.path[{k}] {list(p)} cannot be reached by a 0.5 m wide robot")
    for k, (a, b) in enumerate(zip(target.path[:-1], target.path[1:])):
        a, b = np.asarray(a), np.asarray(b)
        n = max(2, int(np.linalg.norm(b - a) / 0.05))
        worst = min(g.clearance(a + t * (b - a)) for t in np.linspace(0.0, 1.0, n))
        if worst < PERSON_CLEAR_M - 1e-6:
            problems.append(f"target.path leg {k} passes {worst:.2f} m from an obstacle (a person needs {PERSON_CLEAR_M})")
    if max_target_speed is not None and target.speed > max_target_speed + 1e-9:
        problems.append(f"target speed {target.speed} above the robot's {max_target_speed} m/s")
    return problems


# ----------------------------------------------------------------------------- people
def _turn_back(rng: np.random.Generator, path: list[np.ndarray]) -> list[np.ndarray]:
    """At one inner point, walk back 1-2 m the way you came, then on again."""
    if len(path) < 3:
        return path
    i = int(rng.integers(1, len(path) - 1))
    a, b = path[i - 1], path[i]
    L = float(np.linalg.norm(b - a))
    if L < 1.5:
        return path
    back = b + (a - b) / L * float(rng.uniform(1.0, min(2.0, L - 0.3)))
    return path[: i + 1] + [back, b] + path[i + 1 :]


def _free_point(rng, g: Grid, path: list[np.ndarray], robot, clearance: float, away: float) -> np.ndarray | None:
    reach = g.reachable(robot, clearance)
    idx = np.argwhere(reach & (g.clear > clearance))
    if not len(idx):
        return None
    P = np.asarray(path)
    for _ in range(200):
        q = g.lo + g.res * idx[int(rng.integers(len(idx)))]
        d_path = min(float(np.linalg.norm(q - p)) for p in P)
        legs = min(_seg_dist(P[k], P[k + 1], q, q + 1e-6) for k in range(len(P) - 1))
        if min(d_path, legs) > away and np.linalg.norm(q - np.asarray(robot)) > 1.5:
            return q
    return None


def _people(rng, g: Grid, layout: dict, path: list[np.ndarray], target_colours) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    robot = (layout["robot"]["x"], layout["robot"]["y"])
    for _ in range(int(rng.integers(0, 5))):
        kind = str(rng.choice(["crosser", "standing", "random", "lookalike"]))
        shirt, pants = _colours(rng)
        if kind == "lookalike":
            shirt, pants = list(target_colours[0]), list(target_colours[1])
        if kind in ("crosser", "lookalike") and len(path) >= 2:
            leg = _random_leg(rng, path, 1.0)
            if leg is None:
                continue
            a, u, L = leg
            n = np.array([-u[1], u[0]])
            c = a + u * float(rng.uniform(0.3, 0.7)) * L
            # walk across as far as the walls allow, a person's width short of them
            ends = []
            for s in (1.0, -1.0):
                t = 0.0
                while t < 3.0 and g.clearance(c + s * n * (t + 0.05)) > 0.35:
                    t += 0.05
                ends.append(c + s * n * t)
            if np.linalg.norm(ends[0] - ends[1]) < 0.8 or min(np.linalg.norm(e - np.asarray(robot)) for e in ends) < 1.5:
                continue
            out.append(
                {
                    "behaviour": "waypoints",
                    "path": [_pt(ends[0]), _pt(ends[1])],
                    "loop": True,
                    "speed": _r(rng.uniform(0.4, 1.0)),
                    "start_delay_s": _r(rng.uniform(0.0, 20.0)),
                    "shirt": shirt,
                    "pants": pants,
                }
            )
        else:
            q = _free_point(rng, g, path, robot, 0.4, 0.9)
            if q is None:
                continue
            person = {"behaviour": "static" if kind == "standing" else "random", "start": _pt(q), "shirt": shirt, "pants": pants}
            if kind == "standing":
                person["yaw"] = _r(rng.uniform(-math.pi, math.pi))
            else:
                person["seed"] = int(rng.integers(0, 2**31 - 1))
                person["speed"] = _r(rng.uniform(0.3, 0.7))
            out.append(person)
    return out


# ----------------------------------------------------------------------------- entry point
def generate(seed: int, max_target_speed: float = 0.5) -> dict[str, Any]:
    """A feasible random layout as a scenario mapping (what ``sim generate`` writes)."""
    rng = np.random.default_rng(seed)
    for attempt in range(50):
        layout = _corridor(rng) if rng.random() < 0.5 else _rooms(rng)
        path = [np.asarray(p, dtype=np.float64) for p in layout["path"]]
        if rng.random() < 0.5:
            path = _turn_back(rng, path)
        target_colours = _colours(rng)
        speed = float(rng.uniform(TARGET_SPEED[0], min(TARGET_SPEED[1], max_target_speed)))
        d: dict[str, Any] = {
            "name": f"generated-{seed}",
            "corridors": layout["corridors"],
            "walls": layout["walls"],
            "boxes": layout["boxes"],
            "robot": layout["robot"],
            "target": {
                "path": [_pt(p) for p in path],
                "speed": _r(speed),
                "out_and_back": True,
                "start_delay_s": 1.0,
                "shirt": target_colours[0],
                "pants": target_colours[1],
            },
            "people": [],
        }
        try:
            sc = scenario_from_dict(d, f"generated seed {seed}")
        except Exception:
            continue
        if check_feasible(sc, max_target_speed):
            continue
        d["people"] = _people(rng, Grid(sc), layout, path, target_colours)
        try:
            scenario_from_dict(d, f"generated seed {seed}")
        except Exception:
            d["people"] = []
        gen = {"seed": int(seed), "kind": layout["kind"], "attempt": attempt, **layout["notes"]}
        d = {"name": d["name"], "generator": gen, **{k: v for k, v in d.items() if k != "name"}}
        return d
    raise RuntimeError(f"no feasible layout in 50 draws from seed {seed}")  # pragma: no cover


def scenario_dict(d: dict[str, Any]) -> dict[str, Any]:
    """The mapping without the generator's notes (what the scenario loader accepts)."""
    return {k: v for k, v in d.items() if k != "generator"}


def to_yaml(d: dict[str, Any]) -> str:
    gen = d.get("generator", {})
    notes = ", ".join(f"{k} {v}" for k, v in gen.items() if k not in ("seed", "attempt"))
    head = f"# Generated by `follower sim generate --seed {gen.get('seed')}` ({notes}); feasible for a 0.5 m wide robot.\n"
    return head + yaml.safe_dump(scenario_dict(d), sort_keys=False, default_flow_style=None, width=120)


def write(seed: int, out: Path, max_target_speed: float = 0.5) -> dict[str, Any]:
    d = generate(seed, max_target_speed)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(to_yaml(d), encoding="utf-8")
    return d
