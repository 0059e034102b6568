"""Time to solve the dict CartPole: wall seconds until a run is solved, confirmed on fresh episodes.

For each configuration and seed, one run after another in this process: the clock starts
before ``ray.init`` and stops when the run is solved as the course's loop defines it: a
greedy evaluation (20 episodes, every ``eval_every_env_steps`` env steps, the course's cadence
unless set) whose mean return reaches the env's ``reward_threshold`` (CartPole-v1's, 475),
confirmed by 100 greedy episodes from start seeds no training or evaluation episode used
(``RunSettings.confirm_episodes``); a confirmation that falls short lets training go on. The
evaluations' and confirmations' time counts. A run still unsolved at the time cap is
reported as unsolved, never hidden. Each record keeps the first crossing (env steps and loop
seconds of the first evaluation at the threshold, confirmed or not), the confirmed solve and
the confirmed mean return.

Env steps to solve are deterministic on one machine, not across machines: float kernels
differ between CPUs, a network that differs in its last bits acts differently in some state,
and from then on the runs part (the same seed took 3,081 env steps on one 2-core machine and
11,420 on another of the same kind).

Configurations:
    dict               the course default (DQNSettings()): the per-key dict encoder, the
                       course's replay (CourseDQN)
    dict_stock_replay  the same hyperparameters on RLlib's own DQN and episode replay buffer
    flat               the course default with RLlib's flattened baseline
    rllib_tuned        RLlib's own tuned DQN CartPole hyperparameters (its tuned example
                       cartpole_dqn.py) on the dict env, flattened as RLlib teaches
    ppo_dict           PPO with the same dict encoder (course_utils.ppo.PPOSettings, notebook
                       08); the DQN options do not apply to it, the RunSettings ones (the
                       env, the seed, the measure) do

Every ``DQNSettings`` field the benchmark does not fix itself is an option (``--help`` lists
them), for trying variants; the fixed ones are the seed (``--seeds``), the model and replay
(the configuration), and the measure (``--max-steps``, 20 episodes, the env's threshold, the
confirmation's 100 episodes and seeds).

Each record keeps the run's learning curve too (env steps, wall seconds, greedy and training
return after every iteration), so notebook 05 draws curves over seeds from the committed
``benchmarks/results.json`` without training them again. A file written with ``--json`` says
when, how and where it was measured: each record names its session, and the file's
``sessions`` hold each session's date, command, machine and code version. ``--merge`` replaces
only the configuration and seed pairs run now and keeps the file's other records.

Usage:
    python benchmarks/time_to_solve.py                       # all configs, seeds 0-9
    python benchmarks/time_to_solve.py --configs dict --seeds 0 --json out.json
    python benchmarks/time_to_solve.py --configs dict flat --json benchmarks/results.json --merge
    python benchmarks/time_to_solve.py --configs dict --lr 3e-3 --n-step 3
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import json
import math
import os
import platform
import re
import shlex
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import psutil
import ray
import torch
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.dqn import DQNConfig
from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig

from course_utils.envs import ENV_ID, register_with_rllib
from course_utils.models import flatten_observations_connector
from course_utils.ppo import PPOSettings, build_ppo_algo
from course_utils.ray_session import ray_session
from course_utils.run import TrainingResult, train_loop
from course_utils.settings import RunSettings, add_settings_arguments, settings_from_args
from course_utils.training import FAST_DQN, DQNSettings, build_algo, seed_replay_buffer

if TYPE_CHECKING:
    import pandas as pd

RESULTS_FORMAT = "time-to-solve/v2"
"""Tag of the ``--json`` file: ``{"format", "sessions", "records"}`` (v1 was a bare list)."""

CURVE_COLUMNS = (
    "env_steps",
    "time_s",
    "eval_return_mean",
    "confirm_return_mean",
    "episode_return_mean",
)
"""History columns a record keeps as its learning curve, one list per column."""

EVAL_EPISODES = 20
FIXED_FIELDS = (
    "seed",
    "flatten",
    "course_replay",
    "max_env_steps",
    "eval_episodes",
    "target_return",
    "confirm_episodes",
    "confirm_seed_offset",
)
"""DQNSettings fields the benchmark sets itself (seeds, configurations, the measure)."""


def rllib_tuned_config(seed: int) -> DQNConfig:
    """RLlib's tuned CartPole DQN (tuned_examples/dqn/cartpole_dqn.py), flattened dict obs.

    Everything the tuned example sets is set the same here; what it leaves to RLlib's
    defaults (rollout fragment, one env per runner, no training intensity) stays default.
    """
    register_with_rllib()
    return (
        DQNConfig()
        .environment(ENV_ID)
        .env_runners(num_env_runners=0, env_to_module_connector=flatten_observations_connector)
        .training(
            lr=0.0005,
            train_batch_size_per_learner=32,
            replay_buffer_config={
                "type": "PrioritizedEpisodeReplayBuffer",
                "capacity": 50000,
                "alpha": 0.6,
                "beta": 0.4,
            },
            n_step=(2, 5),
            double_q=True,
            dueling=True,
            epsilon=[(0, 1.0), (10000, 0.02)],
        )
        .rl_module(
            model_config=DefaultModelConfig(
                fcnet_hiddens=[256],
                fcnet_activation="tanh",
                fcnet_bias_initializer="zeros_",
                head_fcnet_bias_initializer="zeros_",
                head_fcnet_hiddens=[256],
            )
        )
        .debugging(seed=seed)
    )


def build_rllib_tuned(settings: DQNSettings) -> Algorithm:
    """Builds RLlib's tuned config, reporting and seeding like the course's (fair timing).

    Learning starts after ``settings.learning_starts`` env steps: the tuned example keeps
    RLlib's default, 1,000, which is the course's default too, and a short run (the
    benchmark's test) can start learning early.
    """
    algo = (
        rllib_tuned_config(settings.seed)
        .training(num_steps_sampled_before_learning_starts=settings.learning_starts)
        .reporting(min_sample_timesteps_per_iteration=settings.steps_per_iteration)
        .build_algo()
    )
    seed_replay_buffer(algo, settings.seed)
    return algo


def ppo_settings(settings: DQNSettings) -> PPOSettings:
    """The PPO run measured like a DQN run: PPO's defaults with the benchmark's env, seed and
    measure (budget, evaluation cadence and episodes, target), the
    :class:`~course_utils.settings.RunSettings` fields, taken from ``settings``."""
    shared = [field.name for field in dataclasses.fields(RunSettings)]
    return PPOSettings(**{name: getattr(settings, name) for name in shared})


@dataclasses.dataclass
class Configuration:
    """A benchmarked configuration: what it changes in the settings, how to build its algorithm.

    ``settings``, if given, turns the benchmark's ``DQNSettings`` (overrides applied) into
    the settings the configuration trains with (:func:`ppo_settings` for PPO).
    """

    overrides: dict[str, bool]
    build: Callable[[Any], Algorithm]
    settings: Callable[[DQNSettings], Any] | None = None


CONFIGURATIONS = {
    "dict": Configuration(overrides={"flatten": False, "course_replay": True}, build=build_algo),
    "dict_stock_replay": Configuration(
        overrides={"flatten": False, "course_replay": False}, build=build_algo
    ),
    "flat": Configuration(overrides={"flatten": True, "course_replay": True}, build=build_algo),
    "rllib_tuned": Configuration(
        overrides={"flatten": True, "course_replay": False}, build=build_rllib_tuned
    ),
    "ppo_dict": Configuration(overrides={}, build=build_ppo_algo, settings=ppo_settings),
}


def train_configuration(
    name: str,
    settings: DQNSettings,
    on_iteration: Callable[[pd.DataFrame], None] | None = None,
) -> TrainingResult:
    """Trains configuration ``name`` with ``settings`` (its overrides applied); Ray must run.

    Call ``result.algo.stop()`` when done with the result.
    """
    configuration = CONFIGURATIONS[name]
    settings = dataclasses.replace(settings, **configuration.overrides)
    if configuration.settings is not None:
        settings = configuration.settings(settings)
    return train_loop(
        configuration.build(settings), settings, progress=False, on_iteration=on_iteration
    )


class PeakMemory:
    """Samples the resident memory of this process and its children (Ray's workers)."""

    def __init__(self, interval_s: float = 0.2) -> None:
        self.interval_s = interval_s
        self.peak_bytes = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _sample(self) -> int:
        process = psutil.Process()
        total = process.memory_info().rss
        for child in process.children(recursive=True):
            # A worker may exit between being listed and being read.
            with contextlib.suppress(psutil.Error):
                total += child.memory_info().rss
        return total

    def _run(self) -> None:
        while not self._stop.is_set():
            self.peak_bytes = max(self.peak_bytes, self._sample())
            self._stop.wait(self.interval_s)

    def __enter__(self) -> PeakMemory:
        self._thread.start()
        return self

    def __exit__(self, *exc_info: object) -> None:
        self._stop.set()
        self._thread.join()
        self.peak_bytes = max(self.peak_bytes, self._sample())


def run_once(name: str, settings: DQNSettings, *, cap_s: float) -> dict:
    """One timed run of configuration ``name``; returns the benchmark record."""
    with PeakMemory() as memory:
        start = time.perf_counter()
        with ray_session():
            result = train_configuration(
                name, settings, on_iteration=lambda history: _stop_at_cap(start, cap_s)
            )
            wall = time.perf_counter() - start  # The clock stops at the solving evaluation.
            result.algo.stop()
    return run_record(name, result, wall_s=wall, cap_s=cap_s, peak_bytes=memory.peak_bytes)


def run_record(
    name: str, result: TrainingResult, *, wall_s: float, cap_s: float, peak_bytes: int
) -> dict:
    """The benchmark record of one finished run of configuration ``name``."""
    steps = result.env_steps
    history = result.history
    loop_s = float(history["time_s"].iloc[-1])
    crossing = result.first_crossing_env_steps
    crossing_s = None
    if crossing is not None:
        crossing_s = float(history.loc[history["env_steps"] == crossing, "time_s"].iloc[0])
    return {
        "config": name,
        "seed": result.settings.seed,
        "solved": bool(result.solved and wall_s <= cap_s),
        "wall_s": round(wall_s, 1),
        "env_steps": steps,
        "confirmed_return": None if not result.solved else round(result.confirmed_return, 1),
        "first_crossing_env_steps": crossing,
        "first_crossing_loop_s": crossing_s,
        "failed_confirmations": int(
            (history["confirm_return_mean"] < result.settings.target()).sum()
        ),
        "steps_per_s": round(steps / wall_s, 1),
        # Without Ray's start and the algorithm's build: the training loop's own pace.
        "loop_steps_per_s": round(steps / loop_s, 1),
        "peak_rss_mb": round(peak_bytes / 2**20),
        "curve": history_curve(result.history),
    }


def history_curve(history: pd.DataFrame) -> dict[str, list[float | None]]:
    """A run's learning curve as JSON: one list per :data:`CURVE_COLUMNS` entry, a row each.

    ``time_s`` is the training loop's clock (from the algorithm's first iteration; Ray's start
    is not in it). A value a row lacks (NaN: no evaluation in that iteration, no finished
    training episode yet) is written as ``null``.
    """
    return {
        column: [None if math.isnan(value) else round(float(value), 3) for value in history[column]]
        for column in CURVE_COLUMNS
    }


def session_info(argv: Sequence[str], note: str | None = None) -> dict[str, Any]:
    """When, how and where this benchmark runs: the date, the command, the machine, the code.

    Args:
        argv: The command-line arguments the benchmark was given.
        note: Anything the person running it wants kept with the numbers, e.g. "other jobs
            were running".
    """
    load_1m = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {
        "date": datetime.datetime.now().astimezone().isoformat(timespec="seconds"),
        "command": shlex.join(["python", "benchmarks/time_to_solve.py", *argv]),
        "machine": {
            "cpu": _cpu_model(),
            "logical_cpus": os.cpu_count(),
            "physical_cpus": psutil.cpu_count(logical=False),
            "memory_gb": round(psutil.virtual_memory().total / 2**30, 1),
            "platform": platform.platform(),
            "load_average_1m_at_start": None if load_1m is None else round(load_1m, 2),
        },
        "versions": {
            "python": platform.python_version(),
            "ray": ray.__version__,
            "torch": torch.__version__,
        },
        "code": _code_version(),
        "note": note,
    }


def _cpu_model() -> str:
    """The processor's model name (Linux: from /proc/cpuinfo), else what platform says."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.is_file():
        match = re.search(r"^model name\s*:\s*(.+)$", cpuinfo.read_text(), re.MULTILINE)
        if match:
            return match.group(1).strip()
    return platform.processor() or "unknown"


def _code_version() -> str | None:
    """The git commit the benchmark ran (with ``+changes`` if the tree had edits), or None."""
    root = Path(__file__).resolve().parents[1]

    def git(*args: str) -> str:
        return subprocess.run(
            ["git", *args], cwd=root, capture_output=True, text=True, check=True
        ).stdout.strip()

    try:
        commit = git("rev-parse", "--short", "HEAD")
        changes = git("status", "--porcelain", "--untracked-files=no")
    except (OSError, subprocess.CalledProcessError):
        return None
    return commit + ("+changes" if changes else "")


def results_file(
    records: list[dict], session: dict[str, Any], *, merge_into: dict | None = None
) -> dict:
    """The ``--json`` file's content: these records under one new session.

    Args:
        records: This invocation's records.
        session: :func:`session_info` of this invocation.
        merge_into: An earlier file's content: its records of other (configuration, seed)
            pairs are kept, with their sessions; the ones run again are replaced.

    Raises:
        ValueError: If ``merge_into`` is not a file of this format.
    """
    session_id = session["date"]
    kept: list[dict] = []
    sessions: dict[str, dict] = {}
    if merge_into is not None:
        if merge_into.get("format") != RESULTS_FORMAT:
            raise ValueError(
                f"Cannot merge into a file of format {merge_into.get('format')!r}; expected "
                f"{RESULTS_FORMAT!r}. Write a new file instead (drop --merge)."
            )
        rerun = {(r["config"], r["seed"]) for r in records}
        kept = [r for r in merge_into["records"] if (r["config"], r["seed"]) not in rerun]
        used = {r["session"] for r in kept}
        sessions = {key: value for key, value in merge_into["sessions"].items() if key in used}
    sessions[session_id] = session
    return {
        "format": RESULTS_FORMAT,
        "sessions": sessions,
        "records": kept + [{**r, "session": session_id} for r in records],
    }


def dump_results(content: dict) -> str:
    """JSON text of a results file: indented, but each list of numbers on one line."""
    text = json.dumps(content, indent=2)
    return re.sub(
        r"\[\s*((?:-?[\d.eE+-]+|null)(?:,\s*(?:-?[\d.eE+-]+|null))*)\s*\]",
        lambda match: "[" + re.sub(r"\s+", " ", match.group(1)) + "]",
        text,
    )


def _stop_at_cap(start: float, cap_s: float) -> None:
    """Ends a run at the time cap the way Ctrl-C would (train_loop() stops cleanly on it)."""
    if time.perf_counter() - start > cap_s:
        raise KeyboardInterrupt


def print_table(records: list[dict]) -> None:
    """Prints one row per run and one summary row per configuration."""
    header = f"{'config':<18} {'seed':>4} {'solved':>6} {'wall_s':>7} {'env_steps':>9} "
    header += f"{'crossed':>8} {'failed':>6} {'confirmed':>9} "
    header += f"{'steps/s':>8} {'loop/s':>7} {'rss_mb':>7}"
    print(header)
    for r in records:
        confirmed = "-" if r["confirmed_return"] is None else f"{r['confirmed_return']:.1f}"
        crossed = r["first_crossing_env_steps"] or "-"
        print(
            f"{r['config']:<18} {r['seed']:>4} {r['solved']!s:>6} {r['wall_s']:>7.1f} "
            f"{r['env_steps']:>9} {crossed:>8} {r['failed_confirmations']:>6} {confirmed:>9} "
            f"{r['steps_per_s']:>8.1f} {r['loop_steps_per_s']:>7.1f} {r['peak_rss_mb']:>7}"
        )
    print()
    summary = f"{'config':<18} {'solved':>6} {'median_wall_s':>13} {'max_wall_s':>10} "
    print(summary + f"{'steps/s':>8} {'loop/s':>7}")
    for name in dict.fromkeys(r["config"] for r in records):
        runs = [r for r in records if r["config"] == name]
        print(
            f"{name:<18} {sum(r['solved'] for r in runs):>3}/{len(runs):<2} "
            f"{statistics.median(r['wall_s'] for r in runs):>13.1f} "
            f"{max(r['wall_s'] for r in runs):>10.1f} "
            f"{statistics.median(r['steps_per_s'] for r in runs):>8.1f} "
            f"{statistics.median(r['loop_steps_per_s'] for r in runs):>7.1f}"
        )


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's own options, then one per DQNSettings field it does not fix."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--configs", nargs="+", default=list(CONFIGURATIONS))
    parser.add_argument("--seeds", nargs="+", type=int, default=list(range(10)))
    parser.add_argument("--cap-s", type=float, default=120.0, help="time cap per run")
    parser.add_argument("--max-steps", type=int, default=150_000, help="env-step cap per run")
    parser.add_argument("--json", type=Path, help="write the records to this file")
    parser.add_argument(
        "--merge",
        action="store_true",
        help="with --json: keep the file's records of configuration and seed pairs not run now",
    )
    parser.add_argument("--note", help="a remark stored with the session, e.g. the machine's load")
    add_settings_arguments(parser, DQNSettings, exclude=FIXED_FIELDS, fast_overrides=FAST_DQN)
    return parser


def main(argv: Sequence[str] | None = None) -> None:
    """Runs the benchmark from the command line."""
    parser = build_parser()
    argv = sys.argv[1:] if argv is None else list(argv)
    args = parser.parse_args(argv)
    unknown = sorted(set(args.configs) - set(CONFIGURATIONS))
    if unknown:
        parser.error(f"unknown config(s) {unknown}; choose from {list(CONFIGURATIONS)}")
    if args.merge and not (args.json and args.json.is_file()):
        parser.error("--merge needs --json FILE naming an existing results file")
    session = session_info(argv, note=args.note)
    settings = dataclasses.replace(
        settings_from_args(DQNSettings, args, parser, FAST_DQN),
        eval_episodes=EVAL_EPISODES,
        target_return=None,  # the env's reward_threshold
        confirm_episodes=RunSettings.confirm_episodes,  # 100, also in fast mode's test
        confirm_seed_offset=RunSettings.confirm_seed_offset,
        max_env_steps=args.max_steps,
    )
    records = []
    for name in args.configs:
        for seed in args.seeds:
            record = run_once(name, dataclasses.replace(settings, seed=seed), cap_s=args.cap_s)
            print(json.dumps({k: v for k, v in record.items() if k != "curve"}), flush=True)
            records.append(record)
    print()
    print_table(records)
    if args.json:
        earlier = json.loads(args.json.read_text()) if args.merge else None
        content = results_file(records, session, merge_into=earlier)
        args.json.write_text(dump_results(content) + "\n")


if __name__ == "__main__":
    main()
