"""What the tree's leaves reach, built once from the profile and injected through ``setup()``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Protocol

from follower.config import Profile
from follower.control.base import Controller
from follower.control.safety import SafetyFilter
from follower.hw.base import Robot
from follower.types import Detection, TargetPose, Track


class DetectorLike(Protocol):
    def detect(self, image: Any) -> list[Detection]: ...


class TrackerLike(Protocol):
    target_id: int | None

    def update(self, detections: list[Detection], image: Any, t: float, ego: Any = None) -> list[Track]: ...
    def target(self) -> Track | None: ...
    def lock(self, track_id: int) -> None: ...
    def lock_most_central(self) -> Track | None: ...
    def release(self) -> None: ...
    def target_lost_for(self, t: float) -> float: ...
    def target_last_seen(self) -> Any: ...
    def ambiguity(self) -> Any:
        """An Ambiguity (candidates, since_t, reason) while the target is lost among look-alikes
        the tracker cannot tell apart, else None."""
        ...
    def looked_around(self) -> None:
        """The search's gaze has swept the circle: choose among everyone seen during the loss."""
        ...
    def asked_for_help(self) -> None:
        """The robot is asking for help: nobody is taken on their own until the head touch."""
        ...
    def chosen_candidate(self) -> tuple[float, float] | None:
        """Odometry-frame position of whoever the look around chose, for the search to turn to."""
        ...
    def poorly_seen(self) -> list[tuple[float, float]]:
        """Odometry-frame positions of people seen only cut by the image border who keep the look
        around from choosing, for the search to take a closer look at."""
        ...


class PoseLike(Protocol):
    def estimate(self, box: Any, depth_image: Any, head_yaw: float, head_pitch: float) -> TargetPose: ...


class NoDetector:
    """Used with the oracle tracker, which reads boxes from the simulator instead."""

    name = "none (oracle)"

    def detect(self, image: Any) -> list[Detection]:
        return []


@dataclass
class Components:
    profile: Profile
    robot: Robot
    detector: DetectorLike
    tracker: TrackerLike
    pose: PoseLike
    controller: Controller
    safety: SafetyFilter
