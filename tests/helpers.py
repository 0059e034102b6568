"""Small builders and controllers shared by several test files (imported as ``helpers``)."""

from __future__ import annotations

import errno
import math
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from ray.rllib.core.rl_module.rl_module import RLModule

from course_utils.deployment import export_policy
from course_utils.envs import REWARD_THRESHOLD, dict_observation_space
from course_utils.evaluation import ObservationBatch, evaluate_module, stack_observations
from course_utils.files import DiskFullError
from course_utils.run import TrainingResult
from course_utils.training import DQNSettings, build_module


def _pushes_right(observation: dict[str, np.ndarray]) -> np.ndarray:
    """Whether the balancing controller pushes right, for one observation or a batch."""
    x, x_dot = observation["cart"][..., 0], observation["cart"][..., 1]
    theta, theta_dot = observation["pole"][..., 0], observation["pole"][..., 1]
    return theta + 0.5 * theta_dot + 0.05 * x + 0.1 * x_dot > 0


writes_that_fail_halfway = pytest.mark.parametrize(
    ("error", "raised"),
    [
        (RuntimeError("the writer crashed"), RuntimeError),
        (OSError(errno.ENOSPC, "No space left on device"), DiskFullError),
    ],
    ids=["crash", "disk-full"],
)
"""The two ways a whole write must survive a writer failing halfway: a crash (its own error
comes through) and a full disk (course_utils.files.DiskFullError, naming what is intact)."""


def balancing_policy(observation: dict[str, np.ndarray]) -> int:
    """A hand-made controller that keeps the dict CartPole up for 500 steps.

    Pushes toward where the pole is falling, a little against the cart's drift.

    Args:
        observation: One dict observation, ``{"cart": [x, x_dot], "pole": [theta, theta_dot]}``.

    Returns:
        The action, 1 (push right) or 0 (push left), as ``env.step`` takes it.
    """
    return int(_pushes_right(observation))


def balancing_batch_policy(observations: ObservationBatch) -> np.ndarray:
    """:func:`balancing_policy` for a batch: one action per row, as evaluation policies act."""
    return _pushes_right(observations).astype(int)


FALLBACK = "The notebook goes on with the reference solution"
"""What a checker prints when it falls back to the reference (the checker tests look for it)."""


def printed(capsys) -> str:
    """What the checker under test printed since the last call."""
    return capsys.readouterr().out


def spread_weights(module: RLModule, *, seed: int) -> RLModule:
    """Redraws ``module``'s weights with a large, seeded spread and zeroes its biases.

    RLlib's initialisation alone can make one action win everywhere, which would let an
    action comparison pass trivially; with these weights greedy actions vary across
    observations. As in He initialisation (times 1.5), each weight's spread shrinks with its
    layer's fan-in (a weight's inputs: ``parameter[0].numel()``, for linear and conv layers
    alike), so a wide layer does not saturate; zero biases leave no constant offset between
    the actions' Q-values.
    """
    generator = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for parameter in module.parameters():
            if parameter.dim() == 1:
                parameter.zero_()
                continue
            scale = 1.5 * math.sqrt(2.0 / parameter[0].numel())
            parameter.copy_(torch.randn(parameter.shape, generator=generator) * scale)
    return module


def dqn_module(*, flatten: bool, seed: int = 0) -> RLModule:
    """An untrained DQN module, dict or flattened, with :func:`spread_weights`' seeded weights."""
    return spread_weights(build_module(DQNSettings(flatten=flatten)), seed=seed)


def sampled_observations(count: int, seed: int = 0) -> dict[str, np.ndarray]:
    """``count`` observations from the space, velocities kept in a realistic range."""
    space = dict_observation_space()
    space.seed(seed)
    batch = stack_observations([space.sample() for _ in range(count)])
    return {key: np.clip(values, -5.0, 5.0) for key, values in batch.items()}


def exported_policy_file(folder: Path, *, flatten: bool = False) -> Path:
    """``folder/policy.pt`` exported from an untrained, randomised :func:`dqn_module`."""
    return export_policy(
        dqn_module(flatten=flatten),
        folder / "policy.pt",
        observation_space=dict_observation_space(),
    )


def ppo_module(*, seed: int = 0, vf_share_layers: bool = True) -> RLModule:
    """An untrained PPO module with the dict encoder and :func:`spread_weights`' seeded weights."""
    from course_utils.ppo import PPOSettings, build_ppo_module

    module = build_ppo_module(PPOSettings(vf_share_layers=vf_share_layers))
    return spread_weights(module, seed=seed)


def run_without_ray(script: str) -> list[str]:
    """Runs ``script`` in a fresh interpreter in which ``import ray`` fails; its output words.

    The script's first line makes any ``import ray`` raise ImportError, so whatever the script
    loads and runs (a policy file) provably needs no Ray.
    """
    code = 'import sys\nsys.modules["ray"] = None  # any "import ray" now raises ImportError\n'
    completed = subprocess.run(
        [sys.executable, "-c", code + textwrap.dedent(script)],
        capture_output=True,
        text=True,
        check=True,
    )
    return completed.stdout.split()


def assert_confirmed_solve(result: TrainingResult) -> None:
    """The learning tests' criterion: the run is solved, its confirmation played the
    settings' 100 fresh episodes and reached the env's threshold, and playing the final
    network on those episodes again gives the same mean (the claim is the agent's, not the
    log's)."""
    settings = result.settings
    assert result.solved, (
        f"seed {settings.seed} not solved within {settings.max_env_steps:,} env steps; best "
        f"greedy mean {result.best_eval_return:.1f}\n{result.history.to_string()}"
    )
    assert settings.confirm_episodes == 100 and settings.eval_episodes == 20
    assert result.confirmed_return >= settings.target() == REWARD_THRESHOLD
    again = evaluate_module(
        result.algo.get_module(),
        episodes=settings.confirm_episodes,
        seed=settings.seed + settings.confirm_seed_offset,
        env_id=settings.env_id,
    )
    assert again.mean_return == result.confirmed_return
    assert result.env_steps <= settings.max_env_steps + 2_000  # within one iteration of it
