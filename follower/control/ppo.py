"""The PPO follow policy at run time: onnxruntime, no torch.

The ONNX file (made by ``follower train policy``) maps the 8-d observation to the deterministic
(mean) delta action in [-1, 1]^5; :func:`follower.control.action.apply_action` turns it into an
absolute command exactly as the training env does. A policy trained with an action design
(``--design gaze``: the base's yaw rate on a heading law towards the person, no sideways speed,
the head's yaw and pitch on the proportional's laws) carries that design inside the ONNX graph, so
nothing here changes with it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from follower.config import LimitsConfig, Profile
from follower.control.action import apply_action
from follower.control.base import Controller
from follower.control.observation import ACT_DIM, OBS_DIM
from follower.errors import ModelFileError
from follower.onnx_session import load_session

TRAIN_COMMAND = "follower train policy --seed 0 --design gaze --out models/policy.onnx"


class PPOController(Controller):
    """Deterministic PPO policy: ``act(obs)`` = current ``obs[3:8]`` + scaled delta, clipped to limits."""

    name = "ppo"

    def __init__(self, model_path: str | Path = "models/policy.onnx", limits: LimitsConfig | None = None, dt: float = 1.0 / 15.0):
        self.path = Path(model_path)
        self.limits = limits or LimitsConfig()
        self.dt = float(dt)
        self.session = load_session(self.path, "policy", TRAIN_COMMAND)
        self._input = self._check_layout()

    def _check_layout(self) -> str:
        """The model must map float32 [N, 8] observations to one float [N, 5] action: say so at load,
        not at the first tick. Returns the input's name."""
        ins, outs = self.session.get_inputs(), self.session.get_outputs()
        expected = f"expected one float32 input [N, {OBS_DIM}] (the observation) and one float output [N, {ACT_DIM}] (the action)"

        def refuse(what: str) -> ModelFileError:
            return ModelFileError(f"policy model {self.path} {what}; {expected}; remake it with `{TRAIN_COMMAND}`")

        if len(ins) != 1:
            raise refuse(f"has {len(ins)} inputs ({', '.join(i.name for i in ins)})")
        inp = ins[0]
        if inp.type != "tensor(float)":
            raise refuse(f"takes {inp.type} input '{inp.name}'")
        if len(inp.shape) != 2 or inp.shape[1] != OBS_DIM:
            raise refuse(f"expects input shape {list(inp.shape)}, not (N, {OBS_DIM})")
        if len(outs) != 1:
            raise refuse(f"has {len(outs)} outputs ({', '.join(o.name for o in outs)})")
        if outs[0].type not in ("tensor(float)", "tensor(double)"):
            raise refuse(f"returns {outs[0].type}")
        try:
            probe = self.session.run(None, {inp.name: np.zeros((1, OBS_DIM), np.float32)})[0]
        except Exception as e:  # onnxruntime's own error types
            raise refuse(f"fails on a zero observation ({' '.join(str(e).split())[:120]})") from None
        if np.shape(probe) != (1, ACT_DIM):
            raise refuse(f"returns shape {list(np.shape(probe))} for one observation")
        return inp.name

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
