"""Tests of course_utils.checkers.training: the checkers of notebook 04's exercises."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import FALLBACK, printed
from ray.rllib.algorithms.dqn import DQN, DQNConfig
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.utils.metrics import (
    ENV_RUNNER_RESULTS,
    EPISODE_RETURN_MEAN,
    EVALUATION_RESULTS,
    NUM_ENV_STEPS_SAMPLED,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
)

from course_utils.checkers.training import (
    CAPTURED_RESULTS,
    COMPARED_FIELDS,
    EPSILON_TARGET,
    check_dqn_config,
    check_epsilon_schedule,
    check_result_reader,
    check_updates_per_training_step,
    config_mismatches,
    epsilon_values,
    reference_epsilon_schedule,
    reference_result_reader,
    updates_per_training_step,
)
from course_utils.dqn import CourseDQN
from course_utils.envs import ENV_ID, dict_observation_space
from course_utils.models import DictDQNCatalog, configure_model
from course_utils.training import DQNSettings, build_config

# Explicit values, so the tests do not move when the course's defaults are tuned.
SETTINGS = DQNSettings(
    max_env_steps=40_000,
    minibatch_size=128,
    training_intensity=16.0,
    rollout_fragment_length=8,
    num_envs_per_env_runner=8,
    num_env_runners=0,
)


# --- Exercise 4.2 ---------------------------------------------------------------------------


def test_epsilon_values_follow_rllib_interpolation():
    values = epsilon_values([(0, 1.0), (100, 0.0)], [0, 50, 100, 1000])
    assert values.tolist() == [1.0, 0.5, 0.0, 0.0]


def test_epsilon_right_answers_pass(capsys):
    for answer in (
        [(0, 1.0), (10_000, 0.05)],
        [(0, 1.0), (5_000, 0.2), (10_000, 0.02)],
        [[0, 1.0], [1, 0.03]],
    ):
        assert check_epsilon_schedule(answer, settings=SETTINGS, exercise="Exercise 4.2") is answer
        assert printed(capsys).startswith("Exercise 4.2: correct. starts fully random")


def test_epsilon_reference_meets_the_constraints_in_any_budget(capsys):
    for budget in (1_500, 60_000):
        settings = DQNSettings(max_env_steps=budget)
        reference = reference_epsilon_schedule(settings)
        assert (
            check_epsilon_schedule(reference, settings=settings, exercise="Exercise 4.2")
            is reference
        )
        assert "correct" in printed(capsys)


def test_epsilon_none_falls_back(capsys):
    result = check_epsilon_schedule(None, settings=SETTINGS, exercise="Exercise 4.2")
    assert result == [(0, 1.0), (10_000, EPSILON_TARGET)]
    assert "not done yet" in printed(capsys)


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (0.05, "Expected a list of (env_step, epsilon) pairs"),
        ([(0, 1.0)], "at least two points"),
        ([(0, 1.0, 2.0), (10, 0.05)], "must be a pair"),
        ([(100, 1.0), (10_000, 0.05)], "first point at env step 0"),
        ([(0, 1.0), (10_000, 0.5), (5_000, 0.05)], "must increase"),
        ([(0, 0.5), (10_000, 0.05)], "Epsilon starts at 0.5"),
        ([(0, 1.0), (5_000, 0.02), (20_000, 0.04)], "goes up again"),
        ([(0, 1.0), (30_000, 0.02)], "still 0.673, above 0.05"),
        ([(0, 1.0), (10_000, 0.0)], "below the floor 0.01"),
    ],
)
def test_epsilon_mistakes_get_their_message(answer, message, capsys):
    result = check_epsilon_schedule(answer, settings=SETTINGS, exercise="Exercise 4.2")
    out = printed(capsys)
    assert "Exercise 4.2: not quite." in out and message in out and FALLBACK in out
    assert result == reference_epsilon_schedule(SETTINGS)


# --- Exercise 4.3 ---------------------------------------------------------------------------


def test_updates_match_rllib():
    # native ratio 128 / (8 x 8) = 2; 16 / 2 = 8 updates per round
    assert updates_per_training_step(SETTINGS) == 8


def test_updates_right_answer_passes(capsys):
    assert check_updates_per_training_step(8, settings=SETTINGS, exercise="Exercise 4.3") == 8
    assert printed(capsys) == (
        "Exercise 4.3: correct. 8 updates of 128 transitions after every 64 sampled: "
        "16 trained per transition sampled.\n"
    )


def test_updates_none_falls_back(capsys):
    assert check_updates_per_training_step(None, settings=SETTINGS, exercise="Exercise 4.3") == 8
    assert "not done yet" in printed(capsys)


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (16, "is training_intensity itself"),
        (1, "counts one env's fragment only"),
        (2, "RLlib's 'native ratio'"),
        (5, "5 is not what RLlib computes"),
        ("8", "Expected a number of updates"),
    ],
)
def test_updates_mistakes_get_their_message(answer, message, capsys):
    assert check_updates_per_training_step(answer, settings=SETTINGS, exercise="Exercise 4.3") == 8
    out = printed(capsys)
    assert "Exercise 4.3: not quite." in out and message in out


def test_updates_reject_settings_below_the_native_ratio():
    with pytest.raises(ValueError, match="samples 4 rounds per update"):
        updates_per_training_step(
            DQNSettings(minibatch_size=32, training_intensity=0.125, rollout_fragment_length=8)
        )


# --- Exercise 4.1 ---------------------------------------------------------------------------


def learner_chain(
    settings: DQNSettings,
    *,
    algo_class: type = CourseDQN,
    model_config: dict | None = None,
    **training_overrides,
) -> DQNConfig:
    """The chain a learner writes by hand, from the settings (not build_config's code)."""
    training = {
        "lr": settings.lr,
        "gamma": settings.gamma,
        "n_step": settings.n_step,
        "grad_clip": settings.grad_clip,
        "train_batch_size_per_learner": settings.minibatch_size,
        "training_intensity": settings.training_intensity,
        "target_network_update_freq": settings.target_network_update_freq,
        "num_steps_sampled_before_learning_starts": settings.learning_starts,
        "replay_buffer_config": {
            "type": "EpisodeReplayBuffer",
            "capacity": settings.replay_capacity,
        },
        "epsilon": [
            (0, settings.epsilon_start),
            (settings.epsilon_decay_steps, settings.epsilon_end),
        ],
        "dueling": settings.dueling,
        "double_q": settings.double_q,
    }
    if model_config is None:
        model_config = {
            "branch_hiddens": list(settings.branch_hiddens),
            "trunk_hiddens": list(settings.trunk_hiddens),
            "head_fcnet_hiddens": list(settings.head_hiddens),
        }
    return (
        DQNConfig(algo_class=algo_class)
        .environment(ENV_ID)
        .env_runners(
            num_env_runners=settings.num_env_runners,
            num_envs_per_env_runner=settings.num_envs_per_env_runner,
            rollout_fragment_length=settings.rollout_fragment_length,
        )
        .training(**(training | training_overrides))
        .rl_module(
            rl_module_spec=RLModuleSpec(catalog_class=DictDQNCatalog), model_config=model_config
        )
        .reporting(min_sample_timesteps_per_iteration=settings.steps_per_iteration)
        .debugging(seed=settings.seed)
    )


CONFIG_SETTINGS = DQNSettings()


def test_config_written_by_hand_passes(capsys):
    answer = learner_chain(CONFIG_SETTINGS)
    assert check_dqn_config(answer, exercise="Exercise 4.1", settings=CONFIG_SETTINGS) is answer
    assert printed(capsys) == (
        f"Exercise 4.1: correct. all {len(COMPARED_FIELDS)} fields and the network match "
        "build_config(settings): CourseDQN on CartPoleWithDict-v1, with the dict encoder.\n"
    )


def test_config_through_configure_model_and_equivalent_spellings_pass(capsys):
    """configure_model, list points in the schedule and a model config that leaves out the
    activations (whose defaults are the course's) build the same run."""
    settings = CONFIG_SETTINGS
    by_helper = configure_model(
        learner_chain(settings),
        dict_observation_space(),
        branch_hiddens=settings.branch_hiddens,
        trunk_hiddens=settings.trunk_hiddens,
        head_hiddens=settings.head_hiddens,
    )
    spelled = learner_chain(
        settings, epsilon=[[0, 1.0], [settings.epsilon_decay_steps, settings.epsilon_end]]
    )
    for answer in (by_helper, spelled, build_config(settings)):
        assert check_dqn_config(answer, exercise="Exercise 4.1", settings=settings) is answer
        assert "correct" in printed(capsys)


def test_config_none_falls_back_to_build_config(capsys):
    config = check_dqn_config(None, exercise="Exercise 4.1", settings=CONFIG_SETTINGS)
    assert config_mismatches(config, CONFIG_SETTINGS) == []
    assert "not done yet" in printed(capsys)


def test_config_follows_other_settings():
    """The comparison is with build_config of the settings given, e.g. RLlib's own DQN."""
    settings = DQNSettings(course_replay=False, lr=1e-3, seed=3)
    assert config_mismatches(learner_chain(settings, algo_class=DQN), settings) == []
    assert config_mismatches(learner_chain(settings), settings)[0].startswith(
        "algo_class: yours 'CourseDQN', expected 'DQN'"
    )


@pytest.mark.parametrize(
    ("answer", "messages"),
    [
        (
            lambda s: learner_chain(s, algo_class=DQN, lr=1e-3),
            [
                "2 field(s) differ",
                "algo_class: yours 'DQN', expected 'CourseDQN'",
                "DQNConfig(algo_class=CourseDQN)",
                "lr: yours 0.001, expected 0.0023 (from settings.lr); set it with .training(lr=",
            ],
        ),
        (
            lambda s: learner_chain(s, replay_buffer_config={"capacity": s.replay_capacity}),
            [
                "replay_buffer_config: yours {'type': 'PrioritizedEpisodeReplayBuffer'",
                'else "EpisodeReplayBuffer"',
            ],
        ),
        (
            lambda s: learner_chain(s).training(num_steps_sampled_before_learning_starts=0),
            [
                "num_steps_sampled_before_learning_starts: yours 0, expected 1000 (from "
                "settings.learning_starts)"
            ],
        ),
        (
            lambda s: learner_chain(s).debugging(seed=None),
            ["seed: yours None, expected 0 (from settings.seed); set it with .debugging(seed=...)"],
        ),
        (
            lambda s: learner_chain(s).env_runners(rollout_fragment_length="auto"),
            ["rollout_fragment_length: yours 'auto', expected 8", ".env_runners("],
        ),
        (
            lambda s: learner_chain(s).rl_module(rl_module_spec=RLModuleSpec()),
            ["catalog_class: yours None, expected 'DictDQNCatalog'", "RLModuleSpec(catalog_class"],
        ),
        (
            lambda s: learner_chain(
                s, model_config={"branch_hiddens": [32], "trunk_hiddens": [64]}
            ),
            [
                "the network differs from the course's",
                "model_config['trunk_hiddens']: yours [64], expected [256]",
                "configure_model",
            ],
        ),
        (
            lambda s: learner_chain(
                s,
                model_config={
                    "branch_hiddens": [32],
                    "trunk_hiddens": [256],
                    "trunk_activation": "gelu",
                },
            ),
            ["RLlib cannot build the RLModule from your config"],
        ),
        (lambda s: DQNConfig, ["That is the class DQNConfig itself"]),
        (lambda s: {"lr": s.lr}, ["Expected a DQNConfig, got dict"]),
    ],
)
def test_config_mistakes_name_each_field(answer, messages, capsys):
    config = check_dqn_config(
        answer(CONFIG_SETTINGS), exercise="Exercise 4.1", settings=CONFIG_SETTINGS
    )
    out = printed(capsys)
    assert "Exercise 4.1: not quite." in out and FALLBACK in out
    for message in messages:
        assert message in out
    assert config_mismatches(config, CONFIG_SETTINGS) == []


# --- Exercise 4.4 ---------------------------------------------------------------------------

WITH_EVALUATION, WITHOUT_EVALUATION = CAPTURED_RESULTS


def test_reader_reference_reads_the_captured_results():
    assert reference_result_reader(WITH_EVALUATION) == (2189, pytest.approx(93.666667))
    steps, greedy = reference_result_reader(WITHOUT_EVALUATION)
    assert steps == 1093 and np.isnan(greedy)


def test_reader_right_answers_pass(capsys):
    def reader(result):
        evaluation = result.get(EVALUATION_RESULTS, {}).get(ENV_RUNNER_RESULTS, {})
        return (
            result[ENV_RUNNER_RESULTS][NUM_ENV_STEPS_SAMPLED_LIFETIME],
            evaluation.get(EPISODE_RETURN_MEAN, float("nan")),
        )

    extra = [{**WITH_EVALUATION, ENV_RUNNER_RESULTS: {**WITH_EVALUATION[ENV_RUNNER_RESULTS]}}]
    for answer in (reader, reference_result_reader):
        assert check_result_reader(answer, exercise="Exercise 4.4", results=extra) is answer
        assert printed(capsys) == (
            "Exercise 4.4: correct. on your loop's results and two captured ones: the lifetime "
            "env steps, and the evaluation's greedy return or NaN where the result has none.\n"
        )


def test_reader_none_falls_back(capsys):
    assert check_result_reader(None, exercise="Exercise 4.4") is reference_result_reader
    assert "not done yet" in printed(capsys)


def _steps(result):
    return result[ENV_RUNNER_RESULTS][NUM_ENV_STEPS_SAMPLED_LIFETIME]


def _greedy(result):
    return (
        result.get(EVALUATION_RESULTS, {})
        .get(ENV_RUNNER_RESULTS, {})
        .get(EPISODE_RETURN_MEAN, float("nan"))
    )


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (
            lambda r: (_steps(r), r[ENV_RUNNER_RESULTS][EPISODE_RETURN_MEAN]),
            "is the training episodes' mean return",
        ),
        (
            lambda r: (_steps(r), r[EVALUATION_RESULTS][ENV_RUNNER_RESULTS][EPISODE_RETURN_MEAN]),
            "no result[EVALUATION_RESULTS]: return math.nan",
        ),
        (
            lambda r: (_steps(r), _greedy(r) if EVALUATION_RESULTS in r else 0.0),
            "there is none to read: return math.nan",
        ),
        (
            lambda r: (r[ENV_RUNNER_RESULTS][NUM_ENV_STEPS_SAMPLED], _greedy(r)),
            "is this iteration's count (NUM_ENV_STEPS_SAMPLED)",
        ),
        (
            lambda r: (
                r.get(EVALUATION_RESULTS, r)[ENV_RUNNER_RESULTS][NUM_ENV_STEPS_SAMPLED_LIFETIME],
                _greedy(r),
            ),
            "counts the evaluation's env steps",
        ),
        (lambda r: (_greedy(r), _steps(r)), "the wrong way round"),
        (lambda r: {"steps": _steps(r)}, "expected a pair (env_steps, greedy_return)"),
        (lambda r: (str(_steps(r)), _greedy(r)), "both should be numbers"),
        (lambda r: r.missing, "raised AttributeError"),
        (42, "Expected a function"),
    ],
)
def test_reader_mistakes_get_their_message(answer, message, capsys):
    reader = check_result_reader(answer, exercise="Exercise 4.4")
    out = printed(capsys)
    assert "Exercise 4.4: not quite." in out and message in out and FALLBACK in out
    assert reader is reference_result_reader
