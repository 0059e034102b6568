"""Tests of course_utils.checkers.models: the checkers of notebook 03's exercises."""

from __future__ import annotations

import pytest
import torch
from gymnasium import spaces
from helpers import FALLBACK, printed
from ray.rllib.algorithms.dqn import DQNConfig
from ray.rllib.algorithms.dqn.dqn_catalog import DQNCatalog
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.connectors.env_to_module import FlattenObservations
from ray.rllib.core.models.catalog import Catalog
from ray.rllib.core.models.configs import CNNEncoderConfig, MLPEncoderConfig
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.utils.annotations import override
from torch import nn

from course_utils.checkers.models import (
    PROBE_MODEL_CONFIG,
    ReferencePerKeyEncoder,
    check_branch_config,
    check_catalog,
    check_dict_encoder,
    check_model_config,
)
from course_utils.envs import ENV_ID, dict_observation_space
from course_utils.models import DictDQNCatalog, configure_model, dict_encoder_config

SPACE = dict_observation_space()
ACTIONS = spaces.Discrete(2)


# --- Exercise 3.1 ---------------------------------------------------------------------------


def branch(**overrides) -> MLPEncoderConfig:
    kwargs = {
        "input_dims": (2,),
        "hidden_layer_dims": [],
        "output_layer_dim": 16,
        "output_layer_activation": "relu",
    }
    return MLPEncoderConfig(**{**kwargs, **overrides})


def check_branch(answer, capsys):
    result = check_branch_config(
        answer, observation_space=SPACE, key="pole", width=16, exercise="Exercise 3.1"
    )
    return result, printed(capsys)


def test_branch_right_answer_passes(capsys):
    answer = branch()
    result, out = check_branch(answer, capsys)
    assert result is answer
    assert out.startswith("Exercise 3.1: correct.")
    assert "obs['pole'] (2 numbers) -> 16 features, 48 parameters." in out


def test_branch_with_hidden_layers_passes(capsys):
    answer = branch(hidden_layer_dims=[8], hidden_layer_activation="tanh")
    result, out = check_branch(answer, capsys)
    assert result is answer and "correct" in out


def test_branch_none_falls_back_to_reference(capsys):
    result, out = check_branch(None, capsys)
    assert "not done yet" in out
    assert isinstance(result, MLPEncoderConfig)
    assert tuple(result.input_dims) == (2,) and tuple(result.output_dims) == (16,)


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (branch(input_dims=(4,)), "size of the whole flattened observation"),
        (branch(input_dims=(3,)), "but obs['pole'] has shape (2,)"),
        (branch(input_dims=2), "RLlib expects a shape tuple"),
        (branch(output_layer_dim=32), "outputs (32,) features"),
        (branch(output_layer_activation="linear"), "collapse"),
        (
            CNNEncoderConfig(input_dims=(8, 8, 3), cnn_filter_specifiers=[[4, 2, 1]]),
            "encoded by an MLP",
        ),
        (nn.Linear(2, 16), "built network"),
        ({"input_dims": (2,)}, "Expected an RLlib encoder config"),
    ],
)
def test_branch_mistakes_get_their_message(answer, message, capsys):
    result, out = check_branch(answer, capsys)
    assert "Exercise 3.1: not quite." in out
    assert message in out
    assert FALLBACK in out
    assert isinstance(result, MLPEncoderConfig) and result is not answer


# --- Exercise 3.2 ---------------------------------------------------------------------------


class FlattensFirst(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(4, 16), nn.ReLU())

    def forward(self, obs):
        return self.net(torch.cat([obs["cart"], obs["pole"]], dim=-1))


class ReshapesThenFlattens(FlattensFirst):
    def forward(self, obs):
        parts = [obs[key].float().reshape(obs[key].shape[0], -1) for key in sorted(obs)]
        return self.net(torch.hstack(parts))


class IgnoresPole(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.cart = nn.Linear(2, 8)
        self.pole = nn.Linear(2, 8)
        self.trunk = nn.Linear(16, 16)

    def forward(self, obs):
        cart = torch.relu(self.cart(obs["cart"]))
        return self.trunk(torch.cat([cart, torch.zeros_like(cart)], dim=-1))


class ConcatOnBatchAxis(IgnoresPole):
    def forward(self, obs):
        features = [torch.relu(self.cart(obs["cart"])), torch.relu(self.pole(obs["pole"]))]
        return torch.relu(torch.cat(features, dim=0) @ torch.ones(8, 16))


class MixesRows(IgnoresPole):
    def forward(self, obs):
        features = torch.cat([self.cart(obs["cart"]), self.pole(obs["pole"])], dim=-1)
        return self.trunk(features - features.mean(dim=0))


class ReturnsDict(IgnoresPole):
    def forward(self, obs):
        features = torch.cat([self.cart(obs["cart"]), self.pole(obs["pole"])], dim=-1)
        return {"latent": self.trunk(features)}


class LayersInAPlainDict(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.layers = {"cart": nn.Linear(2, 8), "pole": nn.Linear(2, 8)}

    def forward(self, obs):
        return torch.cat([self.layers[k](obs[k]) for k in obs], dim=-1)


class WantsFlatTensor(FlattensFirst):
    def forward(self, obs):
        return self.net(obs)


def check_encoder(answer, capsys):
    return check_dict_encoder(
        answer, observation_space=SPACE, latent_dim=16, exercise="Exercise 3.2"
    ), printed(capsys)


def test_encoder_right_answer_passes(capsys):
    answer = ReferencePerKeyEncoder(SPACE, latent_dim=16)
    result, out = check_encoder(answer, capsys)
    assert result is answer
    assert out.startswith("Exercise 3.2: correct. 2 keys encoded separately")


def test_encoder_none_falls_back_to_a_working_reference(capsys):
    result, out = check_encoder(None, capsys)
    assert "not done yet" in out
    batch = {key: torch.zeros(3, 2) for key in SPACE.spaces}
    assert result(batch).shape == (3, 16)


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (FlattensFirst(), "meet in one op (cat) before any layer has encoded them"),
        (ReshapesThenFlattens(), "meet in one op (hstack)"),
        (IgnoresPole(), "does not depend on obs['pole']"),
        (ConcatOnBatchAxis(), "concatenated along the batch axis"),
        (MixesRows(), "mixes the rows of a batch"),
        (ReturnsDict(), "it should return one tensor"),
        (LayersInAPlainDict(), "no trainable parameters"),
        (WantsFlatTensor(), "Calling the encoder on a dict batch raised"),
        (ReferencePerKeyEncoder, "an instance, not the class"),
        (ReferencePerKeyEncoder(SPACE, latent_dim=8), "expected (16, 16)"),
    ],
)
def test_encoder_mistakes_get_their_message(answer, message, capsys):
    result, out = check_encoder(answer, capsys)
    assert "Exercise 3.2: not quite." in out
    assert message in out
    assert isinstance(result, ReferencePerKeyEncoder) and result is not answer


def test_encoder_tracker_does_not_flag_views_of_one_key(capsys):
    class SlicesEachKey(ReferencePerKeyEncoder):
        def forward(self, obs):
            features = [self.branches[k](obs[k][:, :].reshape(-1, 2)) for k in self.branches]
            return self.trunk(torch.cat(features, dim=-1))

    _, out = check_encoder(SlicesEachKey(SPACE, latent_dim=16), capsys)
    assert "correct" in out


# --- Exercise 3.3 ---------------------------------------------------------------------------


class RightCatalog(DQNCatalog):
    @classmethod
    @override(Catalog)
    def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
        return dict_encoder_config(observation_space, model_config_dict)


class PlainMethod(DQNCatalog):
    def _get_encoder_config(self, observation_space, model_config_dict, action_space=None):
        return dict_encoder_config(observation_space, model_config_dict)


class OverridesBuildEncoderOnly(DQNCatalog):
    def build_encoder(self, framework):
        return dict_encoder_config(self.observation_space, self._model_config_dict).build()


class OwnParameterNames(DQNCatalog):
    @classmethod
    def _get_encoder_config(cls, obs_space, model_config):
        return dict_encoder_config(obs_space, model_config)


class ReturnsNetwork(DQNCatalog):
    @classmethod
    def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
        return dict_encoder_config(observation_space, model_config_dict).build()


class ReturnsNothing(DQNCatalog):
    @classmethod
    def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
        dict_encoder_config(observation_space, model_config_dict)


class ReturnsFlatMLP(DQNCatalog):
    @classmethod
    def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
        return MLPEncoderConfig(input_dims=(4,), hidden_layer_dims=[], output_layer_dim=16)


class IgnoresModelConfig(DQNCatalog):
    @classmethod
    def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
        return dict_encoder_config(observation_space, {"trunk_hiddens": [256]})


class IgnoresBranchWidths(DQNCatalog):
    @classmethod
    def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
        trunk = model_config_dict["trunk_hiddens"]
        return dict_encoder_config(observation_space, {"trunk_hiddens": trunk})


class BaseCatalogOnly(Catalog):
    @classmethod
    def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
        return dict_encoder_config(observation_space, model_config_dict)


def check_catalog_class(answer, capsys):
    result = check_catalog(
        answer, observation_space=SPACE, action_space=ACTIONS, exercise="Exercise 3.3"
    )
    return result, printed(capsys)


@pytest.mark.parametrize("answer", [RightCatalog, DictDQNCatalog], ids=["learner", "course"])
def test_catalog_right_answer_passes(answer, capsys):
    result, out = check_catalog_class(answer, capsys)
    assert result is answer
    assert out.startswith(
        f"Exercise 3.3: correct. RLlib builds DQN's module from {answer.__name__}"
    )
    assert "Q-values of shape (8, 2)" in out


def test_catalog_none_falls_back_to_the_course_catalog(capsys):
    result, out = check_catalog_class(None, capsys)
    assert "not done yet" in out
    assert result is DictDQNCatalog


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (PlainMethod, "is a plain method; RLlib declares it a classmethod"),
        (OverridesBuildEncoderOnly, "No default encoder config for obs space=Dict"),
        (DQNCatalog, "does not override _get_encoder_config"),
        (OwnParameterNames, "by keyword, and your signature does not take that"),
        (ReturnsNetwork, "returns a built network (DictEncoder)"),
        (ReturnsNothing, "is the return statement missing?"),
        (ReturnsFlatMLP, "returns a MLPEncoderConfig, an encoder of one array"),
        (IgnoresModelConfig, "the catalog does not read the model config"),
        (IgnoresBranchWidths, "the module's cart branch is Linear 2→32, ReLU"),
        (BaseCatalogOnly, "not DQNCatalog"),
        (nn.Linear, "not an RLlib catalog"),
        ("DictDQNCatalog", "Expected a catalog class"),
    ],
)
def test_catalog_mistakes_get_their_message(answer, message, capsys):
    result, out = check_catalog_class(answer, capsys)
    assert "Exercise 3.3: not quite." in out
    assert message in out
    assert FALLBACK in out
    assert result is DictDQNCatalog


def test_catalog_object_instead_of_class(capsys):
    answer = RightCatalog(SPACE, ACTIONS, DQNConfig().model_config)
    result, out = check_catalog_class(answer, capsys)
    assert "This is a catalog object (RightCatalog(...))" in out
    assert result is DictDQNCatalog


def test_probe_widths_are_not_the_course_defaults():
    """A catalog that hard-codes the course's widths must differ from the probe's."""
    assert PROBE_MODEL_CONFIG["branch_hiddens"] != [32]
    assert PROBE_MODEL_CONFIG["trunk_hiddens"] not in ([64], [256])


# --- Exercise 3.4 ---------------------------------------------------------------------------

WIDTHS = {"branch_hiddens": (32,), "trunk_hiddens": (256,), "head_hiddens": ()}
MODEL_CONFIG = {"branch_hiddens": [32], "trunk_hiddens": [256], "head_fcnet_hiddens": []}


def dqn_config(model_config=MODEL_CONFIG, catalog=RightCatalog) -> DQNConfig:
    return (
        DQNConfig()
        .environment(ENV_ID)
        .rl_module(rl_module_spec=RLModuleSpec(catalog_class=catalog), model_config=model_config)
    )


def check_config(answer, capsys):
    result = check_model_config(answer, env_id=ENV_ID, exercise="Exercise 3.4", **WIDTHS)
    return result, printed(capsys)


def flatten_connector(env, spaces, device):
    return FlattenObservations()


@pytest.mark.parametrize(
    "answer",
    [
        dqn_config(),
        dqn_config({"trunk_hiddens": [256]}),  # the other widths are the defaults
        configure_model(DQNConfig().environment(ENV_ID), SPACE, **WIDTHS),
    ],
    ids=["learner", "defaults-left-out", "configure_model"],
)
def test_config_right_answer_passes(answer, capsys):
    result, out = check_config(answer, capsys)
    assert result is answer
    assert out == (
        "Exercise 3.4: correct. RLlib builds DQN's module from it: the dict ['cart', 'pole'] "
        "in, Q-values of shape (8, 2) out for 8 observations, 17,603 parameters, as the "
        "settings ask.\n"
    )


def test_config_none_falls_back_to_configure_model(capsys):
    result, out = check_config(None, capsys)
    assert "not done yet" in out
    assert isinstance(result, DQNConfig)
    assert result.rl_module_spec.catalog_class is DictDQNCatalog
    assert result.model_config["trunk_hiddens"] == [256]


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        ({"model": {"custom_model": "keras_Q_model"}}, "the old API stack's config"),
        (PPOConfig().environment(ENV_ID), "This is a PPOConfig"),
        (DQNConfig().rl_module(model_config=MODEL_CONFIG), "names no environment"),
        (DQNConfig().environment("CartPole-v1"), "expected 'CartPoleWithDict-v1'"),
        (DQNConfig().environment(ENV_ID).rl_module(model_config=MODEL_CONFIG), "no catalog_class"),
        (
            DQNConfig()
            .environment(ENV_ID)
            .rl_module(rl_module_spec=RLModuleSpec(module_class=RightCatalog)),
            "module_class=RightCatalog is a catalog",
        ),
        (
            dqn_config(catalog=RightCatalog(SPACE, ACTIONS, DQNConfig().model_config)),
            "This is a catalog object",
        ),
        (dqn_config(catalog=DQNCatalog), "does not override _get_encoder_config"),
        (dqn_config(catalog=PlainMethod), "is a plain method"),
        (dqn_config({"branch_hiddens": [32], "trunk_hidden": [256]}), "mean 'trunk_hiddens'?"),
        (dqn_config({**MODEL_CONFIG, "head_hiddens": []}), "mean 'head_fcnet_hiddens'?"),
        (dqn_config({"fcnet_hiddens": [64, 256]}), "sets 'fcnet_hiddens'"),
        (
            dqn_config({**MODEL_CONFIG, "head_fcnet_hiddens": [64]}),
            "model_config['head_fcnet_hiddens'] is [64]",
        ),
        (
            dqn_config({**MODEL_CONFIG, "trunk_activation": "tanh"}),
            "model_config['trunk_activation'] is 'tanh'",
        ),
        (
            dqn_config().env_runners(env_to_module_connector=flatten_connector),
            "hands the module Box(-inf, inf, (4,), float32), not the env's Dict",
        ),
        (dqn_config().training(dueling=False), "dueling is off"),
    ],
)
def test_config_mistakes_get_their_message(answer, message, capsys):
    result, out = check_config(answer, capsys)
    assert "Exercise 3.4: not quite." in out
    assert message in out
    assert FALLBACK in out
    assert result is not answer and result.rl_module_spec.catalog_class is DictDQNCatalog


def test_config_missing_key_names_the_default_that_applies(capsys):
    """A left-out width key reads its default: wrong when the settings ask for other widths."""
    answer = dqn_config({"branch_hiddens": [32]})
    widths = {**WIDTHS, "trunk_hiddens": (64,)}
    result = check_model_config(answer, env_id=ENV_ID, exercise="Exercise 3.4", **widths)
    out = printed(capsys)
    assert "Exercise 3.4: not quite." in out
    assert "model_config has no 'trunk_hiddens'" in out
    assert FALLBACK in out
    assert result is not answer and result.rl_module_spec.catalog_class is DictDQNCatalog
