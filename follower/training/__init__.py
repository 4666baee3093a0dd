"""Everything that *makes* the learned artifacts: data generation, networks, environments, PPO.

Nothing here runs on the robot. The runtime packages (``perception``, ``control``, ``hw``,
``behaviors``) never import this package, torch, gymnasium or stable-baselines3; they load the
ONNX files these modules export.

Importing this package registers the Gymnasium environments (lazily: each env module loads on
``gym.make``): ``follower/FollowPerson-v0`` (the batched kinematic MDP PPO trains on) and
``follower/FollowPersonPybullet-v0`` (the pybullet world, for validation).
"""

ENV_ID = "follower/FollowPerson-v0"
PYBULLET_ENV_ID = "follower/FollowPersonPybullet-v0"


def _register() -> None:
    import gymnasium as gym  # lazy: only training and its tests need gymnasium

    if ENV_ID not in gym.envs.registry:
        gym.register(id=ENV_ID, entry_point="follower.training.kinematic_env:FollowPersonEnv")
    if PYBULLET_ENV_ID not in gym.envs.registry:
        gym.register(id=PYBULLET_ENV_ID, entry_point="follower.training.pybullet_env:PybulletFollowEnv")


_register()
