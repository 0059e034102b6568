"""The environments' contract: valid Gymnasium envs that are CartPole-v1 with a new observation.

The contract tests run on both :class:`~course_utils.envs.CartPoleWithDict` and notebook 07's
:class:`~course_utils.camera_env.CartPoleWithCamera` (the ``variant`` fixture); the tests of
the dict CartPole's own space follow them. ``test_camera_env.py`` tests the camera.
"""

from __future__ import annotations

import dataclasses
import doctest
import gc
import math
import os
import re
import subprocess
import sys
import warnings
from collections.abc import Callable, Iterator
from types import ModuleType
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.envs.classic_control.cartpole import CartPoleEnv
from gymnasium.utils.env_checker import check_env
from gymnasium.wrappers import TimeLimit
from helpers import balancing_policy
from ray.rllib.env.env_context import EnvContext

from course_utils import camera_env, envs
from course_utils.camera_env import CartPoleCamera, CartPoleWithCamera, to_camera_observation
from course_utils.envs import CartPoleWithDict, dict_observation_space, to_dict_observation

# check_env warns about every infinite Box bound. The velocities are unbounded by design, as in
# CartPole-v1, so exactly these warnings are expected; any other warning fails the test.
INFINITE_BOUND_WARNING = r"A Box observation space (minimum|maximum) value is -?infinity"
# check_env also warns that a made env is wrapped; checking gym.make's env is the point here.
WRAPPED_ENV_WARNING = r"is different from the unwrapped version"

Controller = Callable[[np.ndarray], int]


@dataclasses.dataclass(frozen=True)
class EnvUnderTest:
    """One environment the contract tests run on.

    Attributes:
        module: Its module, which defines ``ENV_ID``, ``register_env``, ``make_env`` and
            ``register_with_rllib``.
        env_class: The environment class.
        expected_observation: The observation the env must return for CartPole-v1's flat
            state and the action that led to it (None right after a reset).
    """

    module: ModuleType
    env_class: type[CartPoleEnv]
    expected_observation: Callable[[np.ndarray, int | None], dict[str, Any]]

    @property
    def env_id(self) -> str:
        """The registered Gymnasium id."""
        return self.module.ENV_ID


def _expected_camera_observation(state: np.ndarray, action: int | None) -> dict[str, Any]:
    previous = camera_env.INITIAL_PREVIOUS_ACTION if action is None else action
    return to_camera_observation(state, previous, CartPoleCamera())


VARIANTS = {
    "dict": EnvUnderTest(envs, CartPoleWithDict, lambda state, _: to_dict_observation(state)),
    "camera": EnvUnderTest(camera_env, CartPoleWithCamera, _expected_camera_observation),
}


@pytest.fixture(params=list(VARIANTS.values()), ids=list(VARIANTS))
def variant(request: pytest.FixtureRequest) -> EnvUnderTest:
    """Each environment under contract, in turn."""
    return request.param


@pytest.fixture
def env(variant: EnvUnderTest) -> Iterator[CartPoleEnv]:
    """A bare (unwrapped, unlimited) environment of the variant, closed afterwards."""
    environment = variant.env_class()
    yield environment
    environment.close()


def balancing_controller(state: np.ndarray) -> int:
    """The shared balancing policy, on CartPole-v1's flat ``[x, x_dot, theta, theta_dot]``."""
    return balancing_policy(to_dict_observation(state))


def random_controller(seed: int) -> Controller:
    """Returns a controller that ignores the state and pushes at random, reproducibly.

    Args:
        seed: Seed of the action sequence.
    """
    rng = np.random.default_rng(seed)
    return lambda _state: int(rng.integers(2))


def _assert_same_observation(actual: dict[str, Any], expected: dict[str, Any]) -> None:
    """Asserts equal keys (in order), and per key equal values, dtypes and shapes."""
    assert list(actual) == list(expected)
    for key, value in expected.items():
        assert np.asarray(actual[key]).dtype == np.asarray(value).dtype, key
        np.testing.assert_array_equal(actual[key], value, strict=True, err_msg=key)


def _check_env_warnings(environment: gym.Env, *expected: str) -> list[str]:
    """Runs Gymnasium's check_env and returns the warnings that match none of ``expected``.

    Earlier tests' garbage is collected first: an object they left unclosed (a socket) warns
    when it is collected, and that warning is not check_env's."""
    gc.collect()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(environment)
    messages = [str(w.message) for w in caught]
    return [m for m in messages if not any(re.search(p, m) for p in expected)]


def test_check_env_passes_on_unwrapped_env(variant: EnvUnderTest) -> None:
    """check_env passes on the env itself (with a spec, so every render mode is tried too)."""
    environment = gym.make(variant.env_id).unwrapped
    assert isinstance(environment, variant.env_class)
    try:
        unexpected = _check_env_warnings(environment, INFINITE_BOUND_WARNING)
    finally:
        environment.close()
    assert not unexpected, unexpected


def test_check_env_passes_on_made_env(variant: EnvUnderTest) -> None:
    """check_env passes on gym.make(ENV_ID), wrappers included."""
    environment = gym.make(variant.env_id)
    try:
        unexpected = _check_env_warnings(environment, INFINITE_BOUND_WARNING, WRAPPED_ENV_WARNING)
    finally:
        environment.close()
    assert not unexpected, unexpected


def _random_episode(env_id: str, seed: int, max_steps: int = 100) -> list[dict[str, Any]]:
    """Plays one episode with actions sampled from the env's action space seeded by ``seed``."""
    environment = gym.make(env_id)
    environment.action_space.seed(seed)
    observation, _ = environment.reset(seed=seed)
    observations = [observation]
    for _ in range(max_steps):
        observation, _, terminated, truncated, _ = environment.step(
            environment.action_space.sample()
        )
        observations.append(observation)
        if terminated or truncated:
            break
    environment.close()
    return observations


def test_same_seed_gives_the_same_episode(variant: EnvUnderTest) -> None:
    """Reset and action space seeded alike give identical observations, step by step."""
    first = _random_episode(variant.env_id, seed=7)
    second = _random_episode(variant.env_id, seed=7)
    assert len(first) == len(second) > 2
    for a, b in zip(first, second, strict=True):
        _assert_same_observation(a, b)


def test_different_seeds_give_different_starts(env: CartPoleEnv) -> None:
    """Different seeds start from different states; each start lies in [-0.05, 0.05]."""
    starts = []
    for seed in range(5):
        env.reset(seed=seed)
        starts.append(tuple(env.state))
    assert len(set(starts)) == len(starts)
    assert all(np.all(np.abs(start) <= 0.05) for start in starts)


def _compare_with_cartpole(
    variant: EnvUnderTest, seed: int, controller: Controller, **kwargs: object
) -> tuple[int, bool]:
    """Runs CartPole-v1 and the variant side by side and asserts they agree at every step.

    Args:
        variant: The environment compared with CartPole-v1.
        seed: The reset seed, the same for both.
        controller: Chooses each action from CartPole-v1's flat observation; both envs get it.
        **kwargs: Passed to both ``gym.make`` calls.

    Returns:
        ``(steps, truncated)`` of the episode.
    """
    reference, environment = gym.make("CartPole-v1", **kwargs), gym.make(variant.env_id, **kwargs)
    expected, _ = reference.reset(seed=seed)
    observation, _ = environment.reset(seed=seed)
    action = None
    steps, done, truncated = 0, False, False
    while not done:
        _assert_same_observation(observation, variant.expected_observation(expected, action))
        action = controller(expected)
        expected, reward_ref, terminated_ref, truncated_ref, _ = reference.step(action)
        observation, reward, terminated, truncated, _ = environment.step(action)
        steps += 1
        assert (reward, terminated, truncated) == (reward_ref, terminated_ref, truncated_ref), (
            f"step {steps}"
        )
        done = terminated or truncated
    _assert_same_observation(observation, variant.expected_observation(expected, action))
    reference.close()
    environment.close()
    return steps, truncated


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_balanced_episode_equals_cartpole_until_truncation(
    variant: EnvUnderTest, seed: int
) -> None:
    """A balanced episode matches CartPole-v1 at every step and truncates at step 500."""
    steps, truncated = _compare_with_cartpole(variant, seed, balancing_controller)
    assert (steps, truncated) == (envs.MAX_EPISODE_STEPS, True)


@pytest.mark.parametrize("seed", [3, 4])
def test_random_episode_equals_cartpole_until_termination(variant: EnvUnderTest, seed: int) -> None:
    """A random episode matches CartPole-v1 at every step and ends by termination."""
    steps, truncated = _compare_with_cartpole(variant, seed, random_controller(seed))
    assert steps < envs.MAX_EPISODE_STEPS
    assert not truncated


def test_sutton_barto_reward_equals_cartpole(variant: EnvUnderTest) -> None:
    """With sutton_barto_reward=True the rewards (0, then -1 on failure) match CartPole-v1."""
    steps, truncated = _compare_with_cartpole(
        variant, 5, random_controller(5), sutton_barto_reward=True
    )
    assert steps < envs.MAX_EPISODE_STEPS and not truncated


def test_every_observation_of_an_episode_is_in_the_space(variant: EnvUnderTest) -> None:
    """The space contains the reset observation and every step's, up to the episode's end."""
    environment = gym.make(variant.env_id)
    observation, _ = environment.reset(seed=11)
    observations = [observation]
    done = False
    while not done:
        state = np.asarray(environment.unwrapped.state, dtype=np.float32)
        observation, _, terminated, truncated, _ = environment.step(balancing_controller(state))
        observations.append(observation)
        done = terminated or truncated
    assert len(observations) == envs.MAX_EPISODE_STEPS + 1
    for index, observation in enumerate(observations):
        assert environment.observation_space.contains(observation), (index, observation)
    environment.close()


def test_observations_do_not_change_after_they_are_returned(env: CartPoleEnv) -> None:
    """An observation kept from one step (as a replay buffer keeps it) is unchanged by the
    steps after it: no value is a view of something the env writes to again."""
    kept = [env.reset(seed=4)[0]]
    snapshots = [{key: np.array(value) for key, value in kept[0].items()}]
    for action in (0, 1, 1, 0, 1, 0):
        observation = env.step(action)[0]
        kept.append(observation)
        snapshots.append({key: np.array(value) for key, value in observation.items()})
    for observation, snapshot in zip(kept, snapshots, strict=True):
        _assert_same_observation(observation, snapshot)


def _assert_rgb_frame(frame: object) -> None:
    """Asserts that ``frame`` is a non-blank (H, W, 3) uint8 picture."""
    assert isinstance(frame, np.ndarray)
    assert frame.ndim == 3 and frame.shape[2] == 3 and frame.shape[0] > 0 and frame.shape[1] > 0
    assert frame.dtype == np.uint8
    assert frame.min() < frame.max(), "the frame is blank"


def _run_python(code: str, *hidden: str) -> subprocess.CompletedProcess:
    """Runs ``code`` in a fresh Python whose environment lacks the variables ``hidden``."""
    env = {k: v for k, v in os.environ.items() if k not in hidden}
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )


def test_importing_the_module_leaves_os_environ_alone(variant: EnvUnderTest) -> None:
    """Importing the env's module changes no environment variable (Gymnasium's own import
    sets PYGAME_HIDE_SUPPORT_PROMPT, so the snapshot is taken after it)."""
    code = (
        f"import os, gymnasium; before = dict(os.environ); import {variant.module.__name__}; "
        "print(dict(os.environ) == before)"
    )
    assert _run_python(code, "SDL_AUDIODRIVER", "SDL_VIDEODRIVER").stdout.strip() == "True"


def test_rendering_needs_no_screen_or_sound_card(variant: EnvUnderTest) -> None:
    """With no display, the first render chooses pygame's dummy drivers and prints no errors."""
    code = (
        f"import os, gymnasium as gym; from {variant.module.__name__} import ENV_ID; "
        "env = gym.make(ENV_ID, render_mode='rgb_array'); env.reset(seed=0); "
        "print(env.render().shape, os.environ['SDL_AUDIODRIVER'], os.environ['SDL_VIDEODRIVER'])"
    )
    hidden = ("DISPLAY", "WAYLAND_DISPLAY", "SDL_AUDIODRIVER", "SDL_VIDEODRIVER")
    result = _run_python(code, *hidden)
    assert result.stdout.strip() == "(400, 600, 3) dummy dummy"
    assert "ALSA" not in result.stderr and "error" not in result.stderr.lower(), result.stderr


def test_rgb_array_render_headless(variant: EnvUnderTest) -> None:
    """render_mode="rgb_array" returns an (H, W, 3) uint8 frame on a machine with no screen."""
    environment = gym.make(variant.env_id, render_mode="rgb_array")
    environment.reset(seed=0)
    frame = environment.render()
    environment.close()
    _assert_rgb_frame(frame)


@pytest.mark.parametrize(
    "config",
    [{"render_mode": "rgb_array"}, EnvContext({"render_mode": "rgb_array"}, worker_index=1)],
    ids=["dict", "EnvContext"],
)
def test_env_config_style_construction(variant: EnvUnderTest, config: dict) -> None:
    """RLlib's style, one env_config (a dict or an EnvContext), configures the env."""
    environment = variant.env_class(config)
    assert environment.render_mode == "rgb_array"
    environment.reset(seed=0)
    _assert_rgb_frame(environment.render())
    environment.close()


def test_keyword_arguments_override_env_config(variant: EnvUnderTest) -> None:
    """Gymnasium keyword arguments win over the env_config's values."""
    environment = variant.env_class({"render_mode": "rgb_array"}, render_mode=None)
    assert environment.render_mode is None
    environment = variant.env_class({"sutton_barto_reward": True})
    environment.reset(seed=0)
    assert environment.step(0)[1] == 0.0


@pytest.mark.parametrize("action", [2, -1, "left", 0.5])
def test_invalid_action_raises_value_error(env: CartPoleEnv, action: object) -> None:
    """An action outside Discrete(2) raises ValueError naming the action and the allowed 0/1."""
    env.reset(seed=0)
    expected = (
        rf"Invalid action {re.escape(repr(action))} .*use 0 \(push left\) or 1 \(push right\)"
    )
    with pytest.raises(ValueError, match=expected):
        env.step(action)


@pytest.mark.parametrize("action", [0, 1, np.int64(1)])
def test_valid_actions_are_accepted(env: CartPoleEnv, action: object) -> None:
    """0, 1 and NumPy integers (what RLlib passes) step the env."""
    env.reset(seed=0)
    observation, reward, *_ = env.step(action)
    assert reward == 1.0 and list(observation) == list(env.observation_space.spaces)


def test_step_before_reset_raises_runtime_error(env: CartPoleEnv) -> None:
    """step() before reset() raises RuntimeError telling the learner to call reset first."""
    with pytest.raises(RuntimeError, match=r"step\(\) was called before reset\(\).*env\.reset"):
        env.step(0)


def test_unknown_env_config_key_raises_value_error(variant: EnvUnderTest) -> None:
    """An unknown env_config key raises ValueError naming it and listing the allowed keys."""
    allowed = re.escape(str(list(envs.ALLOWED_CONFIG_KEYS)))  # both envs take the same keys
    with pytest.raises(ValueError, match=rf"\['colour'\].*Allowed keys: {allowed}"):
        variant.env_class({"colour": "red"})
    with pytest.raises(ValueError, match=rf"\['gravity'\].*Allowed keys: {allowed}"):
        variant.module.make_env({"gravity": 1.0})  # what an RLlib env runner calls


@pytest.mark.parametrize("value", ["False", "true", 0, None])
def test_sutton_barto_reward_that_is_not_a_bool_raises_type_error(
    variant: EnvUnderTest, value: object
) -> None:
    """``sutton_barto_reward="False"`` (from a config file) is refused, not taken as True."""
    expected = r"sutton_barto_reward'\] must be True or False \(a bool\), got "
    with pytest.raises(TypeError, match=expected + re.escape(repr(value))):
        variant.env_class({"sutton_barto_reward": value})
    environment = variant.env_class(sutton_barto_reward=np.bool_(True))  # NumPy's bool is one
    environment.reset(seed=0)
    assert environment.step(0)[1] == 0.0


@pytest.mark.parametrize("config", [["render_mode", "rgb_array"], "rgb_array", 1])
def test_non_dict_env_config_raises_type_error(variant: EnvUnderTest, config: object) -> None:
    """A config that is not a mapping raises TypeError naming its type and showing a dict."""
    name = type(config).__name__
    with pytest.raises(
        TypeError, match=rf"as a dict, got {name} .*\{{'render_mode': 'rgb_array'\}}"
    ):
        variant.env_class(config)


def test_unknown_render_mode_raises_value_error(variant: EnvUnderTest) -> None:
    """An unknown render mode raises ValueError naming it and the modes that exist."""
    with pytest.raises(ValueError, match=r"Unknown render_mode 'rgb'.*'human'.*'rgb_array'"):
        variant.env_class({"render_mode": "rgb"})


def test_env_id_is_registered_with_cartpole_v1_limit(variant: EnvUnderTest) -> None:
    """ENV_ID is in Gymnasium's registry, pointing at the class, with a 500-step limit."""
    assert variant.env_id in gym.registry
    spec = gym.spec(variant.env_id)
    assert spec.max_episode_steps == envs.MAX_EPISODE_STEPS == 500
    assert spec.entry_point == f"{variant.module.__name__}:{variant.env_class.__name__}"
    assert spec.reward_threshold == gym.spec("CartPole-v1").reward_threshold


def test_register_env_again_is_a_silent_no_op(variant: EnvUnderTest) -> None:
    """A second register_env() neither warns (Gymnasium warns on overriding) nor swaps the spec."""
    spec = gym.registry[variant.env_id]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        variant.module.register_env()
    assert gym.registry[variant.env_id] is spec


def test_make_env_adds_time_limit_and_passes_config(variant: EnvUnderTest) -> None:
    """make_env(env_config) gives the registered env: TimeLimit(500) and the config applied."""
    environment = variant.module.make_env({"render_mode": "rgb_array"})
    wrapper: gym.Env = environment
    limits = []
    while isinstance(wrapper, gym.Wrapper):
        if isinstance(wrapper, TimeLimit):
            limits.append(wrapper)
        wrapper = wrapper.env
    assert len(limits) == 1
    assert environment.spec is not None and environment.spec.max_episode_steps == 500
    assert isinstance(environment.unwrapped, variant.env_class)
    assert environment.unwrapped.render_mode == "rgb_array"
    assert isinstance(variant.module.make_env().unwrapped, variant.env_class)
    environment.close()


def test_register_with_rllib_registers_the_creator(variant: EnvUnderTest) -> None:
    """register_with_rllib() puts make_env in RLlib's registry under ENV_ID."""
    from ray.tune.registry import ENV_CREATOR, _global_registry

    variant.module.register_with_rllib()
    assert _global_registry.contains(ENV_CREATOR, variant.env_id)
    creator = _global_registry.get(ENV_CREATOR, variant.env_id)
    environment = creator(EnvContext({}, worker_index=0))
    assert isinstance(environment.unwrapped, variant.env_class)
    environment.close()


def test_module_docstring_examples_run(variant: EnvUnderTest) -> None:
    """Every >>> example in the env's module runs and prints what its docstring says."""
    results = doctest.testmod(variant.module, optionflags=doctest.ELLIPSIS)
    assert results.attempted >= 5, "the docstring examples were not found"
    assert results.failed == 0


# --- The course's env registry ----------------------------------------------------------------


def test_every_course_env_is_registered_with_the_reward_threshold() -> None:
    """Each id of COURSE_ENVS is registered with REWARD_THRESHOLD (CartPole-v1's 475), and
    reward_threshold reads it back from the spec."""
    assert envs.REWARD_THRESHOLD == gym.spec("CartPole-v1").reward_threshold == 475.0
    assert set(envs.COURSE_ENVS) == {envs.ENV_ID, envs.CAMERA_ENV_ID, envs.NO_CAMERA_ENV_ID}
    assert (camera_env.ENV_ID, camera_env.NO_CAMERA_ENV_ID) == (
        envs.CAMERA_ENV_ID,
        envs.NO_CAMERA_ENV_ID,
    )
    for env_id in envs.COURSE_ENVS:
        assert gym.spec(env_id).reward_threshold == envs.REWARD_THRESHOLD
        assert envs.reward_threshold(env_id) == envs.REWARD_THRESHOLD


def test_reward_threshold_of_another_env_and_of_one_without_a_threshold() -> None:
    """Any Gymnasium id works; a spec without a threshold raises, naming the id and the fix."""
    assert envs.reward_threshold("CartPole-v1") == 475.0
    assert envs.reward_threshold("Acrobot-v1") == gym.spec("Acrobot-v1").reward_threshold
    env_id = "CourseTestNoThreshold-v0"
    gym.register(id=env_id, entry_point="course_utils.envs:CartPoleWithDict")
    try:
        with pytest.raises(
            ValueError, match=rf"'{env_id}' has no reward_threshold.*target_return.*gym.register"
        ):
            envs.reward_threshold(env_id)
    finally:
        del gym.registry[env_id]


def test_register_course_env_registers_each_course_id_with_rllib() -> None:
    """register_course_env puts each course id's creator in RLlib's registry; another id is
    left to gym.make (nothing registered)."""
    from ray.tune.registry import ENV_CREATOR, _global_registry

    for env_id in envs.COURSE_ENVS:
        envs.register_course_env(env_id)
        assert _global_registry.contains(ENV_CREATOR, env_id), env_id
    envs.register_course_env("CartPole-v1")
    assert not _global_registry.contains(ENV_CREATOR, "CartPole-v1")


def test_observation_space_of_each_course_env() -> None:
    """observation_space makes the env once for its space, the camera ids included."""
    assert envs.observation_space(envs.ENV_ID) == dict_observation_space()
    assert envs.observation_space(envs.CAMERA_ENV_ID) == camera_env.camera_observation_space()
    assert envs.observation_space(envs.NO_CAMERA_ENV_ID) == (
        camera_env.no_camera_observation_space()
    )


def test_envs_does_not_import_camera_env() -> None:
    """camera_env builds on envs, so envs names it in COURSE_ENVS without importing it; the
    camera ids are registered with Gymnasium only once they are asked for."""
    code = (
        "import sys, gymnasium as gym; from course_utils import envs; "
        "before = 'course_utils.camera_env' in sys.modules; "
        "space = envs.observation_space(envs.CAMERA_ENV_ID); "
        "print(before, 'course_utils.camera_env' in sys.modules, sorted(space))"
    )
    output = _run_python(code).stdout.strip()
    assert output == "False True ['camera', 'motion', 'previous_action']"


# --- The dict CartPole's own observation ------------------------------------------------------


def test_observation_space_keys_shapes_dtypes_and_bounds() -> None:
    """The space is Dict(cart, pole) of float32 (2,) Boxes with CartPole-v1's bounds."""
    space = dict_observation_space()
    assert list(space.keys()) == ["cart", "pole"]
    for key in ("cart", "pole"):
        assert space[key].shape == (2,)
        assert space[key].dtype == np.float32
    assert space["cart"].high[0] == pytest.approx(4.8)
    assert space["pole"].high[0] == pytest.approx(2 * math.radians(12))
    assert space["pole"].high[0] == pytest.approx(0.418, abs=1e-3)
    for key in ("cart", "pole"):
        np.testing.assert_array_equal(space[key].low, -space[key].high)
        assert space[key].high[1] == np.inf
    flat_space = gym.make("CartPole-v1").observation_space
    np.testing.assert_array_equal(
        np.concatenate([space["cart"].high, space["pole"].high]), flat_space.high
    )
    assert CartPoleWithDict().observation_space == space


def test_cartpole_facts_come_from_gymnasium_and_fit_the_space() -> None:
    """The thresholds are CartPoleEnv's (2.4 m, 12 degrees), the bounds twice them, and the
    keys, signal labels and thresholds describe every number of the space."""
    x_threshold, angle_threshold = envs.CART_X_THRESHOLD, envs.POLE_ANGLE_THRESHOLD
    assert x_threshold == pytest.approx(2.4)
    assert angle_threshold == pytest.approx(math.radians(12))
    assert (2 * x_threshold, 2 * angle_threshold) == (envs.CART_X_LIMIT, envs.POLE_ANGLE_LIMIT)
    space = dict_observation_space()
    assert envs.OBSERVATION_KEYS == tuple(space) == ("cart", "pole")
    for table in (envs.SIGNAL_LABELS, envs.TERMINATION_THRESHOLDS):
        assert tuple(table) == envs.OBSERVATION_KEYS
        assert all(len(table[key]) == space[key].shape[0] for key in space)
    assert envs.TERMINATION_THRESHOLDS["cart"][0] == envs.CART_X_THRESHOLD


def test_to_dict_observation_splits_into_float32_pairs() -> None:
    """The flat state splits into float32 cart/pole arrays, whatever the input's dtype."""
    observation = to_dict_observation(np.array([1.0, 2.0, 3.0, 4.0]))
    np.testing.assert_array_equal(observation["cart"], [1.0, 2.0])
    np.testing.assert_array_equal(observation["pole"], [3.0, 4.0])
    assert observation["cart"].dtype == observation["pole"].dtype == np.float32
