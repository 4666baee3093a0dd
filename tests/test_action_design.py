"""Issue #15's action design (heading law, lateral bound, the head's laws): env and exported actor agree, off by default."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from follower.config import LimitsConfig
from follower.control.action import apply_action
from follower.training.kinematic_env import (
    BatchedFollowVecEnv,
    FollowEnvParams,
    shape_actions,
    shaping_config,
)

DESIGN = {"heading_gain": 2.0, "heading_authority": 0.3, "lateral_bound": (0.3, 0.05), "pitch_gain": 0.5, "pitch_authority": 0.05,
          "head_gain": 0.6, "head_authority": 0.1}


def test_defaults_leave_actions_alone() -> None:
    assert shaping_config(FollowEnvParams.from_profile(None)) is None
    a = np.random.default_rng(0).uniform(-1, 1, (4, 5))
    np.testing.assert_array_equal(shape_actions(np.zeros((4, 8)), a, None), a)


def test_lateral_bound_and_heading_law_hold() -> None:
    p = FollowEnvParams.from_profile(None, randomize=False, **DESIGN)
    env = BatchedFollowVecEnv(8, 5, params=p)
    env.reset()
    rng = np.random.default_rng(1)
    step = shaping_config(p)["step_vy"]
    for _ in range(200):
        before = env.core.cmd[:, 1].copy()
        env.step(rng.uniform(-1, 1, (8, 5)))
        vx, vy = env.core.cmd[:, 0], env.core.cmd[:, 1]
        # within the bound, or (vx fell faster than vy may) shrinking at the acceleration limit
        assert np.all((np.abs(vy) <= 0.3 * np.abs(vx) + 0.05 + 1e-6) | np.isclose(np.abs(vy), np.abs(before) - step))
    # a person straight ahead, head turned 0.4 rad left: the law turns the base left
    o = np.zeros((1, 8))
    o[0, 6] = 0.4
    a = shape_actions(o, np.zeros((1, 5)), shaping_config(p))
    assert a[0, 2] > 0.0


def test_head_law_keeps_the_camera_on_the_person_whatever_the_policy_says() -> None:
    """The head yaw follows the proportional controller's law; the policy moves it by at most
    ``head_authority`` rad. 1038: a learned head yaw turned 40 deg away from a person 0.7 m in
    front who was backing the base up, and lost them."""
    p = FollowEnvParams.from_profile(None, randomize=False, **DESIGN)
    cfg = shaping_config(p)
    o = np.zeros((3, 8))
    o[:, 0] = [0.5, -0.5, 0.0]  # right of the image centre, left of it, centred
    o[:, 6] = -0.3  # head turned 0.3 rad right
    for policy in (-1.0, 0.0, 1.0):
        a = shape_actions(o, np.full((3, 5), policy), cfg)
        cmd = apply_action(o[:, 3:8], a, LimitsConfig(), p.dt)
        want = o[:, 6] - 0.6 * np.arctan(o[:, 0] * cfg["tan_h"]) + 0.1 * policy
        step = min(cfg["scale_yaw"], LimitsConfig().head_speed * p.dt)
        np.testing.assert_allclose(cmd[:, 3], o[:, 6] + np.clip(want - o[:, 6], -step, step), atol=1e-9)
    # a person at the image's right edge: the head turns right (negative yaw) even against the policy
    a = shape_actions(o[:1] * 0 + np.array([[1.0, 0, 0, 0, 0, 0, 0.0, 0]]), np.full((1, 5), 1.0), cfg)
    assert a[0, 3] < 0.0


def test_exported_actor_applies_the_same_design(tmp_path: Path) -> None:
    torch = pytest.importorskip("torch")
    from follower.control.ppo import PPOController
    from follower.training.policy import _build_actor, export_actor, load_torch_actor

    p = FollowEnvParams.from_profile(None, **DESIGN)
    torch.manual_seed(0)
    raw = _build_actor()
    shaped = _build_actor(shaping=shaping_config(p))
    shaped.load_state_dict(raw.state_dict())
    out, pt = export_actor(shaped.eval(), tmp_path / "p.onnx")
    ctl = PPOController(out)
    back = load_torch_actor(pt)
    obs = np.random.default_rng(2).uniform(-1, 1, (64, 8)).astype(np.float32)
    obs[:, 2] += 1.5
    obs[:, 3:6] *= np.array([0.5, 0.3, 1.0], dtype=np.float32)  # commands within the limits
    with torch.no_grad():
        ref = shape_actions(obs, raw(torch.as_tensor(obs)).numpy(), shaping_config(p))
        np.testing.assert_allclose(back(torch.as_tensor(obs)).numpy(), ref, atol=1e-5)
    np.testing.assert_allclose(ctl.delta(obs), ref, atol=1e-5)
    cmd = apply_action(obs[:, 3:8], ctl.delta(obs), LimitsConfig(), 1 / 15)
    step = shaping_config(p)["step_vy"]
    ok = (np.abs(cmd[:, 1]) <= 0.3 * np.abs(cmd[:, 0]) + 0.05 + 1e-5) | np.isclose(np.abs(cmd[:, 1]), np.abs(obs[:, 4]) - step, atol=1e-5)
    assert ok.all()


def test_committed_policy_faces_the_person_in_the_kinematic_env() -> None:
    """models/policy.onnx, if trained with a design, keeps the base turned to the person (|bearing| small)."""
    import json

    from follower.control.ppo import PPOController
    from follower.training.policy import exported_params

    path = Path(__file__).resolve().parent.parent / "models" / "policy.onnx"
    meta = path.with_suffix(".json")
    design = json.loads(meta.read_text()).get("design") if meta.exists() else None
    if not path.exists() or design not in ("facing", "gaze"):
        pytest.skip("the committed policy was not trained with --design facing or gaze")
    ctl = PPOController(path)
    env = BatchedFollowVecEnv(4, 123, params=exported_params(design))
    obs = env.reset()
    bearings, lateral = [], []
    for _ in range(600):
        obs, _, done, _ = env.step(ctl.delta(obs))
        bearings.append(np.abs(env.core.true_bearing[~done]))
        lateral.append(np.abs(env.core.cmd[:, 1]))
    assert np.degrees(np.concatenate(bearings).mean()) < 10.0
    assert np.max(lateral) < 1e-9  # no sideways speed at all
