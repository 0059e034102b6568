"""A picture of a DQN RLModule's network, drawn from the module itself (no image files).

:func:`draw_network_diagram` draws the stages that
:func:`course_utils.models.describe_network` finds in a DQN ``RLModule`` (the observation
inputs, the encoder, the Q heads and how they combine) as boxes and arrows with matplotlib::

    obs["cart"] -> [cart branch] --\\
                                    [concat] -> [trunk] -> [A head] --\\
    obs["pole"] -> [pole branch] --/                  \\-> [V head] ---> [Q-values]

Every box shows its layers (``Linear 2→32, ReLU``) and its number of parameters, so the
diagram changes with the model config and never goes out of date.
"""

from __future__ import annotations

import itertools

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.patches import FancyBboxPatch
from torch import nn

from course_utils.models import Stage, describe_network

COLOURS = {
    "input": "#e8e8e8",
    "branch": "#cfe2f3",
    "concat": "#ffffff",
    "encoder": "#d9ead3",
    "trunk": "#d9ead3",
    "head": "#fce5cd",
    "output": "#f4cccc",
}
"""Fill colour of each kind of box."""

_BOX_WIDTH = 1.7
_COLUMN_GAP = 0.55
_ROW_HEIGHT = 1.25


def _box_text(stage: Stage) -> str:
    lines = [stage.name, *stage.layers]
    if stage.kind not in ("input", "concat", "output"):
        lines.append(f"{stage.params:,} params")
    return "\n".join(lines)


def draw_network_diagram(rl_module: nn.Module, *, title: str | None = None) -> Figure:
    """Draws a DQN RLModule as boxes (stages, layers, parameter counts) joined by arrows.

    Notebook 03 draws the dict model and the flattened baseline with it.

    Args:
        rl_module: A DQN RLModule, see :func:`course_utils.models.describe_network`.
        title: Figure title; by default the module's class and its parameter count.

    Returns:
        The figure (closed in pyplot: make it the last line of a cell, or ``display`` it).

    Raises:
        TypeError: If ``rl_module`` is not a DQN RLModule.
    """
    description = describe_network(rl_module)
    columns: list[tuple[Stage, ...]] = [description.inputs]
    if description.branches:
        columns += [description.branches, (description.concat,)]
    columns += [(description.encoder,), description.heads, (description.output,)]

    rows = max(len(column) for column in columns)
    width = len(columns) * (_BOX_WIDTH + _COLUMN_GAP)
    height = rows * _ROW_HEIGHT
    figure, ax = plt.subplots(figsize=(1.05 * width, 0.6 + 1.05 * height))
    plt.close(figure)  # shown once, by whoever displays it
    figure.subplots_adjust(left=0.01, right=0.99, bottom=0.01, top=1 - 0.45 / (0.6 + height))
    ax.set_xlim(-0.1, width)
    ax.set_ylim(-0.1, height + 0.1)
    ax.axis("off")

    centres: list[list[tuple[float, float]]] = []
    for index, column in enumerate(columns):
        x = index * (_BOX_WIDTH + _COLUMN_GAP)
        offsets = np.arange(len(column)) - (len(column) - 1) / 2
        column_centres = []
        for stage, offset in zip(column, offsets, strict=True):
            y = height / 2 - offset * _ROW_HEIGHT
            box_height = _ROW_HEIGHT * 0.8
            ax.add_patch(
                FancyBboxPatch(
                    (x, y - box_height / 2),
                    _BOX_WIDTH,
                    box_height,
                    boxstyle="round,pad=0.02,rounding_size=0.08",
                    facecolor=COLOURS.get(stage.kind, "#ffffff"),
                    edgecolor="#555555",
                )
            )
            ax.text(x + _BOX_WIDTH / 2, y, _box_text(stage), ha="center", va="center", fontsize=8)
            column_centres.append((x, y))
        centres.append(column_centres)

    for left, right in itertools.pairwise(centres):
        # Branches are one per input (row to row); everything else fans in or out.
        pairs = (
            list(zip(left, right, strict=True))
            if len(left) == len(right) and len(left) > 1
            else [(a, b) for a in left for b in right]
        )
        for (x0, y0), (x1, y1) in pairs:
            ax.annotate(
                "",
                xy=(x1, y1),
                xytext=(x0 + _BOX_WIDTH, y0),
                arrowprops={"arrowstyle": "->", "color": "#555555", "lw": 1.0},
            )

    ax.set_title(
        title
        if title is not None
        else f"{type(rl_module).__name__}: {description.total_params:,} trainable parameters"
    )
    return figure
