"""The dict encoder: built per key from the space, fed dicts by RLlib, trained branch by branch."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from ray.rllib.algorithms.dqn import DQNConfig
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns
from ray.rllib.core.models.base import ENCODER_OUT
from ray.rllib.core.models.configs import CNNEncoderConfig, MLPEncoderConfig

from course_utils.envs import ENV_ID, dict_observation_space
from course_utils.models import (
    DICT_ENCODER_KEYS,
    DictDQNCatalog,
    DictEncoder,
    branch_config,
    build_module_from_config,
    configure_model,
    dict_encoder_config,
    flatten_observations_connector,
    rl_module_spaces,
)
from course_utils.training import DQNSettings, build_config, build_module


def test_branch_for_a_vector_is_an_mlp_sized_from_the_space():
    """A 1-D Box gets an MLP whose input is the key's size and output the last branch width."""
    config = branch_config("cart", spaces.Box(-1, 1, (3,)), {"branch_hiddens": [16, 8]})
    assert isinstance(config, MLPEncoderConfig)
    assert config.input_dims == (3,)
    assert config.hidden_layer_dims == [16]
    assert config.output_dims == (8,)


def test_branch_for_an_image_is_a_cnn():
    """A 3-D Box gets RLlib's CNN encoder with the given filters."""
    image = spaces.Box(0, 255, (16, 16, 3), np.uint8)
    config = branch_config("camera", image, {"conv_filters": [[8, 4, 2], [16, 4, 2]]})
    assert isinstance(config, CNNEncoderConfig)
    assert config.input_dims == (16, 16, 3)


def test_image_without_filters_says_what_to_add():
    """An image key without conv_filters is refused with an example of what to give."""
    with pytest.raises(ValueError, match=r"'camera'.*conv_filters"):
        branch_config("camera", spaces.Box(0, 255, (16, 16, 3), np.uint8), {})


@pytest.mark.parametrize(
    "space",
    [
        spaces.Discrete(3),
        spaces.Dict({"inner": spaces.Box(-1, 1, (2,))}),
        spaces.Box(-1, 1, (2, 2)),
        spaces.Tuple((spaces.Box(-1, 1, (2,)),)),
    ],
    ids=["discrete", "nested-dict", "2d-box", "tuple"],
)
def test_unsupported_subspace_names_key_space_and_what_is_supported(space):
    """Each unsupported sub-space error names the key, the space and the supported ones."""
    with pytest.raises(ValueError) as error:
        branch_config("sensor", space, {})
    message = str(error.value)
    assert "'sensor'" in message
    assert str(space) in message
    assert "1-D Box" in message and "3-D Box" in message


def test_non_dict_space_is_refused_with_the_alternative():
    """A flat Box is not a dict: the error points to RLlib's default model."""
    with pytest.raises(ValueError, match=r"needs a gymnasium.spaces.Dict.*flatten=True"):
        dict_encoder_config(spaces.Box(-1, 1, (4,)), {})
    with pytest.raises(ValueError, match="no keys"):
        dict_encoder_config(spaces.Dict({}), {})


def test_configure_model_fails_early_for_an_unfit_space():
    """An unsupported key fails when configuring, not later inside an env runner."""
    bad = spaces.Dict({"cart": spaces.Box(-1, 1, (2,)), "mode": spaces.Discrete(3)})
    with pytest.raises(ValueError, match="'mode'"):
        configure_model(build_config(DQNSettings()), bad)


def test_module_has_one_branch_per_key_then_trunk_and_dueling_heads():
    """The catalog builds branches cart/pole, a trunk, and DQN's own advantage/value heads."""
    module = build_module(DQNSettings(branch_hiddens=(16,), trunk_hiddens=(32,)))
    assert isinstance(module.encoder, DictEncoder)
    assert list(module.encoder.branches) == ["cart", "pole"]
    assert module.encoder.trunk[0].in_features == 32  # 16 per branch, side by side
    assert module.af.net.mlp[0].in_features == 32
    assert module.vf.net.mlp[0].out_features == 1


def test_forward_pass_on_a_dict_batch_gives_q_values():
    """A batch of dict observations gives one Q-value per action per row."""
    module = build_module(DQNSettings())
    batch = {Columns.OBS: {"cart": torch.randn(7, 2), "pole": torch.randn(7, 2)}}
    assert module.compute_q_values(batch)["qf_preds"].shape == (7, 2)


def test_encoder_refuses_a_flat_tensor_with_a_pointer_to_the_connector():
    """Feeding a flat tensor (e.g. after FlattenObservations) is a clear TypeError."""
    module = build_module(DQNSettings())
    with pytest.raises(TypeError, match="FlattenObservations"):
        module.encoder({Columns.OBS: torch.zeros(3, 4)})
    with pytest.raises(KeyError, match="pole"):
        module.encoder({Columns.OBS: {"cart": torch.zeros(3, 2)}})


def test_each_key_reaches_the_output():
    """Changing only one key's values changes the latent: no key is ignored."""
    encoder = build_module(DQNSettings()).encoder
    base = {"cart": torch.randn(5, 2), "pole": torch.randn(5, 2)}
    latent = encoder({Columns.OBS: base})[ENCODER_OUT]
    for key in base:
        changed = {**base, key: base[key] + 1.0}
        assert not torch.allclose(encoder({Columns.OBS: changed})[ENCODER_OUT], latent), key


def test_flattened_baseline_uses_rllib_default_encoder_with_matching_widths():
    """flatten=True: the FlattenObservations connector and an MLP as wide as the branches."""
    config = configure_model(
        build_config(DQNSettings()),
        dict_observation_space(),
        flatten=True,
        branch_hiddens=(32,),
        trunk_hiddens=(64,),
    )
    assert config.model_config["fcnet_hiddens"] == [64, 64]
    assert config._env_to_module_connector is flatten_observations_connector
    # Switching from the dict model (build_config's default) really removes its catalog.
    assert config.rl_module_spec.catalog_class is not DictDQNCatalog
    # And switching back restores it, without the flattening connector.
    configure_model(config, dict_observation_space(), flatten=False)
    assert config.rl_module_spec.catalog_class is DictDQNCatalog
    assert config._env_to_module_connector is None


def test_every_dict_encoder_key_changes_the_encoder_config():
    """Each key named in DICT_ENCODER_KEYS is read: setting it changes the config."""
    default = dict_encoder_config(dict_observation_space(), {})
    changed = {
        "branch_hiddens": [8],
        "branch_activation": "tanh",
        "trunk_hiddens": [16],
        "trunk_activation": "tanh",
    }
    assert set(changed) == set(DICT_ENCODER_KEYS)
    for key, value in changed.items():
        assert dict_encoder_config(dict_observation_space(), {key: value}) != default, key


@pytest.mark.parametrize("flatten", [False, True], ids=["dict", "flat"])
def test_module_from_config_is_the_module_training_builds(flatten):
    """build_module_from_config gives training's network; its spaces follow the connector."""
    settings = DQNSettings(flatten=flatten)
    config = build_config(settings)
    env = gym.make(ENV_ID)
    try:
        observation_space, action_space = rl_module_spaces(config, env)[DEFAULT_MODULE_ID]
        module = build_module_from_config(config, env)
    finally:
        env.close()
    expected = spaces.Box(-np.inf, np.inf, (4,), np.float32) if flatten else env.observation_space
    assert observation_space == expected
    assert action_space == env.action_space
    assert module.observation_space == expected
    assert repr(module) == repr(build_module(settings))


def test_module_from_a_fresh_config_with_the_dict_model():
    """A plain DQNConfig with configure_model builds the dict encoder for the env's Dict."""
    config = configure_model(DQNConfig().environment(ENV_ID), dict_observation_space())
    env = gym.make(ENV_ID)
    try:
        module = build_module_from_config(config, env)
    finally:
        env.close()
    assert isinstance(module.encoder, DictEncoder)
    assert module.observation_space == dict_observation_space()


def quick_settings(**overrides) -> DQNSettings:
    """Settings that reach a learner update after one short iteration."""
    return dataclasses.replace(
        DQNSettings(),
        **{"learning_starts": 64, "steps_per_iteration": 128, "training_intensity": 4.0}
        | overrides,
    )


def test_training_step_feeds_dicts_to_the_encoder_and_trains_every_branch(ray_for_module):
    """In a real RLlib update the learner's encoder sees {'cart','pole'} tensors, and the
    parameters of each branch and of the trunk change."""
    algo = build_config(quick_settings()).build_algo()
    try:
        module = algo.learner_group._learner.module["default_policy"]
        seen = []
        hook = module.encoder.register_forward_pre_hook(
            lambda _module, args: seen.append(args[0][Columns.OBS])
        )
        before = {name: p.detach().clone() for name, p in module.encoder.named_parameters()}
        algo.train()
        hook.remove()
        assert seen, "the encoder was never called in the training step"
        assert all(isinstance(obs, dict) and sorted(obs) == ["cart", "pole"] for obs in seen)
        assert all(obs["cart"].shape[-1] == 2 for obs in seen)
        for name, parameter in module.encoder.named_parameters():
            assert not torch.equal(parameter, before[name]), f"{name} was not updated"
        for part in ("branches.cart", "branches.pole", "trunk"):
            assert any(name.startswith(part) for name in before), part
    finally:
        algo.stop()


def test_each_branch_gets_gradient_from_the_td_loss():
    """Backpropagating a Q-value loss gives every branch parameter a non-zero gradient."""
    module = build_module(DQNSettings())
    batch = {Columns.OBS: {"cart": torch.randn(16, 2), "pole": torch.randn(16, 2)}}
    module.compute_q_values(batch)["qf_preds"].pow(2).mean().backward()
    for name, parameter in module.encoder.named_parameters():
        assert parameter.grad is not None and parameter.grad.abs().sum() > 0, name


@pytest.mark.parametrize(
    "variant",
    [
        {"dueling": False, "double_q": False},
        {"n_step": 3},
        {"num_atoms": 5, "v_min": 0.0, "v_max": 100.0},
    ],
    ids=["plain-q", "n-step", "distributional"],
)
def test_dqn_variants_train_with_the_dict_encoder(ray_for_module, variant):
    """Plain Q, n-step and distributional DQN all run an update with the dict encoder."""
    algo = build_config(quick_settings()).training(**variant).build_algo()
    try:
        result = algo.train()
        losses = result["learners"]["default_policy"]
        assert np.isfinite(losses["qf_loss"])
        assert isinstance(algo.get_module().encoder, DictEncoder)
    finally:
        algo.stop()


def test_flattened_baseline_trains_on_flat_observations(ray_for_module):
    """With flatten=True the learner's encoder receives one flat 4-vector per observation."""
    algo = build_config(quick_settings(flatten=True)).build_algo()
    try:
        module = algo.learner_group._learner.module["default_policy"]
        seen = []
        hook = module.encoder.register_forward_pre_hook(
            lambda _module, args: seen.append(args[0][Columns.OBS])
        )
        algo.train()
        hook.remove()
        assert seen and all(isinstance(obs, torch.Tensor) and obs.shape[-1] == 4 for obs in seen)
    finally:
        algo.stop()
