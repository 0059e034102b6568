"""Checkers for notebook 02 (the dict CartPole): its space, the env class, its registrations."""

from __future__ import annotations

import contextlib
import inspect
from collections.abc import Callable, Iterator, Mapping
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
    register_with_rllib,
)

BOUND_TOLERANCE = 1e-3
"""How far a typed bound (0.418) may be from the exact one (0.41887...)."""

REGISTRATION_TEST_STEPS = 600
"""Steps the registration checks try, more than the 500 at which the env must truncate."""

RLLIB_TEST_ENV_CONFIG = {"render_mode": "rgb_array"}
"""The ``env_config`` the RLlib registration check passes: a constructor argument of CartPole
whose arrival it can see on the env (``env.render_mode``)."""

RLLIB_ENV_ID = "rllib-single-agent-env-v0"
"""The Gymnasium id under which RLlib's env runner registers a creator before it makes the env
(``ray/rllib/env/single_agent_env_runner.py``, ``make_env``)."""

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
        f"space[{key!r}] has dtype {box.dtype}, but the space must say what the env returns: "
        "CartPole computes in float64 and returns float32 arrays (Gymnasium's env checker "
        "warns when the dtypes differ). Hint: pass dtype=np.float32 (and float32 low/high "
        "arrays) to the Box.",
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


def _require_truncated_at_the_limit(env: gym.Env, made: str, hint: str) -> None:
    """Raises unless a balancing controller's episode in ``env`` is truncated at 500 steps.

    Args:
        env: The environment to play.
        made: How the env was made, for the messages, e.g. ``"gym.make('X-v0')"``.
        hint: The fix to suggest if the episode does not end by truncation at step 500.
    """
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
        f"A balancing controller's episode of {made} ended after {steps} steps with "
        f"terminated={terminated}, truncated={truncated}; it should be truncated at "
        f"exactly {MAX_EPISODE_STEPS}. Hint: {hint}",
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
            _require_truncated_at_the_limit(
                env, f"gym.make({env_id!r})", "the entry point must be a dict CartPole."
            )
        return (
            f"{env_id!r} makes a dict CartPole whose episodes are truncated at "
            f"{MAX_EPISODE_STEPS} steps."
        )

    return checked(exercise, answer, check, lambda: ENV_ID)


# --- Exercise 2.4: the registration with RLlib ---------------------------------------------


def _rllib_creator(name: str) -> Callable | None:
    """The env creator registered with RLlib under ``name``, or None if there is none."""
    # RLlib's env runner reads this registry the same way (single_agent_env_runner.py, make_env).
    from ray.tune.registry import ENV_CREATOR, _global_registry

    if not _global_registry.contains(ENV_CREATOR, name):
        return None
    return _global_registry.get(ENV_CREATOR, name)


@contextlib.contextmanager
def _only_ids_other_processes_know() -> Iterator[set[str]]:
    """Hides, for the block, the Gymnasium ids registered with a class or function as entry point.

    ``gym.register(id=..., entry_point=SomeClass)`` adds the id to this process's registry only;
    Ray's other processes (remote env runners) never ran that line, so a creator that needs the
    id fails there. Hiding these ids makes it fail here too, where the checker can explain it.
    Ids with an import path as entry point stay: importing a module may register them
    everywhere, as ``course_utils.envs`` does. RLlib re-registers its own id at every build.

    Yields:
        The names (ids without version) of the hidden ids.
    """
    hidden = {
        env_id: spec
        for env_id, spec in gym.registry.items()
        if not isinstance(spec.entry_point, str)
    }
    for env_id in hidden:
        del gym.registry[env_id]
    try:
        yield {spec.name for env_id, spec in hidden.items() if env_id != RLLIB_ENV_ID}
    finally:
        for env_id, spec in hidden.items():
            gym.registry.setdefault(env_id, spec)


def _env_runner_from_name(name: str) -> Any:
    """RLlib's env runner for ``config.environment(name, env_config=RLLIB_TEST_ENV_CONFIG)``.

    Built as ``config.build_algo()`` builds its local env runner (worker_index 0, no remote
    runners; ray/rllib/env/env_runner_group.py), in this process and without Ray: it looks the
    name up in RLlib's registry and calls the creator with an ``EnvContext``.
    """
    from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
    from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner

    config = AlgorithmConfig().environment(name, env_config=dict(RLLIB_TEST_ENV_CONFIG))
    return SingleAgentEnvRunner(config=config, worker_index=0, num_workers=0)


_CREATOR_SHAPE = (
    "def make_my_env(env_config): return TimeLimit(MyCartPoleWithDict(**env_config), "
    f"max_episode_steps={MAX_EPISODE_STEPS})"
)
"""The creator the hints suggest, as notebook 02's exercise writes it."""


def _creator_error(name: str, creator: Callable, error: Exception, hidden: set[str]) -> str:
    """Explains why RLlib could not build the env from ``name``: the message of the verdict."""
    failed = f"RLlib could not build {name!r}: {type(error).__name__}: {str(error).rstrip('.')}."
    if isinstance(error, gym.error.Error) and any(
        f"`{id_name}`" in str(error) for id_name in hidden
    ):
        return (
            f"{failed} Your creator makes an env from a Gymnasium id registered in this "
            "notebook. That works in this process only: Ray's other processes (remote env "
            "runners) never ran your gym.register, so the id does not exist there. Hint: build "
            f"the env from your class, which Ray ships with the creator: {_CREATOR_SHAPE}."
        )
    try:
        parameters = list(inspect.signature(creator).parameters.values())
    except (TypeError, ValueError):  # a callable without a signature: nothing to add
        parameters = None
    positional = (
        inspect.Parameter.POSITIONAL_ONLY,
        inspect.Parameter.POSITIONAL_OR_KEYWORD,
        inspect.Parameter.VAR_POSITIONAL,
    )
    if parameters is not None and not any(p.kind in positional for p in parameters):
        takes = (
            "only keyword arguments (**kwargs)"
            if any(p.kind == inspect.Parameter.VAR_KEYWORD for p in parameters)
            else "no argument"
        )
        return (
            f"{failed} Your creator takes {takes}, but RLlib calls it with one positional "
            "argument, the env_config (an EnvContext, a dict). Hint: "
            f"{_CREATOR_SHAPE}."
        )
    from ray.rllib.env.env_context import EnvContext

    try:
        made = creator(EnvContext(dict(RLLIB_TEST_ENV_CONFIG), worker_index=0, num_workers=0))
    except Exception:  # the learner's creator: RLlib's error above already says what it raised
        return failed
    if isinstance(made, type):
        return (
            f"{failed} Your creator returns the class {made.__name__} itself; RLlib needs a new "
            f"environment, an instance. Hint: call the class: {_CREATOR_SHAPE}."
        )
    if made is None:
        return f"{failed} Your creator returns None. Hint: end it with return, {_CREATOR_SHAPE}."
    if isinstance(made, gym.Env):
        made.close()
    return failed


def _require_registered_with_rllib(name: Any) -> Callable:
    """Raises unless ``name`` is a new name in RLlib's env registry; returns its creator."""
    require(
        not callable(name),
        f"You passed {describe(name)}, not a name. Hint: pass the name you gave "
        "register_env, e.g. 'my_dict_cartpole', and register_env(name, creator) first.",
    )
    require(
        isinstance(name, str),
        f"Expected the name you passed to register_env (a string like 'my_dict_cartpole'), "
        f"got {describe(name)}.",
    )
    require(
        name != ENV_ID,
        f"{ENV_ID!r} is the course's own registration. Hint: register your creator under a "
        "new name, e.g. register_env('my_dict_cartpole', make_my_env).",
    )
    creator = _rllib_creator(name)
    require(
        not (creator is None and name in gym.registry),
        f"{name!r} is a Gymnasium id (gym.register), not a name in RLlib's registry. RLlib "
        "falls back to gym.make for names it does not know, which works only in a process "
        "that registered the id: not in Ray's other processes. Hint: from "
        "ray.tune.registry import register_env; register_env(name, creator), with a creator "
        "that takes the env_config.",
    )
    require(
        creator is not None,
        f"RLlib's registry has no env {name!r}. Hint: call register_env({name!r}, creator) "
        "before the check (names are case-sensitive).",
    )
    return creator


def _require_rllib_env(name: str, env: gym.Env, env_class: type) -> None:
    """Raises unless RLlib's ``env`` is ``env_class`` built with the test ``env_config``."""
    inner = env.unwrapped
    require(
        isinstance(inner, env_class),
        f"RLlib built {name!r} as a {type(inner).__name__}, not your {env_class.__name__}. "
        f"Hint: the creator builds your class: {_CREATOR_SHAPE}.",
    )
    render_mode = getattr(inner, "render_mode", None)
    checked_with = f"Checked with env_config={RLLIB_TEST_ENV_CONFIG}, the env's render_mode is"
    if isinstance(render_mode, Mapping):
        raise ExerciseError(
            f"{checked_with} the whole env_config, {dict(render_mode)}: the creator passed it "
            "as the constructor's first argument. Hint: unpack it into keywords, "
            f"{env_class.__name__}(**env_config)."
        )
    require(
        render_mode == RLLIB_TEST_ENV_CONFIG["render_mode"],
        f"{checked_with} {render_mode!r}: the env_config did not reach the constructor. Hint: "
        f"pass it on, {env_class.__name__}(**env_config).",
    )


def _require_rllib_samples_dicts(name: str, runner: Any) -> None:
    """Raises unless an episode RLlib samples from ``runner`` has dict observations in the space."""
    space = runner.env.single_observation_space
    (episode,) = runner.sample(num_episodes=1, random_actions=True)
    for index in range(len(episode) + 1):
        obs = episode.get_observations(index)
        require(
            isinstance(obs, Mapping) and space.contains(obs),
            f"Observation {index} of an episode RLlib sampled from {name!r} is {describe(obs)}, "
            f"not a dict in the space {space}. Hint: the creator builds your dict CartPole.",
        )


def check_rllib_registration(answer: Any, *, exercise: str, env_class: type) -> str:
    """Checks a name the learner registered with RLlib by having RLlib build the env from it.

    As training does: RLlib's env runner (the local one ``config.build_algo()`` makes) gets
    ``config.environment(name, env_config={"render_mode": "rgb_array"})``, finds the creator in
    RLlib's registry and calls it with the ``EnvContext``; no Ray cluster is needed. Then the
    env must be ``env_class`` with the env_config applied, an episode RLlib samples must hold
    dict observations in the space, and a balancing controller's episode must be truncated at
    500 steps. Gymnasium ids registered in this process with a class as entry point are hidden
    while RLlib builds the env, because a creator that needs them fails on remote env runners.
    Typical mistakes get their own hint: a creator without an argument or with only
    ``**kwargs``, one that returns the class, a name not registered or registered with
    ``gym.register``, an ignored or unpacked-wrong env_config, no step limit.

    Args:
        answer: The name the learner passed to ``register_env``, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 2.4"``.
        env_class: The class the creator should build (the learner's from Exercise 2.2).

    Returns:
        The answer if right, otherwise :data:`course_utils.envs.ENV_ID`, registered with RLlib
        by :func:`course_utils.envs.register_with_rllib`.
    """

    def check(name: Any) -> str:
        creator = _require_registered_with_rllib(name)
        with _only_ids_other_processes_know() as hidden:
            try:
                runner = _env_runner_from_name(name)
            except Exception as error:  # the learner's creator, called by RLlib: explain it
                raise ExerciseError(_creator_error(name, creator, error, hidden)) from error
        try:
            env = runner.env.unwrapped.envs[0]
            _require_rllib_env(name, env, env_class)
            _require_rllib_samples_dicts(name, runner)
            _require_truncated_at_the_limit(
                env,
                f"RLlib's env {name!r}",
                "RLlib adds no step limit, and the class has none of its own (gym.make adds "
                f"one only for a registered id): the creator adds it, {_CREATOR_SHAPE}.",
            )
        finally:
            runner.stop()
        return (
            f"RLlib built {name!r} from its name: a {env_class.__name__} with env_config "
            f"{RLLIB_TEST_ENV_CONFIG} applied, dict observations in its space, episodes "
            f"truncated at {MAX_EPISODE_STEPS} steps."
        )

    def reference() -> str:
        register_with_rllib()
        return ENV_ID

    return checked(exercise, answer, check, reference)
