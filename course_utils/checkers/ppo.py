"""Checkers of notebook 08 (PPO with the same encoder), Exercises 8.1-8.3.

:func:`check_ppo_catalog` (PPO's catalog with the dict encoder), :func:`check_ppo_config` (the
``PPOConfig()`` chain, compared field by field through :data:`course_utils.ppo.PPO_CONFIG`)
and :func:`check_greedy_actions` (a PPO module's greedy action from ``action_dist_inputs``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.dqn.dqn_catalog import DQNCatalog
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.algorithms.ppo.ppo_catalog import PPOCatalog
from ray.rllib.core.models.catalog import Catalog
from ray.rllib.core.rl_module.rl_module import RLModule

from course_utils.checkers.base import (
    Base,
    ExerciseError,
    checked,
    config_differences,
    describe,
    difference_line,
    require,
    require_class,
    require_hook,
    run_learner,
    stage_difference,
    stage_difference_text,
)
from course_utils.checkers.models import ENCODER_HOOK, HOOK_SIGNATURE, NO_DICT_ENCODER
from course_utils.envs import dict_observation_space
from course_utils.evaluation import module_action_scores, module_policy
from course_utils.models import (
    DictEncoderCatalogMixin,
    DictEncoderConfig,
    DictPPOCatalog,
    dict_encoder_config,
    module_of_config,
)
from course_utils.ppo import PPO_CONFIG, PPOSettings, build_ppo_config

# --- Exercise 8.1: PPO's catalog with the dict encoder ---------------------------------------

PROBE_MODEL_CONFIG = {"branch_hiddens": [8], "trunk_hiddens": [16], "vf_share_layers": True}
"""The model config :func:`check_ppo_catalog` builds the learner's catalog with (small widths,
so a catalog that ignores them shows)."""

MIXIN_FIRST = (
    "put it first, class MyPPOCatalog(DictEncoderCatalogMixin, PPOCatalog): Python "
    "looks methods up left to right, so with PPOCatalog first RLlib's own "
    f"{ENCODER_HOOK} (which has no encoder for a Dict) wins"
)
"""The fix for the commonest 8.1 mistake, the mixin after ``PPOCatalog``."""


def _override_hint(catalog_class: type) -> str:
    """The fix for a catalog whose encoder hook is RLlib's own: the mixin order, or an override."""
    if issubclass(catalog_class, DictEncoderCatalogMixin):
        return f"the mixin comes after PPOCatalog; {MIXIN_FIRST}."
    return (
        f"override the classmethod {HOOK_SIGNATURE} to return dict_encoder_config("
        "observation_space, model_config_dict), or use DictEncoderCatalogMixin."
    )


def check_ppo_catalog(answer: Any, *, exercise: str) -> type[PPOCatalog]:
    """Exercise 8.1: a ``PPOCatalog`` subclass whose encoder is the course's dict encoder.

    The learner's class is built for the dict CartPole with :data:`PROBE_MODEL_CONFIG`; its
    actor-critic encoder config must wrap what :func:`~course_utils.models.dict_encoder_config`
    makes, as :class:`~course_utils.models.DictPPOCatalog`'s (the fallback) does.
    """
    space = dict_observation_space()
    expected = dict_encoder_config(space, PROBE_MODEL_CONFIG)

    def check(catalog_class: Any) -> str:
        require_class(
            catalog_class,
            noun="catalog",
            expected="a class (the catalog class itself: RLModuleSpec takes catalog_class=...)",
            bases=(Base(PPOCatalog, "PPO's module needs PPO's heads"),),
            not_bases=(
                Base(
                    DQNCatalog,
                    "PPO's module asks its catalog for an actor-critic encoder and a policy "
                    "head, which DQN's catalog does not build",
                ),
            ),
            hint="class MyPPOCatalog(DictEncoderCatalogMixin, PPOCatalog), or subclass "
            f"PPOCatalog (from ray.rllib.algorithms.ppo.ppo_catalog) with {ENCODER_HOOK} "
            "overridden.",
        )
        require_hook(
            catalog_class,
            ENCODER_HOOK,
            inherited_from=Catalog,
            missing=NO_DICT_ENCODER,
            hint=_override_hint(catalog_class),
        )
        catalog = run_learner(
            catalog_class,
            space,
            spaces.Discrete(2),
            dict(PROBE_MODEL_CONFIG),
            failure=f"Building {catalog_class.__name__} for the dict CartPole raised {{error}}. "
            f"Hint: if you used the mixin, {MIXIN_FIRST}.",
        )
        base = catalog.actor_critic_encoder_config.base_encoder_config
        require(
            isinstance(base, DictEncoderConfig),
            f"The actor-critic encoder wraps a {type(base).__name__}, not the DictEncoderConfig. "
            f"Hint: {_override_hint(catalog_class)} PPOCatalog.__init__ wraps what it returns.",
        )
        require(
            base == expected,
            "The DictEncoderConfig differs from dict_encoder_config(observation_space, "
            f"model_config_dict): its trunk is {tuple(base.trunk_hidden_dims)}, expected "
            f"{tuple(expected.trunk_hidden_dims)} for trunk_hiddens "
            f"{PROBE_MODEL_CONFIG['trunk_hiddens']}. Hint: pass the model_config_dict the "
            "catalog is given, not a fixed dict.",
        )
        return (
            f"{catalog_class.__name__} wraps the dict encoder in PPO's actor-critic encoder, "
            f"sized from the model config it is given (the checker's trunk_hiddens "
            f"{PROBE_MODEL_CONFIG['trunk_hiddens']}: latent {catalog.latent_dims})."
        )

    return checked(exercise, answer, check, lambda: DictPPOCatalog)


# --- Exercise 8.2: the PPOConfig chain -------------------------------------------------------

CONFIG_NOTES = {
    "num_env_runners": "PPOConfig's own default is 2 remote sampling processes; on 2 cores "
    "they would compete with the learner, so sample in this process: "
    ".env_runners(num_env_runners=0, ...)",
}
"""Advice added to a differing :data:`~course_utils.ppo.PPO_CONFIG` argument's line."""

MODEL_KEYS = ("branch_hiddens", "trunk_hiddens", "head_fcnet_hiddens")
"""The model-config keys that size the network, quoted when the networks differ."""


def _model_differences(answer: PPOConfig, settings: PPOSettings) -> list[str]:
    """The model part, which ``configure_model`` writes: the catalog and ``vf_share_layers``."""
    lines = []
    catalog = getattr(answer.rl_module_spec.catalog_class, "__name__", None)
    if catalog != DictPPOCatalog.__name__:
        lines.append(
            difference_line(
                "catalog_class",
                catalog,
                DictPPOCatalog.__name__,
                source="the course's dict encoder",
                fix=".rl_module(rl_module_spec=RLModuleSpec(catalog_class=DictPPOCatalog), "
                "model_config={...})",
            )
        )
    shared = answer.model_config.get("vf_share_layers")
    if shared != settings.vf_share_layers:
        line = difference_line(
            "model_config['vf_share_layers']",
            shared,
            settings.vf_share_layers,
            source="settings.vf_share_layers",
            fix=".rl_module(model_config={'vf_share_layers': ...})",
        )
        lines.append(
            f"{line}. Without the key a PPOConfig's model-config dict reads False: separate "
            "actor and critic encoders"
        )
    return lines


def _network_difference(answer: PPOConfig, expected: PPOConfig) -> str | None:
    """Why the answer's network differs from the course's, once every field matches."""
    try:
        mine = module_of_config(answer)
    except Exception as error:  # RLlib and the catalog raise many types for a bad model.
        return f"RLlib cannot build the RLModule ({type(error).__name__}: {error})"
    difference = stage_difference(mine, module_of_config(expected))
    if difference is None:
        return None
    stages = stage_difference_text(*difference, "the settings ask for")
    yours = {key: answer.model_config.get(key) for key in MODEL_KEYS}
    ours = {key: expected.model_config.get(key) for key in MODEL_KEYS}
    return (
        f"the network differs from the course's ({stages}): model_config {yours}, expected "
        f"{ours}. Hint: branch_hiddens, "
        "trunk_hiddens (settings' widths) and head_fcnet_hiddens (settings.head_hiddens), as "
        "lists"
    )


def _config_mismatches(answer: PPOConfig, settings: PPOSettings) -> list[str]:
    """One line per field where ``answer`` differs from ``build_ppo_config(settings)``; the
    networks are compared only when every field matches."""
    expected = build_ppo_config(settings)
    lines = config_differences(answer, expected, PPO_CONFIG, notes=CONFIG_NOTES)
    lines += _model_differences(answer, settings)
    if not lines:
        network = _network_difference(answer, expected)
        lines += [network] if network else []
    return lines


def check_ppo_config(answer: Any, *, exercise: str, settings: PPOSettings) -> PPOConfig:
    """Exercise 8.2: the ``PPOConfig()`` chain for ``settings``, as ``build_ppo_config`` has it."""

    def check(config: Any) -> str:
        require(
            not isinstance(config, Algorithm),
            "That is a built Algorithm (from build_algo()); the exercise asks for the config "
            "it is built from: leave out .build_algo().",
        )
        require(
            isinstance(config, PPOConfig),
            f"Expected a PPOConfig, got {describe(config)}. Hint: start the chain with "
            "PPOConfig() and keep the last call's result (each call returns the config).",
        )
        lines = _config_mismatches(config, settings)
        require(
            not lines,
            f"{len(lines)} field(s) differ from build_ppo_config(settings):\n- "
            + "\n- ".join(lines),
        )
        return (
            f"PPO on {config.env}, sampling in this process with "
            f"{config.num_envs_per_env_runner} envs, the dict encoder in DictPPOCatalog: "
            "every field and the network match build_ppo_config(settings)."
        )

    return checked(exercise, answer, check, lambda: build_ppo_config(settings))


# --- Exercise 8.3: the greedy action from action_dist_inputs ---------------------------------

GreedyFunction = Callable[[RLModule, Mapping[str, np.ndarray]], Any]
"""The exercise's function: a PPO module and a batch of dict observations in, actions out."""

CALL_FAILED = (
    "Calling it failed ({error}). Hint: convert the batch with {Columns.OBS: {key: "
    "torch.as_tensor(value) ...}}, call module.forward_inference(batch), read "
    "Columns.ACTION_DIST_INPUTS."
)
"""The message when the learner's function raises (usually: the NumPy batch passed as is)."""


def check_greedy_actions(
    answer: Any, *, exercise: str, module: RLModule, observations: Mapping[str, np.ndarray]
) -> GreedyFunction:
    """Exercise 8.3: a function ``greedy_actions(module, observations)`` for a PPO module.

    Its actions must equal :func:`~course_utils.evaluation.module_policy`'s (the argmax of
    ``action_dist_inputs``), on every row, on two calls. ``module`` must be one whose greedy
    actions vary over ``observations`` (a batch of NumPy arrays, one row each).
    """
    scores = module_action_scores(module, observations)
    expected = module_policy(module)(observations)
    rows = len(expected)

    def reference(module: RLModule, observations: Mapping[str, np.ndarray]) -> np.ndarray:
        return module_policy(module)(observations)

    def check(function: Any) -> str:
        require(
            callable(function),
            f"Expected a function greedy_actions(module, observations), got {describe(function)}.",
        )
        actions = np.asarray(run_learner(function, module, observations, failure=CALL_FAILED))
        again = np.asarray(run_learner(function, module, observations, failure=CALL_FAILED))
        require(
            actions.shape != scores.shape,
            f"It returned an array of shape {actions.shape}: one score per action per row, "
            "the logits themselves. Hint: the action is the index of the largest logit, "
            ".argmax(axis=-1).",
        )
        require(
            actions.shape == (rows,),
            f"It returned an array of shape {actions.shape}, expected ({rows},): one action "
            "per observation. Hint: take the argmax over the last axis (the actions), "
            "argmax(axis=-1), not over the batch.",
        )
        require(
            np.array_equal(actions, again),
            "Two calls on the same observations gave different actions: it samples from the "
            "action distribution (what exploration does). Greedy is deterministic: the "
            "argmax of the logits.",
        )
        require(
            not np.array_equal(actions, scores.argmin(axis=-1)),
            "It picks the action of the smallest logit. Hint: argmax, not argmin: a larger "
            "logit is a more probable action.",
        )
        wrong = np.flatnonzero(actions != expected)
        if wrong.size:
            row = int(wrong[0])
            raise ExerciseError(
                f"{wrong.size} of {rows} actions differ from the argmax of action_dist_inputs, "
                f"e.g. row {row}: yours {actions[row]}, logits {scores[row].round(3).tolist()}. "
                "Hint: module.forward_inference(batch)[Columns.ACTION_DIST_INPUTS].argmax(-1)."
            )
        return f"all {rows} actions are the argmax of action_dist_inputs, on both calls."

    return checked(exercise, answer, check, lambda: reference)
