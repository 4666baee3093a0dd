"""Which of the base's laser echoes are people.

Pepper's lasers and sonars see legs as well as walls. The two must be told apart: a wall may be
passed at ``safety.obstacle_clearance_m``, a person only at ``distances.min_m``; and a person's
legs, remembered as if they were a wall, would block the trail for seconds after they walked on.
The camera names the people it sees (the target, the others); for those it does not see (behind
or beside the base, or too close to be detected) an echo is taken for a person when it *moves*:
its point (odometry frame) lay in free space in a scan at least ``MOVED_AFTER_S`` older, both laser
rays that bracket it then having reached beyond it, and no echo of that scan lay near it. A wall stays where it was in the odometry
frame however the base moves, and a wall end (where one bracketing ray passed it by) is not
mistaken for something that moved.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from follower.geometry import BASE_RADIUS
from follower.types import LASER_FOV, LASER_RANGE_M, LASER_SEGMENTS, LASERS, SONAR_CONE, SONAR_RANGE_M, SONARS, RobotState, laser_segment_angles

MOVED_AFTER_S = 0.3  # a point is compared with a scan at least this old ...
HISTORY_S = 1.0  # ... and at most this old
FREE_MARGIN_M = 0.15  # the old rays passed this far beyond the point: it was free space then
STATIC_NEAR_M = 0.1  # ... and no old echo lay this near it
PERSON_NEAR_M = 0.45  # a laser point this near a person's place is theirs (legs, a bag, a step)
WALKER_S, WALKER_LEGS_M = 0.5, 0.3  # a point this near one that moved this recently is the same walker's (EchoSorter)

_SEG = laser_segment_angles()
_STEP = LASER_FOV / LASER_SEGMENTS
_ON_RAY = 1e-6  # segments: this near a ray is on it


def near(points: np.ndarray, places: list[tuple[float, float]] | np.ndarray, radius: float = PERSON_NEAR_M) -> np.ndarray:
    """Mask of ``points`` (N, 2) within ``radius`` of any of ``places`` ((x, y) pairs or (M, 2), same frame)."""
    out = np.zeros(len(points), dtype=bool)
    for x, y in places:
        if math.isfinite(x) and math.isfinite(y):
            out |= np.hypot(points[:, 0] - x, points[:, 1] - y) < radius
    return out


def _in_fields(bx: np.ndarray, by: np.ndarray):
    """Per laser with any of the base-frame points (bx, by) in its field: (laser index, which are
    between two of its rays, not in the half-step at a field's edge, and short of its reach,
    farther "nothing" being unknown; the bracketing rays' indices; the distances from it)."""
    for i, (ox, oy, _z, yaw) in enumerate(LASERS.values()):
        lx, ly = bx - ox, by - oy
        dist = np.hypot(lx, ly)
        ang = (np.arctan2(ly, lx) - yaw + np.pi) % (2 * np.pi) - np.pi
        pos = (ang - _SEG[0]) / _STEP
        # an echo on an outermost ray, moved to odometry and back, lands a rounding error either
        # side of it: inside (1010, 1001: half such points read as out of the fields, "not free")
        inside = (pos >= -_ON_RAY) & (pos <= LASER_SEGMENTS - 1 + _ON_RAY) & (dist < LASER_RANGE_M[1] - FREE_MARGIN_M)
        if inside.any():
            lo = np.clip(np.floor(pos).astype(int), 0, LASER_SEGMENTS - 2)
            yield i, inside, lo, lo + 1, dist


class MovingEchoes:
    """Flags laser points that moved, by a free-space test against an older scan (see module doc).

    Feed every state; each scan is taken once (by its time). ``moving(state)`` gives a mask over
    ``state.obstacles.laser_points`` (False for NaN points and while no old scan is at hand).
    """

    def __init__(self) -> None:
        self._history: deque[tuple[float, float, float, float, np.ndarray]] = deque()  # (t, x, y, theta, ranges)
        self._cache: tuple[float, np.ndarray] | None = None

    def moving(self, state: RobotState) -> np.ndarray:
        scan = state.obstacles
        if scan is None:
            return np.zeros(0, dtype=bool)
        if self._cache is not None and self._cache[0] == scan.t:
            return self._cache[1]
        pts = scan.laser_points
        out = np.zeros(len(pts), dtype=bool)
        ref = None
        for h in self._history:  # newest scan at least MOVED_AFTER_S old
            if scan.t - HISTORY_S <= h[0] <= scan.t - MOVED_AFTER_S:
                ref = h
        ok = np.all(np.isfinite(pts), axis=1)
        if ref is not None and ok.any():
            out[ok] = self._free_then(state, pts[ok], ref)
        self._history.append((scan.t, state.x, state.y, state.theta, np.asarray(scan.laser_ranges, dtype=np.float64)))
        while self._history and self._history[0][0] < scan.t - HISTORY_S:
            self._history.popleft()
        self._cache = (scan.t, out)
        return out

    @staticmethod
    def _free_then(state: RobotState, pts: np.ndarray, ref: tuple[float, float, float, float, np.ndarray]) -> np.ndarray:
        """Whether each base-frame point was free space in the old scan ``ref``."""
        return MovingEchoes._fields_then(state, pts, ref)[0]

    @staticmethod
    def _fields_then(
        state: RobotState, pts: np.ndarray, ref: tuple[float, float, float, float, np.ndarray]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Whether each base-frame point was free space in the old scan ``ref``, and whether it
        was inside a laser's field then (where free and taken can be told apart)."""
        _t, rx, ry, rth, ranges = ref
        c, s = math.cos(state.theta), math.sin(state.theta)
        wx = state.x + c * pts[:, 0] - s * pts[:, 1]
        wy = state.y + s * pts[:, 0] + c * pts[:, 1]
        cr, sr = math.cos(rth), math.sin(rth)
        dx, dy = wx - rx, wy - ry
        bx, by = cr * dx + sr * dy, -sr * dx + cr * dy  # in the old base frame
        free = np.zeros(len(pts), dtype=bool)
        seen = np.zeros(len(pts), dtype=bool)
        for i, inside, lo, hi, dist in _in_fields(bx, by):
            r = ranges[i * LASER_SEGMENTS : (i + 1) * LASER_SEGMENTS]
            beyond = dist + FREE_MARGIN_M
            free |= inside & (r[lo] > beyond) & (r[hi] > beyond)
            seen |= inside
        # a thin thing (a wall's end seen end-on) may slip between both rays at range: any old
        # echo near the point says it was there
        for i, (ox, oy, _z, yaw) in enumerate(LASERS.values()):
            r = ranges[i * LASER_SEGMENTS : (i + 1) * LASER_SEGMENTS]
            ok = np.isfinite(r)
            if not ok.any() or not free.any():
                continue
            a = yaw + _SEG[ok]
            px, py = ox + r[ok] * np.cos(a), oy + r[ok] * np.sin(a)
            d = np.hypot(bx[:, None] - px[None, :], by[:, None] - py[None, :]).min(axis=1)
            free &= d > STATIC_NEAR_M
        return free, seen


def free_now(state: RobotState, points: np.ndarray) -> np.ndarray:
    """Whether each base-frame point is free space in the current scan: inside a laser's field,
    both rays that bracket it reaching ``FREE_MARGIN_M`` beyond it, no echo near it. Out of the
    lasers' fields (their gaps, beyond their reach) a point is not known to be free."""
    return fields_now(state, points)[0]


def fields_now(state: RobotState, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`free_now`, and whether each point is inside a laser's field now (out of the fields,
    neither free nor taken is known)."""
    scan = state.obstacles
    if scan is None or not len(points):
        return np.zeros(len(points), dtype=bool), np.zeros(len(points), dtype=bool)
    ref = (scan.t, state.x, state.y, state.theta, np.asarray(scan.laser_ranges, dtype=np.float64))
    return MovingEchoes._fields_then(state, np.asarray(points, dtype=np.float64), ref)


def to_odom(state: RobotState, pts: np.ndarray) -> np.ndarray:
    """Base-frame points (N, 2) in the odometry frame."""
    c, s = math.cos(state.theta), math.sin(state.theta)
    return np.column_stack([state.x + c * pts[:, 0] - s * pts[:, 1], state.y + s * pts[:, 0] + c * pts[:, 1]])


def to_base(state: RobotState, pts: np.ndarray) -> np.ndarray:
    """Odometry-frame points (N, 2) in the base frame."""
    c, s = math.cos(state.theta), math.sin(state.theta)
    dx, dy = pts[:, 0] - state.x, pts[:, 1] - state.y
    return np.column_stack([c * dx + s * dy, -s * dx + c * dy])


class EchoSorter:
    """Sorts each scan's laser points: the target's, other people's, and the rest (walls, furniture).

    ``split(state, target, others)``: three masks over ``state.obstacles.laser_points``; ``target``
    and ``others`` are base-frame places of the people the camera sees (``target`` None when it
    is not seen). A point is a person's when it is near someone seen, when it moved (see
    :class:`MovingEchoes`), or, with ``walker`` (``safety.walker_echoes``, off by default: README),
    when it lies within ``WALKER_LEGS_M`` of a point that moved in the last ``WALKER_S``
    (odometry frame): someone walking beside the base, across the rays, leaves most of their
    echoes where their legs were a moment before ("still"), and a walker coming out of a blind
    gap was never seen free before (1028: closing on the base's side at 0.3 m/s, their four
    echoes still for 0.4 s, driven at as if a wall). Only points that moved are kept for that,
    not those taken for people through them, so a wall a walker passed is a person's for
    ``WALKER_S`` at most. Near the target wins; NaN points are in no mask.
    """

    def __init__(self, walker: bool = False) -> None:
        self._moving = MovingEchoes()
        self.walker = walker
        self._moved: deque[tuple[float, np.ndarray]] = deque()  # (scan time, odometry-frame points that moved)

    def moving(self, state: RobotState) -> np.ndarray:
        """Mask of ``state.obstacles.laser_points`` that moved (see :class:`MovingEchoes`; per scan, cached)."""
        return self._moving.moving(state)

    def split(
        self, state: RobotState, target: tuple[float, float] | None, others: list[tuple[float, float]]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        scan = state.obstacles
        if scan is None:
            empty = np.zeros(0, dtype=bool)
            return empty, empty, empty
        pts = scan.laser_points
        ok = np.all(np.isfinite(pts), axis=1)
        safe = np.where(ok[:, None], pts, 0.0)
        at_target = ok & near(safe, [target] if target is not None else [])
        moved = ok & ~at_target & self._moving.moving(state)
        beside = self._beside_walkers(state, safe, moved) if self.walker else np.zeros(len(pts), dtype=bool)
        person = ok & ~at_target & (moved | beside | near(safe, others))
        return at_target, person, ok & ~at_target & ~person

    def _beside_walkers(self, state: RobotState, pts: np.ndarray, moved: np.ndarray) -> np.ndarray:
        """Mask of ``pts`` within ``WALKER_LEGS_M`` of a point that moved in the last ``WALKER_S``
        (``moved``: this scan's; kept once per scan, odometry frame)."""
        scan = state.obstacles
        assert scan is not None
        if not self._moved or scan.t > self._moved[-1][0] + 1e-9:
            self._moved.append((scan.t, to_odom(state, pts[moved])))
        while self._moved and self._moved[0][0] < scan.t - WALKER_S - 1e-9:
            self._moved.popleft()
        return near(pts, to_base(state, np.concatenate([w for _t, w in self._moved])), WALKER_LEGS_M)


APPROACH_S = 6.0  # the helper's walk up to the base is looked for in this many seconds before the touch (1023: 3 s began after the helper had stopped)
STOOD_S = 0.4  # ... and where nothing has moved for this long (the helper stopped to touch; a walker did not)
LEGS_M = 0.4  # echoes this near the nearest one are the same person's legs
STAY_M = 0.2  # after the touch: an echo that does not move this near the helper's place is them, standing
STEP_M = 0.25  # ... else the moving echoes this near it (plus LEG_STEP_MPS per second) are them, walking off
LEG_STEP_MPS = 2.0


class HelperLegs:
    """Where the person who touched the head is, from the base's lasers (odometry frame).

    Whoever touched the head walked up to the base and stopped within reach; a bystander standing
    near it all along never moved (an echo of theirs that flickers, lost and seen again, is no walk:
    places with a still echo before the ``APPROACH_S`` window are not the helper's; 1001), and
    someone walking past did not stop. So, while the robot
    waits (base still), the echoes that moved (:class:`MovingEchoes`) within ``reach_m`` are kept
    for ``APPROACH_S``; at the touch, the helper is where one of them, at least ``STOOD_S`` old,
    is not free space now, inside the lasers' fields (an echo, or hidden behind someone nearer:
    1005, the helper behind a bystander) and nothing has moved since — of several such, the
    nearest the base: the hand reached the head, and a walker pausing at the end of its loop
    further off stopped too (1036) (``touched``). After it, their legs are followed scan
    by scan (``feed``): kept where they are while an echo there stays still (standing), else to
    the moving echoes near where they were (walking off), else where they were last (in a gap
    between the lasers' fields). ``place`` is None until the touch, and stays None when
    the lasers saw nobody walk up (the helper came along a gap, or the lasers are absent).
    """

    def __init__(self, reach_m: float) -> None:
        self.reach_m = reach_m
        self._moving = MovingEchoes()
        self._walked: deque[tuple[float, np.ndarray]] = deque()  # (t, odometry-frame moving points within reach)
        self._stood: deque[tuple[float, np.ndarray]] = deque()  # (t, still points within reach), back to APPROACH_S ago
        self._t: float | None = None
        self.place: np.ndarray | None = None

    def feed(self, state: RobotState) -> None:
        scan = state.obstacles
        if scan is None or scan.t == self._t:
            return
        dt = 0.0 if self._t is None else scan.t - self._t
        self._t = scan.t
        pts = scan.laser_points
        ok = np.all(np.isfinite(pts), axis=1)
        moved = self._moving.moving(state) & ok
        if self.place is None:
            within = ok & (np.hypot(np.where(ok, pts[:, 0], np.inf), np.where(ok, pts[:, 1], np.inf)) <= self.reach_m)
            near = moved & within
            if near.any():
                self._walked.append((scan.t, to_odom(state, pts[near])))
            while self._walked and self._walked[0][0] < scan.t - APPROACH_S:
                self._walked.popleft()
            self._stood.append((scan.t, to_odom(state, pts[within & ~moved])))
            while len(self._stood) > 1 and self._stood[1][0] <= scan.t - APPROACH_S:
                self._stood.popleft()  # the oldest kept is the last scan from before the walk-up window
            return
        odom = to_odom(state, np.where(ok[:, None], pts, 0.0))
        d = np.where(ok, np.hypot(odom[:, 0] - self.place[0], odom[:, 1] - self.place[1]), np.inf)
        if (~moved & (d <= STAY_M)).any():
            return  # standing where they touched (someone else walking past is not them)
        step = moved & (d <= STEP_M + LEG_STEP_MPS * dt)
        if step.any():
            self.place = self._legs(odom[step], odom[step][int(np.argmin(d[step]))])

    def touched(self, state: RobotState) -> np.ndarray | None:
        """The helper's place at the touch (see the class doc), or None; following starts."""
        scan = state.obstacles
        if scan is None:
            return None
        recent = [w for t, w in self._walked if scan.t - t < STOOD_S]
        moving_now = np.vstack(recent) if recent else np.zeros((0, 2))
        base = np.array([state.x, state.y])
        stood_before = self._stood[0][1] if self._stood else np.zeros((0, 2))
        best: tuple[float, np.ndarray, np.ndarray] | None = None  # (distance, nearest point, its scan's points)
        for t, walked in self._walked:
            if scan.t - t < STOOD_S:
                continue
            # still there: not free space now (an echo there, or hidden behind someone nearer),
            # and inside the lasers' fields now (out of them nothing is known: 1010, 1001, a
            # walker's step seen at a field's edge, out of it at the touch, was taken for the
            # helper). Someone who walked on left it free.
            free, seen = fields_now(state, to_base(state, walked))
            still = walked[~free & seen]
            if len(still) and len(stood_before):
                # someone stood there before the walk-up (1001: the helper walked past a bystander
                # 0.3 m off; the bystander's legs, hidden by the helper and seen again, had "moved")
                d_stood = np.hypot(still[:, None, 0] - stood_before[None, :, 0], still[:, None, 1] - stood_before[None, :, 1]).min(axis=1)
                still = still[d_stood > STAY_M]
            if len(still) and len(moving_now):
                d_moving = np.hypot(still[:, None, 0] - moving_now[None, :, 0], still[:, None, 1] - moving_now[None, :, 1]).min(axis=1)
                still = still[d_moving > LEGS_M]
            if len(still):
                d = np.hypot(*(still - base).T)
                k = int(np.argmin(d))
                if best is None or d[k] < best[0]:
                    best = (float(d[k]), still[k], still)
        if best is None:
            return None
        self.place = self._legs(best[2], best[1])
        return self.place

    @staticmethod
    def _legs(points: np.ndarray, nearest: np.ndarray) -> np.ndarray:
        legs = points[np.hypot(*(points - nearest).T) <= LEGS_M]
        return legs.mean(axis=0)


ARRIVED_S = 30.0  # the places echoes moved to are kept this long while something stays there
PRESSED_NEAR_M = 0.3  # an echo this near such a place is whoever walked there ...
ARRIVED_WITHIN_M = 1.0  # only places this near the base are kept (the base is not driven up to people: the safety layer)
SNAPSHOT_S = 0.5  # ... if its own point was free floor in one of the scans kept this often over ARRIVED_S


class Arrivals:
    """Who has walked up against the base and stands there, by the lasers (:meth:`pressed`).

    A person too close for the camera (its view starts about 0.6 m out at knee height) is an
    echo a hand's breadth from the base; so may a wall or a door jamb be, beside it. What tells
    them apart is that the person *came*: their echoes moved there (:class:`MovingEchoes`) and
    have stayed since, while nothing ever moves a wall. So the odometry-frame places of moving
    echoes are kept (``ARRIVED_S``) until the lasers see through them (they walked on), and an
    echo now within ``PRESSED_NEAR_M`` of one is whoever walked there, if its own point was free
    floor in one of the scans kept every ``SNAPSHOT_S``: a wall a walker passed near was never
    free (1030: a wall 0.35 m to the right, 0.3 m from where someone had walked, was given way to,
    toward the person circling the base on its left). 1015, 1045: the target, turned back,
    walked up to 0.5 m from the base's centre, unseen, and stood there while the robot searched
    by turning in place (in 1045 for 190 s).
    """

    def __init__(self) -> None:
        self._moving = MovingEchoes()
        self._places: deque[tuple[float, np.ndarray]] = deque()  # (t, odometry-frame points that moved)
        self._scans: deque[tuple[float, float, float, float, np.ndarray]] = deque()  # (t, x, y, theta, ranges)
        self._t: float | None = None

    def feed(self, state: RobotState) -> None:
        """Take each scan once (by its time)."""
        scan = state.obstacles
        if scan is None or scan.t == self._t:
            return
        self._t = scan.t
        moved = self._moving.moving(state)
        pts = scan.laser_points[moved]
        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= ARRIVED_WITHIN_M]
        if len(pts):
            self._places.append((scan.t, to_odom(state, pts)))
        while self._places and self._places[0][0] < scan.t - ARRIVED_S:
            self._places.popleft()
        if not self._scans or scan.t - self._scans[-1][0] >= SNAPSHOT_S:
            self._scans.append((scan.t, state.x, state.y, state.theta, np.asarray(scan.laser_ranges, dtype=np.float64)))
        while self._scans and self._scans[0][0] < scan.t - ARRIVED_S:
            self._scans.popleft()
        if self._places:
            pts = np.concatenate([p for _t, p in self._places])
            gone = free_now(state, to_base(state, pts))
            if gone.any():
                bounds = np.cumsum([0] + [len(p) for _t, p in self._places])
                self._places = deque((t, p[~gone[a:b]]) for (t, p), a, b in zip(self._places, bounds[:-1], bounds[1:]) if (~gone[a:b]).any())

    def pressed(self, state: RobotState, within_m: float) -> np.ndarray | None:
        """Base-frame echoes now within ``within_m`` of the base's centre that are someone who
        walked there, or None."""
        scan = state.obstacles
        if scan is None or not self._places:
            return None
        pts = scan.laser_points
        ok = np.all(np.isfinite(pts), axis=1)
        close = ok & (np.hypot(np.where(ok, pts[:, 0], np.inf), np.where(ok, pts[:, 1], np.inf)) <= within_m)
        if not close.any():
            return None
        places = to_base(state, np.concatenate([p for _t, p in self._places]))
        cand = pts[close]
        d = np.hypot(cand[:, None, 0] - places[None, :, 0], cand[:, None, 1] - places[None, :, 1]).min(axis=1)
        hit = cand[d <= PRESSED_NEAR_M]
        came = np.zeros(len(hit), dtype=bool)
        for ref in self._scans:
            if came.all():
                break
            came |= MovingEchoes._free_then(state, hit, ref)
        hit = hit[came]
        return hit if len(hit) else None


UNSEEN_S = 5.0  # a walker who went where no range sensor looks is looked out for this long ...
UNSEEN_FROM_M = 1.2  # ... if last seen moving this near the base's centre
WALK_MPS = 1.0  # ... anywhere they could have walked to since (a brisk indoor walk) unseen on the way
UNSEEN_NEAR_M = 1.2  # only such places this near the base's centre count (farther is no danger yet)
UNSEEN_CELL_M = 0.1
UNSEEN_WINDOW_M = 3.0  # each walker's possible places are kept on a grid this far either side of where they were seen


def unseen_now(state: RobotState, points: np.ndarray) -> np.ndarray:
    """Whether each base-frame point is out of every range sensor's view now: in no laser's field
    (their gaps front-left and front-right, and the rear) and not inside the back sonar's cone
    short of its echo (the sonar hears nothing nearer than what it reads)."""
    return ~fields_now(state, points)[1] & ~_back_sonar_free(state, points)


def _back_sonar_free(state: RobotState, points: np.ndarray) -> np.ndarray:
    """Whether each base-frame point is inside the back sonar's cone, ``FREE_MARGIN_M`` short of its echo."""
    scan = state.obstacles
    if scan is None or not len(points):
        return np.zeros(len(points), dtype=bool)
    ox, oy, _z, yaw = SONARS["Back"]
    lx, ly = points[:, 0] - ox, points[:, 1] - oy
    ang = np.abs((np.arctan2(ly, lx) - yaw + np.pi) % (2 * np.pi) - np.pi)
    reach = scan.sonar_back if np.isfinite(scan.sonar_back) else SONAR_RANGE_M[1]
    return (ang <= SONAR_CONE / 2) & (np.hypot(lx, ly) < reach - FREE_MARGIN_M)


@dataclass
class _Walker:
    """One walker's possible places: a grid (odometry frame, ``UNSEEN_CELL_M`` cells, corner at
    ``origin``) grown at ``WALK_MPS`` and cleared wherever the sensors see free floor."""

    seen_t: float
    origin: np.ndarray
    cells: np.ndarray  # bool (n, n)
    grown_t: float
    budget: float = 0.0  # metres of walking not yet grown into a ring of cells

    def at(self, ij: np.ndarray) -> np.ndarray:
        """Odometry-frame centres of the cells ``ij`` (..., 2)."""
        return self.origin + (ij + 0.5) * UNSEEN_CELL_M

    def centres(self, mask: np.ndarray) -> np.ndarray:
        return self.at(np.argwhere(mask))


class UnseenWalkers:
    """Where someone who walked out of the range sensors' view may be now (base frame).

    Pepper's three lasers leave 30 deg gaps front-left and front-right and the rear to the one back
    sonar, and the camera sees 56 deg: a walker who steps into a gap beside the base is sensed by
    nothing. Their echoes vanish, and an echo remembered where it was last seen says nothing of
    where they went (1011: a walker wandered 4 s in the front-right gap, 0.4-1.2 m off, while the
    base drove on at 0.5 m/s, 18 ticks inside the minimum distance). So for each walker last seen
    moving within ``UNSEEN_FROM_M``, for ``UNSEEN_S``, the places they could have walked to
    (``WALK_MPS``) without crossing floor the sensors see free are kept (odometry frame): from a
    gap beside the base they cannot be in the other gap without having crossed a laser's field.
    Those of them near the base (``UNSEEN_NEAR_M``) that no sensor sees now may be them. Their
    moving echoes seen again, or the camera seeing someone they could be, end that.

    ``update(state, moving, seen)``: ``moving`` the base-frame echoes that may be people (moved,
    or near someone the camera sees; not the target's), ``seen`` the base-frame places of the
    people the camera sees; returns the base-frame places that may be a walker now.
    """

    def __init__(self) -> None:
        self._walkers: list[_Walker] = []
        self._scan_t: float | None = None

    @staticmethod
    def _start(t: float, xy: np.ndarray) -> _Walker:
        n = int(round(2 * UNSEEN_WINDOW_M / UNSEEN_CELL_M))
        w = _Walker(t, xy - UNSEEN_WINDOW_M, np.zeros((n, n), dtype=bool), t)
        centres = w.at(np.indices((n, n)).transpose(1, 2, 0))
        w.cells = np.hypot(centres[..., 0] - xy[0], centres[..., 1] - xy[1]) <= LEGS_M / 2
        return w

    def _could_be(self, w: _Walker, xy: np.ndarray) -> bool:
        """Whether someone at odometry-frame ``xy`` could be walker ``w`` (within a leg's reach of
        a place they may be)."""
        pts = w.centres(w.cells)
        return bool(len(pts)) and float(np.hypot(pts[:, 0] - xy[0], pts[:, 1] - xy[1]).min()) < LEGS_M

    def update(self, state: RobotState, moving: np.ndarray, seen: list[tuple[float, float]]) -> np.ndarray:
        scan = state.obstacles
        if scan is None:
            return np.zeros((0, 2))
        if self._scan_t is None or scan.t > self._scan_t + 1e-9:
            self._scan_t = scan.t
            people: list[list[np.ndarray]] = []  # this scan's moving echoes (odometry frame), grouped into legs
            for p in to_odom(state, moving):
                for g in people:
                    if float(np.hypot(*(g[0] - p))) < LEGS_M:
                        g.append(p)
                        break
                else:
                    people.append([p])
            now = [np.mean(g, axis=0) for g in people]
            cams = list(to_odom(state, np.asarray(seen, dtype=np.float64).reshape(-1, 2)))
            self._walkers = [w for w in self._walkers  # seen again (by a laser or the camera): where they are is known
                             if scan.t - w.seen_t <= UNSEEN_S and not any(self._could_be(w, s) for s in now + cams)]
            self._walkers += [self._start(scan.t, s) for s in now if math.hypot(*to_base(state, s[None])[0]) < UNSEEN_FROM_M]
        out = []
        for w in self._walkers:
            if w.seen_t >= scan.t - 1e-9:  # seen in this scan: their own echoes stand
                continue
            grew = False
            if state.t > w.grown_t:  # they walked on: grow by whole cells, one ring at a time
                w.budget += WALK_MPS * (state.t - w.grown_t)
                w.grown_t = state.t
                while w.budget >= UNSEEN_CELL_M:
                    w.budget -= UNSEEN_CELL_M
                    grown = w.cells.copy()
                    grown[1:, :] |= w.cells[:-1, :]
                    grown[:-1, :] |= w.cells[1:, :]
                    grown[:, 1:] |= w.cells[:, :-1]
                    grown[:, :-1] |= w.cells[:, 1:]
                    w.cells = grown
                    self._clear(state, w)  # each ring: nobody walks through floor a laser sees free
                    grew = True
            if not grew:
                self._clear(state, w)
            pts = to_base(state, w.centres(w.cells))
            r = np.hypot(pts[:, 0], pts[:, 1])
            pts = pts[r <= UNSEEN_NEAR_M]
            if len(pts):
                out.append(pts[unseen_now(state, pts)])
        self._walkers = [w for w in self._walkers if w.cells.any()]
        return np.concatenate(out) if out else np.zeros((0, 2))

    @staticmethod
    def _clear(state: RobotState, w: _Walker) -> None:
        """Take away the places the sensors see free now, and those under the base."""
        ij = np.argwhere(w.cells)
        if not len(ij):
            return
        base = to_base(state, w.at(ij))
        gone = free_now(state, base) | _back_sonar_free(state, base) | (np.hypot(base[:, 0], base[:, 1]) < BASE_RADIUS)
        w.cells[ij[gone, 0], ij[gone, 1]] = False
