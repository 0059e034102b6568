"""The running example of the course: CartPole whose observation is a dictionary.

Importing this module registers the Gymnasium id :data:`ENV_ID` (``CartPoleWithDict-v1``) in
the importing process, so ``gymnasium.make("CartPoleWithDict-v1")`` works there;
:func:`register_with_rllib` registers the env creator :func:`make_env` with RLlib under the same
name, so ``config.environment(ENV_ID)`` works in every process of a Ray program. Notebook 02
builds both registrations by hand first.

The module also keeps the course's env registry, which the training code reads for any env id:
:data:`COURSE_ENVS` (the course's ids and the module that registers each),
:func:`register_course_env`, :func:`observation_space` and :func:`reward_threshold`.
"""

from __future__ import annotations

import importlib
import os
from collections.abc import Mapping
from types import ModuleType
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

ENV_ID = "CartPoleWithDict-v1"
"""Gymnasium id of the dict CartPole, with CartPole-v1's 500-step limit."""

CAMERA_ENV_ID = "CartPoleWithCamera-v1"
"""Gymnasium id of notebook 07's camera CartPole (:mod:`course_utils.camera_env`)."""

NO_CAMERA_ENV_ID = "CartPoleWithoutCamera-v1"
"""Gymnasium id of the camera CartPole without its camera (notebook 07's ablation)."""

COURSE_ENVS: dict[str, str] = {
    ENV_ID: "course_utils.envs",
    CAMERA_ENV_ID: "course_utils.camera_env",
    NO_CAMERA_ENV_ID: "course_utils.camera_env",
}
"""The course's env ids and the module whose ``register_with_rllib()`` registers each one's
creator (importing the module registers the id with Gymnasium). Names, not modules, so this
module never imports :mod:`course_utils.camera_env`, which builds on it."""

_CARTPOLE_V1 = gym.spec("CartPole-v1")

MAX_EPISODE_STEPS: int = _CARTPOLE_V1.max_episode_steps
"""Episode length at which every course id truncates: CartPole-v1's, 500."""

REWARD_THRESHOLD: float = _CARTPOLE_V1.reward_threshold
"""Return at which a course env counts as solved: CartPole-v1's ``reward_threshold``, 475.0
(of 500). Every course id is registered with it; :func:`reward_threshold` reads it back."""

del _CARTPOLE_V1

ALLOWED_CONFIG_KEYS = ("render_mode", "sutton_barto_reward")
"""Keys an ``env_config`` may hold; they are CartPole-v1's constructor arguments."""

# Gymnasium sets the thresholds in CartPoleEnv.__init__, not on the class, and derives its
# observation bounds from them; reading them from an instance keeps the course's equal to its.
_GYMNASIUM_CARTPOLE = CartPoleEnv()

CART_X_THRESHOLD: float = _GYMNASIUM_CARTPOLE.x_threshold
"""Cart position in metres (2.4) past which the episode ends: the cart's centre hits the edge."""

POLE_ANGLE_THRESHOLD: float = _GYMNASIUM_CARTPOLE.theta_threshold_radians
"""Pole angle in radians (12 degrees, about 0.2095) past which the episode ends."""

del _GYMNASIUM_CARTPOLE

CART_X_LIMIT = 2 * CART_X_THRESHOLD
"""Bound of the observed cart position, 4.8: twice the threshold, as in CartPole-v1, so the
observation of the step that ends an episode still lies in the space."""

POLE_ANGLE_LIMIT = 2 * POLE_ANGLE_THRESHOLD
"""Bound of the observed pole angle in radians, about 0.418 (24 degrees): twice the threshold."""


def dict_observation_space() -> spaces.Dict:
    """The observation space of :class:`CartPoleWithDict`: two float32 Boxes.

    Example:
        >>> space = dict_observation_space()
        >>> list(space.keys()), space["cart"].shape
        (['cart', 'pole'], (2,))
    """
    return spaces.Dict(
        {
            "cart": spaces.Box(
                low=np.array([-CART_X_LIMIT, -np.inf], dtype=np.float32),
                high=np.array([CART_X_LIMIT, np.inf], dtype=np.float32),
                dtype=np.float32,
            ),
            "pole": spaces.Box(
                low=np.array([-POLE_ANGLE_LIMIT, -np.inf], dtype=np.float32),
                high=np.array([POLE_ANGLE_LIMIT, np.inf], dtype=np.float32),
                dtype=np.float32,
            ),
        }
    )


def to_dict_observation(state: np.ndarray) -> dict[str, np.ndarray]:
    """Splits CartPole's flat ``[x, x_dot, theta, theta_dot]`` into the course's dict.

    The two entries are views of one float32 array, not copies. That is safe for what
    :class:`CartPoleWithDict` passes in: ``CartPoleEnv`` returns a new array from every
    ``reset`` and ``step`` and never writes to it again. (Notebook 02 writes the same function
    as ``split_state``.)

    Example:
        >>> to_dict_observation(np.array([1.0, 2.0, 3.0, 4.0]))["pole"]
        array([3., 4.], dtype=float32)
    """
    state = np.asarray(state, dtype=np.float32)
    return {"cart": state[0:2], "pole": state[2:4]}


OBSERVATION_KEYS: tuple[str, ...] = tuple(dict_observation_space())
"""The observation's keys, ``("cart", "pole")``, in the space's (sorted) order, which is the
order in which Gymnasium's ``flatten`` joins them."""

SIGNAL_LABELS: dict[str, tuple[str, ...]] = {
    "cart": ("cart position [m]", "cart velocity [m/s]"),
    "pole": ("pole angle [rad]", "pole angular velocity [rad/s]"),
}
"""What each number of the observation measures, with its unit, by key and index."""

TERMINATION_THRESHOLDS: dict[str, tuple[float | None, ...]] = {
    "cart": (CART_X_THRESHOLD, None),
    "pole": (POLE_ANGLE_THRESHOLD, None),
}
"""Values whose crossing (in either sign) ends an episode, by key and index; ``None``: none."""


def headless_sdl_defaults() -> None:
    """Points pygame (SDL) at its dummy sound driver, and its dummy video driver if no screen.

    Rendering calls ``pygame.init()``, which also opens the sound card and the display; the
    course never plays sound, and on headless machines (CI, containers) both print screens of
    errors. Values already set in the environment are kept. Gymnasium imports pygame only
    inside ``render()``, so calling this before the first render is early enough:
    :meth:`CartPoleWithDict.render` does.
    """
    os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")


class CartPoleWithDict(CartPoleEnv):
    """CartPole-v1 whose observation is a dict: one entry for the cart, one for the pole.

    ## Description

    The classic cart-pole problem of Barto, Sutton and Anderson, exactly as Gymnasium's
    ``CartPole-v1`` simulates it: a pole is hinged on a cart that moves along a frictionless
    track, and the agent keeps the pole upright by pushing the cart left or right. The only
    change is the observation: instead of one array of four numbers, the environment returns a
    dictionary that keeps the cart's and the pole's signals apart, the way a real system keeps
    apart the readings of different sensors.

    ## Action Space

    ``Discrete(2)``:

    | Num | Action                 |
    |-----|------------------------|
    | 0   | Push cart to the left  |
    | 1   | Push cart to the right |

    ## Observation Space

    ``Dict({"cart": Box(2,), "pole": Box(2,)})``, float32:

    | Key          | Observation           | Min                | Max              |
    |--------------|-----------------------|--------------------|------------------|
    | ``cart`` [0] | Cart position         | -4.8               | 4.8              |
    | ``cart`` [1] | Cart velocity         | -Inf               | Inf              |
    | ``pole`` [0] | Pole angle (rad)      | ~ -0.418 (-24 deg) | ~ 0.418 (24 deg) |
    | ``pole`` [1] | Pole angular velocity | -Inf               | Inf              |

    The bounds say what the space may contain, not what an episode visits: the episode ends
    long before the cart or the pole reaches them.

    ## Rewards

    +1 for every step, including the step that ends the episode, so the return equals the
    episode's length (at most 500). With ``sutton_barto_reward=True``: 0 per step and -1 on
    failure, as in CartPole-v1.

    ## Starting State

    All four numbers are drawn uniformly from [-0.05, 0.05] with ``self.np_random``, so the
    same seed gives the same episode.

    ## Episode End

    1. Termination: the pole angle leaves +-12 degrees (+-0.2095 rad).
    2. Termination: the cart position leaves +-2.4 (the cart's centre reaches the edge).
    3. Truncation: the episode reaches 500 steps. The registered id ``CartPoleWithDict-v1``
       adds this limit (a ``TimeLimit`` wrapper); the bare class, like ``CartPoleEnv``, has none.

    ## Arguments

    The constructor takes RLlib's style, one ``env_config`` dict, as well as Gymnasium's
    keyword arguments; both may be mixed. Allowed keys: ``render_mode`` (``None``,
    ``"rgb_array"`` or ``"human"``) and ``sutton_barto_reward`` (bool).

    ```python
    >>> import gymnasium as gym
    >>> import course_utils.envs
    >>> env = gym.make("CartPoleWithDict-v1", render_mode="rgb_array")
    >>> obs, info = env.reset(seed=0)
    >>> sorted(obs)
    ['cart', 'pole']
    >>> CartPoleWithDict({"render_mode": "rgb_array"}).render_mode  # RLlib's style
    'rgb_array'

    ```
    """

    def __init__(self, config: Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        """Creates the environment; ``kwargs`` override ``config`` (an ``EnvContext`` too).

        Raises:
            TypeError: If ``config`` is not a mapping, or ``sutton_barto_reward`` not a bool.
            ValueError: If a key is not one of :data:`ALLOWED_CONFIG_KEYS` or the render mode
                is unknown.
        """
        if config is not None and not isinstance(config, Mapping):
            raise TypeError(
                f"{type(self).__name__} expects its env_config as a dict, got "
                f"{type(config).__name__} ({config!r}). Pass e.g. "
                "{'render_mode': 'rgb_array'} or nothing."
            )
        settings = {**(config or {}), **kwargs}
        unknown = sorted(set(settings) - set(ALLOWED_CONFIG_KEYS))
        if unknown:
            raise ValueError(
                f"Unknown env_config key(s) {unknown} for {type(self).__name__}. "
                f"Allowed keys: {list(ALLOWED_CONFIG_KEYS)}."
            )
        render_mode = settings.get("render_mode")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"Unknown render_mode {render_mode!r}. "
                f"Use one of {self.metadata['render_modes']} or None."
            )
        sutton_barto_reward = settings.get("sutton_barto_reward", False)
        # bool("False") is True: a string from a config file would switch the rewards silently.
        if not isinstance(sutton_barto_reward, bool | np.bool_):
            raise TypeError(
                f"env_config['sutton_barto_reward'] must be True or False (a bool), got "
                f"{sutton_barto_reward!r} (type {type(sutton_barto_reward).__name__}). Fix: pass "
                "{'sutton_barto_reward': False} (the default, +1 per step) or True (0 per step, "
                "-1 on failure), without quotes."
            )
        super().__init__(sutton_barto_reward=bool(sutton_barto_reward), render_mode=render_mode)
        self.observation_space = dict_observation_space()

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        state, info = super().reset(seed=seed, options=options)
        return self.observation(state), info

    def step(
        self, action: int | np.integer
    ) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        """Pushes the cart: a ``ValueError`` for an action other than 0 or 1, a
        ``RuntimeError`` before :meth:`reset`."""
        if not self.action_space.contains(action):
            raise ValueError(
                f"Invalid action {action!r} ({type(action).__name__}). "
                f"{type(self).__name__}'s action space is Discrete(2): use 0 (push left) "
                "or 1 (push right)."
            )
        if self.state is None:
            raise RuntimeError(
                f"{type(self).__name__}.step() was called before reset(). "
                "Call env.reset(seed=...) first to start an episode."
            )
        state, reward, terminated, truncated, info = super().step(action)
        return self.observation(state), reward, terminated, truncated, info

    def observation(self, state: np.ndarray) -> dict[str, Any]:
        """The observation of CartPole's ``state``; a subclass with another observation
        overrides it (and ``observation_space``), as notebook 07's camera CartPole does."""
        return to_dict_observation(state)

    def render(self) -> np.ndarray | None:
        """Draws the current state as CartPoleEnv does, on machines without a screen too:
        a ``(400, 600, 3)`` RGB frame for ``"rgb_array"``, else None."""
        headless_sdl_defaults()
        return super().render()


def register_gymnasium_id(env_id: str, env_class: type[gym.Env]) -> None:
    """Registers a course env class with Gymnasium, with CartPole-v1's step limit and reward
    threshold; calling it again does nothing."""
    if env_id not in gym.registry:
        gym.register(
            id=env_id,
            entry_point=f"{env_class.__module__}:{env_class.__name__}",
            max_episode_steps=MAX_EPISODE_STEPS,
            reward_threshold=REWARD_THRESHOLD,
        )


def register_env() -> None:
    """Registers :data:`ENV_ID` with Gymnasium; calling it again does nothing."""
    register_gymnasium_id(ENV_ID, CartPoleWithDict)


def make_env(config: Mapping[str, Any] | None = None) -> gym.Env:
    """Creates the registered environment (with its 500-step limit) from an ``env_config``.

    The env creator that :func:`register_with_rllib` gives RLlib, which calls it with one
    argument, the ``env_config`` as an ``EnvContext`` (a dict). ``gym.make(ENV_ID)`` works in
    any process that runs it: RLlib ships this function to its processes by reference to this
    module, and importing the module there registers :data:`ENV_ID` (notebook 02 explains why
    an id registered by hand in a notebook does not travel).
    """
    return gym.make(ENV_ID, **dict(config or {}))


def register_with_rllib() -> None:
    """Registers :func:`make_env` with RLlib (Ray Tune's env registry) under :data:`ENV_ID`.

    ``ray.tune.registry.register_env(ENV_ID, make_env)``, as notebook 02 writes it by hand;
    ``config.environment(ENV_ID)`` then selects it. Gymnasium's registry lives in one process;
    RLlib's is stored in Ray's key-value store once Ray starts, so env runners in other
    processes find the creator too. Calling this again replaces the entry with the same one.
    """
    from ray.tune.registry import register_env as rllib_register_env

    rllib_register_env(ENV_ID, make_env)


def _registering_module(env_id: str) -> ModuleType | None:
    """The module of :data:`COURSE_ENVS` for ``env_id``, imported (which registers the id with
    Gymnasium in this process); None for an id that is not the course's."""
    name = COURSE_ENVS.get(env_id)
    return None if name is None else importlib.import_module(name)


def register_course_env(env_id: str) -> None:
    """Registers ``env_id``'s creator with RLlib if it is one of :data:`COURSE_ENVS`.

    Any other id is one RLlib makes with ``gym.make``, so it must be registered with
    Gymnasium in every process that samples (with ``num_env_runners=0``, only this one).
    """
    module = _registering_module(env_id)
    if module is not None:
        module.register_with_rllib()


def observation_space(env_id: str) -> gym.Space:
    """The observation space of the Gymnasium env ``env_id`` (made once, then closed)."""
    _registering_module(env_id)
    env = gym.make(env_id)
    try:
        return env.observation_space
    finally:
        env.close()


def reward_threshold(env_id: str) -> float:
    """The return at which the Gymnasium env ``env_id`` counts as solved, from its spec.

    Raises:
        ValueError: If the env's spec has no ``reward_threshold``.

    Example:
        >>> reward_threshold(ENV_ID)
        475.0
    """
    _registering_module(env_id)
    threshold = gym.spec(env_id).reward_threshold
    if threshold is None:
        raise ValueError(
            f"The Gymnasium env {env_id!r} has no reward_threshold in its spec, so there is no "
            "return at which it counts as solved. Fix: set the settings' target_return, or "
            f"register the env with gym.register(id={env_id!r}, ..., reward_threshold=...)."
        )
    return float(threshold)


register_env()
