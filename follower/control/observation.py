"""The one 8-d state shared by the Gymnasium envs (training) and PolicyStep (deployment).

``obs = (cx, cy, d, vx, vy, vtheta, head_yaw, head_pitch)`` where

* ``cx``: horizontal position of the target box centre in the top RGB image, normalised to
  [-1, 1]: ``(u - W/2) / (W/2)``; -1 is the left image border, +1 the right one.
* ``cy``: vertical position of the box centre, ``(v - H/2) / (H/2)``; -1 top, +1 bottom.
* ``d``: horizontal distance from the base centre to the target, metres.
* ``vx, vy, vtheta``: the base velocity currently commanded (m/s, m/s, rad/s).
* ``head_yaw, head_pitch``: current head angles (rad; yaw positive left, pitch positive down).
"""

from __future__ import annotations

import numpy as np

OBS_DIM = 8
ACT_DIM = 5
OBS_NAMES = ("cx", "cy", "d", "vx", "vy", "vtheta", "head_yaw", "head_pitch")


def normalised_center(box: tuple[float, float, float, float], width: int, height: int) -> tuple[float, float]:
    u = (box[0] + box[2]) / 2.0
    v = (box[1] + box[3]) / 2.0
    return (u - width / 2.0) / (width / 2.0), (v - height / 2.0) / (height / 2.0)


def build_observation(
    cx: np.ndarray | float,
    cy: np.ndarray | float,
    d: np.ndarray | float,
    vel: np.ndarray,
    head: np.ndarray,
) -> np.ndarray:
    """Stack the state; works on scalars (one robot) and on batches (leading dimension N).

    ``vel`` is ``(..., 3)`` = (vx, vy, vtheta); ``head`` is ``(..., 2)`` = (yaw, pitch).
    """
    cx = np.asarray(cx, dtype=np.float32)
    cy = np.asarray(cy, dtype=np.float32)
    d = np.asarray(d, dtype=np.float32)
    vel = np.asarray(vel, dtype=np.float32)
    head = np.asarray(head, dtype=np.float32)
    return np.concatenate([cx[..., None], cy[..., None], d[..., None], vel, head], axis=-1).astype(np.float32)
