"""Recovery leaves: RotateSearch, then Speak -> WaitForHeadTouch -> Retarget.

Time limits use the robot's clock (``robot.now()``), not py_trees' ``Timeout`` decorator, which
reads the wall clock: in simulation time is stepped by the program, and a run must behave the
same at 10x real time as at 1x.
"""

from __future__ import annotations

import math

from py_trees.common import Status

from follower.behaviors import keys
from follower.behaviors.follow import Leaf
from follower.types import Command


class RotateSearch(Leaf):
    """Turn head, then base, toward where the target was last seen; sweep the rest of the circle.

    Only the *same* person ends the search: re-acquisition is the tracker's target lock
    (appearance gallery), so a newcomer in view does not count. SUCCESS when the target is seen,
    FAILURE after ``timeout_s`` or a full turn. [r] target, last_seen, robot_state
    [w] command, search_phase
    """

    READS = (keys.TARGET, keys.LAST_SEEN, keys.ROBOT_STATE)
    WRITES = (keys.COMMAND, keys.SEARCH_PHASE)
    HEAD_SWEEP = 1.4  # rad: how far the head looks to the side before the base turns
    HEAD_TIME_S = 1.2

    def __init__(self, name: str = "RotateSearch", speed: float = 0.6, timeout_s: float = 15.0, head_first: bool = True) -> None:
        super().__init__(name)
        self.speed = speed
        self.timeout_s = timeout_s
        self.head_first = head_first
        self.direction = 1.0
        self._t0 = 0.0
        self._theta0 = 0.0
        self._turned = 0.0
        self._last_theta = 0.0

    def initialise(self) -> None:
        c = self.c
        assert c is not None
        st = c.robot.state()
        self._t0 = c.robot.now()
        self._last_theta = st.theta
        self._turned = 0.0
        self.direction = self._side(st.head_yaw)
        self.bb.set(keys.SEARCH_PHASE, "head")

    def _side(self, head_yaw: float) -> float:
        """+1 = left. From where the target was last seen in the image and where it was heading."""
        last = self.get(keys.LAST_SEEN)
        width = self.c.profile.camera.width if self.c else 320
        if last is None:
            return 1.0 if head_yaw >= 0 else -1.0
        _t, box, vel = last
        u = (box[0] + box[2]) / 2.0 - width / 2.0
        score = u + 0.7 * vel[0]  # px; heading counts: 0.7 s of image motion
        if abs(score) < 5.0:
            return 1.0 if head_yaw >= 0 else -1.0
        return -1.0 if score > 0 else 1.0  # right in the image = to the robot's right

    def update(self) -> Status:
        c = self.c
        assert c is not None
        if self.get(keys.TARGET) is not None:
            self.feedback_message = "target re-acquired"
            return Status.SUCCESS
        now = c.robot.now()
        st = c.robot.state()
        self._turned += abs(math.remainder(st.theta - self._last_theta, 2 * math.pi))
        self._last_theta = st.theta
        elapsed = now - self._t0
        if elapsed > self.timeout_s or self._turned > 2 * math.pi + 0.3:
            c.robot.stop()
            self.feedback_message = f"not found after {elapsed:.1f} s, {math.degrees(self._turned):.0f} deg"
            return Status.FAILURE
        yaw_goal = self.direction * self.HEAD_SWEEP
        if self.head_first and elapsed < self.HEAD_TIME_S:
            cmd = Command(0.0, 0.0, 0.0, yaw_goal, 0.0)
            phase = "head"
        else:
            # head leads the turn a little, base rotates
            cmd = Command(0.0, 0.0, self.direction * self.speed, self.direction * 0.5, 0.0)
            phase = "base"
        sent = c.robot.send(cmd)
        self.bb.set(keys.COMMAND, sent)
        self.bb.set(keys.SEARCH_PHASE, phase)
        side = "left" if self.direction > 0 else "right"
        self.feedback_message = f"searching {side} ({phase}), {elapsed:.1f}/{self.timeout_s:.0f} s"
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        if self.c is not None and new_status != Status.SUCCESS:
            self.c.robot.stop()


class Speak(Leaf):
    """Say the profile's request for help; never waits for the speech to finish. [w] none"""

    def __init__(self, name: str = "Speak", text: str = "") -> None:
        super().__init__(name)
        self.text = text

    def update(self) -> Status:
        assert self.c is not None
        self.c.robot.stop()
        self.c.robot.say(self.text)
        self.feedback_message = f'said "{self.text}"'
        return Status.SUCCESS


class WaitForHeadTouch(Leaf):
    """Wait, base stopped, until the head is touched and someone is in view, or ``timeout_s``.

    [r] tracks
    """

    READS = (keys.TRACKS,)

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
        c.robot.stop()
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
