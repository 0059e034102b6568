"""Checkers of notebook 07 (a multi-modal dict): memory per observation, a new kind of branch.

- :func:`check_observation_bytes`: Exercise 7.1, the bytes one dict observation takes in
  the replay buffer's arrays, from its space.
- :func:`check_history_branch`: Exercise 7.2, an RLlib ``ModelConfig`` (and the PyTorch
  module it builds) for a key the course's :func:`~course_utils.models.branch_config` has
  no rule for: a 2-D ``Box`` of the last few readings, ``(steps, features)``.
- :func:`check_history_catalog`: Exercise 7.3, a ``DictDQNCatalog`` subclass that gives that
  key the new branch and every other key the course's; RLlib builds DQN's module from it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from ray.rllib.algorithms.dqn import DQNConfig
from ray.rllib.algorithms.dqn.default_dqn_rl_module import QF_PREDS
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns
from ray.rllib.core.models.base import ENCODER_OUT
from ray.rllib.core.models.catalog import Catalog
from ray.rllib.core.models.configs import ModelConfig
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.core.rl_module.rl_module import RLModule, RLModuleSpec
from ray.rllib.utils.annotations import override
from torch import nn

from course_utils.checkers.base import ExerciseError, checked, describe, require
from course_utils.envs import dict_observation_space
from course_utils.models import (
    DictDQNCatalog,
    DictEncoder,
    DictEncoderConfig,
    branch_config,
    count_params,
)
from course_utils.ray_session import quiet_rllib_notices

# --- Exercise 7.1: bytes per observation --------------------------------------------------


def observation_bytes(observation_space: spaces.Dict) -> int:
    """The reference answer of Exercise 7.1: bytes of one observation, key by key.

    Each key is stored as an array of its space's shape and dtype (the replay buffer keeps
    the dtypes the env produces): the number of values times the bytes of one value.

    Example:
        >>> from course_utils.camera_env import camera_observation_space
        >>> observation_bytes(camera_observation_space())  # 32*32*1 + 2*4 + 1*8
        1040
    """
    return sum(
        int(np.prod(space.shape)) * np.dtype(space.dtype).itemsize
        for space in observation_space.spaces.values()
    )


def _probe_spaces() -> dict[str, spaces.Dict]:
    """Spaces an answer to Exercise 7.1 is tried on, named for the messages."""
    from course_utils.camera_env import camera_observation_space

    return {
        "the camera CartPole's space": camera_observation_space(),
        "the dict CartPole's space": dict_observation_space(),
        "a space with a float32 image, a float64 scalar and 3 bits": spaces.Dict(
            {
                "image": spaces.Box(0.0, 1.0, (8, 8, 3), np.float32),
                "speed": spaces.Box(0.0, 1.0, (), np.float64),
                "lights": spaces.MultiBinary(3),
            }
        ),
    }


def _bytes_hint(answer: int, space: spaces.Dict) -> str:
    """The likeliest mistake behind a wrong byte count, as a hint."""
    values = {key: int(np.prod(s.shape)) for key, s in space.spaces.items()}
    if answer == 4 * sum(values.values()):
        return (
            "That is 4 bytes for every value, as if all were float32. A uint8 pixel takes 1 "
            "byte and a Discrete value is stored as one int64 (8 bytes). Hint: "
            "np.dtype(space.dtype).itemsize."
        )
    if answer == sum(values.values()):
        return "That is the number of values, not bytes. Hint: multiply by the itemsize."
    if answer == len(space.spaces):
        return "That is the number of keys. Hint: count each key's values, np.prod(space.shape)."
    discrete = [s for s in space.spaces.values() if isinstance(s, spaces.Discrete)]
    if discrete:
        as_categories = sum(
            int(s.n) * np.dtype(s.dtype).itemsize if isinstance(s, spaces.Discrete) else 0
            for s in space.spaces.values()
        ) - sum(np.dtype(s.dtype).itemsize for s in discrete)
        if answer == observation_bytes(space) + as_categories:
            return (
                "A Discrete(n) value is one integer, not n of them (the one-hot encoding "
                "happens in the network, not in the buffer). Hint: its shape is ()."
            )
    return (
        "Hint: for each key, np.prod(space.shape) values of np.dtype(space.dtype).itemsize "
        "bytes each (np.prod(()) is 1, a scalar); sum over the keys."
    )


def check_observation_bytes(
    answer: Callable[[spaces.Dict], int] | None, *, exercise: str
) -> Callable[[spaces.Dict], int]:
    """Exercise 7.1: a function from a ``Dict`` space to the bytes one observation takes.

    Tried on the camera CartPole's space (1,040 bytes), the dict CartPole's (16) and a space
    with a float32 image, a float64 scalar and ``MultiBinary`` bits (779), against
    :func:`observation_bytes`.

    Args:
        answer: The learner's function, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 7.1"``.

    Returns:
        The answer if right, else :func:`observation_bytes`.
    """

    def check(function: Any) -> str:
        require(
            callable(function),
            f"Expected a function space -> bytes, got {describe(function)}. Hint: def "
            "my_bytes(observation_space): ... and pass my_bytes itself.",
        )
        results = []
        for name, space in _probe_spaces().items():
            try:
                value = function(space)
            except Exception as error:  # the learner's function: report whatever it raises
                raise ExerciseError(
                    f"On {name} your function raised {type(error).__name__}: {error}. Hint: "
                    "loop over observation_space.spaces.items()."
                ) from error
            expected = observation_bytes(space)
            require(
                isinstance(value, int | np.integer) and not isinstance(value, bool),
                f"On {name} your function returned {describe(value)}; expected a whole "
                f"number of bytes ({expected}). Hint: int(...).",
            )
            require(
                int(value) == expected,
                f"On {name} your function returned {int(value)} bytes, expected {expected}. "
                f"{_bytes_hint(int(value), space)}",
            )
            results.append(f"{expected:,}")
        return f"{', '.join(results)} bytes on the three test spaces."

    return checked(exercise, answer, check, lambda: observation_bytes)


# --- Exercise 7.2: a branch for a (steps, features) Box -------------------------------------


@dataclasses.dataclass
class ReferenceHistoryBranchConfig(ModelConfig):
    """The reference answer of Exercise 7.2: a branch for a ``(steps, features)`` Box key.

    Every reading of the history meets its own weights in one linear layer (the history
    flattened), then a ReLU, so the trunk after the concatenation gets non-linear features.

    Attributes:
        input_dims: The key's shape, ``(steps, features)``.
        width: Features the branch outputs.
    """

    width: int = 32

    @property
    @override(ModelConfig)
    def output_dims(self) -> tuple[int]:
        """The dict encoder sums the branches' ``output_dims`` to size its trunk."""
        return (self.width,)

    @override(ModelConfig)
    def build(self, framework: str = "torch") -> ReferenceHistoryBranch:
        """Builds the network; the dict encoder calls ``build(framework="torch")``."""
        return ReferenceHistoryBranch(self)


class ReferenceHistoryBranch(nn.Module):
    """The network of :class:`ReferenceHistoryBranchConfig`: flatten, Linear, ReLU.

    It takes and returns what every branch of the dict encoder does: ``{Columns.OBS:
    Tensor[B, steps, features]}`` in, ``{ENCODER_OUT: Tensor[B, width]}`` out.
    """

    def __init__(self, config: ReferenceHistoryBranchConfig) -> None:
        super().__init__()
        steps, features = config.input_dims
        self.layers = nn.Sequential(
            nn.Flatten(), nn.Linear(steps * features, config.width), nn.ReLU()
        )

    def forward(self, inputs: Mapping[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {ENCODER_OUT: self.layers(inputs[Columns.OBS].float())}


def _history_batch(space: spaces.Box, batch: int, seed: int) -> torch.Tensor:
    generator = torch.Generator().manual_seed(seed)
    return torch.randn(batch, *space.shape, generator=generator)


def _branch_output(module: nn.Module, values: torch.Tensor) -> torch.Tensor:
    """Runs a branch as the dict encoder does; refuses anything but ``{ENCODER_OUT: tensor}``."""
    try:
        out = module({Columns.OBS: values})
    except Exception as error:  # the learner's module: report whatever it raises
        raise ExerciseError(
            f"Calling the built branch on {{Columns.OBS: Tensor{tuple(values.shape)}}} raised "
            f"{type(error).__name__}: {error}. Hint: forward(self, inputs) reads "
            "inputs[Columns.OBS], a tensor of shape (batch, steps, features)."
        ) from error
    if isinstance(out, torch.Tensor):
        raise ExerciseError(
            "The built branch returned a bare tensor. The dict encoder reads every branch's "
            "output as branch(...)[ENCODER_OUT], as RLlib's encoders return it. Hint: return "
            "{ENCODER_OUT: features} (from ray.rllib.core.models.base import ENCODER_OUT)."
        )
    require(
        isinstance(out, Mapping) and ENCODER_OUT in out,
        f"The built branch returned {describe(out)}; expected a dict with the key "
        f"{ENCODER_OUT!r}. Hint: return {{ENCODER_OUT: features}}.",
    )
    features = out[ENCODER_OUT]
    require(
        isinstance(features, torch.Tensor),
        f"out[ENCODER_OUT] is {describe(features)}, not a tensor.",
    )
    return features


def check_history_branch(
    answer: ModelConfig | None,
    *,
    exercise: str,
    observation_space: spaces.Dict,
    key: str,
    width: int,
) -> ModelConfig:
    """Exercise 7.2: a ``ModelConfig`` whose ``build()`` gives the branch of a history key.

    The config says its ``output_dims`` (``(width,)``, which sizes the trunk) and records the
    key's shape in ``input_dims``; the built module reads ``{Columns.OBS: Tensor[B, steps,
    features]}`` and returns ``{ENCODER_OUT: Tensor[B, width]}``; each row depends on its
    own observation only, on every reading of the history, and not only linearly (its last
    layer has an activation); and the course's :class:`DictEncoder` runs with it as one of
    its branches.

    Args:
        answer: The learner's config instance, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 7.2"``.
        observation_space: The ``Dict`` space that holds the history key.
        key: The history key, a 2-D ``Box`` ``(steps, features)``.
        width: Features the branch must output.

    Returns:
        The answer if right, else a :class:`ReferenceHistoryBranchConfig`.
    """
    space = observation_space[key]

    def check(config: Any) -> str:
        require(
            not isinstance(config, nn.Module),
            f"This is a network ({type(config).__name__}), not a config. The dict encoder "
            "calls .build() on each branch's config itself. Hint: a @dataclasses.dataclass "
            "subclass of ModelConfig whose build() returns your module; pass an instance.",
        )
        if isinstance(config, type):
            raise ExerciseError(
                f"This is the class {config.__name__}, not an instance. Hint: "
                f"{config.__name__}(input_dims={space.shape}, ...)."
            )
        require(
            isinstance(config, ModelConfig),
            f"Expected an instance of a ModelConfig subclass, got {describe(config)}. Hint: "
            "class HistoryBranchConfig(ModelConfig) with the @dataclasses.dataclass "
            "decorator (from ray.rllib.core.models.configs import ModelConfig).",
        )
        dims = config.output_dims
        require(
            dims is not None,
            "output_dims is None, ModelConfig's default. The dict encoder adds up its "
            "branches' output_dims to size the trunk's first layer. Hint: a property "
            f"output_dims returning ({width},).",
        )
        require(
            tuple(dims) == (width,),
            f"output_dims is {tuple(dims)}, the exercise asks for ({width},). Hint: return "
            "(self.width,) from the output_dims property.",
        )
        require(
            config.input_dims is not None and tuple(config.input_dims) == space.shape,
            f"input_dims is {config.input_dims!r}; record the key's shape {space.shape} "
            f"there (RLlib's configs do). Hint: HistoryBranchConfig(input_dims={space.shape}, "
            "...), and size the first layer from it in build().",
        )
        try:
            module = config.build(framework="torch")
        except Exception as error:  # the learner's config: report whatever it raises
            raise ExerciseError(
                f"config.build(framework='torch') raised {type(error).__name__}: {error}. "
                "Hint: def build(self, framework='torch'): return HistoryBranch(self)."
            ) from error
        require(
            isinstance(module, nn.Module),
            f"build() returned {describe(module)}; the dict encoder keeps its branches in an "
            "nn.ModuleDict, so build() must return an nn.Module.",
        )
        require(
            count_params(module) > 0,
            "The built branch has no trainable parameters. Hint: create its layers in "
            "__init__ as attributes (e.g. self.layers = nn.Sequential(...)).",
        )
        module.eval()
        for batch in (16, 1):
            features = _branch_output(module, _history_batch(space, batch, seed=batch))
            require(
                tuple(features.shape) == (batch, width),
                f"On a batch of {batch} the branch returns shape {tuple(features.shape)}, "
                f"expected ({batch}, {width}). Hint: flatten each row only, "
                "nn.Flatten() or values.reshape(len(values), -1), never reshape(-1).",
            )
        values = _history_batch(space, 16, seed=0).requires_grad_(True)
        features = _branch_output(module, values)
        rows = torch.autograd.grad(features[0].sum(), values, retain_graph=True)[0]
        require(
            bool((rows[1:] == 0).all()),
            "Row 0 of the output depends on other rows of the batch: the branch mixes "
            "observations. Hint: keep the batch axis first and flatten within each row.",
        )
        gradient = torch.autograd.grad(features.sum(), values)[0].abs().sum(dim=0)
        unread = [step for step in range(space.shape[0]) if float(gradient[step].sum()) == 0.0]
        require(
            not unread,
            f"The output does not depend on the readings of steps {unread} of the history "
            "(their gradient is zero): the branch drops them. Hint: feed every step, e.g. "
            "the whole (steps, features) history flattened into one Linear layer.",
        )
        inputs = values.detach()
        at_zero = _branch_output(module, torch.zeros_like(inputs))
        doubled = _branch_output(module, 2 * inputs) - at_zero
        single = _branch_output(module, inputs) - at_zero
        require(
            not torch.allclose(doubled, 2 * single, atol=1e-5),
            "The branch is linear (doubling the input doubles its change), so it and the "
            "trunk's first layer collapse into one linear map. Hint: end with an activation, "
            "nn.ReLU().",
        )
        others = {k: s for k, s in observation_space.spaces.items() if k != key}
        encoder_config = DictEncoderConfig(
            branch_configs={
                key: config,
                **{k: branch_config(k, s, {"branch_hiddens": [8]}) for k, s in others.items()},
            },
            trunk_hidden_dims=(16,),
        )
        try:
            encoder = encoder_config.build()
            sample = _space_batch(observation_space, 4, seed=1)
            latent = encoder({Columns.OBS: sample})[ENCODER_OUT]
        except Exception as error:  # the learner's branch inside the course's encoder
            raise ExerciseError(
                f"The dict encoder with your branch raised {type(error).__name__}: {error}."
            ) from error
        require(
            tuple(latent.shape) == (4, 16),
            f"The dict encoder with your branch gave shape {tuple(latent.shape)}, expected "
            "(4, 16): is output_dims the width the module really outputs?",
        )
        return (
            f"obs[{key!r}] {space.shape} -> {width} features, {count_params(module):,} "
            "parameters; the dict encoder runs with it."
        )

    return checked(
        exercise,
        answer,
        check,
        lambda: ReferenceHistoryBranchConfig(input_dims=space.shape, width=width),
    )


def _space_batch(space: spaces.Dict, count: int, seed: int) -> dict[str, torch.Tensor]:
    """``count`` samples of a flat ``Dict`` space as tensors, stacked key by key."""
    space = gym.spaces.Dict(space.spaces)  # a copy, so its seed is this function's
    space.seed(seed)
    samples = [space.sample() for _ in range(count)]
    return {key: torch.as_tensor(np.stack([s[key] for s in samples])) for key in space.spaces}


# --- Exercise 7.3: the catalog that uses the new branch -----------------------------------


class ReferenceHistoryDQNCatalog(DictDQNCatalog):
    """The reference answer of Exercise 7.3: the course's dict encoder, with the history
    branch of Exercise 7.2 for every 2-D ``Box`` key and :func:`branch_config` for the rest."""

    @classmethod
    @override(Catalog)
    def _get_encoder_config(
        cls,
        observation_space: gym.Space,
        model_config_dict: dict,
        action_space: gym.Space | None = None,
    ) -> DictEncoderConfig:
        width = list(model_config_dict.get("branch_hiddens") or [32])[-1]
        branches = {}
        for key, space in observation_space.spaces.items():
            if isinstance(space, spaces.Box) and len(space.shape) == 2:
                branches[key] = ReferenceHistoryBranchConfig(input_dims=space.shape, width=width)
            else:
                branches[key] = branch_config(key, space, model_config_dict)
        return DictEncoderConfig(
            branch_configs=branches,
            trunk_hidden_dims=tuple(model_config_dict.get("trunk_hiddens", (64,))),
            trunk_activation=model_config_dict.get("trunk_activation", "relu"),
        )


def build_dqn_module(
    catalog_class: type[Catalog], observation_space: spaces.Dict, model_config: dict
) -> RLModule:
    """DQN's RLModule for a catalog, built by RLlib from a ``DQNConfig`` as an algorithm would.

    ``config.rl_module(rl_module_spec=RLModuleSpec(catalog_class=...), model_config=...)``,
    then ``config.get_rl_module_spec(spaces=...)`` with the observation space and two actions,
    then ``build()``: what notebook 07 does in plain view, and how the checker of Exercise 7.3
    builds the learner's catalog. RLlib's notice that its module constructor uses a
    deprecated signature is silenced.
    """
    quiet_rllib_notices()
    config = DQNConfig().rl_module(
        rl_module_spec=RLModuleSpec(catalog_class=catalog_class), model_config=model_config
    )
    spec = config.get_rl_module_spec(
        spaces={DEFAULT_MODULE_ID: (observation_space, spaces.Discrete(2))}
    )
    return spec.build()


def check_history_catalog(
    answer: type[Catalog] | None,
    *,
    exercise: str,
    observation_space: spaces.Dict,
    key: str,
    model_config: dict,
) -> type[Catalog]:
    """Exercise 7.3: a catalog class whose dict encoder gives the history key its new branch.

    RLlib builds DQN's module from a ``DQNConfig`` with the catalog (:func:`build_dqn_module`);
    its encoder must be the course's :class:`DictEncoder` with one branch per key, the
    history key's from the learner's branch and every other key's from
    :func:`branch_config` (same kind and width); the module's Q-values for a batch of the
    space's observations have shape ``(batch, 2)`` and depend on the history.

    Args:
        answer: The learner's catalog class, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 7.3"``.
        observation_space: The ``Dict`` space with the history key.
        key: The history key.
        model_config: The model config the module is built with.

    Returns:
        The answer if right, else :class:`ReferenceHistoryDQNCatalog`.
    """

    def check(catalog_class: Any) -> str:
        require(
            isinstance(catalog_class, type),
            f"Expected the catalog class itself, got {describe(catalog_class)}. RLlib "
            "instantiates it. Hint: pass HistoryDQNCatalog, not HistoryDQNCatalog(...).",
        )
        require(
            issubclass(catalog_class, DictDQNCatalog),
            f"{catalog_class.__name__} does not subclass DictDQNCatalog (its bases: "
            f"{[base.__name__ for base in catalog_class.__mro__[1:-1]]}). Hint: class "
            "HistoryDQNCatalog(DictDQNCatalog), so DQN's Q heads come with it.",
        )
        require(
            "_get_encoder_config" in vars(catalog_class),
            f"{catalog_class.__name__} does not override _get_encoder_config, so "
            f"branch_config is asked for obs[{key!r}] and raises. Hint: a @classmethod "
            "_get_encoder_config(cls, observation_space, model_config_dict, "
            "action_space=None) returning a DictEncoderConfig.",
        )
        # Called directly first: RLlib swallows an error raised while its module builds the
        # catalog and reports an unrelated deprecation instead (rl_module.py:480-492, 109-121).
        full_model_config = {**dataclasses.asdict(DefaultModelConfig()), **model_config}
        try:
            encoder_config = catalog_class._get_encoder_config(
                observation_space=observation_space,
                model_config_dict=full_model_config,
                action_space=spaces.Discrete(2),
            )
        except Exception as error:  # the learner's method: report whatever it raises
            raise ExerciseError(
                f"{catalog_class.__name__}._get_encoder_config raised "
                f"{type(error).__name__}: {str(error).rstrip('.')}. Hint: your branch for "
                f"obs[{key!r}], branch_config(key, space, model_config_dict) for every other key."
            ) from error
        require(
            isinstance(encoder_config, DictEncoderConfig),
            f"_get_encoder_config returned {describe(encoder_config)}; RLlib reads its "
            "output_dims and builds it. Hint: return DictEncoderConfig(branch_configs=..., "
            "trunk_hidden_dims=tuple(model_config_dict['trunk_hiddens'])).",
        )
        try:
            module = build_dqn_module(catalog_class, observation_space, model_config)
        except Exception as error:  # the learner's catalog: report whatever it raises
            raise ExerciseError(
                f"RLlib could not build DQN's module with your catalog: "
                f"{type(error).__name__}: {str(error).rstrip('.')}. Hint: your branch for "
                f"obs[{key!r}], branch_config(key, space, model_config_dict) for every other key."
            ) from error
        encoder = module.encoder
        require(
            isinstance(encoder, DictEncoder),
            f"The module's encoder is a {type(encoder).__name__}, not the course's "
            "DictEncoder. Hint: return a DictEncoderConfig(branch_configs=..., "
            "trunk_hidden_dims=...) from _get_encoder_config.",
        )
        require(
            list(encoder.branches) == list(observation_space.spaces),
            f"The encoder has branches for {list(encoder.branches)}, the space has the keys "
            f"{list(observation_space.spaces)}. Hint: one branch per key, in the space's order.",
        )
        branch_configs = encoder.config.branch_configs
        for other, space in observation_space.spaces.items():
            if other == key:
                continue
            expected = branch_config(other, space, model_config)
            got = branch_configs[other]
            require(
                type(got) is type(expected) and tuple(got.output_dims) == expected.output_dims,
                f"obs[{other!r}] got a {type(got).__name__} with output_dims "
                f"{got.output_dims}; branch_config gives a {type(expected).__name__} with "
                f"{expected.output_dims}. Hint: branch_config(key, space, model_config_dict) "
                "for every key but the history.",
            )
        batch = _space_batch(observation_space, 8, seed=2)
        history = batch[key].float().requires_grad_(True)
        try:
            q_values = module.compute_q_values({Columns.OBS: {**batch, key: history}})[QF_PREDS]
        except Exception as error:  # the learner's module: report whatever it raises
            raise ExerciseError(
                f"compute_q_values on a batch of the space's observations raised "
                f"{type(error).__name__}: {error}."
            ) from error
        require(
            tuple(q_values.shape) == (8, 2),
            f"Q-values of shape {tuple(q_values.shape)}, expected (8, 2).",
        )
        (gradient,) = torch.autograd.grad(q_values.sum(), history)
        require(
            float(gradient.abs().sum()) > 0,
            f"The Q-values do not depend on obs[{key!r}]. Hint: the history's branch must be "
            "one of branch_configs, so its features reach the trunk.",
        )
        description = ", ".join(
            f"{name} {count_params(branch):,}" for name, branch in encoder.branches.items()
        )
        return (
            f"RLlib built DQN's module with your catalog; branch parameters: {description}; "
            f"{count_params(module):,} parameters in all."
        )

    return checked(exercise, answer, check, lambda: ReferenceHistoryDQNCatalog)
