"""The ground floor of geometry: Pepper's kinematics, the simulated body, angles and frames.

Used by the simulated robot (to place its cameras), by the pose estimator (to turn a pixel and a
depth into a point in the base frame) and by the kinematic training environment (to project the
person into the image). Numbers follow Pepper's public kinematics, rounded to the millimetre.

Frames: base (x forward, y left, z up, on the floor); head (same axes after yaw about z, then
pitch about y, positive pitch looks *down*); camera optical (X right, Y down, Z forward).
"""

from __future__ import annotations

import numpy as np

# Head yaw/pitch joints (taken co-located) in the base frame.
NECK = np.array([-0.038, 0.0, 1.02])
# Camera origins in the head frame.
CAMERA_OFFSETS = {
    "top": np.array([0.0868, 0.0, 0.0631]),  # forehead
    "depth": np.array([0.0514, 0.0350, 0.0000]),  # left eye: differs from "top" by ~8 cm
}
ROBOT_HEIGHT = 1.21
BASE_RADIUS = 0.25  # footprint used for collisions

# The person model (shared by the simulator, the training envs, the oracle and the evaluations):
# distances are measured to the body's front surface, this far in front of its vertical axis.
BODY_HALF_DEPTH = 0.12
# A person counts as in view when at least this many of their pixels are in the top camera.
MIN_VISIBLE_PIXELS = 150

# optical (X right, Y down, Z forward) -> head (x fwd, y left, z up)
_OPT_TO_HEAD = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def wrap_angle(a):
    """Angle(s) wrapped to [-pi, pi); works on floats and numpy arrays alike."""
    return (a + np.pi) % (2.0 * np.pi) - np.pi


def world_to_base(dx: float, dy: float, theta: float) -> tuple[float, float]:
    """An odometry-frame offset ``(dx, dy)`` seen from a base heading ``theta``."""
    c, s = np.cos(theta), np.sin(theta)
    return float(c * dx + s * dy), float(-s * dx + c * dy)


def base_to_world(x: float, y: float, theta: float) -> tuple[float, float]:
    """A base-frame offset ``(x, y)`` rotated into the odometry frame (add the base position)."""
    c, s = np.cos(theta), np.sin(theta)
    return float(c * x - s * y), float(s * x + c * y)


def rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def head_rotation(head_yaw: float, head_pitch: float) -> np.ndarray:
    """Rotation head -> base."""
    return rot_z(head_yaw) @ rot_y(head_pitch)


def camera_pose(camera: str, head_yaw: float, head_pitch: float) -> tuple[np.ndarray, np.ndarray]:
    """``(R, t)`` mapping optical-frame points into the base frame: ``p_base = R @ p_opt + t``."""
    Rh = head_rotation(head_yaw, head_pitch)
    t = NECK + Rh @ CAMERA_OFFSETS[camera]
    return Rh @ _OPT_TO_HEAD, t


def optical_to_base(points_opt: np.ndarray, camera: str, head_yaw: float, head_pitch: float) -> np.ndarray:
    R, t = camera_pose(camera, head_yaw, head_pitch)
    return points_opt @ R.T + t


def base_to_optical(points_base: np.ndarray, camera: str, head_yaw: float, head_pitch: float) -> np.ndarray:
    R, t = camera_pose(camera, head_yaw, head_pitch)
    return (points_base - t) @ R
