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

from course_utils.envs import REWARD_THRESHOLD
from course_utils.ppo import PPOSettings, build_ppo_algo
from course_utils.settings import settings_from_args
from course_utils.training import FAST_DQN, DQNSettings

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
SCRIPT = BENCHMARKS / "time_to_solve.py"


def load_benchmark(script: Path = SCRIPT) -> ModuleType:
    """Imports a script of benchmarks/ (outside any package) from its path, as a module named
    after its file."""
    spec = importlib.util.spec_from_file_location(script.stem, script)
    module = importlib.util.module_from_spec(spec)
    # Registered before it runs: its dataclass looks its own module up in sys.modules.
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


time_to_solve = load_benchmark()
# Its `from time_to_solve import` finds the module loaded above.
suite_durations = load_benchmark(BENCHMARKS / "suite_durations.py")


def test_suite_durations_sums_each_files_items_from_pytests_durations():
    """benchmarks/suite_durations.py's record of make test: a file's seconds are its items'
    setup, call and teardown summed (a notebook's cells, a test file's tests); an item keeps its
    node id; pytest's other lines are not items."""
    report = """
============================= slowest durations ==============================
2.00s setup    solutions/00_setup_and_check.ipynb::Cell 0
0.50s call     solutions/00_setup_and_check.ipynb::Cell 0
1.25s call     tests/test_training.py::test_same_seed_gives_the_same_run
0.25s teardown tests/test_training.py::test_same_seed_gives_the_same_run
3.00s call     tests/test_training.py::test_default_settings_solve_dict_cartpole[1]
(12 durations < 0.005s hidden.  Use -vv to show these durations.)
1843 passed, 1 skipped in 924.07s (0:15:24)
"""
    files, items = suite_durations.parse_durations(report)
    assert files == {"solutions/00_setup_and_check.ipynb": 2.5, "tests/test_training.py": 4.5}
    assert items == {
        "solutions/00_setup_and_check.ipynb::Cell 0": 2.5,
        "tests/test_training.py::test_same_seed_gives_the_same_run": 1.5,
        "tests/test_training.py::test_default_settings_solve_dict_cartpole[1]": 3.0,
    }
    assert suite_durations.result_line(report) == "1843 passed, 1 skipped"
    assert suite_durations.result_line("2 failed, 1841 passed in 900.00s") is None


def test_speed_probe_does_its_work_each_time():
    """The probe's seconds grow with its work: it times the updates, not a constant."""
    small, large = suite_durations.speed_probe(100), suite_durations.speed_probe(1_000)
    assert 0 < small < large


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


def test_ppo_dict_is_ppo_measured_like_the_dqn_runs():
    """ppo_dict trains course_utils.ppo's PPO with the benchmark's env, seed and measure (budget,
    evaluation cadence and episodes, target) and PPO's own hyperparameters."""
    configuration = time_to_solve.CONFIGURATIONS["ppo_dict"]
    assert configuration.build is build_ppo_algo
    measure = dataclasses.replace(SHORT, seed=4, eval_episodes=20, target_return=400.0, lr=0.1)
    settings = configuration.settings(measure)
    assert isinstance(settings, PPOSettings)
    assert (settings.seed, settings.max_env_steps, settings.eval_every_env_steps) == (4, 400, 400)
    assert (settings.eval_episodes, settings.target_return) == (20, 400.0)
    assert settings.lr == PPOSettings().lr  # DQN's options are DQN's only


def test_settings_come_from_the_shared_options():
    """The benchmark offers every DQNSettings field it does not fix, as the train command
    does; the ones it fixes (seeds, configuration, the measure) are not options."""
    parser = time_to_solve.build_parser()
    args = parser.parse_args(["--lr", "0.002", "--n-step", "3", "--no-dueling"])
    settings = settings_from_args(DQNSettings, args, parser, FAST_DQN)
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
    benchmark's measure (20 greedy episodes, the env's reward threshold), and writes one
    record per run."""
    calls = []

    def fake_run_once(name: str, settings: DQNSettings, *, cap_s: float) -> dict:
        calls.append((name, settings, cap_s))
        record = {"config": name, "seed": settings.seed, "solved": False, "wall_s": 1.0}
        return record | {
            "env_steps": 10,
            "steps_per_s": 10.0,
            "loop_steps_per_s": 12.0,
            "peak_rss_mb": 1,
            "confirmed_return": None,
            "first_crossing_env_steps": None,
            "failed_confirmations": 0,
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
        assert (settings.eval_episodes, settings.target_return) == (20, None)
        assert (settings.confirm_episodes, settings.confirm_seed_offset) == (100, 20_000)
        assert settings.target() == REWARD_THRESHOLD
    content = json.loads(out.read_text())
    assert [record["seed"] for record in content["records"]] == [4, 5, 4, 5]
    (session,) = content["sessions"].values()
    assert session["command"].startswith("python benchmarks/time_to_solve.py --configs flat")
    assert {record["session"] for record in content["records"]} == set(content["sessions"])
    assert "median_wall_s" in capsys.readouterr().out


def test_a_record_keeps_the_run_learning_curve(ray_for_module):
    """run_record turns a finished run into a record whose curve is its history, row by row
    (NaN as null), next to the measure."""
    result = time_to_solve.train_configuration("dict", dataclasses.replace(SHORT, seed=1))
    result.algo.stop()
    record = time_to_solve.run_record("dict", result, wall_s=12.0, cap_s=10.0, peak_bytes=2**30)
    assert record["solved"] is False  # over the cap, whatever the evaluation said
    assert (record["seed"], record["env_steps"], record["peak_rss_mb"]) == (
        1,
        result.env_steps,
        1024,
    )
    curve = record["curve"]
    assert list(curve) == list(time_to_solve.CURVE_COLUMNS)
    assert curve["env_steps"] == result.history["env_steps"].tolist()
    evaluations = result.history["eval_return_mean"]
    assert curve["eval_return_mean"] == [
        None if np.isnan(value) else round(value, 3) for value in evaluations
    ]
    assert json.loads(json.dumps(record)) == record


def test_history_curve_writes_nan_as_null():
    history = pd.DataFrame(
        {
            "env_steps": [500, 1000],
            "time_s": [0.12345, 1.5],
            "eval_return_mean": [np.nan, 480.0],
            "confirm_return_mean": [np.nan, 476.5],
            "episode_return_mean": [np.nan, np.nan],
        }
    )
    assert time_to_solve.history_curve(history) == {
        "env_steps": [500.0, 1000.0],
        "time_s": [0.123, 1.5],
        "eval_return_mean": [None, 480.0],
        "confirm_return_mean": [None, 476.5],
        "episode_return_mean": [None, None],
    }


def record(config: str, seed: int, **extra) -> dict:
    return {"config": config, "seed": seed, "wall_s": 1.0, **extra}


def test_merge_replaces_the_runs_made_again_and_keeps_the_others():
    old_session, new_session = {"date": "old"}, {"date": "new"}
    earlier = time_to_solve.results_file(
        [record("dict", 0), record("dict", 1), record("flat", 0)], old_session
    )
    merged = time_to_solve.results_file(
        [record("dict", 1, wall_s=2.0)], new_session, merge_into=earlier
    )
    assert [(r["config"], r["seed"], r["session"]) for r in merged["records"]] == [
        ("dict", 0, "old"),
        ("flat", 0, "old"),
        ("dict", 1, "new"),
    ]
    assert merged["sessions"] == {"old": old_session, "new": new_session}
    replaced = time_to_solve.results_file(
        [record("dict", 0), record("dict", 1), record("flat", 0)],
        {"date": "newer"},
        merge_into=merged,
    )
    assert list(replaced["sessions"]) == ["newer"]  # a session no record uses is dropped
    with pytest.raises(ValueError, match="Cannot merge"):
        time_to_solve.results_file([], new_session, merge_into={"format": "v1"})


def test_results_text_keeps_number_lists_on_one_line_and_reads_back():
    content = time_to_solve.results_file(
        [record("dict", 0, curve={"env_steps": [1000, 2000], "eval_return_mean": [None, 9.5]})],
        {"date": "d", "machine": {"logical_cpus": 2}},
    )
    text = time_to_solve.dump_results(content)
    assert '"env_steps": [1000, 2000]' in text and '"eval_return_mean": [null, 9.5]' in text
    assert json.loads(text) == content


def test_merge_needs_an_existing_results_file(tmp_path):
    with pytest.raises(SystemExit):
        time_to_solve.main(["--merge", "--json", str(tmp_path / "missing.json")])


def test_committed_results_name_their_sessions_and_hold_curves():
    """benchmarks/results.json: every record names a stored session; the runs with curves end
    where their record says."""
    content = json.loads((SCRIPT.parent / "results.json").read_text())
    assert content["format"] == time_to_solve.RESULTS_FORMAT
    for run in content["records"]:
        assert run["session"] in content["sessions"]
        if "curve" in run:
            assert run["curve"]["env_steps"][-1] == run["env_steps"]
