"""Blackboard keys: the one list of what the leaves share (namespace ``/follower``)."""

import py_trees

NAMESPACE = "/follower"

TICK = "tick"  # int: index of this tick, written by Track (the first leaf ticked on every tick)
RGB_FRAME = "rgb_frame"  # follower.types.Frame | None, the frame Track used
ROBOT_STATE = "robot_state"  # RobotState read this tick
DETECTIONS = "detections"  # list[Detection], each with its odometry-frame xy from depth (or None)
TRACKS = "tracks"  # list[Track] confirmed and seen now, each with its odometry-frame xy (or None)
TARGET = "target"  # Track | None: the locked target if seen this tick
TARGET_ID = "target_id"  # int | None
LOST_FOR_S = "lost_for_s"  # seconds since the target was last seen (inf before the first)
LAST_SEEN = "last_seen"  # (t, box, velocity px/s) of the last sighting | None
AMBIGUITY = "ambiguity"  # tracker's Ambiguity | None: target lost, 2+ look-alikes it cannot tell apart
AMBIGUOUS_FOR_S = "ambiguous_for_s"  # seconds the ambiguity has lasted | None when there is none
OTHERS = "others"  # list[(x, y)] base-frame positions of the people in view who are not the target
TARGET_POSE = "target_pose"  # TargetPose | None (None when the target is not seen this tick)
OBSERVATION = "observation"  # np.ndarray (8,) | None
ACTION = "action"  # np.ndarray (5,) absolute command asked by the controller | None
COMMAND = "command"  # Command actually sent
SAFETY_RULES = "safety_rules"  # tuple[str, ...] rules that changed the last command
PERCEPTION_AGE_S = "perception_age_s"  # age of the frame used this tick
SEARCH_PHASE = "search_phase"  # str: what RotateSearch is doing
SIGHTING = "sighting"  # search.Sighting | None: odom-frame bearing of the last sighting
GOAL = "goal"  # trail.Goal | None: where PolicyStep steers the base (the person, or a trail point)
TRAIL = "trail"  # list[(x, y)] | None: the person's recent odometry-frame positions (FollowTrail)
WALLS = "walls"  # np.ndarray (N, 2) | None: laser points FollowTrail remembers (odometry frame, no people)
HELPER = "helper"  # recovery.Answer | None: who touched the head, as the lasers and camera tell (WaitForHeadTouch, after the touch)
GIVING_WAY = "giving_way"  # np.ndarray (N, 2) | None: base-frame echoes of whoever GiveWay backs away from, this tick

ALL = (
    TICK, RGB_FRAME, ROBOT_STATE, DETECTIONS, TRACKS, TARGET, TARGET_ID, LOST_FOR_S, LAST_SEEN, AMBIGUITY,
    AMBIGUOUS_FOR_S, OTHERS, TARGET_POSE, OBSERVATION, ACTION, COMMAND, SAFETY_RULES, PERCEPTION_AGE_S,
    SEARCH_PHASE, SIGHTING, GOAL, TRAIL, WALLS, HELPER, GIVING_WAY,
)


def clear_namespace() -> None:
    """Remove every ``/follower`` value from py_trees' process-global blackboard (clients stay)."""
    storage = py_trees.blackboard.Blackboard.storage
    for key in [k for k in storage if k.startswith(NAMESPACE + "/")]:
        del storage[key]
