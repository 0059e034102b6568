"""What every training run shares: its settings, fast mode, their options, the config table.

Algorithm-agnostic: :mod:`course_utils.training` (DQN, notebook 04) and :mod:`course_utils.ppo`
(PPO, notebook 08) subclass :class:`RunSettings`, :mod:`course_utils.run`'s loop reads it,
notebook 04 shows :func:`settings_table`, and the command line (``python -m course_utils
train|tune``) and ``benchmarks/time_to_solve.py`` turn every field into an option
(:func:`add_settings_arguments`). :class:`ConfigEntry` rows map settings to RLlib's
``AlgorithmConfig`` methods; the config builders, the sweep and the checkers read them.
It imports neither Ray nor torch.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import itertools
import math
import numbers
import os
import textwrap
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from typing import Any, TypeVar, get_type_hints

import pandas as pd

from course_utils.envs import ENV_ID, reward_threshold

EVAL_SEED_OFFSET = 10_000
"""Greedy evaluation episode ``i`` resets with ``seed + EVAL_SEED_OFFSET + i``: other starts
than the training episodes' (RLlib seeds its envs from ``seed`` plus a few), the same ones at
every evaluation of a run."""

FAST_ENV_VAR = "COURSE_FAST"
"""Set to ``1`` (``make test`` and CI do) to shrink every training budget to seconds."""


def fast_mode() -> bool:
    """Whether ``COURSE_FAST=1`` asks for tiny budgets (tests, CI), not the learner's full run."""
    return os.environ.get(FAST_ENV_VAR, "0").strip().lower() in {"1", "true", "yes"}


# --- The settings every run has ----------------------------------------------------------


def _default(settings: Any, name: str) -> Any:
    """The class default of the field ``name`` of ``settings``, to show as a valid value."""
    (field,) = [field for field in dataclasses.fields(settings) if field.name == name]
    return field.default


def _check_each(
    settings: Any, names: Sequence[str], holds: Callable[[Any], bool], rule: str, fix: str
) -> None:
    """Raises ValueError naming the first of the fields ``names`` whose value breaks ``rule``."""
    for name in names:
        value = getattr(settings, name)
        if not holds(value):
            raise ValueError(
                f"{type(settings).__name__}.{name} must be {rule}, got {value!r}. Fix: give "
                f"{fix}, e.g. the course's {name}={_default(settings, name)!r}."
            )


def check_positive(settings: Any, names: Sequence[str]) -> None:
    """Raises ValueError naming the first of the fields ``names`` that is not > 0."""
    _check_each(settings, names, lambda value: value > 0, "> 0", "a value above 0")


def check_non_negative(settings: Any, names: Sequence[str]) -> None:
    """Raises ValueError naming the first of the fields ``names`` that is below 0."""
    _check_each(settings, names, lambda value: value >= 0, ">= 0", "0 or more")


def check_fraction(settings: Any, names: Sequence[str]) -> None:
    """Raises ValueError naming the first of the fields ``names`` outside (0, 1]."""
    _check_each(
        settings,
        names,
        lambda value: 0 < value <= 1,
        "in (0, 1]",
        "a value above 0 and at most 1",
    )


def check_branch_widths(settings: Any) -> None:
    """Raises ValueError if the dict encoder's ``branch_hiddens`` is empty.

    The last width is each key's branch output; the encoder would fall back to its default
    widths without a word (:func:`course_utils.models.dict_encoder_config`).
    """
    if not settings.branch_hiddens:
        raise ValueError(
            f"{type(settings).__name__}.branch_hiddens must hold at least one width (the last "
            f"is each observation key's branch output), got (). Fix: give e.g. the course's "
            f"branch_hiddens={_default(settings, 'branch_hiddens')!r}."
        )


WIDTHS = tuple[int, ...]
"""The annotation of a settings field that holds layer widths (``trunk_hiddens``)."""


def _is_int(value: Any) -> bool:
    """Whether ``value`` is an int; a bool is not (``True`` would train with 1)."""
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    """Whether ``value`` is an int or a float (NumPy's float64 is a float); a bool is not."""
    return isinstance(value, int | float) and not isinstance(value, bool)


def _parse_bool(text: str) -> bool:
    """``"False"``, ``"no"``, ``"0"`` as False; ``"True"``, ``"yes"``, ``"1"`` as True."""
    words = {"true": True, "yes": True, "1": True, "false": False, "no": False, "0": False}
    if text.strip().lower() not in words:
        raise ValueError(f"not a bool: {text!r}")
    return words[text.strip().lower()]


def _are_widths(value: Any) -> bool:
    """Whether ``value`` is a tuple of whole numbers (their range: :func:`check_widths`)."""
    return isinstance(value, tuple) and all(_is_int(width) for width in value)


@dataclasses.dataclass(frozen=True)
class TypeRule:
    """What a settings field of one annotation holds (see :func:`check_types`)."""

    expected: str
    """The values allowed, as the error message says it."""
    holds: Callable[[Any], bool]
    """Whether a value is allowed."""
    parse: Callable[[str], Any]
    """How a string of such a value reads (``"0.001"`` as a float), to suggest it unquoted."""


TYPE_RULES: dict[Any, TypeRule] = {
    bool: TypeRule("True or False (a bool)", lambda value: isinstance(value, bool), _parse_bool),
    int: TypeRule("a whole number (an int)", _is_int, int),
    float: TypeRule("a number", _is_number, float),
    float | None: TypeRule(
        "a number or None", lambda value: value is None or _is_number(value), float
    ),
    str: TypeRule("a string", lambda value: isinstance(value, str), str),
    WIDTHS: TypeRule("a tuple of layer widths (whole numbers)", _are_widths, ast.literal_eval),
}
"""The check of each annotation the course's settings use; a field of another type (a
learner's own) is not checked."""


def _suggestion(rule: TypeRule, value: Any, default: Any) -> tuple[Any, str]:
    """A valid value to offer instead of ``value``, and how to say it: the string's own value
    without quotes if it reads as one (``"0.001"``: 0.001), a whole float as an int (``3.0``:
    3), else the course's default."""
    if isinstance(value, str):
        try:
            parsed = rule.parse(value)
        except (ValueError, SyntaxError):
            parsed = None
        if parsed is not None and rule.holds(parsed):
            return parsed, "without quotes"
    # NumPy's integers (np.int64) are numbers.Integral but not int: json.dumps refuses them.
    whole = isinstance(value, numbers.Real) and not isinstance(value, bool)
    if rule is TYPE_RULES[int] and whole and float(value).is_integer():
        return int(value), "as an int"
    return default, "(the course's default) or another valid value"


def _annotated_fields(settings: Any) -> Iterator[tuple[dataclasses.Field, Any]]:
    """Each field of the settings dataclass ``settings`` with its resolved annotation
    (``from __future__ import annotations`` leaves only strings in ``field.type``)."""
    annotations = get_type_hints(type(settings))
    for field in dataclasses.fields(settings):
        yield field, annotations[field.name]


def check_types(settings: Any) -> None:
    """Raises TypeError naming the first field whose value is not of its annotated type.

    Python does not check a dataclass's annotations: ``lr="0.001"`` would reach RLlib (a bare
    TypeError far from the cause), ``flatten="no"`` would count as True, ``seed=1.5`` would be
    passed on as a seed. A bool is not an int here, an int is a float, and a list of widths is
    taken as the tuple it stands for (``trunk_hiddens=[128, 128]``). The message names the
    field, the value and a valid value.
    """
    cls = type(settings)
    for field, annotation in _annotated_fields(settings):
        rule = TYPE_RULES.get(annotation)
        if rule is None:
            continue
        value = getattr(settings, field.name)
        if rule is TYPE_RULES[WIDTHS] and isinstance(value, list):
            value = tuple(value)
            setattr(settings, field.name, value)
        if rule.holds(value):
            continue
        suggestion, how = _suggestion(rule, value, field.default)
        raise TypeError(
            f"{cls.__name__}.{field.name} must be {rule.expected}, got {value!r} (type "
            f"{type(value).__name__}). Fix: give {field.name}={suggestion!r} {how}."
        )


def check_widths(settings: Any) -> None:
    """Raises ValueError naming the first layer-widths field with a width below 1."""
    for field, annotation in _annotated_fields(settings):
        value = getattr(settings, field.name)
        if annotation == WIDTHS and not all(width >= 1 for width in value):
            raise ValueError(
                f"{type(settings).__name__}.{field.name} must hold layer widths of at least 1 "
                f"unit each, got {value!r}. Fix: give positive widths, e.g. the course's "
                f"{field.name}={field.default!r} (an empty tuple: no such layers)."
            )


def check_finite(settings: Any) -> None:
    """Raises ValueError naming the first number field that is infinite or NaN."""
    for field, annotation in _annotated_fields(settings):
        value = getattr(settings, field.name)
        is_number = annotation in (float, float | None) and value is not None
        if is_number and not math.isfinite(value):
            raise ValueError(
                f"{type(settings).__name__}.{field.name} must be a finite number, got "
                f"{value!r}. Fix: give a number, e.g. the course's {field.name}={field.default!r}."
            )


@dataclasses.dataclass
class RunSettings:
    """What the course's training loop reads: env, seed, budget, evaluation, checkpoints.

    :class:`~course_utils.training.DQNSettings` and :class:`~course_utils.ppo.PPOSettings`
    subclass it and add their algorithm's own fields, so :func:`course_utils.run.train_loop`
    runs either algorithm with these fields alone. Subclasses that check their own fields
    call ``super().__post_init__()``.
    """

    # --- Environment and seed --------------------------------------------------------------
    env_id: str = ENV_ID
    """The Gymnasium id trained on and evaluated on: the dict CartPole, notebook 07's
    ``CartPoleWithCamera-v1``, or a learner's own dict env registered with Gymnasium."""
    seed: int = 0
    """Seed for the env runners, the networks and the evaluation episodes."""
    torch_threads: int = 1
    """PyTorch threads: for nets this small, thread hand-off costs more than it saves."""

    # --- Budget, evaluation, checkpoints ---------------------------------------------------
    max_env_steps: int = 60_000
    """Stop after this many env steps even if the target is not reached."""
    eval_every_env_steps: int = 1_000
    """Greedy evaluation each time training passes another multiple of this many env steps
    (and after the last iteration); its time counts toward the run's wall time. Every
    1,000 steps: a solved policy is noticed soon after it appears (PPO's 2,000-step
    iterations are evaluated after each one)."""
    eval_episodes: int = 20
    """Greedy episodes per evaluation; their mean return is the success measure."""
    target_return: float | None = None
    """The greedy mean return that counts as solved. None: the env's own bar, its Gymnasium
    spec's ``reward_threshold`` (the dict CartPole's is CartPole-v1's, 475)."""
    confirm_episodes: int = 100
    """Greedy episodes of the confirmation: when an evaluation reaches the target, a run is
    solved only if the same network also reaches it over this many fresh episodes, else
    training goes on. The evaluation that first crosses the target is the best of many tries
    on one fixed set of starts, so it overstates the agent; Gymnasium defines solving
    CartPole-v1 as a mean of at least 475 over 100 consecutive episodes."""
    confirm_seed_offset: int = 20_000
    """Confirmation episode ``i`` resets with ``seed + confirm_seed_offset + i``: starts that
    no training episode and no evaluation (``seed + 10,000 + i``) of the run uses."""
    checkpoint_every_iterations: int = 10
    """Save a checkpoint this often (and always at the end or on Ctrl-C), with ``out_dir``."""

    def __post_init__(self) -> None:
        """Checks the settings' types, then their ranges, and says which one is wrong and why."""
        check_types(self)
        check_positive(
            self,
            [
                "torch_threads",
                "max_env_steps",
                "eval_every_env_steps",
                "eval_episodes",
                "confirm_episodes",
                "checkpoint_every_iterations",
            ],
        )
        check_non_negative(self, ["seed"])
        if self.confirm_seed_offset < EVAL_SEED_OFFSET + self.eval_episodes:
            raise ValueError(
                f"{type(self).__name__}.confirm_seed_offset must be at least "
                f"{EVAL_SEED_OFFSET + self.eval_episodes:,} (the evaluation's seeds end at "
                f"seed + {EVAL_SEED_OFFSET:,} + eval_episodes), got {self.confirm_seed_offset!r}: "
                "the confirmation must play starts the evaluation did not. Fix: give "
                f"{_default(self, 'confirm_seed_offset')!r}, the course's."
            )
        if self.target_return is not None and not math.isfinite(self.target_return):
            raise ValueError(
                f"{type(self).__name__}.target_return must be a finite return or None (the "
                f"env's reward_threshold), got {self.target_return!r}. Fix: give a number, "
                "or None for the env's reward_threshold."
            )
        check_finite(self)
        check_widths(self)

    def target(self) -> float:
        """The greedy mean return that counts as solved: ``target_return``, else the env's
        ``reward_threshold``."""
        if self.target_return is not None:
            return self.target_return
        return reward_threshold(self.env_id)


FAST_BUDGET = {
    "max_env_steps": 1_500,
    "eval_every_env_steps": 500,
    "eval_episodes": 3,
    "confirm_episodes": 10,
    "checkpoint_every_iterations": 2,
}
"""What ``COURSE_FAST=1`` changes for every algorithm: budgets only, never the algorithm or
the model. Each algorithm adds its own few (``training.FAST_DQN``, ``ppo.FAST_PPO``)."""

Settings = TypeVar("Settings", bound=RunSettings)


def field_names(cls: type) -> list[str]:
    """The fields of a settings class, its bases' first, in order."""
    return [field.name for field in dataclasses.fields(cls)]


def make_settings(
    cls: type[Settings], fast_overrides: Mapping[str, Any] | None = None, **overrides: Any
) -> Settings:
    """Settings of class ``cls``, with the fast budget when ``COURSE_FAST=1``.

    ``fast_overrides`` is what fast mode changes for this algorithm besides
    :data:`FAST_BUDGET`; ``overrides`` (e.g. ``seed=1``) win over both. Raises TypeError,
    listing the fields, if an override is not a field of ``cls``.
    """
    fields = field_names(cls)
    unknown = sorted(set(overrides) - set(fields))
    if unknown:
        raise TypeError(
            f"Unknown {cls.__name__} field(s) {unknown}. Known fields: {sorted(fields)}."
        )
    budget: dict[str, Any] = {}
    if fast_mode():
        budget = {**FAST_BUDGET, **(fast_overrides or {})}
    return cls(**{**budget, **overrides})


# --- Settings in notebooks and on the command line ---------------------------------------


def setting_docs(cls: type) -> dict[str, str]:
    """The docstring of each field of the settings class ``cls``, inherited fields included.

    Python keeps no runtime record of the string under a dataclass field, so this parses the
    source of ``cls`` and of its bases (the same text a reader sees), which keeps the
    explanations in one place. A field a subclass declares again takes the subclass's text.
    """
    docs: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        body = tree.body[0].body
        for node, following in itertools.pairwise(body):
            if (
                isinstance(node, ast.AnnAssign)
                and isinstance(following, ast.Expr)
                and isinstance(following.value, ast.Constant)
            ):
                docs[node.target.id] = " ".join(following.value.value.split())
    return docs


def settings_table(settings: RunSettings) -> pd.DataFrame:
    """Each setting's value next to the reason for it, one row per field (for notebooks)."""
    docs = setting_docs(type(settings))
    return pd.DataFrame(
        [
            {"setting": name, "value": getattr(settings, name), "why": docs[name]}
            for name in field_names(type(settings))
        ]
    ).set_index("setting")


def _option_kwargs(cls: type, name: str, annotation: Any) -> dict[str, Any]:
    """The ``add_argument`` keywords for a field of this annotation; TypeError if it has none."""
    if annotation is bool:
        return {"action": argparse.BooleanOptionalAction}
    if annotation is int:
        return {"type": int, "metavar": "N"}
    # A None default (the target return) is what not giving the option means.
    if annotation is float or annotation == float | None:
        return {"type": float, "metavar": "X"}
    if annotation is str:
        return {"type": str, "metavar": "NAME"}
    if annotation == tuple[int, ...]:
        return {"type": int, "nargs": "*", "metavar": "WIDTH"}
    raise TypeError(
        f"{cls.__name__}.{name} is annotated {annotation}, which has no command-line option. "
        "Use bool, int, float, str or tuple[int, ...], or add that type to "
        "settings._option_kwargs."
    )


def _shown(value: Any) -> str:
    """A default as one would type it on the command line (a tuple: its numbers, or none)."""
    if isinstance(value, tuple):
        return " ".join(map(str, value)) or "none"
    return str(value)


def add_settings_arguments(
    parser: argparse.ArgumentParser,
    cls: type,
    *,
    exclude: Collection[str] = (),
    fast_overrides: Mapping[str, Any] | None = None,
) -> None:
    """Adds one ``--field-name`` option per field of the settings class ``cls``, its docstring
    as help, in a group of their own.

    Options follow the field's annotation: ``int`` and ``float`` take one number, ``bool``
    is a ``--flag`` / ``--no-flag`` pair, ``tuple[int, ...]`` takes any number of widths
    (none: an empty tuple). Each help ends with the default, and the fast-mode value
    (``fast_overrides`` on top of :data:`FAST_BUDGET`) where ``COURSE_FAST=1`` changes it.
    ``exclude`` names fields the caller sets itself (e.g. the benchmark's seed); ValueError
    if one is not a field. An option not given keeps :func:`make_settings`' value.

    Example:
        >>> parser = argparse.ArgumentParser()
        >>> add_settings_arguments(parser, RunSettings)
        >>> args = parser.parse_args(["--seed", "3", "--target-return", "200"])
        >>> settings = settings_from_args(RunSettings, args, parser)
        >>> settings.seed, settings.target_return
        (3, 200.0)
    """
    fields = dataclasses.fields(cls)
    unknown = sorted(set(exclude) - {field.name for field in fields})
    if unknown:
        raise ValueError(
            f"exclude names {unknown}, which are not {cls.__name__} fields; "
            f"the fields are {[field.name for field in fields]}."
        )
    docs = setting_docs(cls)
    annotations = get_type_hints(cls)
    fast_values = {**FAST_BUDGET, **(fast_overrides or {})}
    group = parser.add_argument_group(
        f"{cls.__name__.removesuffix('Settings')} settings",
        f"Every field of {cls.__name__}; those not given keep the course default "
        f"({FAST_ENV_VAR}=1: the fast-mode budget).",
    )
    for field in fields:
        if field.name in exclude:
            continue
        fast = ""
        if field.name in fast_values:
            fast = f"; {FAST_ENV_VAR}=1: {fast_values[field.name]}"
        group.add_argument(
            "--" + field.name.replace("_", "-"),
            dest=field.name,
            # Absent from the namespace unless given, so make_settings decides the rest.
            default=argparse.SUPPRESS,
            # argparse formats help with %-interpolation, so a literal % must be doubled.
            help=f"{docs[field.name]} (default: {_shown(field.default)}{fast})".replace("%", "%%"),
            **_option_kwargs(cls, field.name, annotations[field.name]),
        )


def setting_values(cls: type, values: Mapping[str, Any]) -> dict[str, Any]:
    """The fields of the settings class ``cls`` among ``values``, lists (argparse, JSON) as
    tuples."""
    fields = set(field_names(cls))
    return {
        name: tuple(value) if isinstance(value, list) else value
        for name, value in values.items()
        if name in fields
    }


def settings_from_args(
    cls: type[Settings],
    args: argparse.Namespace,
    parser: argparse.ArgumentParser,
    fast_overrides: Mapping[str, Any] | None = None,
) -> Settings:
    """The settings a command line asks for: :func:`make_settings` with the options given.

    Options in ``args`` that are not fields of ``cls`` are ignored. Values that break a rule
    of ``cls`` (``--lr 0``, an ``--epsilon-end`` above ``--epsilon-start``) exit through
    ``parser.error`` (status 2, with the usage line).
    """
    try:
        return make_settings(cls, fast_overrides, **setting_values(cls, vars(args)))
    except ValueError as error:
        parser.error(str(error))


# --- From settings to an RLlib config: the table -----------------------------------------


@dataclasses.dataclass(frozen=True)
class ConfigEntry:
    """One row of an algorithm's config table: a setting and where RLlib's config takes it.

    The row ``ConfigEntry("lr", "training", "lr")`` means ``config.training(lr=settings.lr)``;
    :func:`apply_config` makes those calls, and the checkers and the sweep read the same rows.
    A derived value has a ``value`` function of the settings and names the fields it reads,
    joined by ", " (``"epsilon_start, epsilon_decay_steps, epsilon_end"``); without one the
    argument is the field ``setting`` as it is.
    """

    setting: str
    method: str
    argument: str
    value: Callable[[Any], Any] | None = None

    @property
    def settings(self) -> tuple[str, ...]:
        """The settings fields this row reads."""
        return tuple(self.setting.split(", "))

    def value_for(self, settings: Any) -> Any:
        """The argument's value for ``settings``."""
        if self.value is None:
            return getattr(settings, self.setting)
        return self.value(settings)

    def read(self, config: Any) -> Any:
        """The value as a built ``AlgorithmConfig`` holds it.

        In RLlib 2.61 each method keeps its keyword's value under the same attribute name
        (``environment(env=...)`` in ``config.env``). A value may still differ from
        :meth:`value_for`'s where RLlib completes it (a prioritised ``replay_buffer_config``
        gets RLlib's default ``alpha`` and ``beta``), so compare :meth:`read` with
        :meth:`read`.
        """
        return getattr(config, self.argument)


def apply_config(config: Any, table: Sequence[ConfigEntry], settings: Any) -> Any:
    """Calls each config method of ``table`` once, with its rows' arguments, in table order.

    Returns ``config`` (changed in place), for chaining.

    Example:
        >>> from ray.rllib.algorithms.ppo import PPOConfig
        >>> table = [
        ...     ConfigEntry("env_id", "environment", "env"),
        ...     ConfigEntry("seed", "debugging", "seed"),
        ... ]
        >>> config = apply_config(PPOConfig(), table, RunSettings(seed=3))
        >>> config.env, config.seed
        ('CartPoleWithDict-v1', 3)
    """
    arguments: dict[str, dict[str, Any]] = {}
    for entry in table:
        arguments.setdefault(entry.method, {})[entry.argument] = entry.value_for(settings)
    for method, keywords in arguments.items():
        getattr(config, method)(**keywords)
    return config
