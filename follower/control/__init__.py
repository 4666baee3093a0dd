"""Controllers (PPO policy, proportional baseline) and the one shared observation builder.

Importing this package registers the kinematic training env as ``follower/FollowPerson-v0``
and the pybullet validation env as ``follower/FollowPersonPybullet-v0`` with gymnasium (lazily:
each env module loads on ``gym.make``).
"""

ENV_ID = "follower/FollowPerson-v0"
PYBULLET_ENV_ID = "follower/FollowPersonPybullet-v0"


def _register() -> None:
    import gymnasium as gym

    if ENV_ID not in gym.envs.registry:
        gym.register(id=ENV_ID, entry_point="follower.control.kinematic_env:FollowPersonEnv")
    if PYBULLET_ENV_ID not in gym.envs.registry:
        gym.register(id=PYBULLET_ENV_ID, entry_point="follower.sim.gym_env:PybulletFollowEnv")


_register()
