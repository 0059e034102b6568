"""Checkers of notebook 03 (the custom model): a branch config, a per-key encoder, a count.

- :func:`check_branch_config`: Exercise 3.1, the RLlib encoder config of one key's branch.
- :func:`check_dict_encoder`: Exercise 3.2, a per-key PyTorch encoder, run on a dict batch.
- :func:`check_parameter_count`: Exercise 3.3, the dict model's size counted by hand.
"""

from __future__ import annotations

import numbers
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import torch
from gymnasium import spaces
from ray.rllib.core.columns import Columns
from ray.rllib.core.models.base import ENCODER_OUT
from ray.rllib.core.models.configs import MLPEncoderConfig, ModelConfig
from torch import nn
from torch.overrides import TorchFunctionMode
from torch.utils import _pytree

from course_utils.checkers.base import ExerciseError, checked, describe, require
from course_utils.models import branch_config, count_params, describe_network

# --- Exercise 3.1: one key's branch -------------------------------------------------------


def check_branch_config(
    answer: ModelConfig | None,
    *,
    exercise: str,
    observation_space: spaces.Dict,
    key: str,
    width: int,
) -> ModelConfig:
    """Exercise 3.1: an RLlib ``MLPEncoderConfig`` for the branch of one observation key.

    The branch reads only that key (``input_dims`` is the key's own shape), ends in ``width``
    features, and its last layer is non-linear (a linear last layer would merge with the
    trunk's first layer into one linear map, wasting the branch).

    Args:
        answer: The learner's config, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 3.1"``.
        observation_space: The ``Dict`` observation space.
        key: The observation key whose branch is asked, e.g. ``"pole"`` (a 1-D Box).
        width: Features the branch must output.

    Returns:
        The answer if right, else the reference ``branch_config(key, space, ...)``.
    """
    space = observation_space[key]
    flat_size = gym.spaces.flatdim(observation_space)

    def check(config: Any) -> str:
        require(
            not isinstance(config, nn.Module),
            f"This is a built network ({type(config).__name__}), not a config. The catalog "
            "returns configs and RLlib calls .build() itself. Hint: MLPEncoderConfig(...).",
        )
        require(
            isinstance(config, ModelConfig),
            f"Expected an RLlib encoder config, got {describe(config)}. Hint: "
            "MLPEncoderConfig(input_dims=..., output_layer_dim=..., ...).",
        )
        require(
            isinstance(config, MLPEncoderConfig),
            f"Got a {type(config).__name__}; a vector key like {key!r} is encoded by an MLP. "
            "Hint: MLPEncoderConfig.",
        )
        dims = config.input_dims
        require(
            isinstance(dims, tuple | list),
            f"input_dims is {describe(dims)}; RLlib expects a shape tuple. Hint: "
            f"input_dims={tuple(space.shape)}, i.e. space.shape.",
        )
        require(
            tuple(dims) != (flat_size,),
            f"input_dims={tuple(dims)} is the size of the whole flattened observation; a branch "
            f"sees only its own key. Hint: input_dims={tuple(space.shape)}.",
        )
        require(
            tuple(dims) == tuple(space.shape),
            f"input_dims={tuple(dims)}, but obs[{key!r}] has shape {tuple(space.shape)}. "
            "Hint: use the key's space: space.shape.",
        )
        require(
            tuple(config.output_dims) == (width,),
            f"The branch outputs {tuple(config.output_dims)} features, the exercise asks for "
            f"({width},). Hint: output_layer_dim={width}.",
        )
        last_activation = (
            config.output_layer_activation
            if config.output_layer_dim is not None
            else config.hidden_layer_activation
        )
        require(
            last_activation not in (None, "linear"),
            "The branch's last layer is linear, so it and the trunk's first layer collapse "
            "into a single linear map and the branch adds nothing. Hint: "
            "output_layer_activation='relu'.",
        )
        try:
            branch = config.build(framework="torch")
            out = branch({Columns.OBS: torch.zeros(5, *space.shape)})[ENCODER_OUT]
        except Exception as error:  # the learner's config: report whatever it raises
            raise ExerciseError(
                f"Building the config or running it on a batch raised "
                f"{type(error).__name__}: {error}"
            ) from error
        require(
            tuple(out.shape) == (5, width),
            f"On a batch of 5 the built branch returns shape {tuple(out.shape)}, "
            f"expected (5, {width}).",
        )
        return (
            f"obs[{key!r}] ({space.shape[0]} numbers) -> {width} features, "
            f"{count_params(branch)} parameters."
        )

    return checked(
        exercise,
        answer,
        check,
        lambda: branch_config(key, space, {"branch_hiddens": [width]}),
    )


# --- Exercise 3.2: a per-key encoder in plain PyTorch ---------------------------------------


class ReferencePerKeyEncoder(nn.Module):
    """The reference answer of Exercise 3.2: one MLP per key, concatenation, a trunk layer."""

    def __init__(
        self, observation_space: spaces.Dict, latent_dim: int = 16, branch_dim: int = 8
    ) -> None:
        super().__init__()
        self.branches = nn.ModuleDict(
            {
                key: nn.Sequential(nn.Linear(space.shape[0], branch_dim), nn.ReLU())
                for key, space in observation_space.spaces.items()
            }
        )
        self.trunk = nn.Sequential(
            nn.Linear(branch_dim * len(self.branches), latent_dim), nn.ReLU()
        )

    def forward(self, observations: Mapping[str, torch.Tensor]) -> torch.Tensor:
        features = [branch(observations[key]) for key, branch in self.branches.items()]
        return self.trunk(torch.cat(features, dim=-1))


# Ops that only reshape or retype a tensor: their result still counts as the raw input.
_PASS_THROUGH = {
    "reshape",
    "view",
    "flatten",
    "float",
    "double",
    "to",
    "type",
    "clone",
    "contiguous",
    "squeeze",
    "unsqueeze",
    "detach",
    "__getitem__",
    "expand",
}


class _RawInputTracker(TorchFunctionMode):
    """Records the first torch op that receives the raw inputs of two or more keys."""

    def __init__(self, raw: Mapping[str, torch.Tensor]) -> None:
        super().__init__()
        self.owner: dict[int, str] = {id(tensor): key for key, tensor in raw.items()}
        self.keep_alive: list[torch.Tensor] = list(raw.values())
        self.mixed: tuple[str, list[str]] | None = None

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        keys = set()
        for leaf in _pytree.tree_leaves((args, kwargs)):
            if isinstance(leaf, torch.Tensor):
                key = self.owner.get(id(leaf))
                if key is None and leaf._base is not None:
                    key = self.owner.get(id(leaf._base))
                if key is not None:
                    keys.add(key)
        if len(keys) > 1 and self.mixed is None:
            self.mixed = (getattr(func, "__name__", str(func)), sorted(keys))
        result = func(*args, **kwargs)
        name = getattr(func, "__name__", "")
        if len(keys) == 1 and name in _PASS_THROUGH and isinstance(result, torch.Tensor):
            self.owner[id(result)] = next(iter(keys))
            self.keep_alive.append(result)  # so its id is not reused
        return result


def _dict_batch(observation_space: spaces.Dict, batch: int, seed: int) -> dict[str, torch.Tensor]:
    generator = torch.Generator().manual_seed(seed)
    return {
        key: torch.randn(batch, *space.shape, generator=generator) * 0.5
        for key, space in observation_space.spaces.items()
    }


def _run(encoder: nn.Module, observations: dict[str, torch.Tensor]) -> torch.Tensor:
    try:
        out = encoder(observations)
    except Exception as error:  # the learner's module: report whatever it raises
        raise ExerciseError(
            f"Calling the encoder on a dict batch raised {type(error).__name__}: {error}. "
            f"Hint: forward(self, obs) receives a dict {{key: Tensor[batch, ...]}} with the "
            f"keys {list(observations)}."
        ) from error
    require(
        isinstance(out, torch.Tensor),
        f"The encoder returned {describe(out)}; it should return one tensor of shape "
        "(batch, latent_dim).",
    )
    return out


def check_dict_encoder(
    answer: nn.Module | None, *, exercise: str, observation_space: spaces.Dict, latent_dim: int
) -> nn.Module:
    """Exercise 3.2: a PyTorch module that encodes a dict observation key by key.

    Runs the module on dict batches and checks: it is an ``nn.Module`` with parameters; it
    returns one tensor of shape ``(batch, latent_dim)`` (batches of 1 and 16); each row depends
    on its own observation only; every key influences the output (its gradient is not zero);
    and it does not flatten first (no torch op receives the raw inputs of two keys: the
    concatenation must join *encoded* features).

    Args:
        answer: The learner's module (an instance), or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 3.2"``.
        observation_space: The ``Dict`` observation space the module encodes.
        latent_dim: Features the module must output per observation.

    Returns:
        The answer (in eval mode) if right, else a :class:`ReferencePerKeyEncoder`.
    """
    keys = list(observation_space.spaces)

    def check(encoder: Any) -> str:
        require(
            isinstance(encoder, nn.Module),
            f"Expected an instance of your nn.Module subclass, got {describe(encoder)}. "
            "Hint: my_encoder = PerKeyEncoder(...), an instance, not the class.",
        )
        require(
            count_params(encoder) > 0,
            "The module has no trainable parameters. Hint: create the layers in __init__ "
            "as attributes (e.g. an nn.ModuleDict of branches), not in forward or in a "
            "plain dict/list.",
        )
        encoder.eval()
        for batch in (16, 1):
            out = _run(encoder, _dict_batch(observation_space, batch, seed=batch))
            if out.shape[0] == batch * len(keys):
                raise ExerciseError(
                    f"On a batch of {batch} the output has shape {tuple(out.shape)}: the "
                    "features were concatenated along the batch axis. Hint: "
                    "torch.cat(features, dim=-1)."
                )
            require(
                tuple(out.shape) == (batch, latent_dim),
                f"On a batch of {batch} the output has shape {tuple(out.shape)}, expected "
                f"({batch}, {latent_dim}).",
            )

        observations = _dict_batch(observation_space, 16, seed=0)
        changed = {key: value.clone() for key, value in observations.items()}
        for value in changed.values():
            value[0] += 1.0
        with torch.no_grad():
            difference = (_run(encoder, observations) - _run(encoder, changed)).abs()
        require(
            bool((difference[1:] < 1e-6).all()),
            "Changing the first observation of the batch changed the output of other rows: "
            "the encoder mixes the rows of a batch. Hint: concatenate along dim=-1 and keep "
            "the batch axis first.",
        )

        inputs = {key: value.clone().requires_grad_(True) for key, value in observations.items()}
        tracker = _RawInputTracker(inputs)
        with tracker:
            out = _run(encoder, inputs)
        if tracker.mixed is not None:
            op, mixed_keys = tracker.mixed
            raise ExerciseError(
                f"The raw inputs of {mixed_keys} meet in one op ({op}) before any layer has "
                "encoded them: that is flattening first. Hint: pass each key through its own "
                "branch, then concatenate the branch outputs."
            )
        out.sum().backward()
        ignored = [
            key
            for key, value in inputs.items()
            if value.grad is None or float(value.grad.abs().sum()) == 0.0
        ]
        require(
            not ignored,
            f"The output does not depend on obs{ignored} (zero gradient): every key must "
            "reach the output through its branch. Hint: loop over all keys of the "
            "observation.",
        )
        return (
            f"{len(keys)} keys encoded separately, joined into {latent_dim} features; "
            f"{count_params(encoder)} parameters."
        )

    result = checked(
        exercise,
        answer,
        check,
        lambda: ReferencePerKeyEncoder(observation_space, latent_dim=latent_dim),
    )
    return result.eval()


# --- Exercise 3.3: counting parameters --------------------------------------------------------


def check_parameter_count(answer: int | None, *, exercise: str, rl_module: nn.Module) -> int:
    """Exercise 3.3: the trainable parameters of a DQN RLModule, counted from its layer sizes.

    Recognises the usual slips (weights without biases, a forgotten value head, counting the
    target network too) and says which.

    Args:
        answer: The learner's count, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 3.3"``.
        rl_module: The DQN RLModule whose online network is counted.

    Returns:
        The answer if right, else the true count.
    """
    description = describe_network(rl_module)
    total = description.total_params
    linears = [layer for layer in rl_module.modules() if isinstance(layer, nn.Linear)]
    biases = sum(layer.out_features for layer in linears if layer.bias is not None)
    value_head = sum(stage.params for stage in description.heads if stage.name.startswith("V"))

    def check(count: Any) -> str:
        require(
            isinstance(count, numbers.Integral) and not isinstance(count, bool),
            f"Expected a whole number, got {describe(count)}. Hint: add up n_in * n_out + "
            "n_out for every Linear layer.",
        )
        count = int(count)
        require(
            count != total - biases,
            f"{count} counts the weights but not the biases: a Linear(n_in -> n_out) has "
            "n_in * n_out weights plus n_out biases.",
        )
        require(
            not (value_head and count == total - value_head),
            f"{count} leaves out the value head: with dueling=True, DQN has an advantage head "
            f"and a value head V (one output), {value_head} parameters.",
        )
        require(
            count != 2 * total,
            f"{count} counts the network twice: the target network is a copy the learner "
            "makes for training; the RLModule's online network is what is asked.",
        )
        require(
            count == total,
            f"{count} is {'more' if count > total else 'less'} than the module's count by "
            f"{abs(count - total)}. Hint: go stage by stage: each key's branch, the trunk "
            "(its input is the concatenation of all branch outputs), then each head.",
        )
        return f"{total:,} trainable parameters."

    return checked(exercise, answer, check, lambda: total)
