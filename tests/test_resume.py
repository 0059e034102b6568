"""What ``training.resume`` keeps of a run, and what it does not (issue 19, section 5).

A run stopped by Ctrl-C after iteration 1 and resumed is compared with its algorithm at the
checkpoint and with an uninterrupted run of the same seed. RLlib 2.61's checkpoint
(``Algorithm.get_state``) holds the learner (network, target network, optimizer), the env
runner's env-step counter and connector states, the metrics and the iteration; the course
adds its replay buffer (``dqn.REPLAY_STATE``). All of that comes back exactly. It does not hold
the env runner's environments, its unfinished episodes or torch's random generator, which
epsilon-greedy exploration draws from: a restored env runner is a new one, seeded as at the
run's start. So the resumed run cuts the episodes that were running at the checkpoint, starts
new ones from the run's first start states, and from then on differs from the uninterrupted
run (env steps, returns, losses).
"""

from __future__ import annotations

import dataclasses
import math
import os
import signal
import time
from collections.abc import Iterator, Mapping
from typing import Any

import numpy as np
import pandas as pd
import pytest
from ray.rllib.utils.metrics import NUM_ENV_STEPS_SAMPLED_LIFETIME

from course_utils.dqn import REPLAY_STATE
from course_utils.run import CHECKPOINT_DIR, SETTINGS_FILE, TrainingResult
from course_utils.training import DQNSettings, restore, resume, train

SETTINGS = DQNSettings(
    max_env_steps=1_500,
    steps_per_iteration=500,
    learning_starts=200,
    eval_every_env_steps=500,
    eval_episodes=2,
    checkpoint_every_iterations=100,  # Only the final save, after the interrupt.
    target_return=1_000.0,  # Unreachable: no run ends early by solving.
    seed=3,
)
"""Three iterations of about 540 env steps, learning from the first."""

EXTRA_STEPS_PER_ITERATION = 100
"""Env steps an iteration may sample beyond ``steps_per_iteration``: it ends after the
sampling round (8 envs, at least 8 steps each) that reaches the minimum."""

TIME_TOLERANCE_S = 0.2
"""How far the history's clock may be from the test's: the file time's granularity, and the
moments between writing ``settings.json`` and starting the clock, or between stamping
``time_s`` and calling ``on_iteration``."""

BUFFER_SLOTS = ("obs", "next_obs", "actions", "rewards", "terminated", "truncated", "write_id")
"""The replay buffer's per-transition arrays that a resume must leave as they were."""


@dataclasses.dataclass
class Runs:
    """The runs the tests compare."""

    uninterrupted: TrainingResult
    interrupted: TrainingResult
    checkpointed: dict[str, Any]
    """The interrupted run's algorithm state when its checkpoint was written."""
    restored: dict[str, Any]
    """The state of ``restore(checkpoint)``, before any training."""
    resumed: TrainingResult
    resumed_loop_started: float
    """When the resumed loop started (``settings.json``'s time, which the loop writes first)."""
    resumed_iterations_ended: list[float]
    """When each resumed iteration ended (``on_iteration``'s clock), seconds since the epoch."""


@pytest.fixture(scope="module")
def runs(ray_for_module, tmp_path_factory) -> Iterator[Runs]:
    out = tmp_path_factory.mktemp("run")

    def ctrl_c_after_iteration_1(history: pd.DataFrame) -> None:
        if len(history) == 1:
            os.kill(os.getpid(), signal.SIGINT)  # As Ctrl-C: stop after this iteration.

    uninterrupted = train(SETTINGS, progress=False)
    interrupted = train(
        SETTINGS, out_dir=out, progress=False, on_iteration=ctrl_c_after_iteration_1
    )
    checkpointed = interrupted.algo.get_state()
    interrupted.algo.stop()
    restored_algo = restore(out / CHECKPOINT_DIR)
    restored = restored_algo.get_state()
    restored_algo.stop()
    ended: list[float] = []
    resumed = resume(out, progress=False, on_iteration=lambda history: ended.append(time.time()))
    started = (out / SETTINGS_FILE).stat().st_mtime
    yield Runs(uninterrupted, interrupted, checkpointed, restored, resumed, started, ended)
    uninterrupted.algo.stop()
    resumed.algo.stop()


def leaves(state: Any, path: tuple[str, ...] = ()) -> Iterator[tuple[str, Any]]:
    """``("a/b/c", value)`` for every value in a nested state dict."""
    if isinstance(state, Mapping):
        for key, value in state.items():
            yield from leaves(value, (*path, str(key)))
    else:
        yield "/".join(path), state


def same(a: Any, b: Any) -> bool:
    """Equal values, arrays element by element, NaN equal to NaN (unset metrics are NaN)."""
    try:
        return np.array_equal(np.asarray(a), np.asarray(b), equal_nan=True)
    except TypeError:  # Not numbers (equal_nan needs them): strings, None, objects.
        return bool(a == b)


def buffer_state(result: TrainingResult) -> dict[str, Any]:
    """The course replay buffer's state (``DictReplayBuffer.get_state``) of a run's algorithm."""
    return result.algo.local_replay_buffer.get_state()


def test_the_run_stopped_after_iteration_1_with_a_checkpoint(runs):
    assert runs.interrupted.interrupted
    assert list(runs.interrupted.history["iteration"]) == [1]
    assert runs.interrupted.checkpoint is not None


def test_restore_gives_back_the_whole_checkpointed_state(runs):
    """Network, target network, optimizer, replay buffer, counters, metrics: every value of
    ``get_state()`` is the checkpointed algorithm's."""
    checkpointed, restored = dict(leaves(runs.checkpointed)), dict(leaves(runs.restored))
    assert sorted(restored) == sorted(checkpointed)
    differing = [path for path in checkpointed if not same(checkpointed[path], restored[path])]
    assert differing == [], f"restore() changed {len(differing)} values: {differing[:10]}"

    # What that equality covers (so that it cannot pass because a part is missing from both).
    module = runs.restored["learner_group"]["learner"]["rl_module"]["default_policy"]
    assert any(name.startswith("_target_encoder.") for name in module), sorted(module)
    optimizer = runs.restored["learner_group"]["learner"]["optimizer"]
    adam = next(iter(optimizer.values()))["state"]["state"]
    assert adam and all(moments["step"] > 0 for moments in adam.values())
    replay = runs.restored[REPLAY_STATE]["buffer"]
    assert replay["num_written"] == runs.interrupted.env_steps > 0
    assert runs.restored["env_runner"][NUM_ENV_STEPS_SAMPLED_LIFETIME] == runs.interrupted.env_steps
    assert runs.restored["training_iteration"] == 1


def test_the_resumed_history_goes_on_from_the_checkpoint(runs):
    """The checkpoint's rows stay as they were; iterations, env steps and times carry on from
    them (the time between the interrupt and the resume is not counted)."""
    stopped, resumed = runs.interrupted.history, runs.resumed.history
    pd.testing.assert_frame_equal(resumed.iloc[: len(stopped)], stopped)
    assert list(resumed["iteration"]) == [1, 2, 3]
    steps = resumed["env_steps"]
    # The first resumed iteration counts on from the checkpoint's counter, not from zero.
    added = steps.iloc[1] - stopped["env_steps"].iloc[-1]
    assert (
        SETTINGS.steps_per_iteration
        <= added
        <= (SETTINGS.steps_per_iteration + EXTRA_STEPS_PER_ITERATION)
    ), f"the first resumed iteration added {added} env steps to the checkpoint's counter"
    assert steps.is_monotonic_increasing and steps.iloc[-1] >= SETTINGS.max_env_steps
    # time_s goes on from the checkpoint's: iteration 2 ended its own time after the resumed
    # loop started (the time before, stopped or restoring, is not counted).
    times = resumed["time_s"]
    took = runs.resumed_iterations_ended[0] - runs.resumed_loop_started
    counted = times.iloc[1] - times.iloc[0]
    assert abs(counted - took) < TIME_TOLERANCE_S, (
        f"iteration 2 ended {took:.2f} s after the resumed loop started, but its time_s is "
        f"{counted:.2f} s after the checkpoint's ({times.iloc[0]:.2f} s)"
    )
    assert times.is_monotonic_increasing


def test_the_replay_buffer_keeps_its_transitions_and_grows_after_them(runs):
    checkpointed = runs.checkpointed[REPLAY_STATE]["buffer"]
    resumed = buffer_state(runs.resumed)
    kept = checkpointed["num_written"]
    assert resumed["num_written"] == runs.resumed.env_steps > kept
    for name in BUFFER_SLOTS:
        for path, values in leaves(checkpointed[name]):
            np.testing.assert_array_equal(
                dict(leaves(resumed[name]))[path][:kept], values[:kept], err_msg=f"{name} {path}"
            )


def test_episodes_running_at_the_checkpoint_are_cut_and_new_ones_start_over(runs):
    """What differs from the uninterrupted run, and why: the checkpoint holds no environments
    and no unfinished episodes, and a restored env runner resets its envs with the run's seed."""
    uninterrupted, resumed = runs.uninterrupted.history, runs.resumed.history
    # Before the interrupt the two runs are the same run.
    pd.testing.assert_frame_equal(
        resumed.drop(columns="time_s").iloc[:1], uninterrupted.drop(columns="time_s").iloc[:1]
    )
    kept = runs.checkpointed[REPLAY_STATE]["buffer"]["num_written"]
    going_on = buffer_state(runs.uninterrupted)
    after_resume = buffer_state(runs.resumed)
    # Uninterrupted, episodes running at that point went on: transitions before it have
    # successors after it. Resumed, none does: those episodes end at the checkpoint.
    assert (going_on["successor"][:kept] >= kept).any()
    assert not (after_resume["successor"][:kept] >= kept).any()
    # The first transition after the resume starts where the run's very first one started.
    for path, values in leaves(after_resume["obs"]):
        np.testing.assert_array_equal(values[kept], values[0], err_msg=path)
    continued = dict(leaves(going_on["obs"]))
    assert any(not np.array_equal(values[kept], values[0]) for values in continued.values())


@pytest.mark.xfail(
    raises=AssertionError,
    strict=True,
    reason="RLlib 2.61's checkpoint holds no env runner environments, unfinished episodes or "
    "torch generator state (issue 19, section 5); when CourseDQN checkpoints them, this passes: "
    "remove the mark and test_episodes_running_at_the_checkpoint_are_cut_and_new_ones_start_over",
)
def test_a_resumed_run_is_the_uninterrupted_run(runs):
    columns = [column for column in runs.uninterrupted.history.columns if column != "time_s"]
    resumed = runs.resumed.history[columns]
    uninterrupted = runs.uninterrupted.history[columns]
    assert math.isfinite(uninterrupted["loss"].iloc[-1])
    pd.testing.assert_frame_equal(resumed, uninterrupted)
