"""Tests of course_utils.checkers.ppo: the checkers of notebook 08's exercises."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from helpers import FALLBACK, ppo_module, printed, sampled_observations
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.algorithms.ppo.ppo_catalog import PPOCatalog
from ray.rllib.core.columns import Columns
from ray.rllib.core.rl_module.rl_module import RLModuleSpec

from course_utils.checkers.ppo import check_greedy_actions, check_ppo_catalog, check_ppo_config
from course_utils.envs import ENV_ID
from course_utils.models import (
    DictDQNCatalog,
    DictEncoderCatalogMixin,
    DictPPOCatalog,
    dict_encoder_config,
)
from course_utils.ppo import PPOSettings, build_ppo_config

# --- Exercise 8.1: the catalog ---------------------------------------------------------------


class MixinCatalog(DictEncoderCatalogMixin, PPOCatalog):
    """A right answer: the mixin first."""


class OverrideCatalog(PPOCatalog):
    """A right answer: the classmethod written out."""

    @classmethod
    def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
        return dict_encoder_config(observation_space, model_config_dict)


class MixinLastCatalog(PPOCatalog, DictEncoderCatalogMixin):
    """Wrong: PPOCatalog first, so RLlib's own _get_encoder_config wins."""


class PlainMethodCatalog(PPOCatalog):
    """Wrong: the override without @classmethod."""

    def _get_encoder_config(self, observation_space, model_config_dict, action_space=None):
        return dict_encoder_config(observation_space, model_config_dict)


class FixedWidthsCatalog(PPOCatalog):
    """Wrong: ignores the model config it is given."""

    @classmethod
    def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
        return dict_encoder_config(observation_space, {})


@pytest.mark.parametrize("answer", [MixinCatalog, OverrideCatalog, DictPPOCatalog])
def test_catalog_right_answers_pass(capsys, answer):
    assert check_ppo_catalog(answer, exercise="Exercise 8.1") is answer
    assert "Exercise 8.1: correct." in printed(capsys)


@pytest.mark.parametrize(
    ("answer", "hint"),
    [
        ("MixinCatalog", "Expected a class"),
        (DictDQNCatalog, "is a DQNCatalog"),
        (dict, "does not subclass PPOCatalog"),
        (MixinLastCatalog, "put it first"),
        (PPOCatalog, "override the classmethod _get_encoder_config"),
        (PlainMethodCatalog, "mark it @classmethod"),
        (FixedWidthsCatalog, "pass the model_config_dict the catalog is given"),
    ],
    ids=[
        "not-a-class",
        "dqn-catalog",
        "unrelated",
        "mixin-last",
        "plain-ppo",
        "plain-method",
        "fixed-widths",
    ],
)
def test_catalog_wrong_answers_get_the_targeted_hint(capsys, answer, hint):
    assert check_ppo_catalog(answer, exercise="Exercise 8.1") is DictPPOCatalog
    out = printed(capsys)
    assert "not quite" in out and hint in out and FALLBACK in out


def test_catalog_none_falls_back(capsys):
    assert check_ppo_catalog(None, exercise="Exercise 8.1") is DictPPOCatalog
    assert "not done yet" in printed(capsys)


# --- Exercise 8.2: the PPOConfig chain -------------------------------------------------------

SETTINGS = PPOSettings(lr=5e-4, steps_per_iteration=1_000, num_epochs=4, seed=2)
"""Explicit values, so the tests do not move when the course's defaults are tuned."""


def learner_chain(settings: PPOSettings, **changes) -> PPOConfig:
    """The chain the notebook's solution writes, with ``changes`` to the chosen arguments."""
    runners = {
        "num_env_runners": settings.num_env_runners,
        "num_envs_per_env_runner": settings.num_envs_per_env_runner,
    }
    training = {
        "lr": settings.lr,
        "gamma": settings.gamma,
        "lambda_": settings.lambda_,
        "clip_param": settings.clip_param,
        "vf_loss_coeff": settings.vf_loss_coeff,
        "entropy_coeff": settings.entropy_coeff,
        "train_batch_size_per_learner": settings.steps_per_iteration,
        "minibatch_size": settings.minibatch_size,
        "num_epochs": settings.num_epochs,
        "grad_clip": settings.grad_clip,
    }
    model = {
        "branch_hiddens": list(settings.branch_hiddens),
        "trunk_hiddens": list(settings.trunk_hiddens),
        "head_fcnet_hiddens": list(settings.head_hiddens),
        "vf_share_layers": settings.vf_share_layers,
    }
    for key, value in changes.items():
        for group in (runners, training, model):
            if key in group:
                group[key] = value
    model = {key: value for key, value in model.items() if value is not None}
    return (
        PPOConfig()
        .environment(ENV_ID)
        .env_runners(**runners)
        .training(**training)
        .rl_module(
            rl_module_spec=RLModuleSpec(catalog_class=changes.get("catalog", DictPPOCatalog)),
            model_config=model,
        )
        .debugging(seed=settings.seed)
    )


def test_config_right_answers_pass(capsys):
    for answer in (learner_chain(SETTINGS), build_ppo_config(SETTINGS)):
        assert check_ppo_config(answer, exercise="Exercise 8.2", settings=SETTINGS) is answer
        assert "Exercise 8.2: correct." in printed(capsys)


@pytest.mark.parametrize(
    ("changes", "hints"),
    [
        ({"num_env_runners": 2}, ["num_env_runners: yours 2, expected 0", "default is 2"]),
        ({"lr": 3e-4}, ["lr: yours 0.0003, expected 0.0005", ".training(lr=...)"]),
        ({"num_epochs": 30}, ["num_epochs: yours 30, expected 4"]),
        ({"train_batch_size_per_learner": 4000}, ["train_batch_size_per_learner: yours 4000"]),
        ({"vf_share_layers": None}, ["vf_share_layers']: yours False", "reads False"]),
        ({"catalog": PPOCatalog}, ["catalog_class: yours 'PPOCatalog'"]),
        ({"trunk_hiddens": [32]}, ["the network differs", "'trunk_hiddens': [32]"]),
    ],
    ids=["two-runners", "lr", "epochs", "batch", "no-vf-share-key", "catalog", "widths"],
)
def test_config_wrong_answers_name_the_field(capsys, changes, hints):
    answer = learner_chain(SETTINGS, **changes)
    fallback = check_ppo_config(answer, exercise="Exercise 8.2", settings=SETTINGS)
    assert fallback is not answer and isinstance(fallback, PPOConfig)
    out = printed(capsys)
    assert "not quite" in out and FALLBACK in out
    for hint in hints:
        assert hint in out


@pytest.mark.parametrize(
    ("answer", "hint"), [(PPOConfig, "Expected a PPOConfig"), ({"lr": 1e-3}, "Expected")]
)
def test_config_that_is_no_config_is_refused(capsys, answer, hint):
    check_ppo_config(answer, exercise="Exercise 8.2", settings=SETTINGS)
    assert hint in printed(capsys)


def test_config_none_falls_back(capsys):
    fallback = check_ppo_config(None, exercise="Exercise 8.2", settings=SETTINGS)
    assert fallback.lr == SETTINGS.lr and fallback.num_env_runners == 0
    assert "not done yet" in printed(capsys)


# --- Exercise 8.3: the greedy action ---------------------------------------------------------


@pytest.fixture(scope="module")
def probe():
    """A PPO module whose greedy actions vary, and a batch to act on."""
    return ppo_module(seed=4), sampled_observations(200, seed=1)


def logits_of(module, observations) -> torch.Tensor:
    batch = {Columns.OBS: {key: torch.as_tensor(value) for key, value in observations.items()}}
    return module.forward_inference(batch)[Columns.ACTION_DIST_INPUTS]


def test_greedy_right_answers_pass(capsys, probe):
    module, observations = probe
    answers = (
        lambda m, obs: logits_of(m, obs).argmax(-1).numpy(),
        lambda m, obs: torch.softmax(logits_of(m, obs), -1).argmax(-1),
    )
    for answer in answers:
        assert (
            check_greedy_actions(
                answer, exercise="Exercise 8.3", module=module, observations=observations
            )
            is answer
        )
        assert "Exercise 8.3: correct." in printed(capsys)


def sampled(module, observations):
    return torch.distributions.Categorical(logits=logits_of(module, observations)).sample()


@pytest.mark.parametrize(
    ("answer", "hint"),
    [
        (lambda m, obs: logits_of(m, obs), "the logits themselves"),
        (lambda m, obs: logits_of(m, obs).argmax(0), "not over the batch"),
        (sampled, "it samples from the action distribution"),
        (lambda m, obs: logits_of(m, obs).argmin(-1), "argmax, not argmin"),
        (lambda m, obs: np.zeros(len(obs["cart"]), int), "differ from the argmax"),
        (lambda m, obs: m.forward_inference(obs), "Calling it failed"),
        (3, "Expected a function"),
    ],
    ids=["logits", "batch-axis", "sampling", "argmin", "constant", "raw-numpy", "not-callable"],
)
def test_greedy_wrong_answers_get_the_targeted_hint(capsys, probe, answer, hint):
    module, observations = probe
    fallback = check_greedy_actions(
        answer, exercise="Exercise 8.3", module=module, observations=observations
    )
    assert fallback is not answer
    out = printed(capsys)
    assert "not quite" in out and hint in out and FALLBACK in out
    expected = logits_of(module, observations).argmax(-1).numpy()
    assert np.array_equal(fallback(module, observations), expected)


def test_greedy_none_falls_back(capsys, probe):
    module, observations = probe
    fallback = check_greedy_actions(
        None, exercise="Exercise 8.3", module=module, observations=observations
    )
    assert "not done yet" in printed(capsys)
    assert 0 < fallback(module, observations).mean() < 1
