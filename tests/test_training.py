"""DQN's settings, its config table, the training loop, checkpoints, and the learning test."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math

import numpy as np
import pytest
from helpers import assert_confirmed_solve
from ray.rllib.algorithms.dqn import DQNConfig

from course_utils import camera_env
from course_utils.envs import ENV_ID, dict_observation_space
from course_utils.evaluation import module_q_values, stack_observations
from course_utils.models import configure_model, module_of_config
from course_utils.run import SETTINGS_FILE, summary_line
from course_utils.settings import (
    FAST_BUDGET,
    RunSettings,
    add_settings_arguments,
    fast_mode,
    setting_docs,
    settings_table,
)
from course_utils.training import (
    DQN_CONFIG,
    FAST_DQN,
    DQNSettings,
    build_config,
    build_module,
    default_settings,
    restore,
    resume,
    train,
)

MODEL_FIELDS = {"flatten", "branch_hiddens", "trunk_hiddens", "head_hiddens"}
"""The DQNSettings fields configure_model reads."""

LOOP_FIELDS = {field.name for field in dataclasses.fields(RunSettings)} - {"env_id", "seed"}
"""The fields only the loop reads (env_id and seed reach the config too)."""


def test_every_setting_has_a_docstring():
    """Each hyperparameter explains itself; the table notebooks show pairs value and reason."""
    docs = setting_docs(DQNSettings)
    assert set(docs) == {field.name for field in dataclasses.fields(DQNSettings)}
    assert docs["gamma"].startswith("Discount")
    table = settings_table(DQNSettings(lr=5e-4))
    assert table.loc["lr", "value"] == 5e-4
    assert table.loc["lr", "why"] == docs["lr"]


@pytest.mark.parametrize(
    ("field", "value", "pattern"),
    [
        ("lr", 0.0, "lr must be > 0"),
        ("minibatch_size", -1, "minibatch_size must be > 0"),
        ("gamma", 1.5, r"gamma must be in \(0, 1\]"),
        ("epsilon_end", 0.5, "epsilon_end <= epsilon_start"),
        ("num_env_runners", -1, "num_env_runners must be >= 0"),
        ("seed", -1, "seed must be >= 0"),
    ],
)
def test_bad_settings_name_the_field(field, value, pattern):
    """A wrong value is refused with the field's name and the rule it breaks."""
    overrides = {field: value}
    if field == "epsilon_end":
        overrides["epsilon_start"] = 0.1
    with pytest.raises(ValueError, match=pattern):
        DQNSettings(**overrides)


def test_unknown_override_lists_the_known_fields():
    """A typo in an override is a TypeError that lists the real field names."""
    with pytest.raises(TypeError, match=r"Unknown DQNSettings field.*'learning_rate'.*'lr'"):
        default_settings(learning_rate=1e-3)


def test_excluding_a_setting_that_does_not_exist_names_it():
    """A typo in add_settings_arguments' exclude is an error, not a silently offered option."""
    with pytest.raises(ValueError, match=r"exclude names \['sed'\].*'seed'"):
        add_settings_arguments(argparse.ArgumentParser(), DQNSettings, exclude=("sed",))


def test_fast_mode_changes_budgets_only(monkeypatch):
    """COURSE_FAST=1 shrinks the budget fields and nothing else; overrides still win."""
    monkeypatch.setenv("COURSE_FAST", "1")
    assert fast_mode()
    fast = default_settings()
    monkeypatch.setenv("COURSE_FAST", "0")
    assert not fast_mode()
    full = default_settings()
    differing = {
        f.name
        for f in dataclasses.fields(DQNSettings)
        if getattr(fast, f.name) != getattr(full, f.name)
    }
    assert differing == set(FAST_BUDGET | FAST_DQN)
    assert fast.max_env_steps < full.max_env_steps
    monkeypatch.setenv("COURSE_FAST", "1")
    assert default_settings(max_env_steps=7_000).max_env_steps == 7_000


def test_build_config_carries_the_settings():
    """The DQNConfig holds the dataclass's values where RLlib reads them."""
    settings = DQNSettings(lr=3e-4, minibatch_size=32, n_step=2, seed=5, prioritized_replay=True)
    config = build_config(settings)
    assert config.lr == 3e-4
    assert config.train_batch_size_per_learner == 32
    assert config.n_step == 2
    assert config.seed == 5
    assert config.replay_buffer_config["type"] == "PrioritizedEpisodeReplayBuffer"
    assert config.epsilon == [
        (0, settings.epsilon_start),
        (settings.epsilon_decay_steps, settings.epsilon_end),
    ]
    assert config.model_config["trunk_hiddens"] == list(settings.trunk_hiddens)


def test_every_row_of_the_table_is_in_the_built_config():
    """build_config applies DQN_CONFIG: each row's value is where its argument's name says,
    for the defaults and for prioritised replay (whose buffer config RLlib completes)."""
    for settings in (DQNSettings(), DQNSettings(prioritized_replay=True, seed=3)):
        config = build_config(settings)
        for entry in DQN_CONFIG:
            assert entry.read(config) == entry.value_for(settings), entry


def test_every_field_goes_into_the_config_or_is_read_elsewhere():
    """Each DQNSettings field is in DQN_CONFIG, or is the model's, the algorithm class's
    (course_replay) or the loop's; none is in two of those places."""
    in_table = [name for entry in DQN_CONFIG for name in entry.settings]
    assert len(in_table) == len(set(in_table)), "a field in two rows of DQN_CONFIG"
    elsewhere = MODEL_FIELDS | {"course_replay"} | LOOP_FIELDS
    assert not set(in_table) & elsewhere
    assert set(in_table) | elsewhere == {field.name for field in dataclasses.fields(DQNSettings)}


def changed_value(settings: DQNSettings, name: str):
    """A valid value of field ``name`` other than its value in ``settings``."""
    value = getattr(settings, name)
    if isinstance(value, str):
        return camera_env.NO_CAMERA_ENV_ID
    if isinstance(value, bool):
        return not value
    if isinstance(value, tuple):
        return (*value, 7)
    if isinstance(value, int):
        return value + 1
    return value / 2


@pytest.mark.parametrize(
    "name",
    [field.name for field in dataclasses.fields(DQNSettings) if field.name not in LOOP_FIELDS],
)
def test_no_setting_is_silently_ignored_by_build_config(name):
    """Changing any field that is not the loop's changes the built DQNConfig."""
    settings = DQNSettings()
    other = dataclasses.replace(settings, **{name: changed_value(settings, name)})
    before, after = build_config(settings), build_config(other)
    # to_dict() holds every setting of the config but the algorithm class.
    assert (after.algo_class, after.to_dict()) != (before.algo_class, before.to_dict()), name


def test_configure_model_defaults_build_the_network_training_builds():
    """configure_model without widths gives the module build_module(DQNSettings()) builds,
    layer by layer: one source for the default widths."""
    config = configure_model(DQNConfig().environment(ENV_ID), dict_observation_space())
    by_default = module_of_config(config)
    trained = build_module(DQNSettings())
    shapes = [(name, tuple(p.shape)) for name, p in by_default.named_parameters()]
    assert shapes == [(name, tuple(p.shape)) for name, p in trained.named_parameters()]
    assert [type(layer) for layer in by_default.modules()] == [
        type(layer) for layer in trained.modules()
    ]
    assert str(by_default) == str(trained)


def short_settings(**overrides) -> DQNSettings:
    """A few seconds of training: enough iterations for history, evals and checkpoints."""
    budget = {
        "max_env_steps": 1_500,
        "steps_per_iteration": 500,
        "learning_starts": 200,
        "eval_every_env_steps": 1_000,
        "eval_episodes": 2,
        "checkpoint_every_iterations": 2,
    }
    return DQNSettings(**(budget | overrides))


@pytest.fixture(scope="module")
def short_run(ray_for_module, tmp_path_factory):
    """One short training run shared by the loop tests."""
    out = tmp_path_factory.mktemp("run")
    calls = []
    result = train(short_settings(), out_dir=out, progress=False, on_iteration=calls.append)
    yield result, out, calls
    result.algo.stop()


def test_history_has_a_row_per_iteration_with_the_metrics(short_run):
    """The loop records env steps, time, training return, greedy evaluation and loss."""
    result, _, calls = short_run
    history = result.history
    assert list(history["iteration"]) == list(range(1, len(history) + 1))
    assert len(history) == len(calls) >= 3
    assert history["env_steps"].is_monotonic_increasing
    assert history["env_steps"].iloc[-1] >= 1_500
    assert history["time_s"].is_monotonic_increasing
    evaluated = history["eval_return_mean"].dropna()
    assert len(evaluated) >= 2  # at 1000 steps and after the last iteration
    assert all(1 <= value <= 500 for value in evaluated)
    assert math.isnan(history["eval_return_mean"].iloc[0])  # 500 steps: not yet evaluated
    assert np.isfinite(history["loss"].iloc[-1])
    assert not result.interrupted
    assert result.env_steps == history["env_steps"].iloc[-1]


def test_summary_line_says_how_the_run_ended(short_run):
    """The final line names the ending, the env steps and the best greedy return."""
    result, _, _ = short_run
    line = summary_line(result)
    assert line.startswith("DQN solved after" if result.solved else "DQN stopped after")
    assert f"{result.env_steps:,} env steps" in line
    assert f"{result.best_eval_return:.1f}" in line


def test_checkpoint_restores_identical_actions_and_the_step_counter(short_run):
    """Restoring the final checkpoint gives the same greedy actions, and training resumes
    from the saved env-step count rather than from zero."""
    result, out, _ = short_run
    assert result.checkpoint == out / "checkpoint"
    space = dict_observation_space()
    space.seed(1)
    observations = stack_observations([space.sample() for _ in range(500)])
    observations = {key: np.clip(values, -3, 3) for key, values in observations.items()}
    trained = module_q_values(result.algo.get_module(), observations)
    restored = restore(result.checkpoint)
    try:
        again = module_q_values(restored.get_module(), observations)
        np.testing.assert_allclose(again, trained, rtol=1e-6, atol=1e-6)
        assert np.array_equal(again.argmax(-1), trained.argmax(-1))
        resumed = train(
            short_settings(max_env_steps=result.env_steps + 500), algo=restored, progress=False
        )
        assert len(resumed.history) == 1
        assert resumed.history["env_steps"].iloc[0] >= result.env_steps + 500
    finally:
        restored.stop()


def test_same_seed_gives_the_same_run(ray_for_module):
    """Two runs with the same settings learn identically (replay sampling is seeded too);
    another seed differs."""

    def losses(seed: int) -> list[float]:
        result = train(short_settings(max_env_steps=1_000, seed=seed), progress=False)
        result.algo.stop()
        return list(result.history["loss"])

    first = losses(seed=3)
    assert np.isfinite(first[-1])
    assert losses(seed=3) == first
    assert losses(seed=4) != first


def test_ctrl_c_keeps_history_and_writes_a_usable_checkpoint(ray_for_module, tmp_path):
    """A KeyboardInterrupt after the first iteration ends the loop cleanly: one row of
    history, interrupted=True, and a checkpoint that restores."""

    def interrupt(history):
        raise KeyboardInterrupt

    result = train(short_settings(), out_dir=tmp_path, progress=False, on_iteration=interrupt)
    try:
        assert result.interrupted
        assert len(result.history) == 1
        assert (tmp_path / "checkpoint" / "rllib_checkpoint.json").is_file()
    finally:
        result.algo.stop()
    restored = restore(tmp_path / "checkpoint")
    restored.stop()


def test_settings_json_is_a_flat_dict_of_the_fields(short_run):
    """The run's settings.json holds each field by name, as resume reads it back."""
    result, out, _ = short_run
    saved = json.loads((out / SETTINGS_FILE).read_text())
    assert saved == json.loads(json.dumps(dataclasses.asdict(result.settings)))
    assert DQNSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in saved.items()}) == (
        result.settings
    )


def test_resume_refuses_settings_of_another_course_version(tmp_path):
    """A settings.json with a field DQNSettings no longer has (train_batch_size, renamed
    minibatch_size) is refused by name, not silently trained with the default."""
    saved = dataclasses.asdict(DQNSettings()) | {"train_batch_size": 64}
    (tmp_path / SETTINGS_FILE).write_text(json.dumps(saved))
    (tmp_path / "history.csv").write_text("iteration,env_steps\n")
    with pytest.raises(ValueError, match=r"\['train_batch_size'\].*another version"):
        resume(tmp_path)


def test_restore_of_a_wrong_folder_says_what_to_pass(tmp_path):
    """Restoring from a folder without a checkpoint names the folder train() writes."""
    with pytest.raises(FileNotFoundError, match="checkpoint"):
        restore(tmp_path)


LEARNING_SEEDS = (0, 1, 2, 3, 4)
"""The seeds the course's default settings are validated on (README, notebook 04)."""


@pytest.mark.learning
@pytest.mark.parametrize("seed", LEARNING_SEEDS)
def test_default_settings_solve_dict_cartpole(ray_for_module, seed):
    """The learning claim: with the course defaults (full mode), every validated seed is
    solved within the env-step budget: a greedy evaluation of 20 episodes at the env's reward
    threshold (475), confirmed on 100 fresh episodes."""
    settings = DQNSettings(seed=seed)  # Full-mode budgets whatever COURSE_FAST says.
    result = train(settings, progress=False)
    try:
        assert_confirmed_solve(result)
    finally:
        result.algo.stop()
