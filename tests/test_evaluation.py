"""Greedy evaluation and the pure-PyTorch policy file."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import zipfile

import numpy as np
import pytest
from helpers import balancing_batch_policy, dqn_module, exported_policy_file, sampled_observations

from course_utils.envs import dict_observation_space
from course_utils.evaluation import (
    export_policy,
    load_policy,
    module_q_values,
    run_greedy_episodes,
    takes_flat_observations,
)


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


@pytest.mark.parametrize("flatten", [False, True], ids=["dict", "flattened"])
def test_exported_policy_acts_like_the_rllib_module(tmp_path, flatten):
    """On 2000 sampled observations the exported file's Q-values and greedy actions equal
    the RLlib module's (for the flattened baseline, RLlib's own flattening); whether to
    flatten comes from the module itself."""
    module = dqn_module(flatten=flatten)
    assert takes_flat_observations(module) is flatten
    path = export_policy(module, tmp_path / "policy.pt", observation_space=dict_observation_space())
    policy = load_policy(path)
    assert policy.metadata["flatten"] is flatten
    observations = sampled_observations(2000)
    expected = module_q_values(module, observations)
    np.testing.assert_allclose(policy.q_values(observations), expected, rtol=1e-5, atol=1e-6)
    assert np.array_equal(policy(observations), expected.argmax(axis=-1))
    # The random weights must not make the comparison trivial: both actions occur.
    assert 0 < policy(observations).mean() < 1


def test_a_module_without_observation_space_is_refused_with_what_to_pass():
    """A network that cannot say what it reads is refused by name, pointing to build_module."""
    module = dqn_module(flatten=False)
    module.observation_space = None
    with pytest.raises(ValueError, match="DefaultDQNTorchRLModule has no observation_space"):
        module_q_values(module, sampled_observations(2))


def test_policy_file_loads_and_acts_without_ray(tmp_path):
    """A fresh interpreter in which importing Ray fails still loads and runs the policy."""
    path = exported_policy_file(tmp_path)
    script = textwrap.dedent(
        f"""
        import sys
        sys.modules["ray"] = None  # any "import ray" now raises ImportError
        from course_utils.evaluation import load_policy, run_greedy_episodes
        policy = load_policy({str(path)!r})
        print(run_greedy_episodes(policy, episodes=2).mean_return)
        print(policy.act({{"cart": [0.0, 0.0], "pole": [0.01, 0.0]}}))
        """
    )
    output = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True
    ).stdout.split()
    assert 1 <= float(output[0]) <= 500
    assert output[1] in {"0", "1"}


def test_missing_policy_file_says_how_to_make_one(tmp_path):
    """A path without a file names the train command."""
    with pytest.raises(FileNotFoundError, match="course_utils train"):
        load_policy(tmp_path / "nope.pt")


def test_corrupt_policy_file_is_a_clear_value_error(tmp_path):
    """Garbage bytes, or a zip that is not a policy, are refused with the reason."""
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a policy at all")
    with pytest.raises(ValueError, match="not a policy file"):
        load_policy(garbage)
    other_zip = tmp_path / "other.pt"
    with zipfile.ZipFile(other_zip, "w") as archive:
        archive.writestr("hello.txt", "hi")
    with pytest.raises(ValueError, match="not a readable policy file"):
        load_policy(other_zip)


def test_truncated_policy_file_is_refused(tmp_path):
    """A policy file cut short (an interrupted copy) gives a ValueError, not a torch crash."""
    path = exported_policy_file(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError):
        load_policy(path)


def test_policy_names_missing_observation_keys(tmp_path):
    """Calling the policy without a key it was trained on names that key."""
    path = exported_policy_file(tmp_path)
    with pytest.raises(KeyError, match="pole"):
        load_policy(path)({"cart": np.zeros((1, 2))})
