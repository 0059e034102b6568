"""PPO on the dict CartPole with the course's dict encoder (notebook 08).

The same :class:`~course_utils.models.DictEncoder` as DQN's, in PPO's actor-critic module
(:class:`~course_utils.models.DictPPOCatalog`). Reads top to bottom: :class:`PPOSettings`
holds every choice with the reason for its value, :func:`build_ppo_config` turns it into
RLlib's ``PPOConfig`` (:func:`build_ppo_module` builds its RLModule without Ray,
:func:`build_ppo_algo` the algorithm), and :func:`train_ppo` runs the course's training loop
(:func:`course_utils.training.train`: progress bar, history, greedy evaluation, early stop,
checkpoints, Ctrl-C) on it.

Example:
    >>> from course_utils.ray_session import ray_session
    >>> with ray_session():  # doctest: +SKIP
    ...     result = train_ppo(default_ppo_settings())
    >>> result.solved  # doctest: +SKIP
    True
"""

from __future__ import annotations

import dataclasses
from typing import Any

from ray.rllib.algorithms.algorithm import Algorithm
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core.rl_module.rl_module import RLModule

from course_utils.envs import ENV_ID
from course_utils.models import DictPPOCatalog, configure_model
from course_utils.training import (
    TrainingResult,
    fast_mode,
    module_of_config,
    observation_space,
    register_course_env,
    train,
)


@dataclasses.dataclass
class PPOSettings:
    """Every hyperparameter of the course's PPO run, each with the reason for its value.

    The starting point is RLlib's tuned CartPole PPO (``tuned_examples/ppo/cartpole_ppo.py``
    in RLlib's repository: ``lr=0.0003``, ``num_epochs=6``, ``vf_loss_coeff=0.01``, shared
    layers, RLlib's other defaults), with the course's dict encoder, a smaller batch per
    iteration, GAE's usual lambda and clip, and sampling in this process. Measured on seeds
    0-4 on a 2-core machine (2026-12-15), in env steps until a greedy evaluation of 20
    episodes reaches 475: all five solved, within 8,018 to 14,033 env steps. RLlib's tuned
    values as they are (4,000 steps per iteration, lambda 1.0, clip 0.3) with the same
    encoder solved all five too, within 12,011 to 20,016. The budget
    fields are those of :class:`~course_utils.training.DQNSettings`, so
    :func:`course_utils.training.train` runs the loop for both algorithms.
    """

    # --- Environment -----------------------------------------------------------------------
    env_id: str = ENV_ID
    """The Gymnasium id trained on and evaluated on: the dict CartPole by default."""

    # --- Model ---------------------------------------------------------------------------
    branch_hiddens: tuple[int, ...] = (32,)
    """Widths of each observation key's branch MLP, as DQN's: the same encoder."""
    trunk_hiddens: tuple[int, ...] = (64,)
    """Widths of the trunk after the concatenation: the latent both heads read."""
    head_hiddens: tuple[int, ...] = ()
    """Hidden widths of PPO's policy and value heads; none: one linear layer each (RLlib's
    default ``head_fcnet_hiddens``)."""
    vf_share_layers: bool = True
    """One dict encoder for the actor and the critic (True), or one each (False, twice the
    encoder's parameters). Shared, as in RLlib's tuned example, with the value loss scaled
    down (``vf_loss_coeff``) so the critic's larger gradients do not swamp the policy's.
    With one each, the same settings solved seeds 0-4 too, but needed up to 32,052 env
    steps (seed 4) instead of 14,033."""

    # --- Learning ------------------------------------------------------------------------
    lr: float = 3e-4
    """Adam step size, RLlib's tuned CartPole value."""
    gamma: float = 0.99
    """Discount: a horizon of ~100 steps, as DQN's."""
    lambda_: float = 0.95
    """GAE's lambda: mixes short and long advantage estimates. RLlib's default is 1.0 (plain
    Monte-Carlo returns minus the value); 0.95 trades a little bias for less variance. With
    lambda 1.0 and clip 0.3 (RLlib's defaults) at 2,000 steps per iteration, the slowest
    seed needed 24,049 env steps, against 14,033."""
    clip_param: float = 0.2
    """How far (as a probability ratio) one update may move the policy from the one that
    sampled the batch: PPO's trust region (RLlib's default 0.3; 0.2 is the PPO paper's)."""
    vf_loss_coeff: float = 0.01
    """Weight of the value loss in the shared encoder's total loss (RLlib's tuned value):
    returns up to ~100 give value errors far larger than the policy loss."""
    entropy_coeff: float = 0.0
    """Bonus for a spread-out action distribution; none needed: CartPole explores enough
    from the initial, near-uniform policy."""
    train_batch_size: int = 2_000
    """Env steps sampled per iteration, then learned from: one ``algo.train()``. RLlib's
    default is 4,000; half of it gives twice the policy updates per env step, and a greedy
    evaluation after every 2,000 steps notices a solved policy sooner."""
    minibatch_size: int = 128
    """Transitions per gradient step within an epoch (RLlib's default)."""
    num_epochs: int = 6
    """Passes over each sampled batch (RLlib's tuned value; its default is 30)."""
    grad_clip: float = 40.0
    """Clips the gradient norm so one bad minibatch cannot wreck the network."""

    # --- Sampling ------------------------------------------------------------------------
    num_env_runners: int = 0
    """Remote sampling processes. PPOConfig's default is 2; on a 2-core machine those two
    processes and the learner would share two cores, so 0: sample in this process."""
    num_envs_per_env_runner: int = 8
    """CartPoles stepped together: one batched forward pass for 8 env steps."""
    torch_threads: int = 1
    """PyTorch threads: for nets this small, thread hand-off costs more than it saves."""

    # --- Budget, evaluation, checkpoints ---------------------------------------------------
    seed: int = 0
    """Seed for the env runner, the networks and the evaluation episodes."""
    max_env_steps: int = 100_000
    """Stop after this many env steps even if the target is not reached."""
    eval_every_env_steps: int = 2_000
    """Greedy evaluation each time training passes another multiple of this many env steps:
    after every iteration of ``train_batch_size`` steps."""
    eval_episodes: int = 20
    """Greedy episodes per evaluation; their mean return is the success measure."""
    target_return: float = 475.0
    """Early stop once a greedy evaluation's mean return reaches this (CartPole-v1's bar)."""
    checkpoint_every_iterations: int = 10
    """Save a checkpoint this often (and always at the end or on Ctrl-C), with ``out_dir``."""

    def __post_init__(self) -> None:
        """Checks the settings and says which one is wrong and why."""
        positive = [
            "lr",
            "clip_param",
            "train_batch_size",
            "minibatch_size",
            "num_epochs",
            "grad_clip",
            "num_envs_per_env_runner",
            "torch_threads",
            "max_env_steps",
            "eval_every_env_steps",
            "eval_episodes",
            "checkpoint_every_iterations",
        ]
        for name in positive:
            if not getattr(self, name) > 0:
                raise ValueError(f"PPOSettings.{name} must be > 0, got {getattr(self, name)!r}.")
        for name in ("gamma", "lambda_"):
            if not 0 < getattr(self, name) <= 1:
                raise ValueError(
                    f"PPOSettings.{name} must be in (0, 1], got {getattr(self, name)!r}."
                )
        if self.minibatch_size > self.train_batch_size:
            raise ValueError(
                f"PPOSettings.minibatch_size ({self.minibatch_size}) is larger than "
                f"train_batch_size ({self.train_batch_size}): a minibatch is a slice of the "
                "sampled batch. Fix: lower minibatch_size or raise train_batch_size."
            )
        for name in ("num_env_runners", "seed", "vf_loss_coeff", "entropy_coeff"):
            if getattr(self, name) < 0:
                raise ValueError(f"PPOSettings.{name} must be >= 0, got {getattr(self, name)!r}.")


FAST_PPO_BUDGET = {
    "train_batch_size": 500,
    "max_env_steps": 1_000,
    "eval_every_env_steps": 500,
    "eval_episodes": 3,
    "checkpoint_every_iterations": 2,
}
"""What ``COURSE_FAST=1`` changes: budgets (and the batch per iteration, so that a fast run
still has two iterations), never the algorithm or the model."""


def default_ppo_settings(**overrides: Any) -> PPOSettings:
    """Returns the course's PPO settings, with fast-mode budgets when ``COURSE_FAST=1``.

    Args:
        **overrides: Fields to change, e.g. ``seed=1``; they win over the fast-mode budgets.

    Raises:
        TypeError: If an override is not a field of :class:`PPOSettings`.
    """
    fields = {field.name for field in dataclasses.fields(PPOSettings)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise TypeError(f"Unknown PPOSettings field(s) {unknown}. Known fields: {sorted(fields)}.")
    budget = FAST_PPO_BUDGET if fast_mode() else {}
    return PPOSettings(**{**budget, **overrides})


def build_ppo_config(settings: PPOSettings) -> PPOConfig:
    """Turns :class:`PPOSettings` into RLlib's ``PPOConfig``, with the dict encoder.

    Notebook 08 writes the same chain in plain view. The model part is
    :func:`~course_utils.models.configure_model` (``RLModuleSpec(catalog_class=
    DictPPOCatalog)`` and the model config).
    """
    register_course_env(settings.env_id)
    config = (
        PPOConfig()
        .environment(settings.env_id)
        .env_runners(
            num_env_runners=settings.num_env_runners,
            num_envs_per_env_runner=settings.num_envs_per_env_runner,
        )
        .training(
            lr=settings.lr,
            gamma=settings.gamma,
            lambda_=settings.lambda_,
            clip_param=settings.clip_param,
            vf_loss_coeff=settings.vf_loss_coeff,
            entropy_coeff=settings.entropy_coeff,
            train_batch_size_per_learner=settings.train_batch_size,
            minibatch_size=settings.minibatch_size,
            num_epochs=settings.num_epochs,
            grad_clip=settings.grad_clip,
        )
        .debugging(seed=settings.seed)
    )
    return configure_model(
        config,
        observation_space(settings.env_id),
        branch_hiddens=settings.branch_hiddens,
        trunk_hiddens=settings.trunk_hiddens,
        head_hiddens=settings.head_hiddens,
        vf_share_layers=settings.vf_share_layers,
        catalog_class=DictPPOCatalog,
    )


def build_ppo_module(settings: PPOSettings) -> RLModule:
    """Builds the PPO RLModule that training with ``settings`` uses, without Ray.

    RLlib's own construction (:func:`~course_utils.training.module_of_config`), with RLlib's
    untrained initialisation: the learner's module (with the critic).

    Example:
        >>> module = build_ppo_module(PPOSettings())
        >>> type(module.encoder.encoder).__name__
        'DictEncoder'
    """
    return module_of_config(build_ppo_config(settings))


def build_ppo_algo(settings: PPOSettings) -> Algorithm:
    """Builds the PPO algorithm for ``settings`` (needs a running Ray)."""
    return build_ppo_config(settings).build_algo()


def train_ppo(settings: PPOSettings | None = None, **train_kwargs: Any) -> TrainingResult:
    """Trains PPO with the course's loop until a greedy evaluation reaches the target.

    Needs a running Ray. The loop is :func:`course_utils.training.train`, the one DQN
    trains with; greedy here is the argmax of the module's ``action_dist_inputs``.

    Args:
        settings: The hyperparameters; :func:`default_ppo_settings` if None.
        **train_kwargs: Passed to :func:`~course_utils.training.train` (``out_dir``,
            ``progress``, ``on_iteration``, ``algo`` to continue one).
    """
    settings = settings or default_ppo_settings()
    algo = train_kwargs.pop("algo", None) or build_ppo_algo(settings)
    return train(settings, algo=algo, **train_kwargs)
