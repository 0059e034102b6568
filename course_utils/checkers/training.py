"""Checkers of notebook 04 (training DQN): Exercises 4.1 (the ``DQNConfig`` chain), 4.2 (an
epsilon schedule), 4.3 (updates per training step) and 4.4 (reading a result dict)."""

from __future__ import annotations

import dataclasses
import itertools
import math
import numbers
from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.algorithms.dqn import DQNConfig
from ray.rllib.algorithms.dqn.dqn import calculate_rr_weights
from ray.rllib.algorithms.dqn.dqn_learner import QF_LOSS_KEY
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
from ray.rllib.utils.metrics import (
    ENV_RUNNER_RESULTS,
    EPISODE_LEN_MEAN,
    EPISODE_RETURN_MAX,
    EPISODE_RETURN_MEAN,
    EVALUATION_RESULTS,
    LEARNER_RESULTS,
    NUM_ENV_STEPS_SAMPLED,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
    NUM_EPISODES,
    NUM_MODULE_STEPS_TRAINED_LIFETIME,
)
from ray.rllib.utils.schedules.scheduler import Scheduler

from course_utils.checkers.base import (
    ExerciseError,
    checked,
    describe,
    difference_line,
    known_slip,
    require,
    run_learner,
)
from course_utils.models import module_of_config
from course_utils.settings import ConfigEntry
from course_utils.training import DQN_CONFIG, DQNSettings, build_config

# --- Exercise 4.1: the DQNConfig chain -------------------------------------------------------


class Field(NamedTuple):
    """An attribute of a built ``DQNConfig``, where its value comes from, the call that sets it."""

    name: str
    read: Callable[[AlgorithmConfig], Any]
    source: str
    fix: str


def _table_field(entry: ConfigEntry) -> Field:
    sources = ", ".join(f"settings.{name}" for name in entry.settings)
    return Field(
        entry.argument, entry.read, f"from {sources}", f".{entry.method}({entry.argument}=...)"
    )


COMPARED_FIELDS = (
    Field(
        "algo_class",
        lambda config: config.algo_class,
        "from settings.course_replay: True CourseDQN, False DQN",
        "DQNConfig(algo_class=CourseDQN)",
    ),
    *(_table_field(entry) for entry in DQN_CONFIG),
    Field("env_config", lambda c: c.env_config, "nothing: the default {}", ".environment(...)"),
    Field(
        "catalog_class",
        lambda config: config.rl_module_spec.catalog_class,
        "the course's dict model, settings.flatten False",
        ".rl_module(rl_module_spec=RLModuleSpec(catalog_class=DictDQNCatalog), ...)",
    ),
)
"""What :func:`check_dqn_config` compares: the algorithm class, every row of ``DQN_CONFIG`` and
the catalog, in the order of the chain; then the network the model config builds."""

FIELD_NOTES = {
    "replay_buffer_config": '"type" is "PrioritizedEpisodeReplayBuffer" only if '
    'settings.prioritized_replay, else "EpisodeReplayBuffer" (RLlib\'s default is the '
    "prioritized one, so leaving out the type keeps it)",
}
"""Advice added to a field's line when it differs."""

# The networks are only comparable once they read the same env through the same catalog.
MODEL_PREREQUISITES = ("env", "env_config", "catalog_class")

# Keys RLlib copies from training(...) into config.model_config, so compared as fields.
MODEL_KEYS_COMPARED_ALONE = ("double_q", "dueling", "epsilon")


def _plain(value: Any) -> Any:
    """A value as the messages show and compare it: a class by its name, sequences as lists
    (RLlib takes the schedule ``[[0, 1.0], ...]`` as it takes ``[(0, 1.0), ...]``)."""
    if isinstance(value, type):
        return value.__name__
    if isinstance(value, list | tuple):
        return [_plain(item) for item in value]
    return value


def _model_config(config: AlgorithmConfig) -> dict[str, Any]:
    return {
        key: _plain(value)
        for key, value in config.model_config.items()
        if key not in MODEL_KEYS_COMPARED_ALONE
    }


def _model_mismatch(answer: AlgorithmConfig, expected: AlgorithmConfig) -> str | None:
    """Why the answer's network differs from the course's, or None if it does not."""
    try:
        mine = module_of_config(answer)
    except Exception as error:  # RLlib and the catalog raise many types for a bad model.
        return (
            f"RLlib cannot build the RLModule from your config ({type(error).__name__}: "
            f"{error}). Hint: .rl_module(rl_module_spec=RLModuleSpec(catalog_class="
            "DictDQNCatalog), model_config={...}), or course_utils.models.configure_model."
        )
    # Networks, not model configs, are compared: one that leaves out a default builds the same.
    if str(mine) == str(module_of_config(expected)):
        return None
    # Keys the answer leaves out read as RLlib's defaults, as the catalog reads them.
    defaults = dataclasses.asdict(DefaultModelConfig())
    ours, yours = _model_config(expected), _model_config(answer)
    known = defaults | ours
    changed = [
        f"model_config[{key!r}]: yours {value!r}, expected "
        + (repr(ours[key]) if key in ours else "no such key")
        for key, value in yours.items()
        if key not in known or value != known[key]
    ]
    missing = [
        f"model_config[{key!r}]: not set in yours, expected {value!r}"
        for key, value in ours.items()
        if key not in yours and (key not in defaults or value != defaults[key])
    ]
    listed = "; ".join(changed or missing) or "the model configs match, but the networks do not"
    return (
        f"the network differs from the course's: {listed}. Hint: model_config takes "
        "branch_hiddens and trunk_hiddens (the dict encoder's widths) and head_fcnet_hiddens "
        "(DQN's heads, from settings.head_hiddens), all as lists; "
        "configure_model(config, dict_observation_space(), branch_hiddens=..., "
        "trunk_hiddens=..., head_hiddens=...) writes them for you."
    )


def config_mismatches(answer: AlgorithmConfig, settings: DQNSettings) -> list[str]:
    """One line per field where ``answer`` differs from ``build_config(settings)``, then one
    for the network; empty if the two configs train the same run."""
    expected = build_config(settings)
    lines, differing = [], set()
    for field in COMPARED_FIELDS:
        try:
            yours = _plain(field.read(answer))
        except Exception as error:  # a half-built config can fail to report a field
            yours = f"(unreadable: {type(error).__name__}: {error})"
        ours = _plain(field.read(expected))
        if yours != ours:
            line = difference_line(field.name, yours, ours, source=field.source, fix=field.fix)
            note = FIELD_NOTES.get(field.name)
            lines.append(f"{line}. {note}" if note else line)
            differing.add(field.name)
    if differing.isdisjoint(MODEL_PREREQUISITES):
        problem = _model_mismatch(answer, expected)
        if problem is not None:
            lines.append(problem)
    return lines


def check_dqn_config(answer: Any, *, exercise: str, settings: DQNSettings) -> AlgorithmConfig:
    """Exercise 4.1: the ``DQNConfig()`` chain for ``settings``, as ``build_config`` writes it."""

    def check(config: Any) -> str:
        if isinstance(config, type) and issubclass(config, AlgorithmConfig):
            raise ExerciseError(
                f"That is the class {config.__name__} itself; the chain starts with an "
                "instance: DQNConfig(algo_class=...).environment(...)..."
            )
        require(
            not isinstance(config, Algorithm),
            "That is a built Algorithm (from build_algo()); the exercise asks for the config "
            "it is built from: leave out .build_algo().",
        )
        require(
            isinstance(config, DQNConfig),
            f"Expected a DQNConfig, got {describe(config)}. Hint: start the chain with "
            "DQNConfig(algo_class=CourseDQN) and end it with the last call's result.",
        )
        lines = config_mismatches(config, settings)
        require(
            not lines,
            f"{len(lines)} field(s) differ from build_config(settings):\n- " + "\n- ".join(lines),
        )
        return (
            f"all {len(COMPARED_FIELDS)} fields and the network match build_config(settings): "
            f"{config.algo_class.__name__} on {config.env}, with the dict encoder."
        )

    return checked(exercise, answer, check, lambda: build_config(settings))


# --- Exercise 4.2: an epsilon schedule ------------------------------------------------------

# Exercise 4.2's constraints: epsilon is down to EPSILON_TARGET by DECAY_FRACTION of
# max_env_steps, and never below EPSILON_FLOOR (some exploration is always kept).
EPSILON_FLOOR = 0.01
EPSILON_TARGET = 0.05
DECAY_FRACTION = 0.25


def epsilon_values(schedule: Any, timesteps: Any) -> np.ndarray:
    """Epsilon at each timestep, as RLlib's ``Scheduler`` computes it from ``schedule``; raises
    ``ValueError`` if RLlib rejects the schedule's format."""
    Scheduler.validate(
        fixed_value_or_schedule=schedule, setting_name="epsilon", description="epsilon"
    )
    scheduler = Scheduler(schedule, framework="torch")
    return np.array([scheduler.update(int(t)) for t in timesteps], dtype=float)


def reference_epsilon_schedule(settings: DQNSettings) -> list[tuple[int, float]]:
    """Exercise 4.2's reference: 1.0 down to 0.05 by a quarter of the budget, then kept there."""
    return [(0, 1.0), (max(1, int(DECAY_FRACTION * settings.max_env_steps)), EPSILON_TARGET)]


def check_epsilon_schedule(
    answer: Any, *, exercise: str, settings: DQNSettings
) -> list[tuple[int, float]]:
    """Exercise 4.2: ``(env_step, epsilon)`` pairs from 1.0 down, within the constraints above,
    read by RLlib's own ``Scheduler`` (so a schedule RLlib rejects is rejected here too)."""
    deadline = reference_epsilon_schedule(settings)[1][0]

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
        probe = np.linspace(0, 2 * settings.max_env_steps, 201).round()
        probe = np.unique(np.concatenate([probe, steps, [deadline]]))
        failure = "RLlib cannot use this schedule ({error})."
        values = run_learner(epsilon_values, list(schedule), probe, failure=failure)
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
        require(
            values.min() >= EPSILON_FLOOR - 1e-9,
            f"Epsilon falls to {values.min():g}, below the floor {EPSILON_FLOOR}: with no "
            "exploration at all, the agent stops seeing the states that would correct its "
            f"mistakes. Hint: end at a value between {EPSILON_FLOOR} and {EPSILON_TARGET}.",
        )
        return (
            f"starts fully random, is down to <= {EPSILON_TARGET} by a quarter of the budget "
            f"and never drops below {EPSILON_FLOOR}."
        )

    return checked(exercise, answer, check, lambda: reference_epsilon_schedule(settings))


# --- Exercise 4.3: updates per training step -------------------------------------------------


def sampled_per_training_step(settings: DQNSettings) -> int:
    """Env steps one sampling round collects: every remote env runner's envs, else the local
    one's (RLlib's ``synchronous_parallel_sample`` samples locally only without remote ones)."""
    runners = max(settings.num_env_runners, 1)
    return runners * settings.num_envs_per_env_runner * settings.rollout_fragment_length


def updates_per_training_step(settings: DQNSettings) -> int:
    """Learner updates DQN runs after each sampling round, by RLlib's ``calculate_rr_weights``.

    Raises ``ValueError`` if RLlib samples several rounds per update instead (a
    ``training_intensity`` below the native ratio), which the exercise excludes.
    """
    store_weight, train_weight = calculate_rr_weights(build_config(settings))
    if store_weight != 1:
        raise ValueError(
            f"With these settings RLlib samples {store_weight} rounds per update; the exercise "
            "assumes training_intensity of at least minibatch_size / sampled_per_training_step."
        )
    return int(train_weight)


def check_updates_per_training_step(answer: Any, *, exercise: str, settings: DQNSettings) -> int:
    """Exercise 4.3: the learner updates per DQN training step implied by the settings."""
    expected = updates_per_training_step(settings)
    per_round = sampled_per_training_step(settings)
    intensity, batch = settings.training_intensity, settings.minibatch_size
    slips = [
        (
            intensity,
            "is training_intensity itself: a ratio of transitions (trained on per transition "
            "sampled), not a number of updates. Each update trains on minibatch_size "
            "transitions.",
        ),
        (
            round(intensity * settings.rollout_fragment_length / batch),
            "counts one env's fragment only: in one round every one of the "
            f"num_envs_per_env_runner={settings.num_envs_per_env_runner} envs steps "
            "rollout_fragment_length times.",
        ),
        (
            round(batch / per_round),
            "is minibatch_size / sampled-per-round, RLlib's 'native ratio' (the replay of one "
            "update per round). training_intensity asks for more: updates = "
            "training_intensity / native ratio.",
        ),
    ]

    def check(count: Any) -> str:
        require(
            isinstance(count, numbers.Real) and not isinstance(count, bool),
            f"Expected a number of updates, got {describe(count)}.",
        )
        hint = known_slip(count, expected, slips) or (
            "is not what RLlib computes. Hint: one round samples rollout_fragment_length x "
            "num_envs_per_env_runner transitions (one runner, the local one); the learner must "
            "replay training_intensity times as many, minibatch_size per update."
        )
        require(math.isclose(count, expected), f"{count:g} {hint}")
        return (
            f"{expected} updates of {batch} transitions after every {per_round} sampled: "
            f"{expected * batch // per_round} trained per transition sampled."
        )

    return int(checked(exercise, answer, check, lambda: expected))


# --- Exercise 4.4: reading a result dict -------------------------------------------------------


def _evaluation(result: Mapping[str, Any]) -> Mapping[str, Any]:
    """The evaluation's env runner metrics; empty for an iteration that did not evaluate."""
    return result.get(EVALUATION_RESULTS, {}).get(ENV_RUNNER_RESULTS, {})


def reference_result_reader(result: Mapping[str, Any]) -> tuple[int, float]:
    """Exercise 4.4's reference: lifetime env steps and the greedy evaluation's mean return,
    NaN when the result holds no evaluation."""
    steps = int(result[ENV_RUNNER_RESULTS][NUM_ENV_STEPS_SAMPLED_LIFETIME])
    return steps, float(_evaluation(result).get(EPISODE_RETURN_MEAN, math.nan))


def _runner_metrics(
    return_mean: float, return_max: float, episodes: int, steps: int, lifetime: int
) -> dict[str, Any]:
    """An env runner group's metrics in a result dict, those the checker reads."""
    return {
        EPISODE_RETURN_MEAN: return_mean,
        EPISODE_RETURN_MAX: return_max,
        EPISODE_LEN_MEAN: return_mean,  # CartPole: one reward per step
        NUM_EPISODES: episodes,
        NUM_ENV_STEPS_SAMPLED: steps,
        NUM_ENV_STEPS_SAMPLED_LIFETIME: lifetime,
    }


CAPTURED_RESULTS = (
    {
        ENV_RUNNER_RESULTS: _runner_metrics(42.895833, 84.0, 11, 549, 2189),
        NUM_ENV_STEPS_SAMPLED_LIFETIME: 2189.0,
        LEARNER_RESULTS: {
            DEFAULT_MODULE_ID: {QF_LOSS_KEY: 4.837812, NUM_MODULE_STEPS_TRAINED_LIFETIME: 54720.0}
        },
        EVALUATION_RESULTS: {ENV_RUNNER_RESULTS: _runner_metrics(93.666667, 97.0, 3, 774, 774)},
    },
    {
        ENV_RUNNER_RESULTS: _runner_metrics(18.89375, 42.0, 29, 547, 1093),
        NUM_ENV_STEPS_SAMPLED_LIFETIME: 1093.0,
        LEARNER_RESULTS: {
            DEFAULT_MODULE_ID: {QF_LOSS_KEY: 1.199475, NUM_MODULE_STEPS_TRAINED_LIFETIME: 19648.0}
        },
    },
)
"""Two ``algo.train()`` results of the course's config in fast mode, cut to the metrics that
matter here (values as RLlib 2.61 reported them, rounded): the 4th iteration of a run with
``.evaluation(evaluation_interval=2, ...)``, which evaluated in it, and the 2nd of a run
without evaluation, whose result has no ``EVALUATION_RESULTS`` at all."""

NO_EVALUATION = (
    "On a result without evaluation it raised {error}. An iteration that does not evaluate (or "
    "a config without .evaluation(...)) has no result[EVALUATION_RESULTS]: return math.nan as "
    "the greedy return then, e.g. with .get(EVALUATION_RESULTS, {})."
)


def _check_reading(pair: Any, result: Mapping[str, Any]) -> None:
    """Raises an :class:`ExerciseError` naming the slip unless ``pair`` reads ``result``."""
    require(
        isinstance(pair, tuple | list) and len(pair) == 2,
        f"It returned {describe(pair)}; expected a pair (env_steps, greedy_return).",
    )
    steps, greedy = pair
    require(
        isinstance(steps, numbers.Real) and isinstance(greedy, numbers.Real),
        f"It returned ({steps!r}, {greedy!r}); both should be numbers (the greedy return NaN "
        "when there is no evaluation).",
    )
    want_steps, want_greedy = reference_result_reader(result)
    require(
        not (math.isclose(steps, want_greedy) and math.isclose(greedy, want_steps)),
        "The pair is the wrong way round: (env_steps, greedy_return).",
    )
    runners, evaluation = result[ENV_RUNNER_RESULTS], _evaluation(result)
    evaluation_steps = (
        "counts the evaluation's env steps; training's are "
        "result[ENV_RUNNER_RESULTS][NUM_ENV_STEPS_SAMPLED_LIFETIME]."
    )
    step_slips = [
        (
            runners[NUM_ENV_STEPS_SAMPLED],
            "is this iteration's count (NUM_ENV_STEPS_SAMPLED); the run's total so far is "
            f"NUM_ENV_STEPS_SAMPLED_LIFETIME ({want_steps}).",
        ),
        *(
            (evaluation[key], evaluation_steps)
            for key in (NUM_ENV_STEPS_SAMPLED, NUM_ENV_STEPS_SAMPLED_LIFETIME)
            if evaluation.get(key) is not None
        ),
    ]
    hint = known_slip(steps, want_steps, step_slips) or (
        f"is not the run's total {want_steps}: "
        "result[ENV_RUNNER_RESULTS][NUM_ENV_STEPS_SAMPLED_LIFETIME]."
    )
    require(steps == want_steps, f"env_steps {steps!r} {hint}")
    if math.isnan(want_greedy):
        require(
            math.isnan(greedy),
            f"For a result without evaluation it returned {greedy!r} as the greedy return; "
            "there is none to read: return math.nan (train() and the history use NaN for 'not "
            "evaluated').",
        )
        return
    training_return = (
        runners[EPISODE_RETURN_MEAN],
        "is the training episodes' mean return, played with epsilon-greedy exploration "
        "(result[ENV_RUNNER_RESULTS]); the greedy one is under "
        "result[EVALUATION_RESULTS][ENV_RUNNER_RESULTS].",
    )
    hint = known_slip(greedy, want_greedy, [training_return]) or (
        f"is not the greedy return {want_greedy:.3f}: "
        "result[EVALUATION_RESULTS][ENV_RUNNER_RESULTS][EPISODE_RETURN_MEAN]."
    )
    require(math.isclose(greedy, want_greedy), f"{greedy!r} {hint}")


def check_result_reader(
    answer: Any, *, exercise: str, results: Sequence[Mapping[str, Any]] = ()
) -> Callable[[Mapping[str, Any]], tuple[int, float]]:
    """Exercise 4.4: a function ``result -> (env_steps, greedy_return)`` for ``algo.train()``,
    tried on ``results`` (the notebook's loop's) and on :data:`CAPTURED_RESULTS`."""

    def check(function: Any) -> str:
        require(
            callable(function),
            f"Expected a function result -> (env_steps, greedy_return), got {describe(function)}.",
        )
        for result in [*results, *CAPTURED_RESULTS]:
            failure = (
                "Calling it on a result raised {error}."
                if EVALUATION_RESULTS in result
                else NO_EVALUATION
            )
            _check_reading(run_learner(function, result, failure=failure), result)
        source = "your loop's results and two captured ones" if results else "two captured results"
        return (
            f"on {source}: the lifetime env steps, and the evaluation's greedy return or NaN "
            "where the result has none."
        )

    return checked(exercise, answer, check, lambda: reference_result_reader)
