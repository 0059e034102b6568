"""Greedy evaluation, and the trained Q-network as a plain PyTorch file that needs no Ray.

Two kinds of policy run here, both as "a batch of dict observations in, actions out":

- an RLlib ``RLModule`` straight from training (:func:`module_q_values`, :func:`evaluate_module`),
  dict model or flattened baseline: the module's observation space says which;
- an exported policy file (:func:`export_policy`), loaded with torch alone by
  :func:`load_policy`: the form to ship into an application.

This module imports no Ray at the top, so ``python -m course_utils evaluate`` and a deployed
application never start (or even import) Ray.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from course_utils.envs import ENV_ID

POLICY_FORMAT = "rllib-dict-obs-course/policy-v1"
"""Tag written into every exported policy; :func:`load_policy` checks it."""

ObservationBatch = dict[str, np.ndarray]
"""A batch of dict observations: each key maps to an array of shape ``(batch, ...)``."""

GreedyPolicy = Callable[[ObservationBatch], np.ndarray]
"""Anything that maps an observation batch to one integer action per row."""


@dataclasses.dataclass(frozen=True)
class EvaluationResult:
    """Returns of greedy evaluation episodes."""

    returns: tuple[float, ...]
    """One return per episode, in episode order."""

    @property
    def mean_return(self) -> float:
        """Mean return over the episodes."""
        return float(np.mean(self.returns))

    @property
    def std_return(self) -> float:
        """Standard deviation of the returns."""
        return float(np.std(self.returns))


def as_float_tensor(values: Any) -> torch.Tensor:
    """A float32 tensor of an array (what every network here takes)."""
    return torch.as_tensor(np.asarray(values, dtype=np.float32))


def stack_observations(observations: list[dict[str, np.ndarray]]) -> ObservationBatch:
    """Stacks single dict observations into one batch, key by key."""
    return {key: np.stack([obs[key] for obs in observations]) for key in observations[0]}


def run_greedy_episodes(
    policy: GreedyPolicy, *, episodes: int = 20, seed: int = 0, env_id: str = ENV_ID
) -> EvaluationResult:
    """Plays ``episodes`` episodes side by side with one batched policy call per step.

    Episode ``i`` starts from ``reset(seed=seed + i)``, so two policies evaluated with the same
    seed face the same start states.

    Raises:
        ValueError: If ``episodes`` is not a positive integer.
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}.")
    envs = [gym.make(env_id) for _ in range(episodes)]
    observations = [env.reset(seed=seed + i)[0] for i, env in enumerate(envs)]
    returns = np.zeros(episodes)
    active = list(range(episodes))
    while active:
        actions = policy(stack_observations([observations[i] for i in active]))
        still_active = []
        for i, action in zip(active, actions, strict=True):
            observations[i], reward, terminated, truncated, _ = envs[i].step(int(action))
            returns[i] += reward
            if not (terminated or truncated):
                still_active.append(i)
        active = still_active
    for env in envs:
        env.close()
    return EvaluationResult(returns=tuple(float(r) for r in returns))


def takes_flat_observations(rl_module: nn.Module) -> bool:
    """Whether an RLlib module reads one flat vector (the flattened baseline), not a dict.

    The module knows: RLlib builds it for the observation space its env-to-module connectors
    produce, the env's ``Dict`` for the dict model and ``FlattenObservations``' ``Box`` for
    the flattened baseline.

    Raises:
        ValueError: If the module has no observation space, so it cannot say what it reads.
    """
    space = rl_module.observation_space
    if space is None:
        raise ValueError(
            f"{type(rl_module).__name__} has no observation_space, so whether it reads dicts "
            "or flat vectors is unknown. Pass an RLlib module built from a config, e.g. "
            "algo.get_module() or course_utils.training.build_module(settings)."
        )
    return not isinstance(space, gym.spaces.Dict)


class QNetwork(nn.Module):
    """An RLlib DQN module's Q-value path as a plain ``nn.Module``: dict in, Q-values out.

    For the flattened baseline it also does what RLlib's ``FlattenObservations`` connector
    does outside the module: concatenates the keys in sorted order.
    """

    def __init__(self, rl_module: nn.Module, *, keys: list[str]) -> None:
        super().__init__()
        self.rl_module = rl_module
        self.flatten = takes_flat_observations(rl_module)
        self.keys = sorted(keys) if self.flatten else list(keys)

    def forward(self, observations: dict[str, torch.Tensor]) -> torch.Tensor:
        """Returns Q-values of shape ``(batch, num_actions)``."""
        if self.flatten:
            batch = observations[self.keys[0]].shape[0]
            inputs: Any = torch.cat([observations[k].reshape(batch, -1) for k in self.keys], -1)
        else:
            inputs = observations
        # RLlib's Columns.OBS and QF_PREDS, spelled out: this module must import without Ray.
        return self.rl_module.compute_q_values({"obs": inputs})["qf_preds"]


def module_q_values(rl_module: nn.Module, observations: ObservationBatch) -> np.ndarray:
    """Q-values of an RLlib DQN module for a batch, flattened as RLlib does if it reads flat.

    Returns:
        A numpy array of shape ``(batch, num_actions)``.
    """
    from ray.rllib.algorithms.dqn.default_dqn_rl_module import QF_PREDS
    from ray.rllib.core.columns import Columns
    from ray.rllib.utils.numpy import flatten_inputs_to_1d_tensor

    if takes_flat_observations(rl_module):
        # The same function RLlib's FlattenObservations connector calls.
        inputs: Any = as_float_tensor(flatten_inputs_to_1d_tensor(observations, batch_axis=True))
    else:
        inputs = {key: as_float_tensor(value) for key, value in observations.items()}
    with torch.no_grad():
        return rl_module.compute_q_values({Columns.OBS: inputs})[QF_PREDS].numpy()


def module_policy(rl_module: nn.Module) -> GreedyPolicy:
    """The greedy policy of an RLlib DQN module: argmax of its Q-values."""
    return lambda observations: module_q_values(rl_module, observations).argmax(axis=-1)


def evaluate_module(rl_module: nn.Module, *, episodes: int = 20, seed: int = 0) -> EvaluationResult:
    """Greedy evaluation of an RLlib DQN module (e.g. ``algo.get_module()``)."""
    was_training = rl_module.training
    rl_module.eval()
    try:
        return run_greedy_episodes(module_policy(rl_module), episodes=episodes, seed=seed)
    finally:
        rl_module.train(was_training)


def export_policy(rl_module: nn.Module, path: str | Path, *, observation_space: gym.Space) -> Path:
    """Writes the module's greedy Q-network as a ``torch.export`` file; needs no Ray to load.

    Args:
        rl_module: The trained RLlib DQN module (``algo.get_module()``).
        path: Output file, conventionally ``policy.pt``.
        observation_space: The env's ``Dict`` observation space (keys, shapes).

    Returns:
        The path written.
    """
    keys = list(observation_space.spaces)
    network = QNetwork(copy.deepcopy(rl_module).cpu().eval(), keys=keys)
    example = {
        key: torch.zeros((2, *space.shape), dtype=torch.float32)
        for key, space in observation_space.spaces.items()
    }
    batch = torch.export.Dim("batch", min=1)
    dynamic = {"observations": {key: {0: batch} for key in keys}}
    with torch.no_grad():
        program = torch.export.export(network, (example,), dynamic_shapes=dynamic)
    metadata = {
        "format": POLICY_FORMAT,
        "keys": keys,
        "shapes": {key: list(space.shape) for key, space in observation_space.spaces.items()},
        "flatten": network.flatten,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # A file object, not a path: torch.export names its archives *.pt2 and warns about any
    # other suffix, while the course's convention (and the CLI's contract) is policy.pt.
    with path.open("wb") as file:
        torch.export.save(program, file, extra_files={"metadata.json": json.dumps(metadata)})
    return path


class TorchPolicy:
    """A greedy policy loaded from :func:`export_policy`'s file, running on torch alone.

    Example:
        >>> policy = load_policy("runs/latest/policy.pt")  # doctest: +SKIP
        >>> policy({"cart": np.zeros((1, 2)), "pole": np.zeros((1, 2))})  # doctest: +SKIP
        array([0])
    """

    def __init__(self, network: Callable, metadata: dict[str, Any]) -> None:
        self.network = network
        self.metadata = metadata
        self.keys: list[str] = metadata["keys"]

    def q_values(self, observations: ObservationBatch) -> np.ndarray:
        """Q-values of shape ``(batch, num_actions)`` for a batch of dict observations.

        Raises:
            KeyError: If a key the policy was trained on is missing.
        """
        missing = [key for key in self.keys if key not in observations]
        if missing:
            raise KeyError(f"Observation lacks key(s) {missing}; the policy needs {self.keys}.")
        inputs = {key: as_float_tensor(observations[key]) for key in self.keys}
        with torch.no_grad():
            return self.network(inputs).numpy()

    def __call__(self, observations: ObservationBatch) -> np.ndarray:
        """Greedy actions, one per row of the batch."""
        return self.q_values(observations).argmax(axis=-1)

    def act(self, observation: dict[str, np.ndarray]) -> int:
        """The greedy action for one (unbatched) dict observation, as ``env.step`` takes it."""
        return int(self(stack_observations([observation]))[0])


def load_policy(path: str | Path) -> TorchPolicy:
    """Loads a policy file written by :func:`export_policy`; imports torch only.

    Raises:
        FileNotFoundError: If there is no such file.
        ValueError: If the file is not a policy exported by this course (or is corrupt).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"No policy file at {path}. Train first: python -m course_utils train --out DIR "
            "writes DIR/policy.pt."
        )
    if not zipfile.is_zipfile(path):
        raise ValueError(
            f"{path} is not a policy file (a policy is a torch.export zip archive; this file is "
            "damaged or something else). Export it again with the train command."
        )
    extra_files = {"metadata.json": ""}
    try:
        with path.open("rb") as file:
            program = torch.export.load(file, extra_files=extra_files)
        metadata = json.loads(extra_files["metadata.json"])
    except Exception as error:  # torch raises many types for a damaged archive.
        raise ValueError(
            f"{path} is not a readable policy file ({type(error).__name__}: {error}). "
            "Export it again with course_utils.evaluation.export_policy or the train command."
        ) from error
    if metadata.get("format") != POLICY_FORMAT:
        raise ValueError(
            f"{path} is a torch.export file but not a course policy (format "
            f"{metadata.get('format')!r}, expected {POLICY_FORMAT!r})."
        )
    return TorchPolicy(program.module(), metadata)
