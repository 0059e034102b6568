"""Notebook 07's camera CartPole: what the image shows, the other keys, the model and replay.

The contract it shares with the dict CartPole (check_env, CartPole-v1's dynamics step by step,
registration, env_config) is tested in ``test_envs.py``; the same contract tests run here on
the ablation without the camera (``CartPoleWithoutCamera-v1``), at the end of the file.
"""

from __future__ import annotations

import math
import types
from collections.abc import Iterator

import gymnasium as gym
import numpy as np
import pytest
import test_envs
import torch
from PIL import Image
from ray.rllib.algorithms.dqn import DQNConfig
from ray.rllib.core.columns import Columns
from ray.rllib.core.models.base import ENCODER_OUT
from ray.rllib.core.models.configs import CNNEncoderConfig, MLPEncoderConfig
from ray.rllib.env.single_agent_env_runner import SingleAgentEnvRunner
from ray.rllib.utils.torch_utils import convert_to_torch_tensor

from course_utils import camera_env
from course_utils.camera_env import (
    CAMERA_SIZE,
    CART_LEVEL,
    ENV_ID,
    INITIAL_PREVIOUS_ACTION,
    NO_CAMERA_ENV_ID,
    POLE_LEVEL,
    SUPERSAMPLING,
    VIEW_WIDTH,
    CartPoleCamera,
    CartPoleWithCamera,
    CartPoleWithoutCamera,
    camera_observation_space,
    no_camera_observation_space,
    to_camera_observation,
)
from course_utils.diagram import describe_network
from course_utils.envs import CART_X_THRESHOLD, POLE_ANGLE_THRESHOLD, headless_sdl_defaults
from course_utils.evaluation import stack_observations
from course_utils.models import (
    ConvertedInputEncoderConfig,
    OneHot,
    ToFloat,
    build_module_from_config,
    configure_model,
    default_conv_filters,
    dict_encoder_config,
)
from course_utils.replay import DictReplayBuffer

ONE_DEGREE = math.radians(1)

RENDER_POLE_WIDTH = 0.08
"""CartPoleEnv.render's pole width in metres: its ``polewidth``, 10 px at 125 px per metre."""


@pytest.fixture(scope="module")
def camera() -> CartPoleCamera:
    """The camera the environment uses (32 px, 10 x 10 samples per pixel, a 0.2 m pole)."""
    return CartPoleCamera()


@pytest.fixture
def env() -> Iterator[CartPoleWithCamera]:
    """A bare camera CartPole, closed afterwards."""
    environment = CartPoleWithCamera()
    yield environment
    environment.close()


def episode_states(count: int, seed: int = 0) -> np.ndarray:
    """``count`` random ``(x, theta)`` pairs inside an episode's range (|x| <= 2.4 m,
    |theta| <= 12 degrees)."""
    rng = np.random.default_rng(seed)
    return np.column_stack(
        [
            rng.uniform(-CART_X_THRESHOLD, CART_X_THRESHOLD, count),
            rng.uniform(-POLE_ANGLE_THRESHOLD, POLE_ANGLE_THRESHOLD, count),
        ]
    )


def collect(count: int, seed: int = 0) -> tuple[list[dict], np.ndarray, list[dict], np.ndarray]:
    """``count`` transitions of the registered env under random actions, resetting as needed.

    Returns:
        ``(observations, actions, next_observations, terminateds)``.
    """
    environment = gym.make(ENV_ID)
    rng = np.random.default_rng(seed)
    observation, _ = environment.reset(seed=seed)
    observations, actions, next_observations, terminateds = [], [], [], []
    for _ in range(count):
        action = int(rng.integers(2))
        next_observation, _, terminated, truncated, _ = environment.step(action)
        observations.append(observation)
        actions.append(action)
        next_observations.append(next_observation)
        terminateds.append(terminated)
        observation = next_observation
        if terminated or truncated:
            observation, _ = environment.reset()
    environment.close()
    return observations, np.array(actions), next_observations, np.array(terminateds)


# --- The observation space and the two small keys ---------------------------------------------


def test_observation_space_keys_shapes_dtypes_and_bounds() -> None:
    """Dict(camera uint8 (32, 32, 1) in [0, 255], motion float32 (2,) unbounded as CartPole's
    velocities, previous_action Discrete(2)), keys in the space's sorted order."""
    space = camera_observation_space()
    assert list(space.keys()) == list(camera_env.OBSERVATION_KEYS)
    assert list(space.keys()) == ["camera", "motion", "previous_action"]
    assert space["camera"] == gym.spaces.Box(0, 255, (CAMERA_SIZE, CAMERA_SIZE, 1), np.uint8)
    assert space["motion"].shape == (2,) and space["motion"].dtype == np.float32
    velocity_bounds = gym.make("CartPole-v1").observation_space.high[[1, 3]]
    np.testing.assert_array_equal(space["motion"].high, velocity_bounds)
    np.testing.assert_array_equal(space["motion"].low, -velocity_bounds)
    assert space["previous_action"] == gym.spaces.Discrete(2)
    assert len(camera_env.SIGNAL_LABELS["motion"]) == space["motion"].shape[0]
    assert CartPoleWithCamera().observation_space == space


def test_motion_holds_cartpoles_velocities_as_float32(env: CartPoleWithCamera) -> None:
    """The "motion" key is [x_dot, theta_dot] of the state, after reset and after steps."""
    observation, _ = env.reset(seed=3)
    for action in (1, 1, 0, 1, None):
        expected = np.asarray(env.state, dtype=np.float32)[[1, 3]]
        np.testing.assert_array_equal(observation["motion"], expected, strict=True)
        if action is not None:
            observation = env.step(action)[0]


def test_previous_action_is_0_after_reset_then_the_last_action(env: CartPoleWithCamera) -> None:
    """previous_action reads INITIAL_PREVIOUS_ACTION (0) after each reset, then the action of
    the last step, as an int64 scalar."""
    assert INITIAL_PREVIOUS_ACTION == 0
    observation, _ = env.reset(seed=0)
    assert observation["previous_action"] == INITIAL_PREVIOUS_ACTION
    for action in (1, 1, 0, np.int64(1), 0):
        observation = env.step(action)[0]
        assert observation["previous_action"] == action
        assert type(observation["previous_action"]) is np.int64
    assert env.reset(seed=1)[0]["previous_action"] == INITIAL_PREVIOUS_ACTION


def test_images_are_new_writable_uint8_arrays(env: CartPoleWithCamera) -> None:
    """Each step returns its own image array (no shared buffer) that can be written, so
    torch.from_numpy takes it without a warning."""
    first = env.reset(seed=0)[0]["camera"]
    second = env.step(1)[0]["camera"]
    assert first.dtype == np.uint8 and first.flags.writeable and first.flags.c_contiguous
    assert not np.shares_memory(first, second)


# --- What the camera shows --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "image_changes"),
    [((0, 1.5, 0, -2.0), False), ((0.1, 0, 0, 0), True), ((0, 0, ONE_DEGREE, 0), True)],
    ids=["velocities", "position", "angle"],
)
def test_position_and_angle_are_only_in_the_image_the_velocities_only_in_motion(
    camera: CartPoleCamera, change: tuple[float, ...], image_changes: bool
) -> None:
    """Changing the velocities changes "motion" only; changing the position or the angle
    changes the image only (the env returns this function's observation: test_envs.py)."""
    base = np.array([0.3, 0.2, 0.05, -0.1])
    before = to_camera_observation(base, 0, camera)
    after = to_camera_observation(base + change, 0, camera)
    assert (not np.array_equal(after["camera"], before["camera"])) == image_changes
    assert np.array_equal(after["motion"], before["motion"]) == image_changes


def _one_degree_tilt_states() -> np.ndarray:
    """``(x, theta)`` pairs to tilt by a degree: 2,000 random ones in an episode's range, and
    a grid of nearly upright poles (-1.5 to 0.5 degrees) at 7 offsets within each pixel."""
    pixel = VIEW_WIDTH / CAMERA_SIZE
    grid = [
        (-VIEW_WIDTH / 2 + pixel * (column + offset), math.radians(degrees))
        for column in range(3, 29)
        for offset in np.linspace(0, 1, 7)
        for degrees in np.linspace(-1.5, 0.5, 11)
    ]
    return np.concatenate([episode_states(2000), grid])


def _unchanged_by_one_degree(camera: CartPoleCamera) -> int:
    """How many of the states' images a 1-degree tilt leaves unchanged."""
    return sum(
        np.array_equal(camera.draw(x, theta), camera.draw(x, theta + ONE_DEGREE))
        for x, theta in _one_degree_tilt_states()
    )


def test_a_one_degree_tilt_changes_every_image() -> None:
    """SUPERSAMPLING's and POLE_WIDTH's claim: a 1-degree tilt changes the image, for random
    states and for nearly upright poles anywhere within a pixel."""
    assert _unchanged_by_one_degree(CartPoleCamera()) == 0


def test_with_4x4_samples_or_renders_thin_pole_a_degree_can_go_unseen() -> None:
    """Why 10 x 10 samples and a 0.2 m pole: with 4 x 4 samples (0.0375 m apart), or with
    render's 0.08 m pole (half a pixel, which can tilt inside one pixel column), some
    1-degree tilts leave the image unchanged."""
    assert SUPERSAMPLING == 10 and camera_env.POLE_WIDTH == 0.2
    assert _unchanged_by_one_degree(CartPoleCamera(supersampling=4)) > 0
    assert _unchanged_by_one_degree(CartPoleCamera(pole_width=RENDER_POLE_WIDTH)) > 0


def test_a_third_of_a_pixel_of_cart_motion_changes_every_image(camera: CartPoleCamera) -> None:
    """Moving the cart by 5 cm (a third of a 0.15 m pixel) always changes the image."""
    assert camera.pixel == pytest.approx(0.15)
    for x, theta in episode_states(300, seed=1):
        assert not np.array_equal(camera.draw(x, theta), camera.draw(x + 0.05, theta))


def test_the_image_centre_of_brightness_follows_the_cart(camera: CartPoleCamera) -> None:
    """With the pole upright the picture is symmetric about the cart, so its brightness
    centroid is at the cart's position in pixels, (x + 2.4) / 0.15, to within a sample."""
    for x in (-2.0, -0.7, 0.0, 0.33, 1.9):
        image = camera.draw(x, 0.0)[..., 0].astype(float)
        columns = np.arange(camera.size) + 0.5
        centroid = (image.sum(axis=0) * columns).sum() / image.sum()
        expected = (x + VIEW_WIDTH / 2) / camera.pixel
        assert centroid == pytest.approx(expected, abs=1 / camera.supersampling)


def test_a_positive_angle_leans_right_and_mirrors_a_negative_one(camera: CartPoleCamera) -> None:
    """theta > 0 puts the pole's top right of the cart (as render draws it), and the picture
    of -theta at -x is the mirror image of theta at x."""
    for x, theta in ((0.0, 0.15), (1.2, 0.08), (-0.5, 0.2)):
        image = camera.draw(x, theta)[..., 0]
        top_row = image[np.flatnonzero(image.any(axis=1))[0]].astype(float)
        columns = np.arange(camera.size) + 0.5
        top_centre = (top_row * columns).sum() / top_row.sum()
        assert top_centre > (x + VIEW_WIDTH / 2) / camera.pixel
        np.testing.assert_array_equal(camera.draw(-x, -theta), camera.draw(x, theta)[:, ::-1])


def _draw_every_sample(camera: CartPoleCamera, x: float, theta: float) -> np.ndarray:
    """The image by its definition: every sample of the whole view, then each pixel's mean."""
    n = camera.supersampling * camera.size
    centres = (np.arange(n) + 0.5) * VIEW_WIDTH / n
    dx = centres[np.newaxis, :] - VIEW_WIDTH / 2 - x
    y = VIEW_WIDTH - centres[:, np.newaxis]
    cart = (np.abs(dx) <= camera_env.CART_WIDTH / 2) & (
        np.abs(y - camera_env.CART_CENTRE_HEIGHT) <= camera_env.CART_HEIGHT / 2
    )
    dy = y - camera_env.CART_CENTRE_HEIGHT - camera_env.AXLE_HEIGHT
    along = dx * math.sin(theta) + dy * math.cos(theta)
    across = dx * math.cos(theta) - dy * math.sin(theta)
    width = camera.pole_width
    pole = (along >= -width / 2) & (along <= camera_env.POLE_LENGTH - width / 2)
    pole &= np.abs(across) <= width / 2
    samples = np.where(pole, POLE_LEVEL, np.where(cart, CART_LEVEL, 0))
    k = camera.supersampling
    means = samples.reshape(camera.size, k, camera.size, k).mean(axis=(1, 3))
    return np.rint(means).astype(np.uint8)[..., np.newaxis]


@pytest.mark.parametrize(
    ("x", "theta"),
    [(0.0, 0.0), (1.1, 0.2), (-2.4, -0.21), (2.4, 0.21), (2.55, 0.4), (-2.7, 0.0), (4.8, 0.4)],
)
def test_drawing_only_the_reachable_pixels_equals_drawing_all(x: float, theta: float) -> None:
    """The bounding-box shortcut gives the image of the definition, at the edges and past
    them too (x = 4.8, the space's bound, is out of view: a black image)."""
    for camera in (CartPoleCamera(), CartPoleCamera(48, 4, pole_width=RENDER_POLE_WIDTH)):
        np.testing.assert_array_equal(camera.draw(x, theta), _draw_every_sample(camera, x, theta))
    assert not CartPoleCamera().draw(4.8, 0.4).any()


def _render_as_camera(frame: np.ndarray, size: int) -> np.ndarray:
    """CartPoleEnv.render's frame as the camera would see it: cart and track-free grey
    levels, extended upwards to a square, area-averaged to ``size`` pixels."""
    pixels = frame.astype(int)
    pole = np.abs(pixels - (202, 152, 101)).sum(axis=-1) < 60  # render's pole colour
    pole |= np.abs(pixels - (129, 132, 203)).sum(axis=-1) < 60  # its axle, on the pole
    cart = pixels.sum(axis=-1) < 100  # black: the cart, and the track line across the frame
    cart[cart.all(axis=1)] = False
    height, width = frame.shape[:2]
    square = np.zeros((width, width), np.uint8)
    square[width - height :] = np.where(pole, POLE_LEVEL, np.where(cart, CART_LEVEL, 0))
    return np.array(Image.fromarray(square).resize((size, size), Image.Resampling.BOX))


@pytest.mark.parametrize(("x", "theta"), [(0.0, 0.0), (1.0, 0.15), (-2.0, -0.2)])
def test_the_camera_sees_the_scene_that_render_draws(x: float, theta: float) -> None:
    """render("rgb_array")'s frame, reduced to the camera's grey levels and size, is the image
    of a camera with render's pole width, up to render's whole-pixel edges (at most 32 grey
    levels per pixel): position, angle, sizes and directions agree."""
    environment = CartPoleWithCamera({"render_mode": "rgb_array"})
    environment.reset(seed=0)
    environment.state = np.array([x, 0.0, theta, 0.0])
    frame = environment.render()
    environment.close()
    expected = _render_as_camera(frame, CAMERA_SIZE).astype(int)
    image = CartPoleCamera(pole_width=RENDER_POLE_WIDTH).draw(x, theta)[..., 0]
    difference = np.abs(image.astype(int) - expected)
    assert difference.max() <= 32 and difference.mean() < 0.5


def test_render_is_cartpoles_full_scene() -> None:
    """render("rgb_array") gives CartPole-v1's own 400 x 600 frames, pixel for pixel."""
    headless_sdl_defaults()
    reference = gym.make("CartPole-v1", render_mode="rgb_array")
    environment = gym.make(ENV_ID, render_mode="rgb_array")
    reference.reset(seed=2)
    environment.reset(seed=2)
    for action in (None, 1, 1, 0, 1):
        if action is not None:
            reference.step(action)
            environment.step(action)
        frame = environment.render()
        assert frame.shape == (400, 600, 3)
        np.testing.assert_array_equal(frame, reference.render())
    reference.close()
    environment.close()


@pytest.mark.parametrize(
    ("size", "supersampling", "width"), [(0, 8, 0.2), (32, 0, 0.2), (32, 8, 0)]
)
def test_a_camera_needs_positive_sizes(size: int, supersampling: int, width: float) -> None:
    """A size, sample count or pole width that is not positive raises ValueError naming all."""
    with pytest.raises(ValueError, match=rf"positive, got {size}, {supersampling} and {width}\."):
        CartPoleCamera(size, supersampling, width)


def test_the_geometry_is_renders_in_metres() -> None:
    """A 4.8 m view, a 0.4 x 0.24 m cart centred 0.8 m up, a 1.0 m pole hinged 0.06 m above
    the cart's centre: CartPoleEnv.render's pixel sizes at its 125 px per metre."""
    sizes = (
        VIEW_WIDTH,
        camera_env.CART_WIDTH,
        camera_env.CART_HEIGHT,
        camera_env.CART_CENTRE_HEIGHT,
        camera_env.AXLE_HEIGHT,
        camera_env.POLE_LENGTH,
    )
    np.testing.assert_allclose(sizes, (4.8, 0.4, 0.24, 0.8, 0.06, 1.0))


# --- The course's model and replay buffer on this space ---------------------------------------


def test_the_encoder_built_from_the_space_has_cnn_mlp_and_one_hot_branches() -> None:
    """dict_encoder_config gives the camera a CNN after scaling 0..255 to 0..1, motion an
    MLP, previous_action a one-hot then an MLP; the encoder runs on a batch from the env."""
    space = camera_observation_space()
    config = dict_encoder_config(space, {"branch_hiddens": [16], "trunk_hiddens": [32]})
    camera_branch = config.branch_configs["camera"]
    assert isinstance(camera_branch, ConvertedInputEncoderConfig)
    assert camera_branch.conversion == ToFloat(value_range=(0.0, 255.0))
    assert isinstance(camera_branch.encoder, CNNEncoderConfig)
    assert type(config.branch_configs["motion"]) is MLPEncoderConfig
    action_branch = config.branch_configs["previous_action"]
    assert action_branch.conversion == OneHot(sizes=(2,), starts=(0,))
    assert isinstance(action_branch.encoder, MLPEncoderConfig)

    observations = stack_observations(collect(12)[0])
    encoder = config.build()
    with torch.no_grad():
        latent = encoder({Columns.OBS: convert_to_torch_tensor(observations)})[ENCODER_OUT]
    assert latent.shape == (12, 32)
    assert torch.isfinite(latent).all()


def test_default_cnn_has_3_layers_at_32_px_and_4_at_48() -> None:
    """CAMERA_SIZE's claim: the course's default filters stop at 4 px or less."""
    assert len(default_conv_filters((32, 32, 1))) == 3
    assert len(default_conv_filters((48, 48, 1))) == 4


def test_a_dqn_module_built_from_the_config_acts_on_env_observations() -> None:
    """configure_model + build_module_from_config (RLlib's construction) give a DQN module
    whose encoder has a CNN, an MLP and a one-hot branch; it returns Q-values and greedy
    actions for a batch of the env's observations."""
    config = configure_model(DQNConfig().environment(ENV_ID), camera_observation_space())
    environment = gym.make(ENV_ID)
    module = build_module_from_config(config, environment)
    environment.close()
    branches = {stage.name: stage.layers for stage in describe_network(module).branches}
    assert list(branches) == ["camera branch", "motion branch", "previous_action branch"]
    assert branches["camera branch"][:2] == ("scale 0..255 to 0..1", "Conv 5x5 /2 1→16, ReLU")
    assert branches["motion branch"] == ("Linear 2→32, ReLU",)
    assert branches["previous_action branch"] == ("one-hot 2", "Linear 2→32, ReLU")
    inputs = {Columns.OBS: convert_to_torch_tensor(stack_observations(collect(8)[0]))}
    with torch.no_grad():
        q_values = module.compute_q_values(inputs)["qf_preds"]
        actions = module.forward_inference(inputs)[Columns.ACTIONS]
    assert q_values.shape == (8, 2)
    assert torch.equal(actions, q_values.argmax(dim=-1))


def test_rllibs_env_runner_hands_the_module_uint8_images() -> None:
    """RLlib's env runner (in this process, no Ray) steps the registered env and batches the
    camera as uint8 (B, 32, 32, 1), motion as float32, previous_action as int64 (B,)."""
    config = configure_model(
        DQNConfig().environment(ENV_ID).env_runners(num_envs_per_env_runner=2),
        camera_observation_space(),
    )
    runner = SingleAgentEnvRunner(config=config)
    seen = []
    try:
        runner.module.encoder.register_forward_pre_hook(
            lambda _module, args: seen.append(args[0][Columns.OBS])
        )
        runner.sample(num_timesteps=8, random_actions=False)
    finally:
        runner.stop()
    assert seen
    for observations in seen:
        layout = {key: (value.dtype, tuple(value.shape[1:])) for key, value in observations.items()}
        assert layout == {
            "camera": (torch.uint8, (CAMERA_SIZE, CAMERA_SIZE, 1)),
            "motion": (torch.float32, (2,)),
            "previous_action": (torch.int64, ()),
        }


def test_the_replay_buffer_keeps_the_camera_as_uint8_at_2110_bytes_per_transition() -> None:
    """DictReplayBuffer stores the images as uint8, returns them unchanged, and a transition
    (observation and next observation, action, reward, flags, links) takes 2,110 bytes."""
    observations, actions, next_observations, terminateds = collect(40)
    buffer = DictReplayBuffer(capacity=64, seed=0)
    buffer.add(
        stack_observations(observations),
        actions,
        np.ones(len(actions), np.float32),
        stack_observations(next_observations),
        terminateds,
        np.zeros(len(actions), bool),
        episode_ids=["one"] * len(actions),
    )
    batch = buffer.sample(16, n_step=1, gamma=0.99)
    for column in ("obs", "new_obs"):
        assert batch[column]["camera"].dtype == np.uint8
        assert batch[column]["camera"].shape == (16, CAMERA_SIZE, CAMERA_SIZE, 1)
    stored = {observation["camera"].tobytes() for observation in observations}
    assert all(image.tobytes() in stored for image in batch["obs"]["camera"])
    # 2 x 1,024 image bytes, 2 x 8 for motion, 2 x 8 for previous_action (int64), 8 for the
    # action, 4 reward, 1 + 1 flags, 8 + 8 for the write number and the successor link.
    assert buffer.bytes_per_transition == 2 * 32 * 32 + 2 * 8 + 2 * 8 + 8 + 4 + 2 + 16 == 2110


def test_a_48_px_camera_would_take_4670_bytes_per_transition() -> None:
    """CAMERA_SIZE's other figure: the same keys with a 48 x 48 image."""
    space = camera_observation_space(48)
    space.seed(0)
    observations = stack_observations([space.sample() for _ in range(4)])
    buffer = DictReplayBuffer(capacity=8)
    buffer.add(
        observations,
        np.zeros(4, np.int64),
        np.ones(4, np.float32),
        observations,
        np.zeros(4, bool),
        np.zeros(4, bool),
        episode_ids=["one"] * 4,
    )
    assert buffer.bytes_per_transition == 4670


# --- The ablation without the camera: the contract tests of test_envs.py ----------------------

NO_CAMERA = test_envs.EnvUnderTest(
    # The module's names as the contract tests read them, for the second id it registers.
    types.SimpleNamespace(
        __name__=camera_env.__name__,
        ENV_ID=NO_CAMERA_ENV_ID,
        register_env=camera_env.register_env,
        make_env=camera_env.make_no_camera_env,
        register_with_rllib=camera_env.register_with_rllib,
    ),
    CartPoleWithoutCamera,
    lambda state, action: {
        key: value
        for key, value in test_envs._expected_camera_observation(state, action).items()
        if key != "camera"
    },
)


class TestContractWithoutCamera:
    """The contract tests of test_envs.py that apply, on the env without the camera (all but
    those about the module's own import and docstrings, which test_envs.py runs for
    camera_env on the camera variant). The class keeps its ``variant`` and ``env`` fixtures
    from replacing the camera env's ``env`` fixture of the tests above."""

    @pytest.fixture(name="variant")
    def no_camera_variant(self) -> test_envs.EnvUnderTest:
        """The env without the camera, as a contract-test variant."""
        return NO_CAMERA

    @pytest.fixture(name="env")
    def no_camera_env(self) -> Iterator[CartPoleWithoutCamera]:
        """A bare env without the camera, closed afterwards."""
        environment = CartPoleWithoutCamera()
        yield environment
        environment.close()

    test_check_env_passes_on_unwrapped_env = staticmethod(
        test_envs.test_check_env_passes_on_unwrapped_env
    )
    test_check_env_passes_on_made_env = staticmethod(test_envs.test_check_env_passes_on_made_env)
    test_same_seed_gives_the_same_episode = staticmethod(
        test_envs.test_same_seed_gives_the_same_episode
    )
    test_different_seeds_give_different_starts = staticmethod(
        test_envs.test_different_seeds_give_different_starts
    )
    test_balanced_episode_equals_cartpole_until_truncation = staticmethod(
        test_envs.test_balanced_episode_equals_cartpole_until_truncation
    )
    test_random_episode_equals_cartpole_until_termination = staticmethod(
        test_envs.test_random_episode_equals_cartpole_until_termination
    )
    test_sutton_barto_reward_equals_cartpole = staticmethod(
        test_envs.test_sutton_barto_reward_equals_cartpole
    )
    test_every_observation_of_an_episode_is_in_the_space = staticmethod(
        test_envs.test_every_observation_of_an_episode_is_in_the_space
    )
    test_observations_do_not_change_after_they_are_returned = staticmethod(
        test_envs.test_observations_do_not_change_after_they_are_returned
    )
    test_rgb_array_render_headless = staticmethod(test_envs.test_rgb_array_render_headless)
    test_env_config_style_construction = staticmethod(test_envs.test_env_config_style_construction)
    test_keyword_arguments_override_env_config = staticmethod(
        test_envs.test_keyword_arguments_override_env_config
    )
    test_invalid_action_raises_value_error = staticmethod(
        test_envs.test_invalid_action_raises_value_error
    )
    test_valid_actions_are_accepted = staticmethod(test_envs.test_valid_actions_are_accepted)
    test_step_before_reset_raises_runtime_error = staticmethod(
        test_envs.test_step_before_reset_raises_runtime_error
    )
    test_unknown_env_config_key_raises_value_error = staticmethod(
        test_envs.test_unknown_env_config_key_raises_value_error
    )
    test_non_dict_env_config_raises_type_error = staticmethod(
        test_envs.test_non_dict_env_config_raises_type_error
    )
    test_unknown_render_mode_raises_value_error = staticmethod(
        test_envs.test_unknown_render_mode_raises_value_error
    )
    test_env_id_is_registered_with_cartpole_v1_limit = staticmethod(
        test_envs.test_env_id_is_registered_with_cartpole_v1_limit
    )
    test_register_env_again_is_a_silent_no_op = staticmethod(
        test_envs.test_register_env_again_is_a_silent_no_op
    )
    test_make_env_adds_time_limit_and_passes_config = staticmethod(
        test_envs.test_make_env_adds_time_limit_and_passes_config
    )
    test_register_with_rllib_registers_the_creator = staticmethod(
        test_envs.test_register_with_rllib_registers_the_creator
    )


def test_without_the_camera_the_episode_is_the_camera_envs_minus_the_image() -> None:
    """Same seed and actions: every observation is the camera env's without "camera", and
    the space is the camera space without it."""
    assert no_camera_observation_space() == gym.spaces.Dict(
        {k: v for k, v in camera_observation_space().items() if k != "camera"}
    )
    with_camera, without = gym.make(ENV_ID), gym.make(NO_CAMERA_ENV_ID)
    first, _ = with_camera.reset(seed=5)
    second, _ = without.reset(seed=5)
    for action in (1, 0, 0, 1, 1, 1, None):
        assert list(second) == ["motion", "previous_action"]
        np.testing.assert_array_equal(second["motion"], first["motion"], strict=True)
        assert second["previous_action"] == first["previous_action"]
        if action is not None:
            first, second = with_camera.step(action)[0], without.step(action)[0]
    with_camera.close()
    without.close()


def test_the_no_camera_env_draws_no_image(monkeypatch: pytest.MonkeyPatch) -> None:
    """Stepping CartPoleWithoutCamera never calls the camera (so it steps fast)."""

    def fail(*args: object) -> None:
        raise AssertionError("the camera was drawn")

    monkeypatch.setattr(CartPoleCamera, "draw", fail)
    environment = CartPoleWithoutCamera()
    environment.reset(seed=0)
    environment.step(1)
    environment.close()
