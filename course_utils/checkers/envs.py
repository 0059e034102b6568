"""Checkers for notebook 02 (the dict CartPole): its space, the env class, its registration."""

from __future__ import annotations

import contextlib
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from course_utils.checkers.base import ExerciseError, checked, describe, require
from course_utils.envs import (
    CART_X_LIMIT,
    CART_X_THRESHOLD,
    ENV_ID,
    MAX_EPISODE_STEPS,
    OBSERVATION_KEYS,
    POLE_ANGLE_LIMIT,
    POLE_ANGLE_THRESHOLD,
    CartPoleWithDict,
    dict_observation_space,
    headless_sdl_defaults,
)

BOUND_TOLERANCE = 1e-3
"""How far a typed bound (0.418) may be from the exact one (0.41887...)."""

REGISTRATION_TEST_STEPS = 600
"""Steps the registration check tries, more than the 500 at which the id must truncate."""

_BOUNDS = {
    "cart": ("position", CART_X_LIMIT, CART_X_THRESHOLD),
    "pole": ("angle", POLE_ANGLE_LIMIT, POLE_ANGLE_THRESHOLD),
}
"""Per key: what its first number is, the space's bound for it, where the episode ends."""


def _close(value: float, target: float) -> bool:
    return abs(float(value) - target) < BOUND_TOLERANCE


# --- Exercise 2.1: the observation space ---------------------------------------------------


def _require_dict_of_two_keys(space: Any) -> None:
    if isinstance(space, spaces.Box):
        raise ExerciseError(
            f"This is a Box of shape {space.shape}, a single array like CartPole-v1's. Hint: "
            "build a gymnasium.spaces.Dict with one Box per key, 'cart' and 'pole'."
        )
    require(
        not (isinstance(space, Mapping) and not isinstance(space, spaces.Dict)),
        "This is a plain Python dict, not a Gymnasium space. Hint: wrap it: "
        "spaces.Dict({'cart': ..., 'pole': ...}).",
    )
    require(
        isinstance(space, spaces.Dict),
        f"Expected a gymnasium.spaces.Dict, got {describe(space)}.",
    )
    keys = list(space.keys())
    missing = sorted(set(OBSERVATION_KEYS) - set(keys))
    extra = sorted(set(keys) - set(OBSERVATION_KEYS))
    require(
        not (missing or extra),
        f"The keys are {keys}; missing {missing}, unexpected {extra}. Hint: exactly two "
        "keys, 'cart' (position, velocity) and 'pole' (angle, angular velocity).",
    )


def _require_float32_pair_box(key: str, box: Any) -> None:
    require(
        isinstance(box, spaces.Box),
        f"space[{key!r}] is {describe(box)}; it should be a Box of two numbers.",
    )
    require(
        box.shape == (2,),
        f"space[{key!r}] has shape {box.shape}; it holds two numbers, shape (2,). "
        "Hint: low and high as arrays of two numbers each.",
    )
    require(
        box.dtype == np.float32,
        f"space[{key!r}] has dtype {box.dtype}; CartPole computes and returns float32 "
        "numbers, and RLlib sizes its buffers from the space. Hint: pass dtype=np.float32 "
        "(and float32 low/high arrays) to the Box.",
    )


def _require_bounds(key: str, box: spaces.Box) -> None:
    name, exact, threshold = _BOUNDS[key]
    low, high = box.low.astype(float), box.high.astype(float)
    require(
        np.allclose(low, -high),
        f"space[{key!r}] is not symmetric: low {low}, high {high}. Hint: low = -high, the "
        "cart and the pole can go either way.",
    )
    bound = high[0]
    require(
        not _close(bound, threshold),
        f"The {name} bound of {key!r} is {bound:g}, where the episode *ends*. The space must "
        "contain every observation the env returns, and the last step of an episode goes "
        f"past that threshold; CartPole observes up to twice it. Hint: use {exact:.4g}.",
    )
    require(
        not (name == "angle" and (_close(bound, 24.0) or _close(bound, 12.0))),
        f"The angle bound of 'pole' is {bound:g}: that is degrees, and the pole angle is "
        "observed in radians. Hint: 24 degrees is 2 * 12 * 2 * math.pi / 360, about 0.418.",
    )
    require(
        _close(bound, exact),
        f"The {name} bound of {key!r} is {bound:g}, CartPole's is {exact:.4g}.",
    )
    require(
        not np.isfinite(high[1]),
        f"The velocity bound of {key!r} is {high[1]:g}; CartPole's velocities have no bound, "
        "and a finite one makes contains() reject a fast but valid observation. Hint: use "
        "np.inf (and -np.inf for low).",
    )


def _require_observation_space(space: Any) -> None:
    """Raises :class:`ExerciseError` unless ``space`` is the dict CartPole's space."""
    _require_dict_of_two_keys(space)
    for key in OBSERVATION_KEYS:
        _require_float32_pair_box(key, space[key])
        _require_bounds(key, space[key])


def check_observation_space(answer: Any, *, exercise: str) -> spaces.Dict:
    """Checks the learner's observation space of the dict CartPole: keys, Boxes, dtype, bounds.

    Args:
        answer: The learner's space, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 2.1"``.

    Returns:
        The answer if right, otherwise :func:`course_utils.envs.dict_observation_space`.
    """

    def check(space: Any) -> str:
        _require_observation_space(space)
        return "Two float32 Boxes with CartPole's bounds, position and angle at twice the limit."

    return checked(exercise, answer, check, dict_observation_space)


# --- Exercise 2.2: the env class -----------------------------------------------------------


def _action_sequences() -> list[tuple[int, list[int]]]:
    """(seed, actions) pairs for three episodes, long enough for random play to end them."""
    rng = np.random.default_rng(0)
    return [(seed, rng.integers(0, 2, size=200).tolist()) for seed in (0, 1, 2)]


def _require_observation(obs: Any, where: str) -> None:
    """Raises unless ``obs`` is a dict of two float32 arrays of shape (2,) under the keys."""
    if isinstance(obs, np.ndarray):
        raise ExerciseError(
            f"{where} returned an array of shape {obs.shape}, not a dict. Hint: split "
            "CartPole's state: {'cart': state[0:2], 'pole': state[2:4]}."
        )
    require(
        isinstance(obs, Mapping),
        f"{where} returned {describe(obs)} as the observation; it should be a dict.",
    )
    require(
        set(obs) == set(OBSERVATION_KEYS),
        f"{where}'s observation has the keys {sorted(obs)}; they should be "
        f"{list(OBSERVATION_KEYS)}.",
    )
    for key in OBSERVATION_KEYS:
        value = obs[key]
        require(
            isinstance(value, np.ndarray) and value.shape == (2,),
            f"{where}'s observation[{key!r}] is {describe(value)}; use an array of shape (2,).",
        )
        require(
            value.dtype == np.float32,
            f"{where}'s observation[{key!r}] has dtype {value.dtype}, so the float32 space "
            "does not contain it. Hint: np.asarray(..., dtype=np.float32), or slice the "
            "float32 state that CartPoleEnv returns.",
        )


def _require_same_observation(obs: Mapping, expected: Mapping, where: str, hint: str = "") -> None:
    """Raises unless ``obs`` equals the reference's ``expected``; ``hint`` ends the message."""
    cart, pole = OBSERVATION_KEYS
    require(
        not (np.allclose(obs[cart], expected[pole]) and np.allclose(obs[pole], expected[cart])),
        f"{where}: 'cart' and 'pole' are swapped. Hint: 'cart' is state[0:2].",
    )
    for key in OBSERVATION_KEYS:
        require(
            np.allclose(obs[key], expected[key], atol=1e-6),
            f"{where}: observation[{key!r}] is {obs[key]} but CartPole's dynamics give "
            f"{expected[key]}. Hint: let CartPoleEnv compute the state (super().reset, "
            "super().step) and only split it: 'cart' = [x, x_dot], 'pole' = "
            f"[theta, theta_dot].{hint}",
        )


def _require_env_class(env_class: Any) -> None:
    require(
        not isinstance(env_class, gym.Env),
        "You passed an environment *instance*; pass the class itself (e.g. "
        "MyCartPoleWithDict, without parentheses), the checker creates its own.",
    )
    require(
        isinstance(env_class, type) and issubclass(env_class, gym.Env),
        f"Expected a class derived from gymnasium.Env, got {describe(env_class)}. Hint: "
        "class MyCartPoleWithDict(CartPoleEnv): ...",
    )


def _new_env(env_class: type[gym.Env]) -> gym.Env:
    try:
        return env_class()
    except Exception as error:  # the learner's constructor: report whatever it raises
        raise ExerciseError(
            f"{env_class.__name__}() raised {type(error).__name__}: {error}. Hint: the "
            "constructor must work without arguments (e.g. render_mode=None as a default)."
        ) from error


def _require_reset_like_reference(
    env: gym.Env, reference: gym.Env, seed: int, *, first: bool
) -> None:
    where = f"reset(seed={seed})"
    try:
        result = env.reset(seed=seed)
    except Exception as error:  # the learner's reset: report whatever it raises
        raise ExerciseError(f"{where} raised {type(error).__name__}: {error}.") from error
    require(
        isinstance(result, tuple) and len(result) == 2,
        f"reset() returned {describe(result)}; Gymnasium's reset returns a pair "
        "(observation, info). Hint: return obs, info.",
    )
    obs, info = result
    _require_observation(obs, "reset()")
    require(
        isinstance(info, dict),
        f"reset()'s info is {describe(info)}; it should be a dict (often empty).",
    )
    require(
        env.observation_space.contains(obs),
        f"env.observation_space does not contain reset()'s observation {obs}.",
    )
    expected, _ = reference.reset(seed=seed)
    # Only the first seed can tell wrong dynamics from a seed that never reaches CartPoleEnv.
    hint = (
        ""
        if first
        else " The first seed matched, so reset probably ignores its seed: pass it on with "
        "super().reset(seed=seed, options=options)."
    )
    _require_same_observation(obs, expected, where, hint)


def _require_step_like_reference(
    env: gym.Env, reference: gym.Env, action: int, *, step: int, seed: int
) -> bool:
    """Steps both envs with ``action``; raises unless they agree. Returns ``terminated``."""
    try:
        result = env.step(action)
    except Exception as error:  # the learner's step: report whatever it raises
        raise ExerciseError(
            f"step({action}) after reset(seed={seed}) raised {type(error).__name__}: {error}."
        ) from error
    where = f"step {step} after reset(seed={seed})"
    count = len(result) if isinstance(result, tuple) else "not a tuple"
    require(
        count == 5,
        f"step() returned {count} values; Gymnasium's step returns five: (observation, "
        "reward, terminated, truncated, info). Hint: "
        + (
            "four values is the old Gym API with a single `done`."
            if count == 4
            else "return all five."
        ),
    )
    obs, reward, terminated, truncated, _ = result
    _require_observation(obs, where)
    expected, expected_reward, expected_terminated, expected_truncated, _ = reference.step(action)
    _require_same_observation(obs, expected, where)
    require(
        float(reward) == float(expected_reward),
        f"{where}: reward {reward!r}, CartPole gives {expected_reward!r}.",
    )
    require(
        bool(terminated) == expected_terminated and bool(truncated) == expected_truncated,
        f"{where}: terminated={terminated!r}, truncated={truncated!r}, but CartPole gives "
        f"terminated={expected_terminated}, truncated={expected_truncated}. Hint: pass on what "
        "super().step returns.",
    )
    return expected_terminated


def _require_seed_honoured(env: gym.Env) -> None:
    first, _ = env.reset(seed=123)
    second, _ = env.reset(seed=123)
    require(
        all(np.array_equal(first[key], second[key]) for key in OBSERVATION_KEYS),
        "Two resets with seed=123 gave different observations: reset must honour seed.",
    )


def _require_cartpole_with_dict(env_class: Any) -> None:
    """Raises unless ``env_class`` plays three seeded episodes exactly like the reference."""
    _require_env_class(env_class)
    # A passing class is what notebook 02 renders next, through CartPoleEnv.render, before any
    # CartPoleWithDict has rendered: it needs the same headless defaults.
    headless_sdl_defaults()
    # Both envs are closed however the check ends: a wrong answer must not leak a window.
    with (
        contextlib.closing(_new_env(env_class)) as env,
        contextlib.closing(CartPoleWithDict()) as reference,
    ):
        try:
            _require_observation_space(env.observation_space)
        except ExerciseError as error:
            raise ExerciseError(f"env.observation_space: {error}") from None
        for index, (seed, actions) in enumerate(_action_sequences()):
            _require_reset_like_reference(env, reference, seed, first=index == 0)
            for step, action in enumerate(actions, start=1):
                if _require_step_like_reference(env, reference, action, step=step, seed=seed):
                    break
        _require_seed_honoured(env)


def check_dict_env(answer: Any, *, exercise: str) -> type[gym.Env]:
    """Checks a learner's dict CartPole class against the reference dynamics.

    Creates the class without arguments, checks its observation space, then plays three
    seeded episodes with fixed actions side by side with
    :class:`course_utils.envs.CartPoleWithDict`: ``reset`` returns ``(obs, info)``, ``step``
    five values, every observation a dict of two float32 arrays inside the space and equal
    to the reference's, rewards and termination equal, and the same seed the same episode.

    Args:
        answer: The learner's class (not an instance), or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 2.2"``.

    Returns:
        The answer if right, otherwise :class:`course_utils.envs.CartPoleWithDict`.
    """

    def check(env_class: Any) -> str:
        _require_cartpole_with_dict(env_class)
        return (
            f"{env_class.__name__} returns dict observations and follows CartPole's dynamics "
            "step for step."
        )

    return checked(exercise, answer, check, lambda: CartPoleWithDict)


# --- Exercise 2.3: the registration --------------------------------------------------------


def _balancing_policy(observation: Mapping[str, np.ndarray]) -> int:
    """A hand-made controller that keeps CartPole up for 500 steps (pushes under the pole)."""
    x, x_dot = observation["cart"]
    theta, theta_dot = observation["pole"]
    return int(theta + 0.5 * theta_dot + 0.05 * x + 0.1 * x_dot > 0)


def _require_truncated_at_the_limit(env: gym.Env, env_id: str) -> None:
    """Raises unless a balancing controller's episode in ``env`` is truncated at 500 steps."""
    made = f"gym.make({env_id!r})"
    steps, terminated, truncated = 0, False, False
    try:
        obs, _ = env.reset(seed=0)
        _require_observation(obs, f"{made}.reset()")
        while not (terminated or truncated) and steps < REGISTRATION_TEST_STEPS:
            obs, _, terminated, truncated, _ = env.step(_balancing_policy(obs))
            steps += 1
    except ExerciseError:
        raise
    except Exception as error:  # the learner's env (or Gymnasium's checks of it): report it
        raise ExerciseError(
            f"An episode of {made} raised {type(error).__name__} after {steps} steps: {error}"
        ) from error
    require(
        truncated and not terminated and steps == MAX_EPISODE_STEPS,
        f"A balancing controller's episode ended after {steps} steps with "
        f"terminated={terminated}, truncated={truncated}; it should be truncated at "
        f"exactly {MAX_EPISODE_STEPS}. Hint: the entry point must be a dict CartPole.",
    )


def check_registration(answer: Any, *, exercise: str) -> str:
    """Checks an env id the learner registered: it exists, makes a dict CartPole, stops at 500.

    Args:
        answer: The id the learner registered, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 2.3"``.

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
        except Exception as error:  # the learner's entry point: report whatever it raises
            raise ExerciseError(
                f"gym.make({env_id!r}) raised {type(error).__name__}: {error}. Hint: check the "
                "entry_point (your class, or 'module:ClassName')."
            ) from error
        with contextlib.closing(env):
            _require_truncated_at_the_limit(env, env_id)
        return (
            f"{env_id!r} makes a dict CartPole whose episodes are truncated at "
            f"{MAX_EPISODE_STEPS} steps."
        )

    return checked(exercise, answer, check, lambda: ENV_ID)
