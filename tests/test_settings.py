"""The shared settings: RunSettings' checks and target, fast mode, the generic command line and
docs helpers for any settings class, the config table, and the modules' import structure."""

from __future__ import annotations

import argparse
import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest

from course_utils.envs import ENV_ID, REWARD_THRESHOLD
from course_utils.settings import (
    FAST_BUDGET,
    ConfigEntry,
    RunSettings,
    add_settings_arguments,
    apply_config,
    make_settings,
    setting_docs,
    setting_values,
    settings_from_args,
    settings_table,
)


@dataclasses.dataclass
class ToySettings(RunSettings):
    """A settings class of an algorithm the course does not have."""

    width: int = 8
    """Units per layer."""
    lr: float = 1e-3
    """Step size."""
    hiddens: tuple[int, ...] = (4,)
    """Hidden widths."""
    eval_episodes: int = 5
    """Fewer greedy episodes than the course's."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.width < 1:
            raise ValueError(f"ToySettings.width must be > 0, got {self.width!r}.")


TOY_FAST = {"width": 2}


@pytest.mark.parametrize(
    ("field", "value", "pattern"),
    [
        ("max_env_steps", 0, r"RunSettings\.max_env_steps must be > 0, got 0"),
        ("eval_every_env_steps", -5, "eval_every_env_steps must be > 0"),
        ("eval_episodes", 0, "eval_episodes must be > 0"),
        ("checkpoint_every_iterations", 0, "checkpoint_every_iterations must be > 0"),
        ("torch_threads", 0, "torch_threads must be > 0"),
        ("seed", -1, "seed must be >= 0"),
        ("target_return", math.nan, "target_return must be a finite return or None"),
    ],
)
def test_run_settings_name_the_wrong_field(field, value, pattern):
    with pytest.raises(ValueError, match=pattern):
        RunSettings(**{field: value})


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("width", True, "ToySettings.width must be a whole number (an int), got True (type bool)"),
        ("width", np.int64(3), "got np.int64(3) (type int64). Fix: give width=3 as an int."),
        ("width", "8", "Fix: give width=8 without quotes."),
        (
            "lr",
            None,
            "ToySettings.lr must be a number, got None (type NoneType). Fix: give "
            "lr=0.001 (the course's default) or another valid value.",
        ),
        ("target_return", "400", "target_return must be a number or None, got '400'"),
        ("env_id", 7, "ToySettings.env_id must be a string, got 7 (type int)"),
        ("hiddens", (4, 2.0), "ToySettings.hiddens must be a tuple of layer widths"),
        ("hiddens", "(4, 4)", "Fix: give hiddens=(4, 4) without quotes."),
    ],
)
def test_any_settings_class_checks_the_type_of_each_field(field, value, message):
    """The annotation is the rule, for the shared fields and a subclass's own alike: a bool is
    not an int, NumPy's int64 is not an int (json.dumps refuses it), a string is not its value."""
    with pytest.raises(TypeError) as error:
        ToySettings(**{field: value})
    assert message in str(error.value)


def test_numbers_that_are_not_the_annotated_type_but_stand_for_it_are_taken():
    """An int where a float is expected, NumPy's float64 (a float) and a list of widths."""
    settings = ToySettings(lr=1, target_return=np.float64(30.0), hiddens=[2, 2])
    assert (settings.lr, settings.target_return, settings.hiddens) == (1, 30.0, (2, 2))


def test_a_field_of_a_type_the_course_does_not_use_is_not_checked():
    @dataclasses.dataclass
    class Scheduled(RunSettings):
        schedule: dict[str, float] = dataclasses.field(default_factory=dict)
        """A learner's own field."""

    assert Scheduled(schedule={"lr": 0.1}).schedule == {"lr": 0.1}


def test_a_subclass_checks_the_shared_fields_under_its_own_name():
    with pytest.raises(ValueError, match=r"ToySettings\.max_env_steps must be > 0"):
        ToySettings(max_env_steps=0)
    with pytest.raises(ValueError, match=r"ToySettings\.width must be > 0"):
        ToySettings(width=0)


def test_the_target_is_the_envs_reward_threshold_unless_set():
    assert RunSettings().target() == REWARD_THRESHOLD
    assert RunSettings(target_return=20.0).target() == 20.0


def test_an_env_without_a_reward_threshold_needs_a_target_return():
    """Pendulum-v1's spec has no reward_threshold: the error names the env."""
    with pytest.raises(ValueError, match="Pendulum-v1"):
        RunSettings(env_id="Pendulum-v1").target()
    assert RunSettings(env_id="Pendulum-v1", target_return=-200.0).target() == -200.0


def test_make_settings_applies_the_fast_budget_and_the_overrides(monkeypatch):
    monkeypatch.setenv("COURSE_FAST", "1")
    fast = make_settings(ToySettings, TOY_FAST, lr=0.5)
    assert fast.width == 2 and fast.lr == 0.5
    assert {name: getattr(fast, name) for name in FAST_BUDGET} == FAST_BUDGET
    assert make_settings(ToySettings, TOY_FAST, width=9, max_env_steps=7).width == 9
    monkeypatch.setenv("COURSE_FAST", "0")
    assert make_settings(ToySettings, TOY_FAST) == ToySettings()
    with pytest.raises(TypeError, match=r"Unknown ToySettings field.*'widht'.*'width'"):
        make_settings(ToySettings, TOY_FAST, widht=3)


def test_setting_docs_read_the_class_and_its_bases():
    """Inherited fields have their base's docstring; a field declared again, its own."""
    docs = setting_docs(ToySettings)
    assert set(docs) == {field.name for field in dataclasses.fields(ToySettings)}
    assert docs["width"] == "Units per layer."
    assert docs["max_env_steps"] == setting_docs(RunSettings)["max_env_steps"]
    assert docs["eval_episodes"] == "Fewer greedy episodes than the course's."
    table = settings_table(ToySettings(width=3))
    assert list(table.index) == [field.name for field in dataclasses.fields(ToySettings)]
    assert table.loc["width", "value"] == 3 and table.loc["width", "why"] == "Units per layer."


def test_any_settings_class_gets_options_that_round_trip(monkeypatch):
    """Every field, inherited or not, is an option; given values and the defaults make the
    settings; help shows the fast-mode value; a broken rule is a usage error."""
    monkeypatch.setenv("COURSE_FAST", "0")
    parser = argparse.ArgumentParser(prog="toy")
    add_settings_arguments(parser, ToySettings, exclude=("seed",), fast_overrides=TOY_FAST)
    args = parser.parse_args(["--width", "3", "--hiddens", "2", "2", "--max-env-steps", "900"])
    settings = settings_from_args(ToySettings, args, parser, TOY_FAST)
    assert settings == ToySettings(width=3, hiddens=(2, 2), max_env_steps=900)
    assert settings_from_args(ToySettings, parser.parse_args([]), parser) == ToySettings()
    assert settings_from_args(
        ToySettings, parser.parse_args(["--target-return", "30"]), parser
    ) == ToySettings(target_return=30.0)
    help_text = " ".join(parser.format_help().split())
    assert "--seed" not in help_text
    assert "Units per layer. (default: 8; COURSE_FAST=1: 2)" in help_text
    assert "(default: 60000; COURSE_FAST=1: 1500)" in help_text
    with pytest.raises(SystemExit):
        settings_from_args(ToySettings, parser.parse_args(["--width", "0"]), parser)


def test_a_field_without_a_command_line_form_is_named():
    @dataclasses.dataclass
    class Odd(RunSettings):
        schedule: dict[str, float] = dataclasses.field(default_factory=dict)
        """Not an option."""

    with pytest.raises(TypeError, match=r"Odd\.schedule is annotated"):
        add_settings_arguments(argparse.ArgumentParser(), Odd)


def test_setting_values_keep_the_fields_of_the_class():
    values = {"width": 3, "hiddens": [1, 2], "max_env_steps": 10, "out": "runs"}
    assert setting_values(ToySettings, values) == {
        "width": 3,
        "hiddens": (1, 2),
        "max_env_steps": 10,
    }


class RecordingConfig:
    """Records each config method call, and keeps the values as RLlib's configs do."""

    def __init__(self) -> None:
        self.calls: list[tuple[str, dict]] = []

    def __getattr__(self, method: str):
        def call(**keywords):
            self.calls.append((method, keywords))
            for name, value in keywords.items():
                setattr(self, name, value)
            return self

        return call


TOY_CONFIG = (
    ConfigEntry("env_id", "environment", "env"),
    ConfigEntry("lr", "training", "lr"),
    ConfigEntry("seed", "debugging", "seed"),
    ConfigEntry("width, hiddens", "training", "layers", value=lambda s: [s.width, *s.hiddens]),
)


def test_apply_config_calls_each_method_once_in_table_order():
    settings = ToySettings(lr=0.25, seed=4, width=6)
    config = apply_config(RecordingConfig(), TOY_CONFIG, settings)
    assert config.calls == [
        ("environment", {"env": ENV_ID}),
        ("training", {"lr": 0.25, "layers": [6, 4]}),
        ("debugging", {"seed": 4}),
    ]
    for entry in TOY_CONFIG:
        assert entry.read(config) == entry.value_for(settings)
    assert TOY_CONFIG[-1].settings == ("width", "hiddens")
    assert TOY_CONFIG[1].settings == ("lr",)


def loaded_after_each(*modules: str) -> list[set[str]]:
    """The modules loaded after importing each of ``modules`` in turn, in a fresh interpreter."""
    code = "import importlib, sys\n" + "".join(
        f"importlib.import_module({module!r}); print(' '.join(sorted(sys.modules)))\n"
        for module in modules
    )
    completed = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    )
    return [set(line.split()) for line in completed.stdout.splitlines()]


def test_no_import_goes_back_up_the_layers():
    """settings imports neither Ray nor torch nor any algorithm; the loop imports no
    algorithm's module; PPO does not import DQN's module, nor DQN PPO's."""
    settings, run, ppo = loaded_after_each(
        "course_utils.settings", "course_utils.run", "course_utils.ppo"
    )
    assert not {"ray", "torch", "course_utils.run"} & settings
    assert not {"course_utils.training", "course_utils.ppo", "course_utils.dqn"} & run
    assert "course_utils.training" not in ppo
    (training,) = loaded_after_each("course_utils.training")
    assert "course_utils.ppo" not in training
