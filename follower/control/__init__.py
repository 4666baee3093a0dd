"""Controllers (PPO policy from ONNX, proportional baseline), the shared observation builder and
the safety layer. Training (the Gymnasium envs and PPO) lives in :mod:`follower.training`."""
