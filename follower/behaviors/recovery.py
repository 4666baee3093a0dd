"""Recovery leaves: RotateSearch, then Speak -> WaitForHeadTouch -> Retarget.

Time limits use the robot's clock (``robot.now()``), not py_trees' ``Timeout`` decorator, which
reads the wall clock: in simulation time is stepped by the program, and a run must behave the
same at 10x real time as at 1x.

Angles: "gaze" is the camera's viewing direction in the odometry frame (base theta + head yaw);
a person's bearing in that frame stays valid while the base turns, so the search can aim at where
the target was last seen even after the robot has rotated since.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from py_trees.common import Status

from follower.behaviors import keys
from follower.behaviors.follow import Leaf, StopBase
from follower.types import Command, RobotState, TargetPose


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


@dataclass(frozen=True)
class Sighting:
    """Where the target was at its last sighting, in the odometry frame."""

    t: float
    bearing: float  # odom-frame direction of the box centre, rad
    rate: float  # its own angular velocity (ego-motion compensated), rad/s, + = moving left
    offset: float  # box centre's angle from the optical axis then, rad, + = left of centre
    xy: tuple[float, float] | None = None  # odom position from the last valid TargetPose


class LookWhereLastSeen(StopBase):
    """Brief loss: base stopped, the head turned to where the target was last seen.

    A person usually drops out of view at the image border while the head lags behind; holding
    the head still (as a plain stop does) leaves them just outside the frame. The gaze goes to the
    last sighting's bearing plus up to ``LEAD_S`` of its own angular motion, so the tracker can
    pick the same track up again before the search would start. The base never moves here.

    [r] sighting, robot_state  [w] command
    """

    READS = (keys.SIGHTING, keys.ROBOT_STATE)
    LEAD_S = 0.5
    MAX_RATE = 0.6  # rad/s of the target's own motion used for the lead

    def __init__(self, name: str = "LookWhereLastSeen", reason: str = "target briefly lost") -> None:
        super().__init__(name, reason)

    def head_yaw(self, state: RobotState) -> tuple[float, str]:
        c = self.c
        assert c is not None
        s: Sighting | None = self.get(keys.SIGHTING)
        if s is None:
            return state.head_yaw, ""
        rate = max(-self.MAX_RATE, min(self.MAX_RATE, s.rate))
        lead = rate * min(max(c.robot.now() - s.t, 0.0), self.LEAD_S)
        lim = c.profile.limits
        yaw = max(lim.head_yaw_min, min(lim.head_yaw_max, _wrap(s.bearing + lead - state.theta)))
        return yaw, f", looking where it was last seen (head yaw {yaw:+.2f})"


class RotateSearch(Leaf):
    """Look where the target was last seen (head first, then base), then sweep the whole circle.

    Plan: (optionally drive toward the last known position), look at the predicted bearing (last
    bearing + its heading), sweep the head to that side's limit, then to the other side's, then
    turn the base with the head leading until a full turn is done. Any person who comes into view
    gets a short dwell, centred, so the tracker can recognise them. Only the *same* person ends the
    search: re-acquisition is the tracker's target lock (appearance gallery); this leaf never
    locks anyone. SUCCESS when the target is seen, FAILURE after ``timeout_s`` or a full turn.

    [r] target, last_seen, robot_state, rgb_frame, detections, tracks, target_pose,
    perception_age_s  [w] command, search_phase, sighting (after every tick, see remember)
    """

    READS = (
        keys.TARGET, keys.LAST_SEEN, keys.ROBOT_STATE, keys.RGB_FRAME, keys.DETECTIONS, keys.TRACKS,
        keys.TARGET_POSE, keys.PERCEPTION_AGE_S,
    )
    WRITES = (keys.COMMAND, keys.SEARCH_PHASE, keys.SIGHTING)
    HEAD_SWEEP = 1.9  # rad: head yaw used at the side limits (Pepper: 2.0857)
    DWELL_S = 1.0  # hold a newly seen person this long so the tracker can confirm and re-identify
    MAX_DWELLS = 6  # a crowd (or false detections) must not eat the whole time limit
    AIM_TOL = 0.12  # rad: head counts as "there"
    CHECKED_TOL = 0.3  # rad: a person within this of an already checked bearing is not re-checked
    LEAD_S = 1.0  # s of the target's own motion added to its last bearing
    DRIVE_MAX_S = 5.0

    def __init__(
        self,
        name: str = "RotateSearch",
        speed: float = 0.6,
        timeout_s: float = 15.0,
        head_first: bool = True,
        drive_to_last_seen: bool = False,
    ) -> None:
        super().__init__(name)
        self.speed = speed
        self.timeout_s = timeout_s
        self.head_first = head_first
        self.drive_to_last_seen = drive_to_last_seen
        self.direction = 1.0  # +1 = left: the side searched first
        self.sighting: Sighting | None = None
        self._t0 = 0.0
        self._turned = 0.0
        self._last_theta = 0.0
        self._steps: list[tuple[str, float]] = []
        self._step_t0 = 0.0
        self._dwell: tuple[float, float] | None = None  # (odom bearing, until t)
        self._checked: list[float] = []
        self._moving = False
        self._history: deque[tuple[float, float]] = deque(maxlen=12)  # (t, odom bearing) of sightings

    # ------------------------------------------------------------------ memory
    def remember(self, _tree=None) -> None:
        """Record the target's bearing while it is seen (the tree calls this after every tick)."""
        c = self.c
        if c is None:
            return
        target = self.get(keys.TARGET)
        frame = self.get(keys.RGB_FRAME)
        state: RobotState | None = self.get(keys.ROBOT_STATE)
        if target is None or frame is None or state is None:
            return
        offset, rate = self._image_angles(target.box, target.velocity)
        gaze = state.theta + frame.head_yaw
        bearing = _wrap(gaze + offset)
        hist = self._history
        if hist and frame.t - hist[-1][0] > 0.5:
            hist.clear()  # a new sighting episode
        if not hist or frame.t > hist[-1][0]:
            hist.append((frame.t, bearing))
        rate = self._bearing_rate(rate)
        xy = self.sighting.xy if self.sighting is not None else None
        pose: TargetPose | None = self.get(keys.TARGET_POSE)
        if pose is not None and pose.valid and math.isfinite(pose.x) and math.isfinite(pose.y):
            cth, sth = math.cos(state.theta), math.sin(state.theta)
            xy = (state.x + cth * pose.x - sth * pose.y, state.y + sth * pose.x + cth * pose.y)
        self.sighting = Sighting(frame.t, bearing, rate, offset, xy)
        self.bb.set(keys.SIGHTING, self.sighting)

    def _bearing_rate(self, fallback: float) -> float:
        """The target's own angular rate: slope of its odom-frame bearing over the last 0.6 s.

        The odom-frame bearing already has the robot's turning taken out, whatever the tracker's
        velocity estimate does; the tracker's rate is the fallback for a too-short history.
        """
        t_last, b_last = self._history[-1]
        pts = [(t - t_last, _wrap(b - b_last)) for t, b in self._history if t_last - t <= 0.6]
        if len(pts) < 2 or -pts[0][0] < 0.1:
            return fallback
        ts = [p[0] for p in pts]
        bs = [p[1] for p in pts]
        tm, bm = sum(ts) / len(ts), sum(bs) / len(bs)
        den = sum((t - tm) ** 2 for t in ts)
        return sum((t - tm) * (b - bm) for t, b in zip(ts, bs)) / den if den > 1e-9 else fallback

    def _image_angles(self, box, velocity) -> tuple[float, float]:
        """Angle of a box centre from the optical axis (+ left) and its angular rate (+ left)."""
        cam = self.c.profile.camera if self.c else None
        width = cam.width if cam else 320
        hfov = math.radians(cam.rgb_hfov_deg if cam else 56.3)
        fx = width / 2.0 / math.tan(hfov / 2.0)
        u = (box[0] + box[2]) / 2.0 - width / 2.0
        offset = -math.atan2(u, fx)
        rate = -float(velocity[0]) * fx / (fx * fx + u * u)  # d/dt of -atan(u / fx)
        return offset, rate

    def _fallback_sighting(self, st: RobotState) -> Sighting | None:
        """Without a remembered bearing: LAST_SEEN's box seen with the head where it is now."""
        last = self.get(keys.LAST_SEEN)
        if last is None:
            return None
        t, box, vel = last
        offset, rate = self._image_angles(box, vel)
        return Sighting(t, _wrap(st.theta + st.head_yaw + offset), rate, offset)

    # ------------------------------------------------------------------ planning
    def initialise(self) -> None:
        c = self.c
        assert c is not None
        st = c.robot.state()
        now = c.robot.now()
        self._t0 = self._step_t0 = now
        self._last_theta = st.theta
        self._turned = 0.0
        self._dwell = None
        self._checked = []
        self._moving = False
        s = self.sighting
        last = self.get(keys.LAST_SEEN)
        if last is not None and (s is None or abs(s.t - last[0]) > 0.5):
            s = self._fallback_sighting(st)  # the remembered sighting is not this loss's
        gaze = st.theta + st.head_yaw
        steps: list[tuple[str, float]] = []
        if s is None:
            self.direction = 1.0 if st.head_yaw >= 0 else -1.0
        else:
            lead = max(-1.2, min(1.2, s.rate * self.LEAD_S))
            predicted = _wrap(s.bearing + lead)
            rel = _wrap(predicted - gaze)
            # which side: where it was heading, else where in the image it was, else the head's side
            score = lead + 0.5 * s.offset if abs(lead) > 0.05 else s.offset
            if abs(score) < 0.03:
                score = rel if abs(rel) > 0.1 else st.head_yaw
            self.direction = 1.0 if score >= 0 else -1.0
            if self.drive_to_last_seen and s.xy is not None:
                steps.append(("drive", 0.0))
            steps.append(("look", predicted))
        d = self.direction
        if self.head_first:
            steps.append(("head", d * self.HEAD_SWEEP))
            steps.append(("head", -d * self.HEAD_SWEEP))
            d = -d  # the base continues the way the head last swept
        steps.append(("turn", d))
        self._steps = steps
        self.bb.set(keys.SEARCH_PHASE, steps[0][0])

    # ------------------------------------------------------------------ ticking
    def update(self) -> Status:
        c = self.c
        assert c is not None
        if self.get(keys.TARGET) is not None:
            self.feedback_message = "target re-acquired"
            self.bb.set(keys.SEARCH_PHASE, "found")
            return Status.SUCCESS
        now = c.robot.now()
        st = c.robot.state()
        self._turned += abs(_wrap(st.theta - self._last_theta))
        self._last_theta = st.theta
        elapsed = now - self._t0
        if elapsed > self.timeout_s or self._turned > 2 * math.pi:
            self._stop()
            self.bb.set(keys.SEARCH_PHASE, "failed")
            self.feedback_message = f"not found after {elapsed:.1f} s, {math.degrees(self._turned):.0f} deg turned"
            return Status.FAILURE
        cmd, phase, what = self._dwell_command(now, st)
        if cmd is None:
            cmd, phase, what = self._plan_command(now, st)
        sent = self._send(cmd, st)
        self.bb.set(keys.COMMAND, sent)
        self.bb.set(keys.SEARCH_PHASE, phase)
        side = "left" if self.direction > 0 else "right"
        self.feedback_message = f"searching ({side} first): {what}, {elapsed:.1f}/{self.timeout_s:.0f} s"
        return Status.RUNNING

    def _dwell_command(self, now: float, st: RobotState) -> tuple[Command | None, str, str]:
        """Centre and hold a person who just came into view (not the target yet, maybe later)."""
        if self._dwell is None:
            if len(self._checked) >= self.MAX_DWELLS:
                return None, "", ""
            b = self._new_person_bearing(st)
            if b is None:
                return None, "", ""
            self._checked.append(b)
            self._dwell = (b, now + self.DWELL_S)
        bearing, until = self._dwell
        if now >= until:
            self._dwell = None
            return None, "", ""
        yaw = self._clip_yaw(_wrap(bearing - st.theta))
        return Command(0.0, 0.0, 0.0, yaw, 0.0), "dwell", f"checking a person at {math.degrees(bearing):+.0f} deg"

    def _new_person_bearing(self, st: RobotState) -> float | None:
        frame = self.get(keys.RGB_FRAME)
        if frame is None:
            return None
        boxes = [d.box for d in self.get(keys.DETECTIONS) or []] + [t.box for t in self.get(keys.TRACKS) or []]
        for box in boxes:
            offset, _ = self._image_angles(box, (0.0, 0.0))
            b = _wrap(st.theta + frame.head_yaw + offset)
            if all(abs(_wrap(b - c)) > self.CHECKED_TOL for c in self._checked):
                return b
        return None

    def _plan_command(self, now: float, st: RobotState) -> tuple[Command, str, str]:
        while True:
            kind, arg = self._steps[0]
            cmd, done, what = self._step_command(kind, arg, now, st)
            if not done or len(self._steps) == 1:
                return cmd, kind, what
            self._steps.pop(0)
            self._step_t0 = now

    def _step_command(self, kind: str, arg: float, now: float, st: RobotState) -> tuple[Command, bool, str]:
        lim = self.c.profile.limits  # type: ignore[union-attr]
        if kind == "drive":
            return self._drive_command(now, st)
        if kind == "look":
            rel = _wrap(arg - st.theta)  # wanted head yaw if the base stayed put
            yaw = self._clip_yaw(rel)
            vth = 0.0
            if abs(rel) > self.HEAD_SWEEP:  # behind: the base turns until the head can reach it
                vth = math.copysign(self.speed, rel)
            there = abs(rel - st.head_yaw) < self.AIM_TOL
            lingered = there and now - self._step_t0 > 0.3
            return Command(0.0, 0.0, vth, yaw, 0.0), lingered or now - self._step_t0 > 4.0, f"looking at {math.degrees(arg):+.0f} deg"
        if kind == "head":
            yaw = self._clip_yaw(arg)
            done = abs(st.head_yaw - yaw) < self.AIM_TOL
            return Command(0.0, 0.0, 0.0, yaw, 0.0), done, f"head to {math.degrees(yaw):+.0f} deg"
        # turn: the base rotates with the head leading into the turn
        yaw = self._clip_yaw(arg * min(self.HEAD_SWEEP, lim.head_yaw_max))
        return Command(0.0, 0.0, arg * self.speed, yaw, 0.0), False, f"turning {'left' if arg > 0 else 'right'}"

    def _drive_command(self, now: float, st: RobotState) -> tuple[Command, bool, str]:
        """Toward the last known position, stopping short of it by the desired following distance."""
        c = self.c
        assert c is not None and self.sighting is not None and self.sighting.xy is not None
        gx, gy = self.sighting.xy
        dx, dy = gx - st.x, gy - st.y
        cth, sth = math.cos(st.theta), math.sin(st.theta)
        bx, by = cth * dx + sth * dy, -sth * dx + cth * dy
        dist = math.hypot(bx, by)
        bearing = math.atan2(by, bx)
        togo = dist - c.profile.distances.desired_m
        if togo < 0.1 or now - self._step_t0 > self.DRIVE_MAX_S:
            return Command(0.0, 0.0, 0.0, self._clip_yaw(bearing), 0.0), True, "at the last known position"
        vth = max(-self.speed, min(self.speed, 1.5 * bearing))
        vx = min(c.profile.limits.max_vx, 0.8 * togo) * max(0.0, math.cos(bearing)) if abs(bearing) < 0.6 else 0.0
        return Command(vx, 0.0, vth, self._clip_yaw(bearing), 0.0), False, f"driving to the last known position ({togo:.1f} m)"

    def _clip_yaw(self, yaw: float) -> float:
        lim = self.c.profile.limits  # type: ignore[union-attr]
        return max(lim.head_yaw_min, min(lim.head_yaw_max, max(-self.HEAD_SWEEP, min(self.HEAD_SWEEP, yaw))))

    def _send(self, cmd: Command, st: RobotState) -> Command:
        """Every base motion passes the safety layer, as the policy's does."""
        c = self.c
        assert c is not None
        gap_pose = None
        if self.sighting is not None and self.sighting.xy is not None and cmd.vx != 0.0:
            gx, gy = self.sighting.xy
            dx, dy = gx - st.x, gy - st.y
            cth, sth = math.cos(st.theta), math.sin(st.theta)
            bx, by = cth * dx + sth * dy, -sth * dx + cth * dy
            gap_pose = TargetPose(True, math.hypot(bx, by), bx, by)
        safe = c.safety.filter(cmd, st, gap_pose, self.get(keys.PERCEPTION_AGE_S, math.inf))
        sent = c.robot.send(safe.command)
        self._moving = sent.moving
        return sent

    def _stop(self) -> None:
        if self.c is not None:
            self.c.robot.stop()
        self._moving = False

    def terminate(self, new_status: Status) -> None:
        # pre-empted because the target is back: Follow already sent its command this tick
        if new_status == Status.INVALID and self.get(keys.TARGET) is not None:
            self._moving = False
            return
        if new_status != Status.SUCCESS and self._moving:
            self._stop()


def _hold_still(robot) -> Command:
    """Base stopped, head straight ahead: where a helper is asked to stand."""
    return robot.send(Command(0.0, 0.0, 0.0, 0.0, 0.0))


class Speak(Leaf):
    """Say the profile's request for help; never waits for the speech to finish. [w] command"""

    WRITES = (keys.COMMAND,)

    def __init__(self, name: str = "Speak", text: str = "") -> None:
        super().__init__(name)
        self.text = text

    def update(self) -> Status:
        assert self.c is not None
        self.bb.set(keys.COMMAND, _hold_still(self.c.robot))
        self.c.robot.say(self.text)  # returns a handle at once; nobody waits on it
        self.feedback_message = f'said "{self.text}"'
        return Status.SUCCESS


class WaitForHeadTouch(Leaf):
    """Wait, base stopped and head forward, until the head is touched and someone is in view.

    FAILURE after ``timeout_s``. [r] tracks [w] command
    """

    READS = (keys.TRACKS,)
    WRITES = (keys.COMMAND,)

    def __init__(self, name: str = "WaitForHeadTouch", timeout_s: float = 30.0) -> None:
        super().__init__(name)
        self.timeout_s = timeout_s
        self._t0 = 0.0
        self._touched = False

    def initialise(self) -> None:
        assert self.c is not None
        self._t0 = self.c.robot.now()
        self._touched = False

    def update(self) -> Status:
        c = self.c
        assert c is not None
        self.bb.set(keys.COMMAND, _hold_still(c.robot))
        if c.robot.head_touched():
            self._touched = True
        waited = c.robot.now() - self._t0
        if self._touched and self.get(keys.TRACKS):
            self.feedback_message = "head touched"
            return Status.SUCCESS
        if waited > self.timeout_s:
            self.feedback_message = f"no touch in {self.timeout_s:.0f} s"
            return Status.FAILURE
        what = "touched, waiting for a person in view" if self._touched else "waiting for a head touch"
        self.feedback_message = f"{what} ({waited:.0f}/{self.timeout_s:.0f} s)"
        return Status.RUNNING


class Retarget(Leaf):
    """Take the most central person in view as the new target. [w] target_id"""

    WRITES = (keys.TARGET_ID,)

    def update(self) -> Status:
        assert self.c is not None
        track = self.c.tracker.lock_most_central()
        if track is None:
            self.feedback_message = "nobody in view"
            return Status.FAILURE
        self.bb.set(keys.TARGET_ID, track.track_id)
        self.feedback_message = f"new target {track.track_id}"
        return Status.SUCCESS
