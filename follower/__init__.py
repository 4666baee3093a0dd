"""follower: a Pepper-type robot that follows one person (CNN perception, PPO control, py_trees)."""

__version__ = "0.1.0"
