"""The time-to-solve benchmark: reproducible configurations and one settings path."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pandas as pd
import pytest

from course_utils.training import DQNSettings, settings_from_args

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "time_to_solve.py"


def load_benchmark() -> ModuleType:
    """Imports benchmarks/time_to_solve.py, a script outside any package, from its path."""
    spec = importlib.util.spec_from_file_location("time_to_solve", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    # Registered before it runs: its dataclass looks its own module up in sys.modules.
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


time_to_solve = load_benchmark()

SHORT = DQNSettings(
    max_env_steps=400,
    steps_per_iteration=200,
    learning_starts=100,
    training_intensity=4.0,
    eval_every_env_steps=400,
    eval_episodes=1,
)
"""Two iterations, both with learner updates, then one greedy episode: a few seconds."""


def short_history(name: str, seed: int) -> pd.DataFrame:
    """The history of a short run of configuration ``name``, without its wall times."""
    result = time_to_solve.train_configuration(name, dataclasses.replace(SHORT, seed=seed))
    result.algo.stop()
    return result.history.drop(columns="time_s")


@pytest.mark.parametrize("name", list(time_to_solve.CONFIGURATIONS))
def test_each_configuration_repeats_exactly_for_the_same_seed(ray_for_module, name):
    """Two runs of a configuration with one seed sample the same env steps and learn the same
    way (same losses, training and greedy returns): the replay buffer is seeded too."""
    first = short_history(name, seed=3)
    assert np.isfinite(first["loss"]).all(), "no learner update: the comparison would be empty"
    pd.testing.assert_frame_equal(short_history(name, seed=3), first, check_exact=True)


def test_rllib_tuned_is_built_by_its_seeding_builder():
    """The rllib_tuned row uses build_rllib_tuned (which seeds the replay buffer), no copy."""
    configuration = time_to_solve.CONFIGURATIONS["rllib_tuned"]
    assert configuration.build is time_to_solve.build_rllib_tuned


def test_settings_come_from_the_shared_options():
    """The benchmark offers every DQNSettings field it does not fix, as the train command
    does; the ones it fixes (seeds, configuration, the measure) are not options."""
    parser = time_to_solve.build_parser()
    settings = settings_from_args(
        parser.parse_args(["--lr", "0.002", "--n-step", "3", "--no-dueling"]), parser
    )
    assert (settings.lr, settings.n_step, settings.dueling) == (0.002, 3, False)
    options = {option for action in parser._actions for option in action.option_strings}
    for field in dataclasses.fields(DQNSettings):
        offered = f"--{field.name.replace('_', '-')}" in options
        assert offered is (field.name not in time_to_solve.FIXED_FIELDS), field.name
    assert "--set" not in options


def test_command_line_runs_each_configuration_and_seed_with_the_measure(
    monkeypatch, tmp_path, capsys
):
    """main() runs every configuration and seed asked for, with the given settings and the
    benchmark's measure (20 greedy episodes, 475), and writes one record per run."""
    calls = []

    def fake_run_once(name: str, settings: DQNSettings, *, cap_s: float) -> dict:
        calls.append((name, settings, cap_s))
        record = {"config": name, "seed": settings.seed, "solved": False, "wall_s": 1.0}
        return record | {
            "env_steps": 10,
            "steps_per_s": 10.0,
            "loop_steps_per_s": 12.0,
            "peak_rss_mb": 1,
        }

    monkeypatch.setattr(time_to_solve, "run_once", fake_run_once)
    out = tmp_path / "records.json"
    time_to_solve.main(
        [
            *("--configs", "flat", "rllib_tuned", "--seeds", "4", "5", "--cap-s", "9"),
            *("--max-steps", "3000", "--eval-every-env-steps", "300", "--lr", "0.002"),
            *("--json", str(out)),
        ]
    )
    assert [(name, settings.seed) for name, settings, _ in calls] == [
        ("flat", 4),
        ("flat", 5),
        ("rllib_tuned", 4),
        ("rllib_tuned", 5),
    ]
    for _, settings, cap_s in calls:
        assert cap_s == 9.0 and settings.lr == 0.002
        assert (settings.max_env_steps, settings.eval_every_env_steps) == (3_000, 300)
        assert (settings.eval_episodes, settings.target_return) == (20, 475.0)
    assert [record["seed"] for record in json.loads(out.read_text())] == [4, 5, 4, 5]
    assert "median_wall_s" in capsys.readouterr().out
