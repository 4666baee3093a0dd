"""The safety layer between every controller and the robot.

Whatever a controller asks for, the command that reaches the robot

* never moves the base on non-finite numbers (NaN/inf become zero velocity, head held),
* never moves the base when perception is older than ``safety.max_perception_age_s``,
* never approaches the target faster than the robot could brake before ``distances.min_m``,
* moves toward or past a person closer than ``safety.slow_zone_m`` at ``safety.slow_speed`` at
  most; backing away is never slowed (that is how the robot gives way); for the minimum distance
  (not the slow zone: a remembered place is uncertain), people seen standing count for
  ``PEOPLE_MEMORY_S`` after the camera last saw them, where it saw them, and up to
  ``STANDING_MEMORY_S`` while the lasers do not see through that place (the camera sees 56 deg of
  the circle: a bystander the base drives past is beside it, out of view),
* never drives into walls or furniture (``obstacle``): for every point the base's lasers, sonars
  and bumpers report (``RobotState.obstacles``), the speed closing on it is limited so the base,
  a disc of ``BASE_RADIUS``, can still stop short of it by ``safety.obstacle_clearance_m`` (for
  points dead ahead; less for points off to the side, down to ``SIDE_CLEARANCE_M`` abeam, so
  doorways stay passable), braking at ``limits.max_acc`` after ``safety.obstacle_latency_s``.
  Only the closing components are taken away, so a command into a wall slides along it.
  Floor near the base that no laser ray crossed lately and that lies beside a wall's echo counts
  as wall (:mod:`follower.perception.free_space`: a jamb's far corner no ray ever hits); so does
  such floor on the straight continuation of a wall a laser saw run into it, up to
  ``safety.wall_continuation_m`` and not where a sonar reads free, but only to be kept
  ``SIDE_CLEARANCE_M`` off, not touched: a guess of where a wall ends, which is as often a box's
  corner passed 0.3 m off as a jamb's end in the base's way.
  Backends without range sensors (``obstacles`` None) are not limited by this rule.
* treats an echo that may be a person as one (the minimum distance, not the walls' clearance):
  a laser point near someone the camera sees, or one that moved
  (:mod:`follower.perception.echoes`), and a back-sonar echo that no laser point, now or
  remembered, explains (only the sonar looks back: a walker coming up behind the base is an echo
  and nothing else), and a small thing remembered behind the base, apart from the walls (no
  camera ever looks back, and the lasers leave the rear blind: a bystander standing there, seen
  by a side laser in passing, is remembered as a wall); for a command that asks it
  (``small_as_people``: GiveWay's, moving the base blind beside someone) a small thing on any
  side of the base. The target's own legs are the target's rule's.
* with ``safety.unseen_walkers`` (off by default: measured on the generated suite, README), keeps
  the minimum distance from wherever a walker who went out of every range sensor's view could
  be (``unseen_walker``; :class:`~follower.perception.echoes.UnseenWalkers`): someone who steps
  into a gap between the lasers is sensed by nothing, and forgotten echoes let the base drive on
  at them.

Each rule that fires is reported by name so the tree's view and the recorder can show it.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from follower.config import DistanceConfig, LimitsConfig, SafetyConfig
from follower.geometry import BASE_RADIUS
from follower.perception.echoes import EchoSorter, UnseenWalkers, free_now, near, to_base, to_odom
from follower.perception.free_space import FreeSpace
from follower.types import (
    BUMPERS,
    LASERS,
    SONAR_CONE,
    SONARS,
    Command,
    ObstacleScan,
    RobotState,
    TargetPose,
    laser_segment_angles,
)

MARGIN_M = 0.05
LASER_RAYS_HALF_SPAN = float(np.abs(laser_segment_angles()).max())  # a laser's outermost rays, either side of its axis
MEMORY_S = 8.0  # laser points are remembered this long (odometry frame) for the sensors' blind gaps (3 s forgot a jamb while the base waited)
MEMORY_RANGE_M = 1.5  # ... and only this close to the base
WALL_MEMORY_S, WALL_MEMORY_RANGE_M = 10.0, 2.5  # what explains an echo behind the base (see SafetyFilter._remembered)
PEOPLE_MEMORY_S = 2.0  # other people's last places are kept this long after the camera lost them
STANDING_MEMORY_S = 20.0  # ... and one seen standing up to this long, while the lasers do not see through their place
ECHO_MEMORY_S = 1.0  # echoes that may be people are kept this long (the lasers' blind gaps, a sonar that flickers on legs)
ECHO_MARGIN_M = 0.15  # ... and given this much more room: they may be walking toward the base
SAME_PERSON_M = 0.5  # a remembered place this near someone seen now (or the target) is theirs
STILL_S, STILL_M = 0.5, 0.15  # only a person standing (within STILL_M for STILL_S) is remembered
SIDE_CLEARANCE_M = 0.03  # the gap kept to an obstacle abeam of the motion (see obstacle_clearances)
BEHIND_M = 1.0  # a remembered thing behind the base, this near, ...
THING_M = 0.6  # ... no wider than this and ...
APART_M = 0.15  # ... this far from every other point remembered, may be someone standing there
BESIDE_TARGET_S, BESIDE_TARGET_M = 0.6, 0.05  # a still echo at the target is remembered once seen this much later this near
_BUMPER_SECTORS = {"FrontLeft": (0.0, np.pi / 2), "FrontRight": (-np.pi / 2, 0.0), "Back": (np.pi / 2, 3 * np.pi / 2)}


def obstacle_points(scan: ObstacleScan) -> np.ndarray:
    """Base-frame points (N, 2) the base must not run into: laser hits, each sonar's range as an
    arc over its cone (a sonar does not say where in the cone), and a pressed bumper as points on
    the base's rim across its sector.

    A sonar echo that a laser hit inside the same cone explains (a laser point no farther than the
    echo + 10 cm) adds nothing: the lasers place that obstacle exactly, and the echo spread over
    the 60-degree cone put a wall seen obliquely dead ahead and stopped the base in front of open
    doorways (scenario 3, proportional controller: in range 0.61 against 1.00). An echo nothing
    else explains (glass, a thin table leg, the lasers' blind gaps) still blocks its whole cone."""
    lasers = scan.laser_points[np.all(np.isfinite(scan.laser_points), axis=1)]
    pts = [lasers]
    for (ox, oy, _z, yaw), r in zip(SONARS.values(), (scan.sonar_front, scan.sonar_back)):
        if not np.isfinite(r):
            continue
        rel = lasers - np.array([ox, oy])
        ang = np.abs(np.angle(np.exp(1j * (np.arctan2(rel[:, 1], rel[:, 0]) - yaw)))) if len(rel) else np.zeros(0)
        if np.any((ang <= SONAR_CONE / 2) & (np.hypot(rel[:, 0], rel[:, 1]) <= r + 0.1)):
            continue
        a = yaw + np.linspace(-SONAR_CONE / 2, SONAR_CONE / 2, 7)
        pts.append(np.stack([ox + r * np.cos(a), oy + r * np.sin(a)], axis=1))
    for name, pressed in zip(BUMPERS, scan.bumpers):
        if pressed:
            lo, hi = _BUMPER_SECTORS[name]
            a = np.linspace(lo, hi, 7)
            pts.append(BASE_RADIUS * np.stack([np.cos(a), np.sin(a)], axis=1))
    return np.concatenate(pts, axis=0) if pts else np.zeros((0, 2))


@dataclass(frozen=True)
class SafetyResult:
    command: Command
    rules: tuple[str, ...] = ()


class SafetyFilter:
    def __init__(self, cfg: SafetyConfig, distances: DistanceConfig, limits: LimitsConfig) -> None:
        self.cfg = cfg
        self.distances = distances
        self.limits = limits
        # laser points of the last WALL_MEMORY_S in the odometry frame: (scan time, (N, 2) points)
        self._memory: list[tuple[float, np.ndarray]] = []
        # other people's places (odometry frame) of the last PEOPLE_MEMORY_S: (time, x, y, standing)
        self._people: list[tuple[float, float, float, bool]] = []
        self._standing: list[tuple[float, float, float]] = []  # (last seen, x, y): people seen standing, odometry frame
        self._echoes = EchoSorter(walker=cfg.walker_echoes)
        self._echo_memory: list[tuple[float, np.ndarray]] = []  # (time, (N, 2) odometry-frame points)
        self._free = FreeSpace(cfg.wall_continuation_m)  # where the lasers saw free floor: the unseen floor beside walls counts as wall
        self._beside_target: list[tuple[float, np.ndarray]] = []  # (scan time, odometry-frame still echoes at the target)
        self._unseen = UnseenWalkers() if cfg.unseen_walkers else None

    def _remembered_people(
        self, state: RobotState, others: list[tuple[float, float]], target: TargetPose | None
    ) -> list[tuple[float, float]]:
        """Base-frame places of people seen standing and not seen now: the camera sees 56 deg of
        the circle, so someone the base drives past leaves its view long before they leave the
        base's side (a standing bystander in a corridor, passed at 0.45 m). A place is kept for
        ``PEOPLE_MEMORY_S``, and up to ``STANDING_MEMORY_S`` while the lasers do not see through
        it (1007, 1027, 1028: driven within the minimum distance of a bystander the camera had
        seen standing 2 to 6 s before; without lasers nothing says they are still there). A
        walker is not remembered: their old place says nothing of where they are."""
        c, s_ = np.cos(state.theta), np.sin(state.theta)

        def to_odom(x: float, y: float) -> tuple[float, float]:
            return state.x + c * x - s_ * y, state.y + s_ * x + c * y

        now_odom = [to_odom(x, y) for x, y in others]
        self._people = [p for p in self._people if state.t - PEOPLE_MEMORY_S <= p[0] <= state.t + 1e-9]
        # standing: seen within STILL_M of here STILL_S or more ago (a walker's old place is no
        # guide to where they are now, and sliding away from it can slide into them)
        self._people += [(state.t, x, y, any(state.t - t0 >= STILL_S and np.hypot(x - x0, y - y0) < STILL_M
                                             for t0, x0, y0, _ in self._people)) for x, y in now_odom]
        for t, x, y, still in self._people:  # one place per person seen standing, the newest
            if still:
                self._standing = [p for p in self._standing if np.hypot(x - p[1], y - p[2]) >= SAME_PERSON_M or p[0] > t]
                if not any(np.hypot(x - p[1], y - p[2]) < SAME_PERSON_M for p in self._standing):
                    self._standing.append((t, x, y))
        self._standing = [p for p in self._standing if state.t - STANDING_MEMORY_S <= p[0] <= state.t + 1e-9]
        taken = list(now_odom)
        if target is not None and target.valid and np.isfinite(target.x) and np.isfinite(target.y):
            taken.append(to_odom(target.x, target.y))
        places = np.array([(c * (x - state.x) + s_ * (y - state.y), -s_ * (x - state.x) + c * (y - state.y))
                           for _t, x, y in self._standing]).reshape(-1, 2)
        gone = free_now(state, places)  # the lasers see through where they stood: they walked on
        out: list[tuple[float, float]] = []
        kept = []
        for (t, x, y), (bx, by), free in zip(self._standing, places, gone):
            if (free or state.obstacles is None) and state.t - t > PEOPLE_MEMORY_S:
                continue
            kept.append((t, x, y))
            if not any(np.hypot(x - a, y - b) < SAME_PERSON_M for a, b in taken):
                out.append((float(bx), float(by)))
        self._standing = kept
        return out

    def _remembered(self, state: RobotState, scan: ObstacleScan, still: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(gaps, walls, behind)``, base frame. ``gaps``: points seen by the lasers in the last
        ``MEMORY_S`` that are now in a gap between their fields of view (Pepper's lasers leave 30
        deg gaps front-left and front-right, and only the sonar looks back): a door jamb that slid
        out of the front laser's view as the base drove past is still there. ``walls``: all points
        of the last ``WALL_MEMORY_S`` within ``WALL_MEMORY_RANGE_M``, which tell a wall behind the
        base from someone there (a robot that waited a while still knows the corridor's walls).
        ``behind``: those of ``walls`` out of every laser's view now, behind the base and within
        ``BEHIND_M`` (see :meth:`_small_things`).
        Only the points ``still`` are remembered (not people's: their old places say nothing of
        where they are), and a remembered point the lasers now see through is forgotten."""
        fresh = not self._memory or scan.t > self._memory[-1][0] + 1e-9
        if fresh:
            pts = scan.laser_points[still]
            pts = pts[np.hypot(pts[:, 0], pts[:, 1]) < WALL_MEMORY_RANGE_M]
            world = to_odom(state, pts)
            self._memory.append((scan.t, world))
        self._memory = [(t, w) for t, w in self._memory if scan.t - WALL_MEMORY_S <= t <= scan.t + 1e-9]
        if not self._memory:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2))
        world = np.concatenate([w for _t, w in self._memory], axis=0)
        base = to_base(state, world)
        # what the lasers now see through is gone (someone who stood there walked on); once per
        # new scan: the same scan again sees through nothing new
        keep = ~free_now(state, base) if fresh else np.ones(len(base), dtype=bool)
        if not keep.all():
            bounds = np.cumsum([0] + [len(w) for _t, w in self._memory])
            self._memory = [(t, w[keep[a:b]]) for (t, w), a, b in zip(self._memory, bounds[:-1], bounds[1:])]
            world, base = world[keep], base[keep]
        recent = np.concatenate([np.full(len(w), t >= scan.t - MEMORY_S) for t, w in self._memory])
        r = np.hypot(base[:, 0], base[:, 1])
        seen = np.zeros(len(base), dtype=bool)
        for ox, oy, _z, yaw in LASERS.values():  # inside a laser's view now: its current reading stands
            # seen from the laser itself, not the base's centre: a door jamb 0.26 m from the centre
            # at -71 deg is at -41 deg from the right laser (mounted 0.13 m off the centre), in the
            # front-right gap (generated layout 1033: forgotten there, touched, 388 contact steps)
            ang = np.arctan2(base[:, 1] - oy, base[:, 0] - ox)
            seen |= np.abs((ang - yaw + np.pi) % (2 * np.pi) - np.pi) <= LASER_RAYS_HALF_SPAN
        behind = ~seen & (base[:, 0] < 0.0) & (r < BEHIND_M)
        return base[recent & ~seen & (r < MEMORY_RANGE_M)], base[r < WALL_MEMORY_RANGE_M], base[behind]

    def _held_beside_target(self, state: RobotState, scan: ObstacleScan, beside: np.ndarray) -> np.ndarray:
        """Those of the still echoes at the target (mask ``beside``) that a scan at least
        ``BESIDE_TARGET_S`` older saw there too (within ``BESIDE_TARGET_M``): a door jamb it walks
        past stays, its own leg misjudged still for one scan does not. 1030: a leg taken for
        still while the base turned at 1 rad/s was remembered in a gap of the lasers, 0.4 m ahead
        of the base, and held it 50 s in an empty corridor with the target walking away."""
        world = to_odom(state, scan.laser_points[beside])
        if not self._beside_target or scan.t > self._beside_target[-1][0] + 1e-9:
            self._beside_target.append((scan.t, world))
        self._beside_target = [(t, w) for t, w in self._beside_target if scan.t - MEMORY_S <= t <= scan.t + 1e-9]
        old = [w for t, w in self._beside_target if t <= scan.t - BESIDE_TARGET_S]
        out = np.zeros(len(beside), dtype=bool)
        if old and len(world):
            held = cKDTree(np.concatenate(old)).query(world, distance_upper_bound=BESIDE_TARGET_M)[0] < BESIDE_TARGET_M
            out[np.flatnonzero(beside)[held]] = True
        return out

    def _remembered_echoes(self, state: RobotState, now: np.ndarray, target: tuple[float, float] | None) -> np.ndarray:
        """``now`` (base frame) and the echoes of the last ``ECHO_MEMORY_S`` that may be people,
        back in the base frame; none near the target (its legs are its own rule's)."""
        world = to_odom(state, now)
        fresh = not self._echo_memory or state.t > self._echo_memory[-1][0] + 1e-9
        if fresh:
            self._echo_memory.append((state.t, world))
        self._echo_memory = [(t, w) for t, w in self._echo_memory if state.t - ECHO_MEMORY_S <= t <= state.t + 1e-9]
        base = to_base(state, np.concatenate([w for _t, w in self._echo_memory] + ([] if fresh else [world]), axis=0))
        if target is not None:
            base = base[~near(base, [target])]
        return base

    @staticmethod
    def _unexplained_back_sonar(scan: ObstacleScan, walls: np.ndarray) -> np.ndarray:
        """The back sonar's echo as points over its cone, unless a wall point (a laser's, now or
        remembered) in the cone explains it; none otherwise."""
        ox, oy, _z, yaw = SONARS["Back"]
        r = scan.sonar_back
        if not np.isfinite(r):
            return np.zeros((0, 2))
        if len(walls):
            rel = walls - np.array([ox, oy])
            ang = np.abs((np.arctan2(rel[:, 1], rel[:, 0]) - yaw + np.pi) % (2 * np.pi) - np.pi)
            if np.any((ang <= SONAR_CONE / 2) & (np.hypot(rel[:, 0], rel[:, 1]) <= r + 0.1)):
                return np.zeros((0, 2))
        a = yaw + np.linspace(-SONAR_CONE / 2, SONAR_CONE / 2, 7)
        return np.stack([ox + r * np.cos(a), oy + r * np.sin(a)], axis=1)

    @staticmethod
    def _small_things(near: np.ndarray, walls: np.ndarray) -> np.ndarray:
        """Those of the remembered points ``near`` that belong to a thing no wider than
        ``THING_M``, nothing else remembered within ``APART_M`` of it: maybe a person. Behind the
        base (out of every laser's view now, within ``BEHIND_M``), always: 1012, a bystander at
        -130 deg, never seen by the camera, backed into at 0.4 m/s as a wall. On every side,
        within ``BEHIND_M``, for GiveWay: 1012 again, making way for the target pressed against
        the base's right, the base moved on past a bystander standing 0.48 m off its left, out
        of the camera's view (21 ticks closing on them). A wall, a corridor's side, is long.
        Taken from the whole wall memory (``WALL_MEMORY_S``), not the gaps' ``MEMORY_S``: the
        1012 bystander behind had last been seen by a laser more than 8 s before."""
        if not len(near) or not len(walls):
            return np.zeros((0, 2))
        cells = np.unique(np.round(np.concatenate([walls, near]) / 0.05).astype(np.int64), axis=0) * 0.05
        tree = cKDTree(cells)
        pairs = tree.query_pairs(APART_M, output_type="ndarray")
        n = len(cells)
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else coo_matrix((n, n))
        _k, label = connected_components(graph, directed=False)
        lo = np.full((label.max() + 1, 2), np.inf)
        hi = np.full((label.max() + 1, 2), -np.inf)
        np.minimum.at(lo, label, cells)
        np.maximum.at(hi, label, cells)
        small = np.hypot(*(hi - lo).T) <= THING_M
        at = tree.query(near)[1]
        return near[small[label[at]]]

    def obstacle_speed(self, free: float) -> float:
        """Fastest speed from which the base stops within ``free`` metres: v*latency + v^2/(2a)."""
        if free <= 0.0:
            return 0.0
        if not np.isfinite(free):
            return float("inf")
        a, tau = self.limits.max_acc, self.cfg.obstacle_latency_s
        return float(a * (-tau + np.sqrt(tau * tau + 2.0 * free / a)))

    def obstacle_clearances(self, points: np.ndarray, u: np.ndarray, guessed: np.ndarray | None = None) -> np.ndarray:
        """The gap each point must keep from the base when moving along unit ``u``: the full
        ``safety.obstacle_clearance_m`` dead ahead, shrinking to ``SIDE_CLEARANCE_M`` abeam (a
        0.8 m doorway leaves a 0.5 m base 0.15 m a side only when it is perfectly centred);
        ``SIDE_CLEARANCE_M`` on every side for the points ``guessed`` (mask)."""
        r = np.maximum(np.hypot(points[:, 0], points[:, 1]), 1e-9)
        cos_phi = np.clip((points @ u) / r, 0.0, 1.0)
        c = self.cfg.obstacle_clearance_m
        out = np.minimum(c, SIDE_CLEARANCE_M) + max(c - SIDE_CLEARANCE_M, 0.0) * cos_phi
        return out if guessed is None else np.where(guessed, min(c, SIDE_CLEARANCE_M), out)

    def _obstacle_limit(self, v: np.ndarray, points: np.ndarray, slide: bool, guessed: np.ndarray | None = None) -> np.ndarray:
        """``v`` limited by the obstacle rule: the speed closing on each point is at most what
        lets the base stop its clearance short of it. ``slide``: take away the offending
        components (the base slides along a wall); then, or else, scale the whole command down
        (which keeps every other rule's limit, as they are all upper bounds on a closing speed).
        ``guessed``: the points kept only ``SIDE_CLEARANCE_M`` off (see :meth:`obstacle_clearances`)."""
        speed = float(np.hypot(*v))
        if speed < 1e-6 or not len(points):
            return v
        r = np.maximum(np.hypot(points[:, 0], points[:, 1]), 1e-9)
        pu = points / r[:, None]
        room = r - BASE_RADIUS - self.obstacle_clearances(points, v / speed, guessed)
        a, tau = self.limits.max_acc, self.cfg.obstacle_latency_s
        limit = np.where(room > 0.0, a * (-tau + np.sqrt(tau * tau + 2.0 * np.maximum(room, 0.0) / a)), 0.0)
        out = v.copy()
        if slide:
            for _ in range(6):
                excess = pu @ out - limit
                i = int(np.argmax(excess))
                if excess[i] <= 1e-9:
                    break
                out = out - excess[i] * pu[i]
        closing = pu @ out
        over = closing > limit + 1e-9
        if over.any():
            out = out * float(max(0.0, np.min(limit[over] / closing[over])))
        if np.hypot(*(out - v)) < 1e-9:
            return v
        return out

    def _slowed_for(self, v: np.ndarray, places: np.ndarray, margin: float) -> np.ndarray:
        """``v`` scaled down so that the speed closing on each base-frame place (someone who may be
        there) lets the base stop before the minimum distance, ``margin`` nearer; ``v`` itself
        when no place limits it."""
        if not len(places):
            return v
        r = np.maximum(np.hypot(places[:, 0], places[:, 1]), 1e-9)
        closing = (places / r[:, None]) @ v
        limit = np.array([self.allowed_approach_speed(float(g) - margin) for g in r])
        over = closing > limit + 1e-9
        if not over.any():
            return v
        return v * float(max(0.0, np.min(limit[over] / closing[over])))

    def allowed_approach_speed(self, gap: float) -> float:
        """Fastest approach from which the base can still stop before the minimum distance."""
        room = gap - self.distances.min_m - MARGIN_M
        if room <= 0.0:
            return 0.0
        return float(min(np.sqrt(2.0 * self.limits.max_acc * room), 2.0 * room))

    def filter(
        self,
        cmd: Command,
        state: RobotState,
        target: TargetPose | None,
        perception_age_s: float,
        others: list[tuple[float, float]] | None = None,
        small_as_people: bool = False,
    ) -> SafetyResult:
        """Return the safe version of ``cmd``; ``others`` are other people's (x, y) in the base
        frame. ``small_as_people``: a small thing remembered on any side of the base, not only
        behind it, may be someone (:meth:`_small_things`). For GiveWay, which moves the base
        blind beside people; not for driving through doorways: a jamb whose wall runs on into a
        laser's blind gap is small to the lasers too (it stopped a base 0.6 m short of a 0.9 m
        doorway)."""
        if not self.cfg.enabled:
            return SafetyResult(cmd)
        rules: list[str] = []
        a = cmd.as_array()
        if not np.all(np.isfinite(a)):
            return SafetyResult(Command(0.0, 0.0, 0.0, state.head_yaw, state.head_pitch), ("non_finite",))
        if not np.isfinite(perception_age_s) or perception_age_s > self.cfg.max_perception_age_s:
            return SafetyResult(Command(0.0, 0.0, 0.0, cmd.head_yaw, cmd.head_pitch), ("stale_perception",))
        # within the base's limits first: the robot would clip axis by axis, turning the command
        v = np.clip(a[:2], [-self.limits.max_vx, -self.limits.max_vy], [self.limits.max_vx, self.limits.max_vy])
        scan = state.obstacles
        others = list(others or [])
        seen_target = target is not None and target.valid and bool(np.isfinite(target.x) and np.isfinite(target.y))
        echoes: np.ndarray = np.zeros((0, 2))  # echoes that may be people (base frame)
        unseen: np.ndarray = np.zeros((0, 2))  # where a walker no sensor sees now may be (base frame)
        points = np.zeros((0, 2))
        guessed: np.ndarray | None = None  # which of points are a wall's guessed continuation
        if scan is not None:
            at_target, person, still = self._echoes.split(state, (target.x, target.y) if seen_target else None, others)
            # a static echo near the target is remembered too: a door jamb it walks past is in the
            # lasers' view only while the target is near it (generated layout 1046: the jamb, never
            # remembered, was touched in the gap; 3252 contact steps); its legs while it stands
            # are cleared from the memory once a ray passes through their place
            remembered, walls, behind = self._remembered(state, scan, still | self._held_beside_target(state, scan, at_target & ~self._echoes.moving(state)))
            self._free.update(state)
            continued = self._free.continued(state)
            points = np.concatenate([obstacle_points(scan), remembered, self._free.unseen_near(state, walls), continued])
            guessed = np.arange(len(points)) >= len(points) - len(continued)
            maybe_people = behind  # ... and, for GiveWay, everything near (both out of the wall memory: grouped once)
            if small_as_people:
                maybe_people = np.concatenate([behind, walls[np.hypot(walls[:, 0], walls[:, 1]) < BEHIND_M]])
            echoes = np.concatenate([scan.laser_points[person], self._unexplained_back_sonar(scan, np.concatenate([scan.laser_points[still], walls])),
                                     self._small_things(maybe_people, walls)])
            echoes = self._remembered_echoes(state, echoes, (target.x, target.y) if seen_target else None)
            if self._unseen is not None:
                unseen = self._unseen.update(state, scan.laser_points[person], others + ([(target.x, target.y)] if seen_target else []))
        limited = self._obstacle_limit(v, points, slide=True, guessed=guessed)
        obstacle = limited is not v
        v = limited
        people: list[tuple[float, float, float, bool]] = []  # (ux, uy, gap, seen now)
        if seen_target:
            people.append((target.x, target.y, target.distance, True))
        for x, y, seen in [(x, y, True) for x, y in others] + [(x, y, False) for x, y in self._remembered_people(state, others, target)]:
            r = float(np.hypot(x, y))  # (x, y) is the measured front surface, like the target's
            if r > 1e-6:
                people.append((x, y, r, seen))
        nearest = float("inf")
        nearest_u: np.ndarray | None = None
        for x, y, gap, seen in people:
            r = float(np.hypot(x, y))
            if r < 1e-6:
                continue
            u = np.array([x, y]) / r
            if gap < nearest and seen:  # a remembered place is too uncertain to slow down for
                nearest, nearest_u = gap, u
            toward = float(v @ u)
            limit = self.allowed_approach_speed(gap)
            if toward > limit:
                v -= (toward - limit) * u
                rules.append("min_distance")
        if nearest < self.cfg.slow_zone_m and nearest_u is not None:
            # near someone: cap motion toward them and sideways, never the retreat away from them
            along = float(v @ nearest_u)
            side = v - along * nearest_u
            capped = False
            if along > self.cfg.slow_speed:
                along, capped = self.cfg.slow_speed, True
            side_speed = float(np.hypot(*side))
            if side_speed > self.cfg.slow_speed:
                side *= self.cfg.slow_speed / side_speed
                capped = True
            if capped:
                v = along * nearest_u + side
                rules.append("slow_zone")
        # an echo that may be a person: slowed, not slid round (nobody knows its shape); a place an
        # unseen walker may be, likewise, with no margin (those places already allow for their walking)
        for places, margin, rule in ((echoes, ECHO_MARGIN_M, "min_distance"), (unseen, 0.0, "unseen_walker")):
            slowed = self._slowed_for(v, places, margin)
            if slowed is not v:
                v = slowed
                rules.append(rule)
        # the person rules may have turned the command: it still must not run into anything
        v = np.clip(v, [-self.limits.max_vx, -self.limits.max_vy], [self.limits.max_vx, self.limits.max_vy])
        limited = self._obstacle_limit(v, points, slide=False, guessed=guessed)
        if obstacle or limited is not v:
            v = limited
            rules.append("obstacle")
        return SafetyResult(Command(float(v[0]), float(v[1]), cmd.vtheta, cmd.head_yaw, cmd.head_pitch), tuple(dict.fromkeys(rules)))


class Watchdog:
    """Stops the base if the tree stops ticking (a hung model, a stalled loop) on a real robot.

    ``kick()`` on every tick; a daemon thread calls ``stop()`` once when no kick came for
    ``timeout_s`` of wall-clock time, and again after every further silence.
    """

    def __init__(self, stop, timeout_s: float) -> None:
        self._stop_fn = stop
        self.timeout_s = timeout_s
        self._time = time.monotonic
        self._last = self._time()
        self._fired = False
        self.fired_count = 0
        self._halt = threading.Event()
        self._thread = threading.Thread(target=self._watch, name="follower-watchdog", daemon=True)

    def start(self) -> Watchdog:
        self._last = self._time()
        self._thread.start()
        return self

    def kick(self) -> None:
        self._last = self._time()
        self._fired = False

    def _watch(self) -> None:
        while not self._halt.wait(self.timeout_s / 4):
            if not self._fired and self._time() - self._last > self.timeout_s:
                self._fired = True
                self.fired_count += 1
                try:
                    self._stop_fn()
                except Exception:  # the robot may be gone; nothing more to do here
                    pass

    def close(self) -> None:
        self._halt.set()
        if self._thread.is_alive():
            self._thread.join(timeout=1.0)
