"""Controllers (PPO policy, proportional baseline) and the one shared observation builder.

Importing this package registers the kinematic training env as ``follower/FollowPerson-v0``
with gymnasium (lazily: the env module, which needs stable-baselines3, loads on ``gym.make``).
"""

ENV_ID = "follower/FollowPerson-v0"


def _register() -> None:
    import gymnasium as gym

    if ENV_ID not in gym.envs.registry:
        gym.register(id=ENV_ID, entry_point="follower.control.kinematic_env:FollowPersonEnv")


_register()
