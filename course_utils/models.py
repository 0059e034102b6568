"""A DQN model that reads a dictionary observation without flattening it.

RLlib (2.61, new API stack) builds DQN's network from a *Catalog*: an encoder that turns the
observation into a latent vector, and Q heads on top. Its default catalog has an encoder for a
1-D Box (an MLP) and a 3-D Box (a CNN) and raises for a ``Dict`` space; RLlib's built-in
remedy is to flatten the dict with the ``FlattenObservations`` connector. This module keeps the
dict instead:

    obs["cart"] -> branch MLP --\\
                                 concat -> trunk MLP -> latent -> DQN's Q heads
    obs["pole"] -> branch MLP --/

- :func:`branch_config` picks each key's sub-network from that key's space.
- :class:`DictEncoderConfig` / :class:`DictEncoder`: the branches plus the shared trunk.
- :class:`DictDQNCatalog`: DQN's catalog with the dict encoder; DQN's own Q heads (dueling,
  distributional) are untouched, and so is what is not the catalog's (double-Q in the loss,
  n-step returns in replay, the target network in the module).
- :func:`configure_model`: one switch between this model and RLlib's flattened baseline
  (the ``FlattenObservations`` connector plus RLlib's default MLP).
- :func:`build_module_from_config`: the RLModule an algorithm built from a config would use,
  built the way RLlib builds it, without Ray.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.algorithms.dqn.default_dqn_rl_module import DefaultDQNRLModule
from ray.rllib.algorithms.dqn.dqn_catalog import DQNCatalog
from ray.rllib.connectors.env_to_module import FlattenObservations
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns
from ray.rllib.core.models.base import ENCODER_OUT, Encoder, Model
from ray.rllib.core.models.catalog import Catalog
from ray.rllib.core.models.configs import CNNEncoderConfig, MLPEncoderConfig, ModelConfig
from ray.rllib.core.models.torch.base import TorchModel
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.core.rl_module.rl_module import RLModule, RLModuleSpec
from ray.rllib.utils.annotations import override
from torch import nn

DICT_ENCODER_KEYS = ("branch_hiddens", "branch_activation", "trunk_hiddens", "trunk_activation")
"""The model-config keys the dict encoder reads beyond RLlib's own ``DefaultModelConfig`` keys
(of those it reads ``conv_filters`` and ``conv_activation``, for image keys)."""

SUPPORTED_SUBSPACES = (
    "a 1-D Box (encoded by an MLP) or a 3-D Box of shape (height, width, channels) "
    "(encoded by a CNN; give its layers as model_config['conv_filters'])"
)
"""What :func:`branch_config` can build a sub-network for, quoted in its errors."""


def branch_config(key: str, space: gym.Space, model_config: Mapping[str, Any]) -> ModelConfig:
    """Returns the RLlib encoder config for one observation key, chosen from its space.

    Notebook 03 has the learner write one by hand (Exercise 3.1), then shows this for every key.

    Args:
        key: The observation key, named in errors.
        space: That key's sub-space of the ``Dict`` observation space.
        model_config: The model config; reads ``branch_hiddens``, ``branch_activation`` and,
            for images, ``conv_filters`` and ``conv_activation``.

    Returns:
        An ``MLPEncoderConfig`` for a 1-D Box, a ``CNNEncoderConfig`` for a 3-D Box.

    Raises:
        ValueError: If the space is neither, naming the key, the space and what is supported.

    Example:
        >>> cfg = branch_config("cart", spaces.Box(-1, 1, (2,)), {"branch_hiddens": [16]})
        >>> cfg.input_dims, cfg.output_dims
        ((2,), (16,))
    """
    if isinstance(space, spaces.Box) and len(space.shape) == 1:
        hiddens = list(model_config.get("branch_hiddens") or [32])
        activation = model_config.get("branch_activation", "relu")
        return MLPEncoderConfig(
            input_dims=space.shape,
            hidden_layer_dims=hiddens[:-1],
            hidden_layer_activation=activation,
            output_layer_dim=hiddens[-1],
            output_layer_activation=activation,
        )
    if isinstance(space, spaces.Box) and len(space.shape) == 3:
        conv_filters = model_config.get("conv_filters")
        if not conv_filters:
            raise ValueError(
                f"Observation key {key!r} is an image {space}, but model_config has no "
                "'conv_filters'. Give one [out_channels, kernel, stride] triple per layer, "
                "e.g. [[16, 4, 2], [32, 4, 2]]."
            )
        return CNNEncoderConfig(
            input_dims=space.shape,
            cnn_filter_specifiers=conv_filters,
            cnn_activation=model_config.get("conv_activation", "relu"),
        )
    raise ValueError(
        f"Observation key {key!r} has the space {space}, which the dict encoder cannot "
        f"encode. Supported sub-spaces: {SUPPORTED_SUBSPACES}. Reshape or split that key in "
        "your environment, or train with the flattened baseline (flatten=True)."
    )


@dataclasses.dataclass
class DictEncoderConfig(ModelConfig):
    """Configuration of :class:`DictEncoder`: one branch per key, then a shared trunk.

    RLlib's ``ModelConfig`` contract (notebook 03 shows this class): a catalog returns the
    config, reads its ``output_dims`` as the latent size the heads are built for, and calls
    ``build(framework)`` when the module needs the network.

    Attributes:
        branch_configs: One RLlib encoder config per observation key, in the space's key order.
        trunk_hidden_dims: Widths of the trunk's layers after the concatenation; the last one
            is the latent size the Q heads see. Empty: the concatenation is the latent.
        trunk_activation: Activation of every trunk layer.
    """

    branch_configs: dict[str, ModelConfig] = dataclasses.field(default_factory=dict)
    trunk_hidden_dims: Sequence[int] = (64,)
    trunk_activation: str = "relu"

    @property
    def concat_dim(self) -> int:
        """Size of the concatenated branch outputs, the trunk's input."""
        return sum(int(np.prod(cfg.output_dims)) for cfg in self.branch_configs.values())

    @property
    @override(ModelConfig)
    def output_dims(self) -> tuple[int]:
        """The latent size: the catalog sizes DQN's Q heads' input from it."""
        return (self.trunk_hidden_dims[-1] if self.trunk_hidden_dims else self.concat_dim,)

    @override(ModelConfig)
    def build(self, framework: str = "torch") -> DictEncoder:
        """Builds the network; RLlib calls it through ``catalog.build_encoder(framework)``."""
        if framework != "torch":
            raise ValueError(
                f"The dict encoder is written in PyTorch; got framework={framework!r}."
            )
        return DictEncoder(self)


class DictEncoder(TorchModel, Encoder):
    """Encodes a dict observation key by key, then mixes the features in a shared trunk.

    Notebook 03 shows this class; Exercise 3.2 writes the same idea in plain PyTorch.

    Its input is RLlib's batch, ``{Columns.OBS: {"cart": Tensor[B, 2], "pole": Tensor[B, 2]}}``;
    its output ``{ENCODER_OUT: Tensor[B, latent]}`` feeds DQN's Q heads.

    Example:
        >>> from course_utils.envs import dict_observation_space
        >>> config = dict_encoder_config(dict_observation_space(), {"branch_hiddens": [8]})
        >>> encoder = config.build()
        >>> batch = {Columns.OBS: {"cart": torch.zeros(5, 2), "pole": torch.zeros(5, 2)}}
        >>> encoder(batch)[ENCODER_OUT].shape
        torch.Size([5, 64])
    """

    def __init__(self, config: DictEncoderConfig) -> None:
        TorchModel.__init__(self, config)
        Encoder.__init__(self, config)
        self.branches = nn.ModuleDict(
            {key: cfg.build(framework="torch") for key, cfg in config.branch_configs.items()}
        )
        layers: list[nn.Module] = []
        width = config.concat_dim
        for hidden in config.trunk_hidden_dims:
            layers += [nn.Linear(width, hidden), _activation(config.trunk_activation)]
            width = hidden
        self.trunk = nn.Sequential(*layers)

    @override(Model)
    def _forward(self, inputs: dict, **kwargs) -> dict:
        observations = inputs[Columns.OBS]
        if not isinstance(observations, Mapping):
            raise TypeError(
                "DictEncoder expects the observation as a dict of tensors keyed "
                f"{list(self.branches)}, got {type(observations).__name__}. Was the "
                "FlattenObservations connector added? It is only for the flattened baseline."
            )
        missing = [key for key in self.branches if key not in observations]
        if missing:
            raise KeyError(
                f"The observation lacks the key(s) {missing}; the encoder was built for "
                f"{list(self.branches)} and got {list(observations)}."
            )
        features = [
            branch({Columns.OBS: observations[key]})[ENCODER_OUT]
            for key, branch in self.branches.items()
        ]
        return {ENCODER_OUT: self.trunk(torch.cat(features, dim=-1))}


def _activation(name: str) -> nn.Module:
    """Returns a fresh activation layer for a name RLlib's configs also accept."""
    layers = {"relu": nn.ReLU, "tanh": nn.Tanh, "silu": nn.SiLU, "swish": nn.SiLU}
    if name not in layers:
        raise ValueError(f"Unknown activation {name!r}; use one of {sorted(layers)}.")
    return layers[name]()


def dict_encoder_config(
    observation_space: gym.Space, model_config: Mapping[str, Any]
) -> DictEncoderConfig:
    """Builds the :class:`DictEncoderConfig` for a ``Dict`` observation space.

    What a catalog's ``_get_encoder_config`` returns (:class:`DictDQNCatalog`, and the
    learner's catalog in notebook 03's Exercise 3.3).

    Args:
        observation_space: A ``spaces.Dict`` whose values :func:`branch_config` supports.
        model_config: Reads ``branch_hiddens``, ``branch_activation``, ``trunk_hiddens``,
            ``trunk_activation`` (and ``conv_filters`` for image keys).

    Raises:
        ValueError: If the space is not a ``Dict``, is empty, or holds an unsupported key.
    """
    if not isinstance(observation_space, spaces.Dict):
        raise ValueError(
            f"The dict encoder needs a gymnasium.spaces.Dict observation space, got "
            f"{observation_space}. For a flat Box use RLlib's default model "
            "(configure_model(..., flatten=True) or no custom catalog)."
        )
    if not observation_space.spaces:
        raise ValueError("The Dict observation space has no keys; there is nothing to encode.")
    return DictEncoderConfig(
        branch_configs={
            key: branch_config(key, space, model_config)
            for key, space in observation_space.spaces.items()
        },
        trunk_hidden_dims=tuple(model_config.get("trunk_hiddens", (64,))),
        trunk_activation=model_config.get("trunk_activation", "relu"),
    )


class DictDQNCatalog(DQNCatalog):
    """DQN's catalog, with the :class:`DictEncoder` in place of RLlib's default encoder.

    The finished version of notebook 03's catalog exercise. DQN's RLModule asks its catalog
    for the encoder and the Q heads (advantage, and value when dueling); only the encoder
    changes here. What is not the catalog's works as with RLlib's own model: double-Q is a
    branch of the loss, n-step returns are made when replay is sampled, and the target
    network is a copy of the encoder and heads that the module makes
    (``make_target_networks``) when the learner is built.

    Example:
        >>> from course_utils.envs import dict_observation_space
        >>> catalog = DictDQNCatalog(
        ...     dict_observation_space(), spaces.Discrete(2),
        ...     {"num_atoms": 1, "trunk_hiddens": [32]},
        ... )
        >>> catalog.latent_dims
        (32,)
    """

    @classmethod
    @override(Catalog)
    def _get_encoder_config(
        cls,
        observation_space: gym.Space,
        model_config_dict: dict,
        action_space: gym.Space | None = None,
    ) -> DictEncoderConfig:
        return dict_encoder_config(observation_space, model_config_dict)


def flatten_observations_connector(
    env: gym.Env | None = None, spaces: dict | None = None, device: Any = None
) -> FlattenObservations:
    """RLlib's env-to-module connector that flattens each dict observation into one vector.

    The signature is the one RLlib calls (``env``, ``spaces``, ``device``). The connector
    writes the flat vector back into the episode, so the replay buffer, and hence the
    learner, see flat observations too.
    """
    return FlattenObservations()


def configure_model(
    config: AlgorithmConfig,
    observation_space: spaces.Dict,
    *,
    flatten: bool = False,
    branch_hiddens: Sequence[int] = (32,),
    trunk_hiddens: Sequence[int] = (64,),
    head_hiddens: Sequence[int] = (),
    activation: str = "relu",
) -> AlgorithmConfig:
    """Puts the dict model, or RLlib's flattened baseline, into a DQN config (in place).

    The finished version of notebook 03's ``config.rl_module(...)`` exercise; notebook 04's
    training config (``course_utils.training.build_config``) calls it.

    Both variants get the same layer widths, so a comparison measures the structure, not
    the size: the flattened MLP's first layers are as wide as all branches side by side
    (``len(keys) * width``) and its later layers are the trunk.

    Args:
        config: A ``DQNConfig`` (changed and returned).
        observation_space: The env's ``Dict`` observation space (sizes the flat MLP).
        flatten: ``False``: the per-key :class:`DictEncoder`. ``True``: RLlib's own way, the
            ``FlattenObservations`` connector plus RLlib's default MLP encoder.
        branch_hiddens: Layer widths of each key's branch MLP.
        trunk_hiddens: Layer widths of the shared trunk after the concatenation.
        head_hiddens: Hidden widths of DQN's Q (and value) heads; empty: one linear layer.
        activation: Activation of every hidden layer.

    Returns:
        The same config, for chaining.
    """
    shared = {"head_fcnet_hiddens": list(head_hiddens), "head_fcnet_activation": activation}
    if flatten:
        num_keys = len(observation_space.spaces)
        config.env_runners(env_to_module_connector=flatten_observations_connector)
        config.rl_module(
            rl_module_spec=None,  # RLlib's default module and catalog, even if set before.
            model_config=DefaultModelConfig(
                fcnet_hiddens=[num_keys * width for width in branch_hiddens] + list(trunk_hiddens),
                fcnet_activation=activation,
                **shared,
            ),
        )
        return config
    dict_encoder_config(observation_space, {})  # Fail here, not in an env runner, if unfit.
    config.env_runners(env_to_module_connector=None)
    config.rl_module(
        rl_module_spec=RLModuleSpec(catalog_class=DictDQNCatalog),
        model_config={
            **shared,
            "branch_hiddens": list(branch_hiddens),
            "branch_activation": activation,
            "trunk_hiddens": list(trunk_hiddens),
            "trunk_activation": activation,
        },
    )
    return config


def rl_module_spaces(
    config: AlgorithmConfig, env: gym.Env
) -> dict[str, tuple[gym.Space, gym.Space]]:
    """The spaces RLlib builds a config's RLModule for: what the env-to-module pipeline hands it.

    RLlib's env runner builds the config's env-to-module connector pipeline and reports the
    pipeline's output observation space: the env's ``Dict`` for the dict model, the
    ``FlattenObservations`` connector's ``Box`` for the flattened baseline.

    Args:
        config: The algorithm config.
        env: An environment of the config's env (only its spaces are read).

    Returns:
        ``{DEFAULT_MODULE_ID: (observation_space, action_space)}``, the ``spaces`` argument of
        ``config.get_rl_module_spec``.
    """
    pipeline = config.build_env_to_module_connector(env=env)
    return {DEFAULT_MODULE_ID: (pipeline.observation_space, env.action_space)}


def build_module_from_config(config: AlgorithmConfig, env: gym.Env) -> RLModule:
    """Builds the RLModule an algorithm built from ``config`` would use, without Ray.

    RLlib's own construction: the spaces from :func:`rl_module_spaces`, then
    ``config.get_rl_module_spec(spaces=...)``, which fills in the module class, the catalog
    and the model config the config sets, then ``build()``. Notebook 03 does these steps in
    plain view, and its checker of the ``config.rl_module(...)`` exercise calls this.

    Args:
        config: The algorithm config.
        env: An environment of the config's env (only its spaces are read).

    Example:
        >>> from ray.rllib.algorithms.dqn import DQNConfig
        >>> from course_utils.envs import ENV_ID, dict_observation_space
        >>> config = configure_model(DQNConfig().environment(ENV_ID), dict_observation_space())
        >>> env = gym.make(ENV_ID)
        >>> type(build_module_from_config(config, env).encoder).__name__
        'DictEncoder'
        >>> env.close()
    """
    return config.get_rl_module_spec(spaces=rl_module_spaces(config, env)).build()


# --- Inspecting a built DQN module: its stages and their sizes ------------------------------

ACTIVATION_NAMES = {
    nn.ReLU: "ReLU",
    nn.Tanh: "Tanh",
    nn.SiLU: "SiLU",
    nn.Sigmoid: "Sigmoid",
    nn.ELU: "ELU",
    nn.LeakyReLU: "LeakyReLU",
}
"""Activation layers, named on the line of the layer they follow."""


@dataclasses.dataclass(frozen=True)
class Stage:
    """One stage of a network, e.g. one key's branch; a diagram draws it as one box.

    Attributes:
        name: The stage's title, e.g. ``"cart branch"``.
        layers: One line per layer, e.g. ``("Linear 2→32, ReLU",)``.
        params: Trainable parameters of the stage.
        kind: ``"input"``, ``"branch"``, ``"concat"``, ``"encoder"``, ``"trunk"``,
            ``"head"`` or ``"output"``.
    """

    name: str
    layers: tuple[str, ...]
    params: int
    kind: str


@dataclasses.dataclass(frozen=True)
class NetworkDescription:
    """The stages of a DQN RLModule, in the order data flows through them.

    Attributes:
        inputs: One stage per observation key (or one for a flat observation).
        branches: One stage per key for a dict encoder, in the inputs' order; empty for a
            flat encoder.
        concat: The concatenation of the branch outputs; None for a flat encoder.
        encoder: The trunk after the concatenation, or the whole MLP of a flat encoder.
        heads: The advantage and value heads (dueling) or the single Q head.
        output: How the heads combine into Q-values.
    """

    inputs: tuple[Stage, ...]
    branches: tuple[Stage, ...]
    concat: Stage | None
    encoder: Stage
    heads: tuple[Stage, ...]
    output: Stage

    @property
    def stages(self) -> tuple[Stage, ...]:
        """All stages, inputs first, output last."""
        middle = (*self.branches, self.concat) if self.concat is not None else ()
        return (*self.inputs, *middle, self.encoder, *self.heads, self.output)

    @property
    def total_params(self) -> int:
        """Trainable parameters of the online network (target networks not counted)."""
        return sum(stage.params for stage in self.stages)


def count_params(module: nn.Module) -> int:
    """Number of trainable parameters of ``module``.

    Example:
        >>> count_params(nn.Linear(2, 32))  # 2 * 32 weights + 32 biases
        96
    """
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def layer_lines(module: nn.Module) -> tuple[str, ...]:
    """One line per weight layer of ``module``, with the activation that follows it.

    Example:
        >>> layer_lines(nn.Sequential(nn.Linear(2, 32), nn.ReLU(), nn.Linear(32, 8)))
        ('Linear 2→32, ReLU', 'Linear 32→8')
    """
    lines: list[str] = []
    for layer in module.modules():
        if next(layer.children(), None) is not None:
            continue  # containers: their leaves are listed
        if isinstance(layer, nn.Linear):
            lines.append(f"Linear {layer.in_features}→{layer.out_features}")
        elif isinstance(layer, nn.Conv2d):
            kernel = "x".join(str(k) for k in layer.kernel_size)
            lines.append(
                f"Conv {kernel} /{layer.stride[0]} {layer.in_channels}→{layer.out_channels}"
            )
        elif type(layer) in ACTIVATION_NAMES and lines:
            lines[-1] += f", {ACTIVATION_NAMES[type(layer)]}"
        elif isinstance(layer, nn.Flatten):
            lines.append("Flatten")
        elif (
            isinstance(layer, nn.Identity | nn.Dropout)
            or type(layer) in ACTIVATION_NAMES
            or type(layer).__module__ == "torch.nn.modules.padding"  # RLlib's "same" padding
        ):
            continue
        else:
            lines.append(type(layer).__name__)
    return tuple(lines)


def _shape_text(shape: Sequence[int]) -> str:
    if len(shape) == 1:
        return f"{shape[0]} numbers"
    return "×".join(str(d) for d in shape)


def _stage(name: str, module: nn.Module, kind: str) -> Stage:
    return Stage(name, layer_lines(module) or ("(none)",), count_params(module), kind)


def describe_network(rl_module: DefaultDQNRLModule) -> NetworkDescription:
    """Lists the stages of a DQN RLModule, e.g. ``algo.get_module()``.

    Notebook 03 prints them with their parameter counts, and its checkers compare two
    modules by them; :func:`~course_utils.diagram.draw_network_diagram` draws them.

    Args:
        rl_module: RLlib's DQN module (``DefaultDQNTorchRLModule``), with the course's
            :class:`DictEncoder` (built by :class:`DictDQNCatalog`) or with RLlib's own
            encoder of a flat observation.

    Raises:
        TypeError: If ``rl_module`` is not a DQN RLModule.
    """
    if not isinstance(rl_module, DefaultDQNRLModule):
        raise TypeError(
            "describe_network expects a DQN RLModule (RLlib's DefaultDQNTorchRLModule, e.g. "
            f"algo.get_module() of a DQN algorithm), got {type(rl_module).__name__}."
        )
    encoder = rl_module.encoder
    if isinstance(encoder, DictEncoder):
        space = rl_module.observation_space  # a Dict: the encoder was built from it
        inputs = tuple(
            Stage(f'obs["{key}"]', (_shape_text(space[key].shape),), 0, "input")
            for key in encoder.branches
        )
        branches = tuple(
            _stage(f"{key} branch", branch, "branch") for key, branch in encoder.branches.items()
        )
        concat = Stage("concat", (f"{encoder.config.concat_dim} features",), 0, "concat")
        encoder_stage = _stage("trunk", encoder.trunk, "trunk")
    else:
        shape = rl_module.observation_space.shape
        inputs = (Stage("obs (flat)", (_shape_text(shape),), 0, "input"),)
        branches = ()
        concat = None
        encoder_stage = _stage("MLP encoder", encoder, "encoder")

    if rl_module.uses_dueling:
        heads = (
            _stage("A head (advantages)", rl_module.af, "head"),
            _stage("V head (state value)", rl_module.vf, "head"),
        )
        combine = "Q = V + A − mean(A)"
    else:
        heads = (_stage("Q head", rl_module.af, "head"),)
        combine = "Q = head output"
    output = Stage("Q-values", (combine, f"{rl_module.action_space.n} actions"), 0, "output")
    return NetworkDescription(inputs, branches, concat, encoder_stage, heads, output)
