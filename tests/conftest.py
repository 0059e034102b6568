"""Fixtures shared by the test files (pytest finds them here by name)."""

from __future__ import annotations

import shutil
import socket
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

from course_utils.ray_session import ray_session

LONGEST_FIRST = (
    "tests/test_training.py",
    "tests/test_ppo.py",
    "tests/test_camera_training.py",
)
"""The files that hold the learning tests (full-mode training runs of minutes: DQN seeds 0-4,
PPO seeds 0-4, the camera agent), which :func:`pytest_collection_modifyitems` runs first. With
``make test``'s workers (whole files, in this order: ``course_utils.__main__.TEST_WORKERS``)
the longest files start first and the short ones fill in beside them, instead of a learning
file starting last while the other worker has nothing left to do."""


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    """Moves the items of :data:`LONGEST_FIRST`'s files to the front, in that order; every
    other item keeps its place relative to the others (the sort is stable)."""
    rank = {path: index for index, path in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.nodeid.split("::")[0], len(rank)))


STALE_ADDRESS_FILE = "ray_current_cluster"
"""The file where ``ray start`` writes its cluster's address, in the ``ray`` folder of Ray's
system temp folder (``RAY_TMPDIR``, else ``TMPDIR`` on Linux, else ``/tmp``:
``ray._common.utils.get_ray_address_file``). A head that was killed leaves it behind."""


@pytest.fixture(scope="module")
def ray_for_module() -> Iterator[dict]:
    """One small local Ray for a test file's training runs, shut down after its last test.

    Module-scoped, not session-scoped: other test files check that no Ray is running.

    Yields:
        The session's cluster resources, as :func:`ray_session` yields them.
    """
    with ray_session() as resources:
        yield resources


def dead_address() -> str:
    """``"127.0.0.1:port"`` of a port that nothing listens on right now."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return f"127.0.0.1:{probe.getsockname()[1]}"


@pytest.fixture(scope="session")
def stale_ray_tmpdir() -> Iterator[Path]:
    """A system temp folder as a killed ``ray start --head`` leaves it: its
    ``ray/ray_current_cluster`` names a cluster that is gone. Pass it as ``RAY_TMPDIR``.

    A plain ``ray.init(num_cpus=...)`` there fails with "When connecting to an existing
    cluster, num_cpus and num_gpus must not be provided"; code that starts its own Ray must
    pass ``address="local"``. The folder is short (Ray's socket paths, below it, may hold
    about 100 characters) and removed after the last test.

    Yields:
        The folder, whose ``ray`` subfolder is also where the Rays started with it keep their
        session files.
    """
    folder = Path(tempfile.mkdtemp(prefix="rs_stale_", dir="/tmp"))
    (folder / "ray").mkdir()
    (folder / "ray" / STALE_ADDRESS_FILE).write_text(dead_address())
    try:
        yield folder
    finally:
        shutil.rmtree(folder, ignore_errors=True)
