"""Trains the agent shipped in ``course_utils/pretrained/`` (notebook 04's fallback).

The run is the course's: ``train(DQNSettings())``, the default settings with full-mode
budgets (``COURSE_FAST`` is ignored) and seed 0, until a greedy evaluation reaches the target.
The script then writes, replacing what is there:

- ``policy.pt``: the trained module, exported with ``course_utils.deployment.export_policy``;
- ``checkpoint/``: ``algo.save_to_path`` of the trained algorithm with the state of
  :data:`LEFT_OUT` (the course's replay buffer, about 2.9 MB) left out, so the shipped files
  stay small;
- ``agent.json``: the settings, the run's history summary, the policy's greedy mean return
  over ``--episodes`` episodes, the versions, this command.

It refuses to write anything if the run does not solve. The same seed gives the same run on
the same machine (``tests/test_training.py::test_same_seed_gives_the_same_run``); another
machine's floating point may give a slightly different agent that solves as well.

Usage::

    .venv/bin/python scripts/make_pretrained.py            # into course_utils/pretrained/
    .venv/bin/python scripts/make_pretrained.py --out DIR  # somewhere else, e.g. to compare
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import shutil
import sys
import tempfile
from pathlib import Path

import ray
import torch

from course_utils import pretrained
from course_utils.deployment import export_policy, load_policy
from course_utils.dqn import REPLAY_STATE
from course_utils.envs import dict_observation_space
from course_utils.evaluation import run_greedy_episodes
from course_utils.ray_session import ray_session
from course_utils.training import DQNSettings, train

COMMAND = ".venv/bin/python scripts/make_pretrained.py"
"""The command that makes the shipped agent, recorded in ``agent.json``."""

GREEDY_SEED = 0
"""First reset seed of the greedy episodes ``agent.json`` reports (tests use the same)."""

LEFT_OUT = (REPLAY_STATE,)
"""State left out of the shipped checkpoint: the course's replay buffer (``agent.json``
records it as ``checkpoint_leaves_out``)."""


def make_pretrained(out: Path, *, episodes: int = 20) -> dict:
    """Trains the default agent and writes ``policy.pt``, ``checkpoint/`` and ``agent.json``.

    Args:
        out: The folder to write into; its previous ``checkpoint/`` is replaced.
        episodes: Greedy episodes the exported policy is evaluated on for ``agent.json``.

    Returns:
        What was written to ``agent.json``.

    Raises:
        RuntimeError: If the run does not solve; nothing is written then.
    """
    settings = DQNSettings()
    with tempfile.TemporaryDirectory() as scratch, ray_session():
        result = train(settings, out_dir=scratch, progress=False)
        try:
            if not result.solved:
                raise RuntimeError(
                    f"The default run did not solve (best greedy mean "
                    f"{result.best_eval_return:.1f}); nothing written."
                )
            out.mkdir(parents=True, exist_ok=True)
            checkpoint = out / pretrained.CHECKPOINT.name
            shutil.rmtree(checkpoint, ignore_errors=True)
            state = result.algo.get_state(not_components=list(LEFT_OUT))
            result.algo.save_to_path(checkpoint, state=state)
            policy_path = export_policy(
                result.algo.get_module(),
                out / pretrained.POLICY.name,
                observation_space=dict_observation_space(),
            )
        finally:
            result.algo.stop()
    greedy = run_greedy_episodes(load_policy(policy_path), episodes=episodes, seed=GREEDY_SEED)
    details = {
        "settings": dataclasses.asdict(settings),
        "run": {
            "solved": result.solved,
            "iterations": len(result.history),
            "env_steps": result.env_steps,
            "best_eval_return": result.best_eval_return,
        },
        "greedy_mean_return": greedy.mean_return,
        "greedy_episodes": episodes,
        "greedy_seed": GREEDY_SEED,
        "checkpoint_leaves_out": list(LEFT_OUT),
        "versions": {
            "python": platform.python_version(),
            "ray": ray.__version__,
            "torch": torch.__version__,
        },
        "command": COMMAND,
    }
    (out / pretrained.INFO.name).write_text(json.dumps(details, indent=2) + "\n", encoding="utf-8")
    return details


def main(argv: list[str] | None = None) -> int:
    """Command line: ``--out`` (default: the package folder), ``--episodes``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=pretrained.DIRECTORY)
    parser.add_argument("--episodes", type=int, default=20)
    args = parser.parse_args(argv)
    try:
        details = make_pretrained(args.out, episodes=args.episodes)
    except RuntimeError as error:
        print(error, file=sys.stderr)
        return 1
    written = [args.out / pretrained.POLICY.name, args.out / pretrained.INFO.name]
    written += (args.out / pretrained.CHECKPOINT.name).rglob("*")
    sizes = sum(path.stat().st_size for path in written if path.is_file())
    print(
        f"{args.out}: solved after {details['run']['env_steps']:,} env steps; greedy mean "
        f"{details['greedy_mean_return']:.1f} over {details['greedy_episodes']} episodes; "
        f"{sizes / 1e6:.2f} MB on disk"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
