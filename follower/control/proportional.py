"""The proportional baseline that simpler person-followers use (kept to measure PPO against).

Head: turn toward the target so it stays centred. Base: rotate to bring the head back to
straight ahead (the body follows the gaze), drive forward/back in proportion to the distance
error. Gains come from the profile.
"""

from __future__ import annotations

import numpy as np

from follower.config import ControllerConfig, DistanceConfig, LimitsConfig
from follower.control.base import Controller
from follower.types import CameraInfo


class ProportionalController(Controller):
    name = "proportional"

    def __init__(self, cfg: ControllerConfig, distances: DistanceConfig, limits: LimitsConfig, camera: CameraInfo) -> None:
        self.cfg = cfg
        self.distances = distances
        self.limits = limits
        self.half_hfov = np.radians(camera.hfov_deg) / 2.0
        self.half_vfov = np.radians(camera.vfov_deg) / 2.0

    def act(self, obs: np.ndarray) -> np.ndarray:
        cx, cy, d, _vx, _vy, _vth, yaw, pitch = (float(v) for v in obs[:8])
        # bearing of the target relative to the head, from the normalised image position
        rel_yaw = -np.arctan(cx * np.tan(self.half_hfov))
        rel_pitch = np.arctan(cy * np.tan(self.half_vfov))
        head_yaw = yaw + self.cfg.k_head * rel_yaw
        head_pitch = pitch + 0.5 * self.cfg.k_head * rel_pitch
        bearing = yaw + rel_yaw  # target direction in the base frame
        vtheta = self.cfg.k_bearing * bearing
        err = d - self.distances.desired_m
        vx = self.cfg.k_distance * err * max(0.0, np.cos(bearing))
        lim = self.limits
        return np.array(
            [
                np.clip(vx, -lim.max_vx, lim.max_vx),
                0.0,
                np.clip(vtheta, -lim.max_vtheta, lim.max_vtheta),
                np.clip(head_yaw, lim.head_yaw_min, lim.head_yaw_max),
                np.clip(head_pitch, lim.head_pitch_min, lim.head_pitch_max),
            ]
        )
