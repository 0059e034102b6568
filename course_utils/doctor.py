"""Checks that a learner's machine can run the course, one line per check.

``python -m course_utils doctor`` (or ``make doctor``) prints the table and exits non-zero if
any check fails; notebook 00 shows the same table. An instructor runs it on every laptop
before a workshop.
"""

from __future__ import annotations

import dataclasses
import platform
import sys
import time
from collections.abc import Callable
from importlib import metadata

from packaging.requirements import Requirement

from course_utils.rllib_internals import DISTRIBUTION

REQUIRED_PYTHON = (3, 11)
"""The Python the pins were tested with."""


@dataclasses.dataclass(frozen=True)
class CheckResult:
    """One line of the doctor's table."""

    name: str
    passed: bool
    detail: str
    seconds: float


def pinned_requirements() -> dict[str, str]:
    """The exact pins (``name -> version``) of the course's runtime dependencies.

    Read from the installed distribution's metadata (pyproject.toml's ``dependencies``); the
    ``dev`` extra (pytest, ruff, nbval) is left out: it is not needed to follow the course.
    Raises RuntimeError if the course is not installed.
    """
    try:
        requirements = metadata.requires(DISTRIBUTION) or []
    except metadata.PackageNotFoundError as error:
        raise RuntimeError(
            f"{DISTRIBUTION} is not installed in this Python ({sys.executable}). "
            "Run `make lab` or `pip install -e .` in the course folder."
        ) from error
    pins = {}
    for line in requirements:
        requirement = Requirement(line)
        # An extra's requirements carry the marker `extra == "dev"`; runtime ones none.
        if requirement.marker is not None and not requirement.marker.evaluate({"extra": ""}):
            continue
        specifiers = list(requirement.specifier)
        if len(specifiers) == 1 and specifiers[0].operator == "==":
            pins[requirement.name] = specifiers[0].version
    return pins


def check_python() -> str:
    """Python is 3.11."""
    if sys.version_info[:2] != REQUIRED_PYTHON:
        raise AssertionError(
            f"Python {platform.python_version()}, the course needs 3.11; create the venv with "
            "python3.11 (`make lab PYTHON=python3.11`)."
        )
    return platform.python_version()


def check_versions() -> str:
    """Every pinned package is installed at its pinned version."""
    wrong = []
    pins = pinned_requirements()
    for name, wanted in pins.items():
        try:
            installed = metadata.version(name)
        except metadata.PackageNotFoundError:
            installed = "missing"
        # torch's CPU wheel reports "2.13.0+cpu": the local tag names the build, not the release.
        if installed.split("+")[0] != wanted:
            wrong.append(f"{name} {installed} (want {wanted})")
    if wrong:
        raise AssertionError("; ".join(wrong) + ". Reinstall: `make clean lab`.")
    return f"{len(pins)} pins match (ray {pins.get('ray')}, torch {pins.get('torch')})"


def check_ray() -> str:
    """A one-core local Ray starts and shuts down."""
    import ray

    from course_utils.ray_session import ray_session

    with ray_session(num_cpus=1) as resources:
        cpus = resources.get("CPU")
    if ray.is_initialized():
        raise AssertionError("Ray is still running after the session closed.")
    return f"started with {cpus:g} CPU, shut down"


def check_forward_pass() -> str:
    """The course's dict DQN module builds and computes Q-values for a dict batch."""
    import torch
    from ray.rllib.algorithms.dqn.default_dqn_rl_module import QF_PREDS
    from ray.rllib.core.columns import Columns

    from course_utils.training import DQNSettings, build_module

    module = build_module(DQNSettings())
    batch = {Columns.OBS: {"cart": torch.zeros(4, 2), "pole": torch.zeros(4, 2)}}
    q_values = module.compute_q_values(batch)[QF_PREDS]
    if tuple(q_values.shape) != (4, 2):
        raise AssertionError(f"Q-values have shape {tuple(q_values.shape)}, expected (4, 2).")
    return f"Q-values {tuple(q_values.shape)} from a dict batch"


def check_rendering() -> str:
    """The dict CartPole renders an RGB frame without a screen."""
    import gymnasium as gym

    from course_utils.envs import ENV_ID

    env = gym.make(ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    env.close()
    if frame is None or frame.ndim != 3 or frame.shape[2] != 3:
        raise AssertionError(f"render() gave {None if frame is None else frame.shape}.")
    return f"frame {frame.shape[1]}x{frame.shape[0]} RGB"


CHECKS: dict[str, Callable[[], str]] = {
    "Python": check_python,
    "Pinned versions": check_versions,
    "Ray start/stop": check_ray,
    "Dict model forward": check_forward_pass,
    "Rendering": check_rendering,
}
"""The doctor's checks in the order they run; each returns a detail or raises."""


def run_checks() -> list[CheckResult]:
    """Runs every check; a failing check is recorded, never raised, so all of them run."""
    results = []
    for name, check in CHECKS.items():
        start = time.perf_counter()
        try:
            detail, passed = check(), True
        except Exception as error:  # A doctor reports every failure and keeps going.
            detail, passed = f"{type(error).__name__}: {error}", False
        results.append(CheckResult(name, passed, detail, time.perf_counter() - start))
    return results


def format_table(results: list[CheckResult]) -> str:
    """The results as a fixed-width table with a final verdict line."""
    width = max(len(result.name) for result in results)
    lines = [f"{'check':<{width}}  result  {'time':>6}  detail"]
    for result in results:
        verdict = "PASS" if result.passed else "FAIL"
        lines.append(
            f"{result.name:<{width}}  {verdict:<6}  {result.seconds:5.1f}s  {result.detail}"
        )
    failed = [result.name for result in results if not result.passed]
    lines.append(
        f"{len(results) - len(failed)}/{len(results)} checks passed"
        + (f"; failed: {', '.join(failed)}" if failed else ": this machine is ready.")
    )
    return "\n".join(lines)
