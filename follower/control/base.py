"""The Controller interface: observation in, absolute command out."""

from __future__ import annotations

from abc import ABC, abstractmethod

import numpy as np


class Controller(ABC):
    """Maps the shared 8-d observation to an absolute command ``(vx, vy, vtheta, head_yaw, head_pitch)``.

    Policies that act in deltas (PPO) add their delta to the current velocities and head angles,
    which are part of the observation.
    """

    name: str = "controller"

    def reset(self) -> None:
        """Forget internal state at the start of an episode / after a loss."""

    @abstractmethod
    def act(self, obs: np.ndarray) -> np.ndarray: ...
