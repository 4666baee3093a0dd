"""Following leaves: Track -> EstimatePose -> PolicyStep, and the always-safe StopBase."""

from __future__ import annotations

import math

import numpy as np
import py_trees
from py_trees.common import Access, Status

from follower.behaviors import keys
from follower.components import Components
from follower.control.observation import build_observation, normalised_center
from follower.types import Command, TargetPose


class Leaf(py_trees.behaviour.Behaviour):
    """Shared plumbing: a blackboard client in the follower namespace and the injected components."""

    READS: tuple[str, ...] = ()
    WRITES: tuple[str, ...] = ()

    def __init__(self, name: str | None = None) -> None:
        super().__init__(name or type(self).__name__)
        self.bb = self.attach_blackboard_client(name=self.name, namespace=keys.NAMESPACE)
        for k in self.READS:
            self.bb.register_key(key=k, access=Access.READ)
        for k in self.WRITES:
            self.bb.register_key(key=k, access=Access.WRITE)
        self.c: Components | None = None

    def setup(self, **kwargs) -> None:
        components = kwargs.get("components")
        if components is None:
            raise KeyError(f"{self.name}: setup() needs components=Components(...)")
        self.c = components

    def get(self, key: str, default=None):
        try:
            return self.bb.get(key)
        except KeyError:
            return default


class Track(Leaf):
    """Read the newest RGB frame, detect and track people, report whether the target is seen.

    [r] none  [w] rgb_frame, robot_state, detections, tracks, target, target_id, lost_for_s,
    last_seen, perception_age_s. SUCCESS when the locked target is seen in a fresh frame.
    """

    WRITES = (
        keys.RGB_FRAME, keys.ROBOT_STATE, keys.DETECTIONS, keys.TRACKS, keys.TARGET, keys.TARGET_ID,
        keys.LOST_FOR_S, keys.LAST_SEEN, keys.PERCEPTION_AGE_S,
    )

    def __init__(self, name: str = "Track") -> None:
        super().__init__(name)
        self._last_frame_seq: int | None = None
        self._last_cam: tuple[float, float] | None = None
        self._t_start: float | None = None

    def _lost_for(self, t: float) -> float:
        """Seconds since the target was seen; before the first sighting, since the tree started."""
        assert self.c is not None
        if self._t_start is None:
            self._t_start = t
        return min(self.c.tracker.target_lost_for(t), max(0.0, t - self._t_start))

    def update(self) -> Status:
        c = self.c
        assert c is not None
        robot = c.robot
        now = robot.now()
        state = robot.state()
        self.bb.set(keys.ROBOT_STATE, state)
        frame = robot.rgb.read_latest(c.profile.camera.max_frame_age_s)
        if frame is None:
            self.bb.set(keys.RGB_FRAME, None)
            self.bb.set(keys.PERCEPTION_AGE_S, math.inf)
            self.bb.set(keys.TARGET, None)
            self.bb.set(keys.TRACKS, [])
            self.bb.set(keys.DETECTIONS, [])
            lost = self._lost_for(now)
            self.bb.set(keys.LOST_FOR_S, lost)
            self.bb.set(keys.TARGET_ID, c.tracker.target_id)
            self.bb.set(keys.LAST_SEEN, c.tracker.target_last_seen())
            self.feedback_message = "no fresh camera frame"
            return Status.FAILURE
        self.bb.set(keys.RGB_FRAME, frame)
        self.bb.set(keys.PERCEPTION_AGE_S, max(0.0, frame.age(now)))
        if frame.seq != self._last_frame_seq:
            self._last_frame_seq = frame.seq
            cam = (state.theta + frame.head_yaw, frame.head_pitch)
            ego = None
            if self._last_cam is not None:
                from follower.perception.tracker import EgoMotion

                ego = EgoMotion(d_yaw=_wrap(cam[0] - self._last_cam[0]), d_pitch=cam[1] - self._last_cam[1])
            self._last_cam = cam
            dets = c.detector.detect(frame.image)
            tracks = c.tracker.update(dets, frame.image, frame.t, ego)
            self.bb.set(keys.DETECTIONS, dets)
            self.bb.set(keys.TRACKS, tracks)
        target = c.tracker.target()
        self.bb.set(keys.TARGET, target)
        self.bb.set(keys.TARGET_ID, c.tracker.target_id)
        lost = self._lost_for(frame.t)
        self.bb.set(keys.LOST_FOR_S, lost)
        self.bb.set(keys.LAST_SEEN, c.tracker.target_last_seen())
        n = len(self.get(keys.TRACKS, []) or [])
        if target is None:
            self.feedback_message = f"target {c.tracker.target_id} not seen ({n} people, lost {lost:.1f} s)"
            return Status.FAILURE
        self.feedback_message = f"target {target.track_id} of {n} people"
        return Status.SUCCESS


def _wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class EstimatePose(Leaf):
    """Target position from the depth image (homography, shrunken box, median depth).

    [r] target, robot_state  [w] target_pose. FAILURE when the depth is unusable (too close, edge).
    """

    READS = (keys.TARGET, keys.ROBOT_STATE)
    WRITES = (keys.TARGET_POSE,)

    def __init__(self, name: str = "EstimatePose") -> None:
        super().__init__(name)

    def update(self) -> Status:
        c = self.c
        assert c is not None
        target = self.get(keys.TARGET)
        if target is None:
            self.bb.set(keys.TARGET_POSE, None)
            self.feedback_message = "no target"
            return Status.FAILURE
        depth = c.robot.depth.read_latest(c.profile.camera.max_frame_age_s)
        if depth is None:
            self.bb.set(keys.TARGET_POSE, TargetPose.invalid("no fresh depth frame"))
            self.feedback_message = "no fresh depth frame"
            return Status.FAILURE
        pose = c.pose.estimate(target.box, depth.image, depth.head_yaw, depth.head_pitch)
        self.bb.set(keys.TARGET_POSE, pose)
        if not pose.valid:
            self.feedback_message = pose.reason
            return Status.FAILURE
        self.feedback_message = f"d={pose.distance:.2f} m bearing={math.degrees(pose.bearing):+.0f} deg"
        return Status.SUCCESS


class PolicyStep(Leaf):
    """Build the shared observation, ask the controller, pass the safety layer, send.

    [r] target, target_pose, tracks, robot_state, perception_age_s
    [w] observation, action, command, safety_rules
    """

    READS = (keys.TARGET, keys.TARGET_POSE, keys.TRACKS, keys.ROBOT_STATE, keys.PERCEPTION_AGE_S)
    WRITES = (keys.OBSERVATION, keys.ACTION, keys.COMMAND, keys.SAFETY_RULES)

    def __init__(self, name: str = "PolicyStep") -> None:
        super().__init__(name)
        self._last_sent: Command | None = None

    def initialise(self) -> None:
        if self.c is not None:
            self.c.controller.reset()

    def update(self) -> Status:
        c = self.c
        assert c is not None
        target = self.get(keys.TARGET)
        pose: TargetPose | None = self.get(keys.TARGET_POSE)
        state = self.get(keys.ROBOT_STATE)
        if target is None or pose is None or not pose.valid or state is None:
            self.feedback_message = "no target pose"
            return Status.FAILURE
        cam = c.profile.camera
        cx, cy = normalised_center(target.box, cam.width, cam.height)
        last = self._last_sent or Command(state.vx, state.vy, state.vtheta, state.head_yaw, state.head_pitch)
        obs = build_observation(cx, cy, pose.distance, np.array([last.vx, last.vy, last.vtheta]), np.array([state.head_yaw, state.head_pitch]))
        action = np.asarray(c.controller.act(obs), dtype=np.float64)
        cmd = Command.from_array(action) if action.shape[-1] >= 5 else Command()
        others = self._others(target)
        safe = c.safety.filter(cmd, state, pose, self.get(keys.PERCEPTION_AGE_S, math.inf), others)
        sent = c.robot.send(safe.command)
        self._last_sent = sent
        self.bb.set(keys.OBSERVATION, obs)
        self.bb.set(keys.ACTION, action)
        self.bb.set(keys.COMMAND, sent)
        self.bb.set(keys.SAFETY_RULES, safe.rules)
        rules = f" [{', '.join(safe.rules)}]" if safe.rules else ""
        self.feedback_message = f"vx={sent.vx:+.2f} vth={sent.vtheta:+.2f} yaw={sent.head_yaw:+.2f}{rules}"
        return Status.SUCCESS

    def _others(self, target) -> list[tuple[float, float]]:
        """Base-frame positions of the other people in view, so the safety layer keeps clear of them too."""
        c = self.c
        assert c is not None
        tracks = self.get(keys.TRACKS) or []
        if len(tracks) <= 1:
            return []
        depth = c.robot.depth.read_latest(c.profile.camera.max_frame_age_s)
        if depth is None:
            return []
        out = []
        for tr in tracks:
            if tr.track_id == target.track_id:
                continue
            p = c.pose.estimate(tr.box, depth.image, depth.head_yaw, depth.head_pitch)
            if p.valid:
                out.append((p.x, p.y))
        return out

    def terminate(self, new_status: Status) -> None:
        if new_status == Status.INVALID:
            self._last_sent = None


class StopBase(Leaf):
    """Zero base velocity, head held: the always-safe action.

    [r] robot_state  [w] command
    """

    READS = (keys.ROBOT_STATE,)
    WRITES = (keys.COMMAND,)

    def __init__(self, name: str = "StopBase", reason: str = "idle") -> None:
        super().__init__(name)
        self.reason = reason

    def head_yaw(self, state) -> tuple[float, str]:
        """Where the head looks while the base is stopped, and a note for the feedback: held."""
        return state.head_yaw, ""

    def update(self) -> Status:
        c = self.c
        assert c is not None
        st = self.get(keys.ROBOT_STATE) or c.robot.state()
        yaw, note = self.head_yaw(st)
        sent = c.robot.send(Command(0.0, 0.0, 0.0, yaw, st.head_pitch))
        self.bb.set(keys.COMMAND, sent)
        self.feedback_message = f"base stopped ({self.reason}){note}"
        return Status.SUCCESS
