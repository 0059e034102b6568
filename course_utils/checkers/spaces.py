"""Checkers for notebook 01 (Gymnasium spaces): flatdim, flattening and unflattening by hand."""

from __future__ import annotations

import copy
import numbers
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.spaces import utils

from course_utils.checkers.base import ExerciseError, checked, describe, require
from course_utils.envs import OBSERVATION_KEYS, dict_observation_space


def sensor_space() -> spaces.Dict:
    """The space of Exercise 1.1: the sensors of a made-up robot, nested and mixed.

    Example:
        >>> list(sensor_space().keys())
        ['camera', 'gear', 'joints']
    """
    return spaces.Dict(
        {
            "camera": spaces.Box(0, 255, shape=(4, 4), dtype=np.uint8),
            "gear": spaces.Discrete(3),
            "joints": spaces.Tuple(
                (spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32), spaces.Discrete(2))
            ),
        }
    )


def check_flatdim(answer: Any, *, exercise: str) -> int:
    """Checks a predicted ``flatdim(sensor_space())`` and explains the usual miscounts.

    Args:
        answer: The learner's prediction, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 1.1"``.

    Returns:
        The answer if right, otherwise the true flat size.
    """
    space = sensor_space()
    right = utils.flatdim(space)  # 16 + 3 + (2 + 2) = 23
    # What the usual wrong ways of counting give for this space:
    discrete_as_one = 16 + 1 + (2 + 1)
    box_first_axis = 4 + 3 + (2 + 2)
    both_mistakes = 4 + 1 + (2 + 1)
    leaves, keys = 4, 3

    def check(value: Any) -> str:
        require(
            isinstance(value, numbers.Integral) and not isinstance(value, bool),
            f"The prediction should be a whole number, got {describe(value)}.",
        )
        require(
            value != discrete_as_one,
            f"{value} counts each Discrete as one number. flatten one-hot encodes a "
            "Discrete(n): it becomes n numbers (a 1 at the value's index, 0 elsewhere). "
            "Hint: Discrete(3) contributes 3, Discrete(2) contributes 2.",
        )
        require(
            value != box_first_axis,
            f"{value} counts the (4, 4) camera Box as 4. flatten ravels a Box: its size is "
            "the product of its shape. Hint: a (4, 4) image is 16 numbers.",
        )
        require(
            value != both_mistakes,
            f"{value} counts a Discrete as one number and a (4, 4) Box as 4. Hint: a "
            "Discrete(n) is one-hot encoded (n numbers) and a Box contributes "
            "prod(shape) numbers.",
        )
        require(
            value not in (leaves, keys),
            f"{value} counts spaces, not numbers. Hint: flatdim is the length of the "
            "flattened vector: add up what each sub-space contributes.",
        )
        require(
            value == right,
            f"{value} is not the flat size. Hint: add prod(shape) for each Box and n for each "
            "Discrete(n), going into the Tuple too; then check with utils.flatdim(space).",
        )
        return f"flatdim is {right}: 16 (camera) + 3 (gear, one-hot) + 2 + 2 (joints)."

    return checked(exercise, answer, check, lambda: right)


def reference_flatten(observation: Mapping[str, Any]) -> np.ndarray:
    """The dict CartPole observation as Gymnasium flattens it: ``[x, x_dot, theta, theta_dot]``."""
    return utils.flatten(dict_observation_space(), observation)


def reference_unflatten(flat: np.ndarray) -> dict[str, np.ndarray]:
    """The inverse of :func:`reference_flatten`: ``{"cart": [x, x_dot], "pole": [...]}``."""
    return utils.unflatten(dict_observation_space(), np.asarray(flat, dtype=np.float32))


def _test_observations() -> list[dict[str, np.ndarray]]:
    """Observations from the space, some with their keys inserted in reverse order."""
    space = dict_observation_space()
    space.seed(7)
    observations = [space.sample() for _ in range(5)]
    reordered = [{"pole": obs["pole"].copy(), "cart": obs["cart"].copy()} for obs in observations]
    return observations + reordered


def check_flatten_function(answer: Any, *, exercise: str) -> Callable:
    """Checks a learner's ``flatten(observation) -> np.ndarray`` for the dict CartPole.

    It must give exactly what ``gymnasium.spaces.utils.flatten(space, observation)`` gives:
    a float32 array of shape ``(4,)``, the keys in the space's order (``cart`` then ``pole``)
    whatever the order of the observation dict, without changing the observation.

    Args:
        answer: The learner's function, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 1.2"``.

    Returns:
        The answer if right, otherwise :func:`reference_flatten`.
    """

    def check(function: Any) -> str:
        require(
            callable(function),
            f"Expected a function observation -> array, got {describe(function)}. Hint: "
            "define `def flatten_observation(obs): ...` and pass flatten_observation "
            "itself (no parentheses).",
        )
        for observation in _test_observations():
            original = copy.deepcopy(observation)
            try:
                result = function(observation)
            except Exception as error:
                raise ExerciseError(
                    f"Your function raised {type(error).__name__}: {error} for the observation "
                    f"{_show(observation)}. Hint: index the dict by key, obs['cart'] and "
                    "obs['pole']."
                ) from error
            expected = reference_flatten(observation)
            require(
                all(np.array_equal(observation[k], original[k]) for k in OBSERVATION_KEYS),
                "Your function changed the observation passed to it. Hint: build a new array "
                "(np.concatenate does) instead of writing into obs['cart'] or obs['pole'].",
            )
            require(
                result is not None,
                "Your function returned None: its TODO is still open. Hint: "
                "np.concatenate([obs['cart'], obs['pole']]) is a start.",
            )
            require(
                isinstance(result, np.ndarray),
                f"Your function returned {describe(result)}, not a NumPy array. Hint: "
                "np.concatenate([...]) turns the two pieces into one array.",
            )
            require(
                result.shape == (4,),
                f"Your function returned shape {result.shape}, flatten gives (4,). "
                + (
                    "Hint: np.stack puts the pieces on a new axis; np.concatenate joins them "
                    "end to end."
                    if result.shape == (2, 2)
                    else "Hint: join the two 2-number arrays end to end with np.concatenate."
                ),
            )
            reversed_order = np.concatenate([observation["pole"], observation["cart"]])
            pole_first = np.array_equal(result, reversed_order)
            if (
                not np.array_equal(result, expected)
                and pole_first
                and next(iter(observation)) == "cart"
            ):
                raise ExerciseError(
                    "Your function puts 'pole' before 'cart'. The flat vector follows the "
                    "space's key order, which is sorted: 'cart' (x, x_dot), then 'pole'. "
                    "Hint: loop over the space's keys, `for key in cartpole_space`."
                )
            if not np.array_equal(result, expected) and pole_first:
                raise ExerciseError(
                    "Your function put 'pole' before 'cart' for an observation whose dict was "
                    "built with 'pole' first. Gymnasium follows the *space's* key order, which "
                    "is sorted ('cart', 'pole'), not the order of the observation dict. Hint: "
                    "loop over the space's keys (or sorted(obs)), not over obs.values()."
                )
            require(
                np.array_equal(result, expected),
                f"For {_show(observation)} your function gave {result}, flatten gives "
                f"{expected}. Hint: the order is cart position, cart velocity, pole angle, "
                "pole angular velocity.",
            )
            require(
                result.dtype == expected.dtype,
                f"Your array has dtype {result.dtype}; flatten keeps the space's float32. "
                "Hint: don't convert to Python floats or float64; np.concatenate of float32 "
                "arrays stays float32 (or add .astype(np.float32)).",
            )
        return "It matches gymnasium's flatten, whatever the dict's insertion order."

    return checked(exercise, answer, check, lambda: reference_flatten)


def check_unflatten_function(answer: Any, *, exercise: str) -> Callable:
    """Checks a learner's ``unflatten(flat) -> dict`` for the dict CartPole.

    It must invert the flattening: ``{"cart": flat[0:2], "pole": flat[2:4]}`` as float32
    arrays of shape ``(2,)``, equal to ``gymnasium.spaces.utils.unflatten(space, flat)``.

    Args:
        answer: The learner's function, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 1.3"``.

    Returns:
        The answer if right, otherwise :func:`reference_unflatten`.
    """
    space = dict_observation_space()

    def check(function: Any) -> str:
        require(
            callable(function),
            f"Expected a function array -> dict, got {describe(function)}. Hint: define "
            "`def unflatten_observation(flat): ...` and pass unflatten_observation itself.",
        )
        for observation in _test_observations()[:5]:
            flat = reference_flatten(observation)
            try:
                result = function(flat.copy())
            except Exception as error:
                raise ExerciseError(
                    f"Your function raised {type(error).__name__}: {error} for the vector {flat}. "
                    "Hint: slice it, flat[0:2] and flat[2:4]."
                ) from error
            require(
                result is not None,
                "Your function returned None: its TODO is still open. Hint: "
                "{'cart': flat[0:2], 'pole': flat[2:4]} is a start.",
            )
            require(
                isinstance(result, Mapping),
                f"Your function returned {describe(result)}, not a dict. Hint: return "
                "{'cart': ..., 'pole': ...}.",
            )
            require(
                set(result) == set(OBSERVATION_KEYS),
                f"Your dict has the keys {sorted(result)}, the observation has "
                f"{list(OBSERVATION_KEYS)}. Hint: use exactly the space's key names.",
            )
            for key in OBSERVATION_KEYS:
                part = result[key]
                require(
                    isinstance(part, np.ndarray) and part.shape == (2,),
                    f"result[{key!r}] is {describe(part)}; it should be an array of shape (2,). "
                    "Hint: each key holds two numbers, a slice of length 2.",
                )
            if np.array_equal(result["cart"], observation["pole"]) and np.array_equal(
                result["pole"], observation["cart"]
            ):
                raise ExerciseError(
                    "'cart' and 'pole' are swapped. The flat vector starts with the cart "
                    "(keys in sorted order). Hint: 'cart' is flat[0:2], 'pole' is flat[2:4]."
                )
            for key in OBSERVATION_KEYS:
                require(
                    np.array_equal(result[key], observation[key]),
                    f"For the vector {flat}, result[{key!r}] is {result[key]} but should be "
                    f"{observation[key]}. Hint: 'cart' is flat[0:2], 'pole' is flat[2:4].",
                )
                require(
                    result[key].dtype == np.float32,
                    f"result[{key!r}] has dtype {result[key].dtype}; the space holds float32, "
                    "and space.contains() rejects float64. Hint: .astype(np.float32).",
                )
            require(
                space.contains(dict(result)),
                f"space.contains() rejects your dict {_show(result)}.",
            )
        return "It inverts flatten and gives what gymnasium's unflatten gives."

    return checked(exercise, answer, check, lambda: reference_unflatten)


def _show(observation: Mapping[str, Any]) -> str:
    return "{" + ", ".join(f"{k!r}: {np.asarray(v).round(3)}" for k, v in observation.items()) + "}"
