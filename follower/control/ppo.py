"""The PPO follow policy at run time: onnxruntime, no torch.

The ONNX file (made by ``follower train policy``) maps the 8-d observation to the deterministic
(mean) delta action in [-1, 1]^5; :func:`follower.control.action.apply_action` turns it into an
absolute command exactly as the training env does.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from follower.config import LimitsConfig, Profile
from follower.control.action import apply_action
from follower.control.base import Controller
from follower.control.observation import OBS_DIM
from follower.errors import ModelFileError
from follower.onnx_session import load_session

TRAIN_COMMAND = "follower train policy --seed 0 --out models/policy.onnx"


class PPOController(Controller):
    """Deterministic PPO policy: ``act(obs)`` = current ``obs[3:8]`` + scaled delta, clipped to limits."""

    name = "ppo"

    def __init__(self, model_path: str | Path = "models/policy.onnx", limits: LimitsConfig | None = None, dt: float = 1.0 / 15.0):
        self.path = Path(model_path)
        self.limits = limits or LimitsConfig()
        self.dt = float(dt)
        self.session = load_session(self.path, "policy", TRAIN_COMMAND)
        inp = self.session.get_inputs()[0]
        self._input = inp.name
        if len(inp.shape) != 2 or inp.shape[1] != OBS_DIM:
            raise ModelFileError(
                f"policy model {self.path} expects input shape {inp.shape}, not (N, {OBS_DIM}); remake it with `{TRAIN_COMMAND}`"
            )

    @classmethod
    def from_profile(cls, profile: Profile) -> PPOController:
        return cls(profile.resolve(profile.controller.policy), profile.limits, profile.dt)

    def delta(self, obs: np.ndarray) -> np.ndarray:
        """The policy's raw action in [-1, 1]^5 for one observation ``(8,)`` or a batch ``(N, 8)``."""
        x = np.asarray(obs, dtype=np.float32)
        batch = x.reshape(-1, OBS_DIM)
        out = self.session.run(None, {self._input: batch})[0]
        return out.reshape(x.shape[:-1] + (out.shape[-1],))

    def act(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float64)
        return apply_action(x[..., 3:8], self.delta(x), self.limits, self.dt)
