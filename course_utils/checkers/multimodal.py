"""Checkers of notebook 07 (a multi-modal dict), Exercises 7.1-7.3.

:func:`check_observation_bytes` (the bytes one dict observation takes in the replay buffer),
:func:`check_history_branch` (a ``ModelConfig`` for a ``(steps, features)`` Box key, which
:func:`~course_utils.models.branch_config` has no rule for) and :func:`check_history_catalog`
(a ``DictDQNCatalog`` subclass that gives that key the new branch).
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

from course_utils.camera_env import camera_observation_space
from course_utils.checkers.base import (
    Base,
    checked,
    describe,
    require,
    require_class,
    require_hook,
    run_cases,
    run_learner,
)
from course_utils.checkers.models import ENCODER_HOOK, HOOK_SIGNATURE
from course_utils.diagram import count_params
from course_utils.envs import dict_observation_space
from course_utils.models import DictDQNCatalog, DictEncoder, DictEncoderConfig, branch_config
from course_utils.ray_session import quiet_rllib_notices

# --- Exercise 7.1: bytes per observation --------------------------------------------------


def observation_bytes(observation_space: spaces.Dict) -> int:
    """The reference answer of Exercise 7.1: bytes of one observation, key by key.

    The replay buffer stores each key in its space's shape and dtype.

    Example:
        >>> observation_bytes(camera_observation_space())  # 32*32*1 + 2*4 + 1*8
        1040
    """
    return sum(
        int(np.prod(space.shape)) * np.dtype(space.dtype).itemsize
        for space in observation_space.spaces.values()
    )


def _values(space: spaces.Dict) -> int:
    """The number of values one observation holds (a Discrete counts as one)."""
    return sum(int(np.prod(s.shape)) for s in space.spaces.values())


def _bytes_one_hot(space: spaces.Dict) -> int:
    """Bytes if a ``Discrete(n)`` were stored as its n one-hot values."""
    return sum(
        (int(s.n) if isinstance(s, spaces.Discrete) else int(np.prod(s.shape)))
        * np.dtype(s.dtype).itemsize
        for s in space.spaces.values()
    )


BYTE_MISTAKES: tuple[tuple[Callable[[spaces.Dict], int], str], ...] = (
    # Counting values, not bytes.
    (
        lambda space: 4 * _values(space),
        "That is 4 bytes for every value, as if all were float32. A uint8 pixel takes 1 byte "
        "and a Discrete value is stored as one int64 (8 bytes). Hint: "
        "np.dtype(space.dtype).itemsize.",
    ),
    (_values, "That is the number of values, not bytes. Hint: multiply by the itemsize."),
    (
        lambda space: len(space.spaces),
        "That is the number of keys. Hint: count each key's values, np.prod(space.shape).",
    ),
    # A Discrete counted as its one-hot encoding.
    (
        _bytes_one_hot,
        "A Discrete(n) value is one integer, not n of them (the one-hot encoding happens in "
        "the network, not in the buffer). Hint: its shape is ().",
    ),
)
"""Exercise 7.1's known wrong counts: what each computes for a space, and its hint."""

BYTES_HINT = (
    "Hint: for each key, np.prod(space.shape) values of np.dtype(space.dtype).itemsize "
    "bytes each (np.prod(()) is 1, a scalar); sum over the keys."
)
"""The hint for a wrong count that matches none of :data:`BYTE_MISTAKES`."""


def _probe_spaces() -> dict[str, spaces.Dict]:
    """Spaces an answer to Exercise 7.1 is tried on, named as the messages say them."""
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


def _judge_bytes(value: Any, space: spaces.Dict) -> str | None:
    """None if ``value`` is the space's byte count, else what is wrong and the hint."""
    expected = observation_bytes(space)
    if not isinstance(value, int | np.integer) or isinstance(value, bool):
        return (
            f"your function returned {describe(value)}; expected a whole number of bytes "
            f"({expected}). Hint: int(...)."
        )
    if value == expected:
        return None
    hints = [hint for wrong, hint in BYTE_MISTAKES if value == wrong(space)]
    return f"your function returned {int(value)} bytes, expected {expected}. " + (
        hints[0] if hints else BYTES_HINT
    )


def check_observation_bytes(
    answer: Callable[[spaces.Dict], int] | None, *, exercise: str
) -> Callable[[spaces.Dict], int]:
    """Exercise 7.1: a function from a ``Dict`` space to the bytes one observation takes.

    Tried on three spaces (1,040, 16 and 779 bytes), against :func:`observation_bytes`.
    """

    def check(function: Any) -> str:
        require(
            callable(function),
            f"Expected a function space -> bytes, got {describe(function)}. Hint: def "
            "my_bytes(observation_space): ... and pass my_bytes itself.",
        )
        cases = {name: (space,) for name, space in _probe_spaces().items()}
        values = run_cases(
            function,
            cases,
            _judge_bytes,
            failure="your function raised {error}. Hint: loop over "
            "observation_space.spaces.items().",
        )
        return f"{', '.join(f'{int(value):,}' for value in values)} bytes on the three test spaces."

    return checked(exercise, answer, check, lambda: observation_bytes)


# --- Exercise 7.2: a branch for a (steps, features) Box -------------------------------------


@dataclasses.dataclass
class ReferenceHistoryBranchConfig(ModelConfig):
    """The reference answer of Exercise 7.2: a branch for a ``(steps, features)`` Box key.

    ``input_dims`` is the key's shape. Every reading of the history meets its own weights in
    one linear layer (the history flattened), then a ReLU, so the trunk after the
    concatenation gets non-linear features.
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
    """Random readings of a ``(steps, features)`` Box, ``batch`` of them."""
    generator = torch.Generator().manual_seed(seed)
    return torch.randn(batch, *space.shape, generator=generator)


def _space_batch(space: spaces.Dict, count: int, seed: int) -> dict[str, torch.Tensor]:
    """``count`` samples of a flat ``Dict`` space as tensors, stacked key by key."""
    space = gym.spaces.Dict(space.spaces)  # a copy, so its seed is this function's
    space.seed(seed)
    samples = [space.sample() for _ in range(count)]
    return {key: torch.as_tensor(np.stack([s[key] for s in samples])) for key in space.spaces}


def _branch_output(module: nn.Module, values: torch.Tensor) -> torch.Tensor:
    """Runs a branch as the dict encoder does; refuses anything but ``{ENCODER_OUT: tensor}``."""
    out = run_learner(
        module,
        {Columns.OBS: values},
        failure=f"Calling the built branch on {{Columns.OBS: Tensor{tuple(values.shape)}}} "
        "raised {error}. Hint: forward(self, inputs) reads inputs[Columns.OBS], a tensor of "
        "shape (batch, steps, features).",
    )
    bare = "a bare tensor" if isinstance(out, torch.Tensor) else describe(out)
    require(
        isinstance(out, Mapping) and ENCODER_OUT in out,
        f"The built branch returned {bare}; the dict encoder reads every branch's output as "
        "branch(...)[ENCODER_OUT], as RLlib's encoders return it. Hint: return "
        "{ENCODER_OUT: features} (from ray.rllib.core.models.base import ENCODER_OUT).",
    )
    features = out[ENCODER_OUT]
    require(isinstance(features, torch.Tensor), f"out[ENCODER_OUT] is {describe(features)}.")
    return features


def _require_branch_config(config: Any, space: spaces.Box, width: int) -> None:
    """An instance of a ``ModelConfig`` subclass with the key's ``input_dims`` and ``width``."""
    require(
        not isinstance(config, nn.Module),
        f"This is a network ({type(config).__name__}), not a config: the dict encoder calls "
        ".build() on each branch's config. Hint: a @dataclasses.dataclass subclass of "
        "ModelConfig whose build() returns your module; pass an instance.",
    )
    name = getattr(config, "__name__", "")
    require(
        not isinstance(config, type),
        f"This is the class {name}, not an instance. Hint: {name}(input_dims={space.shape}, ...).",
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


def _require_branch_module(module: Any, space: spaces.Box, width: int) -> None:
    """A module with parameters; per row, every step read, not linear."""
    require(
        isinstance(module, nn.Module), f"build() returned {describe(module)}, not an nn.Module."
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


def _require_in_dict_encoder(config: ModelConfig, observation_space: spaces.Dict, key: str) -> None:
    """The course's dict encoder runs with the branch for ``key`` and the course's for the rest."""
    branches = {
        other: config if other == key else branch_config(other, space, {"branch_hiddens": [8]})
        for other, space in observation_space.spaces.items()
    }

    def encode() -> torch.Tensor:
        encoder = DictEncoderConfig(branch_configs=branches, trunk_hidden_dims=(16,)).build()
        return encoder({Columns.OBS: _space_batch(observation_space, 4, seed=1)})[ENCODER_OUT]

    # No shape check: the rows and output_dims were checked, so the latent is (4, 16).
    run_learner(encode, failure="The dict encoder with your branch raised {error}.")


def check_history_branch(
    answer: ModelConfig | None,
    *,
    exercise: str,
    observation_space: spaces.Dict,
    key: str,
    width: int,
) -> ModelConfig:
    """Exercise 7.2: a ``ModelConfig`` (an instance) whose ``build()`` gives a history branch.

    The config has ``output_dims`` ``(width,)`` (it sizes the trunk) and the key's shape as
    ``input_dims``; the module maps ``{Columns.OBS: Tensor[B, steps, features]}`` to
    ``{ENCODER_OUT: Tensor[B, width]}``, each row from its own observation, every step read,
    not linearly; the course's :class:`DictEncoder` runs with it as a branch.
    """
    space = observation_space[key]

    def check(config: Any) -> str:
        _require_branch_config(config, space, width)
        module = run_learner(
            config.build,
            framework="torch",
            failure="config.build(framework='torch') raised {error}. Hint: def build(self, "
            "framework='torch'): return HistoryBranch(self).",
        )
        _require_branch_module(module, space, width)
        _require_in_dict_encoder(config, observation_space, key)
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
    """DQN's RLModule for a catalog and two actions, built from a ``DQNConfig`` as an
    algorithm would (what notebook 07 does in plain view); RLlib's deprecation notice about
    the module's constructor is silenced."""
    quiet_rllib_notices()
    config = DQNConfig().rl_module(
        rl_module_spec=RLModuleSpec(catalog_class=catalog_class), model_config=model_config
    )
    spec = config.get_rl_module_spec(
        spaces={DEFAULT_MODULE_ID: (observation_space, spaces.Discrete(2))}
    )
    return spec.build()


def _require_course_branches(
    encoder: DictEncoder, observation_space: spaces.Dict, key: str, model_config: dict
) -> None:
    """One branch per key, ``branch_config``'s for all but ``key``."""
    require(
        list(encoder.branches) == list(observation_space.spaces),
        f"The encoder has branches for {list(encoder.branches)}, the space has the keys "
        f"{list(observation_space.spaces)}. Hint: one branch per key, in the space's order.",
    )
    for other, space in observation_space.spaces.items():
        if other == key:
            continue
        expected = branch_config(other, space, model_config)
        got = encoder.config.branch_configs[other]
        require(
            type(got) is type(expected) and tuple(got.output_dims) == expected.output_dims,
            f"obs[{other!r}] got a {type(got).__name__} with output_dims "
            f"{got.output_dims}; branch_config gives a {type(expected).__name__} with "
            f"{expected.output_dims}. Hint: branch_config(key, space, model_config_dict) "
            "for every key but the history.",
        )


def check_history_catalog(
    answer: type[Catalog] | None,
    *,
    exercise: str,
    observation_space: spaces.Dict,
    key: str,
    model_config: dict,
) -> type[Catalog]:
    """Exercise 7.3: a catalog class whose dict encoder gives the history key its new branch.

    RLlib builds DQN's module with the catalog (:func:`build_dqn_module`): one branch per key,
    :func:`branch_config`'s (same kind and width) for all but the history, and Q-values that
    depend on the history.
    """
    branch_hint = (
        f"Hint: your branch for obs[{key!r}], branch_config(key, space, model_config_dict) for "
        "every other key."
    )

    def check(catalog_class: Any) -> str:
        require_class(
            catalog_class,
            noun="catalog",
            expected="the catalog class itself",
            bases=(Base(DictDQNCatalog, "DQN's Q heads and the course's branches come with it"),),
            hint="class HistoryDQNCatalog(DictDQNCatalog); pass HistoryDQNCatalog, not "
            "HistoryDQNCatalog(...).",
        )
        require_hook(
            catalog_class,
            ENCODER_HOOK,
            inherited_from=DictDQNCatalog,
            missing=f"branch_config is asked for obs[{key!r}] and raises",
            hint=f"a @classmethod {HOOK_SIGNATURE} returning a DictEncoderConfig.",
        )
        # Called directly first: RLlib swallows an error raised while its module builds the
        # catalog and reports an unrelated deprecation instead (rl_module.py:480-492, 109-121).
        encoder_config = run_learner(
            catalog_class._get_encoder_config,
            observation_space=observation_space,
            model_config_dict={**dataclasses.asdict(DefaultModelConfig()), **model_config},
            action_space=spaces.Discrete(2),
            failure=f"{catalog_class.__name__}.{ENCODER_HOOK} raised {{error}}. {branch_hint}",
        )
        require(
            isinstance(encoder_config, DictEncoderConfig),
            f"{ENCODER_HOOK} returned {describe(encoder_config)}; RLlib reads its "
            "output_dims and builds it. Hint: return DictEncoderConfig(branch_configs=..., "
            "trunk_hidden_dims=tuple(model_config_dict['trunk_hiddens'])).",
        )
        module = run_learner(
            build_dqn_module,
            catalog_class,
            observation_space,
            model_config,
            failure=f"RLlib could not build DQN's module with your catalog: {{error}}. "
            f"{branch_hint}",
        )
        _require_course_branches(module.encoder, observation_space, key, model_config)
        batch = _space_batch(observation_space, 8, seed=2)
        history = batch[key].float().requires_grad_(True)
        q_values = run_learner(
            module.compute_q_values,
            {Columns.OBS: {**batch, key: history}},
            failure="compute_q_values on a batch of the space's observations raised {error}.",
        )[QF_PREDS]
        (gradient,) = torch.autograd.grad(q_values.sum(), history)
        require(
            float(gradient.abs().sum()) > 0,
            f"The Q-values do not depend on obs[{key!r}]. Hint: the history's branch must be "
            "one of branch_configs, so its features reach the trunk.",
        )
        description = ", ".join(
            f"{name} {count_params(branch):,}" for name, branch in module.encoder.branches.items()
        )
        return (
            f"RLlib built DQN's module with your catalog; branch parameters: {description}; "
            f"{count_params(module):,} parameters in all."
        )

    return checked(exercise, answer, check, lambda: ReferenceHistoryDQNCatalog)
