"""Checkers for notebook 00 (setup and check): reading a pinned version, a one-core Ray."""

from __future__ import annotations

import numbers
from importlib import metadata
from typing import Any

from course_utils.checkers.base import ExerciseError, checked, describe, require
from course_utils.doctor import pinned_requirements


def check_pinned_version(answer: Any, *, exercise: str, package: str = "gymnasium") -> str:
    """Checks the installed version of ``package`` that the learner read, e.g. ``"1.2.2"``.

    The answer must be the version string exactly as ``importlib.metadata.version`` gives
    it, and it must equal the course's pin in ``pyproject.toml``.

    Args:
        answer: The version the learner read, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 0.1"``.
        package: The pinned package whose version is asked.

    Returns:
        The answer if right, otherwise the installed version.

    Raises:
        ValueError: If the course does not pin ``package``.
    """
    pins = pinned_requirements()
    if package not in pins:
        raise ValueError(f"{package!r} is not pinned by the course; pinned: {sorted(pins)}.")
    pinned = pins[package]

    def check(value: Any) -> str:
        if isinstance(value, tuple | list):
            raise ExerciseError(
                f"You gave a {type(value).__name__} ({describe(value)}); the exercise wants the "
                "version as one string such as '1.0.0'. Hint: importlib.metadata.version(name) "
                "returns exactly that."
            )
        if hasattr(value, "__version__") and not isinstance(value, str):
            raise ExerciseError(
                f"You gave the module {getattr(value, '__name__', value)!r}, not its version. "
                "Hint: use its __version__ attribute, or importlib.metadata.version(name)."
            )
        require(
            isinstance(value, str),
            f"The version should be a string such as '1.0.0', got {describe(value)}. "
            f"Hint: importlib.metadata.version({package!r}).",
        )
        text = value.strip()
        require(
            package.lower() not in text.lower(),
            f"{value!r} contains the package name; give the version only, e.g. '1.0.0'.",
        )
        others = [name for name, version in pins.items() if version == text and name != package]
        require(
            text == pinned or not others,
            f"{value!r} is the pinned version of {others[0] if others else ''}, not of "
            f"{package}. Hint: pass {package!r} to importlib.metadata.version.",
        )
        require(
            text == pinned,
            f"{value!r} is not the version the course pins for {package} ({pinned} in "
            "pyproject.toml). Hint: read it from the installed package with "
            f"importlib.metadata.version({package!r}); if that really gives {value!r}, your "
            "environment drifted: run `make clean lab`.",
        )
        require(value == text, f"{value!r} has spaces around it; strip them.")
        return f"{package} {value} is installed, as pinned."

    return checked(exercise, answer, check, lambda: metadata.version(package))


def check_ray_cpus(answer: Any, *, exercise: str) -> float:
    """Checks the CPU count a learner read from a one-core Ray session, and that Ray stopped.

    The answer is the number of CPUs Ray reported inside ``with ray_session(num_cpus=1) as
    resources:``, i.e. ``resources["CPU"]`` (1.0). Ray must be shut down again afterwards.

    Args:
        answer: The CPU count the learner read, or None.
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 0.2"``.

    Returns:
        The answer if right, otherwise the CPU count of a one-core session run here.
    """
    import ray

    def check(value: Any) -> str:
        if ray.is_initialized():
            raise ExerciseError(
                "Ray is still running in this kernel. Hint: start it with `with "
                "ray_session(num_cpus=1) as resources:` so it shuts down when the block ends "
                "(or call ray.shutdown() now)."
            )
        if isinstance(value, dict):
            raise ExerciseError(
                f"You gave the whole resources dict ({describe(value)}). Hint: the CPU count "
                "is one entry of it: resources['CPU']."
            )
        require(
            isinstance(value, numbers.Real) and not isinstance(value, bool),
            f"The CPU count should be a number, got {describe(value)}. Hint: resources['CPU'].",
        )
        require(
            value != 2,
            "Ray reported 2 CPUs: that is ray_session's default (the course's two-core "
            "laptop). Hint: ask for one core with ray_session(num_cpus=1).",
        )
        require(
            value == 1,
            f"A one-core session reports 1.0 CPU, you have {value!r}. Hint: start it with "
            "ray_session(num_cpus=1) and read resources['CPU'] inside the with block.",
        )
        return "Ray ran with 1 CPU and has shut down again."

    return checked(exercise, answer, check, _reference_ray_cpus)


def _reference_ray_cpus() -> float:
    import ray

    from course_utils.ray_session import ray_session

    if ray.is_initialized():
        print("(Shutting down the Ray that was left running, then starting a one-core one.)")
        ray.shutdown()
    with ray_session(num_cpus=1) as resources:
        return resources["CPU"]
