"""The pybullet world: the Pepper-like robot, walking people, scenarios, Gymnasium env, virtual Pepper."""
