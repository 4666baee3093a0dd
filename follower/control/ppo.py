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

TRAIN_COMMAND = "follower train policy --seed 0 --out models/policy.onnx"


class PPOController(Controller):
    """Deterministic PPO policy: ``act(obs)`` = current ``obs[3:8]`` + scaled delta, clipped to limits."""

    name = "ppo"

    def __init__(self, model_path: str | Path = "models/policy.onnx", limits: LimitsConfig | None = None, dt: float = 1.0 / 15.0):
        self.path = Path(model_path)
        self.limits = limits or LimitsConfig()
        self.dt = float(dt)
        if not self.path.is_file():
            raise ModelFileError(f"policy model not found: {self.path} (make it with: {TRAIN_COMMAND})")
        try:
            import onnxruntime as ort

            so = ort.SessionOptions()
            so.intra_op_num_threads = 1
            so.inter_op_num_threads = 1
            so.log_severity_level = 3
            self.session = ort.InferenceSession(str(self.path), sess_options=so, providers=["CPUExecutionProvider"])
            self._input = self.session.get_inputs()[0].name
            shape = self.session.get_inputs()[0].shape
            if len(shape) != 2 or shape[1] != OBS_DIM:
                raise ValueError(f"expects input shape (N, {OBS_DIM}), model has {shape}")
        except Exception as e:  # noqa: BLE001 - any failure to load is the same user problem
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise ModelFileError(f"cannot read policy model {self.path}: {msg} (remake it with: {TRAIN_COMMAND})") from None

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
