"""Following leaves: Track -> EstimatePose -> PolicyStep, and the always-safe StopBase.

NoteSighting, which Follow runs between Track and EstimatePose, lives with the recovery leaves
that read what it notes (recovery.py).
"""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np
import py_trees
from py_trees.common import Access, Status

from follower.behaviors import keys
from follower.components import Components
from follower.control.action import keep_in_view
from follower.control.observation import build_observation, normalised_center
from follower.geometry import base_to_world, world_to_base, wrap_angle
from follower.types import Command, Frame, RobotState, TargetPose
from follower.types import Track as TrackT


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

    On a new frame it also reads the depth frame once and gives every detection its odometry-frame
    position (``Detection.xy``) before the tracker sees them (the tracker gates on it), fills the
    tracks that carry none, and writes the other people's base-frame positions for the safety
    layer (everyone detected with a depth position but the target, tracked yet or not). It runs
    first on every tick, so it also clears the per-tick outputs (target_pose, observation, action,
    safety_rules): a leaf not ticked this tick leaves no value behind.

    [r] none  [w] tick, rgb_frame, robot_state, detections, tracks, target, target_id, lost_for_s,
    last_seen, perception_age_s, ambiguity, ambiguous_for_s, others, target_pose, observation,
    action, safety_rules, giving_way. SUCCESS when the locked target is seen in a fresh frame.
    """

    PER_TICK = (keys.TARGET_POSE, keys.OBSERVATION, keys.ACTION, keys.SAFETY_RULES, keys.GIVING_WAY)
    SAME_DETECTION_M = 0.2  # a detection this near a track's position is that track's person
    WRITES = (
        keys.TICK, keys.RGB_FRAME, keys.ROBOT_STATE, keys.DETECTIONS, keys.TRACKS, keys.TARGET, keys.TARGET_ID,
        keys.LOST_FOR_S, keys.LAST_SEEN, keys.PERCEPTION_AGE_S, keys.AMBIGUITY, keys.AMBIGUOUS_FOR_S, keys.OTHERS,
        *PER_TICK,
    )

    def __init__(self, name: str = "Track") -> None:
        super().__init__(name)
        self._tick = -1
        self._last_frame_seq: int | None = None
        self._last_cam: tuple[float, float] | None = None
        self._t_start: float | None = None
        self._tracks: dict[int, TrackT] = {}  # this frame's tracks by id, with xy filled
        self._ego_motion: Any = None

    def setup(self, **kwargs) -> None:
        super().setup(**kwargs)
        # lazy: the tracker module pulls filterpy and scipy; `follower tree` builds the tree without them
        from follower.perception.tracker import EgoMotion

        self._ego_motion = EgoMotion

    def _seconds_lost(self, t: float) -> float:
        """Seconds since the target was seen; before the first sighting, since the tree started."""
        assert self.c is not None
        if self._t_start is None:
            self._t_start = t
        return min(self.c.tracker.target_lost_for(t), max(0.0, t - self._t_start))

    def update(self) -> Status:
        c = self.c
        assert c is not None
        self._tick += 1
        self.bb.set(keys.TICK, self._tick)
        for k in self.PER_TICK:
            self.bb.set(k, None)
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
            self.bb.set(keys.OTHERS, [])
            self._tracks = {}
            lost = self._seconds_lost(now)
            self.bb.set(keys.LOST_FOR_S, lost)
            self.bb.set(keys.TARGET_ID, c.tracker.target_id)
            self.bb.set(keys.LAST_SEEN, c.tracker.target_last_seen())
            self._note_ambiguity(now)
            self.feedback_message = "no fresh camera frame"
            return Status.FAILURE
        self.bb.set(keys.RGB_FRAME, frame)
        self.bb.set(keys.PERCEPTION_AGE_S, max(0.0, frame.age(now)))
        if frame.seq != self._last_frame_seq:
            self._last_frame_seq = frame.seq
            self._perceive(frame, state)
        det_age = getattr(c.tracker, "detection_age_s", None)  # detector.async: the boxes are older than the frame
        if callable(det_age):
            self.bb.set(keys.PERCEPTION_AGE_S, max(0.0, frame.age(now), det_age(now)))
        target = c.tracker.target()
        if target is not None:
            target = self._tracks.get(target.track_id, target)
        self.bb.set(keys.TARGET, target)
        self.bb.set(keys.TARGET_ID, c.tracker.target_id)
        lost = self._seconds_lost(frame.t)
        self.bb.set(keys.LOST_FOR_S, lost)
        self.bb.set(keys.LAST_SEEN, c.tracker.target_last_seen())
        amb = self._note_ambiguity(frame.t)
        n = len(self.get(keys.TRACKS, []) or [])
        if target is None:
            why = f"; {getattr(amb, 'reason', '') or 'cannot tell'}" if amb is not None else ""
            self.feedback_message = f"target {c.tracker.target_id} not seen ({n} people, lost {lost:.1f} s){why}"
            return Status.FAILURE
        self.feedback_message = f"target {target.track_id} of {n} people"
        return Status.SUCCESS

    def _perceive(self, frame: Frame, state: RobotState) -> None:
        """Detect, place each detection with the depth frame, track; once per new frame."""
        c = self.c
        assert c is not None
        cam = (state.theta + frame.head_yaw, frame.head_pitch)
        turned = (float(wrap_angle(cam[0] - self._last_cam[0])), cam[1] - self._last_cam[1]) if self._last_cam is not None else (0.0, 0.0)
        ego = self._ego_motion(d_yaw=turned[0], d_pitch=turned[1], origin=(state.x, state.y))  # the base's place: the camera's, to a few cm
        self._last_cam = cam
        dets = c.detector.detect(frame.image)
        depth = c.robot.depth.read_latest(c.profile.camera.max_frame_age_s)
        if depth is not None:
            dets = [replace(d, xy=self._odom_xy(d.box, depth, state)) for d in dets]
        tracks = c.tracker.update(dets, frame.image, frame.t, ego)
        if depth is not None:  # a tracker that does not carry its detection's xy (the oracle)
            tracks = [tr if tr.xy is not None else replace(tr, xy=self._odom_xy(tr.box, depth, state)) for tr in tracks]
        self._tracks = {tr.track_id: tr for tr in tracks}
        tid = c.tracker.target_id
        target_xy = [tr.xy for tr in tracks if tr.track_id == tid and tr.xy is not None]
        # for the safety layer everyone detected counts, not only the confirmed tracks: a crosser
        # stepping into view is a tentative track for its first frames, and in front of the base
        others_xy = [tr.xy for tr in tracks if tr.track_id != tid and tr.xy is not None]
        for d in dets:
            if d.xy is not None and all(math.dist(d.xy, p) > self.SAME_DETECTION_M for p in target_xy + others_xy):
                others_xy.append(d.xy)
        others = [world_to_base(x - state.x, y - state.y, state.theta) for x, y in others_xy]
        self.bb.set(keys.DETECTIONS, dets)
        self.bb.set(keys.TRACKS, tracks)
        self.bb.set(keys.OTHERS, others)

    def _odom_xy(self, box, depth: Frame, state: RobotState) -> tuple[float, float] | None:
        assert self.c is not None
        p = self.c.pose.estimate(box, depth.image, depth.head_yaw, depth.head_pitch)
        if not (p.valid and math.isfinite(p.x) and math.isfinite(p.y)):
            return None
        dx, dy = base_to_world(p.x, p.y, state.theta)
        return state.x + dx, state.y + dy

    def _note_ambiguity(self, t: float) -> Any:
        """The tracker's ambiguity (target lost among look-alikes), if it reports one."""
        assert self.c is not None
        amb = self.c.tracker.ambiguity()
        self.bb.set(keys.AMBIGUITY, amb)
        since = getattr(amb, "since_t", t)
        self.bb.set(keys.AMBIGUOUS_FOR_S, None if amb is None else max(0.0, t - float(since)))
        return amb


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

    The controller is reset when following starts (the previous tick did not follow), not on
    every tick: py_trees re-initialises a behaviour that returned SUCCESS on each tick, so
    ``initialise`` cannot tell a new start from the next step.

    The observation's velocities are the last command this leaf sent while following, as in
    training (the kinematic env feeds back its own last command); when following starts, the
    measured ones. (Reading the blackboard's ``command`` instead, which a stop or a search may
    have written, lost the person in scenario 1: in range 0.72 against 1.00.)

    Where FollowTrail found the straight line to the person blocked (``goal.via_trail``), the
    base's motion is the controller's answer for the goal point instead: the same 8-d state with
    the goal in the target's place (straight ahead of a head turned to it, at the distance left
    to walk along the trail); the head's command stays the one for the person.

    With ``controller.keep_in_view`` below 1, whatever the controller asks, the head's command
    keeps the person within that share of the half image width of the centre (rule
    ``keep_in_view``); 1, the default, leaves the controller's head command as it is.

    [r] tick, target, target_pose, goal, others, robot_state, perception_age_s
    [w] observation, action, command, safety_rules
    """

    READS = (keys.TICK, keys.TARGET, keys.TARGET_POSE, keys.GOAL, keys.OTHERS, keys.ROBOT_STATE, keys.PERCEPTION_AGE_S)
    WRITES = (keys.OBSERVATION, keys.ACTION, keys.COMMAND, keys.SAFETY_RULES)

    def __init__(self, name: str = "PolicyStep") -> None:
        super().__init__(name)
        self._followed_at: int | None = None  # the tick this leaf last sent a command
        self._last_sent: Command | None = None

    def update(self) -> Status:
        c = self.c
        assert c is not None
        target = self.get(keys.TARGET)
        pose: TargetPose | None = self.get(keys.TARGET_POSE)
        state = self.get(keys.ROBOT_STATE)
        if target is None or pose is None or not pose.valid or state is None:
            self.feedback_message = "no target pose"
            return Status.FAILURE
        tick = self.get(keys.TICK)
        if self._followed_at is None or tick != self._followed_at + 1:  # following starts (again)
            c.controller.reset()
            self._last_sent = None
        cam = c.profile.camera
        cx, cy = normalised_center(target.box, cam.width, cam.height)
        last = self._last_sent or Command(state.vx, state.vy, state.vtheta, state.head_yaw, state.head_pitch)
        obs = build_observation(cx, cy, pose.distance, np.array([last.vx, last.vy, last.vtheta]), np.array([state.head_yaw, state.head_pitch]))
        action = np.asarray(c.controller.act(obs), dtype=np.float64)
        goal = self.get(keys.GOAL)
        if goal is not None and goal.via_trail and action.shape[-1] >= 5:
            lim = c.profile.limits
            toward = build_observation(0.0, cy, goal.distance, np.array([last.vx, last.vy, last.vtheta]),
                                       np.array([float(np.clip(goal.bearing, lim.head_yaw_min, lim.head_yaw_max)), state.head_pitch]))
            action = np.concatenate([np.asarray(c.controller.act(toward), dtype=np.float64)[:3], action[3:]])
        cmd = Command.from_array(action) if action.shape[-1] >= 5 else Command()
        yaw = keep_in_view(cmd.head_yaw, cx, state.head_yaw, math.radians(cam.rgb_hfov_deg), c.profile.controller.keep_in_view)
        in_view = ("keep_in_view",) if abs(yaw - cmd.head_yaw) > 1e-9 else ()
        cmd = replace(cmd, head_yaw=yaw)
        others = self.get(keys.OTHERS) or []
        safe = c.safety.filter(cmd, state, pose, self.get(keys.PERCEPTION_AGE_S, math.inf), others)
        sent = c.robot.send(safe.command)
        self._followed_at = tick
        self._last_sent = sent
        self.bb.set(keys.OBSERVATION, obs)
        self.bb.set(keys.ACTION, action)
        self.bb.set(keys.COMMAND, sent)
        self.bb.set(keys.SAFETY_RULES, in_view + safe.rules)
        rules = f" [{', '.join(in_view + safe.rules)}]" if in_view or safe.rules else ""
        self.feedback_message = f"vx={sent.vx:+.2f} vth={sent.vtheta:+.2f} yaw={sent.head_yaw:+.2f}{rules}"
        return Status.SUCCESS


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
