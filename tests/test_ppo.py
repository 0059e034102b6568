"""PPO with the dict encoder (notebook 08): settings, module, training loop, export, learning."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from helpers import assert_confirmed_solve, ppo_module, run_without_ray, sampled_observations
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.columns import Columns

from course_utils.deployment import export_policy, load_policy
from course_utils.diagram import count_params
from course_utils.envs import ENV_ID, dict_observation_space
from course_utils.evaluation import evaluate_module, module_action_scores, module_policy
from course_utils.models import DictEncoder, DictPPOCatalog
from course_utils.ppo import (
    FAST_PPO,
    PPO_CONFIG,
    PPOSettings,
    build_ppo_algo,
    build_ppo_config,
    build_ppo_module,
    default_ppo_settings,
    train_ppo,
)
from course_utils.run import summary_line, train_loop
from course_utils.settings import FAST_BUDGET, RunSettings
from course_utils.training import train

QUICK = PPOSettings(
    steps_per_iteration=256,
    minibatch_size=64,
    num_epochs=2,
    max_env_steps=512,
    eval_every_env_steps=512,
    eval_episodes=2,
)
"""Two short iterations with learner updates, then two greedy episodes: a few seconds."""


def dict_batch(count: int = 7) -> dict:
    return {Columns.OBS: {"cart": torch.randn(count, 2), "pole": torch.randn(count, 2)}}


def test_the_config_carries_the_settings_and_samples_in_this_process():
    settings = PPOSettings(lr=1e-3, num_epochs=4, entropy_coeff=0.01, seed=3)
    config = build_ppo_config(settings)
    assert config.num_env_runners == 0  # PPOConfig's own default is 2
    assert (config.lr, config.num_epochs, config.entropy_coeff, config.seed) == (1e-3, 4, 0.01, 3)
    assert config.train_batch_size_per_learner == settings.steps_per_iteration
    assert config.rl_module_spec.catalog_class is DictPPOCatalog
    assert config.model_config["vf_share_layers"] is True
    assert config.env == ENV_ID


@pytest.mark.parametrize(
    ("field", "value", "pattern"),
    [
        ("lr", 0.0, "lr must be > 0"),
        ("lambda_", 1.5, r"lambda_ must be in \(0, 1\]"),
        ("minibatch_size", 4096, "minibatch_size .* is larger than steps_per_iteration"),
        ("entropy_coeff", -0.1, "entropy_coeff must be >= 0"),
    ],
)
def test_bad_settings_name_the_field(field, value, pattern):
    with pytest.raises(ValueError, match=pattern):
        PPOSettings(**{field: value})


def test_fast_mode_changes_budgets_only(monkeypatch):
    monkeypatch.setenv("COURSE_FAST", "1")
    fast = default_ppo_settings(seed=2)
    monkeypatch.setenv("COURSE_FAST", "0")
    full = default_ppo_settings(seed=2)
    changed = {
        field.name
        for field in dataclasses.fields(PPOSettings)
        if getattr(fast, field.name) != getattr(full, field.name)
    }
    assert changed == set(FAST_BUDGET | FAST_PPO)
    assert fast.seed == 2
    with pytest.raises(TypeError, match="Unknown PPOSettings field"):
        default_ppo_settings(learning_rate=1e-3)


def test_every_row_of_the_table_is_in_the_built_config():
    """build_ppo_config applies PPO_CONFIG: each row's value is where its argument says."""
    settings = PPOSettings(lr=1e-3, steps_per_iteration=1_000, lambda_=0.9, seed=2)
    config = build_ppo_config(settings)
    for entry in PPO_CONFIG:
        assert entry.read(config) == entry.value_for(settings), entry


def test_every_field_goes_into_the_config_or_is_read_elsewhere():
    """Each PPOSettings field is in PPO_CONFIG, or is the model's or the loop's, once."""
    in_table = [name for entry in PPO_CONFIG for name in entry.settings]
    assert len(in_table) == len(set(in_table)), "a field in two rows of PPO_CONFIG"
    model = {"branch_hiddens", "trunk_hiddens", "head_hiddens", "vf_share_layers"}
    loop = {field.name for field in dataclasses.fields(RunSettings)} - {"env_id", "seed"}
    assert not set(in_table) & (model | loop)
    assert set(in_table) | model | loop == {field.name for field in dataclasses.fields(PPOSettings)}


@pytest.mark.parametrize(
    "name",
    sorted(
        {field.name for field in dataclasses.fields(PPOSettings)}
        - {field.name for field in dataclasses.fields(RunSettings)}
    ),
)
def test_no_ppo_setting_is_silently_ignored(name):
    """Changing any of PPO's own fields changes the built PPOConfig."""
    settings = PPOSettings()
    value = getattr(settings, name)
    if isinstance(value, bool):
        value = not value
    elif isinstance(value, tuple):
        value = (*value, 7)
    elif isinstance(value, int):
        value = value + 1
    else:
        value = value / 2 if value else 0.5
    other = dataclasses.replace(settings, **{name: value})
    assert build_ppo_config(other).to_dict() != build_ppo_config(settings).to_dict(), name


def test_the_ppo_module_receives_dict_tensors_and_returns_logits_and_values():
    """A batch of dict observations goes into the DictEncoder as a dict of tensors; out come
    the action_dist_inputs (one logit per action) and, from compute_values, one value each."""
    module = build_ppo_module(PPOSettings())
    encoder = module.encoder.encoder  # shared: one DictEncoder inside the actor-critic encoder
    assert isinstance(encoder, DictEncoder)
    seen = []
    hook = encoder.register_forward_pre_hook(lambda _, args: seen.append(args[0][Columns.OBS]))
    batch = dict_batch()
    logits = module.forward_inference(batch)[Columns.ACTION_DIST_INPUTS]
    values = module.compute_values(batch)
    hook.remove()
    assert logits.shape == (7, 2) and values.shape == (7,)
    assert seen and all(sorted(obs) == ["cart", "pole"] for obs in seen)
    assert all(obs["cart"].shape == (7, 2) for obs in seen)


@pytest.mark.parametrize("shared", [True, False], ids=["shared", "separate"])
def test_vf_share_layers_gives_one_encoder_or_two(shared):
    module = build_ppo_module(PPOSettings(vf_share_layers=shared))
    single = count_params(build_ppo_module(PPOSettings()).encoder)
    if shared:
        assert isinstance(module.encoder.encoder, DictEncoder)
    else:
        assert isinstance(module.encoder.actor_encoder, DictEncoder)
        assert isinstance(module.encoder.critic_encoder, DictEncoder)
        assert count_params(module.encoder) == 2 * single


@pytest.mark.parametrize("shared", [True, False], ids=["shared", "separate"])
def test_a_ppo_update_feeds_dicts_and_trains_every_branch(ray_for_module, shared):
    """In a real PPO training iteration the learner's DictEncoder(s) see {'cart', 'pole'}
    tensors, and every parameter of each branch and of the trunk changes (the critic's own
    encoder too, when not shared)."""
    algo = build_ppo_algo(dataclasses.replace(QUICK, vf_share_layers=shared))
    try:
        module = algo.learner_group._learner.module[DEFAULT_MODULE_ID]
        encoders = [m for m in module.encoder.modules() if isinstance(m, DictEncoder)]
        assert len(encoders) == (1 if shared else 2)
        seen = []
        hooks = [
            e.register_forward_pre_hook(lambda _, args: seen.append(args[0][Columns.OBS]))
            for e in encoders
        ]
        before = {name: p.detach().clone() for name, p in module.encoder.named_parameters()}
        algo.train()
        for hook in hooks:
            hook.remove()
        assert seen and all(
            isinstance(obs, dict) and sorted(obs) == ["cart", "pole"] for obs in seen
        )
        for name, parameter in module.encoder.named_parameters():
            assert not torch.equal(parameter, before[name]), f"{name} was not updated"
        for part in ("branches.cart", "branches.pole", "trunk"):
            assert any(part in name for name in before), part
    finally:
        algo.stop()


def test_the_course_loop_trains_ppo_and_says_so(ray_for_module):
    """train_loop runs PPO (the algorithm train_ppo built), evaluates greedily, records the
    policy loss, and its summary names PPO; DQN's train() refuses PPOSettings and says what
    to call, and train_loop does not start without an algorithm."""
    result = train_ppo(QUICK, progress=False)
    try:
        history = result.history
        assert history["env_steps"].iloc[-1] >= QUICK.max_env_steps
        assert np.isfinite(history["loss"]).all()
        assert np.isfinite(history["eval_return_mean"].iloc[-1])
        assert summary_line(result).startswith("PPO ")
    finally:
        result.algo.stop()
    with pytest.raises(TypeError, match=r"For PPO call course_utils\.ppo\.train_ppo"):
        train(QUICK)
    with pytest.raises(TypeError, match="algo"):
        train_loop(settings=QUICK)


def test_greedy_is_the_argmax_of_action_dist_inputs():
    """module_policy of a PPO module picks the largest logit of forward_inference."""
    module = ppo_module(seed=1)
    observations = sampled_observations(500)
    batch = {Columns.OBS: {k: torch.as_tensor(v) for k, v in observations.items()}}
    logits = module.forward_inference(batch)[Columns.ACTION_DIST_INPUTS].numpy()
    np.testing.assert_allclose(module_action_scores(module, observations), logits)
    actions = module_policy(module)(observations)
    assert np.array_equal(actions, logits.argmax(axis=-1))
    assert 0 < actions.mean() < 1  # both actions occur: the comparison is not trivial
    assert len(evaluate_module(module, episodes=2).returns) == 2


@pytest.mark.parametrize("shared", [True, False], ids=["shared", "separate"])
def test_the_exported_ppo_policy_acts_like_the_module(tmp_path, shared):
    """On 2000 sampled observations the exported file's scores and greedy actions equal the
    PPO module's action_dist_inputs and their argmax; it has no Q-values to offer."""
    module = ppo_module(seed=2, vf_share_layers=shared)
    path = export_policy(module, tmp_path / "policy.pt", observation_space=dict_observation_space())
    policy = load_policy(path)
    assert policy.scores == "action_dist_inputs"
    observations = sampled_observations(2000)
    expected = module_action_scores(module, observations)
    np.testing.assert_allclose(policy.action_scores(observations), expected, rtol=1e-5, atol=1e-6)
    assert np.array_equal(policy(observations), expected.argmax(axis=-1))
    assert 0 < policy(observations).mean() < 1
    with pytest.raises(ValueError, match="exported from a PPO module"):
        policy.q_values(observations)


def test_the_exported_ppo_policy_runs_without_ray(tmp_path):
    module = ppo_module(seed=3)
    path = export_policy(module, tmp_path / "policy.pt", observation_space=dict_observation_space())
    observations = sampled_observations(50)
    np.savez(tmp_path / "observations.npz", **observations)
    output = run_without_ray(
        f"""
        import numpy as np
        from course_utils.deployment import load_policy
        policy = load_policy({str(path)!r})
        observations = dict(np.load({str(tmp_path / "observations.npz")!r}))
        print(" ".join(map(str, policy(observations))))
        """
    )
    expected = module_policy(module)(observations)
    assert [int(action) for action in output] == expected.tolist()


LEARNING_SEEDS = (0, 1, 2, 3, 4)
"""The seeds PPO's default settings are validated on (notebook 08, the benchmark)."""


@pytest.mark.learning
@pytest.mark.parametrize("seed", LEARNING_SEEDS)
def test_default_ppo_settings_solve_dict_cartpole(ray_for_module, seed):
    """The learning claim for PPO: with the defaults (full mode), every validated seed is
    solved within the env-step budget: a greedy evaluation of 20 episodes at the env's reward
    threshold (475), confirmed on 100 fresh episodes."""
    settings = PPOSettings(seed=seed)  # Full-mode budgets whatever COURSE_FAST says.
    result = train_ppo(settings, progress=False)
    try:
        assert_confirmed_solve(result)
    finally:
        result.algo.stop()
