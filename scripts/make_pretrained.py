"""Trains the agent shipped in ``course_utils/pretrained/`` (notebook 04's fallback).

The run is the course's: ``train(DQNSettings())``, the default settings with full-mode
budgets (``COURSE_FAST`` is ignored) and seed 0, until it is solved. The agent is then
confirmed as training confirms a solve: its greedy mean return over
``settings.confirm_episodes`` (100) fresh episodes, reset with seeds
``settings.seed + settings.confirm_seed_offset + i`` (20,000 to 20,099), must reach the
target (475). The script writes, replacing what is there:

- ``policy.pt``: the trained module, exported with ``course_utils.deployment.export_policy``
  (it records the env id);
- ``checkpoint/``: ``algo.save_to_path`` of the trained algorithm with the state of
  :data:`LEFT_OUT` (the course's replay buffer, about 2.9 MB) left out, so the shipped files
  stay small;
- ``agent.json``: the settings, the run's history summary, the policy's greedy mean return
  over ``--episodes`` episodes, the confirmation (mean return, episodes, seeds), the
  versions, this command.

It refuses to write anything if the run does not solve or the confirmation fails. Every file
is written under a temporary name and moved into place when complete. The same seed gives
the same run on the same machine (``tests/test_training.py::test_same_seed_gives_the_same_
run``); another machine's floating point may give a slightly different agent that solves as
well.

``--reexport`` trains nothing: it exports ``policy.pt`` again from the shipped checkpoint's
module (e.g. after the policy format changed), confirms it, and updates ``agent.json``; it
refuses if the defaults changed since the agent was trained (then train it again).

Usage::

    .venv/bin/python scripts/make_pretrained.py             # into course_utils/pretrained/
    .venv/bin/python scripts/make_pretrained.py --out DIR   # somewhere else, e.g. to compare
    .venv/bin/python scripts/make_pretrained.py --reexport  # policy.pt from the checkpoint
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
from typing import Any

import ray
import torch
from ray.rllib.core import (
    COMPONENT_LEARNER,
    COMPONENT_LEARNER_GROUP,
    COMPONENT_RL_MODULE,
    DEFAULT_MODULE_ID,
)
from ray.rllib.core.rl_module.rl_module import RLModule

from course_utils import pretrained
from course_utils.deployment import export_policy, load_policy
from course_utils.dqn import REPLAY_STATE
from course_utils.evaluation import run_greedy_episodes
from course_utils.files import written_whole
from course_utils.ray_session import ray_session
from course_utils.training import DQNSettings, train

COMMAND = ".venv/bin/python scripts/make_pretrained.py"
"""The command that makes the shipped agent, recorded in ``agent.json``."""

GREEDY_SEED = 0
"""First reset seed of the greedy episodes ``agent.json`` reports (tests use the same)."""

LEFT_OUT = (REPLAY_STATE,)
"""State left out of the shipped checkpoint: the course's replay buffer (``agent.json``
records it as ``checkpoint_leaves_out``)."""


def confirmation(policy_path: Path, settings: DQNSettings) -> dict[str, Any]:
    """The confirmation of the policy, as training confirms a solve, for ``agent.json``.

    Raises:
        RuntimeError: If its mean return falls short of the target, with the numbers.
    """
    first_seed = settings.seed + settings.confirm_seed_offset
    episodes = settings.confirm_episodes
    result = run_greedy_episodes(
        load_policy(policy_path), episodes=episodes, seed=first_seed, env_id=settings.env_id
    )
    target = settings.target()
    if result.mean_return < target:
        raise RuntimeError(
            f"The agent fails the confirmation: greedy mean return {result.mean_return:.1f} "
            f"(std {result.std_return:.1f}) over {episodes} episodes with reset seeds "
            f"{first_seed}-{first_seed + episodes - 1}, below the target {target:g}; nothing "
            "written."
        )
    return {
        "mean_return": result.mean_return,
        "std_return": result.std_return,
        "episodes": episodes,
        "first_seed": first_seed,
        "last_seed": first_seed + episodes - 1,
        "target": target,
    }


def agent_details(
    settings: DQNSettings,
    run: dict[str, Any],
    policy_path: Path,
    *,
    episodes: int,
    versions: dict[str, str] | None = None,
) -> dict[str, Any]:
    """What ``agent.json`` holds; confirms the policy first (RuntimeError if it fails)."""
    confirmed = confirmation(policy_path, settings)
    greedy = run_greedy_episodes(
        load_policy(policy_path), episodes=episodes, seed=GREEDY_SEED, env_id=settings.env_id
    )
    return {
        "settings": dataclasses.asdict(settings),
        "run": run,
        "greedy_mean_return": greedy.mean_return,
        "greedy_episodes": episodes,
        "greedy_seed": GREEDY_SEED,
        "confirmation": confirmed,
        "checkpoint_leaves_out": list(LEFT_OUT),
        "versions": versions
        or {
            "python": platform.python_version(),
            "ray": ray.__version__,
            "torch": torch.__version__,
        },
        "command": COMMAND,
    }


def write_json(path: Path, details: dict[str, Any]) -> None:
    with written_whole(path) as temporary:
        temporary.write_text(json.dumps(details, indent=2) + "\n", encoding="utf-8")


def make_pretrained(out: Path, *, episodes: int = 20) -> dict:
    """Trains the default agent, confirms it, writes ``policy.pt``, ``checkpoint/`` and
    ``agent.json``.

    Args:
        out: The folder to write into; its previous ``checkpoint/`` is replaced.
        episodes: Greedy episodes the exported policy is evaluated on for ``agent.json``.

    Returns:
        What was written to ``agent.json``.

    Raises:
        RuntimeError: If the run does not solve or the agent fails the confirmation;
            nothing is written then.
    """
    settings = DQNSettings()
    with tempfile.TemporaryDirectory() as scratch_name, ray_session():
        scratch = Path(scratch_name)
        result = train(settings, out_dir=scratch / "run", progress=False)
        try:
            if not result.solved:
                raise RuntimeError(
                    f"The default run did not solve (best greedy mean "
                    f"{result.best_eval_return:.1f}); nothing written."
                )
            state = result.algo.get_state(not_components=list(LEFT_OUT))
            result.algo.save_to_path(scratch / pretrained.CHECKPOINT.name, state=state)
            policy_path = export_policy(
                result.algo.get_module(), scratch / pretrained.POLICY.name, env_id=settings.env_id
            )
        finally:
            result.algo.stop()
        run = {
            "solved": result.solved,
            "iterations": len(result.history),
            "env_steps": result.env_steps,
            "best_eval_return": result.best_eval_return,
            # The run's own confirmation (of the RLlib module); agent.json's "confirmation"
            # is that of the exported policy.pt, on the same seeds.
            "first_crossing_env_steps": result.first_crossing_env_steps,
            "confirmed_return": result.confirmed_return,
        }
        details = agent_details(settings, run, policy_path, episodes=episodes)
        out.mkdir(parents=True, exist_ok=True)
        with written_whole(out / pretrained.CHECKPOINT.name) as temporary:
            shutil.copytree(scratch / pretrained.CHECKPOINT.name, temporary)
        with written_whole(out / pretrained.POLICY.name) as temporary:
            shutil.copyfile(policy_path, temporary)
    write_json(out / pretrained.INFO.name, details)
    return details


def reexport(out: Path, *, episodes: int = 20) -> dict:
    """Exports ``out/policy.pt`` again from ``out/checkpoint``'s module, confirms it and
    updates ``out/agent.json``; trains nothing.

    Raises:
        RuntimeError: If a setting ``agent.json`` records differs from today's default (the
            agent is no longer the default run: train it again), or the confirmation fails;
            nothing is written then.
    """
    previous = json.loads((out / pretrained.INFO.name).read_text(encoding="utf-8"))
    settings = DQNSettings()
    defaults = json.loads(json.dumps(dataclasses.asdict(settings)))
    changed = sorted(k for k, v in previous["settings"].items() if defaults.get(k, v) != v)
    changed += sorted(k for k in previous["settings"] if k not in defaults)
    if changed:
        raise RuntimeError(
            f"The defaults changed since the shipped agent was trained ({changed}): it is no "
            f"longer the default run. Train it again: {COMMAND}"
        )
    module_path = out / pretrained.CHECKPOINT.name / COMPONENT_LEARNER_GROUP / COMPONENT_LEARNER
    module = RLModule.from_checkpoint(module_path / COMPONENT_RL_MODULE / DEFAULT_MODULE_ID)
    with tempfile.TemporaryDirectory() as scratch:
        policy_path = export_policy(
            module, Path(scratch) / pretrained.POLICY.name, env_id=settings.env_id
        )
        details = agent_details(
            settings, previous["run"], policy_path, episodes=episodes, versions=previous["versions"]
        )
        with written_whole(out / pretrained.POLICY.name) as temporary:
            shutil.copyfile(policy_path, temporary)
    write_json(out / pretrained.INFO.name, details)
    return details


def main(argv: list[str] | None = None) -> int:
    """Command line: ``--out`` (default: the package folder), ``--episodes``, ``--reexport``."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=pretrained.DIRECTORY)
    parser.add_argument("--episodes", type=int, default=20)
    parser.add_argument(
        "--reexport",
        action="store_true",
        help="export policy.pt again from the checkpoint in --out and confirm it; no training",
    )
    args = parser.parse_args(argv)
    make = reexport if args.reexport else make_pretrained
    try:
        details = make(args.out, episodes=args.episodes)
    except RuntimeError as error:
        print(error, file=sys.stderr)
        return 1
    written = [args.out / pretrained.POLICY.name, args.out / pretrained.INFO.name]
    written += (args.out / pretrained.CHECKPOINT.name).rglob("*")
    sizes = sum(path.stat().st_size for path in written if path.is_file())
    confirmed = details["confirmation"]
    print(
        f"{args.out}: solved after {details['run']['env_steps']:,} env steps; greedy mean "
        f"{details['greedy_mean_return']:.1f} over {details['greedy_episodes']} episodes; "
        f"confirmed mean {confirmed['mean_return']:.1f} over {confirmed['episodes']} episodes "
        f"(reset seeds {confirmed['first_seed']}-{confirmed['last_seed']}); "
        f"{sizes / 1e6:.2f} MB on disk"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
