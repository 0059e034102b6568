"""Where a DQN iteration's time goes: one ``algo.train()`` under cProfile, split into phases.

Notebook 04 profiles an iteration of RLlib's own replay path next to one of the course's
(:class:`~course_utils.dqn.CourseDQN`) with :func:`profile_iteration`. Each phase is the
cumulative time of the RLlib (or course) function that does it, found by file and function
name in the profile:

- sampling: the env runner stepping the environments (``synchronous_parallel_sample``);
- replay add / replay sample: the replay buffer's ``add`` and ``sample`` (RLlib's episode
  buffers, or the course's :class:`~course_utils.replay.DictReplayBuffer`);
- episodes to batch: the learner connector turning sampled episodes into a train batch
  (``Learner._make_batch_if_necessary``; a no-op for a batch of arrays);
- network update: forward pass, loss, backward pass and optimiser step
  (``TorchLearner._update``);
- other: the rest (metrics, weight sync, evaluation bookkeeping).

Two of these functions are private to RLlib; :mod:`course_utils.rllib_internals` lists them.
"""

from __future__ import annotations

import cProfile
import dataclasses
import pstats

import pandas as pd
from ray.rllib.algorithms.algorithm import Algorithm

PHASES: dict[str, tuple[tuple[str, str], ...]] = {
    "sampling": (("rollout_ops.py", "synchronous_parallel_sample"),),
    "replay add": (
        ("episode_replay_buffer.py", "add"),
        ("prioritized_episode_buffer.py", "add"),
        ("course_utils/replay.py", "add_episodes"),
    ),
    "replay sample": (
        ("episode_replay_buffer.py", "sample"),
        ("prioritized_episode_buffer.py", "sample"),
        ("course_utils/replay.py", "sample"),
    ),
    "episodes to batch": (("core/learner/learner.py", "_make_batch_if_necessary"),),
    "network update": (("core/learner/torch/torch_learner.py", "_update"),),
}
"""Each phase and the functions (file suffix, name) whose cumulative time it is; where
several match (a subclass calling its parent), the outermost, largest, counts."""

EPISODE_INIT = ("single_agent_episode.py", "__init__")
"""RLlib's ``SingleAgentEpisode`` constructor: its call count is the episode objects built."""


@dataclasses.dataclass(frozen=True)
class IterationProfile:
    """One profiled ``algo.train()``.

    Attributes:
        seconds: Seconds per phase (see :data:`PHASES`), with ``other`` and ``total``.
        episodes_built: ``SingleAgentEpisode`` objects created during the iteration.
        replayed: Transitions the learner trained on during the iteration.
        stats: The full profile, e.g. ``stats.sort_stats("tottime").print_stats(10)``.
    """

    seconds: pd.Series
    episodes_built: int
    replayed: int
    stats: pstats.Stats

    @property
    def microseconds_per_replayed(self) -> float:
        """Wall time of the iteration per transition trained on."""
        return 1e6 * float(self.seconds["total"]) / max(self.replayed, 1)


def _cumulative(stats: pstats.Stats, suffix: str, name: str) -> tuple[float, int]:
    """Largest cumulative time and its call count among functions matching (suffix, name)."""
    matches = [
        (cumulative, calls)
        for (filename, _, function), (_, calls, _, cumulative, _) in stats.stats.items()
        if function == name and filename.endswith(suffix)
    ]
    return max(matches, default=(0.0, 0))


def profile_iteration(algo: Algorithm) -> IterationProfile:
    """Runs one ``algo.train()`` under cProfile and splits its time into phases.

    Profiling slows Python code down (every call is timed), so the seconds are larger than
    an unprofiled iteration's; the shares are what to compare. Ray must be running, and the
    algorithm should be past ``num_steps_sampled_before_learning_starts`` to include updates.

    Raises:
        ValueError: If the iteration trained on nothing (learning has not started yet).
    """
    from ray.rllib.core import DEFAULT_MODULE_ID
    from ray.rllib.utils.metrics import LEARNER_RESULTS, NUM_MODULE_STEPS_TRAINED

    profiler = cProfile.Profile()
    profiler.enable()
    result = algo.train()
    profiler.disable()
    stats = pstats.Stats(profiler)
    learner = result.get(LEARNER_RESULTS, {}).get(DEFAULT_MODULE_ID, {})
    replayed = int(learner.get(NUM_MODULE_STEPS_TRAINED, 0))
    if replayed == 0:
        raise ValueError(
            "The profiled iteration trained on nothing: learning had not started. Call "
            "algo.train() until env steps pass learning_starts, then profile."
        )
    seconds = {
        phase: max(_cumulative(stats, suffix, name)[0] for suffix, name in functions)
        for phase, functions in PHASES.items()
    }
    total = stats.total_tt
    seconds["other"] = max(total - sum(seconds.values()), 0.0)
    seconds["total"] = total
    return IterationProfile(
        seconds=pd.Series(seconds, name="seconds"),
        episodes_built=_cumulative(stats, *EPISODE_INIT)[1],
        replayed=replayed,
        stats=stats,
    )
