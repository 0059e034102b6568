"""Checkers of notebook 03 (the custom model), Exercises 3.1-3.4.

:func:`check_branch_config` (one key's RLlib encoder config), :func:`check_dict_encoder` (a
per-key PyTorch encoder), :func:`check_catalog` (a ``DQNCatalog`` subclass overriding
``_get_encoder_config``) and :func:`check_model_config` (a ``DQNConfig`` wired to it). The
encoder hook's name and hints (:data:`ENCODER_HOOK`, :data:`HOOK_SIGNATURE`,
:data:`NO_DICT_ENCODER`) serve the catalog checkers of notebooks 07 and 08 too.
"""

from __future__ import annotations

import dataclasses
import difflib
import inspect
from collections.abc import Mapping, Sequence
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
from ray.rllib.core.models.catalog import Catalog
from ray.rllib.core.models.configs import MLPEncoderConfig, ModelConfig
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.core.rl_module.rl_module import RLModule, RLModuleSpec
from torch import nn
from torch.overrides import TorchFunctionMode
from torch.utils import _pytree

from course_utils.checkers.base import (
    Base,
    ExerciseError,
    checked,
    describe,
    require,
    require_class,
    require_hook,
    run_learner,
    stage_difference,
    stage_difference_text,
)
from course_utils.diagram import Stage, count_params
from course_utils.envs import observation_space as env_observation_space
from course_utils.models import (
    DICT_ENCODER_KEYS,
    DictDQNCatalog,
    DictEncoderConfig,
    branch_config,
    build_module_from_config,
    configure_model,
    dict_encoder_config,
    module_of_config,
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
    features, and its last layer is non-linear (a linear one would merge with the trunk's
    first layer into one linear map). Falls back to :func:`~course_utils.models.branch_config`.
    """
    shape = tuple(observation_space[key].shape)

    def check(config: Any) -> str:
        require(
            not isinstance(config, nn.Module),
            f"This is a built network ({type(config).__name__}), not a config: the catalog "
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
            f"input_dims={shape}, i.e. space.shape.",
        )
        require(
            tuple(dims) != (gym.spaces.flatdim(observation_space),),
            f"input_dims={tuple(dims)} is the size of the whole flattened observation; a "
            f"branch sees only its own key. Hint: input_dims={shape}.",
        )
        require(
            tuple(dims) == shape,
            f"input_dims={tuple(dims)}, but obs[{key!r}] has shape {shape}. Hint: space.shape.",
        )
        require(
            tuple(config.output_dims) == (width,),
            f"The branch outputs {tuple(config.output_dims)} features, the exercise asks for "
            f"({width},). Hint: output_layer_dim={width}.",
        )
        has_output_layer = config.output_layer_dim is not None
        last = (
            config.output_layer_activation if has_output_layer else config.hidden_layer_activation
        )
        require(
            last not in (None, "linear"),
            "The branch's last layer is linear, so it and the trunk's first layer collapse "
            "into one linear map. Hint: output_layer_activation='relu'.",
        )
        branch = run_learner(config.build, framework="torch", failure="Building it raised {error}")
        parameters = count_params(branch)
        return f"obs[{key!r}] ({shape[0]} numbers) -> {width} features, {parameters} parameters."

    def reference() -> ModelConfig:
        return branch_config(key, observation_space[key], {"branch_hiddens": [width]})

    return checked(exercise, answer, check, reference)


# --- Exercise 3.2: a per-key encoder in plain PyTorch ---------------------------------------


class ReferencePerKeyEncoder(nn.Module):
    """The reference answer of Exercise 3.2: one MLP per key, concatenation, a trunk layer."""

    def __init__(self, observation_space: spaces.Dict, latent_dim: int = 16, branch_dim: int = 8):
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


_PASS_THROUGH = {
    *("reshape", "view", "flatten", "squeeze", "unsqueeze", "expand", "__getitem__"),  # shape
    *("float", "double", "to", "type"),  # dtype
    *("clone", "contiguous", "detach"),  # copies
}
"""Torch ops whose result still counts as its key's raw input (they reshape, retype or copy)."""


class _RawInputTracker(TorchFunctionMode):
    """Records the first torch op that receives the raw inputs of two or more keys."""

    def __init__(self, raw: Mapping[str, torch.Tensor]) -> None:
        super().__init__()
        self.owner: dict[int, str] = {id(tensor): key for key, tensor in raw.items()}
        self.keep_alive: list[torch.Tensor] = list(raw.values())  # so their ids are not reused
        self.mixed: tuple[str, list[str]] | None = None

    def _key_of(self, value: Any) -> str | None:
        if not isinstance(value, torch.Tensor):
            return None
        key = self.owner.get(id(value))
        if key is None and value._base is not None:  # a view of a raw input
            key = self.owner.get(id(value._base))
        return key

    def __torch_function__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        keys = {self._key_of(leaf) for leaf in _pytree.tree_leaves((args, kwargs))} - {None}
        name = getattr(func, "__name__", str(func))
        if len(keys) > 1 and self.mixed is None:
            self.mixed = (name, sorted(keys))
        result = func(*args, **kwargs)
        if len(keys) == 1 and name in _PASS_THROUGH and isinstance(result, torch.Tensor):
            self.owner[id(result)] = next(iter(keys))
            self.keep_alive.append(result)
        return result


def _dict_batch(observation_space: spaces.Dict, batch: int, seed: int) -> dict[str, torch.Tensor]:
    """A batch of random observations of a ``Dict`` of 1-D Boxes, key by key."""
    generator = torch.Generator().manual_seed(seed)
    return {
        key: torch.randn(batch, *space.shape, generator=generator) * 0.5
        for key, space in observation_space.spaces.items()
    }


def _encode(encoder: nn.Module, observations: dict[str, torch.Tensor]) -> torch.Tensor:
    """Runs the learner's encoder on a dict batch; it must return one tensor."""
    out = run_learner(
        encoder,
        observations,
        failure="Calling the encoder on a dict batch raised {error}. Hint: forward(self, obs) "
        f"receives a dict {{key: Tensor[batch, ...]}} with the keys {list(observations)}.",
    )
    require(
        isinstance(out, torch.Tensor),
        f"The encoder returned {describe(out)}; it should return one tensor of shape "
        "(batch, latent_dim).",
    )
    return out


def _require_rows(encoder: nn.Module, space: spaces.Dict, latent_dim: int) -> None:
    """One row of ``latent_dim`` features per observation, each from its own observation."""
    for batch in (16, 1):
        out = _encode(encoder, _dict_batch(space, batch, seed=batch))
        require(
            out.shape[0] != batch * len(space.spaces),
            f"On a batch of {batch} the output has shape {tuple(out.shape)}: the features "
            "were concatenated along the batch axis. Hint: torch.cat(features, dim=-1).",
        )
        require(
            tuple(out.shape) == (batch, latent_dim),
            f"On a batch of {batch} the output has shape {tuple(out.shape)}, expected "
            f"({batch}, {latent_dim}).",
        )
    observations = _dict_batch(space, 16, seed=0)
    changed = {key: value.clone() for key, value in observations.items()}
    for value in changed.values():
        value[0] += 1.0
    with torch.no_grad():
        difference = (_encode(encoder, observations) - _encode(encoder, changed)).abs()
    require(
        bool((difference[1:] < 1e-6).all()),
        "Changing the first observation changed other rows' output: the encoder mixes the "
        "rows of a batch. Hint: concatenate along dim=-1, the batch axis first.",
    )


def _require_keys_apart(encoder: nn.Module, space: spaces.Dict) -> None:
    """No op joins two keys' raw inputs (no flattening first), and every key is read."""
    inputs = {key: x.requires_grad_(True) for key, x in _dict_batch(space, 16, seed=0).items()}
    tracker = _RawInputTracker(inputs)
    with tracker:
        out = _encode(encoder, inputs)
    if tracker.mixed is not None:
        op, keys = tracker.mixed
        raise ExerciseError(
            f"The raw inputs of {keys} meet in one op ({op}) before any layer has encoded "
            "them: that is flattening first. Hint: pass each key through its own branch, then "
            "concatenate the branch outputs."
        )
    out.sum().backward()
    ignored = [key for key, x in inputs.items() if x.grad is None or not x.grad.abs().sum()]
    require(
        not ignored,
        f"The output does not depend on obs{ignored} (zero gradient). Hint: every key through "
        "its own branch, all keys of the observation.",
    )


def check_dict_encoder(
    answer: nn.Module | None, *, exercise: str, observation_space: spaces.Dict, latent_dim: int
) -> nn.Module:
    """Exercise 3.2: a PyTorch module (an instance) that encodes a dict observation key by key.

    Run on dict batches: one tensor ``(batch, latent_dim)`` out, each row from its own
    observation, every key read (non-zero gradient), and no torch op receiving two keys' raw
    inputs (the concatenation joins *encoded* features). Returned in eval mode.
    """

    def check(encoder: Any) -> str:
        require(
            isinstance(encoder, nn.Module),
            f"Expected an instance of your nn.Module subclass, got {describe(encoder)}. "
            "Hint: my_encoder = PerKeyEncoder(...), an instance, not the class.",
        )
        require(
            count_params(encoder) > 0,
            "The module has no trainable parameters. Hint: create the layers in __init__ as "
            "attributes (an nn.ModuleDict of branches), not in forward or a plain dict/list.",
        )
        encoder.eval()
        _require_rows(encoder, observation_space, latent_dim)
        _require_keys_apart(encoder, observation_space)
        return (
            f"{len(observation_space.spaces)} keys encoded separately, joined into "
            f"{latent_dim} features; {count_params(encoder)} parameters."
        )

    def reference() -> ReferencePerKeyEncoder:
        return ReferencePerKeyEncoder(observation_space, latent_dim=latent_dim)

    return checked(exercise, answer, check, reference).eval()


# --- Exercise 3.3: the catalog override -------------------------------------------------------

ENCODER_HOOK = "_get_encoder_config"
"""The catalog classmethod RLlib asks for the encoder's config (notebooks 03, 07 and 08)."""

HOOK_SIGNATURE = f"{ENCODER_HOOK}(cls, observation_space, model_config_dict, action_space=None)"
"""Its signature, as the hints quote it."""

NO_DICT_ENCODER = (
    "RLlib's Catalog picks the encoder and raises \"ValueError: No default encoder config for "
    'obs space=Dict(...)" (it has encoders for a 1-D and a 3-D Box only)'
)
"""What happens to a ``Dict`` observation when the catalog does not override the hook."""

PROBE_MODEL_CONFIG = {"branch_hiddens": [8], "trunk_hiddens": [24], "head_fcnet_hiddens": []}
"""The widths a catalog is tried with: unlike the course's, so a catalog that ignores the model
config RLlib hands it shows up."""

BATCH_SIZE = 8
"""Dict observations in the batch a checked module is run on."""


def _q_values(module: RLModule, observations: Mapping[str, torch.Tensor]) -> torch.Tensor:
    with torch.no_grad():
        return module.compute_q_values({Columns.OBS: observations})[QF_PREDS]


def _encoder_config(catalog_class: type, arguments: Mapping[str, Any]) -> DictEncoderConfig:
    """The hook called as RLlib calls it, by keyword; it must return a DictEncoderConfig."""
    try:
        inspect.signature(catalog_class._get_encoder_config).bind(**arguments)
    except TypeError as error:
        raise ExerciseError(
            f"RLlib calls {ENCODER_HOOK}(observation_space=..., model_config_dict=..., "
            f"action_space=...) by keyword, and your signature does not take that ({error}). "
            f"Hint: def {HOOK_SIGNATURE}."
        ) from error
    config = run_learner(
        catalog_class._get_encoder_config,
        **arguments,
        failure=f"{catalog_class.__name__}.{ENCODER_HOOK} raised {{error}}",
    )
    fix = "Hint: return dict_encoder_config(observation_space, model_config_dict)"
    require(
        not isinstance(config, nn.Module),
        f"{ENCODER_HOOK} returns a built network ({type(config).__name__}); the catalog reads "
        f"a config's output_dims to size the heads, and builds it itself. {fix}, without "
        ".build().",
    )
    missing_return = " (is the return statement missing?)" if config is None else ""
    require(
        isinstance(config, ModelConfig),
        f"{ENCODER_HOOK} returned {describe(config)}{missing_return}. {fix}.",
    )
    require(
        isinstance(config, DictEncoderConfig),
        f"{ENCODER_HOOK} returns a {type(config).__name__}, an encoder of one array; the dict "
        f"needs one branch per key. {fix}.",
    )
    return config


def _require_dict_catalog(
    catalog_class: Any, observation_space: spaces.Dict, action_space: gym.Space
) -> tuple[RLModule, torch.Tensor]:
    """Checks a catalog class as RLlib uses it, with :data:`PROBE_MODEL_CONFIG`.

    Returns DQN's module RLlib builds from it (equal, stage by stage, to
    :class:`DictDQNCatalog`'s) and its Q-values for a batch of :data:`BATCH_SIZE`.
    """
    require_class(
        catalog_class,
        noun="catalog",
        expected="a catalog class",
        bases=(
            Base(Catalog, "it is not an RLlib catalog"),
            Base(DQNCatalog, "DQN's module also asks its catalog for the Q heads"),
        ),
        hint="class MyDictCatalog(DQNCatalog): ..., then pass MyDictCatalog.",
    )
    require_hook(
        catalog_class,
        ENCODER_HOOK,
        inherited_from=Catalog,
        missing=f"{NO_DICT_ENCODER}; the catalog's constructor calls it first, so overriding "
        "another method such as build_encoder does not get past it",
        hint=f"define {ENCODER_HOOK}, that exact name, in your class.",
    )
    # DQN's module reads its own keys (dueling, num_atoms, ...) from the model config, and
    # Catalog.__init__ hands the hook the model config over DefaultModelConfig's defaults.
    model_config = DQNConfig().model_config | PROBE_MODEL_CONFIG
    catalog_view = dataclasses.asdict(DefaultModelConfig()) | model_config
    arguments = {
        "observation_space": observation_space,
        "model_config_dict": catalog_view,
        "action_space": action_space,
    }
    dims = tuple(_encoder_config(catalog_class, arguments).output_dims)
    expected_dims = tuple(dict_encoder_config(observation_space, catalog_view).output_dims)
    require(
        dims == expected_dims,
        f"With model_config_dict {PROBE_MODEL_CONFIG} your encoder config outputs {dims} "
        f"features, the model config asks for {expected_dims}: the catalog does not read the "
        "model config RLlib passes in. Hint: dict_encoder_config(observation_space, "
        "model_config_dict).",
    )

    def build(catalog: type) -> RLModule:
        spec = RLModuleSpec(
            module_class=DefaultDQNTorchRLModule,
            catalog_class=catalog,
            observation_space=observation_space,
            action_space=action_space,
            model_config=model_config,
        )
        return spec.build()

    failure = f"RLlib could not build DQN's module from {catalog_class.__name__}: {{error}}"
    module = run_learner(build, catalog_class, failure=failure)
    q_values = run_learner(
        _q_values, module, _dict_batch(observation_space, BATCH_SIZE, seed=0), failure=failure
    )
    difference = stage_difference(module, build(DictDQNCatalog))
    if difference is not None:
        raise ExerciseError(
            f"With model_config {PROBE_MODEL_CONFIG}, "
            f"{stage_difference_text(*difference, 'the model config asks for')}. Hint: pass "
            "model_config_dict on to dict_encoder_config unchanged."
        )
    return module, q_values


def check_catalog(
    answer: type | None, *, exercise: str, observation_space: spaces.Dict, action_space: gym.Space
) -> type:
    """Exercise 3.3: a ``DQNCatalog`` subclass whose ``_get_encoder_config`` gives the dict encoder.

    Checked as RLlib uses it: a class (not an instance) derived from ``DQNCatalog``,
    the hook a classmethod with RLlib's signature, returning a ``DictEncoderConfig`` built
    from the model config it is given; then RLlib builds DQN's module from it and runs it.
    """

    def check(catalog_class: Any) -> str:
        module, q_values = _require_dict_catalog(catalog_class, observation_space, action_space)
        return (
            f"RLlib builds DQN's module from {catalog_class.__name__}: a "
            f"{type(module.encoder).__name__} with the branches {list(module.encoder.branches)} "
            f"and DQN's Q heads, sized from the model config; Q-values of shape "
            f"{tuple(q_values.shape)} for a batch of {BATCH_SIZE} dict observations."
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


def _stage_hint(kind: str) -> str:
    key, _, field = STAGE_KEYS[kind]
    return f"{key!r}: list(settings.{field})"


def _stage_advice(
    kind: str, mine: Stage | None, expected: Stage | None, model_config: Mapping[str, Any]
) -> str:
    """What the model config says about the key behind a stage's difference, and the fix."""
    width_key, activation_key, _ = STAGE_KEYS[kind]

    def widths(stage: Stage | None) -> list[str] | None:
        return [line.split(",")[0] for line in stage.layers] if stage else None

    key = width_key if widths(mine) != widths(expected) else activation_key
    if key in model_config:
        said = f"model_config[{key!r}] is {model_config[key]!r}"
    else:
        said = f"model_config has no {key!r}, so its default applies"
    if key == width_key:
        fix = _stage_hint(kind)
    else:
        fix = f"{key!r}: 'relu', the course's activation, or leave the key out"
    return f" ({said}). Hint: {fix}."


def _require_dqn_config(config: Any, env_id: str) -> None:
    """A ``DQNConfig`` (not a dict, not another algorithm's) on ``env_id``, with a catalog."""
    old_stack = (
        ': a config dict like the old API stack\'s config["model"] = {...}; on the new API '
        "stack the config is an object with methods"
        if isinstance(config, Mapping)
        else ""
    )
    require(
        isinstance(config, AlgorithmConfig),
        f"Expected a DQNConfig, got {describe(config)}{old_stack}. Hint: "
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
            else "The config names no environment, so RLlib knows no observation space."
        )
        + f" Hint: .environment({env_id!r}).",
    )
    spec = config.rl_module_spec  # the learner's spec merged into DQN's default one
    name = getattr(spec.module_class, "__name__", spec.module_class)
    require(
        not (isinstance(spec.module_class, type) and issubclass(spec.module_class, Catalog)),
        f"module_class={name} is a catalog; it goes in catalog_class, and the module class "
        f"stays DQN's default. Hint: RLModuleSpec(catalog_class={name}).",
    )
    require(
        spec.catalog_class is not None,
        f"The RLModule spec names no catalog_class, so DQN's module uses DQNCatalog: "
        f"{NO_DICT_ENCODER}. Hint: .rl_module(rl_module_spec=RLModuleSpec("
        "catalog_class=MyDictCatalog), model_config={...}).",
    )


def _require_known_model_keys(model_config: Mapping[str, Any]) -> None:
    """No ``fcnet_hiddens`` and no key nothing reads (RLlib ignores unknown keys silently)."""
    require(
        "fcnet_hiddens" not in model_config,
        "model_config sets 'fcnet_hiddens', the widths of RLlib's MLP encoder of a flat "
        "observation; the dict encoder does not read it. Hint: a plain dict with "
        f"{_stage_hint('branch')}, {_stage_hint('trunk')}, {_stage_hint('head')}.",
    )
    known = (
        {field.name for field in dataclasses.fields(DefaultModelConfig)}
        | set(DQNConfig().model_config)
        | set(DICT_ENCODER_KEYS)
    )
    unknown = sorted(set(model_config) - known)
    if unknown:
        names = [*DICT_ENCODER_KEYS, "head_fcnet_hiddens", "head_fcnet_activation"]
        suggestions = difflib.get_close_matches(unknown[0], names)
        raise ExerciseError(
            f"model_config has the key {unknown[0]!r}, which nothing reads: the catalog knows "
            f"DefaultModelConfig's keys, the dict encoder reads {', '.join(DICT_ENCODER_KEYS)}, "
            "and an unknown key is ignored without a word."
            + (f" Hint: did you mean {suggestions[0]!r}?" if suggestions else "")
        )


def _built_module(config: DQNConfig, env_id: str) -> tuple[RLModule, dict[str, Any]]:
    """The config's module, built as RLlib builds it, and the model config it was built with."""
    env = gym.make(env_id)
    try:
        spaces_ = run_learner(
            rl_module_spaces,
            config,
            env,
            failure="Building the config's env-to-module connector pipeline raised {error}",
        )
        _require_dict_catalog(
            config.rl_module_spec.catalog_class, env.observation_space, env.action_space
        )
        model_config = config.get_rl_module_spec(spaces=spaces_).model_config
        _require_known_model_keys(model_config)
        module_space = spaces_[DEFAULT_MODULE_ID][0]
        require(
            isinstance(module_space, spaces.Dict),
            f"The env-to-module pipeline hands the module {module_space}, not the env's Dict: "
            "a connector that flattens observations (FlattenObservations) is on. Hint: "
            ".env_runners(env_to_module_connector=None), or leave the connector out.",
        )
        module = run_learner(
            build_module_from_config,
            config,
            env,
            failure="Building the module from the config raised {error}",
        )
    finally:
        env.close()
    return module, model_config


def check_model_config(
    answer: AlgorithmConfig | None,
    *,
    exercise: str,
    env_id: str,
    branch_hiddens: Sequence[int],
    trunk_hiddens: Sequence[int],
    head_hiddens: Sequence[int],
) -> DQNConfig:
    """Exercise 3.4: a ``DQNConfig`` whose ``rl_module(...)`` names the dict catalog and widths.

    The module is built from the config as RLlib does (the env-to-module pipeline gives the
    spaces), run on a batch, and compared stage by stage with the module of
    :func:`~course_utils.models.configure_model`, which is also the fallback.
    """

    def reference() -> DQNConfig:
        return configure_model(
            DQNConfig().environment(env_id),
            env_observation_space(env_id),
            branch_hiddens=branch_hiddens,
            trunk_hiddens=trunk_hiddens,
            head_hiddens=head_hiddens,
        )

    def check(config: Any) -> str:
        _require_dqn_config(config, env_id)
        module, model_config = _built_module(config, env_id)
        observations = _dict_batch(module.observation_space, BATCH_SIZE, seed=0)
        q_values = run_learner(
            _q_values, module, observations, failure="Running the module raised {error}"
        )
        require(
            module.uses_dueling,
            "The module has no value head: dueling is off, and the course uses DQN's dueling "
            "heads (DQNConfig's default too). Hint: .training(dueling=True), or leave it out.",
        )
        difference = stage_difference(module, module_of_config(reference()))
        if difference is not None:
            kind = (difference[1] or difference[0]).kind
            advice = _stage_advice(kind, *difference, model_config) if kind in STAGE_KEYS else "."
            text = stage_difference_text(*difference, "the settings ask for")
            raise ExerciseError(f"{text[0].upper()}{text[1:]}{advice}")
        return (
            f"RLlib builds DQN's module from it: the dict {list(module.encoder.branches)} "
            f"in, Q-values of shape {tuple(q_values.shape)} out for {BATCH_SIZE} observations, "
            f"{count_params(module):,} parameters, as the settings ask."
        )

    return checked(exercise, answer, check, reference)
