"""Stopping a run as a learner does (Ctrl-C, SIGTERM, Jupyter's interrupt button) and
continuing it with ``train --resume``."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
from jupyter_client.manager import start_new_kernel

from course_utils.run import HISTORY_FILE, stop_on_signals

BUDGET = 6_000
"""Env steps of the command-line runs; fast mode trains 500 per iteration."""

UNREACHABLE = "1000"
"""A target return above CartPole's 500, so no run ends early by solving."""


def test_the_first_signal_asks_to_stop_and_a_second_interrupts_at_once():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with pytest.raises(KeyboardInterrupt), stop_on_signals() as stop:
        assert not stop.requested
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.1)  # Python runs the handler between two bytecodes of this thread.
        assert stop.requested and stop.signal_name == "SIGTERM"
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(1)
        pytest.fail("the second signal did not interrupt")
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before


def start_training(*args: str) -> subprocess.Popen:
    """``python -m course_utils train ARGS`` in fast mode, as a learner starts it."""
    return subprocess.Popen(
        [sys.executable, "-m", "course_utils", "train", "--quiet", *args],
        env={**os.environ, "COURSE_FAST": "1"},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def wait_for(path: Path, process: subprocess.Popen, timeout_s: float = 300) -> None:
    """Waits until ``path`` exists (the run's first checkpoint) while the process runs."""
    deadline = time.monotonic() + timeout_s
    while not path.exists():
        assert process.poll() is None, process.communicate()[1][-3000:]
        assert time.monotonic() < deadline, f"{path} did not appear in {timeout_s} s"
        time.sleep(0.05)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_ends_the_run_within_an_iteration_and_resume_continues_it(signum, tmp_path):
    run = tmp_path / "run"
    process = start_training(
        "--out", str(run), "--max-env-steps", str(BUDGET), "--target-return", UNREACHABLE
    )
    wait_for(run / HISTORY_FILE, process)
    process.send_signal(signum)
    stdout, stderr = process.communicate(timeout=300)
    assert process.returncode == 0, stderr[-3000:]
    assert "DQN interrupted after" in stdout
    stopped = pd.read_csv(run / HISTORY_FILE)
    # The first checkpoint is written after 2 iterations; the signal ends the next one.
    assert len(stopped) <= 3 and stopped["env_steps"].iloc[-1] < BUDGET
    assert (run / "checkpoint" / "rllib_checkpoint.json").is_file()
    assert (run / "policy.pt").is_file() and (run / "agent.gif").is_file()
    if signum == signal.SIGINT:
        return  # One resume is enough; it does not depend on the signal.

    process = start_training("--resume", str(run))
    stdout, stderr = process.communicate(timeout=600)
    assert process.returncode == 0, stderr[-3000:]
    resumed = pd.read_csv(run / HISTORY_FILE)
    pd.testing.assert_frame_equal(resumed.iloc[: len(stopped)], stopped)
    assert list(resumed["iteration"]) == list(range(1, len(resumed) + 1))
    assert resumed["env_steps"].is_monotonic_increasing
    # The env-step counter carried on from the checkpoint instead of restarting at zero.
    assert resumed["env_steps"].iloc[len(stopped)] - stopped["env_steps"].iloc[-1] <= 1_000
    assert resumed["env_steps"].iloc[-1] >= BUDGET
    assert resumed["time_s"].is_monotonic_increasing


def test_resume_refuses_new_settings_and_a_folder_without_a_run(tmp_path):
    completed = subprocess.run(
        [sys.executable, "-m", "course_utils", "train", "--resume", str(tmp_path), "--lr", "1"],
        capture_output=True,
        text=True,
    )
    assert completed.returncode == 2
    assert "--resume continues a run with the settings it started with" in completed.stderr
    completed = subprocess.run(
        [sys.executable, "-m", "course_utils", "train", "--resume", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert completed.returncode == 2
    assert "has no settings.json or history.csv" in completed.stderr


TRAINING_CELL = """
from course_utils.ray_session import ray_session
from course_utils.training import default_settings, train

with ray_session():
    result = train(
        default_settings(max_env_steps=100_000, target_return=1_000.0),
        progress=False,
        on_iteration=lambda history: print("iteration", len(history), flush=True),
    )
    result.algo.stop()
print("interrupted", result.interrupted, "rows", len(result.history))
"""


def test_jupyters_interrupt_button_ends_a_training_cell_cleanly():
    """The kernel gets SIGINT as from the toolbar's stop button; the cell finishes without an
    error and the run reports itself interrupted, Ray shut down."""
    manager, client = start_new_kernel(kernel_name="python3")
    try:
        cell = client.execute(TRAINING_CELL)
        output, interrupted_at = "", None
        deadline = time.monotonic() + 600
        while time.monotonic() < deadline:
            message = client.get_iopub_msg(timeout=deadline - time.monotonic())
            if message["parent_header"].get("msg_id") != cell:
                continue  # e.g. the start-up's kernel_info exchange
            content = message["content"]
            if message["msg_type"] == "stream":
                output += content["text"]
                if interrupted_at is None and "iteration 2" in output:
                    manager.interrupt_kernel()
                    interrupted_at = output.count("iteration")
            assert message["msg_type"] != "error", "\n".join(content["traceback"])
            if message["msg_type"] == "status" and content["execution_state"] == "idle":
                break
        assert interrupted_at is not None, output
        assert "interrupted True" in output, output
        # The loop stopped after the iteration the interrupt arrived in.
        assert output.count("iteration") <= interrupted_at + 1, output
    finally:
        client.stop_channels()
        manager.shutdown_kernel(now=True)
