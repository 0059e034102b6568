"""A tiny environment with every sub-space the dict encoder supports (imported as ``multimodal``).

Its observation holds a uint8 camera, a float vector, a category, bits, a MultiDiscrete grid
cell and a nested dict with a scalar and a category whose values start at -1: the test
files build RLlib modules, env runners and learners for it without Ray.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from helpers import spread_weights
from ray.rllib.algorithms.dqn import DQNConfig
from ray.rllib.core.rl_module.rl_module import RLModule

from course_utils.evaluation import stack_observations
from course_utils.models import build_module_from_config, configure_model

CAMERA_SHAPE = (16, 16, 1)


def multimodal_space(*, shifted: bool = True) -> spaces.Dict:
    """The observation space: one key per kind of sub-space, and a nested ``Dict``.

    Args:
        shifted: Whether the categorical keys ``cell`` and ``status/mode`` start at a value
            other than 0 (RLlib's flattening cannot take that, so the flattened baseline is
            built with ``shifted=False``).
    """
    return spaces.Dict(
        {
            "camera": spaces.Box(0, 255, CAMERA_SHAPE, np.uint8),
            "motion": spaces.Box(-5.0, 5.0, (2,), np.float32),
            "previous_action": spaces.Discrete(2),
            "lights": spaces.MultiBinary(3),
            "cell": spaces.MultiDiscrete([3, 4], start=[1, 0] if shifted else [0, 0]),
            "status": spaces.Dict(
                {
                    "speed": spaces.Box(0.0, 1.0, (), np.float64),
                    "mode": spaces.Discrete(3, start=-1 if shifted else 0),
                }
            ),
        }
    )


class MultiModalEnv(gym.Env):
    """Random observations of :func:`multimodal_space`, reward 1 per step, 5 steps long.

    Its env config's ``shifted`` (default True) is :func:`multimodal_space`'s.
    """

    def __init__(self, config: dict | None = None) -> None:
        self.observation_space = multimodal_space(shifted=(config or {}).get("shifted", True))
        self.action_space = spaces.Discrete(2)
        self._steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.observation_space.seed(int(self.np_random.integers(2**31)))
        self._steps = 0
        return self.observation_space.sample(), {}

    def step(self, action: int):
        self._steps += 1
        return self.observation_space.sample(), 1.0, self._steps >= 5, False, {}


def multimodal_config(*, flatten: bool = False, shifted: bool = True) -> DQNConfig:
    """A DQN config for :class:`MultiModalEnv` with the course's model (small widths)."""
    config = (
        DQNConfig()
        .environment(MultiModalEnv, env_config={"shifted": shifted})
        .env_runners(num_envs_per_env_runner=2)
    )
    space = multimodal_space(shifted=shifted)
    return configure_model(config, space, flatten=flatten, branch_hiddens=(8,), trunk_hiddens=(16,))


def multimodal_module(*, flatten: bool = False, shifted: bool = True, seed: int = 0) -> RLModule:
    """The DQN module RLlib builds for :class:`MultiModalEnv`, with ``helpers.spread_weights``.

    Greedy actions then vary across observations, so an action comparison cannot pass
    trivially.
    """
    env = MultiModalEnv({"shifted": shifted})
    module = build_module_from_config(multimodal_config(flatten=flatten, shifted=shifted), env)
    env.close()
    return spread_weights(module, seed=seed)


def multimodal_batch(count: int, seed: int = 0, *, shifted: bool = True) -> dict[str, Any]:
    """``count`` observations from the space, stacked key by key, dtypes kept."""
    space = multimodal_space(shifted=shifted)
    space.seed(seed)
    return stack_observations([space.sample() for _ in range(count)])
