"""Control: the kinematic MDP (checkers, seeding, batched == single), the PPO controller, training."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from follower import geometry
from follower.config import DistanceConfig, LimitsConfig, Profile
from follower.control.action import ACTION_SCALE, apply_action
from follower.errors import ModelFileError
from follower.training.kinematic_env import (
    BatchedFollowVecEnv,
    FollowEnvParams,
    FollowPersonEnv,
    project_top,
)

REPO = Path(__file__).resolve().parent.parent


def _rollout(env: FollowPersonEnv, seed: int, actions: np.ndarray) -> tuple[np.ndarray, list[float]]:
    obs, _ = env.reset(seed=seed)
    out, rew = [obs], []
    for a in actions:
        obs, r, term, trunc, _ = env.step(a)
        out.append(obs)
        rew.append(r)
        if term or trunc:
            break
    return np.array(out), rew


def test_gymnasium_and_sb3_checkers_pass() -> None:
    from gymnasium.utils.env_checker import check_env as gym_check
    from stable_baselines3.common.env_checker import check_env as sb3_check

    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a checker warning is a failure here
        gym_check(FollowPersonEnv(), skip_render_check=True)
        sb3_check(FollowPersonEnv(), warn=True)


def test_registered_id_makes_the_env() -> None:
    import gymnasium as gym

    import follower.training  # noqa: F401  (registers the id)

    env = gym.make("follower/FollowPerson-v0")
    obs, _ = env.reset(seed=3)
    assert obs.shape == (8,) and env.observation_space.contains(obs)


def test_same_seed_same_rollout_and_other_seed_differs() -> None:
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(300, 5)).astype(np.float32) * 0.3
    a_obs, a_rew = _rollout(FollowPersonEnv(), 7, actions)
    b_obs, b_rew = _rollout(FollowPersonEnv(), 7, actions)
    c_obs, _ = _rollout(FollowPersonEnv(), 8, actions)
    assert np.array_equal(a_obs, b_obs) and a_rew == b_rew
    assert not np.array_equal(a_obs[:5], c_obs[:5])


def test_batched_env_agrees_with_single_env() -> None:
    """Env i of BatchedFollowVecEnv(n, seed) is FollowPersonEnv reset with seed + i (auto-reset included)."""
    n, seed, steps = 3, 42, 400
    rng = np.random.default_rng(1)
    actions = rng.uniform(-1, 1, size=(steps, n, 5)).astype(np.float32)
    vec = BatchedFollowVecEnv(n, seed)
    first = vec.reset()
    record = [vec.step(actions[t]) for t in range(steps)]  # (obs after auto-reset, reward, done, infos)
    for i in range(n):
        env = FollowPersonEnv()
        obs, _ = env.reset(seed=seed + i)
        np.testing.assert_array_equal(obs, first[i])
        episodes = 0
        for t in range(steps):
            obs, r, term, trunc, _ = env.step(actions[t, i])
            vobs, vrew, vdone, vinfo = record[t]
            assert (term or trunc) == bool(vdone[i])
            assert r == pytest.approx(float(vrew[i]), abs=1e-3)
            if term or trunc:
                episodes += 1
                np.testing.assert_array_equal(obs, vinfo[i]["terminal_observation"])
                obs, _ = env.reset()
            np.testing.assert_array_equal(obs, vobs[i])
        assert episodes >= 1  # random actions fail quickly: auto-reset was exercised


def test_observation_matches_geometry_projection() -> None:
    """cx, cy are the body centre seen through geometry.base_to_optical + the profile's pinhole."""
    rng = np.random.default_rng(2)
    pts = rng.normal(size=(20, 3)) * [0.5, 0.5, 0.2] + [1.5, 0.0, 0.9]
    yaw, pitch = rng.uniform(-1, 1, 20), rng.uniform(-0.5, 0.4, 20)
    batched = project_top(pts, yaw, pitch)
    ref = np.stack([geometry.base_to_optical(pts[i], "top", yaw[i], pitch[i]) for i in range(20)])
    np.testing.assert_allclose(batched, ref, atol=1e-12)

    params = FollowEnvParams.from_profile(randomize=False)
    env = FollowPersonEnv(params)
    obs, _ = env.reset(seed=5)
    c = env.core
    p_base = np.array([c.px[0], c.py[0], params.centre_fraction * c.height[0]])  # robot at origin, facing +x
    x, y, z = geometry.base_to_optical(p_base, "top", float(obs[6]), float(obs[7]))
    cam = Profile().camera
    fx = cam.width / 2 / np.tan(np.radians(cam.rgb_hfov_deg) / 2)
    fy = cam.height / 2 / np.tan(np.radians(cam.rgb_vfov_deg) / 2)
    u, v = fx * x / z + cam.width / 2, fy * y / z + cam.height / 2
    assert obs[0] == pytest.approx((u - 160) / 160, abs=1e-5)
    assert obs[1] == pytest.approx((v - 120) / 120, abs=1e-5)
    assert obs[2] == pytest.approx(np.hypot(c.px[0], c.py[0]), abs=1e-5)
    # person left of the robot (y > 0) appears left in the image (cx < 0) and vice versa
    assert np.sign(obs[0]) == -np.sign(c.py[0])


def test_reward_and_termination() -> None:
    params = FollowEnvParams.from_profile(randomize=False)
    env = FollowPersonEnv(params)
    env.reset(seed=0)
    _, r, term, trunc, info = env.step(np.zeros(5, dtype=np.float32))
    assert not term and not trunc
    assert r == pytest.approx(1.0 - abs(info["distance"] - 1.0))
    # drive straight back at full speed: the person is left behind, d > 2 m ends it with -2000
    for _ in range(600):
        _, r, term, trunc, info = env.step(np.array([-1, 0, 0, 0, 0], dtype=np.float32))
        if term:
            break
    assert term and r == -2000.0


def test_truncation_at_time_limit() -> None:
    params = FollowEnvParams.from_profile(randomize=False, max_steps=5)
    env = FollowPersonEnv(params)
    env.reset(seed=0)
    flags = [env.step(np.zeros(5, dtype=np.float32))[2:4] for _ in range(5)]
    assert flags[-1] == (False, True) and all(f == (False, False) for f in flags[:-1])


def test_velocities_and_head_respect_limits() -> None:
    lim = LimitsConfig()
    dt = 1.0 / 15.0
    cmd = np.zeros(5)
    for _ in range(100):
        new = apply_action(cmd, np.ones(5), lim, dt)
        assert np.all(np.abs(new[:2] - cmd[:2]) <= lim.max_acc * dt + 1e-12)
        assert abs(new[2] - cmd[2]) <= lim.max_acc_theta * dt + 1e-12
        cmd = new
    assert cmd.tolist() == pytest.approx([lim.max_vx, lim.max_vy, lim.max_vtheta, lim.head_yaw_max, lim.head_pitch_max])
    # the env clips the same way: pushing every delta to -1 ends at the lower limits
    env = FollowPersonEnv(FollowEnvParams.from_profile(randomize=False, distances=DistanceConfig.model_construct(desired_m=1.0, min_m=0.01, max_m=100.0)))  # never fails: the test watches the clipping)
    env.reset(seed=1)
    hi = env.observation_space.high
    lo = env.observation_space.low
    for _ in range(60):
        obs, *_ = env.step(-np.ones(5, dtype=np.float32))
        assert np.all(obs[3:] >= lo[3:] - 1e-6) and np.all(obs[3:] <= hi[3:] + 1e-6)
    assert obs[3] == pytest.approx(-lim.max_vx) and obs[6] == pytest.approx(lim.head_yaw_min, abs=1e-6)
    assert ACTION_SCALE.shape == (5,)


def test_ppo_controller_missing_or_broken_model(tmp_path: Path) -> None:
    from follower.control.ppo import PPOController

    with pytest.raises(ModelFileError, match="follower train policy --seed 0 --design gaze --out models/policy.onnx"):
        PPOController(tmp_path / "nope.onnx")
    bad = tmp_path / "bad.onnx"
    bad.write_bytes(b"not an onnx file")
    with pytest.raises(ModelFileError, match="bad.onnx"):
        PPOController(bad)


TINY_STEPS = 60_000  # a few seconds of CPU: enough to leave the random policy far behind
TINY_THRESHOLD = -1000.0  # zero actions score about -1930; seed 0 reaches about -460 at 60k steps
SMOKE_STEPS = 300_000
SMOKE_THRESHOLD = 1800.0  # seed 0 reaches about 2210 at 300k steps; the margin absorbs library drift


@pytest.fixture(scope="module")
def trained_tiny(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    from follower.training.policy import train_policy

    out = tmp_path_factory.mktemp("policy") / "policy.onnx"
    return train_policy(TINY_STEPS, seed=0, out=out, progress=False), out


def test_tiny_training_learns_and_writes_all_artifacts(trained_tiny: tuple[dict, Path]) -> None:
    metrics, out = trained_tiny
    assert metrics["steps"] >= TINY_STEPS
    assert metrics["mean_return"] > TINY_THRESHOLD
    for p in (out, out.with_suffix(".pt"), out.with_name("policy_curve.png"), out.with_suffix(".json")):
        assert p.is_file() and p.stat().st_size > 0


@pytest.mark.slow
def test_training_smoke_reaches_threshold(tmp_path: Path) -> None:
    from follower.training.policy import train_policy

    metrics = train_policy(SMOKE_STEPS, seed=0, out=tmp_path / "policy.onnx", progress=False)
    assert metrics["mean_return"] > SMOKE_THRESHOLD


def test_onnx_controller_equals_torch_actor(trained_tiny: tuple[dict, Path]) -> None:
    import torch

    from follower.control.ppo import PPOController
    from follower.training.policy import load_torch_actor

    _, out = trained_tiny
    actor = load_torch_actor(out.with_suffix(".pt"))
    ctl = PPOController(out)
    env = BatchedFollowVecEnv(16, 3)
    obs = env.reset()
    assert actor.obs_std.min() > 0 and not np.allclose(actor.obs_std.numpy(), 1.0)  # normalisation folded in
    for _ in range(20):
        with torch.no_grad():
            ref = actor(torch.as_tensor(obs)).numpy()
        np.testing.assert_allclose(ctl.delta(obs), ref, atol=1e-5)
        for o, a in zip(obs, ref, strict=True):
            np.testing.assert_allclose(ctl.act(o), apply_action(o[3:8], a, LimitsConfig(), 1 / 15), atol=1e-5)
        obs, *_ = env.step(ref)


@pytest.mark.slow
def test_training_reaches_target() -> None:
    """The full default run (as `follower train policy --seed 0`) reaches the issue's target with margin."""
    import tempfile

    from follower.training.policy import train_policy

    with tempfile.TemporaryDirectory() as d:
        metrics = train_policy(None, seed=0, out=Path(d) / "policy.onnx", progress=False)
    assert metrics["mean_return"] >= 2350.0


def test_committed_policy_if_present() -> None:
    """The shipped models/policy.onnx loads and keeps the person in range on a few seeds."""
    path = REPO / "models" / "policy.onnx"
    if not path.exists():
        pytest.skip("models/policy.onnx not produced yet")
    import json

    from follower.control.ppo import PPOController
    from follower.training.policy import evaluate, exported_params

    ctl = PPOController(path)
    meta = path.with_suffix(".json")
    design = json.loads(meta.read_text()).get("design") if meta.exists() else None
    rets = evaluate(ctl.delta, episodes=4, seed=123, params=exported_params(design))  # the observation it was trained on
    assert rets.min() > 2000.0


def test_pass_by_walks_past_a_still_robot_at_the_drawn_offset() -> None:
    """Every turn a pass-by: the person comes at the robot and passes it at 0.7-1.1 m, then goes on."""
    from follower.training.kinematic_env import KinematicFollowCore

    p = FollowEnvParams.from_profile(
        None, p_walk=0.0, p_turn=1.0, p_face_robot=1.0, p_pass_by=1.0, randomize=False,
        init_distance=(2.0, 2.0), person_speed=(0.3, 0.3), max_steps=10_000,
    )
    core = KinematicFollowCore(16, p)
    for i in range(16):
        core.set_rng(i, np.random.default_rng(i))
    core.reset_idx(np.arange(16))
    still = np.zeros((16, 5))  # zero deltas: the base never moves
    dist, side = [], []
    for _ in range(int(40 / p.dt)):
        core.step(still)
        dist.append(np.hypot(core.px, core.py))
        side.append(np.arctan2(core.py, core.px))
    dist = np.array(dist)
    assert dist.min() > 0.7 - 0.05  # never closer than the smallest offset
    assert np.all(dist.min(axis=0) < 1.1 + 0.05)  # but every person did come past
    # ... and went on past the robot: seen on both sides of it (bearing spread over 120 degrees)
    spread = np.ptp(np.unwrap(np.array(side), axis=0), axis=0)
    assert np.all(spread > np.radians(120))
