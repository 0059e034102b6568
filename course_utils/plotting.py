"""Figures of the course: learning curves (live ones too), comparisons of seeds, signals.

Notebooks 02 (signals) and 04 to 08 (learning curves and comparisons) draw with it, and
``python -m course_utils train`` saves its learning curve.

Every function returns a matplotlib ``Figure`` and never calls ``plt.show()``: make the call
the last line of a cell and the figure appears once, or ``fig.savefig(path)``. The figures
are closed in pyplot as soon as they are drawn, so they are not shown a second time at the
end of the cell, and a live curve redrawn every iteration does not pile up open figures. No
backend is chosen here: Jupyter draws inline, and without a screen matplotlib falls back to
``Agg`` by itself.

A history is what :func:`course_utils.run.train_loop` returns as ``result.history``: one row
per training iteration (``env_steps``, ``episode_return_mean``, ``eval_return_mean``, ...),
NaN where an iteration has no value (no evaluation, say).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

from course_utils.envs import REWARD_THRESHOLD, SIGNAL_LABELS, TERMINATION_THRESHOLDS

if TYPE_CHECKING:
    from IPython.display import DisplayHandle

MAX_SIGNALS_PER_KEY = 8
"""More numbers than this under one key (an image, say) would give a wall of tiny plots."""

EVALUATION_LABEL = "greedy evaluation"
LIVE_CURVE_PLACEHOLDER = "*The learning curve appears after the first iteration.*"
"""What a :class:`LiveCurve` shows in a notebook until the first iteration has finished."""

_AXIS_LABELS = {
    "env_steps": "environment steps",
    "iteration": "training iteration",
    "time_s": "time [s]",
    "episode_return_mean": "mean episode return",
    "eval_return_mean": "greedy evaluation return",
}


def plot_learning_curve(
    history: pd.DataFrame,
    *,
    x: str = "env_steps",
    y: str = "episode_return_mean",
    target: float | None = REWARD_THRESHOLD,
    eval_column: str | None = "eval_return_mean",
    ax: Axes | None = None,
    title: str | None = "Learning curve",
) -> Figure:
    """Plots one run's training return against ``x``, with evaluations and the target.

    The training return ``y`` is a line (NaN rows skipped), the greedy evaluations of
    ``eval_column`` are points (none when that column is missing or empty), ``target`` is a
    dashed line; ``None`` for ``target``, ``eval_column`` or ``title`` leaves it out. Pass
    ``ax`` to draw on one of several subplots.
    """
    frame = _checked_history(history, [x, y])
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
    histories: Mapping[str, Sequence[pd.DataFrame]],
    *,
    x: str = "env_steps",
    y: str = "eval_return_mean",
    target: float | None = None,
) -> Figure:
    """Compares setups trained with several seeds: per label, the median run and its spread.

    ``histories`` maps a label to that setup's histories, one per seed, e.g.
    ``{"dict": [run.history for run in dict_runs], "flattened": [...]}``. Each label's runs are
    interpolated onto one grid of ``x`` values: all ``x`` values of that label's runs, from
    where the last run starts (NaN rows skipped). A run that stopped early (it solved, or its
    budget was smaller) keeps its last value to the end of the grid, as its final policy does.
    Per label the plot shows the median over the runs as a line and the interquartile range
    (the middle half of the runs) as a band; one outlying seed moves neither.
    """
    if not histories:
        raise ValueError(
            "plot_comparison got no runs. Pass label -> histories, e.g. "
            "{'dict': [history_seed0, history_seed1], 'flattened': [...]}."
        )
    figure, ax = _figure_and_axes(None, figsize=(7.0, 4.0))
    for index, (label, runs) in enumerate(histories.items()):
        grid, values = _runs_on_one_grid(label, runs, x, y)
        color = f"C{index % 10}"
        low, median, high = np.percentile(values, [25, 50, 75], axis=0)
        ax.fill_between(grid, low, high, color=color, alpha=0.2, linewidth=0)
        count = f"{len(runs)} runs" if len(runs) != 1 else "1 run"
        ax.plot(
            grid,
            median,
            color=color,
            label=f"{label} (median of {count}, band: 25th-75th percentile)",
        )
    _finish_return_axes(ax, x=x, target=target, title=None, ylabel=_axis_label(y))
    return figure


class LiveCurve:
    """A learning curve redrawn in place while training runs, like d2l's ``Animator``.

    Pass it as ``train``'s ``on_iteration``: after every iteration it gets the history so far
    and redraws :func:`plot_learning_curve` in one notebook output, replaced each time (not
    appended), at most every ``every_s`` seconds so drawing costs little training time::

        live_curve = LiveCurve(target=settings.target())
        result = train(settings, on_iteration=live_curve)
        live_curve.update(result.history)  # the final curve, whenever the last redraw was

    In a Jupyter kernel the output appears where the ``LiveCurve`` is created, with a
    placeholder until the first iteration. Elsewhere (a script, a terminal) nothing is shown;
    the latest figure is kept in :attr:`figure` (``None`` before the first), e.g. to save it.
    """

    def __init__(self, *, target: float | None = None, every_s: float = 3.0) -> None:
        if not every_s >= 0:
            raise ValueError(f"every_s must be a number of seconds >= 0, got {every_s!r}.")
        self.target = target
        self.every_s = every_s
        self.figure: Figure | None = None
        self._last_draw: float | None = None
        self._handle = _notebook_output(LIVE_CURVE_PLACEHOLDER)

    def __call__(self, history: pd.DataFrame) -> None:
        """Redraws with ``history`` if ``every_s`` seconds have passed since the last redraw."""
        if self._last_draw is None or time.monotonic() - self._last_draw >= self.every_s:
            self.update(history)

    def update(self, history: pd.DataFrame) -> None:
        """Redraws with ``history`` now, e.g. once more with the full history after training."""
        self.figure = plot_learning_curve(history, target=self.target)
        if self._handle is not None:
            self._handle.update(self.figure)
        self._last_draw = time.monotonic()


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
        observations: One episode's, e.g. ``record_episode(...).observations``.
        dt: Seconds between observations (0.02 for CartPole); ``None`` counts steps instead.
        labels: Y-axis labels by key, one per index, e.g. ``{"cart": ["x [m]", "v [m/s]"]}``;
            they override :data:`course_utils.envs.SIGNAL_LABELS`. Other signals are
            labelled ``key[index]``.
        thresholds: Limits by key, one per index (``None``: no limit), drawn at plus and
            minus the value. By default :data:`course_utils.envs.TERMINATION_THRESHOLDS`;
            ``{}`` draws none.
        keys: Keys to plot, in this order; by default all keys of the first observation.
    """
    if len(observations) == 0:
        raise ValueError(
            "plot_signals got no observations. Pass an episode's, e.g. "
            "record_episode(env, policy).observations."
        )
    if dt is not None and not dt > 0:
        raise ValueError(f"dt must be a positive number of seconds or None, got {dt!r}.")
    signals = _signals_by_key(observations, keys)
    label_table = {**SIGNAL_LABELS, **(labels or {})}
    limit_table = TERMINATION_THRESHOLDS if thresholds is None else thresholds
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
                ax.axhline(limit, label=f"episode ends (±{limit:.4g})", **style)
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


def _notebook_output(placeholder: str) -> DisplayHandle | None:
    """Displays ``placeholder`` (Markdown) in a Jupyter kernel; the handle to replace it, or
    ``None`` outside a kernel (a script or a terminal IPython has no output to update)."""
    # Imported here, not at the top, so that scripts and Ray workers never load IPython.
    from IPython import get_ipython
    from IPython.display import Markdown, display

    if getattr(get_ipython(), "kernel", None) is None:
        return None
    return display(Markdown(placeholder), display_id=True)


def _checked_history(
    history: Any, columns: Sequence[str], label: str | None = None
) -> pd.DataFrame:
    """``history`` if it is a non-empty DataFrame with ``columns``, else an error naming them."""
    where = "The history" if label is None else f"A history of {label!r}"
    if not isinstance(history, pd.DataFrame):
        raise TypeError(
            f"{where} is a {type(history).__name__}; expected a pandas DataFrame with one row "
            "per training iteration, such as train(...).history."
        )
    if history.empty:
        raise ValueError(f"{where} is empty: it needs at least one row (one training iteration).")
    missing = [column for column in columns if column not in history.columns]
    if missing:
        raise ValueError(
            f"{where} has no column(s) {missing}. Available columns: {list(history.columns)}. "
            "Pass x=... and y=... to plot other columns."
        )
    return history


def _numeric_points(frame: pd.DataFrame, x: str, y: str) -> pd.DataFrame:
    """The rows where both ``x`` and ``y`` are numbers, sorted by ``x``."""
    points = frame[[x, y]].apply(pd.to_numeric, errors="coerce").dropna()
    return points.sort_values(x)


def _runs_on_one_grid(
    label: str, runs: Sequence[pd.DataFrame], x: str, y: str
) -> tuple[np.ndarray, np.ndarray]:
    """A label's grid of ``x`` values, and each run's ``y`` on it (shape ``(runs, grid)``)."""
    if isinstance(runs, pd.DataFrame) or not isinstance(runs, Sequence):
        raise TypeError(
            f"The runs of {label!r} are a {type(runs).__name__}; expected a list of DataFrames, "
            "one per seed, e.g. [run.history for run in runs] (a single run: [history])."
        )
    if len(runs) == 0:
        raise ValueError(f"The runs of {label!r} are an empty list; give at least one history.")
    points = [_numeric_points(_checked_history(run, [x, y], label), x, y) for run in runs]
    if any(len(run) == 0 for run in points):
        raise ValueError(
            f"A history of {label!r} has no row with numbers in both {x!r} and {y!r} (no "
            "evaluation yet?); leave that run out or train it longer."
        )
    xs = [run[x].to_numpy(dtype=float) for run in points]
    start = max(run_x[0] for run_x in xs)
    grid = np.unique(np.concatenate(xs))
    grid = grid[grid >= start]
    # np.interp holds a run's last value beyond its last x: a run that stopped stays put.
    values = np.stack(
        [
            np.interp(grid, run_x, run[y].to_numpy(dtype=float))
            for run_x, run in zip(xs, points, strict=True)
        ]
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
        ax.axhline(target, linestyle="--", color="gray", label=f"target ({target:g})")
    ax.set_xlabel(_axis_label(x))
    ax.set_ylabel(ylabel)
    if title is not None:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best")


def _axis_label(column: str) -> str:
    return _AXIS_LABELS.get(column, column)
