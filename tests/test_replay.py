"""The course's dict replay buffer: storage, n-step returns, prioritised replay, state.

Each observation carries its own identity (``obs["t"]`` is the step, ``obs["episode"]`` the
episode), so every sampled row can be checked against an oracle computed from the episodes
themselves, independently of the buffer's bookkeeping.
"""

from __future__ import annotations

import numpy as np
import pytest
from ray.rllib.env.single_agent_episode import SingleAgentEpisode

from course_utils.replay import PRIORITY_EPSILON, DictReplayBuffer, key_name

GAMMA = 0.5


def observation(episode: int, t: int) -> dict[str, np.ndarray]:
    """An observation that names its episode and step, with a uint8 image key."""
    return {
        "episode": np.array([episode], np.float32),
        "t": np.array([t], np.float32),
        "camera": np.full((3, 3, 1), t % 256, np.uint8),
    }


def reward(episode: int, t: int) -> float:
    """A reward that differs per step, so n-step sums are checkable."""
    return float(1 + t + 100 * episode)


def chunk(
    episode: int, start: int, stop: int, *, terminated: bool = False, truncated: bool = False
) -> SingleAgentEpisode:
    """Steps ``start..stop-1`` of an episode, as an env runner hands them out."""
    return SingleAgentEpisode(
        id_=f"episode-{episode}",
        observations=[observation(episode, t) for t in range(start, stop + 1)],
        actions=[t % 2 for t in range(start, stop)],
        rewards=[reward(episode, t) for t in range(start, stop)],
        terminated=terminated,
        truncated=truncated,
        t_started=start,
        len_lookback_buffer=0,
    )


def expected_row(t: int, *, episode: int, n: int, end: int, arrived: int, terminal: bool):
    """What a sampled row of step ``t`` must hold, from the episode's own definition.

    ``end`` is the episode's last step if it ended (else None), ``arrived`` the number of
    its steps collected so far.
    """
    last = t
    total = reward(episode, t)
    for k in range(1, n):
        if last == end or last + 1 >= arrived:
            break
        last += 1
        total += GAMMA**k * reward(episode, last)
    return {
        "new_t": last + 1,
        "reward": total,
        "n_step": last - t + 1,
        "terminated": terminal and last == end,
    }


def check_rows(batch: dict, episodes: dict[int, dict], n: int) -> None:
    """Asserts every row of ``batch`` against :func:`expected_row`."""
    for row in range(len(batch["actions"])):
        episode = int(batch["obs"]["episode"][row, 0])
        t = int(batch["obs"]["t"][row, 0])
        info = episodes[episode]
        expected = expected_row(t, episode=episode, n=n, **info)
        assert int(batch["new_obs"]["t"][row, 0]) == expected["new_t"], (episode, t)
        assert int(batch["new_obs"]["episode"][row, 0]) == episode
        assert batch["rewards"][row] == pytest.approx(expected["reward"])
        assert batch["n_step"][row] == expected["n_step"]
        assert bool(batch["terminateds"][row]) == expected["terminated"]
        assert batch["actions"][row] == t % 2
        assert (batch["obs"]["camera"][row] == t % 256).all()


def test_keys_keep_their_dtype_and_memory_per_transition_is_reported():
    buffer = DictReplayBuffer(capacity=10, seed=0)
    buffer.add_episodes([chunk(0, 0, 4)])
    batch = buffer.sample(8)
    assert batch["obs"]["camera"].dtype == np.uint8
    assert batch["obs"]["t"].dtype == np.float32
    # obs and new_obs: 2 float32 + 9 uint8 each; the action, a float32 reward, two flags,
    # two int64 bookkeeping numbers.
    action_bytes = batch["actions"].dtype.itemsize
    assert buffer.bytes_per_transition == 2 * (4 + 4 + 9) + action_bytes + 4 + 1 + 1 + 8 + 8
    prioritized = DictReplayBuffer(capacity=10, seed=0, prioritized=True)
    prioritized.add_episodes([chunk(0, 0, 4)])
    assert prioritized.bytes_per_transition == buffer.bytes_per_transition + 8


@pytest.mark.parametrize("n", [1, 3, 5])
def test_n_step_stops_at_termination_truncation_and_the_newest_step(n):
    buffer = DictReplayBuffer(capacity=1_000, seed=1)
    # Three episodes interleaved as 3 vectorised envs give them, in chunks of 4 steps:
    # 0 terminates at step 5, 1 is truncated at step 6, 2 is still running at step 8.
    buffer.add_episodes([chunk(0, 0, 4), chunk(1, 0, 4), chunk(2, 0, 4)])
    buffer.add_episodes(
        [
            chunk(0, 4, 6, terminated=True),
            chunk(1, 4, 7, truncated=True),
            chunk(2, 4, 8),
        ]
    )
    episodes = {
        0: {"end": 5, "arrived": 6, "terminal": True},
        1: {"end": 6, "arrived": 7, "terminal": False},
        2: {"end": None, "arrived": 8, "terminal": False},
    }
    assert len(buffer) == 6 + 7 + 8
    check_rows(buffer.sample(2_000, n_step=n, gamma=GAMMA), episodes, n)


def test_a_step_that_arrives_later_extends_the_n_step_return():
    buffer = DictReplayBuffer(capacity=100, seed=2)
    buffer.add_episodes([chunk(0, 0, 4)])
    early = buffer.sample(500, n_step=3, gamma=GAMMA)
    check_rows(early, {0: {"end": None, "arrived": 4, "terminal": False}}, 3)
    assert early["n_step"][early["obs"]["t"][:, 0] == 3].max() == 1  # its successor is due
    buffer.add_episodes([chunk(0, 4, 8, terminated=True)])
    check_rows(
        buffer.sample(500, n_step=3, gamma=GAMMA),
        {0: {"end": 7, "arrived": 8, "terminal": True}},
        3,
    )


def test_the_ring_overwrites_the_oldest_and_never_links_across_overwritten_slots():
    buffer = DictReplayBuffer(capacity=8, seed=3)
    buffer.add_episodes([chunk(0, 0, 6)])  # slots 0-5
    buffer.add_episodes([chunk(1, 0, 4)])  # slots 6, 7, 0, 1: episode 0's steps 0, 1 gone
    buffer.add_episodes([chunk(0, 6, 8, terminated=True)])  # slots 2, 3: steps 2, 3 gone
    assert len(buffer) == 8
    batch = buffer.sample(1_000, n_step=4, gamma=GAMMA)
    rows = zip(batch["obs"]["episode"][:, 0], batch["obs"]["t"][:, 0], strict=True)
    seen = {(int(episode), int(t)) for episode, t in rows}
    assert seen == {(0, 4), (0, 5), (1, 0), (1, 1), (1, 2), (1, 3), (0, 6), (0, 7)}
    check_rows(
        batch,
        {
            0: {"end": 7, "arrived": 8, "terminal": True},
            1: {"end": None, "arrived": 4, "terminal": False},
        },
        4,
    )


def test_an_overwritten_episode_tail_is_not_linked_to_the_next_chunk():
    buffer = DictReplayBuffer(capacity=4, seed=4)
    buffer.add_episodes([chunk(0, 0, 3)])  # write numbers 0-2 in slots 0-2
    buffer.add_episodes([chunk(1, 0, 3)])  # 3-5 in slots 3, 0, 1
    buffer.add_episodes([chunk(2, 0, 1)])  # 6 in slot 2: episode 0's newest step is gone
    buffer.add_episodes([chunk(0, 3, 4)])  # 7 in slot 3: must not follow episode 2's step
    batch = buffer.sample(400, n_step=3, gamma=GAMMA)
    check_rows(
        batch,
        {
            0: {"end": None, "arrived": 4, "terminal": False},
            1: {"end": None, "arrived": 3, "terminal": False},
            2: {"end": None, "arrived": 1, "terminal": False},
        },
        3,
    )
    assert (batch["obs"]["episode"][:, 0] == 2).any()


def test_random_n_step_pairs_follow_rllibs_half_open_range():
    buffer = DictReplayBuffer(capacity=100, seed=5)
    buffer.add_episodes([chunk(0, 0, 50)])
    steps = buffer.sample(4_000, n_step=(2, 5), gamma=GAMMA)["n_step"]
    assert set(np.unique(steps)) == {1, 2, 3, 4}  # 1 only at the newest step
    assert (steps[steps > 1] >= 2).all()


def test_same_seed_same_samples_and_state_round_trip_continues_identically():
    first, second = DictReplayBuffer(50, seed=7), DictReplayBuffer(50, seed=7)
    for buffer in (first, second):
        buffer.add_episodes([chunk(0, 0, 30), chunk(1, 0, 30)])
    np.testing.assert_array_equal(first.sample(64)["obs"]["t"], second.sample(64)["obs"]["t"])
    other = DictReplayBuffer(50, seed=8)
    other.add_episodes([chunk(0, 0, 30), chunk(1, 0, 30)])
    assert not np.array_equal(first.sample(64)["obs"]["t"], other.sample(64)["obs"]["t"])
    second.sample(64)  # Keep `second` in step with `first`.

    restored = DictReplayBuffer(50, seed=123)
    restored.set_state(first.get_state())
    for buffer in (first, restored):
        buffer.add_episodes([chunk(0, 30, 35, terminated=True), chunk(2, 0, 10)])
    a, b = first.sample(128, n_step=3), restored.sample(128, n_step=3)
    for key in ("t", "episode"):
        np.testing.assert_array_equal(a["obs"][key], b["obs"][key])
        np.testing.assert_array_equal(a["new_obs"][key], b["new_obs"][key])
    np.testing.assert_array_equal(a["rewards"], b["rewards"])


def test_prioritised_sampling_is_proportional_with_importance_weights():
    buffer = DictReplayBuffer(4, seed=9, prioritized=True, alpha=1.0, beta=0.5)
    buffer.add_episodes([chunk(0, 0, 4)])
    # Priority i + 1 for step i: draw rows, then give each row its step's priority.
    rows = buffer.sample(64)["obs"]["t"][:, 0]
    assert set(rows) == {0, 1, 2, 3}
    buffer.update_priorities(rows + 1 - PRIORITY_EPSILON)
    batch = buffer.sample(40_000)
    frequencies = np.bincount(batch["obs"]["t"][:, 0].astype(int), minlength=4) / 40_000
    np.testing.assert_allclose(frequencies, [0.1, 0.2, 0.3, 0.4], atol=0.01)
    # w_i = (N P(i))^-beta / max_j (N P(j))^-beta: the rarest transition weighs 1.
    probability = (batch["obs"]["t"][:, 0] + 1) / 10
    np.testing.assert_allclose(
        batch["weights"], (4 * probability) ** -0.5 / (4 * 0.1) ** -0.5, rtol=1e-5
    )
    uniform = DictReplayBuffer(4, seed=9)
    uniform.add_episodes([chunk(0, 0, 4)])
    assert (uniform.sample(10)["weights"] == 1).all()


def test_new_transitions_get_the_largest_priority_seen():
    buffer = DictReplayBuffer(10, seed=10, prioritized=True, alpha=1.0)
    buffer.add_episodes([chunk(0, 0, 2)])
    buffer.sample(2)
    buffer.update_priorities(np.array([5.0, 0.5]))
    buffer.add_episodes([chunk(1, 0, 1)])
    assert buffer._priorities[2] == pytest.approx(5.0 + PRIORITY_EPSILON)


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda b: DictReplayBuffer(0), "capacity must be a positive integer"),
        (lambda b: DictReplayBuffer(5).sample(1), "empty"),
        (lambda b: b.sample(0), "batch_size must be >= 1"),
        (lambda b: b.sample(4, n_step=0), "n_step must be >= 1"),
        (lambda b: (b.sample(4), b.update_priorities(np.ones(3))), "3 TD errors for a sampled"),
        (
            lambda b: b.add(
                {"x": np.zeros((2, 1), np.float32)},
                np.zeros(2),
                np.zeros(2),
                {"x": np.zeros((2, 1), np.float32)},
                np.zeros(2, bool),
                np.zeros(2, bool),
                episode_ids=[0, 0],
            ),
            "holds",
        ),
        (
            lambda b: b.add_episodes(
                [
                    SingleAgentEpisode(
                        observations=[
                            {**observation(0, t), "t": np.array([t], np.float64)} for t in range(3)
                        ],
                        actions=[0, 1],
                        rewards=[1.0, 1.0],
                        len_lookback_buffer=0,
                    )
                ]
            ),
            "dtype float64",
        ),
        (
            lambda b: b.add(
                {"x": np.zeros((3, 1), np.float32)},
                np.zeros(2),
                np.zeros(2),
                {"x": np.zeros((3, 1), np.float32)},
                np.zeros(2, bool),
                np.zeros(2, bool),
                episode_ids=[0, 0],
            ),
            "needs 2 rows",
        ),
    ],
)
def test_bad_input_gets_a_clear_error(call, message):
    buffer = DictReplayBuffer(10, seed=0, prioritized=True)
    buffer.add_episodes([chunk(0, 0, 4)])
    with pytest.raises(ValueError, match=message):
        call(buffer)


def test_a_nested_dict_keeps_its_structure_and_its_leaves_dtypes():
    """A Dict inside the Dict (the multi-modal env's "status") comes back nested, each leaf
    in its own dtype; a batch with another nesting is refused, naming the keys."""
    buffer = DictReplayBuffer(10, seed=0)

    def nested(t: int) -> dict:
        return {"t": np.array([t], np.float32), "status": {"mode": np.int64(t % 3)}}

    episode = SingleAgentEpisode(
        observations=[nested(t) for t in range(5)],
        actions=[0, 1, 0, 1],
        rewards=[1.0] * 4,
        terminated=True,
        len_lookback_buffer=0,
    )
    assert buffer.add_episodes([episode]) == 4
    batch = buffer.sample(20, n_step=1)
    assert batch["obs"]["status"]["mode"].dtype == np.int64
    np.testing.assert_array_equal(batch["obs"]["status"]["mode"], batch["obs"]["t"][:, 0] % 3)
    flat = {"t": np.zeros((1, 1), np.float32), "mode": np.zeros(1, np.int64)}
    with pytest.raises(ValueError, match=r"obs\['mode'\].*holds obs\['status'\]\['mode'\]"):
        buffer.add(flat, np.zeros(1), np.zeros(1), flat, *np.zeros((2, 1), bool), episode_ids=[9])


def test_key_name_names_nested_keys_and_the_root():
    assert key_name(("status", "mode")) == "obs['status']['mode']"
    assert key_name(("cart",), root="observations") == "observations['cart']"
    assert key_name(()) == "obs"


def test_a_flat_observation_is_stored_as_one_array():
    buffer = DictReplayBuffer(10, seed=0)
    episode = SingleAgentEpisode(
        observations=[np.full(4, t, np.float32) for t in range(4)],
        actions=[0, 1, 0],
        rewards=[1.0, 1.0, 1.0],
        terminated=True,
        len_lookback_buffer=0,
    )
    assert buffer.add_episodes([episode]) == 3
    batch = buffer.sample(50, n_step=2, gamma=1.0)
    assert batch["obs"].shape == (50, 4)
    np.testing.assert_array_equal(batch["new_obs"][:, 0], batch["obs"][:, 0] + batch["n_step"])


def camera_observation(episode: int, t: int) -> dict[str, np.ndarray]:
    """A 32x32 uint8 camera whose pixels are a pattern of (episode, t), and two other keys."""
    pixels = np.random.default_rng([episode, t]).integers(0, 256, (32, 32, 1), dtype=np.uint8)
    return {
        "camera": pixels,
        "motion": np.array([t, episode], np.float32),
        "previous_action": np.int64(t % 2),
    }


def camera_chunk(episode: int, stop: int, *, terminated: bool) -> SingleAgentEpisode:
    return SingleAgentEpisode(
        id_=f"camera-{episode}",
        observations=[camera_observation(episode, t) for t in range(stop + 1)],
        actions=[t % 2 for t in range(stop)],
        rewards=[1.0] * stop,
        terminated=terminated,
        len_lookback_buffer=0,
    )


def test_an_image_key_is_stored_as_uint8_at_one_byte_per_pixel():
    """A 32x32x1 uint8 camera costs 1,024 bytes per observation, twice per transition (the
    observation and the next one): 2,110 bytes per transition with a 2-vector, a Discrete
    and the bookkeeping; stored as float32 the camera alone would take 8,192."""
    buffer = DictReplayBuffer(capacity=64, seed=0)
    buffer.add_episodes(
        [camera_chunk(0, 20, terminated=True), camera_chunk(1, 30, terminated=False)]
    )
    stored = buffer.get_state()["obs"]
    assert stored["camera"].dtype == np.uint8 and stored["camera"].shape == (64, 32, 32, 1)
    # obs and new_obs: 1,024 camera + 8 motion + 8 previous action bytes each; an int64
    # action, a float32 reward, two flags, two int64 bookkeeping numbers.
    assert buffer.bytes_per_transition == 2 * (1024 + 8 + 8) + 8 + 4 + 1 + 1 + 8 + 8 == 2110
    as_float = DictReplayBuffer(capacity=64, seed=0)
    episode = camera_chunk(0, 20, terminated=True)
    float_episode = SingleAgentEpisode(
        observations=[
            {**obs, "camera": obs["camera"].astype(np.float32)}
            for obs in episode.get_observations()
        ],
        actions=list(episode.get_actions()),
        rewards=list(episode.get_rewards()),
        terminated=True,
        len_lookback_buffer=0,
    )
    as_float.add_episodes([float_episode])
    assert as_float.bytes_per_transition - buffer.bytes_per_transition == 2 * 3 * 1024


@pytest.mark.parametrize("n", [1, 3])
def test_n_step_sampling_returns_the_uint8_images_unchanged(n):
    """obs and new_obs (k steps later, k = n_step) are the stored pixels exactly, as uint8."""
    buffer = DictReplayBuffer(capacity=100, seed=1)
    buffer.add_episodes(
        [camera_chunk(0, 20, terminated=True), camera_chunk(1, 30, terminated=False)]
    )
    batch = buffer.sample(200, n_step=n, gamma=0.9)
    for name in ("obs", "new_obs"):
        assert batch[name]["camera"].dtype == np.uint8
        assert batch[name]["previous_action"].dtype == np.int64
    for row in range(200):
        t, episode = (int(v) for v in batch["obs"]["motion"][row])
        k = int(batch["n_step"][row])
        assert int(batch["new_obs"]["motion"][row, 0]) == t + k
        np.testing.assert_array_equal(
            batch["obs"]["camera"][row], camera_observation(episode, t)["camera"]
        )
        np.testing.assert_array_equal(
            batch["new_obs"]["camera"][row], camera_observation(episode, t + k)["camera"]
        )
    assert (batch["n_step"] == n).any()
