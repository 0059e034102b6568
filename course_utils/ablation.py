"""What a policy relies on: observation keys blanked or blurred, start states widened.

Notebook 05 asks two questions of a trained agent with these:

- *Which key does it use?* :func:`key_ablation` plays greedy episodes with each key zeroed
  (:func:`zero_key`) or blurred (:func:`noisy_key`) before the policy sees it (:func:`perturbed`
  wraps a policy that way). A key the policy ignores can be blanked at no cost; a key it needs
  cannot.
- *Does it cope with start states it was not trained on?* :func:`start_state_sweep` plays
  episodes from wider start-state ranges, through Gymnasium's reset options
  (``reset(options={"low": ..., "high": ...})``, which ``CartPoleEnv.reset`` reads).

Both play with :func:`play`: :func:`course_utils.evaluation.run_greedy_episodes` plus the
reason each episode ended, which the question "why does it fail?" needs. Policies are
batched (:data:`course_utils.evaluation.GreedyPolicy`). Nothing here imports Ray.
"""

from __future__ import annotations

import collections
import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np
import pandas as pd

from course_utils.analysis import bootstrap_ci
from course_utils.envs import POLE_ANGLE_THRESHOLD
from course_utils.evaluation import GreedyPolicy, ObservationBatch, run_greedy_episodes

ObservationTransform = Callable[[ObservationBatch], ObservationBatch]
"""Maps a batch of dict observations to a changed copy (the input is left as it was)."""


POLE_FELL = "pole fell"
CART_LEFT = "cart left the track"
TIME_LIMIT = "time limit"
"""How an episode of the dict CartPole can end (:attr:`EpisodeOutcomes.endings`)."""


@dataclasses.dataclass(frozen=True)
class EpisodeOutcomes:
    """Returns of episodes, in episode order, and how each ended.

    ``endings`` holds :data:`POLE_FELL`, :data:`CART_LEFT` (the pole first if both) or
    :data:`TIME_LIMIT` per episode.
    """

    returns: tuple[float, ...]
    endings: tuple[str, ...]

    @property
    def mean_return(self) -> float:
        return float(np.mean(self.returns))

    def ending_counts(self) -> dict[str, int]:
        """How many episodes ended each way, all three ways listed."""
        counts = collections.Counter(self.endings)
        return {ending: counts[ending] for ending in (POLE_FELL, CART_LEFT, TIME_LIMIT)}


def _ending(observation: Mapping[str, np.ndarray], terminated: bool) -> str:
    if not terminated:
        return TIME_LIMIT
    return POLE_FELL if abs(observation["pole"][0]) > POLE_ANGLE_THRESHOLD else CART_LEFT


def play(
    policy: GreedyPolicy,
    *,
    episodes: int = 20,
    seed: int = 0,
    reset_options: Mapping[str, Any] | None = None,
) -> EpisodeOutcomes:
    """Greedy episodes of the dict CartPole, as
    :func:`~course_utils.evaluation.run_greedy_episodes` plays them, with how each one ended."""
    result = run_greedy_episodes(policy, episodes=episodes, seed=seed, reset_options=reset_options)
    endings = tuple(
        _ending(observation, terminated)
        for observation, terminated in zip(
            result.final_observations, result.terminated, strict=True
        )
    )
    return EpisodeOutcomes(result.returns, endings)


def _outcome_row(outcomes: EpisodeOutcomes) -> dict[str, Any]:
    interval = bootstrap_ci(outcomes.returns)
    return {
        "mean_return": interval.estimate,
        "ci_low": interval.low,
        "ci_high": interval.high,
        "min_return": min(outcomes.returns),
        **outcomes.ending_counts(),
    }


def _check_key(observations: Mapping[str, Any], key: str) -> None:
    if key not in observations:
        raise KeyError(f"No key {key!r} in the observations; they have {list(observations)}.")


def zero_key(observations: ObservationBatch, key: str) -> ObservationBatch:
    """A copy of the batch with every number under ``key`` set to 0; the input is unchanged.

    For CartPole, 0 is the resting state (the cart centred and still, the pole upright and
    still), so a zeroed key tells the policy "nothing is happening here".

    >>> batch = {"cart": np.ones((2, 2)), "pole": np.ones((2, 2))}
    >>> zero_key(batch, "cart")["cart"].tolist(), batch["cart"].tolist()
    ([[0.0, 0.0], [0.0, 0.0]], [[1.0, 1.0], [1.0, 1.0]])
    """
    _check_key(observations, key)
    changed = dict(observations)
    changed[key] = np.zeros_like(observations[key])
    return changed


def noisy_key(
    observations: ObservationBatch, key: str, *, scale: Any, rng: np.random.Generator
) -> ObservationBatch:
    """A copy of the batch with Gaussian noise added to ``key``; the input is unchanged.

    ``scale`` is the noise's standard deviation, one number or one per number of the key
    (e.g. :func:`signal_spread`, so each signal is blurred by its own typical size).
    """
    _check_key(observations, key)
    values = np.asarray(observations[key])
    noise = rng.normal(size=values.shape) * np.asarray(scale, dtype=float)
    changed = dict(observations)
    changed[key] = (values + noise).astype(values.dtype, copy=False)
    return changed


def perturbed(policy: GreedyPolicy, transform: ObservationTransform) -> GreedyPolicy:
    """The policy acting on ``transform(observations)`` instead of what the env returned."""
    return lambda observations: policy(transform(observations))


def visited_observations(
    policy: GreedyPolicy, *, episodes: int = 5, seed: int = 0
) -> ObservationBatch:
    """Every observation the policy acts on in its own greedy episodes, stacked key by key."""
    seen: list[ObservationBatch] = []

    def recording(observations: ObservationBatch) -> np.ndarray:
        seen.append({key: np.array(value) for key, value in observations.items()})
        return policy(observations)

    play(recording, episodes=episodes, seed=seed)
    return {key: np.concatenate([batch[key] for batch in seen]) for key in seen[0]}


def signal_spread(observations: ObservationBatch) -> dict[str, np.ndarray]:
    """Standard deviation of each number of each key over a batch, e.g. the visited states.

    The cart's position wanders over tenths of a metre while the pole's angle stays within
    hundredths of a radian; noise of one size for both would blur the pole far more.
    """
    return {
        key: np.asarray(values, dtype=float).std(axis=0) for key, values in observations.items()
    }


def key_ablation(
    policy: GreedyPolicy,
    *,
    keys: Sequence[str],
    noise_scale: Mapping[str, Any],
    noise_levels: Sequence[float] = (1.0, 4.0),
    episodes: int = 20,
    seed: int = 0,
    noise_seed: int = 0,
) -> pd.DataFrame:
    """Greedy returns of the policy with each key zeroed, and with each key blurred.

    Every condition plays the same start states, so differences between the rows come from
    the change of the observation alone. ``noise_scale`` is, per key, the noise's standard
    deviation at level 1 (e.g. :func:`signal_spread` of the visited states); each blurred
    condition draws its noise from a fresh generator seeded with ``noise_seed``.

    Returns:
        One row per condition (``"unchanged"``, ``"<key> zeroed"``, ``"<key> + noise x<level>"``):
        ``mean_return`` with the ends of its 95% bootstrap interval over episodes (``ci_low``,
        ``ci_high``), the shortest episode (``min_return``), and how many episodes ended each
        way (:data:`POLE_FELL`, :data:`CART_LEFT`, :data:`TIME_LIMIT`).
    """
    missing = [key for key in keys if key not in noise_scale]
    if missing:
        raise KeyError(f"noise_scale has no scale for {missing}; give one per key in {keys}.")
    conditions: dict[str, GreedyPolicy] = {"unchanged": policy}
    for key in keys:
        conditions[f"{key} zeroed"] = perturbed(policy, lambda obs, key=key: zero_key(obs, key))
    for level in noise_levels:
        for key in keys:
            scale = level * np.asarray(noise_scale[key], dtype=float)
            rng = np.random.default_rng(noise_seed)
            conditions[f"{key} + noise x{level:g}"] = perturbed(
                policy,
                lambda obs, key=key, scale=scale, rng=rng: noisy_key(
                    obs, key, scale=scale, rng=rng
                ),
            )
    rows = [
        {"condition": name, **_outcome_row(play(acting, episodes=episodes, seed=seed))}
        for name, acting in conditions.items()
    ]
    return pd.DataFrame(rows).set_index("condition")


def start_state_sweep(
    policies: Mapping[str, GreedyPolicy],
    *,
    half_widths: Sequence[float],
    episodes: int = 50,
    seed: int = 0,
) -> pd.DataFrame:
    """Greedy returns of each policy (name -> policy) for each start-state range.

    For each ``w`` in ``half_widths`` the start states are uniform in ``[-w, w]`` for each of
    the four numbers (0.05 is CartPole's own). One row per policy and half width, with the
    columns of :func:`key_ablation`.
    """
    rows = []
    for half_width in half_widths:
        if not half_width > 0:
            raise ValueError(f"half widths must be positive, e.g. 0.1, got {half_width!r}.")
        options = {"low": -half_width, "high": half_width}
        for name, policy in policies.items():
            outcomes = play(policy, episodes=episodes, seed=seed, reset_options=options)
            rows.append({"policy": name, "half_width": half_width, **_outcome_row(outcomes)})
    return pd.DataFrame(rows)
