"""Tests of course_utils.checkers.models: the checkers of notebook 03's exercises."""

from __future__ import annotations

import pytest
import torch
from ray.rllib.core.models.configs import CNNEncoderConfig, MLPEncoderConfig
from torch import nn

from course_utils.checkers.models import (
    ReferencePerKeyEncoder,
    check_branch_config,
    check_dict_encoder,
    check_parameter_count,
)
from course_utils.envs import dict_observation_space
from course_utils.training import DQNSettings, build_module

SPACE = dict_observation_space()
FALLBACK = "The notebook goes on with the reference solution"


def printed(capsys) -> str:
    return capsys.readouterr().out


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


@pytest.fixture(scope="module")
def rl_module():
    # Explicit widths, so the count below does not move when the course's defaults are tuned.
    return build_module(DQNSettings(branch_hiddens=(32,), trunk_hiddens=(64,), head_hiddens=()))


# 2 branches of Linear(2 -> 32), trunk Linear(64 -> 64), A head Linear(64 -> 2), V Linear(64 -> 1)
TOTAL = 2 * (2 * 32 + 32) + (64 * 64 + 64) + (64 * 2 + 2) + (64 + 1)


def test_count_right_answer_passes(rl_module, capsys):
    assert check_parameter_count(TOTAL, rl_module=rl_module, exercise="Exercise 3.3") == TOTAL
    assert printed(capsys) == "Exercise 3.3: correct. 4,547 trainable parameters.\n"


def test_count_none_falls_back(rl_module, capsys):
    assert check_parameter_count(None, rl_module=rl_module, exercise="Exercise 3.3") == TOTAL
    assert "not done yet" in printed(capsys)


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (TOTAL - (2 * 32 + 64 + 2 + 1), "counts the weights but not the biases"),
        (TOTAL - 65, "leaves out the value head"),
        (2 * TOTAL, "counts the network twice"),
        (TOTAL + 10, "more than the module's count by 10"),
        (float(TOTAL), "Expected a whole number"),
    ],
)
def test_count_mistakes_get_their_message(rl_module, answer, message, capsys):
    assert check_parameter_count(answer, rl_module=rl_module, exercise="Exercise 3.3") == TOTAL
    out = printed(capsys)
    assert "Exercise 3.3: not quite." in out and message in out


def test_count_accepts_numpy_integers(rl_module, capsys):
    import numpy as np

    assert (
        check_parameter_count(np.int64(TOTAL), rl_module=rl_module, exercise="Exercise 3.3")
        == TOTAL
    )
    assert "correct" in printed(capsys)
