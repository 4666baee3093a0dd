"""Walking people: kinematic 2-D motion plus behaviours (waypoints, the paper's random walker).

Motion is pure numpy so it is deterministic from a seed and independent of rendering; the world
poses the pybullet humanoids from these states.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from follower.geometry import wrap_angle

PERSON_RADIUS = 0.22


def seg_distance(p: np.ndarray, segs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distances from point ``p`` to each segment and the closest points, vectorised."""
    if len(segs) == 0:
        return np.full(0, np.inf), np.zeros((0, 2))
    a, b = segs[:, :2], segs[:, 2:]
    ab = b - a
    t = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-12), 0.0, 1.0)
    c = a + ab * t[:, None]
    return np.linalg.norm(p - c, axis=1), c


def segment_blocked(p: np.ndarray, q: np.ndarray, segs: np.ndarray, clearance: float) -> bool:
    """Whether moving from p to q passes closer than ``clearance`` to an obstacle (sampled)."""
    n = max(2, int(np.linalg.norm(q - p) / 0.1) + 1)
    for s in np.linspace(0.0, 1.0, n):
        d, _ = seg_distance(p + (q - p) * s, segs)
        if len(d) and d.min() < clearance:
            return True
    return False


@dataclass
class PersonState:
    x: float
    y: float
    yaw: float
    speed: float = 0.0  # current walking speed, m/s
    phase: float = 0.0  # gait phase, rad


class Behaviour:
    """Decides a person's velocity each step. ``done`` once a finite path is finished."""

    done: bool = False

    def step(self, s: PersonState, dt: float, ctx: StepContext) -> tuple[float, float]:
        """Return (speed, yaw) to apply for this step."""
        raise NotImplementedError


@dataclass
class StepContext:
    t: float
    segments: np.ndarray
    robot_xy: np.ndarray
    others: list[np.ndarray] = field(default_factory=list)


class Static(Behaviour):
    def step(self, s: PersonState, dt: float, ctx: StepContext) -> tuple[float, float]:
        return 0.0, s.yaw


def _turn_towards(yaw: float, desired: float, max_rate: float, dt: float) -> float:
    err = wrap_angle(desired - yaw)
    return wrap_angle(yaw + float(np.clip(err, -max_rate * dt, max_rate * dt)))


class WaypointWalker(Behaviour):
    """Walks a path at a set speed; optionally back again (``out_and_back``) or forever (``loop``).

    Like a real person it steps aside to pass the robot when the robot stands in its way, and
    finds its way round a wall again when a step aside has taken it off the straight way.
    """

    RECHECK_S = 1.0  # how often the straight way to the next point is checked for walls

    def __init__(
        self,
        path: list[tuple[float, float]],
        speed: float,
        out_and_back: bool = False,
        loop: bool = False,
        start_delay_s: float = 0.0,
        turn_pause_s: float = 2.0,
    ) -> None:
        self.path = [np.asarray(p, dtype=np.float64) for p in path]
        self.speed = speed
        self.out_and_back = out_and_back
        self.loop = loop
        self.start_delay_s = start_delay_s
        self.turn_pause_s = turn_pause_s
        self.index = 0
        self.returning = False
        self.reached_end = False  # reached the far end (for out-and-back evaluations)
        self._pause = 0.0
        self.done = len(self.path) == 0
        self._detour: list[np.ndarray] = []  # corners back to the path (after answering the robot)
        self._checked_t = -np.inf  # when the way ahead was last checked for walls

    def rejoin(self, pos: np.ndarray, segments: np.ndarray, pause_s: float = 2.0) -> None:
        """Back to the walk after a detour (the helper answering the robot's call): it stands
        ``pause_s`` first (the robot turns to whoever touched it), then the way to the waypoint it
        was heading for goes round walls (:func:`plan_path`), not through them."""
        if self.done:
            return
        self._pause = max(self._pause, pause_s)
        p = plan_path(pos, self.path[self.index], segments, PERSON_RADIUS)
        self._detour = [np.asarray(c, dtype=np.float64) for c in p[1:-1]] if p else []

    def step(self, s: PersonState, dt: float, ctx: StepContext) -> tuple[float, float]:
        if ctx.t < self.start_delay_s or self.done:
            return 0.0, s.yaw
        if self._pause > 0.0:
            self._pause -= dt
            return 0.0, s.yaw
        pos = np.array([s.x, s.y])
        while self._detour and np.linalg.norm(self._detour[0] - pos) < 0.15:
            self._detour.pop(0)
        goal = self._detour[0] if self._detour else self.path[self.index]
        if not self._detour and np.linalg.norm(goal - pos) < 0.15:
            self._advance()
            if self.done or self._pause > 0.0:
                return 0.0, s.yaw
            goal = self.path[self.index]
        if ctx.t - self._checked_t >= self.RECHECK_S:
            self._checked_t = ctx.t
            if segment_blocked(pos, goal, ctx.segments, PERSON_RADIUS):
                # stepped aside (past the robot) off the straight way: round the corner again,
                # not into it (1014: the returning helper stood pressed on a wall corner for 5 min)
                p = plan_path(pos, self.path[self.index], ctx.segments, PERSON_RADIUS)
                self._detour = [np.asarray(c, dtype=np.float64) for c in p[1:-1]] if p else []
                goal = self._detour[0] if self._detour else self.path[self.index]
        desired = float(np.arctan2(goal[1] - pos[1], goal[0] - pos[0]))
        desired = self._around_robot(pos, desired, ctx)
        yaw = _turn_towards(s.yaw, desired, 3.0, dt)
        return self.speed, yaw

    @staticmethod
    def _around_robot(pos: np.ndarray, desired: float, ctx: StepContext) -> float:
        """Step aside when the robot blocks the way ahead: away from it, else past its other side.

        A side with a wall close ahead is not taken (a person does not walk into a door frame);
        with both sides blocked the person keeps walking at the robot, which must make way.
        """
        to_robot = ctx.robot_xy - pos
        if float(np.linalg.norm(to_robot)) >= 1.1:
            return desired
        rel = wrap_angle(float(np.arctan2(to_robot[1], to_robot[0])) - desired)
        if abs(rel) >= np.radians(50):
            return desired
        away = -np.sign(rel or 1.0)
        for side in (away, -away):
            heading = wrap_angle(desired + side * np.radians(55))
            step = np.array([np.cos(heading), np.sin(heading)])
            if not any(len(d) and d.min() < PERSON_RADIUS + 0.03
                       for d, _ in (seg_distance(pos + k * step, ctx.segments) for k in (0.2, 0.4))):
                return heading
        return desired

    def _advance(self) -> None:
        last = len(self.path) - 1
        if not self.returning:
            if self.index < last:
                self.index += 1
                return
            self.reached_end = True
            if self.out_and_back and last > 0:
                self.returning = True
                self.index = last - 1
                self._pause = self.turn_pause_s
            elif self.loop:
                self.index = 0
            else:
                self.done = True
        else:
            if self.index > 0:
                self.index -= 1
                return
            if self.loop:
                self.returning = False
                self.index = min(1, last)
            else:
                self.done = True


class RandomWalker(Behaviour):
    """The paper's random walker: walk a random distance, turn a random angle, or stop a while.

    Like a wall, the robot is not walked into: a walk that would come within ``ROBOT_KEEP_M`` of
    its centre, closing, ends there (people do not walk through a robot; the simulated ones are
    kinematic and would, pressing its bumpers from behind where no camera sees them).
    """

    ROBOT_KEEP_M = 0.6

    def __init__(self, rng: np.random.Generator, max_speed: float = 0.5, clearance: float = 0.35) -> None:
        self.rng = rng
        self.max_speed = max_speed
        self.clearance = clearance
        self._mode = "stop"
        self._left = 0.0  # distance (walk), angle (turn) or time (stop) remaining
        self._speed = 0.0
        self._turn_dir = 1.0

    def _choose(self, s: PersonState, ctx: StepContext) -> None:
        r = self.rng.random()
        if r < 0.5:
            dist = float(self.rng.uniform(0.5, 3.0))
            pos = np.array([s.x, s.y])
            end = pos + dist * np.array([np.cos(s.yaw), np.sin(s.yaw)])
            if segment_blocked(pos, end, ctx.segments, self.clearance):
                self._mode, self._left = "turn", float(self.rng.uniform(np.pi / 2, np.pi))
                self._turn_dir = float(self.rng.choice([-1.0, 1.0]))
                return
            self._mode, self._left = "walk", dist
            self._speed = float(self.rng.uniform(0.25, self.max_speed))
        elif r < 0.8:
            self._mode, self._left = "turn", float(self.rng.uniform(np.pi / 6, np.pi))
            self._turn_dir = float(self.rng.choice([-1.0, 1.0]))
        else:
            self._mode, self._left = "stop", float(self.rng.uniform(0.5, 3.0))

    def step(self, s: PersonState, dt: float, ctx: StepContext) -> tuple[float, float]:
        if self._left <= 0.0:
            self._choose(s, ctx)
        if self._mode == "walk":
            pos = np.array([s.x, s.y])
            nxt = pos + self._speed * dt * 4 * np.array([np.cos(s.yaw), np.sin(s.yaw)])
            d, _ = seg_distance(nxt, ctx.segments)
            robot = np.asarray(ctx.robot_xy, dtype=np.float64) if ctx.robot_xy is not None else None
            into_robot = robot is not None and np.linalg.norm(nxt - robot) < min(self.ROBOT_KEEP_M, np.linalg.norm(pos - robot))
            if (len(d) and d.min() < self.clearance) or into_robot:
                self._left = 0.0
                return 0.0, s.yaw
            self._left -= self._speed * dt
            return self._speed, s.yaw
        if self._mode == "turn":
            step = min(self._left, 1.5 * dt)
            self._left -= step
            return 0.0, wrap_angle(s.yaw + self._turn_dir * step)
        self._left -= dt
        return 0.0, s.yaw


class GoTo(Behaviour):
    """Walk to a point and face a direction; used by the scripted helper who answers the robot.

    The walk goes around walls and furniture: on its first step it plans a path on an occupancy
    grid of the layout (:func:`plan_path`: A* over cells clear of every obstacle by a person's
    radius, kept away from walls where there is room, the robot's base a disc to walk around),
    then walks the path's corners one after the other; it re-plans from where it stands if it
    makes no headway for ``replan_s``. Where no path exists it walks straight, as before.
    """

    def __init__(self, goal: tuple[float, float], face: float, speed: float = 0.6, plan: bool = True,
                 replan_s: float = 2.0) -> None:
        self.goal = np.asarray(goal, dtype=np.float64)
        self.face = face
        self.speed = speed
        self.plan = plan
        self.replan_s = replan_s
        self.path: list[np.ndarray] | None = None  # corners still to walk (the goal last)
        self._best = np.inf  # nearest the next corner has been, and since when
        self._best_t = 0.0

    def _plan(self, pos: np.ndarray, ctx: StepContext) -> None:
        discs = [(np.asarray(ctx.robot_xy, dtype=np.float64), ROBOT_RADIUS)] if ctx.robot_xy is not None else []
        path = plan_path(pos, self.goal, ctx.segments, PERSON_RADIUS, discs=discs) if self.plan else None
        self.path = [np.asarray(p, dtype=np.float64) for p in path[1:]] if path else [self.goal]
        if not self.path or np.linalg.norm(self.path[-1] - self.goal) > 1e-9:
            self.path = [*(self.path or []), self.goal]
        self._best, self._best_t = np.inf, ctx.t

    def step(self, s: PersonState, dt: float, ctx: StepContext) -> tuple[float, float]:
        pos = np.array([s.x, s.y])
        if self.path is None:
            self._plan(pos, ctx)
        assert self.path is not None
        while len(self.path) > 1 and np.linalg.norm(self.path[0] - pos) < 0.15:
            self.path.pop(0)
            self._best, self._best_t = np.inf, ctx.t
        nxt = self.path[0]
        delta = nxt - pos
        dist = float(np.linalg.norm(delta))
        if len(self.path) == 1 and dist < 0.05:
            self.done = True
            return 0.0, _turn_towards(s.yaw, self.face, 3.0, dt)
        if dist < self._best - 0.05:
            self._best, self._best_t = dist, ctx.t
        elif ctx.t - self._best_t > self.replan_s:  # stuck (someone in the way, a corner cut): plan again
            self._plan(pos, ctx)
        desired = float(np.arctan2(delta[1], delta[0]))
        yaw = _turn_towards(s.yaw, desired, 4.0, dt)
        # slow down for the turn: walking on while facing away would cut the corner into the wall
        ahead = max(0.0, float(np.cos(wrap_angle(desired - yaw))))
        return min(self.speed * ahead, dist / dt), yaw


ROBOT_RADIUS = 0.25  # the robot's base as seen by a walking person's planner (geometry.BASE_RADIUS)
GRID_RES_M = 0.05


def occupancy_grid(segments: np.ndarray, radius: float, lo: np.ndarray, hi: np.ndarray, res: float = GRID_RES_M,
                   discs: list[tuple[np.ndarray, float]] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Distance from each cell centre of the box ``lo``..``hi`` to the nearest obstacle (segments,
    and discs as (centre, radius)), shape (ny, nx), and the grid's origin. A cell is free for a
    person when that distance is at least ``radius``."""
    nx = int(np.ceil((hi[0] - lo[0]) / res)) + 1
    ny = int(np.ceil((hi[1] - lo[1]) / res)) + 1
    xs = lo[0] + res * np.arange(nx)
    ys = lo[1] + res * np.arange(ny)
    px, py = np.meshgrid(xs, ys)
    d = np.full(px.shape, np.inf)
    for x1, y1, x2, y2 in np.asarray(segments, dtype=np.float64).reshape(-1, 4):
        ax, ay = x2 - x1, y2 - y1
        L2 = max(ax * ax + ay * ay, 1e-12)
        t = np.clip(((px - x1) * ax + (py - y1) * ay) / L2, 0.0, 1.0)
        np.minimum(d, np.hypot(px - (x1 + t * ax), py - (y1 + t * ay)), out=d)
    for c, r in discs or []:
        np.minimum(d, np.hypot(px - c[0], py - c[1]) - r, out=d)
    return d, np.asarray(lo, dtype=np.float64)


def plan_path(start, goal, segments: np.ndarray, radius: float = PERSON_RADIUS, res: float = GRID_RES_M,
              discs: list[tuple[np.ndarray, float]] | None = None, margin: float = 0.05) -> list[np.ndarray] | None:
    """A path (corners, start first, goal last) from ``start`` to ``goal`` that keeps a person of
    ``radius`` (+ ``margin``) off every segment and disc: A* on an 8-connected occupancy grid,
    each step's cost raised near obstacles (so a path takes the middle of a corridor or doorway
    where it can), then shortened to the corners a straight walk needs. None if no path exists.
    A start or goal inside an obstacle's margin is moved to the nearest free cell."""
    import heapq

    start = np.asarray(start, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    segs = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    need = radius + margin
    pts = np.vstack([segs[:, :2], segs[:, 2:], start[None], goal[None]]) if len(segs) else np.vstack([start, goal])
    lo = pts.min(axis=0) - 1.0
    hi = pts.max(axis=0) + 1.0
    dist, origin = occupancy_grid(segs, need, lo, hi, res, discs)
    ny, nx = dist.shape
    free = dist >= need

    def cell(p: np.ndarray) -> tuple[int, int]:
        i = int(np.clip(round((p[1] - origin[1]) / res), 0, ny - 1))
        j = int(np.clip(round((p[0] - origin[0]) / res), 0, nx - 1))
        return i, j

    def nearest_free(c: tuple[int, int], reach: int = 12) -> tuple[int, int] | None:
        if free[c]:
            return c
        i0, j0 = c
        win = free[max(0, i0 - reach): i0 + reach + 1, max(0, j0 - reach): j0 + reach + 1]
        ii, jj = np.nonzero(win)
        if not len(ii):
            return None
        ii, jj = ii + max(0, i0 - reach), jj + max(0, j0 - reach)
        k = int(np.argmin((ii - i0) ** 2 + (jj - j0) ** 2))
        return int(ii[k]), int(jj[k])

    s0, g0 = nearest_free(cell(start)), nearest_free(cell(goal))
    if s0 is None or g0 is None:
        return None
    # cost per metre: 1 in the open, up to 3 within half a metre of an obstacle
    penalty = 1.0 + 2.0 * np.clip((need + 0.5 - dist) / 0.5, 0.0, 1.0)
    steps = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
             (-1, -1, 2**0.5), (-1, 1, 2**0.5), (1, -1, 2**0.5), (1, 1, 2**0.5)]
    g_cost = {s0: 0.0}
    came: dict[tuple[int, int], tuple[int, int]] = {}
    h = lambda c: res * float(np.hypot(c[0] - g0[0], c[1] - g0[1]))  # noqa: E731
    heap = [(h(s0), 0.0, s0)]
    closed = set()
    while heap:
        _f, gc, c = heapq.heappop(heap)
        if c in closed:
            continue
        if c == g0:
            break
        closed.add(c)
        for di, dj, w in steps:
            n = (c[0] + di, c[1] + dj)
            if not (0 <= n[0] < ny and 0 <= n[1] < nx) or not free[n] or n in closed:
                continue
            if di and dj and not (free[c[0] + di, c[1]] and free[c[0], c[1] + dj]):
                continue  # no cutting a blocked corner diagonally
            ng = gc + res * w * 0.5 * (penalty[c] + penalty[n])
            if ng < g_cost.get(n, np.inf):
                g_cost[n] = ng
                came[n] = c
                heapq.heappush(heap, (ng + h(n), ng, n))
    else:
        return None
    if g0 not in g_cost:
        return None
    cells = [g0]
    while cells[-1] != s0:
        cells.append(came[cells[-1]])
    cells.reverse()
    xy = [origin + res * np.array([j, i], dtype=np.float64) for i, j in cells]

    def clear(a: np.ndarray, b: np.ndarray) -> bool:  # the straight walk a -> b stays on free cells
        n = max(2, int(np.linalg.norm(b - a) / (res / 2)) + 1)
        for t in np.linspace(0.0, 1.0, n):
            if not free[cell(a + (b - a) * t)]:
                return False
        return True

    out = [start]
    k = 0
    while k < len(xy) - 1:  # walk straight as far along the path as stays clear, turn there
        m = k + 1
        while m + 1 < len(xy) and clear(out[-1], xy[m + 1]):
            m += 1
        out.append(xy[m])
        k = m
    if np.linalg.norm(out[-1] - goal) > 1e-9:
        out.append(goal)
    return out


def reachable(start, points, segments: np.ndarray, radius: float = PERSON_RADIUS, res: float = GRID_RES_M,
              discs: list[tuple[np.ndarray, float]] | None = None, margin: float = 0.05) -> list[bool]:
    """Whether a person of ``radius`` (+ ``margin``, as :func:`plan_path` keeps) standing at
    ``start`` can walk to each of ``points``: the same occupancy grid, one flood fill
    (4-connected, so no corner is cut) instead of one failed A* search per point."""
    start = np.asarray(start, dtype=np.float64)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    segs = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
    need = radius + margin
    every = np.vstack([segs[:, :2], segs[:, 2:], start[None], pts]) if len(segs) else np.vstack([start[None], pts])
    lo, hi = every.min(axis=0) - 1.0, every.max(axis=0) + 1.0
    dist, origin = occupancy_grid(segs, need, lo, hi, res, discs)
    free = (dist >= need).astype(np.uint8)
    _n, labels = cv2.connectedComponents(free, connectivity=4)

    def label(p: np.ndarray, reach: int = 0) -> int:
        """The free component at ``p``; with ``reach``, the nearest free cell within that many
        (a person standing closer to a wall than the planner's margin, as plan_path allows)."""
        i = int(np.clip(round((p[1] - origin[1]) / res), 0, free.shape[0] - 1))
        j = int(np.clip(round((p[0] - origin[0]) / res), 0, free.shape[1] - 1))
        if free[i, j] or not reach:
            return int(labels[i, j])
        i0, j0 = max(0, i - reach), max(0, j - reach)
        ii, jj = np.nonzero(free[i0: i + reach + 1, j0: j + reach + 1])
        if not len(ii):
            return 0
        k = int(np.argmin((ii + i0 - i) ** 2 + (jj + j0 - j) ** 2))
        return int(labels[ii[k] + i0, jj[k] + j0])

    own = label(start, reach=12)
    return [bool(own) and label(p) == own for p in pts]


# walkers' centres stay this far from the base's: a front gap of 0.59 m, just outside the robot's
# own minimum distance (0.5 m), so nobody closes inside it by their own walking (people keep a
# social distance from a robot; 1000: the target, walking back at the robot, pressed up to a gap
# of 0.41 m at 0.57 and stood there while the base stood)
ROBOT_KEEP_PASSING_M = 0.75
PEOPLE_KEEP_M = 0.35  # ... and from each other's: two people brushing past, shoulder to shoulder


def _round_discs(here: np.ndarray, step: np.ndarray, discs: Sequence[tuple[np.ndarray, float]]) -> np.ndarray:
    """The step, turned so as not to come nearer than ``keep`` to a disc's centre (the robot's
    base, another person): its part toward the disc taken away, and where little is left (walking
    straight at it) a step of the same length past it on the walker's right. A step that does not
    bring the walker nearer a disc it is inside already (spawned there) is let through."""
    length = float(np.linalg.norm(step))
    if length == 0.0:
        return step
    for centre, keep in discs:
        to = np.asarray(centre, dtype=np.float64) - here
        dist = float(np.linalg.norm(to))
        after = float(np.linalg.norm(here + step - centre))
        if dist < 1e-9 or after >= keep or after >= dist:
            continue
        n = to / dist
        step = step - max(float(step @ n), 0.0) * n
        if np.linalg.norm(step) < 0.5 * length:
            step = length * np.array([n[1], -n[0]])  # keep right
        if np.linalg.norm(here + step - centre) < min(keep, dist):
            return np.zeros(2)  # no way past this step: stand and let the other move
    return step


def advance(s: PersonState, speed: float, yaw: float, dt: float, segments: np.ndarray,
            discs: Sequence[tuple[np.ndarray, float]] = ()) -> PersonState:
    """Move a person, never into a wall: a step that would come within ``PERSON_RADIUS`` of one
    slides along it instead (its part toward the wall's nearest point taken away), else the person
    stands. Without the slide a walk that grazes an inner corner stops there for good (dev layout
    5002: the target, walking to the robot round a corner its planned path cut by a centimetre,
    stood on it to the end of the run). Nor into ``discs`` (centre, distance to keep: the robot's
    base, the other people; :func:`_round_discs`): people do not
    walk through each other or the robot (1027: a look-alike walked through the target, centres
    0.1 m apart; walkers crossed the base's centre). The gait phase advances with the distance
    walked."""
    here = np.array([s.x, s.y])
    step = _round_discs(here, speed * dt * np.array([np.cos(yaw), np.sin(yaw)]), discs)
    d, _ = seg_distance(here + step, segments)
    if len(d) and d.min() < PERSON_RADIUS:
        dn, near = seg_distance(here, segments)
        n = near[int(np.argmin(dn))] - here
        n /= max(float(np.linalg.norm(n)), 1e-9)
        step = step - max(float(step @ n), 0.0) * n
        if seg_distance(here + step, segments)[0].min() < PERSON_RADIUS:
            step = np.zeros(2)
    walked = float(np.linalg.norm(step))
    phase = (s.phase + walked / 0.35 * np.pi) % (2 * np.pi)
    return PersonState(float(here[0] + step[0]), float(here[1] + step[1]), float(yaw), walked / dt if dt > 0 else 0.0, float(phase))


# ---------------------------------------------------------------------------- clothes

RGB = tuple[float, float, float]


def random_clothes(rng: np.random.Generator) -> tuple[RGB, RGB]:
    """A random (shirt, pants) pair, sRGB in 0..1: the one palette of the simulator."""
    shirt = tuple(float(v) for v in rng.uniform(0.05, 0.95, 3))
    pants = tuple(float(v) for v in rng.uniform(0.05, 0.6, 3))
    return shirt, pants  # type: ignore[return-value]


_D65 = np.array([0.95047, 1.0, 1.08883])
_RGB2XYZ = np.array([[0.4124564, 0.3575761, 0.1804375], [0.2126729, 0.7151522, 0.0721750], [0.0193339, 0.1191920, 0.9503041]])


def srgb_to_lab(rgb) -> np.ndarray:
    """CIE L*a*b* (D65) of sRGB colours in 0..1, shape (..., 3)."""
    c = np.clip(np.asarray(rgb, dtype=np.float64), 0.0, 1.0)
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    xyz = lin @ _RGB2XYZ.T / _D65
    e = 216 / 24389
    f = np.where(xyz > e, np.cbrt(xyz), (24389 / 27 * xyz + 16) / 116)
    return np.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], axis=-1)


def lab_to_srgb(lab) -> np.ndarray:
    """Inverse of :func:`srgb_to_lab` (not clipped: out-of-gamut colours leave 0..1)."""
    lab = np.asarray(lab, dtype=np.float64)
    fy = (lab[..., 0] + 16) / 116
    f = np.stack([fy + lab[..., 1] / 500, fy, fy - lab[..., 2] / 200], axis=-1)
    e = 6 / 29
    xyz = np.where(f > e, f**3, (116 * f - 16) * 27 / 24389) * _D65
    lin = xyz @ np.linalg.inv(_RGB2XYZ).T
    lin_c = np.clip(lin, 0.0, None)
    return np.where(lin_c <= 0.0031308, 12.92 * lin, 1.055 * lin_c ** (1 / 2.4) - 0.055)


def delta_e76(a, b) -> float:
    """CIE76 colour difference (Euclidean distance in L*a*b*) of two sRGB colours in 0..1."""
    return float(np.linalg.norm(srgb_to_lab(a) - srgb_to_lab(b)))


LOOKALIKE_MAX_DE = 15.0


def lookalike_colour(rgb, rng: np.random.Generator, max_de: float = LOOKALIKE_MAX_DE, min_de: float = 2.0) -> RGB:
    """A colour within CIE76 ΔE < ``max_de`` of ``rgb`` (and at least ``min_de`` from it)."""
    lab0 = srgb_to_lab(rgb)
    for _ in range(100):
        d = rng.normal(size=3)
        d /= max(np.linalg.norm(d), 1e-9)
        c = np.clip(lab_to_srgb(lab0 + d * rng.uniform(min_de, 0.95 * max_de)), 0.0, 1.0)
        de = delta_e76(c, rgb)
        if min_de <= de < max_de:
            return tuple(float(v) for v in c)  # type: ignore[return-value]
    return tuple(float(v) for v in np.clip(rgb, 0.0, 1.0))  # type: ignore[return-value]


def lookalike_clothes(shirt, pants, rng: np.random.Generator, max_de: float = LOOKALIKE_MAX_DE) -> tuple[RGB, RGB]:
    """Shirt and pants each within ΔE < ``max_de`` (CIE76) of the given ones."""
    return lookalike_colour(shirt, rng, max_de), lookalike_colour(pants, rng, max_de)
