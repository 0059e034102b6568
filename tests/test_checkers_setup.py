"""Tests of the notebook-00 checkers: a pinned version read right, a one-core Ray."""

from __future__ import annotations

import inspect
from importlib import metadata

import gymnasium
import pytest
import ray

from course_utils.checkers import envs as checkers_envs
from course_utils.checkers import models as checkers_models
from course_utils.checkers import setup as checkers_setup
from course_utils.checkers import spaces as checkers_spaces
from course_utils.checkers import training as checkers_training
from course_utils.checkers.setup import check_pinned_version, check_ray_cpus

GYMNASIUM = metadata.version("gymnasium")


def test_right_version_passes(capsys):
    assert check_pinned_version(GYMNASIUM, exercise="Exercise 0.1") == GYMNASIUM
    assert capsys.readouterr().out == (
        f"Exercise 0.1: correct. gymnasium {GYMNASIUM} is installed, as pinned.\n"
    )


def test_none_falls_back_to_the_installed_version(capsys):
    assert check_pinned_version(None, exercise="Exercise 0.1") == GYMNASIUM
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
    assert check_pinned_version(answer, exercise="Exercise 0.1") == GYMNASIUM
    out = capsys.readouterr().out
    assert out.startswith("Exercise 0.1: not quite.")
    assert message in out


def test_other_packages_and_exercise_names(capsys):
    ray_version = metadata.version("ray")
    assert check_pinned_version(ray_version, package="ray", exercise="Exercise 9.9") == ray_version
    assert capsys.readouterr().out.startswith("Exercise 9.9: correct. ray ")
    with pytest.raises(ValueError, match="not pinned"):
        check_pinned_version("1.0", package="requests", exercise="Exercise 0.1")


CHECKERS = [
    getattr(module, name)
    for module in (
        checkers_setup,
        checkers_spaces,
        checkers_envs,
        checkers_models,
        checkers_training,
    )
    for name in dir(module)
    if name.startswith("check_")
]


def test_there_is_a_checker_per_exercise():
    assert len(CHECKERS) == 14


@pytest.mark.parametrize("checker", CHECKERS, ids=lambda checker: checker.__name__)
def test_every_checker_takes_the_answer_then_a_required_keyword_exercise(checker):
    parameters = list(inspect.signature(checker).parameters.values())
    assert parameters[0].name == "answer"
    assert parameters[0].kind is inspect.Parameter.POSITIONAL_OR_KEYWORD
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in parameters[1:])
    exercise = inspect.signature(checker).parameters["exercise"]
    assert exercise.default is inspect.Parameter.empty


def test_one_cpu_passes_and_two_is_the_default_mistake(capsys):
    assert check_ray_cpus(1.0, exercise="Exercise 0.2") == 1.0
    assert "correct. Ray ran with 1 CPU" in capsys.readouterr().out
    assert check_ray_cpus(1, exercise="Exercise 0.2") == 1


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
    monkeypatch.setattr(checkers_setup, "_reference_ray_cpus", lambda: "reference")
    assert check_ray_cpus(answer, exercise="Exercise 0.2") == "reference"
    out = capsys.readouterr().out
    assert out.startswith("Exercise 0.2: not quite.") and message in out
    assert not ray.is_initialized()


def test_ray_left_running_is_caught_and_shut_down(capsys):
    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    try:
        assert check_ray_cpus(1.0, exercise="Exercise 0.2") == 1.0
    finally:
        ray.shutdown()
    out = capsys.readouterr().out
    assert "Ray is still running in this kernel" in out
    assert "Shutting down the Ray that was left running" in out
    assert not ray.is_initialized()


def test_none_falls_back_to_a_real_one_core_session(capsys):
    assert check_ray_cpus(None, exercise="Exercise 0.2") == 1.0
    assert "Exercise 0.2: not done yet" in capsys.readouterr().out
