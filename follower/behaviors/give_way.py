"""GiveWay: make way for someone who walked up against the base while the target is not seen."""

from __future__ import annotations

import math

import numpy as np
from py_trees.common import Status

from follower.behaviors import keys
from follower.behaviors.follow import Leaf
from follower.geometry import BASE_RADIUS
from follower.perception.echoes import LEGS_M, Arrivals
from follower.types import Command, RobotState

__all__ = ["GiveWay"]


class GiveWay(Leaf):
    """Step out of the way of whoever walked up against the base and stands there, unseen.

    A person closer than about 0.6 m is out of the camera's view and gone from the tracker: the
    target, turned back in a corridor, walks up to the base's front and stops, waiting for the
    robot to make way (1015, 1045: 0.5 m from the base's centre, while the robot turned in place
    to search and then asked for help; in 1045 for 190 s). The lasers tell them from a wall
    beside the base by their having walked there (:class:`~follower.perception.echoes.Arrivals`).
    While an echo of such a person is within ``PRESSED_M`` of the base's centre this leaf moves
    the base at ``SPEED_MPS`` out of their way: sideways to the line from them to the base, a
    little back (they came along it, and where they were going the base stands; backing off
    straight only drags them along), to the side with more room, else aslant, else straight back; always through the
    safety layer (walls, other people). The head turns to them, so that the camera sees them
    again as the gap opens. It goes on until they are ``RELEASE_M`` away (their last place kept
    ``GRACE_S`` while the lasers lose them: they stand in a gap between their fields); the tree
    then follows again (the target seen) or goes on with the hold and the search, as it does for
    ``RETRY_S`` when the base has found no way out for ``BLOCKED_S``. FAILURE (nothing to do)
    when nobody is pressed against the base.

    The places echoes moved to are watched on every tick (:meth:`watch`, the tree's post-tick
    handler), whichever branch ran.

    [r] robot_state, perception_age_s, target  [w] command, safety_rules, giving_way
    """

    READS = (keys.ROBOT_STATE, keys.PERCEPTION_AGE_S, keys.TARGET)
    WRITES = (keys.COMMAND, keys.SAFETY_RULES, keys.GIVING_WAY)
    PRESSED_M = 0.42  # an echo this near the base's centre (0.17 m from its rim) is pressed against it
    RELEASE_M = 0.6  # ... and the base moves until they are this far
    GRACE_S = 1.0
    SPEED_MPS = 0.2
    # rad off straight away from them: sideways, but 20 deg back (their bearing, from legs, is that
    # uncertain, and a square sideways move carried 0.02-0.17 m/s toward them: 1004, 1030), ...
    TURNS = (math.radians(70), -math.radians(70), math.pi / 4, -math.pi / 4, 0.0)
    BLOCKED_S = 2.0  # hemmed in this long (no way out): left to the hold and the search ...
    RETRY_S = 10.0  # ... for this long

    def __init__(self, name: str = "GiveWay") -> None:
        super().__init__(name)
        self._arrivals = Arrivals()
        self._moving = False
        self._last: tuple[float, np.ndarray] | None = None  # (time, odometry-frame place) of the one given way to
        self._turn: float | None = None
        self._blocked_since: float | None = None
        self._retry_at = -math.inf

    def watch(self) -> None:
        """Once per tree tick (post-tick handler): feed the lasers' scan to the arrivals."""
        st = self.get(keys.ROBOT_STATE)
        if st is not None:
            self._arrivals.feed(st)

    def initialise(self) -> None:
        self._moving = False
        self._last = None
        self._turn = None
        self._blocked_since = None

    def update(self) -> Status:
        c = self.c
        assert c is not None
        st: RobotState = self.get(keys.ROBOT_STATE) or c.robot.state()
        now = c.robot.now()
        self._arrivals.feed(st)
        near = self._pressed(st, now)
        if near is None:
            self.feedback_message = "nobody pressed against the base"
            return Status.FAILURE
        if now < self._retry_at:
            self.feedback_message = f"hemmed in: no way out for whoever walked up (again in {self._retry_at - now:.0f} s)"
            return Status.FAILURE
        near, aim = near
        r = float(np.hypot(*near))
        lim = c.profile.limits
        yaw = max(lim.head_yaw_min, min(lim.head_yaw_max, math.atan2(aim[1], aim[0])))
        away = math.atan2(-aim[1], -aim[0])
        age = self.get(keys.PERCEPTION_AGE_S, math.inf)
        turns = self.TURNS if self._turn is None else (self._turn, *self.TURNS)
        if self._turn is None:  # of the two sides, first the one with more room
            turns = tuple(sorted(turns, key=lambda a: (abs(a) != self.TURNS[0], -_room(st, away + a))))
        for turn in turns:
            cmd = Command(self.SPEED_MPS * math.cos(away + turn), self.SPEED_MPS * math.sin(away + turn), 0.0, yaw, st.head_pitch)
            safe = c.safety.filter(cmd, st, None, age, small_as_people=True)
            if math.hypot(safe.command.vx, safe.command.vy) >= 0.5 * self.SPEED_MPS:
                self._turn = turn
                break
        sent = c.robot.send(safe.command)
        self._moving = sent.moving
        self._blocked_since = None if sent.moving else (now if self._blocked_since is None else self._blocked_since)
        if self._blocked_since is not None and now - self._blocked_since >= self.BLOCKED_S:
            self._retry_at = now + self.RETRY_S
        self.bb.set(keys.COMMAND, sent)
        self.bb.set(keys.SAFETY_RULES, safe.rules)
        self.bb.set(keys.GIVING_WAY, near[None, :])
        self.feedback_message = f"someone walked up {r:.2f} m away at {math.degrees(math.atan2(near[1], near[0])):+.0f} deg: " \
            f"making way" + (f" ({', '.join(safe.rules)})" if safe.rules else "")
        return Status.RUNNING

    def _pressed(self, st: RobotState, now: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Base-frame places of the nearest echo of whoever walked up against the base and of
        their legs' middle (``LEGS_M`` round it: the direction to them, which the nearest echo of
        one leg gives 20 deg off at 0.4 m), kept ``GRACE_S`` while the lasers lose them; None
        once they are ``RELEASE_M`` away."""
        running = self.status == Status.RUNNING
        pressed = self._arrivals.pressed(st, self.RELEASE_M if running else self.PRESSED_M)
        c, s = math.cos(st.theta), math.sin(st.theta)
        if pressed is not None:
            near = pressed[int(np.argmin(np.hypot(pressed[:, 0], pressed[:, 1])))]
            aim = pressed[np.hypot(*(pressed - near).T) <= LEGS_M].mean(axis=0)
            to_odom = np.array([[c, -s], [s, c]])
            self._last = (now, np.array([st.x, st.y]) + np.stack([near, aim]) @ to_odom.T)
            return near, aim
        if not running or self._last is None or now - self._last[0] > self.GRACE_S:
            return None
        rel = (self._last[1] - np.array([st.x, st.y])) @ np.array([[c, -s], [s, c]])
        return (rel[0], rel[1]) if float(np.hypot(*rel[0])) < self.RELEASE_M else None

    def terminate(self, new_status: Status) -> None:
        if self._moving and self.c is not None and self.get(keys.TARGET) is None:
            self.c.robot.stop()  # (a target seen again: Follow has sent its command this tick)
        self._moving = False


def _room(st: RobotState, heading: float) -> float:
    """Free run (m) for the base along a base-frame heading, by the lasers' current points."""
    scan = st.obstacles
    if scan is None:
        return math.inf
    pts = scan.laser_points[np.all(np.isfinite(scan.laser_points), axis=1)]
    u = np.array([math.cos(heading), math.sin(heading)])
    along = pts @ u
    across = np.abs(pts @ np.array([-u[1], u[0]]))
    ahead = (along > 0.0) & (across < BASE_RADIUS + 0.05)
    return float(along[ahead].min() - BASE_RADIUS) if ahead.any() else math.inf
