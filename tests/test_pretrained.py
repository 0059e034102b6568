"""The agent shipped in course_utils/pretrained: small, current, solving, and restorable."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import pickle
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from helpers import sampled_observations
from ray.rllib.core import (
    COMPONENT_LEARNER,
    COMPONENT_LEARNER_GROUP,
    COMPONENT_RL_MODULE,
    DEFAULT_MODULE_ID,
)
from ray.rllib.core.rl_module.rl_module import RLModule
from ray.rllib.utils.metrics import ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME

from course_utils import pretrained
from course_utils.deployment import load_policy
from course_utils.dqn import REPLAY_STATE
from course_utils.envs import REWARD_THRESHOLD
from course_utils.evaluation import module_q_values
from course_utils.training import DQNSettings, restore

MAX_SHIPPED_BYTES = 3_000_000
"""Largest size of the shipped agent on disk (policy, checkpoint, agent.json together)."""

SOLVED = REWARD_THRESHOLD
"""CartPole-v1's bar, the course's target: a greedy mean return of at least this."""


def shipped_files() -> list:
    files = [pretrained.POLICY, pretrained.INFO]
    return files + [path for path in pretrained.CHECKPOINT.rglob("*") if path.is_file()]


def test_shipped_agent_is_small():
    total = sum(path.stat().st_size for path in shipped_files())
    assert (
        pretrained.POLICY.is_file() and (pretrained.CHECKPOINT / "rllib_checkpoint.json").is_file()
    )
    assert total < MAX_SHIPPED_BYTES, f"the shipped agent takes {total / 1e6:.2f} MB"


def test_shipped_agent_was_made_with_the_current_defaults():
    """If a default changes, the shipped agent no longer is 'the default run': remake it."""
    info = pretrained.info()
    assert info["settings"] == json.loads(json.dumps(dataclasses.asdict(DQNSettings()))), (
        "DQNSettings' defaults changed since the shipped agent was trained; run "
        f"`{info['command']}`"
    )
    assert info["settings"]["seed"] == 0 and info["run"]["solved"]
    assert info["greedy_mean_return"] >= SOLVED
    assert "seed 0: solved after" in pretrained.summary()


def test_agent_json_records_the_confirmation_with_the_settings_seeds():
    """The confirmation agent.json records is the one training makes: confirm_episodes
    episodes from seed + confirm_seed_offset, at least the target (test_deployment replays
    it)."""
    info = pretrained.info()
    settings, confirmed = info["settings"], info["confirmation"]
    first = settings["seed"] + settings["confirm_seed_offset"]
    assert (confirmed["first_seed"], confirmed["episodes"]) == (first, 100)
    assert confirmed["last_seed"] == first + confirmed["episodes"] - 1
    assert confirmed["mean_return"] >= confirmed["target"] == SOLVED
    assert f"{confirmed['mean_return']:.1f} over 100 fresh episodes" in pretrained.summary()


def load_make_pretrained():
    path = Path(__file__).resolve().parents[1] / "scripts" / "make_pretrained.py"
    spec = importlib.util.spec_from_file_location("make_pretrained", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_an_agent_that_fails_the_confirmation_is_not_written(tmp_path, monkeypatch):
    """make_pretrained.py --reexport with a bar above 500 (no agent can pass it) exports and
    confirms the shipped module, then refuses with the numbers and writes nothing."""
    script = load_make_pretrained()

    class UnreachableBar(DQNSettings):
        def target(self) -> float:
            return 501.0

    monkeypatch.setattr(script, "DQNSettings", UnreachableBar)
    out = tmp_path / "pretrained"
    shutil.copytree(pretrained.DIRECTORY, out, ignore=shutil.ignore_patterns("__*"))
    before = {path: path.read_bytes() for path in out.rglob("*") if path.is_file()}
    with pytest.raises(RuntimeError) as raised:
        script.reexport(out)
    message = str(raised.value)
    assert "fails the confirmation: greedy mean return 500.0" in message, message
    assert "100 episodes with reset seeds 20000-20099, below the target 501" in message
    assert {path: path.read_bytes() for path in out.rglob("*") if path.is_file()} == before


def test_reexport_refuses_an_agent_of_other_defaults(tmp_path):
    """An agent.json whose settings differ from today's defaults is not the default run: the
    re-export refuses before it exports anything."""
    script = load_make_pretrained()
    out = tmp_path / "pretrained"
    shutil.copytree(pretrained.DIRECTORY, out, ignore=shutil.ignore_patterns("__*"))
    info = json.loads((out / "agent.json").read_text())
    info["settings"]["lr"] = 0.5
    (out / "agent.json").write_text(json.dumps(info))
    with pytest.raises(RuntimeError, match=r"defaults changed .*\['lr'\].*Train it again"):
        script.reexport(out)
    assert json.loads((out / "agent.json").read_text()) == info


def test_shipped_checkpoint_leaves_the_replay_buffer_out():
    """The state agent.json says is left out (the course's replay buffer) is not in the
    checkpoint; the network and counters are."""
    left_out = pretrained.info()["checkpoint_leaves_out"]
    assert left_out == [REPLAY_STATE]
    with (pretrained.CHECKPOINT / "algorithm_state.pkl").open("rb") as file:
        state = pickle.load(file)
    assert not set(left_out) & set(state)
    assert (pretrained.CHECKPOINT / COMPONENT_LEARNER_GROUP / COMPONENT_LEARNER).is_dir()


def test_shipped_policy_solves_without_ray():
    """In a fresh interpreter where importing Ray fails, the policy loads and solves 20
    greedy episodes (mean return at least the reward threshold, 475)."""
    script = textwrap.dedent(
        """
        import sys
        sys.modules["ray"] = None  # any "import ray" now raises ImportError
        from course_utils import pretrained
        from course_utils.deployment import load_policy
        from course_utils.evaluation import run_greedy_episodes
        policy = load_policy(pretrained.POLICY)
        seed = pretrained.info()["greedy_seed"]
        print(run_greedy_episodes(policy, episodes=20, seed=seed).mean_return)
        print(run_greedy_episodes(policy, episodes=20, seed=seed + 1_000).mean_return)
        """
    )
    output = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, check=True
    ).stdout.split()
    assert all(float(mean) >= SOLVED for mean in output), output


def test_shipped_module_loads_from_the_checkpoint_without_ray_and_acts_like_the_policy():
    """The checkpoint's RLModule sub-folder is an RLModule checkpoint of its own."""
    module = RLModule.from_checkpoint(
        pretrained.CHECKPOINT
        / COMPONENT_LEARNER_GROUP
        / COMPONENT_LEARNER
        / COMPONENT_RL_MODULE
        / DEFAULT_MODULE_ID
    )
    observations = sampled_observations(1_000)
    policy = load_policy(pretrained.POLICY)
    q_values = module_q_values(module, observations)
    np.testing.assert_allclose(policy.q_values(observations), q_values, rtol=1e-5, atol=1e-5)
    assert np.array_equal(policy(observations), q_values.argmax(axis=-1))
    assert 0 < policy(observations).mean() < 1  # both actions occur: not a trivial match


@pytest.mark.usefixtures("ray_for_module")
def test_shipped_checkpoint_restores_to_the_same_actions():
    """course_utils.training.restore (RLlib's Algorithm.from_checkpoint) gives the algorithm
    back with its env-step counter, acting exactly as policy.pt does."""
    algo = restore(pretrained.CHECKPOINT)
    try:
        observations = sampled_observations(1_000, seed=1)
        actions = module_q_values(algo.get_module(), observations).argmax(axis=-1)
        assert np.array_equal(actions, load_policy(pretrained.POLICY)(observations))
        steps = algo.metrics.peek((ENV_RUNNER_RESULTS, NUM_ENV_STEPS_SAMPLED_LIFETIME))
        assert steps == pretrained.info()["run"]["env_steps"]
    finally:
        algo.stop()
