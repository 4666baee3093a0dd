"""Where the base's lasers have lately seen free floor, and the unseen floor beside walls.

Pepper's three lasers leave 30-degree gaps front-left and front-right, and their rays are 4
degrees apart. A wall the lasers saw is remembered (:class:`follower.control.safety.SafetyFilter`),
but part of a wall may never be hit by any ray: the far corner of a door jamb is hidden behind the
jamb's own near face until it is beside the base, in a gap (generated layout 1046: the base
turned through the doorway onto a corner 0.16 m from the nearest echo it had, and stayed against
it for 70 s). What is known is where the rays *passed*: free floor. :class:`FreeSpace` keeps, on
an odometry-frame grid, how far the base had travelled when each cell was last crossed by a ray or
covered by the base itself; a cell near the base that no ray crossed within the last
``SEEN_FREE_M`` of travel and that lies within ``UNSEEN_NEAR_M`` of a wall's echo may be more of
that wall, and the safety layer treats it as one. Age is counted in travel, not time, because
what makes an old sighting doubtful is odometry drift, which only motion brings: a base waiting
in a doorway keeps the floor it saw on its way in (aged by time, the floor beside it in the gaps
went unseen after a few seconds and walled it in). Unseen floor away from every
echo (open space in a gap) is not held against the base: it would keep it from ever starting.

A wall may also run on, straight, from where a laser last hit it into floor no ray crosses: 8403,
a doorway's jamb end 0.54 m from the nearest echo, which stayed just outside the front laser's
field as the base drove at it turning, then slid through the front-left gap; the base pressed on
it 22 s. Each scan's straight runs of echoes (a laser's consecutive hits within ``LINE_FIT_M`` of
a line) are continued past their ends, cell by cell, up to ``safety.wall_continuation_m`` and up
to the first cell a ray crossed lately (a doorway seen through ends the wall there); those cells
count as wall too until a ray crosses them, and those a sonar's cone covers nearer than its echo
are not (1009: the wall of a corridor's turn, continued past its inner corner across the
corridor, behind the base backing out of the corner; the back sonar, the only sensor there, read
it free).
"""

from __future__ import annotations

import math

import numpy as np

from follower.geometry import BASE_RADIUS
from follower.perception.echoes import to_odom
from follower.types import LASER_RANGE_M, LASER_SEGMENTS, LASERS, SONAR_CONE, SONAR_RANGE_M, SONARS, RobotState, laser_segment_angles

CELL_M = 0.05
WINDOW_CELLS = 240  # the grid spans 12 m around the base and is shifted as the base moves
SEEN_FREE_M = 4.0  # a cell crossed by a ray within this much travel is free floor (8 s at 0.5 m/s, the walls' memory)
UNSEEN_NEAR_M = 0.2  # unseen floor this near a wall's echo may be wall: a wall's thickness and a cell
QUERY_M = 0.65  # cells this near the base's centre are judged: the base's radius and its stopping distance at full speed, plus the clearance

TURN_M_PER_RAD = QUERY_M  # a turn in place counts as travel by the arc it sweeps at QUERY_M

_SEG = laser_segment_angles()
_RAY_STEPS = np.arange(0.0, LASER_RANGE_M[1], CELL_M / 4)  # samples along a ray: every cell it crosses
SHORT_OF_ECHO_M = 0.01  # a ray marks the floor up to this short of its echo
LINE_M = 1.0  # a wall's straight run is continued this far into unseen floor (safety.wall_continuation_m)
LINE_FIT_M = 0.03  # a laser's consecutive echoes this near one line are one straight wall
LINE_STEP_M = 0.3  # ... and no farther apart than this (farther: different things)
LINE_POINTS, LINE_SPAN_M = 3, 0.15  # a straight run has at least this many echoes over this length
SONAR_FREE_M = 0.1  # a sonar's cone is free floor up to this short of its echo (for a wall's continuation)


def _square(half_m: float) -> np.ndarray:
    """Integer cell offsets (N, 2) of the square of cells reaching ``half_m`` from a centre cell."""
    r = int(math.ceil(half_m / CELL_M))
    return np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij"), axis=-1).reshape(-1, 2)


class FreeSpace:
    """Odometry-frame grid of the base's travel when each cell was last seen free; feed every state once."""

    def __init__(self, line_m: float = LINE_M) -> None:
        self._line_m = line_m  # how far a wall's straight run is continued (0: not at all)
        self._seen = np.full((WINDOW_CELLS, WINDOW_CELLS), -np.inf)
        self._line = np.full((WINDOW_CELLS, WINDOW_CELLS), -np.inf)  # travel when last found on a wall's continuation
        self._origin: np.ndarray | None = None  # odometry xy of cell (0, 0)'s corner
        self._t: float | None = None
        self._anchor: tuple[float, float, float] | None = None  # odometry pose travel was last counted from
        self._travel = 0.0  # metres driven plus turns at TURN_M_PER_RAD, since the first scan
        self._offsets = _square(QUERY_M)  # cell offsets around the base's cell
        self._unseen_memo: tuple[tuple[float, float, float], tuple[np.ndarray, np.ndarray]] | None = None  # per pose, until the next scan
        fp = _square(BASE_RADIUS) * CELL_M
        self._footprint = fp[np.hypot(fp[:, 0], fp[:, 1]) <= BASE_RADIUS - CELL_M]  # odometry offsets the base covers

    def _recentre(self, xy: np.ndarray) -> None:
        half = WINDOW_CELLS * CELL_M / 2
        if self._origin is None:
            self._origin = xy - half
            return
        centre = self._origin + half
        if np.all(np.abs(xy - centre) < half / 2):
            return
        shift = np.round((xy - centre) / CELL_M).astype(int)
        sx, sy = int(shift[0]), int(shift[1])
        n = WINDOW_CELLS

        def shifted(grid: np.ndarray) -> np.ndarray:
            new = np.full_like(grid, -np.inf)
            src = grid[max(sx, 0) : n + min(sx, 0), max(sy, 0) : n + min(sy, 0)]
            new[max(-sx, 0) : max(-sx, 0) + src.shape[0], max(-sy, 0) : max(-sy, 0) + src.shape[1]] = src
            return new

        self._seen, self._line = shifted(self._seen), shifted(self._line)
        self._origin = self._origin + shift * CELL_M

    def _cells(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Grid indices (N, 2) of odometry points and which of them lie inside the window."""
        ij = np.floor((xy - self._origin) / CELL_M).astype(int)
        return ij, np.all((ij >= 0) & (ij < WINDOW_CELLS), axis=1)

    def _mark(self, xy: np.ndarray, travel: float) -> None:
        ij, ok = self._cells(xy)
        self._seen[ij[ok, 0], ij[ok, 1]] = travel

    def _continue_walls(self, state: RobotState, scan_points: np.ndarray) -> None:
        """Mark the unseen cells on each straight run's continuation (see the module's docstring)."""
        steps = np.arange(CELL_M, self._line_m, CELL_M / 2)
        if not len(steps):
            return
        for i in range(len(LASERS)):
            pts = scan_points[i * LASER_SEGMENTS : (i + 1) * LASER_SEGMENTS]
            ok = np.all(np.isfinite(pts), axis=1)
            for run in _runs(pts, ok):
                for end in (run, run[::-1]):  # continued past either end
                    d = _straight_end(end)
                    if d is None:
                        continue
                    ij, inside = self._cells(to_odom(state, end[-1] + steps[:, None] * d))  # beyond the last echo
                    seen = ~inside | (self._seen[np.clip(ij[:, 0], 0, WINDOW_CELLS - 1), np.clip(ij[:, 1], 0, WINDOW_CELLS - 1)]
                                      >= self._travel - SEEN_FREE_M)
                    seen[(steps < 2 * CELL_M) & inside] = False  # the last echo's own ray marked the floor up to it
                    stop = int(np.argmax(seen)) if seen.any() else len(steps)
                    self._line[ij[:stop, 0], ij[:stop, 1]] = self._travel

    def update(self, state: RobotState) -> None:
        """Mark the cells the current scan's rays crossed (up to ``SHORT_OF_ECHO_M`` short of their echoes) and
        the cells under the base; once per scan."""
        scan = state.obstacles
        if scan is None or (self._t is not None and scan.t <= self._t):
            return
        self._t = scan.t
        self._unseen_memo = None
        if self._anchor is None:
            self._anchor = (state.x, state.y, state.theta)
        ax, ay, ath = self._anchor
        step = math.hypot(state.x - ax, state.y - ay) + TURN_M_PER_RAD * abs(math.remainder(state.theta - ath, math.tau))
        if step >= CELL_M:  # counted a cell at a time, so odometry jitter at a standstill adds nothing
            self._travel += step
            self._anchor = (state.x, state.y, state.theta)
        here = np.array([state.x, state.y])
        self._recentre(here)
        c, s = math.cos(state.theta), math.sin(state.theta)
        ranges = np.asarray(scan.laser_ranges, dtype=np.float64)
        out = [here + self._footprint]
        for i, (ox, oy, _z, yaw) in enumerate(LASERS.values()):
            r = ranges[i * LASER_SEGMENTS : (i + 1) * LASER_SEGMENTS]
            reach = np.where(np.isfinite(r), r - SHORT_OF_ECHO_M, LASER_RANGE_M[1])
            a = yaw + _SEG
            d = _RAY_STEPS[None, :]
            along = d <= reach[:, None]
            bx = ox + d * np.cos(a)[:, None]
            by = oy + d * np.sin(a)[:, None]
            bx, by = bx[along], by[along]
            out.append(np.stack([state.x + c * bx - s * by, state.y + s * bx + c * by], axis=1))
        self._mark(np.concatenate(out, axis=0), self._travel)
        self._continue_walls(state, np.asarray(scan.laser_points, dtype=np.float64))

    def _unseen(self, state: RobotState) -> tuple[np.ndarray, np.ndarray]:
        """Base-frame centres (N, 2) and grid indices of the cells within ``QUERY_M`` of the base
        (outside its footprint) that no ray crossed in the last ``SEEN_FREE_M`` of travel; worked
        out once per pose and scan (the safety layer asks twice a tick)."""
        if self._origin is None:
            return np.zeros((0, 2)), np.zeros((0, 2), dtype=int)
        pose = (state.x, state.y, state.theta)
        if self._unseen_memo is not None and self._unseen_memo[0] == pose:
            return self._unseen_memo[1]
        here = np.array([state.x, state.y])
        ij = np.floor((here - self._origin) / CELL_M).astype(int) + self._offsets
        ij = ij[np.all((ij >= 0) & (ij < WINDOW_CELLS), axis=1)]
        centres = self._origin + (ij + 0.5) * CELL_M
        dx, dy = centres[:, 0] - state.x, centres[:, 1] - state.y
        c, s = math.cos(state.theta), math.sin(state.theta)
        base = np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1)
        r = np.hypot(base[:, 0], base[:, 1])
        cand = (r > BASE_RADIUS) & (r <= QUERY_M) & (self._seen[ij[:, 0], ij[:, 1]] < self._travel - SEEN_FREE_M)
        self._unseen_memo = (pose, (base[cand], ij[cand]))
        return self._unseen_memo[1]

    def unseen_near(self, state: RobotState, walls: np.ndarray) -> np.ndarray:
        """Base-frame centres of the unseen cells near the base (:meth:`_unseen`) that lie within
        ``UNSEEN_NEAR_M`` of one of ``walls`` (base-frame echoes of walls and furniture, now or remembered)."""
        w = walls[np.hypot(walls[:, 0], walls[:, 1]) < QUERY_M + UNSEEN_NEAR_M] if len(walls) else walls
        if not len(w):
            return np.zeros((0, 2))
        base, _ij = self._unseen(state)
        if not len(base):
            return base
        d = np.hypot(base[:, None, 0] - w[None, :, 0], base[:, None, 1] - w[None, :, 1]).min(axis=1)
        return base[d < UNSEEN_NEAR_M]

    def continued(self, state: RobotState) -> np.ndarray:
        """Base-frame centres of the unseen cells near the base found, within the last
        ``SEEN_FREE_M`` of travel, on a straight wall's continuation (see the module's docstring)."""
        base, ij = self._unseen(state)
        if not len(base):
            return base
        keep = self._line[ij[:, 0], ij[:, 1]] >= self._travel - SEEN_FREE_M
        scan = state.obstacles
        if scan is not None:
            for (ox, oy, _z, yaw), r in zip(SONARS.values(), (scan.sonar_front, scan.sonar_back)):
                rel = base - np.array([ox, oy])
                ang = np.abs((np.arctan2(rel[:, 1], rel[:, 0]) - yaw + np.pi) % (2 * np.pi) - np.pi)
                free = (r if np.isfinite(r) else SONAR_RANGE_M[1]) - SONAR_FREE_M
                keep &= ~((ang <= SONAR_CONE / 2) & (np.hypot(rel[:, 0], rel[:, 1]) < free))
        return base[keep]


def _runs(pts: np.ndarray, ok: np.ndarray) -> list[np.ndarray]:
    """One laser's echoes split into runs of consecutive finite ones no more than ``LINE_STEP_M`` apart."""
    runs: list[np.ndarray] = []
    cur: list[np.ndarray] = []
    for p, good in zip(pts, ok):
        if good and cur and math.hypot(*(p - cur[-1])) <= LINE_STEP_M:
            cur.append(p)
            continue
        if len(cur) >= LINE_POINTS:
            runs.append(np.array(cur))
        cur = [p] if good else []
    if len(cur) >= LINE_POINTS:
        runs.append(np.array(cur))
    return runs


def _straight_end(run: np.ndarray) -> np.ndarray | None:
    """Unit direction (base frame) in which the run's last echo continues it, if the last
    ``LINE_POINTS`` or more echoes lie on one line (within ``LINE_FIT_M``) over ``LINE_SPAN_M``."""
    best, span = None, 0.0
    for k in range(LINE_POINTS, len(run) + 1):  # as many of the last echoes as stay straight
        tail = run[-k:]
        centred = tail - tail.mean(axis=0)
        u = np.linalg.svd(centred, full_matrices=False)[2]
        if np.abs(centred @ u[1]).max() > LINE_FIT_M:
            break
        best = u[0] if float((tail[-1] - tail[0]) @ u[0]) > 0 else -u[0]
        span = float((tail[-1] - tail[0]) @ best)
    return best if span >= LINE_SPAN_M else None
