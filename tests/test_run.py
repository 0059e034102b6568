"""The algorithm-agnostic loop on a stand-in algorithm: cadence, target, files, Ctrl-C, resuming.

The stand-in answers ``train()``, ``get_module()`` and ``save_to_path()`` as an RLlib
``Algorithm`` does, and the greedy evaluation is recorded instead of played, so these tests
need neither Ray nor a network (tests/test_training.py runs the loop on real DQN).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from types import SimpleNamespace

import pandas as pd
import pytest
from ray.rllib.algorithms.dqn.dqn_learner import QF_LOSS_KEY
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.utils.metrics import (
    ENV_RUNNER_RESULTS,
    EPISODE_RETURN_MEAN,
    LEARNER_RESULTS,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
)

from course_utils import run
from course_utils.envs import ENV_ID, REWARD_THRESHOLD
from course_utils.run import HISTORY_FILE, SETTINGS_FILE, summary_line, train_loop
from course_utils.settings import RunSettings

SETTINGS = RunSettings(
    seed=3,
    max_env_steps=2_000,
    eval_every_env_steps=1_000,
    eval_episodes=2,
    checkpoint_every_iterations=2,
)
"""Four iterations of 500 env steps: evaluations after the 2nd and 4th, checkpoints too."""


class StandIn:
    """An algorithm that samples 500 env steps per ``train()`` and saves on request."""

    def __init__(self, env_steps: int = 0) -> None:
        self.env_steps = env_steps
        self.module = object()
        self.saved_at: list[int] = []

    def train(self) -> dict:
        self.env_steps += 500
        return {
            ENV_RUNNER_RESULTS: {
                NUM_ENV_STEPS_SAMPLED_LIFETIME: self.env_steps,
                EPISODE_RETURN_MEAN: 20.0,
            },
            LEARNER_RESULTS: {DEFAULT_MODULE_ID: {QF_LOSS_KEY: 0.5}},
        }

    def get_module(self) -> object:
        return self.module

    def save_to_path(self, path: Path) -> str:
        path.mkdir(parents=True, exist_ok=True)
        self.saved_at.append(self.env_steps)
        return str(path)


class Evaluations:
    """Stands in for the greedy evaluation: records its arguments, returns ``mean_return``."""

    def __init__(self) -> None:
        self.calls: list[dict] = []
        self.mean_return = 30.0

    def __call__(self, module, *, episodes, seed, env_id) -> SimpleNamespace:
        self.calls.append({"module": module, "episodes": episodes, "seed": seed, "env_id": env_id})
        return SimpleNamespace(mean_return=self.mean_return)


@pytest.fixture
def evaluations(monkeypatch) -> Evaluations:
    recorder = Evaluations()
    monkeypatch.setattr(run, "evaluate_module", recorder)
    return recorder


def test_the_loop_trains_the_algorithm_it_is_given_at_the_settings_cadence(evaluations, tmp_path):
    """The loop builds nothing: it trains the given algorithm to the budget, evaluates it
    greedily every eval_every_env_steps with the evaluation seed, checkpoints every
    checkpoint_every_iterations (with the history), and writes the settings as a flat dict."""
    algo = StandIn()
    result = train_loop(algo, SETTINGS, out_dir=tmp_path, progress=False)
    history = result.history
    assert list(history.columns) == run.HISTORY_COLUMNS
    assert list(history["iteration"]) == [1, 2, 3, 4]
    assert list(history["env_steps"]) == [500, 1_000, 1_500, 2_000]
    assert history["eval_return_mean"].isna().tolist() == [True, False, True, False]
    assert list(history["loss"]) == [0.5] * 4
    expected = {"module": algo.module, "episodes": 2, "seed": 3 + 10_000, "env_id": ENV_ID}
    assert evaluations.calls == [expected, expected]
    assert algo.saved_at == [1_000, 2_000]  # no second save of the same state at the end
    assert result.checkpoint == tmp_path / "checkpoint" and result.algo is algo
    assert not result.solved and not result.interrupted
    pd.testing.assert_frame_equal(pd.read_csv(tmp_path / HISTORY_FILE), history)
    saved = json.loads((tmp_path / SETTINGS_FILE).read_text())
    assert saved == dataclasses.asdict(SETTINGS)
    assert summary_line(result).startswith("Run stopped after 2,000 env steps")


def test_the_run_stops_at_the_envs_reward_threshold_or_at_the_target_set(evaluations):
    evaluations.mean_return = REWARD_THRESHOLD
    result = train_loop(StandIn(), SETTINGS, progress=False)
    assert result.solved and result.env_steps == 1_000
    evaluations.mean_return = REWARD_THRESHOLD - 1
    assert not train_loop(StandIn(), SETTINGS, progress=False).solved
    lower = dataclasses.replace(SETTINGS, target_return=REWARD_THRESHOLD - 1)
    assert train_loop(StandIn(), lower, progress=False).solved


def test_ctrl_c_ends_the_run_and_keeps_a_checkpoint(evaluations, tmp_path):
    def interrupt(history: pd.DataFrame) -> None:
        raise KeyboardInterrupt

    algo = StandIn()
    result = train_loop(algo, SETTINGS, out_dir=tmp_path, progress=False, on_iteration=interrupt)
    assert result.interrupted and len(result.history) == 1
    assert algo.saved_at == [500]
    assert summary_line(result).startswith("Run interrupted after 500 env steps")


def test_a_continued_run_carries_on_its_history(evaluations):
    """With the history of a run, iterations and the evaluation cadence go on from its last
    row (as training.resume does with a restored algorithm)."""
    first = train_loop(
        StandIn(), dataclasses.replace(SETTINGS, max_env_steps=1_500), progress=False
    )
    more = train_loop(StandIn(env_steps=1_500), SETTINGS, progress=False, history=first.history)
    assert list(more.history["iteration"]) == [1, 2, 3, 4]
    assert list(more.history["env_steps"]) == [500, 1_000, 1_500, 2_000]
    assert more.history["time_s"].is_monotonic_increasing
    assert not math.isnan(more.history["eval_return_mean"].iloc[-1])
