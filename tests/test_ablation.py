"""Tests of course_utils.ablation: blanked and blurred keys, the rollout with reset options and
episode endings, the key ablation and the start-state sweep."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import balancing_batch_policy

from course_utils.ablation import (
    CART_LEFT,
    POLE_FELL,
    TIME_LIMIT,
    _ending,
    key_ablation,
    noisy_key,
    perturbed,
    play,
    signal_spread,
    start_state_sweep,
    visited_observations,
    zero_key,
)
from course_utils.evaluation import run_greedy_episodes


def always_left(observations):
    return np.zeros(len(observations["cart"]), dtype=int)


def batch() -> dict[str, np.ndarray]:
    rng = np.random.default_rng(0)
    return {
        "cart": rng.normal(size=(4, 2)).astype(np.float32),
        "pole": rng.normal(size=(4, 2)).astype(np.float32),
    }


def test_zero_key_returns_a_changed_copy():
    observations = batch()
    before = {key: value.copy() for key, value in observations.items()}
    changed = zero_key(observations, "pole")
    assert not np.any(changed["pole"]) and changed["pole"].dtype == np.float32
    assert changed["cart"] is observations["cart"]
    assert all(np.array_equal(observations[key], before[key]) for key in before)
    with pytest.raises(KeyError, match="No key 'speed'"):
        zero_key(observations, "speed")


def test_noisy_key_scales_each_number_and_repeats_with_its_generator():
    observations = {"cart": np.zeros((20_000, 2), dtype=np.float32)}
    noisy = noisy_key(observations, "cart", scale=[1.0, 0.01], rng=np.random.default_rng(1))
    assert noisy["cart"].dtype == np.float32 and not np.any(observations["cart"])
    np.testing.assert_allclose(noisy["cart"].std(axis=0), [1.0, 0.01], rtol=0.05)
    again = noisy_key(observations, "cart", scale=[1.0, 0.01], rng=np.random.default_rng(1))
    assert np.array_equal(noisy["cart"], again["cart"])


def test_perturbed_policy_sees_the_changed_observations():
    seen = []
    policy = perturbed(
        lambda obs: seen.append(obs) or always_left(obs), lambda o: zero_key(o, "cart")
    )
    policy(batch())
    assert not np.any(seen[0]["cart"]) and np.any(seen[0]["pole"])


def test_play_repeats_the_course_rollout_and_says_how_episodes_ended():
    """Without options, play's start states and returns are run_greedy_episodes'; a good
    controller reaches the time limit, always pushing left drops the pole."""
    for policy in (balancing_batch_policy, always_left):
        outcomes = play(policy, episodes=4, seed=5)
        assert outcomes.returns == run_greedy_episodes(policy, episodes=4, seed=5).returns
    assert play(balancing_batch_policy, episodes=3).endings == (TIME_LIMIT,) * 3
    left = play(always_left, episodes=3)
    assert left.endings == (POLE_FELL,) * 3
    assert left.ending_counts() == {POLE_FELL: 3, CART_LEFT: 0, TIME_LIMIT: 0}


def test_endings_tell_the_pole_from_the_cart():
    upright_far = {"cart": np.array([2.5, 1.0]), "pole": np.array([0.01, 0.0])}
    fallen = {"cart": np.array([0.0, 0.0]), "pole": np.array([-0.25, -1.0])}
    assert _ending(upright_far, terminated=True) == CART_LEFT
    assert _ending(fallen, terminated=True) == POLE_FELL
    assert _ending(fallen, terminated=False) == TIME_LIMIT


def start_states(**options) -> dict[str, np.ndarray]:
    """The start states of 50 episodes of play(), as the policy's first call sees them."""
    seen = []

    def recording(observations):
        seen.append(observations)
        return always_left(observations)

    play(recording, episodes=50, seed=0, **options)
    return seen[0]


def test_reset_options_widen_the_start_states():
    narrow = start_states()
    wide = start_states(reset_options={"low": -0.2, "high": 0.2})
    assert all(np.abs(values).max() <= 0.05 for values in narrow.values())
    assert all(0.05 < np.abs(values).max() <= 0.2 for values in wide.values())


def test_signal_spread_is_the_standard_deviation_per_number():
    observations = batch()
    spread = signal_spread(observations)
    np.testing.assert_allclose(spread["cart"], observations["cart"].std(axis=0), rtol=1e-6)


def test_visited_observations_are_every_state_the_policy_acted_on():
    visited = visited_observations(always_left, episodes=3, seed=0)
    lengths = play(always_left, episodes=3, seed=0).returns
    assert len(visited["cart"]) == sum(lengths) and set(visited) == {"cart", "pole"}


def test_key_ablation_plays_every_condition_on_the_same_start_states():
    table = key_ablation(
        balancing_batch_policy,
        keys=("cart", "pole"),
        noise_scale={"cart": [0.1, 0.1], "pole": [0.01, 0.1]},
        noise_levels=(1.0,),
        episodes=2,
        seed=3,
    )
    assert list(table.index) == [
        "unchanged",
        "cart zeroed",
        "pole zeroed",
        "cart + noise x1",
        "pole + noise x1",
    ]
    assert table.loc["unchanged", "mean_return"] == 500.0
    assert table.loc["pole zeroed", "mean_return"] < 50
    assert (table[[POLE_FELL, CART_LEFT, TIME_LIMIT]].sum(axis=1) == 2).all()
    assert (table["ci_low"] <= table["mean_return"]).all()
    with pytest.raises(KeyError, match="no scale for"):
        key_ablation(balancing_batch_policy, keys=("cart",), noise_scale={}, episodes=1)


def test_start_state_sweep_has_a_row_per_policy_and_width():
    sweep = start_state_sweep(
        {"balancing": balancing_batch_policy, "left": always_left},
        half_widths=(0.05, 0.2),
        episodes=2,
    )
    assert list(zip(sweep["policy"], sweep["half_width"], strict=True)) == [
        ("balancing", 0.05),
        ("left", 0.05),
        ("balancing", 0.2),
        ("left", 0.2),
    ]
    assert sweep.loc[0, "mean_return"] == 500.0
    with pytest.raises(ValueError, match="positive"):
        start_state_sweep({"left": always_left}, half_widths=(0.0,), episodes=1)
