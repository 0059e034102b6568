"""A picture of a DQN RLModule's network, drawn from the module itself (no image files).

:func:`describe_network` walks a DQN ``RLModule`` (``DefaultDQNTorchRLModule``) and lists its
stages: the observation inputs, the encoder (per-key branches, their concatenation and the
shared trunk for the course's :class:`~course_utils.models.DictEncoder`; one MLP for RLlib's
flattened baseline), the Q heads, and how the heads combine into Q-values.
:func:`draw_network_diagram` draws that description as boxes and arrows with matplotlib::

    obs["cart"] -> [cart branch] --\\
                                    [concat] -> [trunk] -> [A head] --\\
    obs["pole"] -> [pole branch] --/                  \\-> [V head] ---> [Q-values]

Every box shows its layers (``Linear 2→32, ReLU``) and its number of parameters, so the
diagram changes with the model config and never goes out of date.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Sequence

import matplotlib.pyplot as plt
import numpy as np
from gymnasium import spaces
from matplotlib.figure import Figure
from matplotlib.patches import FancyBboxPatch
from torch import nn

# Imported for its side effect: outside Jupyter it selects a backend that needs no screen.
import course_utils.plotting  # noqa: F401

ACTIVATION_NAMES = {
    nn.ReLU: "ReLU",
    nn.Tanh: "Tanh",
    nn.SiLU: "SiLU",
    nn.Sigmoid: "Sigmoid",
    nn.ELU: "ELU",
    nn.LeakyReLU: "LeakyReLU",
}
"""Activation layers, named in the box of the layer they follow."""


@dataclasses.dataclass(frozen=True)
class Stage:
    """One box of the diagram.

    Attributes:
        name: The box title, e.g. ``"cart branch"``.
        layers: One line per layer, e.g. ``("Linear 2→32, ReLU",)``.
        params: Trainable parameters of the stage.
        kind: ``"input"``, ``"branch"``, ``"concat"``, ``"encoder"``, ``"trunk"``,
            ``"head"`` or ``"output"``; picks the colour.
    """

    name: str
    layers: tuple[str, ...]
    params: int
    kind: str


@dataclasses.dataclass(frozen=True)
class NetworkDescription:
    """The stages of a DQN RLModule, in the order data flows through them.

    Attributes:
        inputs: One stage per observation key (or one for a flat observation).
        branches: One stage per key for a dict encoder, in the inputs' order; empty for a
            flat encoder.
        concat: The concatenation of the branch outputs; None for a flat encoder.
        encoder: The trunk after the concatenation, or the whole MLP of a flat encoder.
        heads: The advantage and value heads (dueling) or the single Q head.
        output: How the heads combine into Q-values.
    """

    inputs: tuple[Stage, ...]
    branches: tuple[Stage, ...]
    concat: Stage | None
    encoder: Stage
    heads: tuple[Stage, ...]
    output: Stage

    @property
    def stages(self) -> tuple[Stage, ...]:
        """All stages, inputs first, output last."""
        middle = (*self.branches, self.concat) if self.concat is not None else ()
        return (*self.inputs, *middle, self.encoder, *self.heads, self.output)

    @property
    def total_params(self) -> int:
        """Trainable parameters of the online network (target networks not counted)."""
        return sum(stage.params for stage in self.stages)


def count_params(module: nn.Module) -> int:
    """Number of trainable parameters of ``module``."""
    return sum(p.numel() for p in module.parameters() if p.requires_grad)


def layer_lines(module: nn.Module) -> tuple[str, ...]:
    """One line per weight layer of ``module``, with the activation that follows it.

    Example:
        >>> layer_lines(nn.Sequential(nn.Linear(2, 32), nn.ReLU(), nn.Linear(32, 8)))
        ('Linear 2→32, ReLU', 'Linear 32→8')
    """
    lines: list[str] = []
    for layer in module.modules():
        if next(layer.children(), None) is not None:
            continue  # containers: their leaves are listed
        if isinstance(layer, nn.Linear):
            lines.append(f"Linear {layer.in_features}→{layer.out_features}")
        elif isinstance(layer, nn.Conv2d):
            kernel = "x".join(str(k) for k in layer.kernel_size)
            lines.append(
                f"Conv {kernel} /{layer.stride[0]} {layer.in_channels}→{layer.out_channels}"
            )
        elif type(layer) in ACTIVATION_NAMES and lines:
            lines[-1] += f", {ACTIVATION_NAMES[type(layer)]}"
        elif isinstance(layer, nn.Flatten):
            lines.append("Flatten")
        elif (
            isinstance(layer, nn.Identity | nn.Dropout)
            or type(layer) in ACTIVATION_NAMES
            or type(layer).__module__ == "torch.nn.modules.padding"  # RLlib's "same" padding
        ):
            continue
        else:
            lines.append(type(layer).__name__)
    return tuple(lines)


def _shape_text(shape: Sequence[int]) -> str:
    if len(shape) == 1:
        return f"{shape[0]} numbers"
    return "×".join(str(d) for d in shape)


def _output_width(module: nn.Module) -> int | None:
    widths = [layer.out_features for layer in module.modules() if isinstance(layer, nn.Linear)]
    return widths[-1] if widths else None


def describe_network(rl_module: nn.Module) -> NetworkDescription:
    """Lists the stages of a DQN RLModule (e.g. ``RLModuleSpec(...).build()``).

    Args:
        rl_module: A DQN ``RLModule`` with an ``encoder`` and an ``af`` head (and a ``vf``
            head when dueling), such as RLlib's ``DefaultDQNTorchRLModule`` built with the
            course's ``DictDQNCatalog`` or with RLlib's own catalog.

    Raises:
        TypeError: If the module has no ``encoder`` or no ``af`` head (not a DQN module).
    """
    encoder = getattr(rl_module, "encoder", None)
    af_head = getattr(rl_module, "af", None)
    if not isinstance(encoder, nn.Module) or not isinstance(af_head, nn.Module):
        raise TypeError(
            "draw_network_diagram expects a DQN RLModule with an `encoder` and an `af` head "
            f"(e.g. DefaultDQNTorchRLModule), got {type(rl_module).__name__}."
        )
    space = getattr(rl_module, "observation_space", None)
    branches_module = getattr(encoder, "branches", None)

    if isinstance(branches_module, nn.ModuleDict):
        key_spaces = space.spaces if isinstance(space, spaces.Dict) else {}
        inputs = tuple(
            Stage(
                name=f'obs["{key}"]',
                layers=(_shape_text(key_spaces[key].shape),) if key in key_spaces else (),
                params=0,
                kind="input",
            )
            for key in branches_module
        )
        branches = tuple(
            Stage(f"{key} branch", layer_lines(branch), count_params(branch), "branch")
            for key, branch in branches_module.items()
        )
        concat_width = getattr(getattr(encoder, "config", None), "concat_dim", None)
        if concat_width is None:
            concat_width = sum(w or 0 for w in map(_output_width, branches_module.values()))
        concat = Stage("concat", (f"{concat_width} features",), 0, "concat")
        trunk = getattr(encoder, "trunk", None)
        trunk_module = trunk if isinstance(trunk, nn.Module) else nn.Identity()
        encoder_stage = Stage(
            "trunk", layer_lines(trunk_module) or ("(none)",), count_params(trunk_module), "trunk"
        )
    else:
        shape = getattr(space, "shape", None) or ()
        inputs = (Stage("obs (flat)", (_shape_text(shape),) if shape else (), 0, "input"),)
        branches = ()
        concat = None
        encoder_stage = Stage("MLP encoder", layer_lines(encoder), count_params(encoder), "encoder")

    dueling = bool(getattr(rl_module, "uses_dueling", False)) and isinstance(
        getattr(rl_module, "vf", None), nn.Module
    )
    if dueling:
        heads = (
            Stage("A head (advantages)", layer_lines(af_head), count_params(af_head), "head"),
            Stage(
                "V head (state value)",
                layer_lines(rl_module.vf),
                count_params(rl_module.vf),
                "head",
            ),
        )
        combine = "Q = V + A − mean(A)"
    else:
        heads = (Stage("Q head", layer_lines(af_head), count_params(af_head), "head"),)
        combine = "Q = head output"
    actions = getattr(getattr(rl_module, "action_space", None), "n", None)
    output_lines = (combine,) + ((f"{actions} actions",) if actions is not None else ())
    output = Stage("Q-values", output_lines, 0, "output")
    return NetworkDescription(inputs, branches, concat, encoder_stage, heads, output)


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

    Args:
        rl_module: A DQN RLModule, see :func:`describe_network`.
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
