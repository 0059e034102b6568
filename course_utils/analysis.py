"""Honest numbers from evaluations and training runs: intervals, a rank test, areas under curves.

Notebook 05 judges agents and configurations with these (notebook 08 its PPO runs):
:func:`bootstrap_ci` (and :func:`bootstrap_ci_two` for a statistic of two samples, a ratio of
medians, say), :func:`rank_test`, :func:`area_under_curve`, and :func:`load_benchmark`, which
reads the committed ``benchmarks/results.json`` of ``benchmarks/time_to_solve.py`` as tables.

The resampling and the test are SciPy's (``scipy.stats.bootstrap`` and ``mannwhitneyu``);
the functions here check their input and say what the result means. Notebook 05 has the
learner write a bootstrap by hand and checks it against :func:`bootstrap_ci`. Nothing here
imports Ray.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import scipy.stats

BENCHMARK_FORMAT = "time-to-solve/v2"
"""The results file format :func:`load_benchmark` reads (the benchmark's ``RESULTS_FORMAT``)."""


@dataclasses.dataclass(frozen=True)
class Interval:
    """A point estimate (the statistic on the data itself) with a confidence interval."""

    estimate: float
    low: float
    high: float
    confidence: float

    @property
    def width(self) -> float:
        return self.high - self.low

    def __str__(self) -> str:
        return (
            f"{_shown(self.estimate)} ({100 * self.confidence:g}% CI {_shown(self.low)} to "
            f"{_shown(self.high)})"
        )


def _shown(value: float) -> str:
    """A number as a table would show it: 20,535 and 418.3 (not 2.054e+04)."""
    return f"{value:,.0f}" if abs(value) >= 1000 else f"{value:.4g}"


def _sample(values: Any, name: str = "values", *, minimum: int = 1) -> np.ndarray:
    """``values`` as a 1-D float array of at least ``minimum`` finite numbers, else an error."""
    array = np.asarray(values, dtype=float)
    if array.ndim != 1 or array.size == 0:
        raise ValueError(
            f"{name} must be a non-empty 1-D sequence of numbers, got shape {array.shape}."
        )
    if array.size < minimum:
        raise ValueError(
            f"{name} holds {array.size} number; a bootstrap needs at least {minimum} (every "
            "resample of one value is that value). Fix: evaluate more episodes or seeds."
        )
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} holds NaN or infinite numbers: {array.tolist()}.")
    return array


def _percentile_bootstrap(
    samples: tuple[np.ndarray, ...],
    statistic: Callable[..., Any],
    *,
    confidence: float,
    resamples: int,
    seed: int,
) -> Interval:
    """``scipy.stats.bootstrap``'s percentile interval, each sample resampled on its own.

    ``statistic`` reduces its samples along ``axis``, as scipy calls it (with ``axis=-1``).
    """
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be between 0 and 1, e.g. 0.95, got {confidence!r}.")
    if resamples < 100:
        raise ValueError(f"resamples must be at least 100, got {resamples!r}.")
    result = scipy.stats.bootstrap(
        samples,
        statistic,
        n_resamples=resamples,
        vectorized=True,
        axis=-1,
        confidence_level=confidence,
        method="percentile",
        rng=seed,
    )
    low, high = result.confidence_interval
    return Interval(float(statistic(*samples, axis=-1)), float(low), float(high), confidence)


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    *,
    statistic: Callable[..., Any] = np.mean,
    confidence: float = 0.95,
    resamples: int = 10_000,
    seed: int = 0,
) -> Interval:
    """Percentile-bootstrap confidence interval of ``statistic(values)`` (SciPy's).

    ``scipy.stats.bootstrap(method="percentile")`` draws ``resamples`` samples of
    ``len(values)`` values *with replacement*, computes the statistic on each, and returns the
    middle ``confidence`` share of those replicates. The interval is about the population the
    values came from (more episodes, more seeds), not about the values themselves. With very
    few values (5 seeds, say) it is too narrow rather than too wide: a resample never holds a
    value outside the ones observed.

    ``values`` holds one number per independent unit (an episode's return, a seed's result),
    at least two; ``statistic`` reduces an array along ``axis=-1``, as ``np.median`` does.

    >>> interval = bootstrap_ci([500.0, 500.0, 480.0, 500.0, 310.0])
    >>> interval.estimate, interval.low <= interval.estimate <= interval.high
    (458.0, True)
    """
    return _percentile_bootstrap(
        (_sample(values, minimum=2),),
        statistic,
        confidence=confidence,
        resamples=resamples,
        seed=seed,
    )


def bootstrap_ci_two(
    first: Sequence[float] | np.ndarray,
    second: Sequence[float] | np.ndarray,
    *,
    statistic: Callable[[np.ndarray, np.ndarray], Any],
    confidence: float = 0.95,
    resamples: int = 10_000,
    seed: int = 0,
) -> Interval:
    """Percentile-bootstrap interval of a statistic comparing two independent samples.

    Each sample is resampled on its own (the two groups of runs share nothing but their seed
    numbers). ``statistic`` takes two arrays and reduces along the last axis, e.g.
    ``lambda a, b: np.median(a, axis=-1) / np.median(b, axis=-1)`` for the ratio of the
    medians.
    """
    a, b = _sample(first, "first", minimum=2), _sample(second, "second", minimum=2)
    return _percentile_bootstrap(
        (a, b),
        lambda x, y, axis: statistic(x, y),  # It reduces the last axis, which scipy asks for.
        confidence=confidence,
        resamples=resamples,
        seed=seed,
    )


@dataclasses.dataclass(frozen=True)
class RankTest:
    """The result of :func:`rank_test`."""

    difference: float
    """The first group's mean rank minus the second's."""

    p_value: float
    """Two-sided, of the exact Mann-Whitney test."""


def rank_test(
    first: Sequence[float] | np.ndarray, second: Sequence[float] | np.ndarray
) -> RankTest:
    """Two-sided exact rank test (``scipy.stats.mannwhitneyu``): do one group's values tend to
    be smaller?

    The values are replaced by their ranks in the pooled sample (ties share their average
    rank), so the test ignores by how much the values differ and one extreme run cannot
    dominate it. ``method="exact"`` makes no correction for ties. With 5 and 5 runs, complete
    separation (every run of one group below every run of the other) gives the smallest
    p-value possible, 2/252 (0.008).

    >>> round(rank_test([1, 2, 3, 4, 5], [6, 7, 8, 9, 10]).p_value, 4)
    0.0079
    """
    a, b = _sample(first, "first"), _sample(second, "second")
    ranks = scipy.stats.rankdata(np.concatenate([a, b]))
    difference = float(ranks[: a.size].mean() - ranks[a.size :].mean())
    result = scipy.stats.mannwhitneyu(a, b, alternative="two-sided", method="exact")
    return RankTest(difference, float(result.pvalue))


def area_under_curve(
    history: pd.DataFrame,
    *,
    budget: float,
    x: str = "env_steps",
    y: str = "eval_return_mean",
) -> float:
    """A run's return averaged over the first ``budget`` units of ``x``: the normalised area.

    The curve joins the run's evaluations (rows where ``y`` is a number) with straight lines.
    Before the first evaluation it is held at the first one's value (the course trains nothing
    before ``learning_starts``, so the first evaluation is the untrained network's return);
    after the last one it is held at the last value: a run that stopped when it solved is
    counted as staying solved until the budget, which is an assumption. Dividing the area by
    ``budget`` gives a number in return units: 500 for a run solved from the start.

    >>> curve = pd.DataFrame({"env_steps": [1000, 2000], "eval_return_mean": [0.0, 500.0]})
    >>> area_under_curve(curve, budget=4000)  # 0 to 1000 at 0, a ramp, then 500 to 4000
    312.5
    """
    if not budget > 0:
        raise ValueError(f"budget must be a positive number of {x}, got {budget!r}.")
    missing = [column for column in (x, y) if column not in history.columns]
    if missing:
        raise ValueError(f"The history has no column(s) {missing}; it has {list(history.columns)}.")
    points = history[[x, y]].apply(pd.to_numeric, errors="coerce").dropna().sort_values(x)
    if points.empty:
        raise ValueError(f"The history has no row with numbers in both {x!r} and {y!r}.")
    xs = points[x].to_numpy(dtype=float)
    ys = points[y].to_numpy(dtype=float)
    grid = np.concatenate([[0.0], xs[(xs > 0) & (xs < budget)], [float(budget)]])
    values = np.interp(grid, xs, ys)
    return float(np.trapezoid(values, grid) / budget)


@dataclasses.dataclass(frozen=True)
class BenchmarkResults:
    """``benchmarks/results.json`` as tables.

    Attributes:
        records: One row per run: ``config``, ``seed``, ``solved``, ``wall_s`` (from before
            ``ray.init`` to the solving evaluation), ``env_steps``, ``steps_per_s``, ...,
            ``session`` (the key of the measuring session in :attr:`sessions`).
        sessions: Session key -> when, how and where it was measured (``date``,
            ``command``, ``machine``, ``versions``, ``code``, ``note``).
        curves: ``(config, seed)`` -> that run's learning curve, one row per iteration;
            runs measured without curves are absent.
    """

    records: pd.DataFrame
    sessions: dict[str, dict[str, Any]]
    curves: dict[tuple[str, int], pd.DataFrame]

    def runs(self, config: str) -> pd.DataFrame:
        """The records of one configuration, by seed."""
        rows = self.records[self.records["config"] == config]
        if rows.empty:
            raise KeyError(
                f"No benchmark runs of {config!r}; the file has "
                f"{sorted(self.records['config'].unique())}."
            )
        return rows.set_index("seed").sort_index()

    def histories(self, config: str) -> list[pd.DataFrame]:
        """The learning curves of one configuration's runs, in seed order (for plotting)."""
        seeds = self.runs(config).index
        lacking = [seed for seed in seeds if (config, seed) not in self.curves]
        if lacking:
            raise KeyError(
                f"The runs of {config!r} with seeds {lacking} have no learning curve in the "
                "file (measured before curves were recorded). Re-run them: python "
                f"benchmarks/time_to_solve.py --configs {config} --json FILE --merge"
            )
        return [self.curves[(config, seed)] for seed in seeds]

    def session_of(self, config: str) -> dict[str, Any]:
        """When, how and where one configuration's runs were measured (all in one session)."""
        keys = sorted(self.runs(config)["session"].unique())
        if len(keys) != 1:
            raise ValueError(f"The runs of {config!r} come from several sessions: {keys}.")
        return self.sessions[keys[0]]


def load_benchmark(path: str | Path) -> BenchmarkResults:
    """Reads a results file of ``benchmarks/time_to_solve.py --json``.

    From a notebook, ``path`` is ``Path("../benchmarks/results.json")``: the committed
    results are in the repository, not in the installed package.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"No benchmark results at {path}. Make them with: python "
            f"benchmarks/time_to_solve.py --json {path}"
        )
    content = json.loads(path.read_text(encoding="utf-8"))
    if not isinstance(content, dict) or content.get("format") != BENCHMARK_FORMAT:
        found = content.get("format") if isinstance(content, dict) else type(content).__name__
        raise ValueError(
            f"{path} is not a benchmark results file of format {BENCHMARK_FORMAT!r} (found "
            f"{found!r}). Write it again with benchmarks/time_to_solve.py --json."
        )
    records = [{k: v for k, v in r.items() if k != "curve"} for r in content["records"]]
    curves = {
        (r["config"], r["seed"]): pd.DataFrame(r["curve"]).astype(float)
        for r in content["records"]
        if "curve" in r
    }
    return BenchmarkResults(pd.DataFrame(records), dict(content["sessions"]), curves)
