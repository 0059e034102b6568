"""Checkers of notebook 04 (training DQN): an epsilon schedule, an update count, greedy actions.

- :func:`check_epsilon_schedule`: Exercise 4.1, an RLlib epsilon schedule under constraints.
- :func:`check_updates_per_training_step`: Exercise 4.2, what ``training_intensity`` implies.
- :func:`check_greedy_actions`: Exercise 4.3, the greedy action from a batch of Q-values.
"""

from __future__ import annotations

import itertools
import math
import numbers
from collections.abc import Callable
from typing import Any

import numpy as np
from ray.rllib.utils.schedules.scheduler import Scheduler

from course_utils.checkers.base import ExerciseError, checked, describe, require
from course_utils.training import DQNSettings, build_config

# --- Exercise 4.1: an epsilon schedule ------------------------------------------------------

EPSILON_FLOOR = 0.01
"""Exercise 4.1: epsilon must never fall below this (some exploration is always kept)."""
EPSILON_TARGET = 0.05
"""Exercise 4.1: epsilon must be at most this by :data:`DECAY_FRACTION` of the budget."""
DECAY_FRACTION = 0.25
"""Exercise 4.1: the share of ``max_env_steps`` by which epsilon must be down to the target."""


def epsilon_values(schedule: Any, timesteps: Any) -> np.ndarray:
    """Epsilon at each timestep, as RLlib's ``Scheduler`` computes it from ``schedule``.

    Raises:
        ValueError: If RLlib rejects the schedule's format.
    """
    Scheduler.validate(
        fixed_value_or_schedule=schedule, setting_name="epsilon", description="epsilon"
    )
    scheduler = Scheduler(schedule, framework="torch")
    return np.array([scheduler.update(int(t)) for t in timesteps], dtype=float)


def reference_epsilon_schedule(settings: DQNSettings) -> list[tuple[int, float]]:
    """A schedule meeting Exercise 4.1's constraints: 1.0 down to 0.05, then kept there."""
    decay_end = max(1, int(DECAY_FRACTION * settings.max_env_steps))
    return [(0, 1.0), (decay_end, EPSILON_TARGET)]


def check_epsilon_schedule(
    answer: Any, *, exercise: str, settings: DQNSettings
) -> list[tuple[int, float]]:
    """Exercise 4.1: an epsilon schedule in RLlib's format that meets three constraints.

    The schedule is a list of ``(env_step, epsilon)`` pairs (RLlib interpolates linearly and
    keeps the last value). It must start fully random (1.0 at step 0), never increase, be
    down to at most :data:`EPSILON_TARGET` by ``DECAY_FRACTION * settings.max_env_steps``, and
    never go below :data:`EPSILON_FLOOR`. The values are computed by RLlib's own
    ``Scheduler``, so a schedule RLlib would reject is rejected here too.

    Args:
        answer: The learner's schedule, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 4.1"``.
        settings: The run's settings; the deadline is a share of their ``max_env_steps``.

    Returns:
        The answer if right, else :func:`reference_epsilon_schedule`.
    """
    deadline = max(1, int(DECAY_FRACTION * settings.max_env_steps))

    def check(schedule: Any) -> str:
        require(
            isinstance(schedule, list | tuple)
            and all(isinstance(pair, list | tuple) for pair in schedule),
            f"Expected a list of (env_step, epsilon) pairs, got {describe(schedule)}. Hint: "
            "[(0, 1.0), (some_step, 0.05)].",
        )
        require(
            len(schedule) >= 2,
            "A schedule needs at least two points (a start and an end); one value alone would "
            "be a constant epsilon. Hint: [(0, 1.0), (some_step, 0.05)].",
        )
        require(
            all(len(pair) == 2 for pair in schedule),
            f"Every point must be a pair (env_step, epsilon); got {schedule!r}.",
        )
        steps = [pair[0] for pair in schedule]
        require(
            steps[0] == 0,
            f"RLlib requires the first point at env step 0; yours starts at {steps[0]!r}.",
        )
        require(
            all(b > a for a, b in itertools.pairwise(steps)),
            f"The env steps {steps} must increase from point to point.",
        )
        try:
            probe = np.unique(
                np.concatenate(
                    [np.linspace(0, 2 * settings.max_env_steps, 201).round(), steps, [deadline]]
                )
            )
            values = epsilon_values(list(schedule), probe)
        except (ValueError, TypeError, AssertionError) as error:
            raise ExerciseError(
                f"RLlib cannot use this schedule ({type(error).__name__}: {error})."
            ) from error
        require(
            math.isclose(values[0], 1.0),
            f"Epsilon starts at {values[0]:g}; before the network knows anything the agent "
            "should act fully at random. Hint: the first point is (0, 1.0).",
        )
        require(
            bool(np.all(np.diff(values) <= 1e-12)),
            "Epsilon goes up again at some point; exploration should only decrease as the "
            "Q-values become trustworthy.",
        )
        at_deadline = float(values[probe == deadline][0])
        require(
            at_deadline <= EPSILON_TARGET + 1e-9,
            f"At env step {deadline} (a quarter of max_env_steps={settings.max_env_steps}) "
            f"epsilon is still {at_deadline:.3f}, above {EPSILON_TARGET}. Hint: reach "
            f"{EPSILON_TARGET} earlier, e.g. at int(0.25 * settings.max_env_steps).",
        )
        lowest = float(values.min())
        require(
            lowest >= EPSILON_FLOOR - 1e-9,
            f"Epsilon falls to {lowest:g}, below the floor {EPSILON_FLOOR}: with no "
            "exploration at all, the agent stops seeing the states that would correct its "
            f"mistakes. Hint: end at a value between {EPSILON_FLOOR} and {EPSILON_TARGET}.",
        )
        return (
            f"starts fully random, is down to <= {EPSILON_TARGET} by a quarter of the budget "
            f"and never drops below {EPSILON_FLOOR}."
        )

    return checked(exercise, answer, check, lambda: reference_epsilon_schedule(settings))


# --- Exercise 4.2: updates per training step -------------------------------------------------


def updates_per_training_step(settings: DQNSettings) -> int:
    """Learner updates DQN runs after each sampling round, as RLlib 2.61 computes them.

    Uses RLlib's own ``calculate_rr_weights`` on the config built from ``settings``.

    Raises:
        ValueError: If the settings make RLlib sample several rounds per update instead
            (``training_intensity`` below the native ratio), which the exercise excludes.
    """
    from ray.rllib.algorithms.dqn.dqn import calculate_rr_weights

    store_weight, train_weight = calculate_rr_weights(build_config(settings))
    if store_weight != 1:
        raise ValueError(
            f"With these settings RLlib samples {store_weight} rounds per update; the exercise "
            "assumes training_intensity of at least train_batch_size / sampled_per_round."
        )
    return int(train_weight)


def sampled_per_round(settings: DQNSettings) -> int:
    """Env steps one sampling round adds to the replay buffer (all envs of all runners)."""
    runners = max(settings.num_env_runners, 1)
    return settings.rollout_fragment_length * settings.num_envs_per_env_runner * runners


def check_updates_per_training_step(answer: Any, *, exercise: str, settings: DQNSettings) -> int:
    """Exercise 4.2: the learner updates per DQN training step implied by the settings.

    Args:
        answer: The learner's count, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 4.2"``.
        settings: The run's settings, from which RLlib computes the count.

    Returns:
        The answer if right, else the count RLlib computes.
    """
    expected = updates_per_training_step(settings)
    per_round = sampled_per_round(settings)
    intensity = settings.training_intensity
    batch = settings.train_batch_size

    def check(count: Any) -> str:
        require(
            isinstance(count, numbers.Real) and not isinstance(count, bool),
            f"Expected a number of updates, got {describe(count)}.",
        )
        require(
            not (count == intensity and intensity != expected),
            f"{count:g} is training_intensity itself: a ratio of transitions (trained on per "
            "transition sampled), not a number of updates. Each update trains on "
            "train_batch_size transitions.",
        )
        per_fragment = round(intensity * settings.rollout_fragment_length / batch)
        require(
            not (count == per_fragment and per_fragment != expected),
            f"{count:g} counts one env's fragment only: in one round every one of the "
            f"num_envs_per_env_runner={settings.num_envs_per_env_runner} envs steps "
            "rollout_fragment_length times.",
        )
        require(
            not (count == round(batch / per_round) and round(batch / per_round) != expected),
            f"{count:g} is train_batch_size / sampled-per-round, RLlib's 'native ratio' (the "
            "replay of one update per round). training_intensity asks for more: updates = "
            "training_intensity / native ratio.",
        )
        require(
            math.isclose(float(count), expected),
            f"{count:g} is not what RLlib computes. Hint: one round samples "
            "rollout_fragment_length x num_envs_per_env_runner transitions (one runner, the "
            "local one); the learner must replay training_intensity times as many, "
            "train_batch_size per update.",
        )
        return (
            f"{expected} updates of {batch} transitions after every {per_round} sampled: "
            f"{expected * batch // per_round} trained per transition sampled."
        )

    result = checked(exercise, answer, check, lambda: expected)
    return int(result)


# --- Exercise 4.3: greedy actions --------------------------------------------------------------


def _reference_greedy(q_values: np.ndarray) -> np.ndarray:
    return np.asarray(q_values).argmax(axis=-1)


def check_greedy_actions(
    answer: Callable[[np.ndarray], Any] | None, *, exercise: str
) -> Callable[[np.ndarray], np.ndarray]:
    """Exercise 4.3: a function from Q-values of shape ``(batch, actions)`` to greedy actions.

    Tries the function on crafted batches (2 and 3 actions, a batch of one, negative
    Q-values) and names the usual slips: the wrong axis, argmin, returning the values
    instead of the actions, floats instead of integers.

    Args:
        answer: The learner's function, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 4.3"``.

    Returns:
        The answer if right, else ``lambda q: q.argmax(axis=-1)``.
    """
    cases = [
        np.array([[1.0, 2.0], [3.0, -1.0], [0.5, 0.25], [-2.0, -1.0], [0.0, 4.0]]),
        np.array([[0.1, 0.9, 0.3], [2.0, -1.0, 1.5]]),
        np.array([[-3.0, -5.0]]),
    ]

    def check(function: Any) -> str:
        require(
            callable(function),
            f"Expected a function q_values -> actions, got {describe(function)}.",
        )
        for q_values in cases:
            expected = q_values.argmax(axis=-1)
            try:
                actions = function(q_values.copy())
            except Exception as error:  # the learner's function: report whatever it raises
                raise ExerciseError(
                    f"Calling it on Q-values of shape {q_values.shape} raised "
                    f"{type(error).__name__}: {error}"
                ) from error
            actions = np.asarray(actions)
            shape = q_values.shape
            if actions.shape == (shape[1],) and shape[0] != shape[1]:
                raise ExerciseError(
                    f"For Q-values of shape {shape} it returns shape {actions.shape}: one "
                    "entry per action. The argmax runs over the actions, the last axis: "
                    "argmax(axis=-1)."
                )
            require(
                actions.shape == (shape[0],),
                f"For Q-values of shape {shape} it returns shape {actions.shape}; expected "
                f"one action per row, shape ({shape[0]},).",
            )
            if np.array_equal(actions, q_values.argmin(axis=-1)):
                raise ExerciseError(
                    "It picks the action with the LOWEST Q-value; greedy means the highest."
                )
            if np.allclose(actions, q_values.max(axis=-1)) and not np.array_equal(
                actions, expected
            ):
                raise ExerciseError(
                    "It returns the largest Q-value of each row, not the action that has it. "
                    "Hint: argmax, not max."
                )
            require(
                np.issubdtype(actions.dtype, np.integer),
                f"The actions have dtype {actions.dtype}; env.step expects integer actions.",
            )
            require(
                np.array_equal(actions, expected),
                f"For Q-values {q_values.tolist()} it returns {actions.tolist()}, expected "
                f"{expected.tolist()}.",
            )
        return "one integer action per row, the one with the highest Q-value."

    return checked(exercise, answer, check, lambda: _reference_greedy)
