"""Figures of the course: learning curves, comparisons of runs, the signals of an episode.

Every function returns a matplotlib ``Figure`` and never calls ``plt.show()``. In a notebook,
make the call the last line of a cell (or pass the figure to ``IPython.display.display``) and
the figure appears once; ``fig.savefig(path)`` writes it to a file anywhere. The figures are
closed in pyplot as soon as they are drawn, so they are not shown a second time at the end of
the cell, and a live learning curve redrawn every iteration does not pile up open figures.

Backend: in a Jupyter kernel matplotlib's own choice (the inline backend) is kept. Elsewhere,
if nothing has chosen a backend yet (neither ``MPLBACKEND`` nor ``matplotlib.use``), this
module selects ``Agg``, which draws without a screen, so scripts and CI never need a display.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Mapping, Sequence
from typing import Any

import matplotlib
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from course_utils.envs import CART_X_LIMIT, POLE_ANGLE_LIMIT


def _select_headless_backend_if_unset() -> None:
    # A Jupyter kernel sets MPLBACKEND to its inline backend; replacing it would stop figures
    # from showing in the notebook, so only a process that chose nothing gets Agg. Importing
    # pyplot does not choose a backend yet (the first figure does), so this may run after it.
    if "ipykernel" in sys.modules or os.environ.get("MPLBACKEND"):
        return
    if matplotlib.get_backend(auto_select=False) is None:
        matplotlib.use("Agg")


_select_headless_backend_if_unset()

History = pd.DataFrame | Sequence[Mapping[str, Any]] | Mapping[str, Sequence[Any]]
"""One run's training history, one row per training iteration: a DataFrame, a list of dicts
(nested dicts such as raw RLlib results become ``"outer/inner"`` columns), or a dict of
columns."""

CARTPOLE_SIGNAL_LABELS: dict[str, list[str]] = {
    "cart": ["cart position [m]", "cart velocity [m/s]"],
    "pole": ["pole angle [rad]", "pole angular velocity [rad/s]"],
}
"""Axis labels of the dict CartPole's four signals, by observation key and index."""

CARTPOLE_TERMINATION_THRESHOLDS: dict[str, list[float | None]] = {
    # The observation space is twice as wide as the region in which the episode goes on.
    "cart": [CART_X_LIMIT / 2, None],  # 2.4 m: the cart's centre reaches the edge
    "pole": [POLE_ANGLE_LIMIT / 2, None],  # 0.2095 rad = 12 degrees: the pole has fallen
}
"""Values whose crossing (in either sign) ends a CartPole episode; ``None``: no limit."""

MAX_SIGNALS_PER_KEY = 8
"""More numbers than this under one key (an image, say) would give a wall of tiny plots."""

TARGET_LINE_LABEL = "target"
EVALUATION_LABEL = "greedy evaluation"
THRESHOLD_LABEL = "episode ends"

_AXIS_LABELS = {
    "env_steps": "environment steps",
    "num_env_steps_sampled_lifetime": "environment steps",
    "training_iteration": "training iteration",
    "iteration": "training iteration",
    "time_s": "time [s]",
    "time_total_s": "time [s]",
    "episode_return_mean": "mean episode return",
    "eval_return_mean": "greedy evaluation return",
}


def plot_learning_curve(
    history: History,
    *,
    x: str = "env_steps",
    y: str = "episode_return_mean",
    target: float | None = 475.0,
    eval_column: str | None = "eval_return_mean",
    ax: Axes | None = None,
    title: str | None = "Learning curve",
) -> Figure:
    """Plots one run's training return against ``x``, with evaluations and the target.

    Args:
        history: The run's history, one row per training iteration (see :data:`History`).
        x: Column for the horizontal axis.
        y: Column of the training return, drawn as a line; rows where it is NaN (no episode
            finished yet) are skipped.
        target: Return that counts as solved, drawn as a dashed line; ``None`` for none.
        eval_column: Column of greedy evaluation returns, NaN in iterations without an
            evaluation, drawn as points. Nothing is drawn when the column is missing or has no
            values; ``None`` to leave evaluations out.
        ax: Axes to draw on, e.g. one of several subplots; by default a new figure.
        title: Title of the axes; ``None`` for none.

    Returns:
        The figure that holds the plot.

    Raises:
        ValueError: If ``history`` is empty or lacks ``x`` or ``y``; the message lists the
            columns it has.
    """
    frame = _history_frame(history)
    _require_columns(frame, [x, y])
    figure, ax = _figure_and_axes(ax, figsize=(7.0, 4.0))

    training = _numeric_points(frame, x, y)
    ax.plot(training[x], training[y], color="C0", label=f"training ({_axis_label(y)})")
    if eval_column is not None and eval_column in frame.columns:
        evaluations = _numeric_points(frame, x, eval_column)
        if len(evaluations) > 0:
            ax.plot(
                evaluations[x],
                evaluations[eval_column],
                linestyle="none",
                marker="o",
                color="C1",
                label=EVALUATION_LABEL,
            )
    _finish_return_axes(ax, x=x, target=target, title=title)
    return figure


def plot_comparison(
    curves: Mapping[str, History | Sequence[History]],
    *,
    x: str = "env_steps",
    y: str = "episode_return_mean",
    target: float | None = 475.0,
    ax: Axes | None = None,
    title: str | None = "Comparison",
) -> Figure:
    """Plots several runs on one axes, one colour and legend entry per label.

    A label maps to one run's history, or to a list of histories (the same setup trained
    with different seeds): those are drawn as their mean with a band from their minimum to
    their maximum. Runs whose ``x`` values differ are interpolated onto the ``x`` values of
    all of them, within the range that every run covers.

    Args:
        curves: Label to a history or a list of histories, e.g.
            ``{"dict observation": dict_runs, "flattened": flat_runs}``.
        x: Column for the horizontal axis.
        y: Column to compare; NaN rows are skipped.
        target: Return that counts as solved, drawn as a dashed line; ``None`` for none.
        ax: Axes to draw on; by default a new figure.
        title: Title of the axes; ``None`` for none.

    Returns:
        The figure that holds the plot.

    Raises:
        ValueError: If ``curves`` or a label's runs are empty, a history lacks ``x`` or ``y``
            (the message lists the columns it has), or a label's runs share no ``x`` range.
        TypeError: If a value is neither a history nor a list of histories.
    """
    if not curves:
        raise ValueError(
            "plot_comparison needs at least one curve, e.g. {'dict': history_a, 'flat': history_b}."
        )
    figure, ax = _figure_and_axes(ax, figsize=(7.0, 4.0))
    for index, (label, value) in enumerate(curves.items()):
        color = f"C{index % 10}"
        runs = [_numeric_points(_checked(run, [x, y], label), x, y) for run in _runs_of(value)]
        if len(runs) == 1:
            ax.plot(runs[0][x], runs[0][y], color=color, label=label)
            continue
        grid, values = _align_runs(runs, x, y, label)
        ax.fill_between(grid, values.min(axis=0), values.max(axis=0), color=color, alpha=0.2)
        ax.plot(
            grid,
            values.mean(axis=0),
            color=color,
            label=f"{label} (mean of {len(runs)} runs, band: min to max)",
        )
    _finish_return_axes(ax, x=x, target=target, title=title, ylabel=_axis_label(y))
    return figure


def plot_signals(
    observations: Sequence[Mapping[str, Any]],
    *,
    dt: float | None = 0.02,
    labels: Mapping[str, Sequence[str]] | None = None,
    thresholds: Mapping[str, Sequence[float | None]] | None = None,
    keys: Sequence[str] | None = None,
    title: str | None = "Observations over one episode",
) -> Figure:
    """Plots every number of a dict observation over an episode, one subplot each.

    There is one row of subplots per dict key and one column per index of that key's
    vector, so the dict CartPole gives a 2x2 grid: ``obs["cart"][0]``, ``obs["cart"][1]``
    above ``obs["pole"][0]``, ``obs["pole"][1]``. Dashed lines mark where the episode ends.

    Args:
        observations: The observations of one episode in order, e.g.
            ``record_episode(...).observations``.
        dt: Seconds between observations (0.02 for CartPole) for a time axis in seconds;
            ``None`` to count steps instead.
        labels: Y-axis labels by key, one per index, e.g. ``{"cart": ["x [m]", "v [m/s]"]}``;
            they override :data:`CARTPOLE_SIGNAL_LABELS`. Other signals are labelled
            ``key[index]``.
        thresholds: Limits by key, one per index (``None``: no limit), drawn at plus and
            minus the value. By default :data:`CARTPOLE_TERMINATION_THRESHOLDS`; ``{}`` draws
            none.
        keys: Keys to plot, in this order; by default all keys of the first observation.
        title: Title of the figure; ``None`` for none.

    Returns:
        The figure, with one axes per plotted number.

    Raises:
        ValueError: If ``observations`` is empty or not dicts of one structure, a key holds
            more than :data:`MAX_SIGNALS_PER_KEY` numbers, ``labels`` or ``thresholds`` has
            the wrong length for a key, or ``dt`` is not positive.
    """
    if len(observations) == 0:
        raise ValueError(
            "plot_signals got no observations. Pass an episode's, e.g. "
            "record_episode(env, policy).observations."
        )
    if dt is not None and not dt > 0:
        raise ValueError(f"dt must be a positive number of seconds or None, got {dt!r}.")
    signals = _signals_by_key(observations, keys)
    label_table = {**CARTPOLE_SIGNAL_LABELS, **(labels or {})}
    limit_table = CARTPOLE_TERMINATION_THRESHOLDS if thresholds is None else thresholds
    user_tables = {"labels": labels or {}, "thresholds": thresholds or {}}
    for key, values in signals.items():
        for table_name, table in user_tables.items():
            if key in table and len(table[key]) != values.shape[1]:
                raise ValueError(
                    f"{table_name}[{key!r}] has {len(table[key])} entries, but "
                    f"observations[{key!r}] holds {values.shape[1]} numbers; give one per number."
                )

    row_count = len(signals)
    column_count = max(values.shape[1] for values in signals.values())
    figure, axes_grid = plt.subplots(
        row_count,
        column_count,
        figsize=(4.8 * column_count, 2.6 * row_count + 0.4),
        sharex=True,
        squeeze=False,
        layout="constrained",
    )
    plt.close(figure)  # see the module docstring: shown once, by whoever displays it

    step_count = next(iter(signals.values())).shape[0]
    times = np.arange(step_count) * dt if dt is not None else np.arange(step_count)
    for row, (key, values) in enumerate(signals.items()):
        key_labels = label_table.get(key)
        if key_labels is None or len(key_labels) != values.shape[1]:
            key_labels = [f"{key}[{index}]" for index in range(values.shape[1])]
        key_limits = limit_table.get(key)
        if key_limits is None or len(key_limits) != values.shape[1]:
            key_limits = [None] * values.shape[1]
        for column in range(column_count):
            ax = axes_grid[row, column]
            if column >= values.shape[1]:
                figure.delaxes(ax)  # a shorter vector than the longest: no empty frames
                continue
            ax.plot(times, values[:, column], color=f"C{row}")
            ax.set_title(f'obs["{key}"][{column}]')
            ax.set_ylabel(key_labels[column])
            ax.grid(alpha=0.3)
            limit = key_limits[column]
            if limit is not None:
                style = {"linestyle": "--", "color": "C3", "linewidth": 1}
                ax.axhline(limit, label=f"{THRESHOLD_LABEL} (±{limit:.4g})", **style)
                ax.axhline(-limit, **style)
                ax.legend(loc="upper left", fontsize="small")

    # Shared x axes label only the bottom row; where a shorter vector left a hole, the lowest
    # remaining subplot of that column carries the time axis instead.
    for column in range(column_count):
        lowest_row = max(
            row for row, values in enumerate(signals.values()) if values.shape[1] > column
        )
        bottom = axes_grid[lowest_row, column]
        bottom.set_xlabel("time [s]" if dt is not None else "step")
        bottom.xaxis.set_tick_params(labelbottom=True)
    if title is not None:
        figure.suptitle(title)
    return figure


def _history_frame(history: History) -> pd.DataFrame:
    if isinstance(history, pd.DataFrame):
        frame = history
    elif isinstance(history, Mapping):
        frame = pd.DataFrame(dict(history))
    elif isinstance(history, Sequence) and all(isinstance(row, Mapping) for row in history):
        # json_normalize flattens nested results ({"env_runners": {...}}) into "a/b" columns.
        frame = pd.json_normalize(list(history), sep="/")
    else:
        raise TypeError(
            "A history is a pandas DataFrame, a list of dicts (one per training iteration) or "
            f"a dict of columns; got {type(history).__name__}."
        )
    if frame.empty:
        raise ValueError(
            "The history is empty: it needs at least one row (one training iteration)."
        )
    return frame


def _require_columns(frame: pd.DataFrame, columns: Sequence[str], run: str | None = None) -> None:
    missing = [column for column in columns if column not in frame.columns]
    if missing:
        where = "The history" if run is None else f"The history of {run!r}"
        raise ValueError(
            f"{where} has no column(s) {missing}. Available columns: {list(frame.columns)}. "
            "Pass x=... and y=... to plot other columns."
        )


def _checked(history: History, columns: Sequence[str], run: str) -> pd.DataFrame:
    frame = _history_frame(history)
    _require_columns(frame, columns, run)
    return frame


def _numeric_points(frame: pd.DataFrame, x: str, y: str) -> pd.DataFrame:
    """The rows where both ``x`` and ``y`` are numbers, sorted by ``x``."""
    points = frame[[x, y]].apply(pd.to_numeric, errors="coerce").dropna()
    return points.sort_values(x)


def _runs_of(value: History | Sequence[History]) -> list[History]:
    """Tells one history (a DataFrame, a dict, a list of dicts) from a list of histories."""
    if isinstance(value, pd.DataFrame | Mapping):
        return [value]
    if isinstance(value, Sequence) and not isinstance(value, str):
        if len(value) == 0:
            raise ValueError("A label's list of runs is empty; give at least one history.")
        if all(isinstance(item, Mapping) for item in value):
            return [value]  # the rows of a single run
        if all(isinstance(item, pd.DataFrame | Sequence) for item in value):
            return list(value)
    raise TypeError(
        "Each curve is a history (DataFrame or list of dicts) or a list of histories, got "
        f"{type(value).__name__}."
    )


def _align_runs(
    runs: Sequence[pd.DataFrame], x: str, y: str, label: str
) -> tuple[np.ndarray, np.ndarray]:
    """Returns shared x values and each run's y at them, shape ``(len(runs), len(x))``."""
    if any(len(run) == 0 for run in runs):
        raise ValueError(f"A run of {label!r} has no rows with numbers in {x!r} and {y!r}.")
    xs = [run[x].to_numpy(dtype=float) for run in runs]
    if all(np.array_equal(xs[0], other) for other in xs[1:]):
        return xs[0], np.stack([run[y].to_numpy(dtype=float) for run in runs])
    start, stop = max(values[0] for values in xs), min(values[-1] for values in xs)
    if start > stop:
        raise ValueError(
            f"The runs of {label!r} share no range of {x!r} (one ends before another starts), "
            "so no mean can be drawn."
        )
    grid = np.unique(np.concatenate(xs))
    grid = grid[(grid >= start) & (grid <= stop)]
    values = np.stack(
        [np.interp(grid, xs[i], run[y].to_numpy(dtype=float)) for i, run in enumerate(runs)]
    )
    return grid, values


def _signals_by_key(
    observations: Sequence[Mapping[str, Any]], keys: Sequence[str] | None
) -> dict[str, np.ndarray]:
    """Stacks each key's numbers over the episode: key -> array of shape (steps, numbers)."""
    first = observations[0]
    if not isinstance(first, Mapping):
        raise ValueError(
            f"plot_signals expects dict observations, got {type(first).__name__}. For a flat "
            "array, wrap it: [{'obs': o} for o in observations]."
        )
    keys = list(first) if keys is None else list(keys)
    unknown = [key for key in keys if key not in first]
    if unknown:
        raise ValueError(f"No key(s) {unknown} in the observations; they have {list(first)}.")
    signals = {}
    for key in keys:
        try:
            values = np.stack([np.asarray(obs[key], dtype=float).ravel() for obs in observations])
        except (KeyError, ValueError) as error:
            raise ValueError(
                f"Every observation must hold {key!r} with the same shape: {error}"
            ) from error
        if values.shape[1] == 0:
            raise ValueError(f"observations[{key!r}] holds no numbers; leave it out with keys=.")
        if values.shape[1] > MAX_SIGNALS_PER_KEY:
            raise ValueError(
                f"observations[{key!r}] holds {values.shape[1]} numbers (shape "
                f"{np.shape(first[key])}); plot_signals draws one subplot per number, at most "
                f"{MAX_SIGNALS_PER_KEY} per key. Choose the vector keys with keys=[...]."
            )
        signals[key] = values
    return signals


def _figure_and_axes(ax: Axes | None, *, figsize: tuple[float, float]) -> tuple[Figure, Axes]:
    if ax is not None:
        return ax.get_figure(root=True), ax
    figure, ax = plt.subplots(figsize=figsize, layout="constrained")
    plt.close(figure)  # see the module docstring: shown once, by whoever displays it
    return figure, ax


def _finish_return_axes(
    ax: Axes,
    *,
    x: str,
    target: float | None,
    title: str | None,
    ylabel: str = "episode return",
) -> None:
    if target is not None:
        ax.axhline(target, linestyle="--", color="gray", label=f"{TARGET_LINE_LABEL} ({target:g})")
    ax.set_xlabel(_axis_label(x))
    ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best")


def _axis_label(column: str) -> str:
    return _AXIS_LABELS.get(column, column)
