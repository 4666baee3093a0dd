"""FollowTrail: where the base heads for, when the straight line to the person is blocked.

Around a corner or through a doorway the straight line from the robot to the person crosses a
wall; driving along it pins the base on the jamb or the inner corner (the obstacle rule stops it
short, but it stays stuck there). People walk round corners, so the robot follows *their* path:
the leaf keeps the trail of the person's recent positions in the odometry frame (from the depth
pose) and, while the straight line is blocked, picks the farthest trail point the base can drive
to in a straight line. PolicyStep then asks the controller for the base's motion toward that point
(the paper's 8-d observation, with the goal in the target's place: straight ahead of a head turned
to it, at the distance left to walk along the trail) and keeps the head on the person.

"Blocked" and "can drive to" are judged on what the base's lasers saw in the last
:data:`MEMORY_S` (odometry frame, so a wall end that left the lasers' fields of view still
counts), less people's legs (:class:`~follower.perception.echoes.EchoSorter`: the target's,
those of others in view, and echoes that moved; remembered, a walker would leave a wall behind):
no laser point within ``BASE_RADIUS + CLEARANCE_M`` of the straight path (the obstacle
rule's clearance), or nearer than the base is now where it already is that near. A trail goal
whose path clears the walls by ``GOAL_MARGIN_M`` more is preferred: the base turns as it drives,
so it does not drive the line exactly, and a goal grazing the inner corner at the clearance,
moved on every tick, drew it onto the corner (generated L layout seed 3: 497 contact ticks, in
range 0.92, against none and 0.98 with the margin). With ``graze`` (``controller.trail_graze``,
off by default: README), where no trail point is in reach, or the only ones are of the person's
walk back toward the base (the goal more than a right angle off the person), the goal is the
newest point on from where the base is on the trail (:func:`where_on_trail`), one that clears the
walls by only ``GRAZE_CLEARANCE_M`` if need be; led on where it had waited, the base also meets
walkers in the lasers' blind gaps (1011; README). A robot with no range sensors
(``obstacles`` None) always goes straight, as before.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from py_trees.common import Status

from follower.behaviors import keys
from follower.behaviors.follow import Leaf
from follower.geometry import BASE_RADIUS, base_to_world, world_to_base
from follower.perception.echoes import EchoSorter

CLEARANCE_M = 0.15  # what the straight path keeps from a laser point beyond the base's radius (the obstacle rule's default clearance)
GOAL_MARGIN_M = 0.15  # a trail goal's line clears the walls by this much more where one does
GRAZE_CLEARANCE_M = 0.05  # ... and, where no point ahead clears them by CLEARANCE_M, by this (the obstacle rule slides the base past)
REACH_CLEARANCES = (CLEARANCE_M + GOAL_MARGIN_M, CLEARANCE_M)  # tried in this order
SHORT_OF_PERSON_M = 0.45  # the line to the person is judged up to this short of them (they stand near walls)
TRAIL_SPACING_M = 0.1
TRAIL_S = 30.0  # trail points older than this are forgotten
PASSED_M = 0.35  # trail points up to one the base came this close to are behind it
MEMORY_S = 8.0  # laser points remembered (odometry frame), on a 5 cm grid
MEMORY_RANGE_M = 4.0
CELL_M = 0.05


@dataclass(frozen=True)
class Goal:
    """Where PolicyStep steers the base: base-frame ``(x, y)``, the distance to the person along the
    way (straight, or through the trail), and whether it is a trail point rather than the person."""

    x: float
    y: float
    distance: float
    via_trail: bool

    @property
    def bearing(self) -> float:
        return math.atan2(self.y, self.x)


def _seg_point_distances(a: np.ndarray, b: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Distance from each of ``pts`` (N, 2) to the segment a-b."""
    ab = b - a
    L2 = float(ab @ ab)
    if L2 < 1e-12:
        return np.hypot(pts[:, 0] - a[0], pts[:, 1] - a[1])
    t = np.clip((pts - a) @ ab / L2, 0.0, 1.0)
    c = a + t[:, None] * ab
    return np.hypot(pts[:, 0] - c[:, 0], pts[:, 1] - c[:, 1])


def blocked(a: np.ndarray, b: np.ndarray, obst: np.ndarray, short: float = 0.0, clearance: float = CLEARANCE_M) -> bool:
    """Whether the base, driving straight from ``a`` to ``short`` before ``b``, would pass
    nearer a laser point than ``BASE_RADIUS + clearance``, or nearer than it is now if it is
    already that near (along a wall it slides by, any path would count as blocked)."""
    d = float(np.linalg.norm(b - a))
    if d <= short + 1e-6:
        return False
    end = a + (b - a) * (d - short) / d
    near = obst[np.hypot(obst[:, 0] - a[0], obst[:, 1] - a[1]) < d + BASE_RADIUS + clearance]
    if not len(near):
        return False
    now = float(np.hypot(near[:, 0] - a[0], near[:, 1] - a[1]).min())
    keep = min(BASE_RADIUS + clearance, now - 0.002)
    return float(_seg_point_distances(a, end, near).min()) < keep


def newest_in_reach(robot: np.ndarray, pts: list[np.ndarray], obst: np.ndarray,
                    clearances: tuple[float, ...] = REACH_CLEARANCES) -> int | None:
    """Index of the newest of ``pts`` (odometry frame, oldest first) the base reaches in a straight
    line. A point whose line clears the walls by ``GOAL_MARGIN_M`` more is preferred: the base
    does not drive the line exactly (it turns as it goes), and a goal grazing the corner at the
    clearance, moved on every tick, draws it onto the corner."""
    for clearance in clearances:
        for i in range(len(pts) - 1, -1, -1):
            if not blocked(robot, pts[i], obst, clearance=clearance):
                return i
    return None


def where_on_trail(robot: np.ndarray, pts: list[np.ndarray], obst: np.ndarray) -> int | None:
    """Index of the trail point the base is at: the nearest one it reaches in a straight line,
    grazing (the nearest of all may lie beyond a thin wall); None if it reaches none."""
    for i in np.argsort([float(np.hypot(*(p - robot))) for p in pts]):
        if not blocked(robot, pts[int(i)], obst, clearance=GRAZE_CLEARANCE_M):
            return int(i)
    return None


def _leads_away(to_goal: np.ndarray, to_person: np.ndarray) -> bool:
    """Whether heading for the goal turns the base more than a right angle away from the person."""
    return float(to_goal @ to_person) < 0.0


def not_passed(trail: list[tuple[float, float]], rx: float, ry: float) -> list[tuple[float, float]]:
    """The trail less its points up to the last one the base came ``PASSED_M`` near (behind it)."""
    near = [i for i, (x, y) in enumerate(trail[:-1]) if math.hypot(x - rx, y - ry) < PASSED_M]
    return trail[near[-1] + 1:] if near else list(trail)


class FollowTrail(Leaf):
    """Pick the point the base heads for: the person, or the farthest trail point in straight reach.

    The trail survives a brief loss (the person round a corner for a second is still on it) but
    not a longer one (``max_gap_s``, the tree passes ``recovery.lost_timeout_s``): after a search
    the person is seen again elsewhere, and the old trail leads back to where they were before.
    ``graze``: see the module's doc (``controller.trail_graze``).

    [r] robot_state, target_pose, others  [w] goal, trail, walls.
    SUCCESS whenever the target pose is valid (FAILURE otherwise: nothing to follow).
    """

    READS = (keys.ROBOT_STATE, keys.TARGET_POSE, keys.OTHERS)
    WRITES = (keys.GOAL, keys.TRAIL, keys.WALLS)

    def __init__(self, name: str = "FollowTrail", enabled: bool = True, max_gap_s: float = math.inf, walker_echoes: bool = False,
                 graze: bool = False) -> None:
        super().__init__(name)
        self.enabled = enabled
        self.graze = graze
        self.max_gap_s = max_gap_s
        self._trail: list[tuple[float, float, float]] = []  # (t, x, y) odometry frame, oldest first
        self._noted_t: float | None = None
        self._cells: dict[tuple[int, int], tuple[float, float, float]] = {}  # laser memory: cell -> (t, x, y)
        self._scan_t: float | None = None
        self._echoes = EchoSorter(walker=walker_echoes)

    def _remember(self, state, target: tuple[float, float], others: list[tuple[float, float]]) -> None:
        scan = state.obstacles
        if scan is None or (self._scan_t is not None and scan.t <= self._scan_t):
            return
        self._scan_t = scan.t
        _at_target, _person, still = self._echoes.split(state, target, others)
        pts = scan.laser_points[still]
        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) < MEMORY_RANGE_M]
        c, s = math.cos(state.theta), math.sin(state.theta)
        for bx, by in pts:
            x, y = state.x + c * bx - s * by, state.y + s * bx + c * by
            self._cells[(int(math.floor(x / CELL_M)), int(math.floor(y / CELL_M)))] = (scan.t, x, y)
        if len(self._cells) > 4000 or pts.size:
            old = scan.t - MEMORY_S
            self._cells = {k: v for k, v in self._cells.items() if v[0] >= old and math.hypot(v[1] - state.x, v[2] - state.y) < MEMORY_RANGE_M + 1.0}

    def obstacles(self) -> np.ndarray:
        """The remembered laser points, odometry frame (N, 2)."""
        if not self._cells:
            return np.zeros((0, 2))
        return np.array([(x, y) for _t, x, y in self._cells.values()])

    def _note_person(self, t: float, px: float, py: float, rx: float, ry: float) -> None:
        tr = self._trail
        if self._noted_t is not None and t - self._noted_t > self.max_gap_s:
            tr.clear()  # seen again after a search: the old trail leads to where they were before it
        self._noted_t = t
        if not tr or math.hypot(px - tr[-1][1], py - tr[-1][2]) >= TRAIL_SPACING_M:
            tr.append((t, px, py))
        while tr and t - tr[0][0] > TRAIL_S:
            tr.pop(0)
        del tr[: len(tr) - len(not_passed([(x, y) for _t, x, y in tr], rx, ry))]

    def update(self) -> Status:
        state = self.get(keys.ROBOT_STATE)
        pose = self.get(keys.TARGET_POSE)
        if state is None or pose is None or not pose.valid or not (math.isfinite(pose.x) and math.isfinite(pose.y)):
            self.bb.set(keys.GOAL, None)
            self.feedback_message = "no target pose"
            return Status.FAILURE
        straight = Goal(float(pose.x), float(pose.y), float(pose.distance), False)
        if not self.enabled or state.obstacles is None:
            self.bb.set(keys.GOAL, straight)
            self.bb.set(keys.TRAIL, None)
            self.bb.set(keys.WALLS, None)
            self.feedback_message = "straight to the person"
            return Status.SUCCESS
        self._remember(state, (float(pose.x), float(pose.y)), list(self.get(keys.OTHERS) or []))
        dx, dy = base_to_world(pose.x, pose.y, state.theta)
        person = np.array([state.x + dx, state.y + dy])
        robot = np.array([state.x, state.y])
        self._note_person(state.t, float(person[0]), float(person[1]), state.x, state.y)
        self.bb.set(keys.TRAIL, [(x, y) for _t, x, y in self._trail])
        obst = self.obstacles()
        self.bb.set(keys.WALLS, obst)
        goal = straight
        if len(obst) and blocked(robot, person, obst, short=SHORT_OF_PERSON_M):
            goal = self._trail_goal(robot, person, obst, state.theta) or straight
        self.bb.set(keys.GOAL, goal)
        if goal.via_trail:
            self.feedback_message = f"line blocked: trail point {goal.x:+.2f},{goal.y:+.2f} ({goal.distance:.2f} m to go)"
        else:
            self.feedback_message = "straight to the person"
        return Status.SUCCESS

    def _trail_goal(self, robot: np.ndarray, person: np.ndarray, obst: np.ndarray, theta: float) -> Goal | None:
        """The newest trail point the base reaches in a straight line, and the walk left from it."""
        pts = [np.array([x, y]) for _t, x, y in self._trail]
        if not pts:
            return None
        # the walk from each trail point on to the person: the trail, then to where they are now
        rest = [0.0] * len(pts)
        acc = float(np.linalg.norm(person - pts[-1]))
        for i in range(len(pts) - 1, -1, -1):
            rest[i] = acc
            if i:
                acc += float(np.linalg.norm(pts[i] - pts[i - 1]))
        i = newest_in_reach(robot, pts, obst)
        if self.graze and (i is None or _leads_away(pts[i] - robot, person - robot)):
            # no point in reach, or only one of the person's walk back toward the base (1004: they
            # came back past it and through a 0.85 m doorway; the points in reach were those of
            # their walk up to it, behind the base): one on from where the base is on the trail,
            # grazing the jamb or the inner corner if need be (1038: the base stood at the corner,
            # aimed straight at the person beyond it, and was held there 60 s)
            k = where_on_trail(robot, pts, obst)
            if k is not None:
                j = newest_in_reach(robot, pts[k + 1:], obst, (*REACH_CLEARANCES, GRAZE_CLEARANCE_M))
                if j is not None:
                    i = k + 1 + j
        if i is None:
            return None
        gx, gy = world_to_base(float(pts[i][0] - robot[0]), float(pts[i][1] - robot[1]), theta)
        return Goal(gx, gy, float(math.hypot(gx, gy) + rest[i]), True)
