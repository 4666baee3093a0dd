"""The search planner behind RotateSearch: pure (no robot, no blackboard, no clock), so testable alone.

Inputs each step: the robot state, the time, and the odometry-frame bearings of the people in
view; at the start, the last sighting. Output: the command to ask for (the leaf passes it through
the safety layer), the phase it is in and a line of text.

Plan: (optionally drive toward the last known position), look at the predicted bearing (last
bearing + its heading), sweep the head to that side's limit, then to the other side's, then turn
the base with the head leading until a full turn is done. Any person who comes into view gets a
short dwell, centred, so the tracker can recognise them. The planner never decides who the target
is: re-acquisition is the tracker's target lock. It keeps count of where the camera has looked
(:class:`GazeCoverage`); once the gaze has swept the whole circle the leaf tells the tracker, which
then chooses among everyone it saw (or declares them indistinguishable), and the planner turns to
look at whoever was chosen (:meth:`SearchPlanner.look_at`), or first takes a closer look at anyone
seen only cut by the image border (:meth:`SearchPlanner.study`).

Angles: "gaze" is the camera's viewing direction in the odometry frame (base theta + head yaw);
a person's bearing in that frame stays valid while the base turns, so the search can aim at where
the target was last seen even after the robot has rotated since.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

from follower.geometry import world_to_base, wrap_angle
from follower.types import CameraInfo, Command, RobotState


@dataclass(frozen=True)
class Sighting:
    """Where the target was at its last sighting, in the odometry frame."""

    t: float
    bearing: float  # odom-frame direction of the box centre, rad
    rate: float  # its own angular velocity (ego-motion compensated), rad/s, + = moving left
    offset: float  # box centre's angle from the optical axis then, rad, + = left of centre
    xy: tuple[float, float] | None = None  # odom position from depth at the last sighting that had one
    velocity: tuple[float, float] | None = None  # odom velocity from depth then, m/s (None: too few fixes)


def image_angles(box, velocity, info: CameraInfo) -> tuple[float, float]:
    """Angle of a box centre from the optical axis (+ left) and its angular rate (+ left)."""
    fx = info.fx
    u = (box[0] + box[2]) / 2.0 - info.cx
    offset = -math.atan2(u, fx)
    rate = -float(velocity[0]) * fx / (fx * fx + u * u)  # d/dt of -atan(u / fx)
    return offset, rate


def fallback_sighting(last_seen, state: RobotState, info: CameraInfo) -> Sighting | None:
    """Without a remembered bearing: the tracker's last box, seen with the head where it is now."""
    if last_seen is None:
        return None
    t, box, vel = last_seen
    offset, rate = image_angles(box, vel, info)
    return Sighting(t, float(wrap_angle(state.theta + state.head_yaw + offset)), rate, offset)


class BearingHistory:
    """The target's recent odom-frame bearings, for its own angular rate."""

    GAP_S = 0.5  # a longer gap starts a new sighting episode
    WINDOW_S = 0.6

    def __init__(self) -> None:
        self._pts: deque[tuple[float, float]] = deque(maxlen=12)

    def add(self, t: float, bearing: float) -> None:
        if self._pts and t - self._pts[-1][0] > self.GAP_S:
            self._pts.clear()
        if not self._pts or t > self._pts[-1][0]:
            self._pts.append((t, bearing))

    def rate(self, fallback: float) -> float:
        """Slope of the bearing over the last 0.6 s; the tracker's rate for a too-short history.

        The odom-frame bearing already has the robot's turning taken out, whatever the tracker's
        velocity estimate does.
        """
        if not self._pts:
            return fallback
        t_last, b_last = self._pts[-1]
        pts = [(t - t_last, float(wrap_angle(b - b_last))) for t, b in self._pts if t_last - t <= self.WINDOW_S]
        if len(pts) < 2 or -pts[0][0] < 0.1:
            return fallback
        ts = [p[0] for p in pts]
        bs = [p[1] for p in pts]
        tm, bm = sum(ts) / len(ts), sum(bs) / len(bs)
        den = sum((t - tm) ** 2 for t in ts)
        return sum((t - tm) * (b - bm) for t, b in zip(ts, bs)) / den if den > 1e-9 else fallback


class GazeCoverage:
    """Which directions (odometry frame, 5-degree bins) the camera has seen well: a bin counts once
    its centre has been ``MARGIN`` inside the field of view (a person at the very edge of the image
    is cut by the border and may not be detected)."""

    BINS = 72
    MARGIN = math.radians(8.0)

    def __init__(self, hfov: float) -> None:
        self.half = max(hfov / 2.0 - self.MARGIN, math.radians(2.5))
        self.seen = [False] * self.BINS

    def add(self, gaze: float) -> None:
        w = 2.0 * math.pi / self.BINS
        for k in range(self.BINS):
            if not self.seen[k] and abs(float(wrap_angle(-math.pi + (k + 0.5) * w - gaze))) <= self.half:
                self.seen[k] = True

    @property
    def fraction(self) -> float:
        return sum(self.seen) / self.BINS


def drive_toward(
    goal_xy: tuple[float, float], st: RobotState, stop_short_m: float, max_vth: float, max_vx: float
) -> tuple[float, float, float, float]:
    """Forward speed and turn rate that bring the base to ``stop_short_m`` before an odometry-frame
    point, turning first (no forward motion while it is more than 0.6 rad off the nose); also the
    distance still to go and the point's base-frame bearing."""
    bx, by = world_to_base(goal_xy[0] - st.x, goal_xy[1] - st.y, st.theta)
    bearing = math.atan2(by, bx)
    togo = math.hypot(bx, by) - stop_short_m
    vth = max(-max_vth, min(max_vth, 1.5 * bearing))
    vx = min(max_vx, 0.8 * togo) * max(0.0, math.cos(bearing)) if abs(bearing) < 0.6 and togo > 0.0 else 0.0
    return vx, vth, togo, bearing


@dataclass(frozen=True)
class SearchLimits:
    """What the planner needs of the profile."""

    speed: float  # rad/s base rotation
    timeout_s: float
    head_first: bool
    drive_to_last_seen: bool
    desired_m: float  # driving stops this far short of the last known position
    max_vx: float
    head_yaw_min: float
    head_yaw_max: float
    hfov: float = math.radians(56.3)  # the top camera's horizontal field of view, rad


@dataclass(frozen=True)
class SearchStep:
    command: Command
    phase: str  # drive, look, head, turn, dwell, failed
    text: str
    outcome: Literal["running", "failed"] = "running"


class SearchPlanner:
    """Drive / look / head sweep / turn, with dwells on newcomers; see the module docstring."""

    HEAD_SWEEP = 1.9  # rad: head yaw used at the side limits (Pepper: 2.0857)
    DWELL_S = 1.0  # hold a newly seen person this long so the tracker can confirm and re-identify
    STUDY_S = 1.0  # hold someone seen only cut by the border this long once centred
    STUDY_MAX_S = 4.0
    STUDY_CAPTURE = 0.5  # rad: a box this near the studied bearing is taken to be that person
    MAX_DWELLS = 6  # a crowd (or false detections) must not eat the whole time limit
    AIM_TOL = 0.12  # rad: head counts as "there"
    CHECKED_TOL = 0.3  # rad: a person within this of an already checked bearing is not re-checked
    LEAD_S = 1.0  # s of the target's own motion added to its last bearing
    DRIVE_MAX_S = 5.0

    def __init__(self, limits: SearchLimits) -> None:
        self.lim = limits
        self.direction = 1.0  # +1 = left: the side searched first
        self.goal_xy: tuple[float, float] | None = None
        self._t0 = 0.0
        self._turned = 0.0
        self._last_theta = 0.0
        self._steps: list[tuple[str, float]] = []
        self._step_t0 = 0.0
        self._dwell: tuple[float, float] | None = None  # (odom bearing, until t)
        self._checked: list[float] = []
        self._people: Sequence[float] = ()  # bearings of the people in view at the latest step
        self._centred_t: float | None = None  # since when the person studied has been centred
        self.coverage = GazeCoverage(limits.hfov)

    @property
    def phase(self) -> str:
        return self._steps[0][0] if self._steps else "failed"

    def start(self, state: RobotState, sighting: Sighting | None, now: float) -> None:
        """Plan a search from ``state`` toward ``sighting`` (None: the head's side first)."""
        self._t0 = self._step_t0 = now
        self._last_theta = state.theta
        self._turned = 0.0
        self._dwell = None
        self._checked = []
        self._studied: list[float] = []
        self.goal_xy = None
        self.coverage = GazeCoverage(self.lim.hfov)
        gaze = state.theta + state.head_yaw
        steps: list[tuple[str, float]] = []
        if sighting is None:
            self.direction = 1.0 if state.head_yaw >= 0 else -1.0
        else:
            lead = max(-1.2, min(1.2, sighting.rate * self.LEAD_S))
            predicted = float(wrap_angle(sighting.bearing + lead))
            rel = float(wrap_angle(predicted - gaze))
            # which side: where it was heading, else where in the image it was, else the head's side
            score = lead + 0.5 * sighting.offset if abs(lead) > 0.05 else sighting.offset
            if abs(score) < 0.03:
                score = rel if abs(rel) > 0.1 else state.head_yaw
            self.direction = 1.0 if score >= 0 else -1.0
            if self.lim.drive_to_last_seen and sighting.xy is not None:
                self.goal_xy = sighting.xy
                steps.append(("drive", 0.0))
            steps.append(("look", predicted))
        d = self.direction
        if self.lim.head_first:
            steps.append(("head", d * self.HEAD_SWEEP))
            steps.append(("head", -d * self.HEAD_SWEEP))
            d = -d  # the base continues the way the head last swept
        steps.append(("turn", d))
        self._steps = steps

    def resume(self, state: RobotState, paused_s: float) -> None:
        """Go on with the plan after ``paused_s`` away from it (the tree held the base for an
        ambiguity): the time limit counts the search's own time, the gaze already swept stays
        swept, and a dwell begun before the pause is over."""
        self._t0 += paused_s
        self._step_t0 += paused_s
        self._last_theta = state.theta
        self._dwell = None

    @property
    def looked_around(self) -> bool:
        """The gaze has swept (almost) the whole circle since the search started."""
        return self.coverage.fraction >= 1.0

    def look_at(self, bearing: float) -> None:
        """Turn to ``bearing`` (odometry frame) next and stay there: whom the tracker chose."""
        self._dwell = None
        self._steps = [("hold", float(bearing))]

    def study(self, bearing: float, now: float) -> None:
        """Turn to ``bearing`` next and hold it ``STUDY_S``, then go on with the plan: someone seen
        only cut by the image border, whom the tracker cannot judge until it sees them whole.
        Once per bearing (within ``CHECKED_TOL``) in a search."""
        if self.phase == "hold" or any(abs(float(wrap_angle(bearing - b))) <= self.CHECKED_TOL for b in self._studied):
            return
        self._studied.append(float(bearing))
        self._dwell = None
        self._steps.insert(0, ("study", float(bearing)))
        self._step_t0 = now
        self._centred_t = None

    def step(self, state: RobotState, now: float, people: Sequence[float] = ()) -> SearchStep:
        """The next command; ``people``: odom-frame bearings of whoever is in view now."""
        self.coverage.add(state.theta + state.head_yaw)
        self._people = people
        self._turned += abs(float(wrap_angle(state.theta - self._last_theta)))
        self._last_theta = state.theta
        elapsed = now - self._t0
        side = "left" if self.direction > 0 else "right"
        if elapsed > self.lim.timeout_s or self._turned > 2 * math.pi:
            text = f"not found after {elapsed:.1f} s, {math.degrees(self._turned):.0f} deg turned"
            return SearchStep(Command(0.0, 0.0, 0.0, state.head_yaw, state.head_pitch), "failed", text, "failed")
        found = None if self.phase in ("hold", "study") else self._dwell_command(now, state, people)
        cmd, phase, what = found if found is not None else self._plan_command(now, state)
        return SearchStep(cmd, phase, f"searching ({side} first): {what}, {elapsed:.1f}/{self.lim.timeout_s:.0f} s")

    def _dwell_command(self, now: float, st: RobotState, people: Sequence[float]) -> tuple[Command, str, str] | None:
        """Centre and hold a person who just came into view (not the target yet, maybe later)."""
        if self._dwell is None:
            if len(self._checked) >= self.MAX_DWELLS:
                return None
            b = next((b for b in people if all(abs(wrap_angle(b - c)) > self.CHECKED_TOL for c in self._checked)), None)
            if b is None:
                return None
            self._checked.append(b)
            self._dwell = (b, now + self.DWELL_S)
        bearing, until = self._dwell
        if now >= until:
            self._dwell = None
            return None
        yaw = self._clip_yaw(float(wrap_angle(bearing - st.theta)))
        return Command(0.0, 0.0, 0.0, yaw, 0.0), "dwell", f"checking a person at {math.degrees(bearing):+.0f} deg"

    def _plan_command(self, now: float, st: RobotState) -> tuple[Command, str, str]:
        while True:
            kind, arg = self._steps[0]
            cmd, done, what = self._step_command(kind, arg, now, st)
            if not done or len(self._steps) == 1:
                return cmd, kind, what
            self._steps.pop(0)
            self._step_t0 = now

    def _step_command(self, kind: str, arg: float, now: float, st: RobotState) -> tuple[Command, bool, str]:
        if kind == "drive":
            return self._drive_command(now, st)
        if kind == "look":
            rel = float(wrap_angle(arg - st.theta))  # wanted head yaw if the base stayed put
            yaw = self._clip_yaw(rel)
            vth = 0.0
            if abs(rel) > self.HEAD_SWEEP:  # behind: the base turns until the head can reach it
                vth = math.copysign(self.lim.speed, rel)
            there = abs(rel - st.head_yaw) < self.AIM_TOL
            lingered = there and now - self._step_t0 > 0.3
            return Command(0.0, 0.0, vth, yaw, 0.0), lingered or now - self._step_t0 > 4.0, f"looking at {math.degrees(arg):+.0f} deg"
        if kind == "study":  # centre someone seen only cut by the border, long enough to judge them
            # closed loop on the box in view: the position of a cut view is off by a good part of
            # a close person's width, and a cut box's centre lies toward the image's, so aiming at
            # it again each step brings the whole person in
            near = [b for b in self._people if abs(float(wrap_angle(b - arg))) < self.STUDY_CAPTURE]
            if near:
                arg = min(near, key=lambda b: abs(float(wrap_angle(b - arg))))
                self._steps[0] = ("study", arg)
            cmd, _, _ = self._step_command("look", arg, now, st)
            if abs(float(wrap_angle(arg - st.theta)) - st.head_yaw) >= self.AIM_TOL:
                self._centred_t = None
            elif self._centred_t is None:
                self._centred_t = now
            centred_s = 0.0 if self._centred_t is None else now - self._centred_t
            done = centred_s > self.STUDY_S or now - self._step_t0 > self.STUDY_MAX_S
            return cmd, done, f"taking a closer look at someone at {math.degrees(arg):+.0f} deg"
        if kind == "hold":  # turn to the chosen person and stay until the tracker locks them
            cmd, _, _ = self._step_command("look", arg, now, st)
            return cmd, False, f"looking at the person chosen ({math.degrees(arg):+.0f} deg)"
        if kind == "head":
            yaw = self._clip_yaw(arg)
            done = abs(st.head_yaw - yaw) < self.AIM_TOL
            return Command(0.0, 0.0, 0.0, yaw, 0.0), done, f"head to {math.degrees(yaw):+.0f} deg"
        # turn: the base rotates with the head leading into the turn
        yaw = self._clip_yaw(arg * min(self.HEAD_SWEEP, self.lim.head_yaw_max))
        return Command(0.0, 0.0, arg * self.lim.speed, yaw, 0.0), False, f"turning {'left' if arg > 0 else 'right'}"

    def _drive_command(self, now: float, st: RobotState) -> tuple[Command, bool, str]:
        """Toward the last known position, stopping short of it by the desired following distance."""
        assert self.goal_xy is not None
        vx, vth, togo, bearing = drive_toward(self.goal_xy, st, self.lim.desired_m, self.lim.speed, self.lim.max_vx)
        if togo < 0.1 or now - self._step_t0 > self.DRIVE_MAX_S:
            return Command(0.0, 0.0, 0.0, self._clip_yaw(bearing), 0.0), True, "at the last known position"
        return Command(vx, 0.0, vth, self._clip_yaw(bearing), 0.0), False, f"driving to the last known position ({togo:.1f} m)"

    def _clip_yaw(self, yaw: float) -> float:
        lim = self.lim
        return max(lim.head_yaw_min, min(lim.head_yaw_max, max(-self.HEAD_SWEEP, min(self.HEAD_SWEEP, yaw))))
