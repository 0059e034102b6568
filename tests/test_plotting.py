"""Tests of course_utils.plotting: learning curves, comparisons, episode signals."""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
import pytest
from matplotlib.collections import PolyCollection
from matplotlib.figure import Figure

from course_utils.plotting import (
    CARTPOLE_SIGNAL_LABELS,
    EVALUATION_LABEL,
    plot_comparison,
    plot_learning_curve,
    plot_signals,
)

NAN = math.nan


def make_history(
    returns: list[float], *, every: int = 3, steps_per_iteration: int = 1000
) -> list[dict[str, float]]:
    """One row per iteration; an evaluation every ``every`` iterations, NaN in between."""
    return [
        {
            "training_iteration": i + 1,
            "env_steps": (i + 1) * steps_per_iteration,
            "episode_return_mean": value,
            "eval_return_mean": value + 10 if (i + 1) % every == 0 else NAN,
        }
        for i, value in enumerate(returns)
    ]


HISTORY = make_history([NAN, 20.0, 35.0, 80.0, 150.0, 260.0, 400.0, 480.0, 500.0, 500.0])


def lines_by_label(ax) -> dict[str, matplotlib.lines.Line2D]:
    return {line.get_label(): line for line in ax.get_lines()}


def legend_texts(ax) -> list[str]:
    return [text.get_text() for text in ax.get_legend().get_texts()]


def cartpole_observations(steps: int = 30) -> list[dict[str, np.ndarray]]:
    t = np.arange(steps)
    return [
        {
            "cart": np.array([0.01 * i, 0.1], dtype=np.float32),
            "pole": np.array([0.007 * i, -0.2], dtype=np.float32),
        }
        for i in t
    ]


# plot_learning_curve


def test_learning_curve_draws_training_evaluation_and_target():
    figure = plot_learning_curve(HISTORY)

    assert isinstance(figure, Figure)
    assert len(figure.axes) == 1
    ax = figure.axes[0]
    lines = lines_by_label(ax)
    assert set(lines) == {"training (mean episode return)", EVALUATION_LABEL, "target (475)"}

    training = lines["training (mean episode return)"]
    assert len(training.get_xdata()) == 9  # the NaN of the first iteration is skipped
    assert list(training.get_xdata())[:2] == [2000, 3000]

    evaluation = lines[EVALUATION_LABEL]
    expected = [
        row["eval_return_mean"] for row in HISTORY if not math.isnan(row["eval_return_mean"])
    ]
    assert len(evaluation.get_xdata()) == len(expected) == 3
    assert list(evaluation.get_ydata()) == expected
    assert evaluation.get_linestyle() == "None" and evaluation.get_marker() == "o"

    target = lines["target (475)"]
    assert list(target.get_ydata()) == [475.0, 475.0]
    assert target.get_linestyle() == "--"

    assert ax.get_xlabel() == "environment steps"
    assert ax.get_ylabel() == "episode return"
    assert ax.get_title() == "Learning curve"
    assert len(legend_texts(ax)) == 3


def test_learning_curve_from_a_dataframe_matches_the_list_of_dicts():
    from_rows = plot_learning_curve(HISTORY).axes[0].get_lines()
    from_frame = plot_learning_curve(pd.DataFrame(HISTORY)).axes[0].get_lines()

    assert len(from_rows) == len(from_frame) == 3
    for a, b in zip(from_rows, from_frame, strict=True):
        np.testing.assert_array_equal(a.get_ydata(), b.get_ydata())


def test_learning_curve_without_evaluations_or_target():
    no_eval_column = [{k: v for k, v in row.items() if k != "eval_return_mean"} for row in HISTORY]
    all_nan = [{**row, "eval_return_mean": NAN} for row in HISTORY]

    for history in (no_eval_column, all_nan):
        labels = set(lines_by_label(plot_learning_curve(history).axes[0]))
        assert EVALUATION_LABEL not in labels
        assert len(labels) == 2
    bare = plot_learning_curve(HISTORY, target=None, eval_column=None, title=None).axes[0]
    assert len(bare.get_lines()) == 1
    assert bare.get_title() == ""


def test_learning_curve_other_columns():
    figure = plot_learning_curve(HISTORY, x="training_iteration", target=200.0)
    ax = figure.axes[0]

    assert ax.get_xlabel() == "training iteration"
    assert list(lines_by_label(ax)["target (200)"].get_ydata()) == [200.0, 200.0]


def test_learning_curve_of_nested_rllib_results():
    results = [
        {"num_env_steps_sampled_lifetime": 1000 * i, "env_runners": {"episode_return_mean": r}}
        for i, r in enumerate([10.0, 30.0, 90.0], start=1)
    ]
    figure = plot_learning_curve(
        results, x="num_env_steps_sampled_lifetime", y="env_runners/episode_return_mean"
    )

    training = figure.axes[0].get_lines()[0]
    assert list(training.get_ydata()) == [10.0, 30.0, 90.0]


def test_missing_columns_are_named_with_the_available_ones():
    expected = (
        "The history has no column(s) ['reward']. Available columns: ['training_iteration', "
        "'env_steps', 'episode_return_mean', 'eval_return_mean']."
    )
    with pytest.raises(ValueError, match=re.escape(expected)):
        plot_learning_curve(HISTORY, y="reward")


def test_empty_history_is_refused():
    with pytest.raises(ValueError, match=r"history is empty"):
        plot_learning_curve([])


def test_learning_curve_on_given_axes_uses_their_figure():
    figure, (left, right) = plt.subplots(1, 2)
    try:
        returned = plot_learning_curve(HISTORY, ax=right)
        assert returned is figure
        assert len(right.get_lines()) == 3
        assert len(left.get_lines()) == 0
    finally:
        plt.close(figure)


def test_figures_are_not_left_open_in_pyplot():
    # A live learning curve redraws every iteration; open figures would pile up and be shown
    # again at the end of the notebook cell.
    before = plt.get_fignums()
    for _ in range(3):
        plot_learning_curve(HISTORY)
        plot_signals(cartpole_observations())
    assert plt.get_fignums() == before


def test_headless_backend_only_when_none_was_chosen():
    if not os.environ.get("MPLBACKEND"):
        assert matplotlib.get_backend().lower() == "agg"
    # A backend chosen before the import is kept, as in a Jupyter kernel.
    code = (
        "import matplotlib; matplotlib.use('svg'); import course_utils.plotting; "
        "print(matplotlib.get_backend())"
    )
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True
    )
    assert result.stdout.strip() == "svg"


# plot_comparison


def test_comparison_of_single_runs():
    curves = {
        "dict observation": HISTORY,
        "flattened": pd.DataFrame(make_history([10.0, 50.0, 120.0, 300.0])),
    }
    ax = plot_comparison(curves).axes[0]

    assert legend_texts(ax) == ["dict observation", "flattened", "target (475)"]
    lines = lines_by_label(ax)
    assert len(lines["flattened"].get_xdata()) == 4
    assert lines["dict observation"].get_color() != lines["flattened"].get_color()
    assert ax.get_ylabel() == "mean episode return"
    assert not [c for c in ax.collections if isinstance(c, PolyCollection)]


def test_comparison_of_seeds_draws_mean_and_min_max_band():
    seeds = [
        make_history([10.0, 100.0, 300.0]),
        make_history([20.0, 200.0, 400.0]),
        make_history([30.0, 150.0, 500.0]),
    ]
    ax = plot_comparison({"dict": seeds, "flat": make_history([5.0, 50.0, 90.0])}).axes[0]

    label = "dict (mean of 3 runs, band: min to max)"
    assert legend_texts(ax) == [label, "flat", "target (475)"]
    mean_line = lines_by_label(ax)[label]
    np.testing.assert_allclose(mean_line.get_ydata(), [20.0, 150.0, 400.0])
    bands = [c for c in ax.collections if isinstance(c, PolyCollection)]
    assert len(bands) == 1
    band_y = bands[0].get_paths()[0].vertices[:, 1]
    assert band_y.min() == pytest.approx(10.0) and band_y.max() == pytest.approx(500.0)


def test_comparison_interpolates_runs_with_different_steps():
    first = make_history([0.0, 100.0, 200.0], steps_per_iteration=1000)  # 1000 .. 3000
    second = make_history([0.0, 150.0, 300.0, 450.0], steps_per_iteration=750)  # 750 .. 3000
    ax = plot_comparison({"seeds": [first, second]}, target=None).axes[0]

    mean_line = ax.get_lines()[0]
    x = np.asarray(mean_line.get_xdata())
    assert x.min() == 1000 and x.max() == 3000  # only where both runs have data
    np.testing.assert_allclose(mean_line.get_ydata()[x == 3000], [(200.0 + 450.0) / 2])


def test_comparison_errors_name_the_run_and_columns():
    with pytest.raises(ValueError, match=r"at least one curve"):
        plot_comparison({})
    with pytest.raises(ValueError, match=re.escape("The history of 'flat' has no column(s) ['x']")):
        plot_comparison({"dict": pd.DataFrame(HISTORY).assign(x=1), "flat": HISTORY}, x="x")
    with pytest.raises(ValueError, match=r"list of runs is empty"):
        plot_comparison({"dict": []})
    with pytest.raises(TypeError, match=r"got int"):
        plot_comparison({"dict": 3})
    early = make_history([1.0, 2.0])
    late = [{**row, "env_steps": row["env_steps"] + 10_000} for row in early]
    with pytest.raises(ValueError, match=r"share no range of 'env_steps'"):
        plot_comparison({"dict": [early, late]})


# plot_signals


def test_cartpole_signals_in_a_labelled_2x2_grid():
    observations = cartpole_observations(30)
    figure = plot_signals(observations)

    assert len(figure.axes) == 4
    titles = [ax.get_title() for ax in figure.axes]
    assert titles == ['obs["cart"][0]', 'obs["cart"][1]', 'obs["pole"][0]', 'obs["pole"][1]']
    assert [ax.get_ylabel() for ax in figure.axes] == [
        "cart position [m]",
        "cart velocity [m/s]",
        "pole angle [rad]",
        "pole angular velocity [rad/s]",
    ]
    assert [ax.get_xlabel() for ax in figure.axes] == ["", "", "time [s]", "time [s]"]
    position = figure.axes[0].get_lines()[0]
    np.testing.assert_allclose(position.get_xdata(), np.arange(30) * 0.02)
    np.testing.assert_allclose(position.get_ydata(), [0.01 * i for i in range(30)], atol=1e-6)
    assert figure.get_suptitle() == "Observations over one episode"


def test_cartpole_termination_thresholds_are_dashed_lines():
    figure = plot_signals(cartpole_observations())
    cart_x, cart_v, pole_angle, pole_v = figure.axes

    def threshold_levels(ax):
        return sorted(
            line.get_ydata()[0] for line in ax.get_lines() if line.get_linestyle() == "--"
        )

    assert threshold_levels(cart_x) == pytest.approx([-2.4, 2.4])
    assert threshold_levels(pole_angle) == pytest.approx([-0.2095, 0.2095], abs=1e-4)
    assert threshold_levels(cart_v) == threshold_levels(pole_v) == []  # velocities: no limit
    assert legend_texts(cart_x) == ["episode ends (±2.4)"]


def test_signals_layout_follows_the_keys_and_vector_lengths():
    observations = [
        {"position": np.array([i, 2 * i, -i]), "speed": np.float32(i % 3)} for i in range(20)
    ]
    labels = {"position": ["x", "y", "z"]}
    figure = plot_signals(observations, dt=None, labels=labels, title=None)

    assert len(figure.axes) == 4  # 3 + 1; the two empty cells of the 2x3 grid are removed
    assert [ax.get_ylabel() for ax in figure.axes] == ["x", "y", "z", "speed[0]"]
    # The bottom of each column: "speed" below "x", "position" itself for y and z.
    assert [ax.get_xlabel() for ax in figure.axes] == ["", "step", "step", "step"]
    assert all(len(ax.get_lines()) == 1 for ax in figure.axes)  # no CartPole thresholds here
    assert figure.get_suptitle() == ""


def test_signals_of_chosen_keys_and_without_thresholds():
    figure = plot_signals(cartpole_observations(), keys=["pole"], thresholds={})

    assert [ax.get_ylabel() for ax in figure.axes] == CARTPOLE_SIGNAL_LABELS["pole"]
    assert all(len(ax.get_lines()) == 1 for ax in figure.axes)


def test_signals_input_errors():
    observations = cartpole_observations(5)
    with pytest.raises(ValueError, match=r"got no observations"):
        plot_signals([])
    with pytest.raises(ValueError, match=re.escape("labels['cart'] has 1 entries")):
        plot_signals(observations, labels={"cart": ["x"]})
    with pytest.raises(ValueError, match=re.escape("No key(s) ['image']")):
        plot_signals(observations, keys=["image"])
    with pytest.raises(ValueError, match=r"holds 64 numbers \(shape \(8, 8\)\).*keys=\[\.\.\.\]"):
        plot_signals([{"image": np.zeros((8, 8)), "v": np.zeros(2)}])
    with pytest.raises(ValueError, match=r"dt must be a positive number"):
        plot_signals(observations, dt=0)
    with pytest.raises(ValueError, match=r"expects dict observations"):
        plot_signals([np.zeros(4)])
    with pytest.raises(ValueError, match=r"Every observation must hold 'pole'"):
        plot_signals([*observations, {"cart": np.zeros(2)}])
