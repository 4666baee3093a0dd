"""Blackboard keys: the one list of what the leaves share (namespace ``/follower``)."""

NAMESPACE = "/follower"

RGB_FRAME = "rgb_frame"  # follower.types.Frame | None, the frame Track used
ROBOT_STATE = "robot_state"  # RobotState read this tick
DETECTIONS = "detections"  # list[Detection]
TRACKS = "tracks"  # list[Track] confirmed and seen now
TARGET = "target"  # Track | None: the locked target if seen this tick
TARGET_ID = "target_id"  # int | None
LOST_FOR_S = "lost_for_s"  # seconds since the target was last seen (inf before the first)
LAST_SEEN = "last_seen"  # (t, box, velocity px/s) of the last sighting | None
TARGET_POSE = "target_pose"  # TargetPose | None
OBSERVATION = "observation"  # np.ndarray (8,) | None
ACTION = "action"  # np.ndarray (5,) absolute command asked by the controller | None
COMMAND = "command"  # Command actually sent
SAFETY_RULES = "safety_rules"  # tuple[str, ...] rules that changed the last command
PERCEPTION_AGE_S = "perception_age_s"  # age of the frame used this tick
SEARCH_PHASE = "search_phase"  # str: what RotateSearch is doing
SIGHTING = "sighting"  # recovery.Sighting | None: odom-frame bearing of the last sighting

ALL = (
    RGB_FRAME, ROBOT_STATE, DETECTIONS, TRACKS, TARGET, TARGET_ID, LOST_FOR_S, LAST_SEEN, TARGET_POSE,
    OBSERVATION, ACTION, COMMAND, SAFETY_RULES, PERCEPTION_AGE_S, SEARCH_PHASE, SIGHTING,
)
