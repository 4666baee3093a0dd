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
    obstacles: ObstacleScan | None = None  # the base's range sensors; None where a backend has none


# Pepper's base range sensors, in the base frame (x forward, y left): origin (x, y), height z and
# the direction each faces (rad), from Aldebaran's "Pepper - Lasers" / "Pepper - Sonars" pages
# (positions relative to KneePitch, taken 0.334 m above the floor). Three horizontal laser line
# scanners ("surroundings": Front, Left, Right), 60 deg wide, 15 segments each (Seg01 on the
# laser's right, counter-clockwise); two sonars with a 60 deg cone; three bumpers.
LASERS: dict[str, tuple[float, float, float, float]] = {
    "Front": (0.1296, -0.0270, 0.034, 0.0),
    "Left": (-0.0860, 0.1010, 0.034, np.pi / 2),
    "Right": (-0.0860, -0.1010, 0.034, -np.pi / 2),
}
LASER_FOV = np.radians(60.0)
LASER_SEGMENTS = 15
LASER_RANGE_M = (0.1, 3.0)  # nearer reads as the minimum, farther as nothing
SONARS: dict[str, tuple[float, float, float, float]] = {
    "Front": (0.0699, 0.0, 0.232, 0.0),
    "Back": (-0.0718, 0.0, 0.281, np.pi),
}
SONAR_CONE = np.radians(60.0)
SONAR_RANGE_M = (0.15, 5.0)
BUMPERS = ("FrontLeft", "FrontRight", "Back")  # pressed when the base touches something in that sector


def laser_segment_angles() -> np.ndarray:
    """Direction of each of a laser's 15 segments relative to the way it faces (rad, Seg01 first)."""
    step = LASER_FOV / LASER_SEGMENTS
    return -LASER_FOV / 2 + step * (np.arange(LASER_SEGMENTS) + 0.5)


@dataclass(frozen=True, eq=False)
class ObstacleScan:
    """One reading of the base's range sensors: walls, furniture and people's legs alike
    (:mod:`follower.perception.echoes` tells which are people).

    ``laser_points``: (45, 2) base-frame points, Front Seg01..15, then Left, then Right; NaN
    where a segment saw nothing in range (what NAOqi's ``.../LaserSensor/<Side>/Horizontal/SegNN/
    {X,Y}/Sensor/Value`` give, moved into the base frame). ``laser_ranges``: the same as
    distances from each laser's origin (inf = nothing). Sonars: metres, inf = nothing in range.
    """

    t: float
    laser_points: np.ndarray
    laser_ranges: np.ndarray
    sonar_front: float = float("inf")
    sonar_back: float = float("inf")
    bumpers: tuple[bool, bool, bool] = (False, False, False)  # FrontLeft, FrontRight, Back

    def laser(self, side: str) -> np.ndarray:
        """The 15 points of one laser ("Front", "Left", "Right")."""
        i = list(LASERS).index(side)
        return self.laser_points[i * LASER_SEGMENTS : (i + 1) * LASER_SEGMENTS]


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
    xy_velocity: tuple[float, float] | None = None  # odometry-frame velocity from depth, m/s (None: too few fixes)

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
