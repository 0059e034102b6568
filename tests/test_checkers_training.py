"""Tests of course_utils.checkers.training: the checkers of notebook 04's exercises."""

from __future__ import annotations

import numpy as np
import pytest

from course_utils.checkers.training import (
    EPSILON_TARGET,
    check_epsilon_schedule,
    check_greedy_actions,
    check_updates_per_training_step,
    epsilon_values,
    reference_epsilon_schedule,
    updates_per_training_step,
)
from course_utils.training import DQNSettings

# Explicit values, so the tests do not move when the course's defaults are tuned.
SETTINGS = DQNSettings(
    max_env_steps=40_000,
    train_batch_size=128,
    training_intensity=16.0,
    rollout_fragment_length=8,
    num_envs_per_env_runner=8,
    num_env_runners=0,
)
FALLBACK = "The notebook goes on with the reference solution"


def printed(capsys) -> str:
    return capsys.readouterr().out


# --- Exercise 4.1 ---------------------------------------------------------------------------


def test_epsilon_values_follow_rllib_interpolation():
    values = epsilon_values([(0, 1.0), (100, 0.0)], [0, 50, 100, 1000])
    assert values.tolist() == [1.0, 0.5, 0.0, 0.0]


def test_epsilon_right_answers_pass(capsys):
    for answer in (
        [(0, 1.0), (10_000, 0.05)],
        [(0, 1.0), (5_000, 0.2), (10_000, 0.02)],
        [[0, 1.0], [1, 0.03]],
    ):
        assert check_epsilon_schedule(answer, settings=SETTINGS, exercise="Exercise 4.1") is answer
        assert printed(capsys).startswith("Exercise 4.1: correct. starts fully random")


def test_epsilon_reference_meets_the_constraints_in_any_budget(capsys):
    for budget in (1_500, 60_000):
        settings = DQNSettings(max_env_steps=budget)
        reference = reference_epsilon_schedule(settings)
        assert (
            check_epsilon_schedule(reference, settings=settings, exercise="Exercise 4.1")
            is reference
        )
        assert "correct" in printed(capsys)


def test_epsilon_none_falls_back(capsys):
    result = check_epsilon_schedule(None, settings=SETTINGS, exercise="Exercise 4.1")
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
    result = check_epsilon_schedule(answer, settings=SETTINGS, exercise="Exercise 4.1")
    out = printed(capsys)
    assert "Exercise 4.1: not quite." in out and message in out and FALLBACK in out
    assert result == reference_epsilon_schedule(SETTINGS)


# --- Exercise 4.2 ---------------------------------------------------------------------------


def test_updates_match_rllib():
    # native ratio 128 / (8 x 8) = 2; 16 / 2 = 8 updates per round
    assert updates_per_training_step(SETTINGS) == 8


def test_updates_right_answer_passes(capsys):
    assert check_updates_per_training_step(8, settings=SETTINGS, exercise="Exercise 4.2") == 8
    assert printed(capsys) == (
        "Exercise 4.2: correct. 8 updates of 128 transitions after every 64 sampled: "
        "16 trained per transition sampled.\n"
    )


def test_updates_none_falls_back(capsys):
    assert check_updates_per_training_step(None, settings=SETTINGS, exercise="Exercise 4.2") == 8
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
    assert check_updates_per_training_step(answer, settings=SETTINGS, exercise="Exercise 4.2") == 8
    out = printed(capsys)
    assert "Exercise 4.2: not quite." in out and message in out


def test_updates_reject_settings_below_the_native_ratio():
    with pytest.raises(ValueError, match="samples 4 rounds per update"):
        updates_per_training_step(
            DQNSettings(train_batch_size=32, training_intensity=0.125, rollout_fragment_length=8)
        )


# --- Exercise 4.3 ---------------------------------------------------------------------------


def test_greedy_right_answers_pass(capsys):
    for answer in (lambda q: q.argmax(axis=-1), lambda q: np.argmax(q, axis=1).tolist()):
        assert check_greedy_actions(answer, exercise="Exercise 4.3") is answer
        assert printed(capsys) == (
            "Exercise 4.3: correct. one integer action per row, the one with the highest Q-value.\n"
        )


def test_greedy_none_falls_back_to_argmax(capsys):
    greedy = check_greedy_actions(None, exercise="Exercise 4.3")
    assert greedy(np.array([[0.0, 1.0], [2.0, 1.0]])).tolist() == [1, 0]
    assert "not done yet" in printed(capsys)


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (lambda q: q.argmax(axis=0), "The argmax runs over the actions"),
        (lambda q: q.argmin(axis=-1), "LOWEST Q-value"),
        (lambda q: q.max(axis=-1), "not the action that has it"),
        (lambda q: q.argmax(axis=-1).astype(float), "env.step expects integer actions"),
        (lambda q: q.argmax(), "expected one action per row"),
        (lambda q: np.zeros(len(q), dtype=int), "expected [1, 0, 0, 1, 1]"),
        (lambda q: q["obs"], "raised IndexError"),
        (np.array([0, 1]), "Expected a function"),
    ],
)
def test_greedy_mistakes_get_their_message(answer, message, capsys):
    greedy = check_greedy_actions(answer, exercise="Exercise 4.3")
    out = printed(capsys)
    assert "Exercise 4.3: not quite." in out and message in out
    assert greedy is not answer
