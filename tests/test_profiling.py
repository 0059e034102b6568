"""Where an iteration's time goes: phases found in a real profile of both replay paths."""

from __future__ import annotations

import dataclasses

import pytest

from course_utils.profiling import PHASES, profile_iteration
from course_utils.training import DQNSettings, build_algo

SHORT = DQNSettings(
    learning_starts=64, steps_per_iteration=256, minibatch_size=32, training_intensity=4.0
)
"""An iteration of 256 env steps with learner updates from the first sampling round on."""


@pytest.mark.parametrize("course_replay", [False, True], ids=["rllib-replay", "course-replay"])
def test_each_phase_is_measured_and_rllib_builds_an_episode_per_replayed_row(
    ray_for_module, course_replay
):
    algo = build_algo(dataclasses.replace(SHORT, course_replay=course_replay))
    try:
        profile = profile_iteration(algo)
    finally:
        algo.stop()
    seconds = profile.seconds
    assert list(seconds.index) == [*PHASES, "other", "total"]
    for phase in ("sampling", "replay add", "replay sample", "network update"):
        assert seconds[phase] > 0, phase
    assert seconds.drop("total").sum() == pytest.approx(seconds["total"], rel=1e-6)
    assert profile.replayed >= 4 * 256 - 32
    if course_replay:
        # Only the env runner's own episode chunks: none per replayed transition.
        assert profile.episodes_built < profile.replayed / 10
    else:
        assert profile.episodes_built >= profile.replayed
        assert seconds["episodes to batch"] > 0


def test_profiling_before_learning_starts_says_what_to_do(ray_for_module):
    algo = build_algo(dataclasses.replace(SHORT, learning_starts=10_000))
    try:
        with pytest.raises(ValueError, match="learning had not started"):
            profile_iteration(algo)
    finally:
        algo.stop()
