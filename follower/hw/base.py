"""Robot and Camera interfaces (LeRobot-style: connect/disconnect, commands return what was sent)."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np

from follower.config import LimitsConfig
from follower.types import CameraInfo, Command, Frame, RobotState


class Camera(ABC):
    """A camera whose frames are produced continuously; readers never wait for the robot."""

    info: CameraInfo

    @abstractmethod
    def read_latest(self, max_age_s: float | None = None) -> Frame | None:
        """The newest frame, or ``None`` if there is none or it is older than ``max_age_s``."""


class SpeechHandle(ABC):
    @abstractmethod
    def done(self) -> bool: ...


class Robot(ABC):
    """A Pepper-type robot: omnidirectional base, two-axis head, two cameras, speech, head touch."""

    limits: LimitsConfig

    @abstractmethod
    def connect(self) -> None: ...

    @abstractmethod
    def disconnect(self) -> None:
        """Stop the base, release the robot. Safe to call twice."""

    @property
    @abstractmethod
    def rgb(self) -> Camera: ...

    @property
    @abstractmethod
    def depth(self) -> Camera: ...

    @abstractmethod
    def now(self) -> float:
        """Current time on the robot's clock (sim time in simulation)."""

    @abstractmethod
    def _send(self, cmd: Command) -> None:
        """Backend-specific: deliver an already clipped command."""

    @abstractmethod
    def stop(self) -> None:
        """Zero base velocity immediately (head stays where it is)."""

    @abstractmethod
    def state(self) -> RobotState:
        """Velocities, head angles, odometry and, where the backend has them, the base's range
        sensors (``obstacles``: lasers, sonars, bumpers; None otherwise, and the safety layer's
        obstacle rule then has nothing to act on)."""

    @abstractmethod
    def say(self, text: str) -> SpeechHandle:
        """Start speaking; never blocks."""

    @abstractmethod
    def head_touched(self) -> bool:
        """True once per touch since the last call (latched)."""

    def clip(self, cmd: Command) -> Command:
        """Clip to the velocity and head limits; non-finite values become zero motion."""
        lim = self.limits
        a = cmd.as_array()
        if not np.all(np.isfinite(a)):
            st = self.state()
            return Command(0.0, 0.0, 0.0, st.head_yaw, st.head_pitch)
        return Command(
            vx=float(np.clip(a[0], -lim.max_vx, lim.max_vx)),
            vy=float(np.clip(a[1], -lim.max_vy, lim.max_vy)),
            vtheta=float(np.clip(a[2], -lim.max_vtheta, lim.max_vtheta)),
            head_yaw=float(np.clip(a[3], lim.head_yaw_min, lim.head_yaw_max)),
            head_pitch=float(np.clip(a[4], lim.head_pitch_min, lim.head_pitch_max)),
        )

    def send(self, cmd: Command) -> Command:
        """Clip and send; returns what was actually sent."""
        sent = self.clip(cmd)
        self._send(sent)
        return sent
