"""Notebook 07's multi-modal CartPole: a camera image, a vector of velocities, a category.

Importing this module registers the Gymnasium ids :data:`ENV_ID` (``CartPoleWithCamera-v1``)
and :data:`NO_CAMERA_ENV_ID` (``CartPoleWithoutCamera-v1``, notebook 07's ablation without
the camera) in the importing process; :func:`register_with_rllib` registers their creators
with RLlib, as :mod:`course_utils.envs` does for the dict CartPole. :class:`CartPoleCamera`
draws the image from CartPole's state.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.envs.classic_control.cartpole import CartPoleEnv

from course_utils.envs import (
    CAMERA_ENV_ID,
    CART_X_THRESHOLD,
    NO_CAMERA_ENV_ID,
    CartPoleWithDict,
    register_gymnasium_id,
)

ENV_ID = CAMERA_ENV_ID
"""Gymnasium id of the camera CartPole, with CartPole-v1's 500-step limit (the course's ids
are defined in :mod:`course_utils.envs`)."""

CAMERA_SIZE = 32
"""Height and width of the camera image in pixels. 32 rather than 48: a 2-vector and a
``Discrete`` key beside it cost about 2.1 kB per replayed transition instead of 4.7 kB, and the
course's default CNN for it has 3 layers instead of 4; a 1-degree tilt still changes the image
(see :data:`SUPERSAMPLING`)."""

SUPERSAMPLING = 10
"""Each camera pixel is the mean of ``10 x 10`` samples, 0.015 m apart: less than the 0.017 m
by which a 1-degree tilt moves the top of the pole, so some samples change sides. With
``4 x 4`` samples (0.0375 m apart) a 1-degree tilt left some images unchanged."""

INITIAL_PREVIOUS_ACTION = 0
"""``"previous_action"`` after ``reset``, before any push: 0, the same value as a push to the
left (``Discrete(2)`` has no value for "none yet")."""

CART_LEVEL = 128
"""Grey level of the cart in the image (0 is the background)."""

POLE_LEVEL = 255
"""Grey level of the pole, drawn over the cart where they overlap."""

# The camera draws CartPoleEnv.render's scene: its sizes in pixels (locals of render()),
# converted to metres with its scale, so the camera and render("rgb_array") agree (but for
# the pole's width).
_GYMNASIUM_CARTPOLE = CartPoleEnv()

VIEW_WIDTH: float = 2 * CART_X_THRESHOLD
"""Width of the camera's view in metres, 4.8: CartPoleEnv.render's ``world_width``, so the
cart's centre reaches the image's edge when the episode ends. The view is square."""

_RENDER_SCALE = _GYMNASIUM_CARTPOLE.screen_width / VIEW_WIDTH  # 125 pixels per metre

CART_WIDTH = 50.0 / _RENDER_SCALE
"""Cart width in metres, 0.4 (render's ``cartwidth``, 50 px)."""

CART_HEIGHT = 30.0 / _RENDER_SCALE
"""Cart height in metres, 0.24 (render's ``cartheight``, 30 px)."""

CART_CENTRE_HEIGHT = 100 / _RENDER_SCALE
"""Height of the cart's centre above the view's bottom edge in metres, 0.8 (render's
``carty``, 100 px; its comment says the top of the cart, but the cart is drawn around it)."""

AXLE_HEIGHT = CART_HEIGHT / 4
"""Height of the pole's hinge above the cart's centre in metres, 0.06 (render's
``axleoffset``)."""

POLE_WIDTH = 0.2
"""Pole width in metres as the camera draws it: 2.5 times render's (``polewidth``, 10 px, is
0.08 m) and wider than a 0.15 m pixel, so each row of the pole has its two edges in different
pixels and a sideways shift moves grey from one to the other. Render's pole, half a pixel
wide, can tilt by a degree inside one pixel column without changing the image."""

POLE_LENGTH: float = 2 * _GYMNASIUM_CARTPOLE.length
"""Pole length in metres, 1.0 (CartPoleEnv's ``length`` is half the pole's); as in render,
it starts half a pole width below the hinge."""

del _GYMNASIUM_CARTPOLE


class CartPoleCamera:
    """Draws the cart and the pole of a CartPole state as a small grey-scale image.

    The scene is ``CartPoleEnv.render``'s, extended upwards to a square (the extension is
    empty) and in grey: a cart of :data:`CART_LEVEL` and a pole of :data:`POLE_LEVEL`, drawn
    ``pole_width`` wide, on a black background. Each pixel is the mean of ``supersampling x
    supersampling`` point samples inside it (area averaging of an image drawn that much
    larger), so the grey level of a pixel on an edge says how much of it the shape covers,
    and a shift much smaller than a pixel changes the image. The same state always gives the
    same image. ``size`` is in pixels, ``pole_width`` and ``pixel`` (a pixel's width) in metres.

    Raises:
        ValueError: If ``size``, ``supersampling`` or ``pole_width`` is not positive.

    Example:
        >>> camera = CartPoleCamera()
        >>> image = camera.draw(x=0.0, theta=0.0)
        >>> image.shape, image.dtype
        ((32, 32, 1), dtype('uint8'))
        >>> bool((camera.draw(0.0, math.radians(1)) != image).any())  # a 1-degree tilt shows
        True
    """

    def __init__(
        self,
        size: int = CAMERA_SIZE,
        supersampling: int = SUPERSAMPLING,
        pole_width: float = POLE_WIDTH,
    ) -> None:
        if size < 1 or supersampling < 1 or pole_width <= 0:
            raise ValueError(
                "size, supersampling and pole_width must be positive, got "
                f"{size}, {supersampling} and {pole_width}."
            )
        self.size = size
        self.supersampling = supersampling
        self.pole_width = pole_width
        self.pixel = VIEW_WIDTH / size
        # Sample positions in metres, at the centres of a grid `supersampling` times finer:
        # x from the view's left edge (-VIEW_WIDTH / 2), y downwards from its top edge.
        centres = (np.arange(size * supersampling) + 0.5) * (self.pixel / supersampling)
        self._sample_x = centres - VIEW_WIDTH / 2
        self._sample_y = VIEW_WIDTH - centres

    @property
    def shape(self) -> tuple[int, int, int]:
        """The image's shape, ``(size, size, 1)``: height, width, one channel."""
        return (self.size, self.size, 1)

    def draw(self, x: float, theta: float) -> np.ndarray:
        """Draws the cart at position ``x`` with its pole at angle ``theta``: a new uint8 image.

        ``x`` and ``theta`` are CartPole's ``state[0]`` (metres, 0 is the middle of the view)
        and ``state[2]`` (radians, positive: the top leans to the right, as in ``render``).
        Row 0 of the image is the top of the view.
        """
        image = np.zeros(self.shape, np.uint8)
        sin, cos = math.sin(theta), math.cos(theta)
        hinge_y = CART_CENTRE_HEIGHT + AXLE_HEIGHT
        along = (-self.pole_width / 2, POLE_LENGTH - self.pole_width / 2)  # hinge to pole ends
        across = (-self.pole_width / 2, self.pole_width / 2)
        corners_x = [x + a * sin + c * cos for a in along for c in across]
        corners_y = [hinge_y + a * cos - c * sin for a in along for c in across]
        corners_x += [x - CART_WIDTH / 2, x + CART_WIDTH / 2]
        corners_y += [CART_CENTRE_HEIGHT - CART_HEIGHT / 2, CART_CENTRE_HEIGHT + CART_HEIGHT / 2]
        # Only the pixels that the shapes' bounding box touches are sampled: the same image
        # as sampling all of them, faster.
        left = max(math.floor((min(corners_x) + VIEW_WIDTH / 2) / self.pixel), 0)
        right = min(math.ceil((max(corners_x) + VIEW_WIDTH / 2) / self.pixel), self.size)
        top = max(math.floor((VIEW_WIDTH - max(corners_y)) / self.pixel), 0)
        bottom = min(math.ceil((VIEW_WIDTH - min(corners_y)) / self.pixel), self.size)
        if left >= right or top >= bottom:
            return image  # the cart and pole are out of view
        n = self.supersampling
        dx = self._sample_x[left * n : right * n][np.newaxis, :] - x
        y = self._sample_y[top * n : bottom * n][:, np.newaxis]
        cart = (np.abs(dx) <= CART_WIDTH / 2) & (np.abs(y - CART_CENTRE_HEIGHT) <= CART_HEIGHT / 2)
        dy = y - hinge_y
        distance_along = dx * sin + dy * cos
        pole = (
            (distance_along >= along[0])
            & (distance_along <= along[1])
            & (np.abs(dx * cos - dy * sin) <= self.pole_width / 2)
        )
        samples = np.where(pole, POLE_LEVEL, np.where(cart, CART_LEVEL, 0))
        height, width = bottom - top, right - left
        means = samples.reshape(height, n, width, n).mean(axis=(1, 3))
        image[top:bottom, left:right, 0] = np.rint(means)
        return image


def camera_observation_space(size: int = CAMERA_SIZE) -> spaces.Dict:
    """The observation space of :class:`CartPoleWithCamera`.

    Example:
        >>> space = camera_observation_space()
        >>> list(space.keys()), space["camera"].shape, space["previous_action"]
        (['camera', 'motion', 'previous_action'], (32, 32, 1), Discrete(2))
    """
    return spaces.Dict(
        {
            "camera": spaces.Box(0, 255, (size, size, 1), np.uint8),
            # Unbounded, like CartPole-v1's velocities.
            "motion": spaces.Box(-np.inf, np.inf, (2,), np.float32),
            "previous_action": spaces.Discrete(2),
        }
    )


OBSERVATION_KEYS: tuple[str, ...] = tuple(camera_observation_space())
"""The observation's keys in the space's (sorted) order: camera, motion, previous_action."""


def no_camera_observation_space() -> spaces.Dict:
    """The observation space of :class:`CartPoleWithoutCamera`: the camera's minus ``"camera"``.

    Example:
        >>> list(no_camera_observation_space().keys())
        ['motion', 'previous_action']
    """
    keys = camera_observation_space().spaces
    return spaces.Dict({key: space for key, space in keys.items() if key != "camera"})


SIGNAL_LABELS: dict[str, tuple[str, ...]] = {
    "motion": ("cart velocity [m/s]", "pole angular velocity [rad/s]"),
}
"""What each number of the ``"motion"`` vector measures, with its unit."""


def to_camera_observation(
    state: np.ndarray, previous_action: int, camera: CartPoleCamera
) -> dict[str, Any]:
    """Turns CartPole's flat ``[x, x_dot, theta, theta_dot]`` into the camera CartPole's dict.

    Position and angle go into the image only, the velocities into ``"motion"`` only. Every
    value is new (the image is drawn, ``"motion"`` is a copy), so an observation cannot
    change after it is returned.

    Example:
        >>> observation = to_camera_observation(np.array([0.0, 1.0, 0.0, 2.0]), 1, CartPoleCamera())
        >>> observation["motion"], observation["previous_action"]
        (array([1., 2.], dtype=float32), np.int64(1))
    """
    state = np.asarray(state, dtype=np.float32)
    return {
        "camera": camera.draw(float(state[0]), float(state[2])),
        **vector_observation(state, previous_action),
    }


def vector_observation(state: np.ndarray, previous_action: int) -> dict[str, Any]:
    """The keys beside the camera, the whole observation of :class:`CartPoleWithoutCamera`.

    Example:
        >>> vector_observation(np.array([0.0, 1.0, 0.0, 2.0]), 1)
        {'motion': array([1., 2.], dtype=float32), 'previous_action': np.int64(1)}
    """
    state = np.asarray(state, dtype=np.float32)
    return {
        "motion": state[[1, 3]],
        # An int64 scalar: the dtype of Discrete(2), which Gymnasium's checker asks for.
        "previous_action": np.int64(previous_action),
    }


class CartPoleWithCamera(CartPoleWithDict):
    """CartPole-v1 seen through a small camera, with its velocities and the previous action.

    ## Description

    Gymnasium's ``CartPole-v1``, simulated exactly as there (physics, rewards and episode
    ends are untouched), observed the way a robot might observe it: a camera image shows
    where the cart is and how the pole leans, a vector reports the velocities, and a
    category says which way the cart was last pushed. No key holds the whole state: position
    and angle are only in the image, the velocities only in the vector. Notebook 07 trains on
    it with a CNN, an MLP and a one-hot branch, built from the space.

    ## Action Space

    ``Discrete(2)``:

    | Num | Action                 |
    |-----|------------------------|
    | 0   | Push cart to the left  |
    | 1   | Push cart to the right |

    ## Observation Space

    ``Dict({"camera": Box(0, 255, (32, 32, 1), uint8), "motion": Box(2,), "previous_action":
    Discrete(2)})``:

    | Key                 | Observation                                     | Min  | Max |
    |---------------------|-------------------------------------------------|------|-----|
    | ``camera``          | 32 x 32 grey image of the cart and the pole     | 0    | 255 |
    | ``motion`` [0]      | Cart velocity (float32)                         | -Inf | Inf |
    | ``motion`` [1]      | Pole angular velocity (float32)                 | -Inf | Inf |
    | ``previous_action`` | The last action, 0 or 1 (int64)                 | 0    | 1   |

    The camera (:class:`CartPoleCamera`) shows ``render``'s scene, 4.8 m wide (the cart's
    centre at the edge ends the episode), extended upwards to a square: a grey cart (level
    128) and a white pole (255, drawn 0.2 m wide) on black. A pixel is 0.15 m wide and the
    mean of 10 x 10 samples, so a 1-degree tilt changes the image. One image shows no
    motion: the velocities come from ``"motion"``.

    After ``reset``, ``previous_action`` is 0 (:data:`INITIAL_PREVIOUS_ACTION`), the same value
    as a push to the left: no push has happened yet.

    ## Rewards, Starting State, Episode End, Arguments

    Those of :class:`~course_utils.envs.CartPoleWithDict`, i.e. CartPole-v1's: +1 per step;
    the state drawn from [-0.05, 0.05] with ``self.np_random`` (the same seed gives the same
    episode, images included); termination when the pole angle leaves +-12 degrees or the
    cart's centre leaves the image (+-2.4), truncation at 500 steps in the registered id;
    one RLlib ``env_config`` dict or Gymnasium's keyword arguments (``render_mode``,
    ``sutton_barto_reward``). ``render()`` draws CartPole's full-size colour scene, as
    CartPole-v1 does; the camera image is only in the observation.

    ```python
    >>> import gymnasium as gym
    >>> import course_utils.camera_env
    >>> env = gym.make("CartPoleWithCamera-v1", render_mode="rgb_array")
    >>> obs, info = env.reset(seed=0)
    >>> obs["camera"].shape, obs["motion"].dtype, obs["previous_action"]
    ((32, 32, 1), dtype('float32'), np.int64(0))
    >>> obs = env.step(1)[0]
    >>> obs["previous_action"], env.render().shape
    (np.int64(1), (400, 600, 3))
    >>> CartPoleWithCamera({"render_mode": "rgb_array"}).render_mode  # RLlib's style
    'rgb_array'

    ```
    """

    def __init__(self, config: Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        """Creates the environment; the arguments and their checks are CartPoleWithDict's."""
        super().__init__(config, **kwargs)
        self.camera = CartPoleCamera()
        self.observation_space = camera_observation_space(self.camera.size)
        # The action of the last step; the observation reports it.
        self.previous_action = INITIAL_PREVIOUS_ACTION

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, Any]]:
        self.previous_action = INITIAL_PREVIOUS_ACTION
        return super().reset(seed=seed, options=options)

    def step(
        self, action: int | np.integer
    ) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        # Recorded before the observation that reports it; an invalid step (a wrong action,
        # no reset yet) leaves it alone and raises in CartPoleWithDict.step.
        if self.action_space.contains(action) and self.state is not None:
            self.previous_action = int(action)
        return super().step(action)

    def observation(self, state: np.ndarray) -> dict[str, Any]:
        return to_camera_observation(state, self.previous_action, self.camera)


class CartPoleWithoutCamera(CartPoleWithCamera):
    """:class:`CartPoleWithCamera` without its camera: the velocities and the previous action.

    Notebook 07's ablation: the same episodes (physics, rewards, ends, ``previous_action``)
    with the ``"camera"`` key left out, so the cart's position and the pole's angle are
    observed nowhere. No image is drawn, so it steps about as fast as the dict CartPole.
    Observation space: ``Dict({"motion": Box(2,), "previous_action": Discrete(2)})``
    (:func:`no_camera_observation_space`); the registered id is :data:`NO_CAMERA_ENV_ID`;
    the arguments are :class:`CartPoleWithCamera`'s.

    Example:
        >>> env = CartPoleWithoutCamera()
        >>> sorted(env.reset(seed=0)[0])
        ['motion', 'previous_action']
    """

    def __init__(self, config: Mapping[str, Any] | None = None, **kwargs: Any) -> None:
        super().__init__(config, **kwargs)
        self.observation_space = no_camera_observation_space()

    def observation(self, state: np.ndarray) -> dict[str, Any]:
        return vector_observation(state, self.previous_action)  # no image drawn


def register_env() -> None:
    """Registers :data:`ENV_ID` and :data:`NO_CAMERA_ENV_ID` with Gymnasium; calling it again
    does nothing."""
    register_gymnasium_id(ENV_ID, CartPoleWithCamera)
    register_gymnasium_id(NO_CAMERA_ENV_ID, CartPoleWithoutCamera)


def make_env(config: Mapping[str, Any] | None = None) -> gym.Env:
    """Creates the registered environment (with its 500-step limit) from an ``env_config``.

    The env creator that :func:`register_with_rllib` gives RLlib, which calls it with the
    ``env_config`` as an ``EnvContext``; it works in any process, because importing this
    module registers :data:`ENV_ID` there.
    """
    return gym.make(ENV_ID, **dict(config or {}))


def make_no_camera_env(config: Mapping[str, Any] | None = None) -> gym.Env:
    """:func:`make_env` for :data:`NO_CAMERA_ENV_ID`, the ablation without the camera."""
    return gym.make(NO_CAMERA_ENV_ID, **dict(config or {}))


def register_with_rllib() -> None:
    """Registers :func:`make_env` under :data:`ENV_ID` and :func:`make_no_camera_env` under
    :data:`NO_CAMERA_ENV_ID` with RLlib (Ray Tune's env registry).

    ``config.environment(ENV_ID)`` then selects the camera env, in every process of a Ray
    program. Calling this again replaces the entries with the same ones.
    """
    from ray.tune.registry import register_env as rllib_register_env

    rllib_register_env(ENV_ID, make_env)
    rllib_register_env(NO_CAMERA_ENV_ID, make_no_camera_env)


register_env()
