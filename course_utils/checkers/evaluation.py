"""Checkers of notebook 05 (evaluate, compare, deploy): an interval, an area, a probe, a path.

- :func:`check_bootstrap_ci`: Exercise 5.1, a percentile-bootstrap confidence interval.
- :func:`check_area_under_curve`: Exercise 5.2, a run's greedy return averaged over a budget.
- :func:`check_zero_key`: Exercise 5.3, one observation key blanked without touching the rest.
- :func:`check_module_checkpoint_path`: Exercise 5.4, the RLModule's folder in a checkpoint.
"""

from __future__ import annotations

import copy
import math
import numbers
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from ray.rllib.core import (
    COMPONENT_LEARNER,
    COMPONENT_LEARNER_GROUP,
    COMPONENT_RL_MODULE,
    DEFAULT_MODULE_ID,
)

from course_utils.ablation import zero_key
from course_utils.analysis import area_under_curve, bootstrap_ci
from course_utils.checkers.base import ExerciseError, checked, describe, require

# --- Exercise 5.1: a bootstrap confidence interval -------------------------------------------

BootstrapFunction = Callable[..., tuple[float, float]]
"""Exercise 5.1's answer: ``f(values, *, confidence=0.95, resamples=10_000, seed=0)``."""

SKEWED_RETURNS = np.array([500.0] * 28 + [20, 35, 60, 90, 130, 180, 240, 310, 380, 450])
"""Exercise 5.1's main case: returns as a good agent's look, most at the cap, some short."""

FEW_SKEWED_RETURNS = np.array([500.0] * 18 + [10.0, 10.0])
"""Exercise 5.1's range case: a normal approximation's interval reaches past 500 here."""


def reference_bootstrap_ci(
    values: Any, *, confidence: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """Exercise 5.1's reference: the ends of :func:`course_utils.analysis.bootstrap_ci`."""
    interval = bootstrap_ci(values, confidence=confidence, resamples=resamples, seed=seed)
    return interval.low, interval.high


def _call_interval(function: Any, values: np.ndarray, **kwargs: Any) -> tuple[float, float]:
    try:
        result = function(values.copy(), **kwargs)
    except Exception as error:  # the learner's function: report whatever it raises
        raise ExerciseError(
            f"Calling it on {values.size} returns with {kwargs or 'the defaults'} raised "
            f"{type(error).__name__}: {error}"
        ) from error
    require(
        isinstance(result, tuple | list | np.ndarray)
        and len(result) == 2
        and all(isinstance(end, numbers.Real) for end in np.asarray(result).tolist()),
        f"It returns {describe(result)}; expected a pair (low, high) of two numbers.",
    )
    low, high = (float(end) for end in result)
    require(low <= high, f"It returns low {low:g} above high {high:g}; return (low, high).")
    return low, high


def check_bootstrap_ci(answer: BootstrapFunction | None, *, exercise: str) -> BootstrapFunction:
    """Exercise 5.1: a function returning the percentile-bootstrap interval of the mean.

    Runs the function on skewed returns (most at 500, some short episodes) and compares with
    :func:`course_utils.analysis.bootstrap_ci`: each end within 5% of the interval's width,
    several times what a different but correct use of the random generator moves them.
    Then with another confidence, on constant returns, and on very few skewed returns, where
    an interval must stay within the returns observed. Names the usual slips: resampling
    without replacement, percentiles of the returns instead of the resampled means, a fixed
    or wrong confidence, a normal approximation.

    Args:
        answer: The learner's function ``f(values, *, confidence, resamples, seed)``, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 5.1"``.

    Returns:
        The answer if right, else :func:`reference_bootstrap_ci`.
    """
    values = SKEWED_RETURNS

    def check(function: Any) -> str:
        require(
            callable(function),
            f"Expected a function values -> (low, high), got {describe(function)}.",
        )
        low, high = _call_interval(function, values)
        ref_low, ref_high = reference_bootstrap_ci(values)
        tolerance = 0.05 * (ref_high - ref_low)
        mean = float(values.mean())
        require(
            high - low > 1e-9,
            f"It returns ({low:g}, {high:g}), an interval of width 0 for returns that vary. "
            "Each resample must be drawn WITH replacement (rng.choice(values, size=(resamples, "
            "n), replace=True)); without it every resample is the same values reordered, "
            "with the same mean.",
        )
        data_low, data_high = np.percentile(values, [2.5, 97.5])
        require(
            not (abs(low - data_low) <= tolerance and abs(high - data_high) <= tolerance),
            f"It returns ({low:.1f}, {high:.1f}), the 2.5th and 97.5th percentiles of the "
            "returns themselves: where single episodes fall, not where their MEAN would fall. "
            "Take the mean of each resample (axis=1), then the percentiles of those means.",
        )
        if abs(low - ref_low) > tolerance or abs(high - ref_high) > tolerance:
            narrow = reference_bootstrap_ci(values, confidence=0.90)
            if abs(low - narrow[0]) <= tolerance and abs(high - narrow[1]) <= tolerance:
                raise ExerciseError(
                    f"It returns ({low:.1f}, {high:.1f}), a 90% interval. For a confidence "
                    "of 0.95 the ends are the 2.5th and 97.5th percentiles: 100 * (1 - "
                    "confidence) / 2 on each side."
                )
            raise ExerciseError(
                f"For these returns (mean {mean:.1f}) it returns ({low:.1f}, {high:.1f}); the "
                f"bootstrap gives about ({ref_low:.1f}, {ref_high:.1f}). Hint: draw "
                "resamples x n values with replacement, average each resample, take the "
                "percentiles 100 * (1 - confidence) / 2 and 100 - that of the averages."
            )
        low_80, high_80 = _call_interval(function, values, confidence=0.80)
        ref_80 = reference_bootstrap_ci(values, confidence=0.80)
        require(
            abs(low_80 - ref_80[0]) <= tolerance and abs(high_80 - ref_80[1]) <= tolerance,
            f"With confidence=0.80 it returns ({low_80:.1f}, {high_80:.1f}), expected about "
            f"({ref_80[0]:.1f}, {ref_80[1]:.1f}): use the confidence argument, not a fixed "
            "95%.",
        )
        constant = _call_interval(function, np.full(10, 500.0))
        require(
            constant == (500.0, 500.0),
            f"For ten returns of 500 it returns {constant}; every resample's mean is 500, so "
            "the interval is (500.0, 500.0).",
        )
        few = FEW_SKEWED_RETURNS
        few_low, few_high = _call_interval(function, few)
        require(
            few_high <= few.max() + 1e-9 and few_low >= few.min() - 1e-9,
            f"For 18 returns of 500 and two of 10 it returns ({few_low:.1f}, {few_high:.1f}), "
            "beyond the returns observed: a mean of resampled returns never leaves their "
            "range. A normal approximation (mean ± 1.96 standard errors) does; the exercise "
            "asks for the bootstrap's percentiles.",
        )
        return (
            f"({low:.1f}, {high:.1f}) around the mean {mean:.1f} of these skewed returns, as "
            "the bootstrap gives; right for another confidence and for constant returns too."
        )

    return checked(exercise, answer, check, lambda: reference_bootstrap_ci)


# --- Exercise 5.2: the area under a learning curve -----------------------------------------

AucFunction = Callable[[pd.DataFrame, float], float]
"""Exercise 5.2's answer: ``f(history, budget) -> float``."""


def _history(env_steps: list[float], evals: list[float], train: list[float]) -> pd.DataFrame:
    return pd.DataFrame(
        {"env_steps": env_steps, "eval_return_mean": evals, "episode_return_mean": train}
    )


AUC_CASES = (
    (
        "a run that solved at 4,000 env steps, with a 10,000-step budget",
        _history([1000, 2000, 3000, 4000], [100.0, 150.0, 300.0, 500.0], [20.0, 30, 40, 60]),
        10_000,
    ),
    (
        "a run with iterations lacking an evaluation (NaN), longer than the budget",
        _history(
            [1000, 1500, 2000, 2500, 3000, 6000],
            [50.0, math.nan, 250.0, math.nan, 400.0, 480.0],
            [20.0, 22, 25, 30, 35, 90],
        ),
        4_000,
    ),
)
"""Exercise 5.2's histories: early stop (held value), NaN rows and a run past the budget."""


def _wrong_areas(history: pd.DataFrame, budget: float) -> list[tuple[float, str]]:
    """What the usual slips compute on ``history``, each with the hint that names it."""
    points = history.dropna(subset=["eval_return_mean"])
    xs = points["env_steps"].to_numpy(dtype=float)
    ys = points["eval_return_mean"].to_numpy(dtype=float)
    inside = xs <= budget
    area_inside = float(np.trapezoid(ys[inside], xs[inside]))
    held_before = xs[0] * ys[0]
    expected = area_under_curve(history, budget=budget)
    whole_run = float(np.trapezoid(ys, xs))
    past_budget = [
        (
            area / budget,
            "The area runs past the budget: a run evaluated beyond it must be cut at the "
            "budget (the value there interpolated), so every run is measured over the same "
            "env steps.",
        )
        for area in (whole_run, whole_run + held_before)
    ]
    return (past_budget if xs[-1] > budget else []) + [
        (
            area_under_curve(history, budget=budget, y="episode_return_mean"),
            "It averages the training return (episode_return_mean); the area is of the greedy "
            "evaluations, eval_return_mean.",
        ),
        (
            expected * budget,
            "It returns the raw area (return x env steps). Divide by the budget, so the result "
            "is an average return (500 at most).",
        ),
        (
            area_inside / budget,
            "The curve stops at the last evaluation within the budget; it must reach the "
            "budget: a run that stopped keeps its last return (np.interp holds the last "
            "value), one that went on is interpolated at the budget.",
        ),
        (
            (area_inside + held_before) / budget,
            "The curve stops at the last evaluation within the budget; it must reach the "
            "budget: a run that stopped keeps its last return (np.interp holds the last "
            "value), one that went on is interpolated at the budget.",
        ),
        (
            area_inside / (xs[inside][-1] - xs[0]),
            "It divides by the run's own length; divide by the budget, the same for every run.",
        ),
        (
            (area_inside + held_before) / xs[inside][-1],
            "It divides by the run's own length; divide by the budget, the same for every run.",
        ),
        (
            (expected * budget - held_before) / (budget - xs[0]),
            "The curve starts at the first evaluation; hold the first value back to env step 0 "
            "(np.interp does) and divide by the whole budget.",
        ),
        (
            (expected * budget - held_before) / budget,
            "The curve starts at the first evaluation; hold the first value back to env step 0 "
            "(np.interp does) and divide by the whole budget.",
        ),
    ]


def check_area_under_curve(answer: AucFunction | None, *, exercise: str) -> AucFunction:
    """Exercise 5.2: a run's greedy return averaged over the first ``budget`` env steps.

    Compares with :func:`course_utils.analysis.area_under_curve` (to 0.5 return units) on a
    run that stopped when it solved and on one with NaN rows that runs past the budget. Names
    the usual slips: the curve not held after the run stopped, the area not cut at the budget,
    not divided by it (or divided by the run's length), NaN rows kept, the training return
    used, the curve not held back to step 0.

    Args:
        answer: The learner's function ``f(history, budget)``, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 5.2"``.

    Returns:
        The answer if right, else ``area_under_curve`` with its default columns.
    """

    def reference(history: pd.DataFrame, budget: float) -> float:
        return area_under_curve(history, budget=budget)

    def check(function: Any) -> str:
        require(
            callable(function),
            f"Expected a function (history, budget) -> float, got {describe(function)}.",
        )
        for description, history, budget in AUC_CASES:
            try:
                value = function(history.copy(), budget)
            except Exception as error:  # the learner's function: report whatever it raises
                raise ExerciseError(
                    f"On {description} it raised {type(error).__name__}: {error}"
                ) from error
            require(
                isinstance(value, numbers.Real) and not isinstance(value, bool),
                f"On {description} it returns {describe(value)}; expected one number.",
            )
            value = float(value)
            require(
                not math.isnan(value),
                f"On {description} it returns NaN: rows without an evaluation are NaN in "
                "eval_return_mean. Drop them first: history.dropna(subset=['eval_return_mean']).",
            )
            expected = reference(history, budget)
            if abs(value - expected) <= 0.5:
                continue
            for wrong, hint in _wrong_areas(history, budget):
                if abs(value - wrong) <= 0.5 and abs(wrong - expected) > 0.5:
                    raise ExerciseError(
                        f"On {description} it returns {value:.1f}, expected {expected:.1f}. " + hint
                    )
            raise ExerciseError(
                f"On {description} it returns {value:.1f}, expected {expected:.1f}. Hint: "
                "evaluate the curve with np.interp on a grid from 0 to the budget (it holds the "
                "first value before the first evaluation and the last after the last one), "
                "integrate with np.trapezoid and divide by the budget."
            )
        return (
            "the greedy return averaged over the budget: held before the first evaluation and "
            "after the last, cut at the budget, NaN rows skipped."
        )

    return checked(exercise, answer, check, lambda: reference)


# --- Exercise 5.3: zero one key -------------------------------------------------------------

ZeroKeyFunction = Callable[[dict[str, np.ndarray], str], dict[str, np.ndarray]]
"""Exercise 5.3's answer: ``f(observations, key) -> observations``."""


def check_zero_key(answer: ZeroKeyFunction | None, *, exercise: str) -> ZeroKeyFunction:
    """Exercise 5.3: a copy of a batch of dict observations with one key set to zeros.

    Tries the function on CartPole batches (float32, both keys) and on a batch with a third
    key of another shape, and names the usual slips: the caller's batch changed, the other
    keys dropped, the key hard-coded, the batch axis or the dtype lost.

    Args:
        answer: The learner's function ``f(observations, key)``, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 5.3"``.

    Returns:
        The answer if right, else :func:`course_utils.ablation.zero_key`.
    """
    rng = np.random.default_rng(5)
    cartpole = {
        "cart": rng.normal(size=(6, 2)).astype(np.float32),
        "pole": rng.normal(size=(6, 2)).astype(np.float32),
    }
    three_keys = {**cartpole, "speed": rng.normal(size=(6, 3)).astype(np.float32)}
    cases = [(cartpole, "cart"), (cartpole, "pole"), (three_keys, "speed")]

    def check(function: Any) -> str:
        require(
            callable(function),
            f"Expected a function (observations, key) -> observations, got {describe(function)}.",
        )
        for batch, key in cases:
            given = copy.deepcopy(batch)
            try:
                result = function(given, key)
            except Exception as error:  # the learner's function: report whatever it raises
                raise ExerciseError(
                    f"Zeroing {key!r} of a batch with keys {list(batch)} raised "
                    f"{type(error).__name__}: {error}"
                ) from error
            require(
                all(np.array_equal(given[k], batch[k]) for k in batch)
                and list(given) == list(batch),
                f"Zeroing {key!r} changed the caller's batch: the env's observations would be "
                "altered for everyone using them. Build a new dict (dict(observations)) and "
                "put a new array under the key, e.g. np.zeros_like(observations[key]).",
            )
            require(
                isinstance(result, dict),
                f"It returns {describe(result)}; expected a dict of arrays, like its input.",
            )
            require(
                list(result) == list(batch),
                f"Zeroing {key!r} of a batch with keys {list(batch)} returns the keys "
                f"{list(result)}; keep every key, in the same order: the policy needs them all.",
            )
            zeros = np.asarray(result[key])
            require(
                zeros.shape == batch[key].shape,
                f"result[{key!r}] has shape {zeros.shape}; the batch's is {batch[key].shape}: "
                "one row of zeros per observation. np.zeros_like(observations[key]) keeps it.",
            )
            require(
                not np.any(zeros),
                f"result[{key!r}] is not all zeros: {zeros.tolist()}. Is the key hard-coded? "
                "Zero the key the caller names.",
            )
            require(
                zeros.dtype == batch[key].dtype,
                f"result[{key!r}] has dtype {zeros.dtype}; the observation's is "
                f"{batch[key].dtype}. np.zeros_like keeps the dtype (the space's float32).",
            )
            for other in batch:
                if other != key:
                    require(
                        np.array_equal(result[other], batch[other]),
                        f"Zeroing {key!r} also changed {other!r}; only the named key changes.",
                    )
        return "the named key zeroed in a new dict, every other key and the input untouched."

    return checked(exercise, answer, check, lambda: zero_key)


# --- Exercise 5.4: the RLModule's folder in a checkpoint ------------------------------------


def module_checkpoint_path(checkpoint: str | Path) -> Path:
    """Exercise 5.4's reference: where an Algorithm checkpoint keeps the single RLModule.

    ``learner_group/learner/rl_module/default_policy``, spelled with RLlib's constants
    (``ray.rllib.core``), as RLlib's own example ``examples/ray_serve/ray_serve_with_rllib.py``
    builds it.
    """
    return (
        Path(checkpoint)
        / COMPONENT_LEARNER_GROUP
        / COMPONENT_LEARNER
        / COMPONENT_RL_MODULE
        / DEFAULT_MODULE_ID
    )


def check_module_checkpoint_path(answer: Any, *, exercise: str, checkpoint: str | Path) -> Path:
    """Exercise 5.4: the folder of the RLModule inside an Algorithm checkpoint.

    Names the usual wrong folders: the checkpoint itself, the env runner's part, the
    MultiRLModule one level up, a folder on the way down, one that does not exist.

    Args:
        answer: The learner's path (``str`` or ``Path``), or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 5.4"``.
        checkpoint: The Algorithm checkpoint folder the exercise is about.

    Returns:
        The answer as a resolved ``Path`` if right, else :func:`module_checkpoint_path`.
    """
    checkpoint = Path(checkpoint).resolve()
    expected = module_checkpoint_path(checkpoint)
    layout = "/".join(
        [COMPONENT_LEARNER_GROUP, COMPONENT_LEARNER, COMPONENT_RL_MODULE, DEFAULT_MODULE_ID]
    )

    def check(path: Any) -> str:
        require(
            isinstance(path, str | Path),
            f"Expected a path (str or pathlib.Path), got {describe(path)}.",
        )
        resolved = Path(path).resolve()
        if resolved == expected:
            return (
                f"<checkpoint>/{layout}: the DQN RLModule alone, its class, constructor "
                "arguments and weights."
            )
        require(
            resolved.exists(),
            f"There is no folder {path}. List the checkpoint to see its layout: "
            "sorted(p.relative_to(checkpoint) for p in checkpoint.rglob('*') if p.is_dir()).",
        )
        require(
            resolved != checkpoint,
            "That is the whole Algorithm checkpoint (its rllib_checkpoint.json, the "
            "algorithm's state, the env runner's connectors). The trained module is inside "
            f"the learner group: <checkpoint>/{layout}.",
        )
        require(
            not resolved.is_relative_to(checkpoint / "env_runner"),
            "The env runner's part of the checkpoint holds its connectors; the trained "
            f"weights are the learner's: <checkpoint>/{layout}.",
        )
        require(
            resolved != expected.parent,
            "Almost: this folder holds a MultiRLModule, the container of every module of the "
            "algorithm (RLModule.from_checkpoint here gives that container). Add the module's "
            f"id, DEFAULT_MODULE_ID ({DEFAULT_MODULE_ID!r}), for the DQN module itself.",
        )
        if expected.is_relative_to(resolved):
            raise ExerciseError(
                "On the right track: the module is further down, "
                f"{expected.relative_to(resolved).as_posix()} below this folder."
            )
        raise ExerciseError(
            f"{path} is not the module's folder, which is <checkpoint>/{layout} (ray.rllib.core's "
            "COMPONENT_LEARNER_GROUP, COMPONENT_LEARNER, COMPONENT_RL_MODULE, DEFAULT_MODULE_ID)."
        )

    return Path(checked(exercise, answer, check, lambda: expected)).resolve()
