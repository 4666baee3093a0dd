"""Train the PPO follow policy on the batched kinematic env and export it (ONNX + torch).

``train_policy(None, seed=0, out=Path("models/policy.onnx"))`` writes, next to ``out``:
``policy.onnx`` (deterministic actor, input ``obs`` (N, 8) float32, output ``action`` (N, 5) in
[-1, 1]), ``policy.pt`` (the same actor's weights, see :func:`load_torch_actor`),
``policy_curve.png`` (moving average of training returns, like the paper's Fig. 12) and
``policy.json`` (the metrics). Settings follow design.md (measured on these 2-core machines).
torch and stable-baselines3 are imported here only: nothing at run time needs them.
"""

from __future__ import annotations

import json
import time
import warnings
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from follower.control.action import ACTION_SCALE
from follower.control.observation import ACT_DIM, OBS_DIM
from follower.progress import ProgressBar
from follower.training.kinematic_env import (
    BatchedFollowVecEnv,
    FollowEnvParams,
    shaping_config,
)

DEFAULT_STEPS = 1_000_000
EVAL_SEED = 10_000  # evaluation episode i uses seed EVAL_SEED + i
EVAL_EPISODES = 32
VALIDATION_SEED = 20_000  # checkpoints are chosen on these seeds, never on the evaluation seeds
CHECK_EVERY = 250_000  # steps between checkpoint validations (the best one is exported)
HIDDEN = (64, 64)
OBS_CLIP = 10.0  # VecNormalize's default clip_obs
NORM_OBS = True
LOG_STD_INIT = -1.0  # exploration std about 0.37 of the action range at the start
LR_FINAL_FRACTION = 0.05  # learning rate decays linearly to this fraction of its start
PPO_SETTINGS: dict[str, Any] = dict(
    n_steps=64, batch_size=512, n_epochs=10, learning_rate=1e-3, gamma=0.99, gae_lambda=0.95, clip_range=0.2, ent_coef=0.0
)
N_ENVS = 64
# Named env settings for `follower train policy --design NAME` (issue #15). None / absent: the
# paper's MDP as the committed policy was first trained (body-centre observation, free actions).
# "facing": the visible-box observation of the rendered world, the base's yaw rate on a fixed law
# towards the person's bearing (1.8 rad/s per rad, the proportional's k_bearing; the policy adds at
# most 0.3 rad/s), no sideways speed (|vy| <= 0), and the head pitch on the proportional
# controller's law: the policy keeps vx and the head yaw, and faces the person. (|vy| <= 0.2 |vx| +
# 0.05 m/s, gain 2.0, pinned the base on scenario 3's door jamb; vy = 0 did not.)
# "gaze" (the committed policy): "facing" with the head yaw on the proportional's law too (k_head
# 0.6; the policy adds at most 0.1 rad): the learned head yaw turned away from a person walking
# back at the base and lost them (generated layouts 1000, 1030, 1038); the policy keeps vx.
_FACING: dict[str, Any] = dict(visible_box=True, heading_gain=1.8, heading_authority=0.3, lateral_bound=(0.0, 0.0), pitch_gain=0.5)
DESIGNS: dict[str, dict[str, Any]] = {"facing": _FACING, "gaze": {**_FACING, "head_gain": 0.6, "head_authority": 0.1}}


def design_params(design: str | None) -> FollowEnvParams | None:
    """The env parameters of a named design (None: the default env)."""
    if design is None:
        return None
    if design not in DESIGNS:
        raise ValueError(f"unknown policy design {design!r}; known: {', '.join(sorted(DESIGNS))}")
    return FollowEnvParams.from_profile(None, **DESIGNS[design])


def exported_params(design: str | None) -> FollowEnvParams | None:
    """The env to evaluate an *exported* policy of ``design`` in: its observation, no action design
    (the exported actor applies that itself; the env must not apply it a second time)."""
    p = design_params(design)
    if p is None:
        return None
    return replace(p, heading_gain=0.0, heading_authority=0.0, lateral_bound=None, pitch_gain=0.0, pitch_authority=0.0,
                   head_gain=0.0, head_authority=0.0)


def evaluate(
    policy: Callable[[np.ndarray], np.ndarray],
    episodes: int = EVAL_EPISODES,
    seed: int = EVAL_SEED,
    params: FollowEnvParams | None = None,
) -> np.ndarray:
    """Return of one episode per seed ``seed + i`` (batched), ``policy`` maps (N, 8) obs -> (N, 5) actions."""
    env = BatchedFollowVecEnv(episodes, seed, params=params)
    obs = env.reset()
    ret = np.zeros(episodes)
    done = np.zeros(episodes, dtype=bool)
    while not done.all():
        obs, rew, d, _ = env.step(policy(obs))
        ret += np.where(done, 0.0, rew)
        done |= d
    return ret


def evaluate_controller(controller: Any, episodes: int = EVAL_EPISODES, seed: int = EVAL_SEED, params: FollowEnvParams | None = None) -> np.ndarray:
    """Evaluate a :class:`follower.control.base.Controller` (absolute commands) on the env.

    The absolute command is turned back into the delta action that produces it (clipped to
    [-1, 1]), so limits apply exactly as they do to the policy.
    """
    def policy(obs: np.ndarray) -> np.ndarray:
        cmds = np.stack([np.asarray(controller.act(o), dtype=np.float64)[:5] for o in obs])
        return np.clip((cmds - obs[:, 3:8]) / ACTION_SCALE, -1.0, 1.0)

    if hasattr(controller, "reset"):
        controller.reset()
    return evaluate(policy, episodes, seed, params)


def _build_actor(hidden: tuple[int, ...] = HIDDEN, shaping: dict[str, float] | None = None):
    import torch  # lazy: torch, only to train
    from torch import nn  # lazy: torch, only to train

    class Actor(nn.Module):
        """Deterministic actor: normalised obs -> mean action, clipped to [-1, 1] as SB3's predict does.

        The observation normalisation of training (VecNormalize) is folded in as two buffers; with
        ``shaping`` (:func:`follower.training.kinematic_env.shaping_config`) the env's action design
        (:func:`~follower.training.kinematic_env.shape_actions`) follows the network's output, so the
        exported action is the one the env applied in training.
        """

        def __init__(self) -> None:
            super().__init__()
            self.register_buffer("obs_mean", torch.zeros(OBS_DIM))
            self.register_buffer("obs_std", torch.ones(OBS_DIM))
            self.obs_clip = float(OBS_CLIP)
            layers: list[nn.Module] = []
            d = OBS_DIM
            for h in hidden:
                layers += [nn.Linear(d, h), nn.Tanh()]
                d = h
            layers.append(nn.Linear(d, ACT_DIM))
            self.net = nn.Sequential(*layers)
            self.shaping = dict(shaping) if shaping else None

        def forward(self, obs: torch.Tensor) -> torch.Tensor:
            x = torch.clamp((obs - self.obs_mean) / self.obs_std, -self.obs_clip, self.obs_clip)
            a = torch.clamp(self.net(x), -1.0, 1.0)
            return a if self.shaping is None else self._shape(obs, a)

        def _shape(self, obs: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
            """shape_actions in torch (same order of operations)."""
            c = self.shaping
            cols = list(torch.unbind(a, dim=-1))
            if c["heading_gain"] > 0.0:
                bearing = obs[..., 6] - torch.atan(obs[..., 0] * c["tan_h"])
                target = torch.clamp(c["heading_gain"] * bearing + c["heading_authority"] * cols[2], -c["max_vtheta"], c["max_vtheta"])
                cols[2] = torch.clamp((target - obs[..., 5]) / c["scale_vtheta"], -1.0, 1.0)
            if c["lateral_k"] >= 0.0:
                vx = torch.clamp(obs[..., 3] + torch.clamp(cols[0] * c["scale_vx"], -c["step_vx"], c["step_vx"]), -c["max_vx"], c["max_vx"])
                bound = torch.clamp(c["lateral_k"] * torch.abs(vx) + c["lateral_c"], max=c["max_vy"])
                vy = obs[..., 4] + torch.clamp(cols[1] * c["scale_vy"], -c["step_vy"], c["step_vy"])
                vy = torch.maximum(torch.minimum(vy, bound), -bound)
                cols[1] = torch.clamp((vy - obs[..., 4]) / c["scale_vy"], -1.0, 1.0)
            if c.get("pitch_gain", 0.0) > 0.0:
                target = obs[..., 7] + c["pitch_gain"] * torch.atan(obs[..., 1] * c["tan_v"]) + c["pitch_authority"] * cols[4]
                target = torch.clamp(target, c["pitch_min"], c["pitch_max"])
                cols[4] = torch.clamp((target - obs[..., 7]) / c["scale_pitch"], -1.0, 1.0)
            if c.get("head_gain", 0.0) > 0.0:
                target = obs[..., 6] - c["head_gain"] * torch.atan(obs[..., 0] * c["tan_h"]) + c["head_authority"] * cols[3]
                target = torch.clamp(target, c["yaw_min"], c["yaw_max"])
                cols[3] = torch.clamp((target - obs[..., 6]) / c["scale_yaw"], -1.0, 1.0)
            return torch.stack(cols, dim=-1)

    return Actor()


def actor_from_sb3(model: Any, vecnorm: Any = None):
    """Copy SB3's policy trunk + action head (and ``vecnorm``'s obs statistics) into one module."""
    import torch  # lazy: torch, only to train

    actor = _build_actor()
    if vecnorm is not None and vecnorm.norm_obs:
        rms = vecnorm.obs_rms
        with torch.no_grad():
            actor.obs_mean.copy_(torch.as_tensor(rms.mean, dtype=torch.float32))
            actor.obs_std.copy_(torch.as_tensor(np.sqrt(rms.var + vecnorm.epsilon), dtype=torch.float32))
        actor.obs_clip = float(vecnorm.clip_obs)
    linears_src = [m for m in model.policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    linears_src.append(model.policy.action_net)
    linears_dst = [m for m in actor.net if isinstance(m, torch.nn.Linear)]
    with torch.no_grad():
        for s, d in zip(linears_src, linears_dst, strict=True):
            d.weight.copy_(s.weight)
            d.bias.copy_(s.bias)
    return actor.eval()


def load_torch_actor(path: str | Path):
    """Rebuild the actor saved by :func:`train_policy` (``policy.pt``)."""
    import torch  # lazy: torch, only to train

    blob = torch.load(Path(path), map_location="cpu", weights_only=True)
    actor = _build_actor(tuple(blob["hidden"]), blob.get("shaping"))
    actor.load_state_dict(blob["state_dict"])
    actor.obs_clip = float(blob.get("obs_clip", OBS_CLIP))
    return actor.eval()


def export_actor(actor: Any, out: Path) -> tuple[Path, Path]:
    """Write ``out`` (ONNX, one file) and ``out.with_suffix('.pt')``."""
    import torch  # lazy: torch, only to train

    out.parent.mkdir(parents=True, exist_ok=True)
    dummy = torch.zeros(1, OBS_DIM)
    with warnings.catch_warnings():  # the classic exporter warns that it is legacy; it writes one file
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.onnx.export(
            actor,
            (dummy,),
            str(out),
            input_names=["obs"],
            output_names=["action"],
            dynamic_axes={"obs": {0: "batch"}, "action": {0: "batch"}},
            opset_version=17,
            dynamo=False,
        )
    pt = out.with_suffix(".pt")
    blob = {"state_dict": actor.state_dict(), "hidden": list(HIDDEN), "obs_clip": actor.obs_clip, "obs_dim": OBS_DIM, "act_dim": ACT_DIM}
    if actor.shaping is not None:
        blob["shaping"] = dict(actor.shaping)
    torch.save(blob, pt)
    return out, pt


def plot_curve(
    returns: list[float],
    ends: list[int],
    out_png: Path,
    eval_return: float | None = None,
    checks: list[tuple[int, int, float]] | None = None,
    window: int = 100,
) -> None:
    """Moving average of training episode returns (the paper's Fig. 12), over training steps."""
    import matplotlib  # lazy: heavy, only for the plot

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt  # lazy: after matplotlib.use

    r = np.asarray(returns, dtype=np.float64)
    x = np.asarray(ends, dtype=np.float64)
    fig, ax = plt.subplots(figsize=(7, 4))
    if r.size:
        w = min(window, r.size)
        ma = np.convolve(r, np.ones(w) / w, mode="valid")
        ax.plot(x[w - 1 :], ma, label=f"training return, moving average of {w} episodes")
    if checks:
        ax.plot([c[0] for c in checks], [c[2] for c in checks], "o", color="tab:orange", label="validation (deterministic, 32 seeds)")
    ax.axhline(2500.0, color="grey", ls="--", lw=0.8, label="best possible (2500)")
    if eval_return is not None:
        ax.axhline(eval_return, color="tab:green", ls=":", label=f"deterministic eval: {eval_return:.0f}")
    ax.set_xlabel("training steps")
    ax.set_ylabel("cumulative reward per episode")
    ax.set_title("PPO on the kinematic follow env")
    ax.legend(loc="lower right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=100)
    plt.close(fig)


def train_policy(
    steps: int | None, seed: int, out: Path, progress: bool = True, params: FollowEnvParams | None = None, design: str | None = None
) -> dict:
    """Train, evaluate (deterministic, 32 fixed seeds) and export; returns the metrics.

    Every ``CHECK_EVERY`` steps the deterministic actor is validated on 32 other fixed seeds and
    the best checkpoint is kept (PPO here sometimes drops for a while late in training); the
    reported ``mean_return`` is that checkpoint's return on the evaluation seeds.
    """
    import torch  # lazy: torch, only to train
    from stable_baselines3 import PPO  # lazy: heavy, only to train
    from stable_baselines3.common.callbacks import BaseCallback  # lazy: heavy
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize  # lazy: heavy

    torch.set_num_threads(1)
    if design is not None:
        if params is not None:
            raise ValueError("give params or design, not both")
        params = design_params(design)
    steps = int(steps or DEFAULT_STEPS)
    out = Path(out)
    t0 = time.perf_counter()
    env = VecNormalize(
        VecMonitor(BatchedFollowVecEnv(N_ENVS, seed, params=params)), norm_obs=NORM_OBS, norm_reward=True, clip_obs=OBS_CLIP, gamma=PPO_SETTINGS["gamma"]
    )
    settings = dict(PPO_SETTINGS)
    lr0 = settings.pop("learning_rate")
    model = PPO(
        "MlpPolicy",
        env,
        learning_rate=lambda remaining: lr0 * (LR_FINAL_FRACTION + (1.0 - LR_FINAL_FRACTION) * remaining),
        policy_kwargs=dict(net_arch=dict(pi=list(HIDDEN), vf=list(HIDDEN)), activation_fn=torch.nn.Tanh, log_std_init=LOG_STD_INIT),
        seed=seed,
        device="cpu",
        verbose=0,
        **settings,
    )
    returns: list[float] = []
    ends: list[int] = []  # training step at which each episode ended
    checks: list[tuple[int, int, float]] = []  # (steps, training episodes, validation mean return)
    best: dict[str, Any] = {"score": -np.inf, "actor": None, "steps": 0}

    def run(actor: Any, seed0: int) -> np.ndarray:
        def policy(obs: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                return actor(torch.as_tensor(obs, dtype=torch.float32)).numpy()

        return evaluate(policy, EVAL_EPISODES, seed0, params)

    def checkpoint() -> None:
        actor = actor_from_sb3(model, env)
        score = float(run(actor, VALIDATION_SEED).mean())
        checks.append((int(model.num_timesteps), len(returns), score))
        if score > best["score"]:
            best.update(score=score, actor=actor, steps=int(model.num_timesteps))

    class _Cb(BaseCallback):
        def __init__(self, bar: ProgressBar) -> None:
            super().__init__()
            self.bar = bar
            self.next_check = CHECK_EVERY

        def _on_step(self) -> bool:
            for info in self.locals["infos"]:
                ep = info.get("episode")
                if ep is not None:
                    returns.append(float(ep["r"]))
                    ends.append(int(self.num_timesteps))
            if self.num_timesteps >= self.next_check and steps - self.num_timesteps >= CHECK_EVERY // 2:
                self.next_check += CHECK_EVERY
                checkpoint()
            ma = np.mean(returns[-100:]) if returns else float("nan")
            val = f"  validation {checks[-1][2]:6.0f}" if checks else ""
            self.bar.update(int(self.num_timesteps), info=f"return(100 ep) {ma:6.0f}{val}")
            return True

    with ProgressBar(progress, "PPO", steps) as bar:
        model.learn(total_timesteps=steps, callback=_Cb(bar))
    if checks:
        checkpoint()
    else:  # one candidate only (short runs): nothing to choose between
        best.update(actor=actor_from_sb3(model, env), steps=int(model.num_timesteps))
    train_s = time.perf_counter() - t0

    rets = run(best["actor"], EVAL_SEED)
    wall = time.perf_counter() - t0
    # the env applied the action design in training and evaluation; the exported actor applies it itself
    best["actor"].shaping = shaping_config(params) if params is not None else None
    export_actor(best["actor"], out)
    metrics = {
        "mean_return": float(rets.mean()),
        "wall_time_s": float(wall),
        "steps": int(model.num_timesteps),
        "train_time_s": float(train_s),
        "seed": int(seed),
        "eval_episodes": EVAL_EPISODES,
        "eval_seed": EVAL_SEED,
        "eval_min_return": float(rets.min()),
        "eval_failures": int((rets < 0).sum()),
        "selected_checkpoint_steps": best["steps"],
        "validation": [{"steps": s_, "episodes": e_, "mean_return": v_} for s_, e_, v_ in checks],
        "training_episodes": len(returns),
        "torch_threads": torch.get_num_threads(),
    }
    if design is not None:
        metrics["design"] = design
    if params is not None:
        metrics["visible_box"] = bool(params.visible_box)
    if best["actor"].shaping is not None:
        metrics["action_design"] = best["actor"].shaping
    plot_curve(returns, ends, out.with_name(out.stem + "_curve.png"), metrics["mean_return"], checks)
    out.with_suffix(".json").write_text(json.dumps(metrics, indent=2) + "\n")
    return metrics
