"""The follow MDP on the pybullet world: env checkers, determinism, and observation agreement.

The agreement test puts the robot and one person in the same relative pose in the kinematic env's
state and in the pybullet world, and compares the kinematic observation with the one the tree's
PolicyStep builds from the rendered (segmentation) box and the oracle pose. Tolerances:

* ``cx, cy`` within 0.1 (16 px of 320, 12 px of 240): the kinematic env boxes the body by three
  elliptic sections (feet, shoulders, head top); the rendered humanoid's outline differs from
  that by a few cm (arms, head shape), which moves a box edge, and so the centre of a box cut by
  the image border, by up to ~15 px. Measured over 48 poses facing the robot (0.7-2 m, ahead /
  20 deg aside / head turned 0.3, pitch 0-0.4, heights 1.6 and 1.85): at most 0.033 for cx and
  0.092 for cy (0.7 m, pitch 0: the rendered head top ends ~20 px under the image top, the
  model's at it); at the 20 poses here at most 0.092 for cx (1.5 m, person turned side-on, head
  yawed 0.4) and 0.045 for cy. The old body-centre model (``visible_box=False``) was off by up
  to 1.0 in cy (the box of a person within 2 m spans the image height, its centre stays near 0)
  and 0.19 in cx at the border, and by 0.12 m in d (axis vs front surface).
* ``d`` within 2 cm: both measure to the front surface (``SimWorld.distance_to`` convention).
* velocities and head angles: exact (both come from the command / the head joints).
"""

from __future__ import annotations

import math

import numpy as np
import py_trees
import pytest

from follower.behaviors import keys
from follower.behaviors.follow import PolicyStep
from follower.components import Components, NoDetector
from follower.config import Profile
from follower.control.safety import SafetyFilter
from follower.perception.oracle import OraclePose, OracleTracker
from follower.training import PYBULLET_ENV_ID
from follower.training.kinematic_env import FollowEnvParams, FollowPersonEnv
from follower.training.pybullet_env import PybulletFollowEnv, room_scenario
from follower.types import Command

pytest.importorskip("pybullet")

C_TOL = 0.1
D_TOL = 0.02


def _profile() -> Profile:
    p = Profile()
    return p.model_copy(update={"sim": p.sim.model_copy(update={"render_depth": False})})


def test_env_checkers_pass() -> None:
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    env = PybulletFollowEnv(max_steps=30)
    try:
        gym_check(env, skip_render_check=True)
        sb3_check(env, warn=True)
    finally:
        env.close()


def test_registered_and_same_spaces_as_kinematic_env() -> None:
    import gymnasium as gym

    env = gym.make(PYBULLET_ENV_ID, max_steps=5)
    kin = FollowPersonEnv()
    try:
        assert env.observation_space == kin.observation_space
        assert env.action_space == kin.action_space
    finally:
        env.close()


def _rollout(seed: int, steps: int = 40) -> tuple[np.ndarray, np.ndarray]:
    env = PybulletFollowEnv(max_steps=200)
    rng = np.random.default_rng(123)
    try:
        obs, _ = env.reset(seed=seed)
        out, rew = [obs], []
        for _ in range(steps):
            a = rng.uniform(-0.3, 0.3, 5).astype(np.float32)
            obs, r, term, trunc, info = env.step(a)
            out.append(obs)
            rew.append(r)
            assert info["distance"] == pytest.approx(float(obs[2]), abs=1e-5)
            if term or trunc:
                break
        return np.array(out), np.array(rew)
    finally:
        env.close()


def test_same_seed_same_rollout_other_seed_differs() -> None:
    o1, r1 = _rollout(4)
    o2, r2 = _rollout(4)
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    o3, _ = _rollout(5, steps=3)
    assert not np.array_equal(o1[:4], o3[:4])
    # reward is the shared one: 1 - |d - 1| while alive
    alive = r1[r1 > -1000]
    np.testing.assert_allclose(alive, 1.0 - np.abs(o1[1 : 1 + len(alive), 2].astype(np.float64) - 1.0), atol=1e-5)


class _Robot:
    """Only what PolicyStep calls: send()."""

    def __init__(self) -> None:
        self.sent: list[Command] = []

    def send(self, cmd: Command) -> Command:
        self.sent.append(cmd)
        return cmd


class _Recorder:
    """A controller that records the observation and holds the current command."""

    def __init__(self) -> None:
        self.obs: np.ndarray | None = None

    def reset(self) -> None:
        pass

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.obs = np.array(obs)
        return np.asarray(obs[3:8], dtype=np.float64)


def _policy_step_observation(world, prof: Profile, last_cmd: Command) -> np.ndarray:
    """Run PolicyStep once on the world's rendered truth, as the oracle perception feeds it."""
    tracker = OracleTracker(world.truth, prof.camera.width)
    tracks = tracker.update([], None, world.t)
    tracker.lock(world.target_id)
    target = tracker.target()
    assert target is not None, "target not visible"
    pose = OraclePose(tracker).estimate(target.box, None, 0.0, 0.0)
    ctrl = _Recorder()
    comps = Components(prof, _Robot(), NoDetector(), tracker, OraclePose(tracker), ctrl, SafetyFilter(prof.safety, prof.distances, prof.limits))  # type: ignore[arg-type]
    bb = py_trees.blackboard.Client(name="test", namespace=keys.NAMESPACE)
    for k in (keys.TARGET, keys.TARGET_POSE, keys.TRACKS, keys.ROBOT_STATE, keys.PERCEPTION_AGE_S, keys.TICK):
        bb.register_key(key=k, access=py_trees.common.Access.WRITE)
    bb.set(keys.TARGET, target)
    bb.set(keys.TARGET_POSE, pose)
    bb.set(keys.TRACKS, tracks)
    bb.set(keys.ROBOT_STATE, world.robot_state())
    bb.set(keys.PERCEPTION_AGE_S, 0.0)
    bb.set(keys.TICK, 1)
    leaf = PolicyStep()
    leaf.setup(components=comps)
    # mid-follow: the leaf sent last_cmd on the previous tick (its velocities are the observation's)
    leaf._followed_at, leaf._last_sent = 0, last_cmd  # noqa: SLF001
    leaf.tick_once()
    assert ctrl.obs is not None, leaf.feedback_message
    return ctrl.obs


# (axis distance m, bearing of the person from the camera axis rad, head yaw, head pitch):
# ahead, to the side, head turned; front-surface distances 0.7 to 2 m
POSES = [
    (0.82, 0.0, 0.0, 0.15),
    (1.12, 0.0, 0.0, 0.15),
    (1.50, 0.0, 0.0, 0.05),
    (2.12, 0.0, 0.0, 0.10),
    (0.82, 0.35, 0.0, 0.15),
    (1.12, -0.35, 0.0, 0.25),
    (2.12, 0.35, 0.0, 0.10),
    (0.82, 0.0, 0.6, 0.15),
    (1.12, 0.2, -0.8, 0.0),
    (1.50, -0.3, 0.4, 0.35),
]


def test_kinematic_and_rendered_observations_agree() -> None:
    from follower.sim.world import SimWorld

    prof = _profile()
    params = FollowEnvParams.from_profile(prof, randomize=False, visible_box=True)
    env = FollowPersonEnv(params)
    env.reset(seed=0)
    core = env.core
    vel = np.array([0.2, -0.05, 0.3])
    errs, wheres = [], []
    for height, person_yaw in ((1.65, math.pi), (1.85, 2.0)):  # facing the robot; head turned away
        world = SimWorld(prof, room_scenario(), seed=0, distractors=0)
        try:
            pid = world.spawn_person(1.0, 0.0, 0.0, height, is_target=True)
            world.target_id = pid
            for r, bearing, yaw, pitch in POSES:
                ang = bearing + yaw
                px, py = r * math.cos(ang), r * math.sin(ang)
                # kinematic env: robot at the origin facing +x, no noise, measurement = truth
                core.rx[:], core.ry[:], core.rth[:] = 0.0, 0.0, 0.0
                core.px[:], core.py[:], core.height[:], core.pyaw[:] = px, py, height, ang + person_yaw
                core.cmd[0] = [*vel, yaw, pitch]
                core._perceive()
                core.meas[0] = [core.true_c[0, 0], core.true_c[0, 1], core.true_d[0]]
                kin = core.observation()[0]
                # pybullet: the same relative pose
                world.set_robot_pose(0.0, 0.0, 0.0)
                world.teleport_person(pid, px, py, ang + person_yaw)
                world._head = np.array([yaw, pitch])  # noqa: SLF001 - put the head there without rate limits
                world.step(0.0)  # re-pose the bodies and invalidate the render cache
                ps = _policy_step_observation(world, prof, Command(*vel, yaw, pitch))
                err = ps - kin
                errs.append(err)
                wheres.append(f"r={r} bearing={bearing} yaw={yaw} pitch={pitch} h={height} person_yaw={person_yaw:.2f}")
                where = f"r={r} bearing={bearing} yaw={yaw} pitch={pitch} h={height}: kin={kin} policystep={ps}"
                assert abs(err[0]) <= C_TOL, where
                assert abs(err[1]) <= C_TOL, where
                assert abs(err[2]) <= D_TOL, where
                np.testing.assert_allclose(ps[3:], kin[3:], atol=1e-6, err_msg=where)
        finally:
            world.close()
    e = np.abs(np.array(errs))
    print(f"max |err| cx={e[:, 0].max():.3f} ({wheres[int(e[:, 0].argmax())]}) cy={e[:, 1].max():.3f} ({wheres[int(e[:, 1].argmax())]}) d={e[:, 2].max():.4f}")
