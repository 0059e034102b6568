"""Tests of the notebook-00 checkers: a pinned version read right, a one-core Ray."""

from __future__ import annotations

from importlib import metadata

import gymnasium
import pytest
import ray

from course_utils.checkers import setup
from course_utils.checkers.setup import check_pinned_version, check_ray_cpus

GYMNASIUM = metadata.version("gymnasium")


def test_right_version_passes(capsys):
    assert check_pinned_version(GYMNASIUM) == GYMNASIUM
    assert capsys.readouterr().out == (
        f"Exercise 0.1: correct. gymnasium {GYMNASIUM} is installed, as pinned.\n"
    )


def test_none_falls_back_to_the_installed_version(capsys):
    assert check_pinned_version(None) == GYMNASIUM
    assert "not done yet" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        (gymnasium, "You gave the module 'gymnasium', not its version"),
        ((1, 2, 2), "the exercise wants the version as one string"),
        (1.22, "The version should be a string"),
        (f"gymnasium {GYMNASIUM}", "contains the package name"),
        (metadata.version("ray"), "is the pinned version of ray, not of gymnasium"),
        ("0.29.1", "is not the version the course pins for gymnasium"),
        (f" {GYMNASIUM} ", "has spaces around it"),
    ],
)
def test_wrong_versions_say_what_is_wrong(capsys, answer, message):
    assert check_pinned_version(answer) == GYMNASIUM
    out = capsys.readouterr().out
    assert out.startswith("Exercise 0.1: not quite.")
    assert message in out


def test_other_packages_and_exercise_names():
    assert check_pinned_version(metadata.version("ray"), package="ray") == metadata.version("ray")
    with pytest.raises(ValueError, match="not pinned"):
        check_pinned_version("1.0", package="requests")


def test_one_cpu_passes_and_two_is_the_default_mistake(capsys):
    assert check_ray_cpus(1.0) == 1.0
    assert "correct. Ray ran with 1 CPU" in capsys.readouterr().out
    assert check_ray_cpus(1) == 1


@pytest.mark.parametrize(
    ("answer", "message"),
    [
        ({"CPU": 1.0, "memory": 1e9}, "You gave the whole resources dict"),
        ("1", "The CPU count should be a number"),
        (True, "The CPU count should be a number"),
        (2.0, "that is ray_session's default"),
        (4.0, "A one-core session reports 1.0 CPU, you have 4.0"),
    ],
)
def test_wrong_cpu_counts_say_what_is_wrong(capsys, monkeypatch, answer, message):
    # Starting Ray takes seconds; the real reference runs in the tests below.
    monkeypatch.setattr(setup, "_reference_ray_cpus", lambda: "reference")
    assert check_ray_cpus(answer) == "reference"
    out = capsys.readouterr().out
    assert out.startswith("Exercise 0.2: not quite.") and message in out
    assert not ray.is_initialized()


def test_ray_left_running_is_caught_and_shut_down(capsys):
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        assert check_ray_cpus(1.0) == 1.0
    finally:
        ray.shutdown()
    out = capsys.readouterr().out
    assert "Ray is still running in this kernel" in out
    assert "Shutting down the Ray that was left running" in out
    assert not ray.is_initialized()


def test_none_falls_back_to_a_real_one_core_session(capsys):
    assert check_ray_cpus(None) == 1.0
    assert "Exercise 0.2: not done yet" in capsys.readouterr().out
