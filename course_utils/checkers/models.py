"""Checkers of notebook 03 (the custom model): a branch, an encoder, a catalog, a config.

- :func:`check_branch_config`: Exercise 3.1, the RLlib encoder config of one key's branch.
- :func:`check_dict_encoder`: Exercise 3.2, a per-key PyTorch encoder, run on a dict batch.
- :func:`check_catalog`: Exercise 3.3, a ``DQNCatalog`` subclass whose ``_get_encoder_config``
  returns the dict encoder's config; RLlib builds DQN's module from it.
- :func:`check_dqn_config`: Exercise 3.4, a ``DQNConfig`` wired to that catalog with
  ``config.rl_module(...)``; the module is built from it as RLlib builds it and run.
"""

from __future__ import annotations

import contextlib
import dataclasses
import difflib
import inspect
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import gymnasium as gym
import torch
from gymnasium import spaces
from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.algorithms.dqn import DQNConfig
from ray.rllib.algorithms.dqn.default_dqn_rl_module import QF_PREDS
from ray.rllib.algorithms.dqn.dqn_catalog import DQNCatalog
from ray.rllib.algorithms.dqn.torch.default_dqn_torch_rl_module import DefaultDQNTorchRLModule
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns
from ray.rllib.core.models.base import ENCODER_OUT
from ray.rllib.core.models.catalog import Catalog
from ray.rllib.core.models.configs import MLPEncoderConfig, ModelConfig
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.core.rl_module.rl_module import RLModule, RLModuleSpec
from torch import nn
from torch.overrides import TorchFunctionMode
from torch.utils import _pytree

from course_utils.checkers.base import ExerciseError, checked, describe, require
from course_utils.models import (
    DICT_ENCODER_KEYS,
    DictDQNCatalog,
    DictEncoderConfig,
    Stage,
    branch_config,
    build_module_from_config,
    configure_model,
    count_params,
    describe_network,
    dict_encoder_config,
    rl_module_spaces,
)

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


# --- Exercise 3.3: the catalog override -------------------------------------------------------

PROBE_MODEL_CONFIG = {"branch_hiddens": [8], "trunk_hiddens": [24], "head_fcnet_hiddens": []}
"""The widths a catalog is tried with: unlike the course's, so a catalog that ignores the model
config RLlib hands it shows up."""

BATCH_SIZE = 8
"""Dict observations in the batch a checked module is run on."""


def _probe_model_config() -> dict[str, Any]:
    # DQN's module reads its own keys (dueling, epsilon, num_atoms, ...) from the model config.
    return DQNConfig().model_config | PROBE_MODEL_CONFIG


def _q_values(module: RLModule, observations: Mapping[str, torch.Tensor]) -> torch.Tensor:
    with torch.no_grad():
        return module.compute_q_values({Columns.OBS: observations})[QF_PREDS]


def _first_difference(module: RLModule, expected: RLModule) -> tuple[Stage | None, Stage | None]:
    """The first stage (in data-flow order) whose layers differ: (the module's, the expected)."""
    got = {stage.name: stage for stage in describe_network(module).stages}
    want = {stage.name: stage for stage in describe_network(expected).stages}
    for name in dict.fromkeys([*want, *got]):
        mine, theirs = got.get(name), want.get(name)
        if mine is None or theirs is None or mine.layers != theirs.layers:
            return mine, theirs
    return None, None


def _difference_text(mine: Stage | None, expected: Stage | None, asked_by: str) -> str:
    """E.g. "the module's trunk is Linear 64→64, ReLU, the settings ask for Linear 64→256"."""
    name = (expected or mine).name
    has = ", ".join(mine.layers) if mine else "missing"
    wants = ", ".join(expected.layers) if expected else "none"
    return f"the module's {name} is {has}, {asked_by} {wants}"


def _require_dict_catalog(
    catalog_class: Any, observation_space: spaces.Dict, action_space: gym.Space
) -> RLModule:
    """Checks a catalog class as RLlib uses it; returns the DQN module RLlib builds from it.

    The catalog is tried with :data:`PROBE_MODEL_CONFIG`, and its module must match the one
    the course's :class:`DictDQNCatalog` builds with the same model config.
    """
    require(
        not isinstance(catalog_class, Catalog),
        f"This is a catalog object ({type(catalog_class).__name__}(...)); RLlib takes the class "
        "and creates one catalog per module itself, with that module's spaces and model "
        f"config. Hint: pass {type(catalog_class).__name__}, without parentheses.",
    )
    require(
        isinstance(catalog_class, type),
        f"Expected a catalog class, got {describe(catalog_class)}. Hint: "
        "class MyDictCatalog(DQNCatalog): ..., then pass MyDictCatalog.",
    )
    name = catalog_class.__name__
    require(
        issubclass(catalog_class, Catalog),
        f"{name} is not an RLlib catalog (not a subclass of Catalog). Hint: "
        f"class {name}(DQNCatalog): ...",
    )
    require(
        issubclass(catalog_class, DQNCatalog),
        f"{name} subclasses {catalog_class.__bases__[0].__name__}, not DQNCatalog: DQN's "
        "module also asks its catalog for the Q heads (build_af_head, build_vf_head), which "
        f"only DQNCatalog has. Hint: class {name}(DQNCatalog): ...",
    )
    method = inspect.getattr_static(catalog_class, "_get_encoder_config")
    require(
        method is not inspect.getattr_static(Catalog, "_get_encoder_config"),
        f"{name} does not override _get_encoder_config, so RLlib's Catalog picks the encoder "
        'and raises "ValueError: No default encoder config for obs space=Dict(...)" (it has '
        "encoders for a 1-D and a 3-D Box only). The catalog calls it first, in its "
        "constructor, so overriding another method such as build_encoder does not get past "
        "it. Hint: define _get_encoder_config, that exact name, in your class.",
    )
    require(
        isinstance(method, classmethod),
        f"{name}._get_encoder_config is a "
        f"{'staticmethod' if isinstance(method, staticmethod) else 'plain method'}; RLlib "
        "declares it a classmethod and also calls it on the class "
        "(Catalog.get_tokenizer_config calls cls._get_encoder_config(...)), where that fails. "
        "Hint: put @classmethod above @override(Catalog) and take cls as the first parameter.",
    )

    model_config = _probe_model_config()
    # What Catalog.__init__ passes: the model config over DefaultModelConfig's defaults.
    catalog_view = dataclasses.asdict(DefaultModelConfig()) | model_config
    arguments = {
        "observation_space": observation_space,
        "model_config_dict": catalog_view,
        "action_space": action_space,
    }
    try:
        inspect.signature(catalog_class._get_encoder_config).bind(**arguments)
    except TypeError as error:
        raise ExerciseError(
            "RLlib calls _get_encoder_config(observation_space=..., model_config_dict=..., "
            f"action_space=...) by keyword, and your signature does not take that ({error}). "
            "Hint: def _get_encoder_config(cls, observation_space, model_config_dict, "
            "action_space=None)."
        ) from error
    try:
        encoder_config = catalog_class._get_encoder_config(**arguments)
    except Exception as error:  # the learner's code: report whatever it raises
        raise ExerciseError(
            f"{name}._get_encoder_config raised {type(error).__name__}: {error}"
        ) from error
    require(
        not isinstance(encoder_config, nn.Module),
        f"_get_encoder_config returns a built network ({type(encoder_config).__name__}); it "
        "must return a config: the catalog reads its output_dims to size the heads, and the "
        "module calls catalog.build_encoder(framework), which builds it. Hint: return "
        "dict_encoder_config(observation_space, model_config_dict), without .build().",
    )
    require(
        isinstance(encoder_config, ModelConfig),
        f"_get_encoder_config returned {describe(encoder_config)}"
        f"{' (is the return statement missing?)' if encoder_config is None else ''}; it must "
        "return an encoder config. Hint: return dict_encoder_config(observation_space, "
        "model_config_dict).",
    )
    require(
        isinstance(encoder_config, DictEncoderConfig),
        f"_get_encoder_config returns a {type(encoder_config).__name__}, an encoder of one "
        "array; the dict needs one branch per key. Hint: a DictEncoderConfig, e.g. "
        "dict_encoder_config(observation_space, model_config_dict).",
    )
    expected_config = dict_encoder_config(observation_space, catalog_view)
    require(
        tuple(encoder_config.output_dims) == tuple(expected_config.output_dims),
        f"With model_config_dict {PROBE_MODEL_CONFIG} your encoder config outputs "
        f"{tuple(encoder_config.output_dims)} features, the model config asks for "
        f"{tuple(expected_config.output_dims)}: the catalog does not read the model config "
        "RLlib passes in. Hint: build the config from model_config_dict, e.g. "
        "dict_encoder_config(observation_space, model_config_dict).",
    )

    def build(catalog: type) -> RLModule:
        return RLModuleSpec(
            module_class=DefaultDQNTorchRLModule,
            catalog_class=catalog,
            observation_space=observation_space,
            action_space=action_space,
            model_config=model_config,
        ).build()

    observations = _dict_batch(observation_space, BATCH_SIZE, seed=0)
    try:
        module = build(catalog_class)
        q_values = _q_values(module, observations)
    except Exception as error:  # the learner's catalog: report whatever it raises
        raise ExerciseError(
            f"RLlib could not build DQN's module from {name} or run it on a batch of dict "
            f"observations: {type(error).__name__}: {error}"
        ) from error
    mine, expected = _first_difference(module, build(DictDQNCatalog))
    if mine is not None or expected is not None:
        raise ExerciseError(
            f"With model_config {PROBE_MODEL_CONFIG}, "
            f"{_difference_text(mine, expected, 'the model config asks for')}. Hint: pass "
            "model_config_dict on to dict_encoder_config unchanged."
        )
    shape = (BATCH_SIZE, int(action_space.n))
    require(
        tuple(q_values.shape) == shape,
        f"The module's Q-values for {BATCH_SIZE} observations have shape "
        f"{tuple(q_values.shape)}, expected {shape}.",
    )
    return module


def check_catalog(
    answer: type | None,
    *,
    exercise: str,
    observation_space: spaces.Dict,
    action_space: gym.Space,
) -> type:
    """Exercise 3.3: a ``DQNCatalog`` subclass whose ``_get_encoder_config`` gives the dict encoder.

    Checks the class as RLlib uses it: a class (not an instance) derived from ``DQNCatalog``,
    ``_get_encoder_config`` overridden as a classmethod with RLlib's signature, returning a
    :class:`~course_utils.models.DictEncoderConfig` (a config, not a network) built from the
    model config it is given. Then RLlib builds DQN's module from it (widths of
    :data:`PROBE_MODEL_CONFIG`, compared with :class:`~course_utils.models.DictDQNCatalog`'s)
    and runs it on a batch of dict observations.

    Args:
        answer: The learner's catalog class, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 3.3"``.
        observation_space: The env's ``Dict`` observation space.
        action_space: The env's ``Discrete`` action space.

    Returns:
        The answer if right, else :class:`~course_utils.models.DictDQNCatalog`.
    """

    def check(catalog_class: Any) -> str:
        module = _require_dict_catalog(catalog_class, observation_space, action_space)
        return (
            f"RLlib builds DQN's module from {catalog_class.__name__}: a "
            f"{type(module.encoder).__name__} with the branches {list(module.encoder.branches)} "
            f"and DQN's Q heads, sized from the model config; Q-values of shape "
            f"({BATCH_SIZE}, {int(action_space.n)}) for a batch of {BATCH_SIZE} dict "
            "observations."
        )

    return checked(exercise, answer, check, lambda: DictDQNCatalog)


# --- Exercise 3.4: the config.rl_module(...) hookup ----------------------------------------------

STAGE_KEYS = {
    "branch": ("branch_hiddens", "branch_activation", "branch_hiddens"),
    "trunk": ("trunk_hiddens", "trunk_activation", "trunk_hiddens"),
    "head": ("head_fcnet_hiddens", "head_fcnet_activation", "head_hiddens"),
}
"""For each kind of stage: its model-config width key and activation key, and the
``DQNSettings`` field its widths come from (named in the hints)."""


@contextlib.contextmanager
def _env(env_id: str) -> Iterator[gym.Env]:
    env = gym.make(env_id)
    try:
        yield env
    finally:
        env.close()


def _stage_advice(
    kind: str, mine: Stage | None, expected: Stage | None, model_config: Mapping[str, Any]
) -> str:
    """What the model config says about the key behind a stage's difference, and the fix."""
    width_key, activation_key, _ = STAGE_KEYS[kind]

    def widths(stage: Stage | None) -> list[str] | None:
        return [line.split(",")[0] for line in stage.layers] if stage else None

    key = width_key if widths(mine) != widths(expected) else activation_key
    said = (
        f"model_config[{key!r}] is {model_config[key]!r}"
        if key in model_config
        else f"model_config has no {key!r}, so its default applies"
    )
    fix = (
        _stage_hint(kind)
        if key == width_key
        else f"{key!r}: 'relu', the course's activation, or leave the key out"
    )
    return f" ({said}). Hint: {fix}."


def _stage_hint(kind: str) -> str:
    key, _, field = STAGE_KEYS[kind]
    return f"{key!r}: list(settings.{field})"


def check_dqn_config(
    answer: AlgorithmConfig | None,
    *,
    exercise: str,
    env_id: str,
    branch_hiddens: Sequence[int],
    trunk_hiddens: Sequence[int],
    head_hiddens: Sequence[int],
) -> DQNConfig:
    """Exercise 3.4: a ``DQNConfig`` whose ``rl_module(...)`` names the dict catalog and widths.

    Builds the module from the config as RLlib does (the env-to-module pipeline gives the
    spaces, then ``config.get_rl_module_spec(spaces=...).build()``, see
    :func:`~course_utils.models.build_module_from_config`), runs it on a batch of dict
    observations, and compares it stage by stage with the module of the course's
    :func:`~course_utils.models.configure_model`. The hints name the usual slips: no
    environment, no ``catalog_class`` (RLlib's ``DQNCatalog`` then raises for the ``Dict``),
    a catalog that does not override ``_get_encoder_config`` or not as a classmethod, a
    misspelled or missing model-config key (RLlib ignores unknown keys silently),
    ``fcnet_hiddens`` (the flat MLP's key), the ``FlattenObservations`` connector left on, and
    dueling switched off.

    Args:
        answer: The learner's config, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 3.4"``.
        env_id: The environment the config must name, e.g. ``"CartPoleWithDict-v1"``.
        branch_hiddens: Widths of each key's branch the settings ask for.
        trunk_hiddens: Widths of the trunk.
        head_hiddens: Hidden widths of DQN's Q heads.

    Returns:
        The answer if right, else ``configure_model(DQNConfig().environment(env_id), ...)``
        with these widths.
    """

    def reference() -> DQNConfig:
        with _env(env_id) as env:
            observation_space = env.observation_space
        return configure_model(
            DQNConfig().environment(env_id),
            observation_space,
            branch_hiddens=branch_hiddens,
            trunk_hiddens=trunk_hiddens,
            head_hiddens=head_hiddens,
        )

    def check(config: Any) -> str:
        if isinstance(config, Mapping):
            raise ExerciseError(
                f"Expected a DQNConfig, got {describe(config)}: a config dict like the old "
                "API stack's config[\"model\"] = {...}. On RLlib's new API stack the config is "
                "an object with methods. Hint: DQNConfig().environment(...).rl_module(...)."
            )
        require(
            isinstance(config, AlgorithmConfig),
            f"Expected a DQNConfig, got {describe(config)}. Hint: "
            "DQNConfig().environment(...).rl_module(...).",
        )
        require(
            isinstance(config, DQNConfig),
            f"This is a {type(config).__name__}; the dict catalog is a DQNCatalog, for DQN's "
            "module. Hint: start from DQNConfig().",
        )
        require(
            config.env == env_id,
            (
                f"The config's environment is {config.env!r}, expected {env_id!r}."
                if config.env
                else "The config names no environment, so RLlib knows no observation space "
                "to build the module for."
            )
            + f" Hint: .environment({env_id!r}).",
        )
        spec = config.rl_module_spec  # the user's spec merged into DQN's default one
        require(
            not (isinstance(spec.module_class, type) and issubclass(spec.module_class, Catalog)),
            f"module_class={spec.module_class.__name__} is a catalog; the catalog goes in "
            "catalog_class, and the module class stays DQN's default. Hint: "
            f"RLModuleSpec(catalog_class={spec.module_class.__name__}).",
        )
        require(
            spec.catalog_class is not None,
            "The RLModule spec names no catalog_class, so DQN's module uses RLlib's "
            'DQNCatalog, which raises "ValueError: No default encoder config for obs '
            'space=Dict(...)". Hint: .rl_module(rl_module_spec=RLModuleSpec('
            "catalog_class=MyDictCatalog), model_config={...}).",
        )
        with _env(env_id) as env:
            observation_space, action_space = env.observation_space, env.action_space
            try:
                module_spaces = rl_module_spaces(config, env)
            except Exception as error:  # the learner's connector: report whatever it raises
                raise ExerciseError(
                    "Building the config's env-to-module connector pipeline raised "
                    f"{type(error).__name__}: {error}"
                ) from error
        _require_dict_catalog(spec.catalog_class, observation_space, action_space)

        model_config = config.get_rl_module_spec(spaces=module_spaces).model_config
        require(
            "fcnet_hiddens" not in model_config,
            "model_config sets 'fcnet_hiddens', the widths of RLlib's default MLP encoder of "
            "a flat observation; the dict encoder does not read it (and DefaultModelConfig "
            "has no fields for the dict encoder). Hint: a plain dict with "
            f"{_stage_hint('branch')}, {_stage_hint('trunk')}, {_stage_hint('head')}.",
        )
        known = (
            {field.name for field in dataclasses.fields(DefaultModelConfig)}
            | set(DQNConfig().model_config)
            | set(DICT_ENCODER_KEYS)
        )
        unknown = sorted(set(model_config) - known)
        if unknown:
            suggestions = difflib.get_close_matches(
                unknown[0], [*DICT_ENCODER_KEYS, "head_fcnet_hiddens", "head_fcnet_activation"]
            )
            raise ExerciseError(
                f"model_config has the key {unknown[0]!r}, which nothing reads: the catalog "
                "merges the model config with DefaultModelConfig's keys, the dict encoder reads "
                f"{', '.join(DICT_ENCODER_KEYS)}, and an unknown key is ignored without a word."
                + (f" Hint: did you mean {suggestions[0]!r}?" if suggestions else "")
            )
        module_space = module_spaces[DEFAULT_MODULE_ID][0]
        require(
            isinstance(module_space, spaces.Dict),
            f"The env-to-module pipeline hands the module {module_space}, not the env's Dict: "
            "a connector that flattens observations (FlattenObservations) is on, so the dict "
            "encoder would get one vector. Hint: .env_runners(env_to_module_connector=None), "
            "or leave the connector out.",
        )

        observations = _dict_batch(observation_space, BATCH_SIZE, seed=0)
        try:
            with _env(env_id) as env:
                module = build_module_from_config(config, env)
            q_values = _q_values(module, observations)
        except Exception as error:  # the learner's config: report whatever it raises
            raise ExerciseError(
                "Building the module from the config or running it on a batch of dict "
                f"observations raised {type(error).__name__}: {error}"
            ) from error
        with _env(env_id) as env:
            expected_module = build_module_from_config(reference(), env)
        require(
            module.uses_dueling,
            "The module has no value head: dueling is off, and the course uses DQN's dueling "
            "heads (DQNConfig's default too). Hint: .training(dueling=True), or leave dueling "
            "out.",
        )
        mine, expected = _first_difference(module, expected_module)
        if mine is not None or expected is not None:
            kind = (expected or mine).kind
            detail = (
                _stage_advice(kind, mine, expected, model_config) if kind in STAGE_KEYS else "."
            )
            text = _difference_text(mine, expected, "the settings ask for")
            raise ExerciseError(f"{text[0].upper()}{text[1:]}{detail}")
        shape = (BATCH_SIZE, int(action_space.n))
        require(
            tuple(q_values.shape) == shape,
            f"The module's Q-values for {BATCH_SIZE} observations have shape "
            f"{tuple(q_values.shape)}, expected {shape}.",
        )
        return (
            f"RLlib builds DQN's module from it: the dict {list(module.encoder.branches)} "
            f"in, Q-values of shape {shape} out for {BATCH_SIZE} observations, "
            f"{count_params(module):,} parameters, as the settings ask."
        )

    return checked(exercise, answer, check, reference)
