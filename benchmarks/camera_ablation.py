"""Notebook 07's ablation: DQN on the camera CartPole with and without its camera, seeds 0-4.

For each configuration and seed, one run after another in this process, with the course's
default DQN settings (``DQNSettings``) and the same env-step budget; a run stops early when
it is solved as the course's loop defines it: a greedy evaluation (20 episodes, every 1,000
env steps) whose mean return reaches the env's ``reward_threshold`` (475, CartPole-v1's),
confirmed on 100 fresh episodes. The committed ``camera_ablation.json`` was measured before
the confirmation existed (2026-12-15): its runs stopped at the first evaluation at 475.
The measure is env steps, which do not depend on the machine's load: a seed's run is
deterministic (the replay buffer is seeded too).

Configurations:
    camera     ``CartPoleWithCamera-v1``: camera image (CNN), velocities (MLP), previous
               action (one-hot), the per-key dict encoder built from the space
    no_camera  ``CartPoleWithoutCamera-v1``: the same env and settings without the image

Each record keeps its learning curve (env steps, wall seconds, greedy and training return
after every iteration), so notebook 07 plots the curves without training them again. The
file also says when, how and where it was measured (``session``).

Usage:
    python benchmarks/camera_ablation.py                       # both, seeds 0-4
    python benchmarks/camera_ablation.py --configs no_camera --seeds 0 --json out.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import shlex
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from course_utils import camera_env
from course_utils.ray_session import ray_session
from course_utils.training import DQNSettings, train

CONFIGURATIONS = {"camera": camera_env.ENV_ID, "no_camera": camera_env.NO_CAMERA_ENV_ID}
"""Configuration name -> the Gymnasium id it trains on (everything else is the default)."""

RESULTS_FORMAT = "camera-ablation/v1"
"""Tag of the results file: ``{"format", "session", "budget_env_steps", "records"}``."""

DEFAULT_RESULTS = Path(__file__).with_name("camera_ablation.json")
"""Where the committed records are; notebook 07 reads them."""

CURVE_COLUMNS = ("env_steps", "time_s", "eval_return_mean", "episode_return_mean")
"""History columns a record keeps as its learning curve, one list per column."""


def run_once(name: str, seed: int, max_env_steps: int) -> dict:
    """Trains one configuration on one seed; returns its record (needs a running Ray)."""
    settings = DQNSettings(env_id=CONFIGURATIONS[name], seed=seed, max_env_steps=max_env_steps)
    result = train(settings, progress=False)
    result.algo.stop()
    history = result.history
    curve = {
        column: [None if math.isnan(value) else float(value) for value in history[column]]
        for column in CURVE_COLUMNS
    }
    return {
        "config": name,
        "seed": seed,
        "solved": bool(result.solved),
        "env_steps": result.env_steps,
        "best_eval_return": result.best_eval_return,
        "wall_s": float(history["time_s"].iloc[-1]),
        "curve": curve,
    }


def session_info(argv: Sequence[str]) -> dict:
    """When, how and where the records were measured (the load at the start included)."""
    try:
        commit = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=Path(__file__).parent,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        commit = None
    return {
        "date": datetime.date.today().isoformat(),
        "command": shlex.join(["python", "benchmarks/camera_ablation.py", *argv]),
        "machine": {
            "cpus": os.cpu_count(),
            "python": platform.python_version(),
            "load_1min": round(os.getloadavg()[0], 2),
        },
        "commit": commit,
    }


def main(argv: Sequence[str] | None = None) -> None:
    """Runs the configurations on the seeds and writes the records as JSON."""
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--configs", nargs="+", choices=list(CONFIGURATIONS), default=None)
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--max-steps", type=int, default=25_000, help="env-step budget per run")
    parser.add_argument("--json", type=Path, default=DEFAULT_RESULTS, help="results file")
    args = parser.parse_args(argv)
    content = {
        "format": RESULTS_FORMAT,
        "session": session_info(argv),
        "budget_env_steps": args.max_steps,
        "records": [],
    }
    with ray_session():
        for name in args.configs or list(CONFIGURATIONS):
            for seed in args.seeds:
                record = run_once(name, seed, args.max_steps)
                content["records"].append(record)
                # After every run, so an interrupted session keeps what it measured.
                args.json.write_text(json.dumps(content, indent=1) + "\n")
                print(
                    f"{name:10s} seed {seed}: solved={record['solved']} at "
                    f"{record['env_steps']:,} env steps, best greedy "
                    f"{record['best_eval_return']:.1f}, {record['wall_s']:.0f} s",
                    flush=True,
                )
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
