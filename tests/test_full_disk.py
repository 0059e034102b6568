"""A disk that fills up during a save costs nothing but that save (issue 19, section 3).

The run folder sits on a real, small filesystem (a tmpfs mounted for the test, which needs
root: skipped with the reason otherwise). After a first checkpoint the disk is filled, the
next save fails with one message naming the folder and the space it needs, and the previous
checkpoint and its history still resume.
"""

from __future__ import annotations

import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pandas as pd
import pytest

from course_utils.files import DiskFullError
from course_utils.run import CHECKPOINT_DIR, HISTORY_FILE
from course_utils.training import DQNSettings, read_run, resume, train

DISK_MIB = 48
"""The small disk: room for the run's checkpoints (about 1 MiB each, replay included)."""


@pytest.fixture
def small_disk(tmp_path: Path) -> Iterator[Path]:
    """A tmpfs of :data:`DISK_MIB` MiB mounted in ``tmp_path``, unmounted afterwards."""
    if os.geteuid() != 0:
        pytest.skip("mounting a small tmpfs needs root")
    disk = tmp_path / "disk"
    disk.mkdir()
    mounted = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", f"size={DISK_MIB}m", "tmpfs", str(disk)],
        capture_output=True,
        text=True,
    )
    if mounted.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {mounted.stderr.strip()}")
    try:
        yield disk
    finally:
        subprocess.run(["umount", "-l", str(disk)], check=False)


def fill(disk: Path, *, leave_bytes: int) -> Path:
    """Fills ``disk`` until at most ``leave_bytes`` are free; returns the filler file."""
    filler = disk / "filler"
    with filler.open("wb") as file:
        chunk = b"\0" * 2**16
        while shutil.disk_usage(disk).free > leave_bytes + len(chunk):
            file.write(chunk)
            file.flush()
    return filler


def test_a_full_disk_during_a_save_keeps_the_previous_checkpoint(ray_for_module, small_disk):
    out = small_disk / "run"
    settings = DQNSettings(
        max_env_steps=2_000,
        steps_per_iteration=500,
        learning_starts=200,
        eval_every_env_steps=1_000,
        eval_episodes=2,
        checkpoint_every_iterations=1,
    )
    filled: list[Path] = []

    def fill_after_the_first_checkpoint(history: pd.DataFrame) -> None:
        # Called before the iteration's save: the second save meets a full disk.
        if len(history) == 2:
            filled.append(fill(small_disk, leave_bytes=64 * 2**10))

    with pytest.raises(DiskFullError) as raised:
        train(settings, out_dir=out, progress=False, on_iteration=fill_after_the_first_checkpoint)
    message = str(raised.value)
    assert f"No space left on the disk of {out} while writing {CHECKPOINT_DIR}" in message
    assert "MiB are free" in message and f"The previous {CHECKPOINT_DIR} is intact" in message
    assert "train --resume" in message
    # Nothing of the failed save is left, and the run folder still holds iteration 1.
    assert sorted(path.name for path in out.iterdir() if path.name.startswith(".")) == []
    filled[0].unlink()
    saved = read_run(out)
    assert list(saved.history["iteration"]) == [1]
    assert len(pd.read_csv(out / HISTORY_FILE)) == 1
    resumed = resume(out, progress=False)
    try:
        # The resume goes on from the checkpoint of iteration 1 to the budget.
        assert list(resumed.history["iteration"]) == [1, 2, 3, 4]
        steps = list(resumed.history["env_steps"])
        assert steps[0] == saved.history["env_steps"].iloc[0] < steps[1] < 2 * steps[0] + 100
    finally:
        resumed.algo.stop()
