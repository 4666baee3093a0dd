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
"""

from __future__ import annotations

import math

import numpy as np

from follower.geometry import BASE_RADIUS
from follower.types import LASER_RANGE_M, LASER_SEGMENTS, LASERS, RobotState, laser_segment_angles

CELL_M = 0.05
WINDOW_CELLS = 240  # the grid spans 12 m around the base and is shifted as the base moves
SEEN_FREE_M = 4.0  # a cell crossed by a ray within this much travel is free floor (8 s at 0.5 m/s, the walls' memory)
UNSEEN_NEAR_M = 0.2  # unseen floor this near a wall's echo may be wall: a wall's thickness and a cell
QUERY_M = 0.65  # cells this near the base's centre are judged: the base's radius and its stopping distance at full speed, plus the clearance

TURN_M_PER_RAD = QUERY_M  # a turn in place counts as travel by the arc it sweeps at QUERY_M

_SEG = laser_segment_angles()
_RAY_STEPS = np.arange(0.0, LASER_RANGE_M[1], CELL_M / 4)  # samples along a ray: every cell it crosses
SHORT_OF_ECHO_M = 0.01  # a ray marks the floor up to this short of its echo


def _square(half_m: float) -> np.ndarray:
    """Integer cell offsets (N, 2) of the square of cells reaching ``half_m`` from a centre cell."""
    r = int(math.ceil(half_m / CELL_M))
    return np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1), indexing="ij"), axis=-1).reshape(-1, 2)


class FreeSpace:
    """Odometry-frame grid of the base's travel when each cell was last seen free; feed every state once."""

    def __init__(self) -> None:
        self._seen = np.full((WINDOW_CELLS, WINDOW_CELLS), -np.inf)
        self._origin: np.ndarray | None = None  # odometry xy of cell (0, 0)'s corner
        self._t: float | None = None
        self._anchor: tuple[float, float, float] | None = None  # odometry pose travel was last counted from
        self._travel = 0.0  # metres driven plus turns at TURN_M_PER_RAD, since the first scan
        self._offsets = _square(QUERY_M)  # cell offsets around the base's cell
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
        new = np.full_like(self._seen, -np.inf)
        sx, sy = int(shift[0]), int(shift[1])
        n = WINDOW_CELLS
        src = self._seen[max(sx, 0) : n + min(sx, 0), max(sy, 0) : n + min(sy, 0)]
        new[max(-sx, 0) : max(-sx, 0) + src.shape[0], max(-sy, 0) : max(-sy, 0) + src.shape[1]] = src
        self._seen = new
        self._origin = self._origin + shift * CELL_M

    def _mark(self, xy: np.ndarray, travel: float) -> None:
        ij = np.floor((xy - self._origin) / CELL_M).astype(int)
        ok = np.all((ij >= 0) & (ij < WINDOW_CELLS), axis=1)
        self._seen[ij[ok, 0], ij[ok, 1]] = travel

    def update(self, state: RobotState) -> None:
        """Mark the cells the current scan's rays crossed (up to ``SHORT_OF_ECHO_M`` short of their echoes) and
        the cells under the base; once per scan."""
        scan = state.obstacles
        if scan is None or (self._t is not None and scan.t <= self._t):
            return
        self._t = scan.t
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

    def unseen_near(self, state: RobotState, walls: np.ndarray) -> np.ndarray:
        """Base-frame centres of the cells within ``QUERY_M`` of the base (outside its footprint)
        that no ray crossed in the last ``SEEN_FREE_M`` of travel and that lie within ``UNSEEN_NEAR_M`` of one
        of ``walls`` (base-frame echoes of walls and furniture, now or remembered)."""
        if self._origin is None or not len(walls):
            return np.zeros((0, 2))
        here = np.array([state.x, state.y])
        ij = np.floor((here - self._origin) / CELL_M).astype(int) + self._offsets
        ok = np.all((ij >= 0) & (ij < WINDOW_CELLS), axis=1)
        ij = ij[ok]
        centres = self._origin + (ij + 0.5) * CELL_M
        dx, dy = centres[:, 0] - state.x, centres[:, 1] - state.y
        c, s = math.cos(state.theta), math.sin(state.theta)
        base = np.stack([c * dx + s * dy, -s * dx + c * dy], axis=1)
        r = np.hypot(base[:, 0], base[:, 1])
        cand = (r > BASE_RADIUS) & (r <= QUERY_M) & (self._seen[ij[:, 0], ij[:, 1]] < self._travel - SEEN_FREE_M)
        if not cand.any():
            return np.zeros((0, 2))
        base = base[cand]
        w = walls[np.hypot(walls[:, 0], walls[:, 1]) < QUERY_M + UNSEEN_NEAR_M]
        if not len(w):
            return np.zeros((0, 2))
        d = np.hypot(base[:, None, 0] - w[None, :, 0], base[:, None, 1] - w[None, :, 1]).min(axis=1)
        return base[d < UNSEEN_NEAR_M]
