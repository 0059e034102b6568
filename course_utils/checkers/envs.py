"""Checkers for notebook 02 (the dict CartPole): its space, the env class, its registration."""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from course_utils.checkers.base import ExerciseError, checked, describe, require
from course_utils.envs import (
    CART_X_LIMIT,
    ENV_ID,
    MAX_EPISODE_STEPS,
    POLE_ANGLE_LIMIT,
    CartPoleWithDict,
    dict_observation_space,
)

KEYS = ("cart", "pole")
"""The observation's keys."""

BOUND_TOLERANCE = 1e-3
"""How far a typed bound (0.418) may be from the exact one (0.41887...)."""

CART_X_THRESHOLD = 2.4
"""Cart position at which CartPole terminates: half the observation bound."""

POLE_ANGLE_THRESHOLD = 12 * 2 * math.pi / 360
"""Pole angle at which CartPole terminates, about 0.2095 rad: half the observation bound."""

REGISTRATION_TEST_STEPS = 600
"""Steps the registration check tries, more than the 500 at which the id must truncate."""


def _close(value: float, target: float) -> bool:
    return abs(float(value) - target) < BOUND_TOLERANCE


def _bound_problem(key: str, name: str, high: float, exact: float, threshold: float) -> str:
    """Explains a wrong finite bound of the cart position or the pole angle."""
    if _close(high, threshold):
        return (
            f"the {name} bound of {key!r} is {high:g}, where the episode *ends*. The space "
            "must contain every observation the env returns, and the last step of an episode "
            f"goes past that threshold; CartPole observes up to twice it. Hint: use {exact:.4g}."
        )
    if name == "angle" and (_close(high, 24.0) or _close(high, 12.0)):
        return (
            f"the angle bound of 'pole' is {high:g}: that is degrees, and the pole angle is "
            "observed in radians. Hint: 24 degrees is 2 * 12 * 2 * math.pi / 360, about 0.418."
        )
    return f"the {name} bound of {key!r} is {high:g}, CartPole's is {exact:.4g}."


def _space_problem(space: Any) -> str | None:
    """What is wrong with a candidate observation space of the dict CartPole, or None."""
    if isinstance(space, spaces.Box):
        return (
            f"this is a Box of shape {space.shape}, a single array like CartPole-v1's. Hint: "
            "build a gymnasium.spaces.Dict with one Box per key, 'cart' and 'pole'."
        )
    if isinstance(space, Mapping) and not isinstance(space, spaces.Dict):
        return (
            "this is a plain Python dict, not a Gymnasium space. Hint: wrap it: "
            "spaces.Dict({'cart': ..., 'pole': ...})."
        )
    if not isinstance(space, spaces.Dict):
        return f"expected a gymnasium.spaces.Dict, got {describe(space)}."
    keys = list(space.keys())
    if set(keys) != set(KEYS):
        missing = sorted(set(KEYS) - set(keys))
        extra = sorted(set(keys) - set(KEYS))
        return (
            f"the keys are {keys}; missing {missing}, unexpected {extra}. Hint: exactly two "
            "keys, 'cart' (position, velocity) and 'pole' (angle, angular velocity)."
        )
    limits = {"cart": ("position", CART_X_LIMIT, CART_X_THRESHOLD)}
    limits["pole"] = ("angle", POLE_ANGLE_LIMIT, POLE_ANGLE_THRESHOLD)
    for key in KEYS:
        box = space[key]
        if not isinstance(box, spaces.Box):
            return f"space[{key!r}] is {describe(box)}; it should be a Box of two numbers."
        if box.shape != (2,):
            return (
                f"space[{key!r}] has shape {box.shape}; it holds two numbers, shape (2,). "
                "Hint: low and high as arrays of two numbers each."
            )
        if box.dtype != np.float32:
            return (
                f"space[{key!r}] has dtype {box.dtype}; CartPole computes and returns "
                "float32 numbers, and RLlib sizes its buffers from the space. Hint: pass "
                "dtype=np.float32 (and float32 low/high arrays) to the Box."
            )
        name, exact, threshold = limits[key]
        low, high = box.low.astype(float), box.high.astype(float)
        if not np.allclose(low, -high):
            return (
                f"space[{key!r}] is not symmetric: low {low}, high {high}. Hint: low = -high, "
                "the cart and the pole can go either way."
            )
        if not _close(high[0], exact):
            return _bound_problem(key, name, high[0], exact, threshold)
        if np.isfinite(high[1]):
            return (
                f"the velocity bound of {key!r} is {high[1]:g}; CartPole's velocities have no "
                "bound, and a finite one makes contains() reject a fast but valid observation. "
                "Hint: use np.inf (and -np.inf for low)."
            )
    return None


def check_observation_space(answer: Any, exercise: str = "Exercise 2.1") -> spaces.Dict:
    """Checks the learner's observation space of the dict CartPole: keys, Boxes, dtype, bounds.

    Returns:
        The answer if right, otherwise :func:`course_utils.envs.dict_observation_space`.
    """

    def check(space: Any) -> str:
        problem = _space_problem(space)
        if problem:
            # Sentences start with a capital; code (space['cart']) keeps its spelling.
            raise ExerciseError(
                problem if problem.startswith("space[") else problem[0].upper() + problem[1:]
            )
        return "Two float32 Boxes with CartPole's bounds, position and angle at twice the limit."

    return checked(exercise, answer, check, dict_observation_space)


def _action_sequences() -> list[tuple[int, list[int]]]:
    """(seed, actions) pairs for three episodes, long enough for random play to end them."""
    rng = np.random.default_rng(0)
    return [(seed, rng.integers(0, 2, size=200).tolist()) for seed in (0, 1, 2)]


def _observation_problem(obs: Any, where: str) -> str | None:
    if isinstance(obs, np.ndarray):
        return (
            f"{where} returned an array of shape {obs.shape}, not a dict. Hint: split "
            "CartPole's state: {'cart': state[0:2], 'pole': state[2:4]}."
        )
    if not isinstance(obs, Mapping):
        return f"{where} returned {describe(obs)} as the observation; it should be a dict."
    if set(obs) != set(KEYS):
        return f"{where}'s observation has the keys {sorted(obs)}; they should be {list(KEYS)}."
    for key in KEYS:
        value = obs[key]
        if not isinstance(value, np.ndarray) or value.shape != (2,):
            return (
                f"{where}'s observation[{key!r}] is {describe(value)}; use an array of shape (2,)."
            )
        if value.dtype != np.float32:
            return (
                f"{where}'s observation[{key!r}] has dtype {value.dtype}, so the float32 space "
                "does not contain it. Hint: np.asarray(..., dtype=np.float32), or slice the "
                "float32 state that CartPoleEnv returns."
            )
    return None


def _compare(obs: Mapping, expected: Mapping, where: str) -> str | None:
    if np.allclose(obs["cart"], expected["pole"]) and np.allclose(obs["pole"], expected["cart"]):
        return f"{where}: 'cart' and 'pole' are swapped. Hint: 'cart' is state[0:2]."
    for key in KEYS:
        if not np.allclose(obs[key], expected[key], atol=1e-6):
            return (
                f"{where}: observation[{key!r}] is {obs[key]} but CartPole's dynamics give "
                f"{expected[key]}. Hint: let CartPoleEnv compute the state (super().reset, "
                "super().step) and only split it: 'cart' = [x, x_dot], 'pole' = "
                "[theta, theta_dot]."
            )
    return None


def _env_problem(env_class: Any) -> str | None:
    """What is wrong with a learner's dict CartPole class, or None."""
    if isinstance(env_class, gym.Env):
        return (
            "You passed an environment *instance*; pass the class itself (e.g. "
            "MyCartPoleWithDict, without parentheses), the checker creates its own."
        )
    if not (isinstance(env_class, type) and issubclass(env_class, gym.Env)):
        return (
            f"Expected a class derived from gymnasium.Env, got {describe(env_class)}. Hint: "
            "class MyCartPoleWithDict(CartPoleEnv): ..."
        )
    try:
        env = env_class()
    except Exception as error:
        return (
            f"{env_class.__name__}() raised {type(error).__name__}: {error}. Hint: the "
            "constructor must work without arguments (e.g. render_mode=None as a default)."
        )
    problem = _space_problem(env.observation_space)
    if problem:
        return "env.observation_space: " + problem

    reference = CartPoleWithDict()
    for seed, actions in _action_sequences():
        try:
            result = env.reset(seed=seed)
        except Exception as error:
            return f"reset(seed={seed}) raised {type(error).__name__}: {error}."
        if not (isinstance(result, tuple) and len(result) == 2):
            return (
                f"reset() returned {describe(result)}; Gymnasium's reset returns a pair "
                "(observation, info). Hint: return obs, info."
            )
        obs, info = result
        problem = _observation_problem(obs, "reset()")
        if problem:
            return problem
        if not isinstance(info, dict):
            return f"reset()'s info is {describe(info)}; it should be a dict (often empty)."
        if not env.observation_space.contains(obs):
            return f"env.observation_space does not contain reset()'s observation {obs}."
        expected, _ = reference.reset(seed=seed)
        problem = _compare(obs, expected, f"reset(seed={seed})")
        if problem:
            if seed == 0 or "swapped" in problem:
                return problem
            return (
                problem + " The first seed matched, so reset probably ignores its seed: "
                "pass it on with super().reset(seed=seed, options=options)."
            )
        for step, action in enumerate(actions, start=1):
            try:
                result = env.step(action)
            except Exception as error:
                return (
                    f"step({action}) after reset(seed={seed}) raised "
                    f"{type(error).__name__}: {error}."
                )
            if not (isinstance(result, tuple) and len(result) == 5):
                count = len(result) if isinstance(result, tuple) else "not a tuple"
                return (
                    f"step() returned {count} values; Gymnasium's step returns five: "
                    "(observation, reward, terminated, truncated, info). Hint: "
                    + (
                        "four values is the old Gym API with a single `done`."
                        if count == 4
                        else "return all five."
                    )
                )
            obs, reward, terminated, truncated, _ = result
            where = f"step {step} after reset(seed={seed})"
            problem = _observation_problem(obs, where)
            if problem:
                return problem
            expected, expected_reward, expected_terminated, expected_truncated, _ = reference.step(
                action
            )
            problem = _compare(obs, expected, where)
            if problem:
                return problem
            if float(reward) != float(expected_reward):
                return f"{where}: reward {reward!r}, CartPole gives {expected_reward!r}."
            if bool(terminated) != expected_terminated or bool(truncated) != expected_truncated:
                return (
                    f"{where}: terminated={terminated!r}, truncated={truncated!r}, but "
                    f"CartPole gives terminated={expected_terminated}, "
                    f"truncated={expected_truncated}. Hint: pass on what super().step returns."
                )
            if expected_terminated:
                break
    first, _ = env.reset(seed=123)
    second, _ = env.reset(seed=123)
    if any(not np.array_equal(first[key], second[key]) for key in KEYS):
        return "Two resets with seed=123 gave different observations: reset must honour seed."
    env.close()
    return None


def check_dict_env(answer: Any, exercise: str = "Exercise 2.2") -> type[gym.Env]:
    """Checks a learner's dict CartPole class against the reference dynamics.

    Creates the class without arguments, checks its observation space, then plays three
    seeded episodes with fixed actions side by side with
    :class:`course_utils.envs.CartPoleWithDict`: ``reset`` returns ``(obs, info)``, ``step``
    five values, every observation a dict of two float32 arrays inside the space and equal
    to the reference's, rewards and termination equal, and the same seed the same episode.

    Returns:
        The answer if right, otherwise :class:`course_utils.envs.CartPoleWithDict`.
    """

    def check(env_class: Any) -> str:
        problem = _env_problem(env_class)
        if problem:
            raise ExerciseError(problem)
        return (
            f"{env_class.__name__} returns dict observations and follows CartPole's dynamics "
            "step for step."
        )

    return checked(exercise, answer, check, lambda: CartPoleWithDict)


def _balancing_policy(observation: Mapping[str, np.ndarray]) -> int:
    """A hand-made controller that keeps CartPole up for 500 steps (pushes under the pole)."""
    x, x_dot = observation["cart"]
    theta, theta_dot = observation["pole"]
    return int(theta + 0.5 * theta_dot + 0.05 * x + 0.1 * x_dot > 0)


def check_registration(answer: Any, exercise: str = "Exercise 2.3") -> str:
    """Checks an env id the learner registered: it exists, makes a dict CartPole, stops at 500.

    Returns:
        The answer if right, otherwise :data:`course_utils.envs.ENV_ID`.
    """

    def check(env_id: Any) -> str:
        require(
            isinstance(env_id, str),
            f"Expected the id you registered (a string like 'MyCartPoleWithDict-v0'), got "
            f"{describe(env_id)}.",
        )
        require(
            env_id != ENV_ID,
            f"{ENV_ID!r} is the course's own registration. Hint: register your class under a "
            "new id, e.g. gym.register(id='MyCartPoleWithDict-v0', entry_point=...).",
        )
        require(
            env_id in gym.registry,
            f"{env_id!r} is not registered. Hint: gym.register(id={env_id!r}, "
            "entry_point=YourClass, max_episode_steps=500) first (ids are case-sensitive).",
        )
        spec = gym.spec(env_id)
        require(
            spec.max_episode_steps is not None,
            f"{env_id!r} has no step limit, so a good agent's episode never ends. Hint: "
            f"register it with max_episode_steps={MAX_EPISODE_STEPS}, like CartPole-v1.",
        )
        require(
            spec.max_episode_steps == MAX_EPISODE_STEPS,
            f"{env_id!r} stops after {spec.max_episode_steps} steps; CartPole-v1 and the "
            f"course use {MAX_EPISODE_STEPS}. Hint: max_episode_steps={MAX_EPISODE_STEPS}.",
        )
        try:
            env = gym.make(env_id)
        except Exception as error:
            raise ExerciseError(
                f"gym.make({env_id!r}) raised {type(error).__name__}: {error}. Hint: check the "
                "entry_point (your class, or 'module:ClassName')."
            ) from error
        obs, _ = env.reset(seed=0)
        problem = _observation_problem(obs, f"gym.make({env_id!r}).reset()")
        require(problem is None, problem or "")
        steps, terminated, truncated = 0, False, False
        while not (terminated or truncated) and steps < REGISTRATION_TEST_STEPS:
            obs, _, terminated, truncated, _ = env.step(_balancing_policy(obs))
            steps += 1
        env.close()
        require(
            truncated and not terminated and steps == MAX_EPISODE_STEPS,
            f"A balancing controller's episode ended after {steps} steps with "
            f"terminated={terminated}, truncated={truncated}; it should be truncated at "
            f"exactly {MAX_EPISODE_STEPS}. Hint: the entry point must be a dict CartPole.",
        )
        return (
            f"{env_id!r} makes a dict CartPole whose episodes are truncated at "
            f"{MAX_EPISODE_STEPS} steps."
        )

    return checked(exercise, answer, check, lambda: ENV_ID)
