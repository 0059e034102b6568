"""Small builders shared by several test files (imported as ``helpers``)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces
from ray.rllib.algorithms.dqn.torch.default_dqn_torch_rl_module import DefaultDQNTorchRLModule
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from course_utils.envs import dict_observation_space
from course_utils.evaluation import export_policy, stack_observations
from course_utils.models import DictDQNCatalog

DQN_MODEL_CONFIG = {"num_atoms": 1, "dueling": True, "double_q": True, "epsilon": 0.0}
"""What DQNConfig adds to every model config; needed when building a module by hand."""


def build_dict_module(observation_space=None, **model_config) -> DefaultDQNTorchRLModule:
    """A DQN RLModule with the course's dict catalog, built without Ray."""
    return RLModuleSpec(
        module_class=DefaultDQNTorchRLModule,
        catalog_class=DictDQNCatalog,
        observation_space=observation_space or dict_observation_space(),
        action_space=spaces.Discrete(2),
        model_config={**DQN_MODEL_CONFIG, **model_config},
    ).build()


def build_flat_module() -> DefaultDQNTorchRLModule:
    """RLlib's default DQN RLModule on CartPole's flat 4-vector, built without Ray."""
    return RLModuleSpec(
        module_class=DefaultDQNTorchRLModule,
        observation_space=spaces.Box(-np.inf, np.inf, (4,), np.float32),
        action_space=spaces.Discrete(2),
        model_config=DQN_MODEL_CONFIG
        | vars(DefaultModelConfig(fcnet_hiddens=[64, 64], fcnet_activation="relu")),
    ).build()


def dqn_module(*, flatten: bool, seed: int = 0) -> DefaultDQNTorchRLModule:
    """An untrained DQN module, dict or flattened, with random but seeded weights.

    The weights are redrawn with a large spread so that greedy actions vary across
    observations: RLlib's initialisation alone can make one action win everywhere, which
    would let an action comparison pass trivially.
    """
    module = build_flat_module() if flatten else build_dict_module()
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in module.parameters():
            parameter.copy_(torch.randn(parameter.shape, generator=generator) * 0.5)
    return module


def sampled_observations(count: int, seed: int = 0) -> dict[str, np.ndarray]:
    """``count`` observations from the space, velocities kept in a realistic range."""
    space = dict_observation_space()
    space.seed(seed)
    batch = stack_observations([space.sample() for _ in range(count)])
    return {key: np.clip(values, -5.0, 5.0) for key, values in batch.items()}


def exported_policy_file(folder: Path, *, flatten: bool = False) -> Path:
    """``folder/policy.pt`` exported from an untrained, randomised :func:`dqn_module`."""
    return export_policy(
        dqn_module(flatten=flatten),
        folder / "policy.pt",
        flatten=flatten,
        observation_space=dict_observation_space(),
    )
