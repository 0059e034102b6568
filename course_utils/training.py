"""Training DQN on the dict CartPole: the hyperparameters, the RLlib config, the loop.

Reads top to bottom: :class:`DQNSettings` holds every choice with the reason for its value,
:func:`build_config` turns it into RLlib's ``DQNConfig`` (:func:`build_module` builds its
RLModule without Ray), :func:`train` runs the loop (progress bar, per-iteration history, greedy
evaluation, early stop, checkpoints, Ctrl-C). :func:`add_settings_arguments` and
:func:`settings_from_args` give every setting a command-line option (the CLI's ``train``, the
benchmark).

Example:
    >>> from course_utils.ray_session import ray_session
    >>> with ray_session():  # doctest: +SKIP
    ...     result = train(default_settings(), out_dir="runs/demo")
    >>> result.best_eval_return  # doctest: +SKIP
    500.0
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import dataclasses
import inspect
import itertools
import json
import math
import os
import signal
import textwrap
import threading
import time
from collections.abc import Callable, Collection, Iterator, Mapping
from pathlib import Path
from types import FrameType
from typing import TYPE_CHECKING, Any, get_type_hints

import gymnasium as gym
import numpy as np
import pandas as pd
import torch
from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.algorithm_config import AlgorithmConfig
from ray.rllib.algorithms.dqn import DQN, DQNConfig
from ray.rllib.algorithms.dqn.dqn_learner import QF_LOSS_KEY
from ray.rllib.core import DEFAULT_MODULE_ID
from ray.rllib.core.learner.learner import POLICY_LOSS_KEY
from ray.rllib.core.rl_module.rl_module import RLModule
from ray.rllib.utils.metrics import (
    ENV_RUNNER_RESULTS,
    EPISODE_RETURN_MEAN,
    LEARNER_RESULTS,
    NUM_ENV_STEPS_SAMPLED_LIFETIME,
)
from tqdm.auto import tqdm

from course_utils import camera_env
from course_utils.dqn import CourseDQN
from course_utils.envs import ENV_ID, register_with_rllib
from course_utils.evaluation import evaluate_module
from course_utils.models import build_module_from_config, configure_model
from course_utils.ray_session import quiet_rllib_notices

if TYPE_CHECKING:
    from course_utils.ppo import PPOSettings

FAST_ENV_VAR = "COURSE_FAST"
"""Set to ``1`` (``make test`` and CI do) to shrink every training budget to seconds."""


def fast_mode() -> bool:
    """Whether ``COURSE_FAST=1`` asks for tiny budgets (tests, CI), not the learner's full run."""
    return os.environ.get(FAST_ENV_VAR, "0").strip().lower() in {"1", "true", "yes"}


@dataclasses.dataclass
class DQNSettings:
    """Every hyperparameter of the course's DQN run, each with the reason for its value.

    The defaults were chosen by a sweep with ``benchmarks/time_to_solve.py`` over seeds 0-4
    on a 2-core machine (2026-12-14): the measure is env steps, and wall seconds, until a
    greedy evaluation of 20 episodes reaches 475, and a default had to solve every seed.
    Starting from well-known DQN settings for CartPole (RL Baselines3 Zoo's: a high learning
    rate, 32 replays per sampled transition in minibatches of 64, the target network synced
    after each round of updates, epsilon to 0.04 over 8,000 steps, no prioritised replay), the
    sweep changed the network and n-step; where a field's reason cites a measurement, it is
    from that sweep.
    """

    # --- Environment -----------------------------------------------------------------------
    env_id: str = ENV_ID
    """The Gymnasium id trained on and evaluated on: the dict CartPole, notebook 07's
    ``CartPoleWithCamera-v1``, or a learner's own dict env registered with Gymnasium."""

    # --- Model ---------------------------------------------------------------------------
    flatten: bool = False
    """False: the course's per-key dict encoder. True: RLlib's flattened baseline."""
    branch_hiddens: tuple[int, ...] = (32,)
    """Widths of each observation key's branch MLP: two numbers in, 32 features out."""
    trunk_hiddens: tuple[int, ...] = (256,)
    """Widths of the shared trunk that mixes the cart's and the pole's features. One layer of
    256 with n_step 3 solved all 5 seeds. With n_step 1, (128, 128) left seed 4 unsolved at
    48k env steps; RL Zoo's (256, 256) solved all 5 (up to 22.7k env steps) with 5 times
    the trunk's multiply-adds per update of (256,)."""
    head_hiddens: tuple[int, ...] = ()
    """Hidden widths of DQN's Q heads; none: the trunk's features map linearly to Q-values."""
    dueling: bool = True
    """Split Q into a state value and per-action advantages: the value of a state is learned
    from every action taken in it, which helps where the two actions are almost as good."""
    double_q: bool = True
    """Pick the next action with the online net, value it with the target net: less of the
    overestimation that taking one net's maximum of noisy Q-values brings."""

    # --- Learning ------------------------------------------------------------------------
    lr: float = 2.3e-3
    """Adam step size: large for a small net on a simple task (RL Zoo's CartPole value). In
    a (128, 128), batch-128 variant, 1e-3 left seed 0 unsolved at 50k env steps."""
    gamma: float = 0.99
    """Discount: a horizon of ~100 steps, enough to see the pole start to fall."""
    n_step: int = 3
    """Steps summed into each TD target: an episode's end (no more rewards once the pole
    falls) reaches the states that led to it 3 times faster. With n_step 1 the same settings
    left seed 4 unsolved at 50k."""
    grad_clip: float = 40.0
    """Clips the gradient norm so one bad batch cannot wreck the network."""
    train_batch_size: int = 64
    """Transitions per learner update (minibatch). In the n_step 1, (256, 256) variant, 128
    (half the updates at the same intensity) needed up to 32k env steps instead of 22.7k."""
    training_intensity: float = 32.0
    """Transitions trained on per transition sampled: how often each one is replayed. More
    replay learns more per env step; the time of a run grows with it (notebook 04)."""
    target_network_update_freq: int = 64
    """Env steps between copies of the online network into the target network: every
    training step (64 env steps, after its 32 updates; RLlib checks it once per learner
    call). Taken from RL Zoo's recipe, which also syncs between rounds of updates; the
    sweep did not vary it on its own around the final settings."""

    # --- Replay and exploration ----------------------------------------------------------
    course_replay: bool = True
    """True: :class:`~course_utils.dqn.CourseDQN`, RLlib's DQN with the course's NumPy replay
    buffer (one learner call per training step). False: RLlib's own DQN and episode replay
    buffer, which builds an episode object per replayed transition (notebook 04 profiles
    both)."""
    replay_capacity: int = 50_000
    """Transitions kept for replay: all of a typical run, so nothing useful is forgotten."""
    prioritized_replay: bool = False
    """Replay surprising transitions more often (proportional, alpha 0.6, beta 0.4). Off: in
    the n_step 1, (256, 256) variant, seed 0 needed 21.6k env steps with it, 7.2k without."""
    learning_starts: int = 1_000
    """Env steps collected before the first update (epsilon is near 1: mostly random play)."""
    epsilon_start: float = 1.0
    """Exploration rate at the start: fully random actions."""
    epsilon_end: float = 0.04
    """Exploration rate kept after the decay: a little noise, so greedy is not brittle."""
    epsilon_decay_steps: int = 8_000
    """Env steps over which epsilon falls linearly from start to end."""

    # --- Sampling ------------------------------------------------------------------------
    num_env_runners: int = 0
    """Remote sampling processes; 0 samples in this process, cheapest on 2 cores."""
    num_envs_per_env_runner: int = 8
    """CartPoles stepped together: one batched forward pass for 8 env steps."""
    rollout_fragment_length: int = 8
    """Steps per env between replay-buffer writes (8 envs x 8 = 64 transitions a call)."""
    torch_threads: int = 1
    """PyTorch threads: for nets this small, thread hand-off costs more than it saves."""

    # --- Budget, evaluation, checkpoints ---------------------------------------------------
    seed: int = 0
    """Seed for the env runners, the networks and the evaluation episodes."""
    max_env_steps: int = 60_000
    """Stop after this many env steps even if the target is not reached."""
    steps_per_iteration: int = 1_000
    """Env steps per call of ``algo.train()``: one row of history, one progress update."""
    eval_every_env_steps: int = 1_000
    """Greedy evaluation each time training passes another multiple of this many env steps
    (and after the last iteration); its time counts toward the run's wall time. Every
    iteration: a solved policy is noticed 1,000 steps after it appears, not 2,000."""
    eval_episodes: int = 20
    """Greedy episodes per evaluation; their mean return is the success measure."""
    target_return: float = 475.0
    """Early stop once a greedy evaluation's mean return reaches this (CartPole-v1's bar)."""
    checkpoint_every_iterations: int = 10
    """Save a checkpoint this often (and always at the end or on Ctrl-C)."""

    def __post_init__(self) -> None:
        """Checks the settings and says which one is wrong and why."""
        positive = [
            "lr",
            "train_batch_size",
            "training_intensity",
            "replay_capacity",
            "num_envs_per_env_runner",
            "rollout_fragment_length",
            "torch_threads",
            "max_env_steps",
            "steps_per_iteration",
            "eval_every_env_steps",
            "eval_episodes",
            "checkpoint_every_iterations",
            "n_step",
            "target_network_update_freq",
            "epsilon_decay_steps",
        ]
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"DQNSettings.{name} must be > 0, got {getattr(self, name)!r}.")
        if not 0 < self.gamma <= 1:
            raise ValueError(f"DQNSettings.gamma must be in (0, 1], got {self.gamma!r}.")
        if not 0 <= self.epsilon_end <= self.epsilon_start <= 1:
            raise ValueError(
                "DQNSettings needs 0 <= epsilon_end <= epsilon_start <= 1, got "
                f"epsilon_start={self.epsilon_start!r}, epsilon_end={self.epsilon_end!r}."
            )
        for name in ("num_env_runners", "seed"):
            if getattr(self, name) < 0:
                raise ValueError(f"DQNSettings.{name} must be >= 0, got {getattr(self, name)!r}.")


def setting_docs() -> dict[str, str]:
    """The docstring of each :class:`DQNSettings` field, read from the source.

    Python keeps no runtime record of the string under a dataclass field, so this parses the
    class's source (the same text a reader sees), which keeps the explanations in one place.
    """
    tree = ast.parse(textwrap.dedent(inspect.getsource(DQNSettings)))
    body = tree.body[0].body
    return {
        node.target.id: " ".join(following.value.value.split())
        for node, following in itertools.pairwise(body)
        if isinstance(node, ast.AnnAssign)
        and isinstance(following, ast.Expr)
        and isinstance(following.value, ast.Constant)
    }


def settings_table(settings: DQNSettings) -> pd.DataFrame:
    """Each setting's value next to the reason for it, one row per field (for notebooks)."""
    docs = setting_docs()
    return pd.DataFrame(
        [
            {"setting": field.name, "value": getattr(settings, field.name), "why": docs[field.name]}
            for field in dataclasses.fields(settings)
        ]
    ).set_index("setting")


FAST_BUDGET = {
    "max_env_steps": 1_500,
    "steps_per_iteration": 500,
    "learning_starts": 500,
    "eval_every_env_steps": 500,
    "eval_episodes": 3,
    "checkpoint_every_iterations": 2,
}
"""What ``COURSE_FAST=1`` changes: budgets only, never the algorithm or the model."""


def default_settings(**overrides: Any) -> DQNSettings:
    """Returns the course's settings, with fast-mode budgets when ``COURSE_FAST=1``.

    Args:
        **overrides: Fields to change, e.g. ``seed=1`` or ``flatten=True``; they win over
            the fast-mode budgets.

    Raises:
        TypeError: If an override is not a field of :class:`DQNSettings`.
    """
    fields = {field.name for field in dataclasses.fields(DQNSettings)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise TypeError(f"Unknown DQNSettings field(s) {unknown}. Known fields: {sorted(fields)}.")
    budget = FAST_BUDGET if fast_mode() else {}
    return DQNSettings(**{**budget, **overrides})


def _option_kwargs(name: str, annotation: Any) -> dict[str, Any]:
    """The ``add_argument`` keywords that parse a field of this annotation from the command line.

    Raises:
        TypeError: If the annotation has no command-line form yet, naming the field.
    """
    if annotation is bool:
        return {"action": argparse.BooleanOptionalAction}
    if annotation is int:
        return {"type": int, "metavar": "N"}
    if annotation is float:
        return {"type": float, "metavar": "X"}
    if annotation is str:
        return {"type": str, "metavar": "NAME"}
    if annotation == tuple[int, ...]:
        return {"type": int, "nargs": "*", "metavar": "WIDTH"}
    raise TypeError(
        f"DQNSettings.{name} is annotated {annotation}, which has no command-line option. "
        "Use bool, int, float, str or tuple[int, ...], or add that type to training._option_kwargs."
    )


def _shown(value: Any) -> str:
    """A default as one would type it on the command line (a tuple: its numbers, or none)."""
    if isinstance(value, tuple):
        return " ".join(map(str, value)) or "none"
    return str(value)


def add_settings_arguments(
    parser: argparse.ArgumentParser, *, exclude: Collection[str] = ()
) -> None:
    """Adds one ``--field-name`` option per :class:`DQNSettings` field, its docstring as help.

    Options follow the field's annotation: ``int`` and ``float`` take one number, ``bool``
    is a ``--flag`` / ``--no-flag`` pair, ``tuple[int, ...]`` takes any number of widths
    (none: an empty tuple). Each help ends with the default, and the fast-mode budget where
    ``COURSE_FAST=1`` changes it. :func:`settings_from_args` turns the parsed options into
    settings; an option not given keeps :func:`default_settings`' value.

    Args:
        parser: The parser (or sub-command parser) to add the options to, in their own group.
        exclude: Fields the caller sets itself and does not offer, e.g. the benchmark's seed.

    Raises:
        ValueError: If ``exclude`` names something that is not a field.
        TypeError: If a field's annotation has no command-line form.

    Example:
        >>> parser = argparse.ArgumentParser()
        >>> add_settings_arguments(parser)
        >>> settings = settings_from_args(parser.parse_args(["--lr", "3e-4", "--flatten"]), parser)
        >>> settings.lr, settings.flatten
        (0.0003, True)
    """
    fields = dataclasses.fields(DQNSettings)
    unknown = sorted(set(exclude) - {field.name for field in fields})
    if unknown:
        raise ValueError(
            f"exclude names {unknown}, which are not DQNSettings fields; "
            f"the fields are {[field.name for field in fields]}."
        )
    docs = setting_docs()
    annotations = get_type_hints(DQNSettings)
    group = parser.add_argument_group(
        "DQN settings",
        f"Every field of DQNSettings; those not given keep the course default ({FAST_ENV_VAR}=1: "
        "the fast-mode budget).",
    )
    for field in fields:
        if field.name in exclude:
            continue
        fast = f"; {FAST_ENV_VAR}=1: {FAST_BUDGET[field.name]}" if field.name in FAST_BUDGET else ""
        group.add_argument(
            "--" + field.name.replace("_", "-"),
            dest=field.name,
            # Absent from the namespace unless given, so default_settings decides the rest.
            default=argparse.SUPPRESS,
            # argparse formats help with %-interpolation, so a literal % must be doubled.
            help=f"{docs[field.name]} (default: {_shown(field.default)}{fast})".replace("%", "%%"),
            **_option_kwargs(field.name, annotations[field.name]),
        )


def setting_values(values: Mapping[str, Any]) -> dict[str, Any]:
    """The :class:`DQNSettings` fields among ``values``, lists (argparse, JSON) as tuples.

    Example:
        >>> setting_values({"trunk_hiddens": [64, 64], "lr": 1e-3, "out": "runs"})
        {'trunk_hiddens': (64, 64), 'lr': 0.001}
    """
    fields = {field.name for field in dataclasses.fields(DQNSettings)}
    return {
        name: tuple(value) if isinstance(value, list) else value
        for name, value in values.items()
        if name in fields
    }


def settings_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> DQNSettings:
    """The settings a command line asks for: :func:`default_settings` with the options given.

    Args:
        args: What ``parser.parse_args`` returned for the options of
            :func:`add_settings_arguments` (other options in it are ignored).
        parser: The parser, which reports values that break a :class:`DQNSettings` rule.

    Raises:
        SystemExit: Through ``parser.error`` (status 2, with the usage line) if the values
            break a rule, e.g. ``--lr 0`` or an ``--epsilon-end`` above ``--epsilon-start``.
    """
    try:
        return default_settings(**setting_values(vars(args)))
    except ValueError as error:
        parser.error(str(error))


COURSE_ENVS: dict[str, Callable[[], None]] = {
    ENV_ID: register_with_rllib,
    camera_env.ENV_ID: camera_env.register_with_rllib,
    camera_env.NO_CAMERA_ENV_ID: camera_env.register_with_rllib,
}
"""The course's env ids and the function that registers each one's creator with RLlib."""


def register_course_env(env_id: str) -> None:
    """Registers ``env_id``'s creator with RLlib if it is one of :data:`COURSE_ENVS`.

    Any other id is one RLlib makes with ``gym.make``, so it must be registered with
    Gymnasium in every process that samples (with ``num_env_runners=0``, only this one).
    """
    register = COURSE_ENVS.get(env_id)
    if register is not None:
        register()


def observation_space(env_id: str) -> gym.Space:
    """The observation space of the Gymnasium env ``env_id`` (made once, then closed)."""
    env = gym.make(env_id)
    try:
        return env.observation_space
    finally:
        env.close()


def build_config(settings: DQNSettings) -> DQNConfig:
    """Turns :class:`DQNSettings` into RLlib's ``DQNConfig`` for ``settings.env_id``
    (registered with RLlib by :func:`register_course_env` if it is one of the course's)."""
    register_course_env(settings.env_id)
    replay_type = (
        "PrioritizedEpisodeReplayBuffer" if settings.prioritized_replay else "EpisodeReplayBuffer"
    )
    config = (
        DQNConfig(algo_class=CourseDQN if settings.course_replay else DQN)
        .environment(settings.env_id)
        .env_runners(
            num_env_runners=settings.num_env_runners,
            num_envs_per_env_runner=settings.num_envs_per_env_runner,
            rollout_fragment_length=settings.rollout_fragment_length,
        )
        .training(
            lr=settings.lr,
            gamma=settings.gamma,
            n_step=settings.n_step,
            grad_clip=settings.grad_clip,
            train_batch_size_per_learner=settings.train_batch_size,
            training_intensity=settings.training_intensity,
            target_network_update_freq=settings.target_network_update_freq,
            num_steps_sampled_before_learning_starts=settings.learning_starts,
            replay_buffer_config={"type": replay_type, "capacity": settings.replay_capacity},
            epsilon=[
                (0, settings.epsilon_start),
                (settings.epsilon_decay_steps, settings.epsilon_end),
            ],
            dueling=settings.dueling,
            double_q=settings.double_q,
        )
        .reporting(min_sample_timesteps_per_iteration=settings.steps_per_iteration)
        .debugging(seed=settings.seed)
    )
    return configure_model(
        config,
        observation_space(settings.env_id),
        flatten=settings.flatten,
        branch_hiddens=settings.branch_hiddens,
        trunk_hiddens=settings.trunk_hiddens,
        head_hiddens=settings.head_hiddens,
    )


def build_module(settings: DQNSettings) -> RLModule:
    """Builds the RLModule that training with ``settings`` uses, without Ray.

    It is RLlib's own construction (:func:`module_of_config`): the env-to-module connector
    pipeline gives the module's observation space (the env's ``Dict`` for the dict model, the
    ``FlattenObservations`` connector's ``Box(4,)`` for the flattened baseline), then
    ``get_rl_module_spec`` fills in the module class, catalog and model config that
    ``DQNConfig`` sets. The weights are RLlib's untrained initialisation.

    Example:
        >>> module = build_module(DQNSettings(flatten=True))
        >>> module.observation_space.shape, type(module.encoder).__name__
        ((4,), 'TorchMLPEncoder')
    """
    return module_of_config(build_config(settings))


def module_of_config(config: AlgorithmConfig) -> RLModule:
    """The RLModule an algorithm built from ``config`` would train, built without Ray.

    Notebook 04's checker of the ``DQNConfig`` chain compares the learner's network with the
    course's through it. The config's env is made once, for its spaces. RLlib's notice that
    its own module constructor uses a deprecated signature is silenced, as in a Ray session.
    """
    quiet_rllib_notices()
    env = gym.make(config.env)
    try:
        return build_module_from_config(config, env)
    finally:
        env.close()


def build_algo(settings: DQNSettings) -> Algorithm:
    """Builds the DQN algorithm for ``settings``, seeded all the way down.

    ``config.debugging(seed=...)`` seeds the networks and the environments, but RLlib 2.61's
    episode replay buffers draw from an unseeded generator of their own; seeding it too makes
    two runs with the same settings sample the same transitions, hence learn the same way.
    Needs a running Ray.
    """
    algo = build_config(settings).build_algo()
    seed_replay_buffer(algo, settings.seed)
    return algo


def seed_replay_buffer(algo: Algorithm, seed: int) -> None:
    """Seeds the generator RLlib 2.61's episode replay buffers sample with (unseeded by RLlib).

    The course's buffer is seeded from ``config.seed`` already; seeding it again here keeps
    one code path for both.
    """
    algo.local_replay_buffer.rng = np.random.default_rng(seed)


@dataclasses.dataclass
class TrainingResult:
    """What :func:`train` leaves behind.

    Attributes:
        history: One row per iteration: ``iteration``, ``env_steps``, ``time_s``,
            ``episode_return_mean`` (training episodes, exploration on), ``eval_return_mean``
            (greedy; NaN where not evaluated), ``loss`` (DQN: the TD loss; PPO: the policy loss).
        checkpoint: Path of the last checkpoint, or None if none was written.
        solved: Whether a greedy evaluation reached ``settings.target_return``.
        interrupted: Whether Ctrl-C or SIGTERM ended the run (history and checkpoint are
            still good).
        algo: The trained RLlib ``Algorithm``; call ``algo.stop()`` when done with it.
        settings: The settings the run trained with.
    """

    history: pd.DataFrame
    checkpoint: Path | None
    solved: bool
    interrupted: bool
    algo: Algorithm
    settings: DQNSettings | PPOSettings

    @property
    def best_eval_return(self) -> float:
        """Best greedy evaluation mean return of the run (NaN if never evaluated)."""
        values = self.history.get("eval_return_mean", pd.Series(dtype=float)).dropna()
        return float(values.max()) if len(values) else math.nan

    @property
    def env_steps(self) -> int:
        """Env steps sampled in total."""
        return int(self.history["env_steps"].iloc[-1]) if len(self.history) else 0


def iteration_row(result: dict, iteration: int) -> dict[str, float]:
    """Picks the course's metrics out of one ``algo.train()`` result dict.

    ``time_s`` and ``eval_return_mean`` are left NaN for the loop to fill in, since the
    iteration's time includes its evaluation.
    """
    runners = result.get(ENV_RUNNER_RESULTS, {})
    learner = result.get(LEARNER_RESULTS, {}).get(DEFAULT_MODULE_ID, {})
    return {
        "iteration": iteration,
        "env_steps": int(runners.get(NUM_ENV_STEPS_SAMPLED_LIFETIME, 0)),
        "time_s": math.nan,
        "episode_return_mean": float(runners.get(EPISODE_RETURN_MEAN, math.nan)),
        "eval_return_mean": math.nan,
        # DQN reports its TD loss; PPO its clipped surrogate (policy) loss.
        "loss": float(learner.get(QF_LOSS_KEY, learner.get(POLICY_LOSS_KEY, math.nan))),
    }


class StopRequest:
    """Set by :func:`stop_on_signals` when Ctrl-C or SIGTERM asks training to stop."""

    def __init__(self) -> None:
        self.signal_name: str | None = None

    @property
    def requested(self) -> bool:
        """Whether a stop was asked for."""
        return self.signal_name is not None


@contextlib.contextmanager
def stop_on_signals() -> Iterator[StopRequest]:
    """Turns SIGINT (Ctrl-C, Jupyter's interrupt button) and SIGTERM into a stop request.

    Python's default SIGINT handler raises ``KeyboardInterrupt`` wherever the main thread is,
    which may be deep in RLlib or a library that catches it (a run that kept going after
    Ctrl-C was seen), or halfway through a learner update. Here the first signal only sets
    the request, which :func:`train` checks after every iteration; a second one raises
    ``KeyboardInterrupt`` at once, for a run that does not come back. The previous handlers
    are restored on exit. Outside the main thread (where Python cannot set handlers, e.g. in
    a Tune trial) nothing is installed.
    """
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return
    watched = (signal.SIGINT, signal.SIGTERM)
    previous = {signum: signal.getsignal(signum) for signum in watched}

    def handler(signum: int, frame: FrameType | None) -> None:
        if request.requested:
            raise KeyboardInterrupt
        request.signal_name = signal.Signals(signum).name

    for signum in watched:
        signal.signal(signum, handler)
    try:
        yield request
    finally:
        for signum, old in previous.items():
            signal.signal(signum, old)


HISTORY_FILE = "history.csv"
"""The run's history in ``out_dir``, written with every checkpoint."""

SETTINGS_FILE = "settings.json"
"""The run's settings in ``out_dir``, written when training starts (``resume`` reads them)."""


def train(
    settings: DQNSettings | PPOSettings | None = None,
    *,
    out_dir: str | Path | None = None,
    progress: bool = True,
    on_iteration: Callable[[pd.DataFrame], None] | None = None,
    algo: Algorithm | None = None,
    history: pd.DataFrame | None = None,
) -> TrainingResult:
    """Trains DQN (or PPO) until a greedy evaluation reaches the target or the budget runs out.

    Needs a running Ray (see :func:`course_utils.ray_session.ray_session`). The loop reads
    only the budget, evaluation and checkpoint fields of the settings, which
    :class:`~course_utils.ppo.PPOSettings` has too: notebook 08 trains PPO with it
    (:func:`course_utils.ppo.train_ppo` passes the PPO algorithm as ``algo``). Greedy
    evaluation is :func:`~course_utils.evaluation.evaluate_module`, whose policy is the argmax
    of DQN's Q-values or of PPO's ``action_dist_inputs``.

    Args:
        settings: The hyperparameters; :func:`default_settings` if None. Settings of another
            algorithm (``PPOSettings``) need ``algo``.
        out_dir: Where the run is kept: ``settings.json`` at the start, ``checkpoint/`` and
            ``history.csv`` every ``checkpoint_every_iterations`` and at the end. None: no
            files.
        progress: Show a tqdm progress bar over env steps (Jupyter or terminal).
        on_iteration: Called with the history so far after every iteration, e.g. to redraw
            a live learning curve.
        algo: An algorithm to train or continue training (e.g. restored from a checkpoint);
            None builds a new DQN from ``settings``. Its env-step counter carries on.
        history: The history of the run being continued (see :func:`resume`); its
            iterations and times carry on.

    Returns:
        A :class:`TrainingResult`. Ctrl-C or SIGTERM stops the loop after the current
        iteration (a second Ctrl-C at once): the history so far is kept and a checkpoint of
        the current state is written (if ``out_dir`` is set).

    Raises:
        TypeError: If ``settings`` are not ``DQNSettings`` and no ``algo`` is given.
    """
    settings = settings or default_settings()
    if algo is None and not isinstance(settings, DQNSettings):
        raise TypeError(
            f"train() builds a DQN from DQNSettings; with {type(settings).__name__} pass the "
            "algorithm as algo=..., or call course_utils.ppo.train_ppo(settings) for PPO."
        )
    torch.set_num_threads(settings.torch_threads)
    algo = algo or build_algo(settings)
    out = Path(out_dir) if out_dir is not None else None
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        (out / SETTINGS_FILE).write_text(json.dumps(dataclasses.asdict(settings), indent=2))
    rows: list[dict[str, float]] = [] if history is None else history.to_dict("records")
    solved = interrupted = False
    checkpoint: Path | None = None
    # History length at the last checkpoint, so no state is saved twice (a new run: none yet).
    checkpointed_rows = len(rows) if history is not None else -1
    start = time.perf_counter() - (rows[-1]["time_s"] if rows else 0.0)
    every = settings.eval_every_env_steps
    bar = tqdm(
        total=settings.max_env_steps,
        unit="step",
        disable=not progress,
        desc=algorithm_name(settings),
    )

    def save() -> Path:
        """Writes the history and a checkpoint together, so a resume finds them in step."""
        pd.DataFrame(rows, columns=list(iteration_row({}, 0))).to_csv(
            out / HISTORY_FILE, index=False
        )
        return Path(algo.save_to_path(out / "checkpoint"))

    try:
        with stop_on_signals() as stop:
            iteration = int(rows[-1]["iteration"]) if rows else 0
            next_evaluation = (int(rows[-1]["env_steps"]) // every + 1) * every if rows else every
            while not rows or rows[-1]["env_steps"] < settings.max_env_steps:
                iteration += 1
                row = iteration_row(algo.train(), iteration)
                is_last = row["env_steps"] >= settings.max_env_steps
                if row["env_steps"] >= next_evaluation or is_last:
                    next_evaluation = (row["env_steps"] // every + 1) * every
                    evaluation = evaluate_module(
                        algo.get_module(),
                        episodes=settings.eval_episodes,
                        seed=settings.seed + 10_000,
                        env_id=settings.env_id,
                    )
                    row["eval_return_mean"] = evaluation.mean_return
                    solved = evaluation.mean_return >= settings.target_return
                row["time_s"] = round(time.perf_counter() - start, 3)
                rows.append(row)
                bar.update(row["env_steps"] - bar.n)
                bar.set_postfix(
                    train_return=f"{row['episode_return_mean']:.0f}",
                    eval_return=f"{row['eval_return_mean']:.0f}",
                )
                if on_iteration is not None:
                    on_iteration(pd.DataFrame(rows))
                if out is not None and iteration % settings.checkpoint_every_iterations == 0:
                    checkpoint = save()
                    checkpointed_rows = len(rows)
                if solved or stop.requested:
                    interrupted = stop.requested
                    break
    except KeyboardInterrupt:
        interrupted = True
    finally:
        bar.close()
    if out is not None and checkpointed_rows != len(rows):
        checkpoint = save()
    result = TrainingResult(
        history=pd.DataFrame(rows, columns=list(iteration_row({}, 0))),
        checkpoint=checkpoint,
        solved=solved,
        interrupted=interrupted,
        algo=algo,
        settings=settings,
    )
    if progress:
        # One plain line that stays readable where the live bar does not (a stored notebook).
        print(summary_line(result))
    return result


def resume(out_dir: str | Path, **train_kwargs: Any) -> TrainingResult:
    """Continues the run that :func:`train` keeps in ``out_dir`` (Ray must be running).

    The algorithm comes back from ``out_dir/checkpoint`` (network, optimiser, env-step
    counter and, with the course's replay, the replay buffer), the settings from
    ``settings.json`` and the history from ``history.csv``, which goes on from there.

    Args:
        out_dir: The folder of an earlier ``train(..., out_dir=...)``.
        **train_kwargs: Passed to :func:`train` (``progress``, ``on_iteration``).

    Raises:
        FileNotFoundError: If the folder lacks the settings, history or checkpoint.
    """
    out = Path(out_dir)
    missing = [name for name in (SETTINGS_FILE, HISTORY_FILE) if not (out / name).is_file()]
    if missing:
        raise FileNotFoundError(
            f"{out} has no {' or '.join(missing)}: it is not a folder that train() wrote "
            "checkpoints into. Pass the --out folder of the run to continue."
        )
    settings = DQNSettings(**setting_values(json.loads((out / SETTINGS_FILE).read_text())))
    algo = restore(out / "checkpoint")
    history = pd.read_csv(out / HISTORY_FILE)
    return train(settings, out_dir=out, algo=algo, history=history, **train_kwargs)


def algorithm_name(settings: DQNSettings | PPOSettings) -> str:
    """``"DQN"`` for :class:`DQNSettings`, ``"PPO"`` for ``PPOSettings``: the class name's stem."""
    return type(settings).__name__.removesuffix("Settings")


def summary_line(result: TrainingResult) -> str:
    """One line on how a run ended, e.g. ``DQN solved: ... env steps, ... s, greedy mean ...``."""
    ending = "interrupted" if result.interrupted else "solved" if result.solved else "stopped"
    seconds = result.history["time_s"].iloc[-1] if len(result.history) else 0.0
    return (
        f"{algorithm_name(result.settings)} {ending} after {result.env_steps:,} env steps and "
        f"{seconds:.0f} s; "
        f"best greedy mean return {result.best_eval_return:.1f}"
    )


def restore(checkpoint: str | Path) -> Algorithm:
    """Rebuilds a trained algorithm from ``train``'s checkpoint folder (Ray must be running).

    Raises:
        FileNotFoundError: If the folder does not exist or holds no RLlib checkpoint.
    """
    path = Path(checkpoint)
    if not (path / "rllib_checkpoint.json").is_file():
        raise FileNotFoundError(
            f"No RLlib checkpoint in {path}. Pass the 'checkpoint' folder that train() "
            "wrote, e.g. runs/latest/checkpoint."
        )
    register_with_rllib()
    return Algorithm.from_checkpoint(str(path.resolve()))
