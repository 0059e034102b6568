"""Greedy evaluation: the batched rollout, and a module's Q-values as RLlib converts its inputs.
The exported policy file is tested in test_deployment.py."""

from __future__ import annotations

import numpy as np
import pytest
from helpers import balancing_batch_policy, dqn_module, sampled_observations

from course_utils.evaluation import module_q_values, run_greedy_episodes


def test_balancing_controller_solves_and_random_start_states_repeat():
    """The evaluation loop reaches 500 with a good controller and is seed-reproducible."""
    result = run_greedy_episodes(balancing_batch_policy, episodes=5, seed=3)
    assert result.mean_return == 500.0
    assert result.returns == run_greedy_episodes(balancing_batch_policy, episodes=5, seed=3).returns


def test_always_left_fails_fast():
    """A constant action drops the pole within a few dozen steps, as CartPole should."""
    result = run_greedy_episodes(lambda obs: np.zeros(len(obs["cart"]), int), episodes=4)
    assert len(result.returns) == 4
    assert all(5 <= r <= 30 for r in result.returns)


@pytest.mark.parametrize("episodes", [0, -1, 2.5])
def test_bad_episode_count_is_refused(episodes):
    """Zero, negative or fractional episode counts give a clear error."""
    with pytest.raises(ValueError, match="positive integer"):
        run_greedy_episodes(balancing_batch_policy, episodes=episodes)


def test_a_module_without_observation_space_is_refused_with_what_to_pass():
    """A network that cannot say what it reads is refused by name, pointing to build_module."""
    module = dqn_module(flatten=False)
    module.observation_space = None
    with pytest.raises(ValueError, match="DefaultDQNTorchRLModule has no observation_space"):
        module_q_values(module, sampled_observations(2))
