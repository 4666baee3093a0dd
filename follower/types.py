"""Data that crosses layers: plain, typed, immutable where possible.

Conventions used everywhere in the project:

* Robot base frame: x forward, y left, z up, origin on the floor under the base centre.
* Angles in radians; head yaw positive to the left, head pitch positive *down* (NAOqi convention).
* Image boxes are ``(x1, y1, x2, y2)`` in pixels of the image they were detected in.
* Times are seconds on the robot's clock (sim time in simulation).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Command:
    """Base velocity in the base frame plus absolute head angle targets."""

    vx: float = 0.0
    vy: float = 0.0
    vtheta: float = 0.0
    head_yaw: float = 0.0
    head_pitch: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.vx, self.vy, self.vtheta, self.head_yaw, self.head_pitch], dtype=np.float64)

    @classmethod
    def from_array(cls, a: np.ndarray) -> Command:
        return cls(*(float(v) for v in a[:5]))

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.as_array())))

    @property
    def moving(self) -> bool:
        return abs(self.vx) > 1e-6 or abs(self.vy) > 1e-6 or abs(self.vtheta) > 1e-6


@dataclass(frozen=True)
class RobotState:
    """What the robot reports about itself: measured velocities, head angles, odometry."""

    t: float
    vx: float = 0.0
    vy: float = 0.0
    vtheta: float = 0.0
    head_yaw: float = 0.0
    head_pitch: float = 0.0
    x: float = 0.0  # odometry pose in the world/odom frame
    y: float = 0.0
    theta: float = 0.0


@dataclass(frozen=True)
class CameraInfo:
    """Pinhole intrinsics of one camera plus its name (``top`` RGB, ``depth``)."""

    name: str
    width: int
    height: int
    hfov_deg: float
    vfov_deg: float

    @property
    def fx(self) -> float:
        return self.width / 2.0 / np.tan(np.radians(self.hfov_deg) / 2.0)

    @property
    def fy(self) -> float:
        return self.height / 2.0 / np.tan(np.radians(self.vfov_deg) / 2.0)

    @property
    def cx(self) -> float:
        return self.width / 2.0

    @property
    def cy(self) -> float:
        return self.height / 2.0

    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class Frame:
    """One camera image with its capture time and the head angles at capture.

    ``image`` is H×W×3 uint8 RGB for the top camera and H×W float32 metres for the depth
    camera (0 or NaN = no measurement).
    """

    image: np.ndarray
    t: float
    seq: int
    camera: str
    head_yaw: float = 0.0
    head_pitch: float = 0.0

    def age(self, now: float) -> float:
        return now - self.t


@dataclass(frozen=True)
class Detection:
    """A person found in one RGB image; ``xy`` is filled by the Track leaf from the depth image.

    ``xy``: the person's odometry-frame position (m), from the same pose estimate that
    EstimatePose makes for the target, or None when the depth gave nothing usable. The tracker
    gates association on it (a look-alike 2 m away from where the target can be is not the target).
    """

    box: tuple[float, float, float, float]
    score: float
    xy: tuple[float, float] | None = None

    @property
    def center(self) -> tuple[float, float]:
        x1, y1, x2, y2 = self.box
        return (x1 + x2) / 2.0, (y1 + y2) / 2.0

    @property
    def height(self) -> float:
        return self.box[3] - self.box[1]


@dataclass(frozen=True)
class Track:
    """A tracked person in the current RGB image."""

    track_id: int
    box: tuple[float, float, float, float]
    score: float = 1.0
    confirmed: bool = True
    time_since_update: int = 0  # frames since last matched detection (0 = seen this frame)
    velocity: tuple[float, float] = (0.0, 0.0)  # box centre velocity, px per second
    xy: tuple[float, float] | None = None  # odometry-frame position of the matched detection, m

    @property
    def center(self) -> tuple[float, float]:
        x1, y1, x2, y2 = self.box
        return (x1 + x2) / 2.0, (y1 + y2) / 2.0


@dataclass(frozen=True)
class TargetPose:
    """The followed person's position in the robot base frame, or why it is unknown."""

    valid: bool
    distance: float = float("nan")  # horizontal distance from the base centre, m
    x: float = float("nan")
    y: float = float("nan")
    z: float = float("nan")
    reason: str = ""  # filled when not valid
    valid_pixels: int = 0

    @property
    def bearing(self) -> float:
        """Angle of the target in the base frame (0 = straight ahead, positive left)."""
        return float(np.arctan2(self.y, self.x))

    @classmethod
    def invalid(cls, reason: str, valid_pixels: int = 0) -> TargetPose:
        return cls(valid=False, reason=reason, valid_pixels=valid_pixels)


@dataclass
class PersonTruth:
    """Simulator ground truth about one person (used by the oracle and by evaluations)."""

    person_id: int
    x: float  # world frame
    y: float
    yaw: float
    height: float
    box: tuple[float, float, float, float] | None = None  # visible box in the top camera, if any
    visible_fraction: float = 0.0
    base_xy: tuple[float, float] = (0.0, 0.0)  # position in the robot base frame
    is_target: bool = False
    extra: dict = field(default_factory=dict)
