"""Recovery leaves: NoteSighting (in Follow), GoToLastSeen or LookWhereLastSeen, RotateSearch, then
Speak -> WaitForHeadTouch -> Retarget.

Time limits use the robot's clock (``robot.now()``), not py_trees' ``Timeout`` decorator, which
reads the wall clock: in simulation time is stepped by the program, and a run must behave the
same at 10x real time as at 1x. The search's planning is :mod:`follower.behaviors.search`; the
leaf only feeds it the blackboard and sends what it asks through the safety layer.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from py_trees.common import Status

from follower.behaviors import keys
from follower.behaviors.follow import Leaf, StopBase
from follower.behaviors.search import (
    BearingHistory,
    SearchLimits,
    SearchPlanner,
    Sighting,
    drive_toward,
    fallback_sighting,
    image_angles,
)
from follower.behaviors.trail import newest_in_reach, not_passed
from follower.geometry import BASE_RADIUS, world_to_base, wrap_angle
from follower.perception.echoes import APPROACH_S, HelperLegs, free_now
from follower.types import Command, RobotState, TargetPose

__all__ = ["Answer", "GoToLastSeen", "LookWhereLastSeen", "NoteSighting", "Retarget", "RotateSearch", "Sighting", "Speak", "WaitForHeadTouch"]


def ambiguity_note(ambiguity: Any, what: str) -> str:
    """``"2 candidates, cannot tell: <what>"`` for the tracker's Ambiguity (its own reason)."""
    return f"{_reason(ambiguity)}: {what}"


def _reason(ambiguity: Any) -> str:
    n = getattr(ambiguity, "candidates", "2+")
    return getattr(ambiguity, "reason", "") or f"{n} candidate{'' if n == 1 else 's'}, cannot tell"


def _prefix_ambiguity(leaf: Leaf, what: str) -> None:
    """Put the tracker's ambiguity, if any, in front of ``leaf``'s feedback."""
    amb = leaf.get(keys.AMBIGUITY)
    if amb is not None:
        leaf.feedback_message = f"{ambiguity_note(amb, what)}; {leaf.feedback_message}"


class NoteSighting(Leaf):
    """Remember where the target is while it is seen, for the hold and the search after a loss.

    Runs in Follow right after Track, before EstimatePose, so the bearing is noted even on a
    tick whose depth is unusable (the image border, where people usually leave the view).

    [r] target, rgb_frame, robot_state  [w] sighting. SUCCESS whenever the target is seen.
    """

    READS = (keys.TARGET, keys.RGB_FRAME, keys.ROBOT_STATE)
    WRITES = (keys.SIGHTING,)

    def __init__(self, name: str = "NoteSighting") -> None:
        super().__init__(name)
        self._history = BearingHistory()
        self._sighting: Sighting | None = None

    def update(self) -> Status:
        c = self.c
        assert c is not None
        target = self.get(keys.TARGET)
        frame = self.get(keys.RGB_FRAME)
        state: RobotState | None = self.get(keys.ROBOT_STATE)
        if target is None or frame is None or state is None:
            self.feedback_message = "target not seen"
            return Status.FAILURE
        offset, rate = image_angles(target.box, target.velocity, c.robot.rgb.info)
        bearing = float(wrap_angle(state.theta + frame.head_yaw + offset))
        self._history.add(frame.t, bearing)
        prev = self._sighting  # a sighting without depth keeps the last one's position and velocity
        xy, velocity = (target.xy, target.xy_velocity) if target.xy is not None or prev is None else (prev.xy, prev.velocity)
        self._sighting = Sighting(frame.t, bearing, self._history.rate(rate), offset, xy, velocity)
        self.bb.set(keys.SIGHTING, self._sighting)
        self.feedback_message = f"bearing {math.degrees(bearing):+.0f} deg"
        return Status.SUCCESS


class LookWhereLastSeen(StopBase):
    """Brief loss (or an ambiguity): base stopped, the head turned to where the target was last seen.

    A person usually drops out of view at the image border while the head lags behind; holding
    the head still (as a plain stop does) leaves them just outside the frame. The gaze goes to the
    last sighting's bearing plus up to ``LEAD_S`` of its own angular motion, so the tracker can
    pick the same track up again before the search would start. The base never moves here.

    [r] sighting, ambiguity, robot_state  [w] command
    """

    READS = (keys.SIGHTING, keys.AMBIGUITY, keys.ROBOT_STATE)
    LEAD_S = 0.5
    MAX_RATE = 0.6  # rad/s of the target's own motion used for the lead

    def __init__(self, name: str = "LookWhereLastSeen", reason: str = "target briefly lost") -> None:
        super().__init__(name, reason)

    def update(self) -> Status:
        status = super().update()
        _prefix_ambiguity(self, "holding")
        return status

    def head_yaw(self, state: RobotState) -> tuple[float, str]:
        c = self.c
        assert c is not None
        s: Sighting | None = self.get(keys.SIGHTING)
        if s is None:
            return state.head_yaw, ""
        rate = max(-self.MAX_RATE, min(self.MAX_RATE, s.rate))
        lead = rate * min(max(c.robot.now() - s.t, 0.0), self.LEAD_S)
        lim = c.profile.limits
        yaw = max(lim.head_yaw_min, min(lim.head_yaw_max, float(wrap_angle(s.bearing + lead - state.theta))))
        return yaw, f", looking where it was last seen (head yaw {yaw:+.2f})"


class _DrivesBase:
    """For a leaf that drives the base itself: the base stops when the leaf stops, unless Follow
    pre-empted it because the target is back or GiveWay because someone walked up against the
    base (either already sent its command this tick)."""

    c: Any
    _moving = False

    def _stop(self) -> None:
        if self.c is not None:
            self.c.robot.stop()
        self._moving = False

    def terminate(self, new_status: Status) -> None:
        if new_status == Status.INVALID and (self.get(keys.TARGET) is not None or self.get(keys.GIVING_WAY) is not None):  # type: ignore[attr-defined]
            self._moving = False
            return
        if new_status != Status.SUCCESS and self._moving:
            self._stop()


class GoToLastSeen(_DrivesBase, LookWhereLastSeen):
    """Brief loss: drive to where the target was last seen, the head looking on along their way.

    People drop out of view round corners and through doorways: in a corridor the robot, 1 m
    behind, loses the person at every turn, and a base held still where it lost them (as
    LookWhereLastSeen holds it) never sees past the corner again; the search that follows turns
    in place behind the wall and ends in a call for help (generated corridor, seed 1030: nine
    calls, the person walked back each time and was lost at the next turn). So while the loss is
    brief the base drives to the last sighting's odometry position, along the person's trail
    where the straight line is blocked (the newest trail point in straight reach, as FollowTrail
    steers while they are seen).

    How near: the person may be standing there unseen (the detector misses people, close ones
    most). Only if the lasers see free space at the spot and just beyond it (``_spot_clear``: a
    person there would cut their rays with their legs) does the base drive on to the spot itself
    (``SPOT_GAP_M`` from its rim); otherwise it stops ``distances.min_m`` short, and the safety
    layer takes the spot for a person standing there (the approach rule and slow zone). Stopped
    short of a spot at a corner it would still see only the wall (1030 again: the helper, who had
    come back, walked on round the corner and was lost at once).

    FAILURE, and the hold falls back to LookWhereLastSeen, when there is nowhere to go: the
    tracker reports an ambiguity (look-alikes: the base waits), the sighting has no position or is
    not this loss's, or the base has arrived.

    [r] target, sighting, last_seen, ambiguity, robot_state, others, perception_age_s, trail, walls,
    giving_way  [w] command, safety_rules
    """

    READS = (
        keys.TARGET, keys.SIGHTING, keys.LAST_SEEN, keys.AMBIGUITY, keys.ROBOT_STATE, keys.OTHERS, keys.PERCEPTION_AGE_S,
        keys.TRAIL, keys.WALLS, keys.GIVING_WAY,
    )
    WRITES = (keys.COMMAND, keys.SAFETY_RULES)
    SAME_LOSS_S = 0.5  # a sighting this much older than the tracker's last sighting is an earlier loss's
    ARRIVED_M = 0.15  # the drive (slowing as it nears its end) ends this near it
    SPOT_GAP_M = 0.1  # to a spot the lasers see free, the base's rim goes this near
    BEHIND_M = 0.25  # ... and free also this far beyond it (a person's legs stand behind their front)
    HEADING_M = 0.4  # the person's heading: from the trail point this far before the last sighting
    LOOK_AHEAD_M = 1.0  # the head looks this far beyond the last sighting along that heading (at most, by velocity)

    def __init__(self, name: str = "GoToLastSeen", look_ahead: str = "heading") -> None:
        super().__init__(name, reason="target briefly lost")
        self.look_ahead = look_ahead  # recovery.look_ahead: "heading" or "velocity" (_look_ahead_yaw)

    def initialise(self) -> None:
        self._moving = False

    def update(self) -> Status:
        c = self.c
        assert c is not None
        st = _robot_state(self)
        s: Sighting | None = self.get(keys.SIGHTING)
        last = self.get(keys.LAST_SEEN)
        why = None
        if self.get(keys.AMBIGUITY) is not None:
            why = "look-alikes in view: waiting"
        elif s is None or s.xy is None or last is None or abs(s.t - last[0]) > self.SAME_LOSS_S:
            why = "no position of the last sighting"
        if why is None:
            assert s is not None and s.xy is not None
            clear = self._spot_clear(st, s.xy)
            short = BASE_RADIUS + self.SPOT_GAP_M if clear else c.profile.distances.min_m
            goal, final = self._goal(st, s.xy)
            lim = c.profile.limits
            vx, vth, togo, _ = drive_toward(goal, st, short if final else 0.0, lim.max_vtheta, lim.max_vx)
            if math.dist((st.x, st.y), s.xy) < short + self.ARRIVED_M or (final and togo < self.ARRIVED_M):
                why = "at the last sighting"
        if why is not None:
            if self._moving:
                self._stop()
            self.feedback_message = why
            return Status.FAILURE
        yaw = self._look_ahead_yaw(st, s)
        where = None
        if not clear:  # someone may stand there: a person for the safety layer
            bx, by = world_to_base(s.xy[0] - st.x, s.xy[1] - st.y, st.theta)
            where = TargetPose(True, math.hypot(bx, by), bx, by)
        safe = c.safety.filter(Command(vx, 0.0, vth, yaw, st.head_pitch), st, where, self.get(keys.PERCEPTION_AGE_S, math.inf),
                               self.get(keys.OTHERS) or [])
        sent = c.robot.send(safe.command)
        self._moving = sent.moving
        self.bb.set(keys.COMMAND, sent)
        self.bb.set(keys.SAFETY_RULES, safe.rules)
        rules = f" [{', '.join(safe.rules)}]" if safe.rules else ""
        there = "free" if clear else "may be occupied"
        self.feedback_message = f"target briefly lost: driving to where it was last seen ({togo:.1f} m, {there}){rules}"
        return Status.RUNNING

    def _spot_clear(self, st: RobotState, spot: tuple[float, float]) -> bool:
        """The lasers see free space at the last sighting and ``BEHIND_M`` beyond it (seen from here)."""
        bx, by = world_to_base(spot[0] - st.x, spot[1] - st.y, st.theta)
        d = math.hypot(bx, by)
        if d < 1e-6:
            return False
        ux, uy = bx / d, by / d
        pts = np.array([[bx + ux * k, by + uy * k] for k in (0.0, self.BEHIND_M / 2, self.BEHIND_M)])
        return bool(free_now(st, pts).all())

    def _goal(self, st: RobotState, spot: tuple[float, float]) -> tuple[tuple[float, float], bool]:
        """Where to drive now, and whether it is the spot itself: the newest point of the person's
        trail (FollowTrail's, ending at the spot) the base reaches in a straight line."""
        trail = self.get(keys.TRAIL)
        walls = self.get(keys.WALLS)
        if not trail or walls is None or not len(walls):
            return spot, True
        pts = [np.asarray(p, dtype=np.float64) for p in not_passed([*trail, spot], st.x, st.y)]
        i = newest_in_reach(np.array([st.x, st.y]), pts, walls)
        if i is None or i == len(pts) - 1:
            return spot, True
        return (float(pts[i][0]), float(pts[i][1])), False

    def _look_ahead_yaw(self, st: RobotState, s: Sighting) -> float:
        """Head yaw toward ``LOOK_AHEAD_M`` beyond the last sighting the way the person was walking
        (their trail's last ``HEADING_M``): round a corner they are up the next leg, which a
        gaze on the spot itself leaves outside the image once the base is near it. Without a
        trail, the last sighting's bearing and rate (LookWhereLastSeen).

        ``look_ahead="velocity"``: toward where they have got to if they walked on since the
        sighting at its odometry-frame velocity, at most ``LOOK_AHEAD_M`` on. The fixed look-ahead
        swings the gaze off someone lost at close range: 1017, the target 0.93 m ahead, walking
        back and aside, missed for one frame; the point 1 m beyond them lay behind the base's
        side, the head turned 1 rad from them, and they were lost for 28 s. Measured on the
        generated suite and not the default (README)."""
        if s.xy is None:
            return self.head_yaw(st)[0]
        if self.look_ahead == "velocity":
            if s.velocity is None:
                return self.head_yaw(st)[0]
            vx, vy = s.velocity
            speed = math.hypot(vx, vy)
            ahead = min(speed * max(self.c.robot.now() - s.t, 0.0), self.LOOK_AHEAD_M)  # type: ignore[union-attr]
            ax, ay = (s.xy[0] + vx / speed * ahead, s.xy[1] + vy / speed * ahead) if speed > 1e-6 else s.xy
        else:
            trail = self.get(keys.TRAIL) or []
            back = next((p for p in reversed(trail) if math.dist(p, s.xy) >= self.HEADING_M), None)
            if back is None:
                return self.head_yaw(st)[0]
            d = math.dist(back, s.xy)
            ax = s.xy[0] + (s.xy[0] - back[0]) / d * self.LOOK_AHEAD_M
            ay = s.xy[1] + (s.xy[1] - back[1]) / d * self.LOOK_AHEAD_M
        bx, by = world_to_base(ax - st.x, ay - st.y, st.theta)
        lim = self.c.profile.limits  # type: ignore[union-attr]
        return max(lim.head_yaw_min, min(lim.head_yaw_max, math.atan2(by, bx)))


class RotateSearch(_DrivesBase, Leaf):
    """Look where the target was last seen (head first, then base), then sweep the whole circle.

    A thin adapter over :class:`follower.behaviors.search.SearchPlanner`: it hands the planner
    the blackboard's robot state, the last sighting and the bearings of the people in view, and
    sends the planner's command through the safety layer. Only the *same* person ends the search
    (the tracker's target lock); this leaf never locks anyone, but once its gaze has swept the
    circle it tells the tracker (``looked_around``), which only then chooses among the people who
    came into view late in the loss, and turns to the one chosen; if the choice is held open by
    someone seen only cut by the image border, it first turns to each of them for a whole view.
    SUCCESS when the target is seen, FAILURE after ``timeout_s`` of its own time or a full turn;
    with ``resume``, taken away unfinished (a hold) and entered again for the same loss, it goes
    on with its plan instead of starting over.

    [r] target, last_seen, sighting, robot_state, rgb_frame, detections, tracks, perception_age_s,
    giving_way  [w] command, search_phase, safety_rules
    """

    READS = (
        keys.TARGET, keys.LAST_SEEN, keys.SIGHTING, keys.ROBOT_STATE, keys.RGB_FRAME, keys.DETECTIONS,
        keys.TRACKS, keys.PERCEPTION_AGE_S, keys.GIVING_WAY,
    )
    WRITES = (keys.COMMAND, keys.SEARCH_PHASE, keys.SAFETY_RULES)

    def __init__(
        self,
        name: str = "RotateSearch",
        speed: float = 0.6,
        timeout_s: float = 15.0,
        head_first: bool = True,
        drive_to_last_seen: bool = False,
        resume: bool = False,
    ) -> None:
        super().__init__(name)
        self.speed = speed
        self.timeout_s = timeout_s
        self.head_first = head_first
        self.drive_to_last_seen = drive_to_last_seen
        self.resume = resume
        self.planner: SearchPlanner | None = None
        self._moving = False
        self._told = False
        self._chosen: tuple[float, float] | None = None
        self._loss: float | None = None  # the time of the last sighting the current search is for
        self._left_t: float | None = None  # when the tree last took the search away unfinished

    def setup(self, **kwargs) -> None:
        super().setup(**kwargs)
        assert self.c is not None
        p = self.c.profile
        self.planner = SearchPlanner(
            SearchLimits(
                speed=self.speed, timeout_s=self.timeout_s, head_first=self.head_first,
                drive_to_last_seen=self.drive_to_last_seen, desired_m=p.distances.desired_m,
                max_vx=p.limits.max_vx, head_yaw_min=p.limits.head_yaw_min, head_yaw_max=p.limits.head_yaw_max,
                hfov=math.radians(p.camera.rgb_hfov_deg),
            )
        )

    def _state(self) -> RobotState:
        return _robot_state(self)

    def initialise(self) -> None:
        c = self.c
        assert c is not None and self.planner is not None
        st = self._state()
        s: Sighting | None = self.get(keys.SIGHTING)
        last = self.get(keys.LAST_SEEN)
        if last is not None and (s is None or abs(s.t - last[0]) > 0.5):
            s = fallback_sighting(last, st, c.robot.rgb.info)  # the noted sighting is not this loss's
        now, loss = c.robot.now(), None if last is None else float(last[0])
        self._moving = False
        if self.resume and loss is not None and loss == self._loss and self._left_t is not None:
            # the same loss, the search taken away by a hold (someone in view as like a look-alike
            # as the target, for less than ambiguity_timeout_s): go on where it was. Restarted, it
            # looks at the last sighting again each time and neither sweeps the circle nor runs
            # out of time (1023: 280 s of search and hold, never asking for help)
            self.planner.resume(st, now - self._left_t)
        else:
            self.planner.start(st, s, now)
            self._told = False
            self._chosen = None
        self._loss, self._left_t = loss, None
        self.bb.set(keys.SEARCH_PHASE, self.planner.phase)

    def update(self) -> Status:
        c = self.c
        assert c is not None and self.planner is not None
        if self.get(keys.TARGET) is not None:
            self.feedback_message = "target re-acquired"
            self.bb.set(keys.SEARCH_PHASE, "found")
            return Status.SUCCESS
        st = self._state()
        self._after_looking_around(st)
        step = self.planner.step(st, c.robot.now(), self._people_bearings(st))
        self.bb.set(keys.SEARCH_PHASE, step.phase)
        self.feedback_message = step.text
        if step.outcome == "failed":
            self._stop()
            return Status.FAILURE
        self.bb.set(keys.COMMAND, self._send(step.command, st))
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        if new_status != Status.SUCCESS and self.c is not None:
            self._left_t = self.c.robot.now()  # unfinished or failed: a re-entry in this loss resumes
        super().terminate(new_status)

    def _after_looking_around(self, st: RobotState) -> None:
        """Once the gaze has swept the circle, the tracker chooses among everyone it saw (or finds
        them indistinguishable); the search then turns to whoever was chosen."""
        if not self.planner.looked_around:  # type: ignore[union-attr]
            return
        tracker = self.c.tracker  # type: ignore[union-attr]
        if not self._told:
            tracker.looked_around()
            self._told = True
        chosen = tracker.chosen_candidate()
        if chosen is not None and chosen != self._chosen:
            self._chosen = chosen
            self.planner.look_at(math.atan2(chosen[1] - st.y, chosen[0] - st.x))  # type: ignore[union-attr]
        if chosen is None:  # someone seen only cut by the border keeps the choice open: look at them
            for x, y in tracker.poorly_seen():
                self.planner.study(math.atan2(y - st.y, x - st.x), self.c.robot.now())  # type: ignore[union-attr]

    def _people_bearings(self, st: RobotState) -> list[float]:
        """Odom-frame bearings of the boxes in the frame Track used (detections, then tracks)."""
        frame = self.get(keys.RGB_FRAME)
        if frame is None:
            return []
        info = self.c.robot.rgb.info  # type: ignore[union-attr]
        boxes = [d.box for d in self.get(keys.DETECTIONS) or []] + [t.box for t in self.get(keys.TRACKS) or []]
        return [float(wrap_angle(st.theta + frame.head_yaw + image_angles(b, (0.0, 0.0), info)[0])) for b in boxes]

    def _send(self, cmd: Command, st: RobotState) -> Command:
        """Every base motion passes the safety layer, as the policy's does."""
        c = self.c
        assert c is not None and self.planner is not None
        gap_pose = None
        goal = self.planner.goal_xy
        if goal is not None and cmd.vx != 0.0:
            bx, by = world_to_base(goal[0] - st.x, goal[1] - st.y, st.theta)
            gap_pose = TargetPose(True, math.hypot(bx, by), bx, by)
        safe = c.safety.filter(cmd, st, gap_pose, self.get(keys.PERCEPTION_AGE_S, math.inf))
        self.bb.set(keys.SAFETY_RULES, safe.rules)
        sent = c.robot.send(safe.command)
        self._moving = sent.moving
        return sent



def _robot_state(leaf: Leaf) -> RobotState:
    """The blackboard's robot state (Track writes it first on every tick), else the robot's."""
    st = leaf.get(keys.ROBOT_STATE)
    assert leaf.c is not None
    return st if st is not None else leaf.c.robot.state()


def _within_reach(xy: tuple[float, float], st: RobotState) -> bool:
    """Whether an odometry-frame position is within arm's reach of the base (who touched it)."""
    return math.hypot(xy[0] - st.x, xy[1] - st.y) <= WaitForHeadTouch.REACH_M


STANDING_MPS = 0.2  # slower than this (depth fixes over the last 0.6 s) stands still: a walker does 0.3+


def _answerers(tracks: list, st: RobotState, leaving: bool = False) -> list:
    """The people in view who may have touched the head: within reach and standing (a person
    walking past within reach did not; 1003: a walker looping 0.6 m in front was taken for the
    helper beside the robot); with ``leaving``, also those within reach walking away from the
    base (whoever touched may be going already: the sim's helper walks on at once). Without
    depth nobody can be ruled out."""
    out = []
    for tr in tracks:
        if tr.xy is None:
            out.append(tr)
        elif _within_reach(tr.xy, st) and (tr.xy_velocity is None or math.hypot(*tr.xy_velocity) < STANDING_MPS
                                           or (leaving and _receding(tr.xy, tr.xy_velocity, st))):
            out.append(tr)
    return out


def _receding(xy: tuple[float, float], v: tuple[float, float], st: RobotState) -> bool:
    """Walking mostly away from the base (the outward part of the velocity over half of it)."""
    dx, dy = xy[0] - st.x, xy[1] - st.y
    r = math.hypot(dx, dy)
    return r > 0.0 and (v[0] * dx + v[1] * dy) / r > 0.5 * math.hypot(*v)


APPROACHED_M = 0.4  # a track this much nearer the base than in the APPROACH_S before the touch walked up to it
HIDDEN_S = 1.0  # ... and is one still if last seen this recently, within reach and stopped (hidden at the touch)
STILL_S = 0.6  # ... stopped: over this long before it was last seen
STOOD_S = 1.0  # a track seen now that walked up stands if its fixes of this long say so (_Approaches._stood_still)
WALKED_UP_WAIT_S = 1.0  # after the touch, how long whoever walked up but is hidden now is waited for
STOOD_BY_S = 4.0  # a track seen this long within reach and never nearer by APPROACHED_M stood there all along


@dataclass(frozen=True)
class Answer:
    """What WaitForHeadTouch knows of whoever touched the head: ``place``, their legs by the
    lasers (odometry frame, followed as they move; None when the lasers did not see them walk
    up), ``walked_up``, the tracks the camera saw walk up to the base before the touch, and
    ``stood_by``, those it saw stand within reach all along (the last guess, not the first)."""

    place: tuple[float, float] | None = None
    walked_up: tuple[int, ...] = ()
    stood_by: tuple[int, ...] = ()


class _Approaches:
    """Per track seen, its distance to the base over the last ``APPROACH_S`` (camera and depth),
    and the farthest it was seen since the request began (one object per request)."""

    def __init__(self) -> None:
        self._d: dict[int, deque[tuple[float, float]]] = {}
        self._xy: dict[int, deque[tuple[float, float, float]]] = {}  # (t, x, y), the same fixes
        self._farthest: dict[int, float] = {}

    def feed(self, tracks: list, st: RobotState, now: float) -> None:
        for tr in tracks:
            if tr.confirmed and tr.time_since_update == 0 and tr.xy is not None:
                d = math.hypot(tr.xy[0] - st.x, tr.xy[1] - st.y)
                self._d.setdefault(tr.track_id, deque()).append((now, d))
                self._xy.setdefault(tr.track_id, deque()).append((now, tr.xy[0], tr.xy[1]))
                self._farthest[tr.track_id] = max(d, self._farthest.get(tr.track_id, 0.0))
        for tid in list(self._d):
            dq = self._d[tid]
            while dq and dq[0][0] < now - APPROACH_S:
                dq.popleft()
            xy = self._xy[tid]
            while xy and xy[0][0] < now - APPROACH_S:
                xy.popleft()
            if not dq:
                del self._d[tid], self._xy[tid]

    def walked_up(self, tracks: list, st: RobotState, now: float, hidden_s: float = HIDDEN_S) -> tuple[int, ...]:
        """Tracks that came ``APPROACHED_M`` nearer in the window and stand within reach (stopped
        to touch, by the fitted velocity or by the fixes, :meth:`_stood_still`; 1005: a walker
        passing near the base had come nearer too): seen now, or last
        seen at most ``hidden_s`` ago, within reach and stopped then (``_stopped``) — whoever
        stands at the base to touch it may be hidden for a frame by someone passing in front.
        Generated layout 1010 at 220.9 s (on a suite run with ``tracker.twin_beside``): the
        target walked up from 3.3 m and stood 0.96 m in front for 1.2 s; in the frame of the touch
        a bystander pacing 0.7 m off at 11 deg hid it, nobody seen then had walked up, and the
        bystander, standing within reach, was taken (681 wrong-person ticks to the run's end)."""
        seen = {tr.track_id for tr in tracks}
        standing = {tr.track_id for tr in _answerers(tracks, st) if tr.xy is not None}
        out = []
        for tid, dq in self._d.items():
            if not dq or max(d for _, d in dq) - dq[-1][1] < APPROACHED_M:
                continue
            if tid in seen:
                if tid in standing or self._stood_still(self._xy[tid]):
                    out.append(tid)
            elif now - dq[-1][0] <= hidden_s and dq[-1][1] <= WaitForHeadTouch.REACH_M and self._stopped(dq):
                out.append(tid)
        return tuple(out)

    @staticmethod
    def _stood_still(xy: deque[tuple[float, float, float]]) -> bool:
        """Whether a track's fixes of the last ``STOOD_S`` say it stands, whatever its fitted
        velocity says: the median places of the window's two halves are nearer than a walk at
        ``STANDING_MPS`` between them (medians: a fix or two pulled aside by someone passing
        behind do not make a walk). 1023 at 115.9 s: the helper stood 1.1 s at 0.9 m, but two
        fixes 0.1 m aside made the velocity fitted to the last 0.6 s read 0.22 m/s, and the legs
        of a bystander pausing nearer were taken."""
        if not xy:
            return False
        t_last = xy[-1][0]
        w = np.array([(t, x, y) for t, x, y in xy if t >= t_last - STOOD_S])
        if len(w) < 4 or t_last - w[0, 0] < 0.8 * STOOD_S:
            return False
        early, late = w[w[:, 0] < t_last - STOOD_S / 2], w[w[:, 0] >= t_last - STOOD_S / 2]
        if len(early) < 2 or len(late) < 2:
            return False
        dt = float(np.median(late[:, 0]) - np.median(early[:, 0]))
        sep = float(np.hypot(*(np.median(late[:, 1:], axis=0) - np.median(early[:, 1:], axis=0))))
        return sep <= STANDING_MPS * dt

    @staticmethod
    def _stopped(dq: deque[tuple[float, float]]) -> bool:
        """Whether the distances of the ``STILL_S`` before a track's last sighting (two at least)
        changed by less than a walk's (``STANDING_MPS``)."""
        t_last = dq[-1][0]
        recent = [d for t, d in dq if t >= t_last - STILL_S]
        return len(recent) >= 2 and max(recent) - min(recent) <= STANDING_MPS * STILL_S

    def stood_by(self, tracks: list, st: RobotState, now: float) -> tuple[int, ...]:
        """Tracks seen now that stood within reach for ``STOOD_BY_S`` and more and never came
        ``APPROACHED_M`` nearer since the request: there while the robot asked, they did not walk
        up to answer (1001: the target walked up from 2.9 m, stood 5.6 s and touched; in the
        ``APPROACH_S`` before the touch it had only stood, and was ruled out)."""
        out = []
        for tr in tracks:
            dq = self._d.get(tr.track_id)
            if not dq or now - dq[0][0] < STOOD_BY_S:
                continue
            farthest = self._farthest[tr.track_id]
            if farthest - dq[-1][1] < APPROACHED_M and farthest <= WaitForHeadTouch.REACH_M:
                out.append(tr.track_id)
        return tuple(out)


HELPER_MATCH_M = 0.4  # a track this near the helper's legs is the helper ...
HELPER_APART_M = 0.15  # ... if everyone else seen is this much further from them (legs and depth disagree by about that)


def _helper_track(tracks: list, place: tuple[float, float] | None):
    """The track seen now at the helper's legs (:class:`~follower.perception.echoes.HelperLegs`):
    the nearest within ``HELPER_MATCH_M``, if nobody else is within ``HELPER_APART_M`` more of it
    (a bystander standing beside the helper is not taken for them; the look waits until they part)."""
    if place is None:
        return None
    d = sorted((math.hypot(tr.xy[0] - place[0], tr.xy[1] - place[1]), i) for i, tr in enumerate(tracks)
               if tr.confirmed and tr.time_since_update == 0 and tr.xy is not None)
    if not d or d[0][0] > HELPER_MATCH_M or (len(d) > 1 and d[1][0] < d[0][0] + HELPER_APART_M):
        return None
    return tracks[d[0][1]]


def _hold_still(robot, head_yaw: float = 0.0) -> Command:
    """Base stopped, head straight ahead (where a helper is asked to stand) unless told otherwise."""
    return robot.send(Command(0.0, 0.0, 0.0, head_yaw, 0.0))


class Speak(Leaf):
    """Say the profile's request for help; never waits for the speech to finish.

    [r] ambiguity (only for the feedback: asking because look-alikes cannot be told apart)
    [w] command

    Tells the tracker it asked: from then on the tracker picks nobody on its own (only the head
    touch does).
    """

    READS = (keys.AMBIGUITY,)
    WRITES = (keys.COMMAND,)

    def __init__(self, name: str = "Speak", text: str = "") -> None:
        super().__init__(name)
        self.text = text

    def update(self) -> Status:
        assert self.c is not None
        self.bb.set(keys.COMMAND, _hold_still(self.c.robot))
        self.c.robot.say(self.text)  # returns a handle at once; nobody waits on it
        self.c.tracker.asked_for_help()  # from now on only the head touch picks the target
        self.feedback_message = f'said "{self.text}"'
        _prefix_ambiguity(self, "asking")
        return Status.SUCCESS


class WaitForHeadTouch(Leaf):
    """Wait, base stopped and head forward, until the head is touched and someone is in view.

    Whoever touched the head walked up to the base and stands within arm's reach, but not
    necessarily in front (beside the robot where it blocks a doorway, say; a bystander may stand
    beside it, someone else may be walking past in front). The camera may have seen them walk up
    (a track that came nearer and stands within reach at the touch): Retarget takes them, their
    track being who they are. Else the lasers saw them walk up
    (:class:`~follower.perception.echoes.HelperLegs`): the head turns to their legs, followed as
    they stand or walk off, until a track is seen there and nobody else beside them (for
    ``HELPER_LOOK_S``); legs say only where, and a random walker pausing near the base looks the
    same to them (1005: it stopped after the helper did). Without either, touched with nobody
    standing within reach in view, the head looks to either side in turn (:data:`LOOK_YAWS`, each
    held ``LOOK_HOLD_S``) until such a person is seen; after a whole round without one, anyone in
    view will do (as without depth). Someone seen standing within reach all along
    (``STOOD_BY_S``; there while the robot asked, they did not come to answer) counts for nobody
    until that round is over, and while they are in view the look also takes whoever walks away
    from within reach (1006: a bystander stood in front, the helper touched from the side and
    walked on). With ``recovery.wait_for_hidden_helper`` (off: measured; README), whoever the
    camera saw walk up and stop, hidden at the touch by someone in front of them, is waited for
    (``WALKED_UP_WAIT_S``) before anyone else in view is taken (1010).
    Retarget takes whom this found (``helper``: an
    :class:`Answer`). FAILURE after ``timeout_s``.

    While a request stands (from the first ask until the touch is answered, the wait times out or
    the target is seen) the walk-ups are watched on every tick, also those on which the tree held
    on instead (:meth:`watch`, the tree's post-tick handler): asked again, the watch goes on.

    [r] tracks, ambiguity (feedback only), robot_state, tick  [w] command, helper
    """

    READS = (keys.TRACKS, keys.AMBIGUITY, keys.ROBOT_STATE, keys.TICK)
    WRITES = (keys.COMMAND, keys.HELPER)
    LOOK_YAWS = (0.9, 1.8, -0.9, -1.8, 0.0)  # rad: the camera's 56 deg at each covers +-2.3 rad
    LOOK_HOLD_S = 1.5
    REACH_M = 1.5  # whoever touched the head stands this near the base's centre
    HELPER_LOOK_S = 4.0  # how long the head stays on the helper's legs before the look round
    IN_VIEW_MARGIN_RAD = 0.15  # the helper's place this far inside the image's edge before judging who is there

    def __init__(self, name: str = "WaitForHeadTouch", timeout_s: float = 30.0) -> None:
        super().__init__(name)
        self.timeout_s = timeout_s
        self._t0 = 0.0
        self._touched_t: float | None = None
        self._looking = False  # touched with nobody in view: the head looks to either side
        self._legs = HelperLegs(self.REACH_M)
        self._approaches = _Approaches()
        self._walked_up: tuple[int, ...] = ()
        self._stood_by: tuple[int, ...] = ()
        self._asking = False  # a request stands: who walks up is watched, this leaf ticked or not
        self._fed_tick: Any = None

    def initialise(self) -> None:
        assert self.c is not None
        self._t0 = self.c.robot.now()
        self._touched_t = None
        self._looking = False
        if not self._asking:  # a new request; asked again (the tree held on in between): the same watch
            self._legs = HelperLegs(self.REACH_M)
            self._approaches = _Approaches()
        self._asking = True
        self._walked_up = ()
        self._stood_by = ()
        self.bb.set(keys.HELPER, None)
        self.c.robot.head_touched()  # a touch latched before the request is no answer to it

    def watch(self) -> None:
        """Once per tree tick (the tree's post-tick handler): while a request stands, who walks up is
        watched even on ticks another branch ran. 1023: asked, the tree held on while a look-alike
        overlapped the target, and asked again; the helper had walked up in between and stood
        2.9 s before touching, the watch restarted at the second request saw only a walker who
        came up after it, and that walker was taken. The request ends when the target is seen."""
        if not self._asking or self.c is None:
            return
        if self.c.tracker.target() is not None:
            self._asking = False
            return
        tick = self.get(keys.TICK)
        if tick is not None and tick != self._fed_tick:
            self._feed()

    def _feed(self) -> None:
        self._fed_tick = self.get(keys.TICK)
        st = _robot_state(self)
        self._legs.feed(st)
        if self._touched_t is None:
            self._approaches.feed(self.get(keys.TRACKS) or [], st, self.c.robot.now())  # type: ignore[union-attr]

    def update(self) -> Status:
        c = self.c
        assert c is not None
        now = c.robot.now()
        st = _robot_state(self)
        tracks = self.get(keys.TRACKS) or []
        tick = self.get(keys.TICK)
        if tick is None or tick != self._fed_tick:
            self._feed()
        if self._touched_t is None and c.robot.head_touched():
            self._touched_t = now
            wait = self.c.profile.recovery.wait_for_hidden_helper
            self._walked_up = self._approaches.walked_up(tracks, st, now, HIDDEN_S if wait else 0.0)
            if not self._walked_up:  # the camera saw whom: their track says who, the legs only where
                self._legs.touched(st)
                self._stood_by = self._approaches.stood_by(tracks, st, now)
            # nobody who walked up or stands within reach in front, but for who stood there all
            # along: whoever touched is beside
            self._looking = not (self._walked_up or self._newcomers(tracks, st))
        helper = self._helper_place(now)
        self.bb.set(keys.HELPER, Answer(helper, self._walked_up, self._stood_by) if self._touched_t is not None else None)
        waited = now - self._t0
        found = self._touched_t is not None and self._someone_to_take()
        self.bb.set(keys.COMMAND, _hold_still(c.robot, self._head_yaw(now, found)))
        if found:
            self.feedback_message = "head touched"
            self._asking = False
            return Status.SUCCESS
        if waited > self.timeout_s:
            self.feedback_message = f"no touch in {self.timeout_s:.0f} s"
            self._asking = False
            return Status.FAILURE
        what = ("touched, looking at whoever walked up" if helper is not None else "touched, looking for a person") if self._touched_t is not None \
            else "waiting for a head touch"
        self.feedback_message = f"{what} ({waited:.0f}/{self.timeout_s:.0f} s)"
        _prefix_ambiguity(self, "asking")
        return Status.RUNNING

    def _someone_to_take(self) -> bool:
        """Someone in view; while looking around (for one round), someone standing within
        ``REACH_M`` of the base (who touched it), not whoever the turned head sees first across
        the room or walks past."""
        tracks = self.get(keys.TRACKS) or []
        assert self._touched_t is not None
        now = self.c.robot.now()  # type: ignore[union-attr]
        if self._walked_up and not any(tr.track_id in self._walked_up for tr in tracks) and now - self._touched_t < WALKED_UP_WAIT_S:
            return False  # whoever walked up is hidden for a moment: not whoever else is in view
        helper = self._helper_place(now)
        if helper is not None:  # judged once their place is well inside the image: whoever stands beside them is in view too
            half = math.radians(self.c.profile.camera.rgb_hfov_deg) / 2.0  # type: ignore[union-attr]
            if abs(wrap_angle(self._bearing(helper) - _robot_state(self).head_yaw)) > half - self.IN_VIEW_MARGIN_RAD:
                return False
            return _helper_track(tracks, helper) is not None
        if not self._looking or self.c.robot.now() - self._touched_t >= self.LOOK_HOLD_S * len(self.LOOK_YAWS):  # type: ignore[union-attr]
            return bool(tracks)
        return bool(self._newcomers(tracks, _robot_state(self)))

    def _newcomers(self, tracks: list, st: RobotState) -> list:
        """Those in view who may have touched (:func:`_answerers`) but for who stood by all along;
        with such a one in front, also whoever walks away within reach (the helper, going)."""
        return [tr for tr in _answerers(tracks, st, leaving=bool(self._stood_by)) if tr.track_id not in self._stood_by]

    def _helper_place(self, now: float) -> tuple[float, float] | None:
        """Where the lasers put whoever touched the head, for ``HELPER_LOOK_S`` after the touch."""
        p = self._legs.place
        if p is None or self._touched_t is None or now - self._touched_t > self.HELPER_LOOK_S:
            return None
        return float(p[0]), float(p[1])

    def _bearing(self, xy: tuple[float, float]) -> float:
        """Bearing of an odometry-frame place from the base's heading (rad, + left)."""
        st = _robot_state(self)
        bx, by = world_to_base(xy[0] - st.x, xy[1] - st.y, st.theta)
        return math.atan2(by, bx)

    def _head_yaw(self, now: float, found: bool) -> float:
        """Straight ahead until touched; then, while looking, each of LOOK_YAWS in turn (held
        where it is the tick someone is found, so that the person stays in the image)."""
        if self._touched_t is None:
            return 0.0
        lim = self.c.profile.limits  # type: ignore[union-attr]
        helper = self._helper_place(now)
        if helper is not None:  # at their legs, wherever they walk
            return max(lim.head_yaw_min, min(lim.head_yaw_max, self._bearing(helper)))
        if not self._looking:
            return 0.0
        if found:
            return float(_robot_state(self).head_yaw)
        since = self._touched_t + (self.HELPER_LOOK_S if self._legs.place is not None else 0.0)
        k = int(max(0.0, now - since) / self.LOOK_HOLD_S) % len(self.LOOK_YAWS)
        return max(lim.head_yaw_min, min(lim.head_yaw_max, self.LOOK_YAWS[k]))


class Retarget(Leaf):
    """Take the person who answered as the new target: the most central in view of those within
    ``WaitForHeadTouch.REACH_M`` of the base whom the camera saw walk up (WaitForHeadTouch's
    ``helper``), else the one at the legs the lasers saw walk up and stop, else the most central
    of those standing within reach, else of those within reach, else the most central in view
    (no depth to tell who is near); who stood by all along (``helper.stood_by``) only if nobody
    else is within reach. Where two or more in view could have touched (walked up, or
    standing within reach), the lost target is taken if its gallery clearly prefers one of them
    (:meth:`~follower.perception.tracker.Tracker.most_like_target`): the person who was followed
    is the one who answers, and a stranger who looks unlike them is no better a guess.

    [r] tracks, robot_state, helper  [w] target_id, helper (cleared)
    """

    READS = (keys.TRACKS, keys.ROBOT_STATE, keys.HELPER)
    WRITES = (keys.TARGET_ID, keys.HELPER)

    def update(self) -> Status:
        c = self.c
        assert c is not None
        answer = self.get(keys.HELPER) or Answer()
        self.bb.set(keys.HELPER, None)  # answered: nobody reads it after this tick
        st = _robot_state(self)
        near = [tr for tr in self.get(keys.TRACKS) or []
                if tr.confirmed and tr.time_since_update == 0 and tr.xy is not None and _within_reach(tr.xy, st)]
        helper = None if any(tr.track_id in answer.walked_up for tr in near) else _helper_track(self.get(keys.TRACKS) or [], answer.place)
        if helper is not None:
            c.tracker.lock(helper.track_id)
            self.bb.set(keys.TARGET_ID, helper.track_id)
            self.feedback_message = f"new target {helper.track_id} (walked up and touched)"
            return Status.SUCCESS
        if near:
            walked = [tr for tr in near if tr.track_id in answer.walked_up]
            fresh = [tr for tr in _answerers(near, st, leaving=bool(answer.stood_by)) if tr.track_id not in answer.stood_by]
            standing = fresh or _answerers(near, st)
            pool = walked or standing or near
            # whoever could have touched: of two or more, the lost target if clearly they (1036)
            could = {tr.track_id: tr for tr in walked + standing}
            liked = c.tracker.most_like_target(list(could)) if len(could) > 1 else None
            pick = could[liked] if liked is not None else min(pool, key=lambda tr: abs(tr.center[0] - c.profile.camera.width / 2.0))
            c.tracker.lock(pick.track_id)
            track = pick
        else:
            track = c.tracker.lock_most_central()
        if track is None:
            self.feedback_message = "nobody in view"
            return Status.FAILURE
        self.bb.set(keys.TARGET_ID, track.track_id)
        self.feedback_message = f"new target {track.track_id}" + (" (within reach)" if near else "")
        return Status.SUCCESS
