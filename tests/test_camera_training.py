"""Notebook 07's learning claim: DQN on the camera CartPole reaches a greedy mean of 475.

The course's default settings on ``CartPoleWithCamera-v1``, seed 0, within 20,000 env steps,
the budget notebook 07 trains with; full-mode budgets whatever ``COURSE_FAST`` says, as in
``test_training.py``. ``benchmarks/camera_ablation.py`` records seeds 0-4; one seed keeps
``make test`` short, since every update trains a CNN. The records themselves are checked
here too (complete, consistent, and saying what notebook 07 says).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from helpers import assert_confirmed_solve

from course_utils.camera_env import ENV_ID
from course_utils.envs import REWARD_THRESHOLD
from course_utils.training import DQNSettings, train

BUDGET_ENV_STEPS = 20_000
"""Notebook 07's budget; seed 0 solved at 8,291 env steps in the recorded run (2026-12-15)."""


@pytest.mark.learning
def test_the_camera_agent_reaches_a_greedy_mean_of_475(ray_for_module: dict) -> None:
    """Seed 0 is solved within the budget: a greedy evaluation of 20 episodes at 475,
    confirmed on 100 fresh episodes (training stops there)."""
    settings = DQNSettings(env_id=ENV_ID, seed=0, max_env_steps=BUDGET_ENV_STEPS)
    result = train(settings, progress=False)
    try:
        assert_confirmed_solve(result)
    finally:
        result.algo.stop()


RECORDS = Path(__file__).resolve().parents[1] / "benchmarks" / "camera_ablation.json"
"""The committed records of ``benchmarks/camera_ablation.py``, which notebook 07 plots."""


def test_the_recorded_ablation_is_complete_and_says_what_notebook_07_says() -> None:
    """Both configurations on seeds 0-4 with one budget; each record's verdict agrees with
    its own curve; camera 5 of 5 solved, without it 1 of 5 (the notebook's text)."""
    content = json.loads(RECORDS.read_text())
    assert content["format"] == "camera-ablation/v1"
    assert {"date", "command", "machine", "commit"} <= set(content["session"])
    records = content["records"]
    assert sorted((r["config"], r["seed"]) for r in records) == sorted(
        (config, seed) for config in ("camera", "no_camera") for seed in range(5)
    )
    for record in records:
        evaluations = [v for v in record["curve"]["eval_return_mean"] if v is not None]
        assert record["best_eval_return"] == max(evaluations)
        assert record["solved"] == (record["best_eval_return"] >= REWARD_THRESHOLD)
        assert record["env_steps"] == record["curve"]["env_steps"][-1]
        if not record["solved"]:
            assert record["env_steps"] >= content["budget_env_steps"]
    solved = {
        config: sorted(r["seed"] for r in records if r["config"] == config and r["solved"])
        for config in ("camera", "no_camera")
    }
    assert solved == {"camera": [0, 1, 2, 3, 4], "no_camera": [3]}
    camera_seed_0 = next(r for r in records if r["config"] == "camera" and r["seed"] == 0)
    assert camera_seed_0["env_steps"] == 8_291 < BUDGET_ENV_STEPS
