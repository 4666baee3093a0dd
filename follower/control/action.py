"""The delta action shared by the training env and the PPO controller (numpy only, no torch).

An action is ``a in [-1, 1]^5``; the change it asks for is ``a * ACTION_SCALE`` of
``(vx, vy, vtheta, head_yaw, head_pitch)`` per control step. The change is then clipped to the
acceleration / head-speed limits of one step and the result to the absolute limits, so the env
and the deployed controller turn the same action into the same command.
"""

from __future__ import annotations

import numpy as np

from follower.config import LimitsConfig

# Largest change one action component may ask for in one control step:
# m/s, m/s, rad/s, rad, rad. At 15 Hz these equal Pepper's default acceleration limits
# (0.8 m/s^2 -> 0.053 m/s, 2.5 rad/s^2 -> 0.167 rad/s) and stay under the head speed (2 rad/s).
ACTION_SCALE = np.array([0.05, 0.05, 0.15, 0.10, 0.10], dtype=np.float64)


def command_bounds(limits: LimitsConfig) -> tuple[np.ndarray, np.ndarray]:
    """Lower/upper bounds of the absolute command ``(vx, vy, vtheta, head_yaw, head_pitch)``."""
    hi = np.array([limits.max_vx, limits.max_vy, limits.max_vtheta, limits.head_yaw_max, limits.head_pitch_max])
    lo = np.array([-limits.max_vx, -limits.max_vy, -limits.max_vtheta, limits.head_yaw_min, limits.head_pitch_min])
    return lo, hi


def step_bounds(limits: LimitsConfig, dt: float) -> np.ndarray:
    """The largest change of each command component in one step of ``dt`` seconds."""
    rate = np.array([limits.max_acc, limits.max_acc, limits.max_acc_theta, limits.head_speed, limits.head_speed])
    return np.minimum(ACTION_SCALE, rate * dt)


def apply_action(current: np.ndarray, action: np.ndarray, limits: LimitsConfig, dt: float) -> np.ndarray:
    """Absolute command from the current ``(vx, vy, vtheta, head_yaw, head_pitch)`` and a delta action.

    Works on one robot (shape ``(5,)``) and on batches (``(N, 5)``).
    """
    lo, hi = command_bounds(limits)
    step = step_bounds(limits, dt)
    a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
    delta = np.clip(a * ACTION_SCALE, -step, step)
    return np.clip(np.asarray(current, dtype=np.float64) + delta, lo, hi)
