"""Tests of course_utils.analysis: bootstrap intervals, the rank test, areas, the committed
benchmark file."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from course_utils.analysis import (
    BENCHMARK_FORMAT,
    Interval,
    area_under_curve,
    bootstrap_ci,
    bootstrap_ci_two,
    load_benchmark,
    rank_test,
)
from course_utils.envs import REWARD_THRESHOLD

COMMITTED_BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "results.json"

# --- bootstrap intervals ----------------------------------------------------------------------


def test_bootstrap_interval_holds_the_estimate_and_repeats_with_its_seed():
    values = np.random.default_rng(0).normal(300, 50, size=40)
    interval = bootstrap_ci(values)
    assert interval.estimate == pytest.approx(values.mean())
    assert interval.low < interval.estimate < interval.high
    assert bootstrap_ci(values) == interval
    assert bootstrap_ci(values, seed=1) != interval


def test_bootstrap_interval_of_the_mean_is_about_the_normal_one_for_normal_data():
    """For 400 normal values, mean +- 1.96 standard errors is a good interval; the bootstrap's
    ends lie within a tenth of its width of it."""
    values = np.random.default_rng(1).normal(0, 1, size=400)
    interval = bootstrap_ci(values)
    standard_error = values.std(ddof=1) / math.sqrt(values.size)
    width = 2 * 1.96 * standard_error
    assert interval.low == pytest.approx(values.mean() - width / 2, abs=0.1 * width)
    assert interval.high == pytest.approx(values.mean() + width / 2, abs=0.1 * width)


def test_bootstrap_intervals_cover_the_true_mean_about_as_often_as_they_say():
    rng = np.random.default_rng(2)
    hits = 0
    for i in range(200):
        interval = bootstrap_ci(rng.normal(5.0, 2.0, size=60), resamples=1_000, seed=i)
        hits += interval.low <= 5.0 <= interval.high
    assert 0.88 <= hits / 200 <= 0.99


def test_constant_values_give_a_zero_width_interval_and_more_data_a_narrower_one():
    assert bootstrap_ci([500.0] * 20) == Interval(500.0, 500.0, 500.0, 0.95)
    rng = np.random.default_rng(3)
    few, many = rng.normal(size=20), rng.normal(size=2_000)
    assert bootstrap_ci(many).width < bootstrap_ci(few).width / 5


def test_a_lower_confidence_gives_a_narrower_interval_and_any_statistic_works():
    values = np.random.default_rng(4).exponential(100, size=50)
    assert bootstrap_ci(values, confidence=0.8).width < bootstrap_ci(values).width
    median = bootstrap_ci(values, statistic=np.median)
    assert median.estimate == pytest.approx(np.median(values))
    # A median of resamples is always one of the values (odd size) or a mean of two.
    assert median.low >= values.min() and median.high <= values.max()


def test_interval_text_shows_large_numbers_plainly():
    assert str(Interval(5154.0, 2070.0, 20535.0, 0.95)) == "5,154 (95% CI 2,070 to 20,535)"
    assert str(Interval(418.29, 366.2, 463.7, 0.9)) == "418.3 (90% CI 366.2 to 463.7)"


@pytest.mark.parametrize(
    ("values", "kwargs", "message"),
    [
        ([], {}, "non-empty 1-D"),
        ([[1.0, 2.0]], {}, "non-empty 1-D"),
        ([1.0, math.nan], {}, "NaN or infinite"),
        ([1.0], {}, "at least 2"),
        ([1.0, 2.0], {"confidence": 95}, "between 0 and 1"),
        ([1.0, 2.0], {"resamples": 10}, "at least 100"),
    ],
)
def test_bootstrap_refuses_bad_input_clearly(values, kwargs, message):
    with pytest.raises(ValueError, match=message):
        bootstrap_ci(values, **kwargs)


def test_two_sample_interval_of_a_ratio_resamples_each_group_on_its_own():
    rng = np.random.default_rng(5)
    a, b = rng.normal(100, 10, size=30), rng.normal(200, 20, size=30)

    def ratio(x, y):
        return np.mean(x, axis=-1) / np.mean(y, axis=-1)

    interval = bootstrap_ci_two(a, b, statistic=ratio)
    assert interval.estimate == pytest.approx(a.mean() / b.mean())
    assert interval.low < 0.5 < interval.high
    same = bootstrap_ci_two(a, a, statistic=ratio)
    assert same.estimate == 1.0 and same.low < 1.0 < same.high
    with pytest.raises(ValueError, match="second"):
        bootstrap_ci_two(a, [], statistic=ratio)


# --- rank tests ---------------------------------------------------------------------------


def test_rank_test_is_the_exact_mann_whitney_test():
    """Complete separation of 5 and 5 gives 2/252; the statistic is the difference of the mean
    ranks; only the order matters (a monotone change of the values changes nothing)."""
    separated = rank_test([1, 2, 3, 4, 5], [6, 7, 8, 9, 100])
    assert separated.p_value == pytest.approx(2 / 252) and separated.difference == -5.0
    steps_dict = [3081, 2070, 6177, 5154, 20535]
    steps_flat = [10287, 19528, 16519, 5112, 23794]
    test = rank_test(steps_dict, steps_flat)
    assert test.p_value == pytest.approx(56 / 252)  # U = 6: 28 splits as extreme per side
    assert rank_test(np.log(steps_dict), np.log(steps_flat)) == test


def test_rank_test_gives_ties_their_average_rank():
    test = rank_test([1.0, 2.0, 2.0], [2.0, 3.0, 4.0])
    # Ranks 1, 3, 3 | 3, 5, 6: means 7/3 and 14/3.
    assert test.difference == pytest.approx(7 / 3 - 14 / 3)


# --- area under the curve ---------------------------------------------------------------------


def curve(steps: list[float], returns: list[float]) -> pd.DataFrame:
    return pd.DataFrame({"env_steps": steps, "eval_return_mean": returns})


def test_area_of_a_constant_curve_is_its_value():
    assert area_under_curve(curve([1000, 2000], [200.0, 200.0]), budget=5000) == 200.0


def test_area_holds_the_first_value_before_and_the_last_after():
    history = curve([1000, 2000], [0.0, 500.0])
    # 0-1000 at 0, a ramp to 500 (area 250,000), then 500 up to 4,000 (1,000,000).
    assert area_under_curve(history, budget=4000) == pytest.approx(312.5)
    assert area_under_curve(history, budget=500) == 0.0


def test_area_skips_rows_without_evaluation_and_cuts_at_the_budget():
    history = curve([1000, 1500, 2000, 3000], [100.0, math.nan, 300.0, 500.0])
    # 0-1000: 100; 1000-2000: ramp 100->300; 2000-2500: ramp 300->400.
    expected = (100 * 1000 + 200 * 1000 + 350 * 500) / 2500
    assert area_under_curve(history, budget=2500) == pytest.approx(expected)
    assert area_under_curve(history.iloc[::-1], budget=2500) == pytest.approx(expected)


def test_area_of_another_column_and_its_errors():
    history = curve([1000, 2000], [100.0, 200.0]).assign(episode_return_mean=[10.0, 10.0])
    assert area_under_curve(history, budget=3000, y="episode_return_mean") == 10.0
    with pytest.raises(ValueError, match="positive"):
        area_under_curve(history, budget=0)
    with pytest.raises(ValueError, match="no column"):
        area_under_curve(history, budget=1000, y="missing")
    with pytest.raises(ValueError, match="no row with numbers"):
        area_under_curve(curve([1000], [math.nan]), budget=1000)


# --- the committed benchmark ------------------------------------------------------------------


def test_committed_benchmark_has_curves_of_both_models_for_seeds_0_to_9():
    """Notebook 05 compares the two models over these records: ten seeds each, every curve
    ending at its record's env steps, and a record solved exactly when its last evaluation
    and the confirmation after it reached the threshold (the confirmed mean is kept)."""
    benchmark = load_benchmark(COMMITTED_BENCHMARK)
    for config in ("dict", "flat"):
        runs = benchmark.runs(config)
        assert list(runs.index) == list(range(10))
        for (seed, record), history in zip(
            runs.iterrows(), benchmark.histories(config), strict=True
        ):
            assert history["env_steps"].iloc[-1] == record["env_steps"], (config, seed)
            last_eval = history["eval_return_mean"].dropna().iloc[-1]
            confirmed = history["confirm_return_mean"].iloc[-1]
            solved = last_eval >= REWARD_THRESHOLD and confirmed >= REWARD_THRESHOLD
            assert solved == record["solved"], (config, seed)
            assert record["confirmed_return"] == round(confirmed, 1), (config, seed)
        session = benchmark.session_of(config)
        assert {"date", "command", "machine", "versions", "code", "note"} <= set(session)


def test_benchmark_runs_without_curves_say_how_to_get_them():
    benchmark = load_benchmark(COMMITTED_BENCHMARK)
    if ("dict_stock_replay", 0) not in benchmark.curves:
        with pytest.raises(KeyError, match="no learning curve"):
            benchmark.histories("dict_stock_replay")
    with pytest.raises(KeyError, match="No benchmark runs of 'nonsense'"):
        benchmark.runs("nonsense")


def test_load_benchmark_refuses_other_files_clearly(tmp_path):
    with pytest.raises(FileNotFoundError, match=r"time_to_solve\.py --json"):
        load_benchmark(tmp_path / "missing.json")
    old = tmp_path / "old.json"
    old.write_text(json.dumps([{"config": "dict", "seed": 0}]))
    with pytest.raises(ValueError, match=BENCHMARK_FORMAT):
        load_benchmark(old)


def test_session_of_refuses_runs_from_two_sessions(tmp_path):
    content = {
        "format": BENCHMARK_FORMAT,
        "sessions": {"a": {"date": "a"}, "b": {"date": "b"}},
        "records": [
            {"config": "dict", "seed": 0, "session": "a"},
            {"config": "dict", "seed": 1, "session": "b"},
        ],
    }
    path = tmp_path / "results.json"
    path.write_text(json.dumps(content))
    with pytest.raises(ValueError, match="several sessions"):
        load_benchmark(path).session_of("dict")
