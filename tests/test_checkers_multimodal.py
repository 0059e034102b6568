"""Tests of course_utils.checkers.multimodal: the checkers of notebook 07's exercises."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from gymnasium import spaces
from helpers import FALLBACK, printed
from ray.rllib.algorithms.dqn.dqn_catalog import DQNCatalog
from ray.rllib.core.columns import Columns
from ray.rllib.core.models.base import ENCODER_OUT
from ray.rllib.core.models.configs import MLPEncoderConfig, ModelConfig
from torch import nn

from course_utils.camera_env import camera_observation_space, no_camera_observation_space
from course_utils.checkers.multimodal import (
    ReferenceHistoryBranchConfig,
    ReferenceHistoryDQNCatalog,
    build_dqn_module,
    check_history_branch,
    check_history_catalog,
    check_observation_bytes,
    observation_bytes,
)
from course_utils.envs import dict_observation_space
from course_utils.models import DictDQNCatalog, DictEncoderConfig, branch_config
from course_utils.replay import DictReplayBuffer

KEY = "motion_history"
SPACE = spaces.Dict(
    {
        **no_camera_observation_space().spaces,
        KEY: spaces.Box(-np.inf, np.inf, (4, 2), np.float32),
    }
)
MODEL_CONFIG = {"branch_hiddens": [32], "trunk_hiddens": [64]}


# --- Exercise 7.1 ---------------------------------------------------------------------------


def check_bytes(answer, capsys):
    return check_observation_bytes(answer, exercise="Exercise 7.1"), printed(capsys)


def test_bytes_reference_is_what_the_replay_buffer_stores_per_observation():
    """The reference counts what DictReplayBuffer allocates: per transition, two
    observations plus 30 bytes (action, reward, flags, bookkeeping)."""
    assert observation_bytes(camera_observation_space()) == 1024 + 8 + 8
    assert observation_bytes(dict_observation_space()) == 16
    space = camera_observation_space()
    space.seed(0)
    sample = space.sample()
    observations = {key: np.stack([value] * 2) for key, value in sample.items()}
    buffer = DictReplayBuffer(capacity=2)
    buffer.add(
        observations,
        np.zeros(2, np.int64),
        np.ones(2, np.float32),
        observations,
        np.zeros(2, bool),
        np.zeros(2, bool),
        episode_ids=["a", "a"],
    )
    assert buffer.bytes_per_transition == 2 * observation_bytes(space) + 30


def test_bytes_right_answer_passes(capsys):
    def answer(space):
        return sum(
            int(np.prod(s.shape)) * np.dtype(s.dtype).itemsize for s in space.spaces.values()
        )

    result, out = check_bytes(answer, capsys)
    assert result is answer
    assert out.startswith("Exercise 7.1: correct. 1,040, 16, 779 bytes")


@pytest.mark.parametrize(
    ("answer", "hint"),
    [
        (lambda space: sum(4 * int(np.prod(s.shape)) for s in space.values()), "as if all"),
        (lambda space: sum(int(np.prod(s.shape)) for s in space.values()), "number of values"),
        (lambda space: len(space.spaces), "number of keys"),
        (
            lambda space: sum(
                (int(s.n) if isinstance(s, spaces.Discrete) else int(np.prod(s.shape)))
                * np.dtype(s.dtype).itemsize
                for s in space.values()
            ),
            "one integer, not n",
        ),
        (lambda space: 1040, "dict CartPole's space your function returned 1040"),
        (lambda space: 1040.0, "whole number"),
        (lambda space: space["nope"], "raised KeyError"),
        (1040, "Expected a function"),
    ],
    ids=["float32", "values", "keys", "one-hot", "hard-coded", "float", "raises", "number"],
)
def test_bytes_wrong_answers_get_targeted_hints(answer, hint, capsys):
    result, out = check_bytes(answer, capsys)
    assert result is observation_bytes
    assert hint in out and FALLBACK in out


def test_bytes_none_falls_back(capsys):
    result, out = check_bytes(None, capsys)
    assert result is observation_bytes
    assert "not done yet" in out


# --- Exercise 7.2 ---------------------------------------------------------------------------


def check_branch(answer, capsys):
    result = check_history_branch(
        answer, exercise="Exercise 7.2", observation_space=SPACE, key=KEY, width=32
    )
    return result, printed(capsys)


def make_branch(forward, *, width=32, output_dims=(32,), layer=None):
    """A learner-style config class whose module runs ``forward(self, values)``."""

    class Module(nn.Module):
        def __init__(self, config):
            super().__init__()
            self.layer = layer if layer is not None else nn.Linear(8, width)

        def forward(self, inputs):
            return forward(self, inputs[Columns.OBS])

    @dataclasses.dataclass
    class Config(ModelConfig):
        @property
        def output_dims(self):
            return output_dims

        def build(self, framework="torch"):
            return Module(self)

    return Config(input_dims=(4, 2))


def right(self, values):
    return {ENCODER_OUT: torch.relu(self.layer(values.reshape(len(values), -1)))}


def test_branch_right_answer_passes(capsys):
    answer = make_branch(right)
    result, out = check_branch(answer, capsys)
    assert result is answer
    assert out.startswith("Exercise 7.2: correct. obs['motion_history'] (4, 2) -> 32 features")
    assert "288 parameters" in out


def test_branch_reference_passes_and_builds_inside_the_dict_encoder(capsys):
    reference = ReferenceHistoryBranchConfig(input_dims=(4, 2), width=32)
    assert check_branch(reference, capsys)[0] is reference
    encoder = DictEncoderConfig(
        branch_configs={KEY: reference, "motion": branch_config("motion", SPACE["motion"], {})},
        trunk_hidden_dims=(8,),
    ).build()
    out = encoder({Columns.OBS: {KEY: torch.zeros(3, 4, 2), "motion": torch.zeros(3, 2)}})
    assert out[ENCODER_OUT].shape == (3, 8)


class NoOutputDims(ModelConfig):
    def build(self, framework="torch"):
        return nn.Linear(8, 32)


@pytest.mark.parametrize(
    ("answer", "hint"),
    [
        (lambda: nn.Linear(8, 32), "not a config"),
        (lambda: ReferenceHistoryBranchConfig, "the class ReferenceHistoryBranchConfig"),
        (lambda: {"width": 32}, "ModelConfig subclass"),
        (lambda: NoOutputDims(input_dims=(4, 2)), "output_dims is None"),
        (lambda: make_branch(right, output_dims=(16,)), "output_dims is (16,)"),
        (lambda: ReferenceHistoryBranchConfig(width=32), "input_dims is None"),
        (lambda: make_branch(lambda self, v: self.layer(v.reshape(len(v), -1))), "bare tensor"),
        (
            lambda: make_branch(
                lambda self, v: {ENCODER_OUT: torch.relu(self.layer(v.reshape(-1, 8)))[:1]}
            ),
            "expected (16, 32)",
        ),
        (
            lambda: make_branch(
                lambda self, v: {ENCODER_OUT: torch.relu(self.layer(v[:, -1]))},
                layer=nn.Linear(2, 32),
            ),
            "steps [0, 1, 2]",
        ),
        (
            lambda: make_branch(
                lambda self, v: {ENCODER_OUT: self.layer(v.reshape(len(v), -1))}, width=32
            ),
            "linear",
        ),
        (
            lambda: make_branch(
                lambda self, v: {
                    ENCODER_OUT: torch.relu(self.layer(v.reshape(len(v), -1)))
                    + torch.relu(self.layer(v.reshape(len(v), -1))).mean(0)
                }
            ),
            "mixes observations",
        ),
    ],
    ids=[
        "module",
        "class",
        "dict",
        "no-output-dims",
        "wrong-width",
        "no-input-dims",
        "tensor",
        "batch-flatten",
        "last-step-only",
        "linear",
        "batch-mixing",
    ],
)
def test_branch_wrong_answers_get_targeted_hints(answer, hint, capsys):
    result, out = check_branch(answer(), capsys)
    assert isinstance(result, ReferenceHistoryBranchConfig)
    assert hint in out and FALLBACK in out


def test_branch_none_falls_back_to_the_reference(capsys):
    result, out = check_branch(None, capsys)
    assert isinstance(result, ReferenceHistoryBranchConfig)
    assert result.input_dims == (4, 2) and result.output_dims == (32,)
    assert "not done yet" in out


# --- Exercise 7.3 ---------------------------------------------------------------------------


def check_catalog(answer, capsys):
    result = check_history_catalog(
        answer,
        exercise="Exercise 7.3",
        observation_space=SPACE,
        key=KEY,
        model_config=MODEL_CONFIG,
    )
    return result, printed(capsys)


def catalog_with(branches_for):
    """A learner-style catalog whose encoder config has the branches ``branches_for`` gives."""

    class Catalog(DictDQNCatalog):
        @classmethod
        def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
            return DictEncoderConfig(
                branch_configs=branches_for(observation_space, model_config_dict),
                trunk_hidden_dims=tuple(model_config_dict["trunk_hiddens"]),
            )

    return Catalog


def learner_branches(space, model_config):
    return {
        key: ReferenceHistoryBranchConfig(input_dims=s.shape, width=32)
        if key == KEY
        else branch_config(key, s, model_config)
        for key, s in space.spaces.items()
    }


def test_catalog_right_answer_passes(capsys):
    answer = catalog_with(learner_branches)
    result, out = check_catalog(answer, capsys)
    assert result is answer
    assert out.startswith("Exercise 7.3: correct. RLlib built DQN's module with your catalog")
    assert "motion_history 288" in out


def test_catalog_reference_builds_a_module_whose_q_values_read_the_history():
    module = build_dqn_module(ReferenceHistoryDQNCatalog, SPACE, MODEL_CONFIG)
    assert list(module.encoder.branches) == list(SPACE.spaces)
    assert isinstance(module.encoder.config.branch_configs[KEY], ReferenceHistoryBranchConfig)


def without_history(space, model_config):
    return {
        key: branch_config(key, s, model_config) for key, s in space.spaces.items() if key != KEY
    }


def unreadable_history(space, model_config):
    branches = learner_branches(space, model_config)
    branches[KEY] = MLPEncoderConfig(input_dims=(8,), output_layer_dim=32)
    return branches


def wrong_motion_branch(space, model_config):
    branches = learner_branches(space, model_config)
    branches["motion"] = ReferenceHistoryBranchConfig(input_dims=(1, 2), width=32)
    return branches


class DictOfBranchesCatalog(DictDQNCatalog):
    """Wrong: returns the branches' dict, not a DictEncoderConfig."""

    @classmethod
    def _get_encoder_config(cls, observation_space, model_config_dict, action_space=None):
        return learner_branches(observation_space, model_config_dict)


@pytest.mark.parametrize(
    ("answer", "hint"),
    [
        (
            lambda: catalog_with(learner_branches)(
                SPACE, spaces.Discrete(2), {**MODEL_CONFIG, "num_atoms": 1}
            ),
            "itself",
        ),
        (lambda: DQNCatalog, "does not subclass DictDQNCatalog"),
        (lambda: DictDQNCatalog, "does not override _get_encoder_config"),
        (lambda: catalog_with(without_history), "branches for ['motion', 'previous_action']"),
        (lambda: catalog_with(unreadable_history), "raised"),
        (lambda: catalog_with(wrong_motion_branch), "obs['motion'] got a"),
        (lambda: DictOfBranchesCatalog, "return DictEncoderConfig(branch_configs="),
    ],
    ids=[
        "instance",
        "not-dict-catalog",
        "no-override",
        "missing-key",
        "bad-branch",
        "motion",
        "dict-not-config",
    ],
)
def test_catalog_wrong_answers_get_targeted_hints(answer, hint, capsys):
    result, out = check_catalog(answer(), capsys)
    assert result is ReferenceHistoryDQNCatalog
    assert hint in out and FALLBACK in out


def test_catalog_none_falls_back_to_the_reference(capsys):
    result, out = check_catalog(None, capsys)
    assert result is ReferenceHistoryDQNCatalog
    assert "not done yet" in out
