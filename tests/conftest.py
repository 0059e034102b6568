"""Fixtures shared by the test files (pytest finds them here by name)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from course_utils.ray_session import ray_session


@pytest.fixture(scope="module")
def ray_for_module() -> Iterator[dict]:
    """One small local Ray for a test file's training runs, shut down after its last test.

    Module-scoped, not session-scoped: other test files check that no Ray is running.

    Yields:
        The session's cluster resources, as :func:`ray_session` yields them.
    """
    with ray_session() as resources:
        yield resources
