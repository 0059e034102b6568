"""The agent shipped with the course: DQN trained with the default settings, seed 0.

Notebook 04 continues with this agent when the learner's own run did not solve the dict
CartPole (fast mode never does) or was skipped, so the rest of the notebook still has a
trained agent to evaluate, restore, export and watch: :data:`POLICY`, :data:`CHECKPOINT` and
:data:`INFO`, which ``scripts/make_pretrained.py`` makes. The agent is confirmed as a solve is:
its greedy mean return over 100 fresh episodes (reset seeds 20,000-20,099, used neither in
training nor in its evaluations) reaches 475; ``agent.json`` records it.
``tests/test_pretrained.py`` checks that the policy solves and that the checkpoint restores to
the same actions; ``tests/test_deployment.py`` reproduces the confirmation. This module
imports neither Ray nor torch (so it cannot import the replay state's key from
:mod:`course_utils.dqn`: the script that leaves it out does).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

DIRECTORY = Path(__file__).resolve().parent
"""The folder of the shipped agent."""

POLICY = DIRECTORY / "policy.pt"
"""The greedy Q-network in :func:`course_utils.deployment.export_policy`'s format (loads with
PyTorch alone, :func:`course_utils.deployment.load_policy`)."""

CHECKPOINT = DIRECTORY / "checkpoint"
"""The algorithm's RLlib checkpoint at the end of the same run, restored with
:func:`course_utils.training.restore` or ``Algorithm.from_checkpoint``. It leaves out the
course's replay buffer (its 50,000 slots are preallocated, about 2.9 MB however few are
filled; ``agent.json``'s ``checkpoint_leaves_out`` names the state left out): it acts as
trained and would train on from an empty buffer, as RLlib's own DQN always does."""

INFO = DIRECTORY / "agent.json"
"""What the shipped agent is: settings, how the run ended, its greedy mean return and its
confirmation (``confirmation``: mean return, episodes, first and last reset seed, target), the
versions and command that made it."""


def info() -> dict[str, Any]:
    """The contents of ``agent.json``.

    Raises:
        FileNotFoundError: If the shipped agent is missing, with the command that makes it.
    """
    if not INFO.is_file():
        raise FileNotFoundError(
            f"No shipped agent in {DIRECTORY}. Make it with "
            "`.venv/bin/python scripts/make_pretrained.py`."
        )
    return json.loads(INFO.read_text(encoding="utf-8"))


def summary() -> str:
    """One line on the shipped agent, e.g. for notebook 04's fallback message."""
    details = info()
    run, confirmed = details["run"], details["confirmation"]
    return (
        f"DQN with the course's default settings, seed {details['settings']['seed']}: solved "
        f"after {run['env_steps']:,} env steps, greedy mean return "
        f"{confirmed['mean_return']:.1f} over {confirmed['episodes']} fresh episodes"
    )
