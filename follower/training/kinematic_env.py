"""The paper's person-following MDP as a fast kinematic simulation (numpy, batched over N envs).

* State: :func:`follower.control.observation.build_observation` of
  ``(cx, cy, d, vx, vy, vtheta, head_yaw, head_pitch)``. With ``visible_box=False`` (the
  default, what the committed policy was trained on) ``cx, cy`` are the person's body centre
  (``0.52 * height`` up the person's axis) projected and normalised as below, and ``d`` is the
  horizontal distance to the person's axis. With ``visible_box=True`` ``cx, cy`` are the centre of
  the person's *visible box*, as a detector (or the simulator's segmentation) reports it: the body's extent
  (elliptic sections at the feet, shoulders and head top, ``body_radius`` half-width across the
  shoulders, ``body_half_depth`` half-depth along the person's facing) projected through the top RGB camera (pose from
  :mod:`follower.geometry`, pinhole from ``Profile().camera``), normalised to [-1, 1] as
  :func:`observation.normalised_center` normalises a box, clipped to the image, then centred.
  Within 2 m the body is taller than the image, so ``cy`` stays near 0 and ``cx`` is pulled
  inwards at the border, as in the rendered and real images. ``d`` is the horizontal distance from
  the base centre to the person's front surface (axis distance less ``body_half_depth``), the
  convention of ``SimWorld.distance_to`` and of the depth pose. ``vx, vy, vtheta`` are the
  commanded base velocities, ``head_*`` the current head angles.
* Action: deltas in [-1, 1]^5, scaled by :data:`follower.control.action.ACTION_SCALE`.
* Reward ``1 - |d - desired|``; termination with ``-2000`` when ``d < min``, ``d > max`` or the
  body centre (a point at ``0.52 * height`` on the person's axis) projects outside the image (or
  behind the camera); truncation after ``max_steps`` steps (2500 by default: the best return is
  2500, as in the paper).
* The person is the paper's random walker (walk a random distance at a random speed, turn a random
  angle, or stop for a random time), which now and then turns to face the robot.
* Domain randomisation, drawn per episode (the paper's robot was too slow on the real floor):
  noise on ``cx, cy, d``, dropouts (the last value is held), detection latency of 0-3 steps, a
  scale on the velocities the base really reaches, and a first-order response lag of the base.
  Reward and termination always use the true state.

Each env owns one ``numpy.random.Generator``; env ``i`` of ``BatchedFollowVecEnv(n, seed)`` sees
exactly what ``FollowPersonEnv().reset(seed=seed + i)`` sees (same convention as SB3's
``VecEnv.seed``), so the fast batched env and the gymnasium env are the same MDP.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnv

from follower import geometry
from follower.config import CameraConfig, DistanceConfig, LimitsConfig, Profile
from follower.control.action import ACTION_SCALE
from follower.control.observation import ACT_DIM, build_observation
from follower.geometry import BODY_HALF_DEPTH, wrap_angle

WALK, TURN, STOP = 0, 1, 2
_BODY_LEVELS = ((0.0, 0.7), (0.82, 1.0), (1.0, 0.5))  # (height fraction, width scale): feet, shoulders, head
_RING = np.stack([np.cos(np.arange(8) * np.pi / 4), np.sin(np.arange(8) * np.pi / 4)], axis=-1)  # body outline
_N_STEP_DRAWS = 10  # uniforms used per env per step (fixed, so that envs stay reproducible)
_STEP_BLOCK = 128  # steps of uniforms drawn at once per env (one generator call per 128 steps)
_N_RESET_DRAWS = 20  # uniforms drawn per env per reset


@dataclass(frozen=True)
class FollowEnvParams:
    """Everything that defines the MDP. The robot's limits, the distances and the camera are the
    profile's own config models (:meth:`from_profile`), so training and runtime cannot drift."""

    limits: LimitsConfig = field(default_factory=LimitsConfig)
    distances: DistanceConfig = field(default_factory=DistanceConfig)
    camera: CameraConfig = field(default_factory=CameraConfig)
    dt: float = 1.0 / 15.0
    max_steps: int = 2500
    fail_reward: float = -2000.0
    # reward per step loses this much per radian the person is off the base's heading: without it
    # the policy kept the distance best by crab-walking (person at 40-80 deg, base sideways), which
    # walls, Pepper's front-facing sensors and the people around do not forgive
    facing_weight: float = 0.0
    # action design (issue #15), all off by default (the committed policy was trained without):
    # heading_gain > 0: the base's yaw rate follows a fixed law towards the person's bearing as the
    # observation shows it (head yaw - atan(cx tan(hfov/2))), heading_gain rad/s per rad, and the
    # policy's vtheta component only adds a[2] * heading_authority rad/s to it;
    # lateral_bound (k, c): the commanded |vy| is kept <= k |vx| + c (m/s);
    # pitch_gain > 0: the head pitch follows pitch + pitch_gain * atan(cy tan(vfov/2)) (the
    # proportional controller's law; the visible box's cy barely moves within 2 m, so the pitch
    # stays where it is instead of drifting down until the detector loses the person), plus
    # a[4] * pitch_authority rad.
    # :func:`shape_actions` applies both to the action; the exported actor folds the same maths in,
    # so the runtime (apply_action) needs nothing new.
    heading_gain: float = 0.0
    heading_authority: float = 0.0
    lateral_bound: tuple[float, float] | None = None
    pitch_gain: float = 0.0
    pitch_authority: float = 0.0
    # head_gain > 0: the head yaw follows yaw + head_gain * (the person's bearing in the image),
    # the proportional controller's law, plus a[3] * head_authority rad: the camera stays on the
    # person whatever the base does (a learned head yaw turned away from a person backing the base
    # up at 0.7 m, generated layout 1038, and lost them)
    head_gain: float = 0.0
    head_authority: float = 0.0
    # the person
    person_height: tuple[float, float] = (1.5, 1.9)
    centre_fraction: float = 0.52
    # False: the body-centre / axis-distance observation the committed policy was trained on.
    # True: the visible box and front-surface distance that match the rendered world (see the
    # module docstring and tests/test_gym_pybullet.py); flip the default with a policy trained on it.
    visible_box: bool = False
    body_radius: float = 0.22  # half the shoulder width (arms included): the box's horizontal extent
    body_half_depth: float = BODY_HALF_DEPTH  # axis to front surface (d is to the surface)
    person_speed: tuple[float, float] = (0.1, 0.45)  # m/s, also capped at 0.9 x the robot's real top speed
    person_accel: float = 1.0  # m/s^2
    walk_distance: tuple[float, float] = (0.5, 5.0)
    stop_time: tuple[float, float] = (0.5, 4.0)
    turn_rate: tuple[float, float] = (1.0, 2.5)  # rad/s
    p_walk: float = 0.5
    p_turn: float = 0.25  # the rest stops
    p_face_robot: float = 0.15  # chance a turn is a turn toward the robot
    p_pass_by: float = 0.0  # chance such a turn aims beside the robot and a walk past it follows
    pass_offset: tuple[float, float] = (0.7, 1.1)  # m: closest approach to a robot that stays put
    pass_beyond: tuple[float, float] = (1.0, 2.5)  # m walked beyond the robot
    # start
    init_distance: tuple[float, float] = (0.8, 1.3)
    init_bearing: float = 0.25  # rad, either side
    init_pitch: tuple[float, float] = (0.05, 0.25)
    # domain randomisation (upper ends of per-episode draws)
    randomize: bool = True
    latency_max_steps: int = 3
    noise_c_max: float = 0.02  # std of cx, cy noise (normalised image units)
    noise_d_max: float = 0.03  # std of d noise, m
    dropout_max: float = 0.15  # per-step probability that perception gives nothing new
    vel_scale: tuple[float, float] = (0.85, 1.0)  # fraction of the commanded velocity the base reaches
    response_tau: tuple[float, float] = (0.0, 0.25)  # s, first-order lag of the base

    @classmethod
    def from_profile(cls, profile: Profile | None = None, **overrides: Any) -> FollowEnvParams:
        p = profile or Profile()
        return replace(cls(limits=p.limits, distances=p.distances, camera=p.camera, dt=p.dt), **overrides)

    def observation_space(self) -> spaces.Box:
        lim = self.limits
        lo = np.array(
            [-1.0, -1.0, 0.0, -lim.max_vx, -lim.max_vy, -lim.max_vtheta, lim.head_yaw_min, lim.head_pitch_min],
            dtype=np.float32,
        )
        hi = np.array(
            [1.0, 1.0, 5.0, lim.max_vx, lim.max_vy, lim.max_vtheta, lim.head_yaw_max, lim.head_pitch_max],
            dtype=np.float32,
        )
        return spaces.Box(lo, hi, dtype=np.float32)

    def action_space(self) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, shape=(ACT_DIM,), dtype=np.float32)


def project_top(points_base: np.ndarray, head_yaw: np.ndarray, head_pitch: np.ndarray) -> np.ndarray:
    """Batched :func:`geometry.base_to_optical` for the top camera: ``(N, 3)`` base -> optical.

    Same maths as the scalar function (one head pose per row), written out so that 64 envs cost
    one numpy pass; a test checks it against ``geometry.base_to_optical``.
    """
    w = points_base - geometry.NECK  # (N, 3), in the base frame relative to the neck
    ca, sa = np.cos(head_yaw), np.sin(head_yaw)
    cb, sb = np.cos(head_pitch), np.sin(head_pitch)
    # Rz(yaw)^T
    x1 = ca * w[:, 0] + sa * w[:, 1]
    y1 = -sa * w[:, 0] + ca * w[:, 1]
    z1 = w[:, 2]
    # Ry(pitch)^T
    off = geometry.CAMERA_OFFSETS["top"]
    hx = cb * x1 - sb * z1 - off[0]
    hy = y1 - off[1]
    hz = sb * x1 + cb * z1 - off[2]
    # head axes (x fwd, y left, z up) -> optical (X right, Y down, Z fwd)
    return np.stack([-hy, -hz, hx], axis=-1)


def _box_muller(u1: np.ndarray, u2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two independent standard normals from two uniforms in [0, 1)."""
    r = np.sqrt(-2.0 * np.log(1.0 - u1))
    return r * np.cos(2.0 * np.pi * u2), r * np.sin(2.0 * np.pi * u2)


def _lerp(rng: tuple[float, float], u: np.ndarray) -> np.ndarray:
    return rng[0] + (rng[1] - rng[0]) * u


def reward_and_termination(
    d: np.ndarray, in_view: np.ndarray, t: np.ndarray, p: FollowEnvParams, bearing: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(reward, terminated, truncated)`` from the true distance, visibility, step count and the
    person's base-frame bearing (the paper's ``1 - |d - 1 m|``, less ``facing_weight * |bearing|``).

    Shared with :class:`follower.training.pybullet_env.PybulletFollowEnv`, so both envs are one MDP.
    """
    terminated = (d < p.distances.min_m) | (d > p.distances.max_m) | ~in_view
    truncated = (t >= p.max_steps) & ~terminated
    per_step = 1.0 - np.abs(d - p.distances.desired_m)
    if bearing is not None and p.facing_weight:
        per_step = per_step - p.facing_weight * np.abs(bearing)
    reward = np.where(terminated, p.fail_reward, per_step)
    return reward, terminated, truncated


def shaping_config(p: FollowEnvParams) -> dict[str, float] | None:
    """The action design's numbers (see :func:`shape_actions`), or None when it is off."""
    if p.heading_gain <= 0.0 and p.lateral_bound is None and p.pitch_gain <= 0.0 and p.head_gain <= 0.0:
        return None
    lim = p.limits
    step = np.minimum(ACTION_SCALE, np.array([lim.max_acc, lim.max_acc, lim.max_acc_theta, lim.head_speed, lim.head_speed]) * p.dt)
    k, c = p.lateral_bound if p.lateral_bound is not None else (-1.0, -1.0)
    return {
        "tan_h": math.tan(math.radians(p.camera.rgb_hfov_deg) / 2.0),
        "heading_gain": float(p.heading_gain),
        "heading_authority": float(p.heading_authority),
        "lateral_k": float(k),
        "lateral_c": float(c),
        "max_vx": float(lim.max_vx),
        "max_vy": float(lim.max_vy),
        "max_vtheta": float(lim.max_vtheta),
        "scale_vx": float(ACTION_SCALE[0]),
        "scale_vy": float(ACTION_SCALE[1]),
        "scale_vtheta": float(ACTION_SCALE[2]),
        "step_vx": float(step[0]),
        "step_vy": float(step[1]),
        "tan_v": math.tan(math.radians(p.camera.rgb_vfov_deg) / 2.0),
        "pitch_gain": float(p.pitch_gain),
        "pitch_authority": float(p.pitch_authority),
        "scale_pitch": float(ACTION_SCALE[4]),
        "pitch_min": float(lim.head_pitch_min),
        "pitch_max": float(lim.head_pitch_max),
        "head_gain": float(p.head_gain),
        "head_authority": float(p.head_authority),
        "scale_yaw": float(ACTION_SCALE[3]),
        "yaw_min": float(lim.head_yaw_min),
        "yaw_max": float(lim.head_yaw_max),
    }


def shape_actions(obs: np.ndarray, actions: np.ndarray, cfg: dict[str, float] | None) -> np.ndarray:
    """The action design applied to raw actions ``(N, 5)`` given the observations ``(N, 8)``.

    Returns actions in [-1, 1] that :func:`follower.control.action.apply_action` turns into the
    designed command: vtheta towards ``heading_gain * bearing + a[2] * heading_authority``, and vy
    kept within ``lateral_k * |vx| + lateral_c`` (vx the command this step makes). ``cfg`` None:
    the actions unchanged. :class:`follower.training.policy` exports the same maths in torch.
    """
    a = np.clip(np.asarray(actions, dtype=np.float64), -1.0, 1.0)
    if cfg is None:
        return a
    a = a.copy()
    o = np.asarray(obs, dtype=np.float64)
    if cfg["heading_gain"] > 0.0:
        bearing = o[:, 6] - np.arctan(o[:, 0] * cfg["tan_h"])
        target = np.clip(cfg["heading_gain"] * bearing + cfg["heading_authority"] * a[:, 2], -cfg["max_vtheta"], cfg["max_vtheta"])
        a[:, 2] = np.clip((target - o[:, 5]) / cfg["scale_vtheta"], -1.0, 1.0)
    if cfg["lateral_k"] >= 0.0:
        vx = np.clip(o[:, 3] + np.clip(a[:, 0] * cfg["scale_vx"], -cfg["step_vx"], cfg["step_vx"]), -cfg["max_vx"], cfg["max_vx"])
        bound = np.minimum(cfg["lateral_k"] * np.abs(vx) + cfg["lateral_c"], cfg["max_vy"])
        vy = np.clip(o[:, 4] + np.clip(a[:, 1] * cfg["scale_vy"], -cfg["step_vy"], cfg["step_vy"]), -bound, bound)
        a[:, 1] = np.clip((vy - o[:, 4]) / cfg["scale_vy"], -1.0, 1.0)
    if cfg.get("pitch_gain", 0.0) > 0.0:
        target = o[:, 7] + cfg["pitch_gain"] * np.arctan(o[:, 1] * cfg["tan_v"]) + cfg["pitch_authority"] * a[:, 4]
        target = np.clip(target, cfg["pitch_min"], cfg["pitch_max"])
        a[:, 4] = np.clip((target - o[:, 7]) / cfg["scale_pitch"], -1.0, 1.0)
    if cfg.get("head_gain", 0.0) > 0.0:
        target = o[:, 6] - cfg["head_gain"] * np.arctan(o[:, 0] * cfg["tan_h"]) + cfg["head_authority"] * a[:, 3]
        target = np.clip(target, cfg["yaw_min"], cfg["yaw_max"])
        a[:, 3] = np.clip((target - o[:, 6]) / cfg["scale_yaw"], -1.0, 1.0)
    return a


class KinematicFollowCore:
    """The numpy MDP for ``n`` envs; no auto-reset (the wrappers decide)."""

    def __init__(self, n: int, params: FollowEnvParams) -> None:
        self.n = n
        self.p = params
        p = params
        self.rngs: list[np.random.Generator] = [np.random.default_rng(i) for i in range(n)]
        # per-env blocks of step uniforms; ptr == _STEP_BLOCK means "draw a new block first"
        self._ublock = np.zeros((n, _STEP_BLOCK, _N_STEP_DRAWS))
        self._uptr = np.full(n, _STEP_BLOCK, dtype=np.int64)
        lim = p.limits
        self.cmd_lo = np.array([-lim.max_vx, -lim.max_vy, -lim.max_vtheta, lim.head_yaw_min, lim.head_pitch_min])
        self.cmd_hi = np.array([lim.max_vx, lim.max_vy, lim.max_vtheta, lim.head_yaw_max, lim.head_pitch_max])
        rate = np.array([lim.max_acc, lim.max_acc, lim.max_acc_theta, lim.head_speed, lim.head_speed])
        self.step_max = np.minimum(ACTION_SCALE, rate * p.dt)
        space = p.observation_space()
        self.obs_lo, self.obs_hi = space.low, space.high
        self.tan_h = math.tan(math.radians(p.camera.rgb_hfov_deg) / 2.0)
        self.tan_v = math.tan(math.radians(p.camera.rgb_vfov_deg) / 2.0)
        self.vmax = np.array([lim.max_vx, lim.max_vy, lim.max_vtheta])
        z = lambda: np.zeros(n)  # noqa: E731
        # robot
        self.rx, self.ry, self.rth = z(), z(), z()
        self.cmd = np.zeros((n, 5))  # commanded (vx, vy, vtheta) + current head (yaw, pitch)
        self.vel = np.zeros((n, 3))  # velocity the base really has
        # person
        self.px, self.py, self.pyaw, self.pspeed = z(), z(), z(), z()
        self.height = z()
        self.mode = np.zeros(n, dtype=np.int64)
        self.remaining = z()
        self.target_speed = z()
        self.turn_rate = z()  # signed
        self.queued = np.zeros(n, dtype=bool)  # a pass-by walk follows the current turn
        self.queued_dist, self.queued_speed = z(), z()
        # randomisation
        self.latency = np.zeros(n, dtype=np.int64)
        self.sig_c, self.sig_d, self.p_drop = z(), z(), z()
        self.vscale = np.ones(n)
        self.alpha = np.ones(n)
        self.hist = np.zeros((n, p.latency_max_steps + 1, 3))  # hist[:, k] = measurement k steps ago
        self.meas = np.zeros((n, 3))  # what the observation shows (held on dropouts)
        self.t = np.zeros(n, dtype=np.int64)
        self.true_d = z()
        self.true_c = np.zeros((n, 2))
        self.in_view = np.ones(n, dtype=bool)
        self.true_bearing = z()
        self.shaping = shaping_config(p)

    def set_rng(self, i: int, rng: np.random.Generator) -> None:
        """Give env ``i`` a new generator (a new seed): its next draws come from it."""
        self.rngs[i] = rng
        self._uptr[i] = _STEP_BLOCK

    def _step_uniforms(self) -> np.ndarray:
        empty = np.nonzero(self._uptr >= _STEP_BLOCK)[0]
        for i in empty:
            self._ublock[i] = self.rngs[i].random((_STEP_BLOCK, _N_STEP_DRAWS))
        self._uptr[empty] = 0
        u = self._ublock[np.arange(self.n), self._uptr]
        self._uptr += 1
        return u

    # ------------------------------------------------------------------ geometry
    def _perceive(self) -> None:
        dx, dy = self.px - self.rx, self.py - self.ry
        c, s = np.cos(self.rth), np.sin(self.rth)
        bx, by = c * dx + s * dy, -s * dx + c * dy
        pts = np.stack([bx, by, self.p.centre_fraction * self.height], axis=-1)
        opt = project_top(pts, self.cmd[:, 3], self.cmd[:, 4])
        zc = opt[:, 2]
        front = zc > 1e-3
        zs = np.where(front, zc, 1.0)
        ncx = np.where(front, opt[:, 0] / zs / self.tan_h, np.sign(opt[:, 0] + 1e-12) * 10.0)
        ncy = np.where(front, opt[:, 1] / zs / self.tan_v, np.sign(opt[:, 1] + 1e-12) * 10.0)
        if self.p.visible_box:
            self.true_d = np.hypot(bx, by) - self.p.body_half_depth
            self.true_c = self._visible_box_centre(bx, by)
        else:
            self.true_d = np.hypot(bx, by)
            self.true_c = np.stack([ncx, ncy], axis=-1)
        self.in_view = front & (np.abs(ncx) <= 1.0) & (np.abs(ncy) <= 1.0)
        self.true_bearing = np.arctan2(by, bx)

    def _visible_box_centre(self, bx: np.ndarray, by: np.ndarray) -> np.ndarray:
        """Centre of the body's box clipped to the image, normalised; ``(N, 2)``."""
        n, k = self.n, len(_RING)
        # the body: elliptic cross-sections (half-depth along the person's facing, half-width
        # across) at the feet, the shoulders and the top of the head, in units of body_radius
        ring = np.concatenate([_RING * (w * np.array([self.p.body_half_depth, self.p.body_radius])) for _, w in _BODY_LEVELS])
        zs = np.repeat([z for z, _ in _BODY_LEVELS], k)  # times height
        yaw = (self.pyaw - self.rth)[:, None]
        c, s = np.cos(yaw), np.sin(yaw)
        pts = np.empty((n, len(zs), 3))
        pts[:, :, 0] = bx[:, None] + c * ring[None, :, 0] - s * ring[None, :, 1]
        pts[:, :, 1] = by[:, None] + s * ring[None, :, 0] + c * ring[None, :, 1]
        pts[:, :, 2] = zs[None, :] * self.height[:, None]
        opt = project_top(pts.reshape(-1, 3), np.repeat(self.cmd[:, 3], len(zs)), np.repeat(self.cmd[:, 4], len(zs)))
        opt = opt.reshape(n, len(zs), 3)
        z = np.maximum(opt[:, :, 2], 0.05)  # a point behind the camera: the centre test ends the episode anyway
        u = np.clip(opt[:, :, 0] / z / self.tan_h, -1.0, 1.0)
        v = np.clip(opt[:, :, 1] / z / self.tan_v, -1.0, 1.0)
        return np.stack([(u.min(axis=1) + u.max(axis=1)) / 2.0, (v.min(axis=1) + v.max(axis=1)) / 2.0], axis=-1)

    def _measure(self, u: np.ndarray, idx: np.ndarray | None = None) -> np.ndarray:
        """Noisy measurement of the current true state (rows ``idx``), from uniforms ``u[:, 0:4]``."""
        sl = slice(None) if idx is None else idx
        n1, n2 = _box_muller(u[:, 0], u[:, 1])
        n3, _ = _box_muller(u[:, 2], u[:, 3])
        cx = self.true_c[sl, 0] + self.sig_c[sl] * n1
        cy = self.true_c[sl, 1] + self.sig_c[sl] * n2
        d = self.true_d[sl] + self.sig_d[sl] * n3
        return np.stack([np.clip(cx, -1.0, 1.0), np.clip(cy, -1.0, 1.0), np.clip(d, 0.0, 5.0)], axis=-1)

    def observation(self) -> np.ndarray:
        obs = build_observation(self.meas[:, 0], self.meas[:, 1], self.meas[:, 2], self.cmd[:, :3], self.cmd[:, 3:])
        return np.clip(obs, self.obs_lo, self.obs_hi)

    # ------------------------------------------------------------------ reset
    def reset_idx(self, idx: np.ndarray) -> None:
        p = self.p
        idx = np.asarray(idx, dtype=np.int64)
        if idx.size == 0:
            return
        u = np.stack([self.rngs[i].random(_N_RESET_DRAWS) for i in idx])
        self.rx[idx] = 0.0
        self.ry[idx] = 0.0
        self.rth[idx] = 0.0
        self.cmd[idx] = 0.0
        self.cmd[idx, 4] = _lerp(p.init_pitch, u[:, 0])
        self.vel[idx] = 0.0
        dist = _lerp(p.init_distance, u[:, 1])
        bearing = (2.0 * u[:, 2] - 1.0) * p.init_bearing
        self.px[idx] = dist * np.cos(bearing)
        self.py[idx] = dist * np.sin(bearing)
        self.pyaw[idx] = (2.0 * u[:, 3] - 1.0) * np.pi
        self.pspeed[idx] = 0.0
        self.height[idx] = _lerp(p.person_height, u[:, 4])
        self.mode[idx] = STOP
        self.remaining[idx] = 2.0 * u[:, 5]
        self.target_speed[idx] = 0.0
        self.turn_rate[idx] = 0.0
        self.queued[idx] = False
        if p.randomize:
            self.latency[idx] = np.minimum((u[:, 6] * (p.latency_max_steps + 1)).astype(np.int64), p.latency_max_steps)
            self.sig_c[idx] = p.noise_c_max * u[:, 7]
            self.sig_d[idx] = p.noise_d_max * u[:, 8]
            self.p_drop[idx] = p.dropout_max * u[:, 9]
            self.vscale[idx] = _lerp(p.vel_scale, u[:, 10])
            tau = _lerp(p.response_tau, u[:, 11])
            self.alpha[idx] = np.where(tau > 1e-6, 1.0 - np.exp(-p.dt / np.maximum(tau, 1e-6)), 1.0)
        else:
            self.latency[idx] = 0
            self.sig_c[idx] = self.sig_d[idx] = self.p_drop[idx] = 0.0
            self.vscale[idx] = 1.0
            self.alpha[idx] = 1.0
        self.t[idx] = 0
        self._perceive()
        m = self._measure(u[:, 12:16], idx)
        self.hist[idx] = m[:, None, :]
        self.meas[idx] = m

    # ------------------------------------------------------------------ step
    def _person_step(self, u: np.ndarray) -> None:
        p, dt = self.p, self.p.dt
        walking = self.mode == WALK
        target = np.where(walking, self.target_speed, 0.0)
        dv = np.clip(target - self.pspeed, -p.person_accel * dt, p.person_accel * dt)
        self.pspeed = self.pspeed + dv
        step = self.pspeed * dt
        self.px = self.px + step * np.cos(self.pyaw)
        self.py = self.py + step * np.sin(self.pyaw)
        turning = self.mode == TURN
        turn = np.where(turning, np.sign(self.turn_rate) * np.minimum(np.abs(self.turn_rate) * dt, self.remaining), 0.0)
        self.pyaw = wrap_angle(self.pyaw + turn)
        used = np.where(walking, step, np.where(turning, np.abs(turn), dt))
        self.remaining = self.remaining - used
        new = self.remaining <= 1e-9
        if not new.any():
            return
        k = np.nonzero(new)[0]
        uk = u[k]
        choice = np.where(uk[:, 0] < p.p_walk, WALK, np.where(uk[:, 0] < p.p_walk + p.p_turn, TURN, STOP))
        top = np.minimum(p.person_speed[1], 0.9 * self.vscale[k] * p.limits.max_vx)
        speed = p.person_speed[0] + (top - p.person_speed[0]) * uk[:, 1]
        dist = _lerp(p.walk_distance, uk[:, 2])
        stop = _lerp(p.stop_time, uk[:, 2])
        face = uk[:, 3] < p.p_face_robot
        dx, dy = self.rx[k] - self.px[k], self.ry[k] - self.py[k]
        to_robot = wrap_angle(np.arctan2(dy, dx) - self.pyaw[k])
        # a pass-by: a line that passes the (still) robot at pass_offset, either side, walked past it
        # (drawn from the face-robot uniform, so that p_pass_by = 0 leaves every draw as it was)
        v = uk[:, 3] / max(p.p_face_robot, 1e-12)  # uniform in [0, 1) given `face`
        pass_by = (choice == TURN) & face & (v < p.p_pass_by)
        w = v / max(p.p_pass_by, 1e-12)  # uniform in [0, 1) given `pass_by`
        r = np.hypot(dx, dy)
        offset = _lerp(p.pass_offset, (w * 2.0) % 1.0)
        side = np.where(w < 0.5, -1.0, 1.0)
        tangent = np.arcsin(np.clip(offset / np.maximum(r, 1e-6), 0.0, 1.0))
        angle = np.where(pass_by, wrap_angle(to_robot + side * tangent), np.where(face, to_robot, (2.0 * uk[:, 2] - 1.0) * np.pi))
        rate = _lerp(p.turn_rate, uk[:, 4]) * np.where(angle >= 0.0, 1.0, -1.0)
        # the walk that was queued behind a pass-by turn
        queued = self.queued[k]
        choice = np.where(queued, WALK, choice)
        speed = np.where(queued, self.queued_speed[k], speed)
        dist = np.where(queued, self.queued_dist[k], dist)
        self.queued[k] = pass_by & ~queued
        self.queued_dist[k] = np.sqrt(np.maximum(r * r - offset * offset, 0.0)) + _lerp(p.pass_beyond, uk[:, 2])
        self.queued_speed[k] = speed
        self.mode[k] = choice
        self.target_speed[k] = np.where(choice == WALK, speed, 0.0)
        self.turn_rate[k] = np.where(choice == TURN, rate, 0.0)
        self.remaining[k] = np.where(choice == WALK, dist, np.where(choice == TURN, np.abs(angle), stop))

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Advance all envs one step; returns ``(obs, reward, terminated, truncated)``."""
        p, dt = self.p, self.p.dt
        u = self._step_uniforms()
        a = np.clip(np.asarray(actions, dtype=np.float64).reshape(self.n, ACT_DIM), -1.0, 1.0)
        if self.shaping is not None:
            a = shape_actions(self.observation(), a, self.shaping)
        delta = np.clip(a * ACTION_SCALE, -self.step_max, self.step_max)
        self.cmd = np.clip(self.cmd + delta, self.cmd_lo, self.cmd_hi)
        # the base reaches only part of the commanded speed, with a first-order lag
        reach = np.clip(self.cmd[:, :3], -self.vscale[:, None] * self.vmax, self.vscale[:, None] * self.vmax)
        self.vel = self.vel + self.alpha[:, None] * (reach - self.vel)
        th_mid = self.rth + 0.5 * self.vel[:, 2] * dt
        c, s = np.cos(th_mid), np.sin(th_mid)
        self.rx = self.rx + (c * self.vel[:, 0] - s * self.vel[:, 1]) * dt
        self.ry = self.ry + (s * self.vel[:, 0] + c * self.vel[:, 1]) * dt
        self.rth = wrap_angle(self.rth + self.vel[:, 2] * dt)
        self._person_step(u[:, 4:9])
        self._perceive()
        self.t += 1
        reward, terminated, truncated = reward_and_termination(self.true_d, self.in_view, self.t, p, self.true_bearing)
        # perception: latency (history), noise, dropouts (hold last shown value)
        m = self._measure(u[:, 0:4])
        self.hist = np.roll(self.hist, 1, axis=1)
        self.hist[:, 0] = m
        delayed = self.hist[np.arange(self.n), self.latency]
        keep = u[:, 9] < self.p_drop
        self.meas = np.where(keep[:, None], self.meas, delayed)
        return self.observation(), reward, terminated, truncated


class FollowPersonEnv(gym.Env):
    """One env of the kinematic MDP (``gymnasium.make("follower/FollowPerson-v0")``)."""

    metadata = {"render_modes": []}

    def __init__(self, params: FollowEnvParams | None = None, profile: Profile | None = None, render_mode: str | None = None):
        self.params = params or FollowEnvParams.from_profile(profile)
        self.observation_space = self.params.observation_space()
        self.action_space = self.params.action_space()
        self.render_mode = render_mode
        self.core = KinematicFollowCore(1, self.params)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if self.core.rngs[0] is not self.np_random:
            self.core.set_rng(0, self.np_random)
        self.core.reset_idx(np.array([0]))
        return self.core.observation()[0], self._info()

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, r, term, trunc = self.core.step(np.asarray(action)[None])
        return obs[0], float(r[0]), bool(term[0]), bool(trunc[0]), self._info()

    def _info(self) -> dict:
        c = self.core
        return {"distance": float(c.true_d[0]), "in_view": bool(c.in_view[0])}


class BatchedFollowVecEnv(VecEnv):
    """``n_envs`` kinematic envs stepped together in numpy, with SB3 auto-reset semantics."""

    def __init__(self, n_envs: int = 64, seed: int = 0, params: FollowEnvParams | None = None, profile: Profile | None = None):
        self.params = params or FollowEnvParams.from_profile(profile)
        self.render_mode = None
        self.core = KinematicFollowCore(n_envs, self.params)
        self._actions: np.ndarray | None = None
        super().__init__(n_envs, self.params.observation_space(), self.params.action_space())
        self.seed(seed)

    def reset(self) -> np.ndarray:
        for i, s in enumerate(self._seeds):
            if s is not None:
                self.core.set_rng(i, seeding.np_random(int(s))[0])
        self._reset_seeds()
        self.core.reset_idx(np.arange(self.num_envs))
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self.core.observation()

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        assert self._actions is not None, "step_async first"
        obs, rew, term, trunc = self.core.step(self._actions)
        done = term | trunc
        infos: list[dict] = [{} for _ in range(self.num_envs)]
        if done.any():
            idx = np.nonzero(done)[0]
            for i in idx:
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(trunc[i])
            self.core.reset_idx(idx)
            obs = self.core.observation()
        return obs, rew.astype(np.float32), done, infos

    def close(self) -> None:
        pass

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        if attr_name == "render_mode":
            return [None for _ in self._get_indices(indices)]
        return [getattr(self, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: Any = None, **method_kwargs: Any) -> list[Any]:
        return [getattr(self, method_name)(*method_args, **method_kwargs) for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type, indices: Any = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]

