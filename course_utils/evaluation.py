"""Greedy evaluation: an RLlib module (or any batched policy) playing episodes, argmax only.

An RLlib module acts here as "a batch of dict observations in, actions out": dict model or
flattened baseline (its observation space says which), DQN (the action of the largest
Q-value) or PPO (of the largest ``action_dist_inputs``, its categorical logits).
:func:`run_greedy_episodes` plays any such policy, an exported one too; :class:`GreedyNetwork`
is what :func:`course_utils.deployment.export_policy` writes.

Notebooks 03 to 08, the training loop and ``python -m course_utils evaluate`` use it. Ray is
imported only inside the functions that run an RLlib module, so a deployed application that
imports this module never imports Ray.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import tree
from torch import nn

from course_utils.envs import ENV_ID

ObservationBatch = dict[str, Any]
"""A batch of dict observations: each key maps to an array of shape ``(batch, ...)``, or, for
a nested ``Dict`` key, to such a dict."""

GreedyPolicy = Callable[[ObservationBatch], np.ndarray]
"""Anything that maps an observation batch to one integer action per row."""


@dataclasses.dataclass(frozen=True)
class EvaluationResult:
    """Returns of greedy evaluation episodes, and how each ended."""

    returns: tuple[float, ...]
    """One return per episode, in episode order."""

    terminated: tuple[bool, ...]
    """Per episode, whether it ended by termination (True) or by the time limit (False)."""

    final_observations: tuple[dict[str, Any], ...]
    """Per episode, its last observation (:func:`course_utils.ablation.play` reads how the
    episode ended from it)."""

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std_return(self) -> float:
        return float(np.std(self.returns))


def stack_observations(observations: list[dict[str, Any]]) -> ObservationBatch:
    """Stacks single dict observations into one batch, key by key (nested dicts too).

    Each key keeps its dtype: a uint8 image stays uint8, a ``Discrete`` value becomes int64.
    """
    first = observations[0]
    return {
        key: (
            stack_observations([obs[key] for obs in observations])
            if isinstance(first[key], Mapping)
            else np.stack([obs[key] for obs in observations])
        )
        for key in first
    }


def run_greedy_episodes(
    policy: GreedyPolicy,
    *,
    episodes: int = 20,
    seed: int = 0,
    env_id: str = ENV_ID,
    reset_options: Mapping[str, Any] | None = None,
) -> EvaluationResult:
    """Plays ``episodes`` episodes side by side with one batched policy call per step.

    Episode ``i`` starts from ``reset(seed=seed + i, options=reset_options)``, so two
    policies evaluated with the same seed face the same start states. ``reset_options``
    ``{"low": -0.2, "high": 0.2}`` draws CartPole's start states from [-0.2, 0.2] instead of
    [-0.05, 0.05].
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}.")
    envs = [gym.make(env_id) for _ in range(episodes)]
    options = dict(reset_options) if reset_options is not None else None
    try:
        observations = [env.reset(seed=seed + i, options=options)[0] for i, env in enumerate(envs)]
        returns = np.zeros(episodes)
        terminated_flags = [False] * episodes
        active = list(range(episodes))
        while active:
            actions = policy(stack_observations([observations[i] for i in active]))
            still_active = []
            for i, action in zip(active, actions, strict=True):
                observations[i], reward, terminated, truncated, _ = envs[i].step(int(action))
                returns[i] += reward
                terminated_flags[i] = bool(terminated)
                if not (terminated or truncated):
                    still_active.append(i)
            active = still_active
    finally:
        for env in envs:
            env.close()
    return EvaluationResult(
        returns=tuple(float(r) for r in returns),
        terminated=tuple(terminated_flags),
        final_observations=tuple(observations),
    )


def takes_flat_observations(rl_module: nn.Module) -> bool:
    """Whether an RLlib module reads one flat vector (the flattened baseline), not a dict.

    RLlib builds the module for the space its env-to-module connectors produce: the env's
    ``Dict``, or ``FlattenObservations``' ``Box``.
    """
    space = rl_module.observation_space
    if space is None:
        raise ValueError(
            f"{type(rl_module).__name__} has no observation_space, so whether it reads dicts "
            "or flat vectors is unknown. Pass an RLlib module built from a config, e.g. "
            "algo.get_module() or course_utils.training.build_module(settings)."
        )
    return not isinstance(space, gym.spaces.Dict)


def has_q_values(rl_module: nn.Module) -> bool:
    """Whether an RLlib module is DQN's Q-network (else a policy module such as PPO's)."""
    return callable(getattr(rl_module, "compute_q_values", None))


SCORES_Q_VALUES = "q_values"
"""What a DQN module's exported network returns (the metadata's ``scores``)."""

SCORES_ACTION_DIST_INPUTS = "action_dist_inputs"
"""What a PPO (policy) module's exported network returns: RLlib's ``Columns.ACTION_DIST_INPUTS``."""


class GreedyNetwork(nn.Module):
    """An RLlib module's action scores as a plain ``nn.Module``: dict in, one score per action.

    The scores are DQN's Q-values or a policy module's ``action_dist_inputs``. For the
    flattened baseline it also does what RLlib's ``FlattenObservations`` connector does
    outside the module: the keys in sorted order (at every level of a nested dict),
    ``Discrete`` and ``MultiDiscrete`` keys one-hot encoded (as RLlib's ``one_hot``, from 0),
    every other key flattened, all as float32, concatenated.
    """

    def __init__(self, rl_module: nn.Module, *, observation_space: gym.spaces.Dict) -> None:
        super().__init__()
        self.rl_module = rl_module
        self.flatten = takes_flat_observations(rl_module)
        self.scores = SCORES_Q_VALUES if has_q_values(rl_module) else SCORES_ACTION_DIST_INPUTS
        self.leaves: list[tuple[str, ...]] = []
        self.flatteners = nn.ModuleList()
        if self.flatten:
            from course_utils.models import OneHot, ToFloat

            # dm-tree walks a Dict space's keys sorted, at every level, as RLlib flattens them.
            for path, space in tree.flatten_with_path(observation_space):
                if isinstance(space, gym.spaces.Discrete):
                    layer = OneHot((int(space.n),), (0,)).build()
                elif isinstance(space, gym.spaces.MultiDiscrete):
                    sizes = tuple(int(n) for n in space.nvec.ravel())
                    layer = OneHot(sizes, (0,) * len(sizes)).build()
                else:
                    layer = ToFloat(flatten=True).build()
                self.leaves.append(path)
                self.flatteners.append(layer)

    def forward(self, observations: dict[str, Any]) -> torch.Tensor:
        inputs: Any = observations
        if self.flatten:
            parts = []
            for path, layer in zip(self.leaves, self.flatteners, strict=True):
                value: Any = observations
                for key in path:
                    value = value[key]
                parts.append(layer(value))
            inputs = torch.cat(parts, dim=-1)
        # RLlib's Columns.OBS, QF_PREDS and ACTION_DIST_INPUTS, spelled out: this module
        # must import without Ray.
        if self.scores == SCORES_Q_VALUES:
            return self.rl_module.compute_q_values({"obs": inputs})["qf_preds"]
        return self.rl_module.forward_inference({"obs": inputs})[SCORES_ACTION_DIST_INPUTS]


def _module_inputs(
    rl_module: nn.Module,
    observations: ObservationBatch,
    *,
    observation_space: gym.spaces.Dict | None = None,
) -> dict[str, Any]:
    """``{Columns.OBS: tensors}``, converted by the functions RLlib's connectors call.

    A dict module gets RLlib's NumPy-to-torch conversion (``NumpyToTensor``); a flattened one
    ``FlattenObservations``' flattening, which one-hot encodes ``Discrete`` and
    ``MultiDiscrete`` keys only if given the env's ``observation_space``.
    """
    from ray.rllib.core.columns import Columns
    from ray.rllib.utils.numpy import flatten_inputs_to_1d_tensor
    from ray.rllib.utils.spaces.space_utils import get_base_struct_from_space
    from ray.rllib.utils.torch_utils import convert_to_torch_tensor

    if takes_flat_observations(rl_module):
        structure = (
            get_base_struct_from_space(observation_space) if observation_space is not None else None
        )
        # The same function RLlib's FlattenObservations connector calls.
        inputs = flatten_inputs_to_1d_tensor(observations, spaces_struct=structure, batch_axis=True)
    else:
        # Arrays first, down the dicts only: RLlib's conversion would walk a list as a
        # structure of numbers.
        inputs = tree.traverse(
            lambda node: None if isinstance(node, Mapping) else np.asarray(node), observations
        )
    return {Columns.OBS: convert_to_torch_tensor(inputs)}


def module_q_values(
    rl_module: nn.Module,
    observations: ObservationBatch,
    *,
    observation_space: gym.spaces.Dict | None = None,
) -> np.ndarray:
    """Q-values ``(batch, num_actions)`` of an RLlib DQN module, its inputs converted as RLlib
    converts them (``observation_space``: see :func:`_module_inputs`)."""
    from ray.rllib.algorithms.dqn.default_dqn_rl_module import QF_PREDS

    batch = _module_inputs(rl_module, observations, observation_space=observation_space)
    with torch.no_grad():
        return rl_module.compute_q_values(batch)[QF_PREDS].numpy()


def module_action_scores(
    rl_module: nn.Module,
    observations: ObservationBatch,
    *,
    observation_space: gym.spaces.Dict | None = None,
) -> np.ndarray:
    """The scores an RLlib module's greedy action maximises, ``(batch, num_actions)``.

    DQN's Q-values; for a policy module such as PPO's, the ``action_dist_inputs`` of
    ``forward_inference``, the logits of its categorical action distribution.
    """
    from ray.rllib.core.columns import Columns

    if has_q_values(rl_module):
        return module_q_values(rl_module, observations, observation_space=observation_space)
    batch = _module_inputs(rl_module, observations, observation_space=observation_space)
    with torch.no_grad():
        return rl_module.forward_inference(batch)[Columns.ACTION_DIST_INPUTS].numpy()


def module_policy(rl_module: nn.Module) -> GreedyPolicy:
    """The greedy policy of an RLlib module: the argmax of :func:`module_action_scores`."""
    return lambda observations: module_action_scores(rl_module, observations).argmax(axis=-1)


def evaluate_module(
    rl_module: nn.Module, *, episodes: int = 20, seed: int = 0, env_id: str = ENV_ID
) -> EvaluationResult:
    """Greedy evaluation of an RLlib DQN or PPO module (``algo.get_module()``) on ``env_id``."""
    was_training = rl_module.training
    rl_module.eval()
    try:
        return run_greedy_episodes(
            module_policy(rl_module), episodes=episodes, seed=seed, env_id=env_id
        )
    finally:
        rl_module.train(was_training)
