"""The delta action shared by the training env and the PPO controller (numpy only, no torch).

An action is ``a in [-1, 1]^5``; the change it asks for is ``a * ACTION_SCALE`` of
``(vx, vy, vtheta, head_yaw, head_pitch)`` per control step. The change is then clipped to the
acceleration / head-speed limits of one step and the result to the absolute limits, so the env
and the deployed controller turn the same action into the same command.
"""

from __future__ import annotations

import math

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


def keep_in_view(head_yaw_cmd: float, cx: float, head_yaw: float, hfov_rad: float, frac: float) -> float:
    """The head's yaw command limited so the target, at normalised image position ``cx`` with the
    head at ``head_yaw``, stays within ``frac`` of the half image width of the centre; ``frac``
    1 or more: the command as it is. 1000: the policy held the head 0.5 rad left of a person
    walking back toward the base, the person at the image's edge, until they left it and were
    lost at 1 m (with 0.5, in range 0.61 -> 0.95 there; on the generated layouts the policy, fed head
    angles it did not choose, drives worse: README, issue #15)."""
    if frac >= 1.0:
        return float(head_yaw_cmd)
    half = hfov_rad / 2.0
    bearing = head_yaw - math.atan(cx * math.tan(half))  # cx > 0 is right of centre: yaw is + left
    margin = frac * half
    return float(min(max(head_yaw_cmd, bearing - margin), bearing + margin))
