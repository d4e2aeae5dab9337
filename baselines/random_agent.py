"""`random`: uniform random velocity commands (the floor every other agent must beat)."""

from __future__ import annotations

import numpy as np

from factorynav.benchmark.agents import Agent, register_agent
from factorynav.tasks.robot import ACTION_HIGH, ACTION_LOW


@register_agent("random")
class RandomAgent(Agent):
    """Uniformly random (linear, angular) velocity commands, seeded per episode: the floor of every table."""

    version = "1"

    def __init__(self, seed: int = 0):
        self._rng = np.random.default_rng(seed)

    def reset(self, seed=None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)

    def act(self, observation, privileged=None):
        return self._rng.uniform(ACTION_LOW, ACTION_HIGH).astype(np.float32)
