"""Greedy evaluation, and the trained network as a plain PyTorch file that needs no Ray.

Two kinds of policy run here, both as "a batch of dict observations in, actions out":

- an RLlib ``RLModule`` straight from training (:func:`module_action_scores`,
  :func:`evaluate_module`), dict model or flattened baseline (the module's observation space
  says which), DQN (greedy: the action of the largest Q-value) or PPO (greedy: the action
  of the largest ``action_dist_inputs``, the logits of its categorical distribution);
- an exported policy file (:func:`export_policy`), loaded with torch alone by
  :func:`load_policy`: the form to ship into an application. It takes each key in the dtype
  RLlib hands the module (a uint8 image as uint8, a ``Discrete`` as int64, floats as
  float32; :func:`network_dtype`), and checks keys, shapes, dtypes, categorical ranges and
  finite numbers before it acts, refusing a wrong observation with :class:`ObservationError`.

This module imports no Ray at the top, so ``python -m course_utils evaluate`` and a deployed
application never start (or even import) Ray.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import zipfile
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from course_utils.envs import ENV_ID
from course_utils.replay import flatten_paths, unflatten_paths

POLICY_FORMAT = "rllib-dict-obs-course/policy-v1"
"""Tag written into every exported policy; :func:`load_policy` checks it. Files written before
per-key dtypes (no ``inputs`` in the metadata: every key float32) carry the same tag and load."""

ObservationBatch = dict[str, Any]
"""A batch of dict observations: each key maps to an array of shape ``(batch, ...)``, or, for
a nested ``Dict`` key, to such a dict."""

GreedyPolicy = Callable[[ObservationBatch], np.ndarray]
"""Anything that maps an observation batch to one integer action per row."""


class ObservationError(ValueError):
    """A wrong observation handed to a :class:`TorchPolicy`, refused before the network runs.

    Every check of :meth:`TorchPolicy.network_inputs` and :meth:`TorchPolicy.act` raises
    this one type, a missing key included, so an application catches every wrong observation
    in one ``except ObservationError``. It is a ``ValueError`` only, not a ``KeyError``: the
    caller passed a wrong argument and looked nothing up (and a ``KeyError`` prints its
    message in quotes). The message names the key, what it got, what the policy expects, and
    the fix.

    Example:
        >>> metadata = {"keys": ["cart"], "shapes": {"cart": [2]}}  # one float32 key
        >>> policy = TorchPolicy(lambda inputs: torch.zeros(1, 2), metadata)
        >>> try:
        ...     policy({"cart": np.array([[np.nan, 0.0]])})
        ... except ObservationError as error:
        ...     print(str(error).split(". The policy")[0])
        observations['cart'] holds NaN or infinite numbers in row(s) [0], e.g. [nan, 0.0]
    """


@dataclasses.dataclass(frozen=True)
class InputSpec:
    """What an exported policy takes under one observation key (a leaf of a nested dict).

    Attributes:
        path: The key, and the keys inside a nested ``Dict`` that lead to it.
        shape: The shape of one observation's value (without the batch axis).
        dtype: The NumPy dtype the network receives it in: the dtype RLlib hands the
            RLModule, floats as float32 and integers and booleans unchanged.
        low: For a categorical key (``Discrete``, ``MultiDiscrete``, ``MultiBinary``), the
            smallest value allowed (a number, or a nested list per component); else None.
        high: The largest value allowed, like ``low``.
    """

    path: tuple[str, ...]
    shape: tuple[int, ...]
    dtype: str
    low: Any = None
    high: Any = None

    @property
    def name(self) -> str:
        """How messages name the key, e.g. ``observations['camera']``."""
        return _key_name(self.path)


def _key_name(path: tuple[str, ...], root: str = "observations") -> str:
    return root + "".join(f"[{key!r}]" for key in path)


def network_dtype(space: gym.Space) -> np.dtype:
    """The dtype an RLlib module receives a key of this space in, on the new API stack.

    RLlib stacks the episodes' observations keeping their dtype, then converts with
    ``convert_to_torch_tensor`` (``ray/rllib/utils/torch_utils.py``), which turns float
    arrays into float32 (float16 excepted, which the branch then casts to float32: the same
    values) and leaves integer and boolean arrays as they are.

    Example:
        >>> network_dtype(gym.spaces.Box(0, 255, (4, 4, 1), np.uint8))
        dtype('uint8')
        >>> network_dtype(gym.spaces.Box(-1.0, 1.0, (2,), np.float64))
        dtype('float32')
    """
    dtype = np.dtype(space.dtype)
    return np.dtype(np.float32) if np.issubdtype(dtype, np.floating) else dtype


def input_specs(observation_space: gym.spaces.Dict, path: tuple[str, ...] = ()) -> list[InputSpec]:
    """One :class:`InputSpec` per (possibly nested) key of a ``Dict`` observation space.

    Raises:
        ValueError: If a sub-space is none of Box, Discrete, MultiDiscrete, MultiBinary, Dict.
    """
    specs: list[InputSpec] = []
    for key, space in observation_space.spaces.items():
        key_path = (*path, key)
        if isinstance(space, gym.spaces.Dict):
            specs += input_specs(space, key_path)
            continue
        low = high = None
        if isinstance(space, gym.spaces.Discrete):
            low, high = int(space.start), int(space.start + space.n - 1)
        elif isinstance(space, gym.spaces.MultiDiscrete):
            low, high = space.start.tolist(), (space.start + space.nvec - 1).tolist()
        elif isinstance(space, gym.spaces.MultiBinary):
            low, high = 0, 1
        elif not isinstance(space, gym.spaces.Box):
            raise ValueError(
                f"{_key_name(key_path)} has the space {space}; an exported policy takes Box, "
                "Discrete, MultiDiscrete, MultiBinary and nested Dict keys."
            )
        specs.append(InputSpec(key_path, tuple(space.shape), network_dtype(space).name, low, high))
    return specs


def _specs_from_metadata(metadata: dict[str, Any]) -> list[InputSpec]:
    if "inputs" not in metadata:  # Written before per-key dtypes: flat float32 keys.
        return [
            InputSpec((key,), tuple(metadata["shapes"][key]), "float32") for key in metadata["keys"]
        ]
    return [
        InputSpec(
            tuple(entry["path"]),
            tuple(entry["shape"]),
            entry["dtype"],
            entry.get("low"),
            entry.get("high"),
        )
        for entry in metadata["inputs"]
    ]


@dataclasses.dataclass(frozen=True)
class EvaluationResult:
    """Returns of greedy evaluation episodes, and how each ended."""

    returns: tuple[float, ...]
    """One return per episode, in episode order."""

    terminated: tuple[bool, ...] = ()
    """Per episode, whether it ended by termination (True) or by the time limit (False)."""

    final_observations: tuple[dict[str, Any], ...] = ()
    """Per episode, its last observation (notebook 05 reads how the episode ended from it)."""

    @property
    def mean_return(self) -> float:
        """Mean return over the episodes."""
        return float(np.mean(self.returns))

    @property
    def std_return(self) -> float:
        """Standard deviation of the returns."""
        return float(np.std(self.returns))


def stack_observations(observations: list[dict[str, Any]]) -> ObservationBatch:
    """Stacks single dict observations into one batch, key by key (nested dicts too).

    Each key keeps its dtype: a uint8 image stays uint8, a ``Discrete`` value becomes int64.
    """
    first = observations[0]
    return {
        key: (
            stack_observations([obs[key] for obs in observations])
            if isinstance(first[key], Mapping)
            else np.stack([obs[key] for obs in observations])
        )
        for key in first
    }


def run_greedy_episodes(
    policy: GreedyPolicy,
    *,
    episodes: int = 20,
    seed: int = 0,
    env_id: str = ENV_ID,
    reset_options: Mapping[str, Any] | None = None,
) -> EvaluationResult:
    """Plays ``episodes`` episodes side by side with one batched policy call per step.

    Episode ``i`` starts from ``reset(seed=seed + i, options=reset_options)``, so two
    policies evaluated with the same seed face the same start states.

    Args:
        policy: The batched greedy policy: a batch of dict observations in, one action per
            row out.
        episodes: Number of episodes.
        seed: Seed of the first episode's start state.
        env_id: The Gymnasium id of the environment.
        reset_options: Passed to every ``reset``, e.g. ``{"low": -0.2, "high": 0.2}`` for
            CartPole start states drawn from [-0.2, 0.2] instead of [-0.05, 0.05].

    Raises:
        ValueError: If ``episodes`` is not a positive integer.
    """
    if not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a positive integer, got {episodes!r}.")
    envs = [gym.make(env_id) for _ in range(episodes)]
    options = dict(reset_options) if reset_options is not None else None
    try:
        observations = [env.reset(seed=seed + i, options=options)[0] for i, env in enumerate(envs)]
        returns = np.zeros(episodes)
        terminated_flags = [False] * episodes
        active = list(range(episodes))
        while active:
            actions = policy(stack_observations([observations[i] for i in active]))
            still_active = []
            for i, action in zip(active, actions, strict=True):
                observations[i], reward, terminated, truncated, _ = envs[i].step(int(action))
                returns[i] += reward
                terminated_flags[i] = bool(terminated)
                if not (terminated or truncated):
                    still_active.append(i)
            active = still_active
    finally:
        for env in envs:
            env.close()
    return EvaluationResult(
        returns=tuple(float(r) for r in returns),
        terminated=tuple(terminated_flags),
        final_observations=tuple(observations),
    )


def takes_flat_observations(rl_module: nn.Module) -> bool:
    """Whether an RLlib module reads one flat vector (the flattened baseline), not a dict.

    The module knows: RLlib builds it for the observation space its env-to-module connectors
    produce, the env's ``Dict`` for the dict model and ``FlattenObservations``' ``Box`` for
    the flattened baseline.

    Raises:
        ValueError: If the module has no observation space, so it cannot say what it reads.
    """
    space = rl_module.observation_space
    if space is None:
        raise ValueError(
            f"{type(rl_module).__name__} has no observation_space, so whether it reads dicts "
            "or flat vectors is unknown. Pass an RLlib module built from a config, e.g. "
            "algo.get_module() or course_utils.training.build_module(settings)."
        )
    return not isinstance(space, gym.spaces.Dict)


def has_q_values(rl_module: nn.Module) -> bool:
    """Whether an RLlib module is a Q-network (DQN's, with ``compute_q_values``).

    Otherwise it is a policy module such as PPO's, whose ``forward_inference`` returns
    ``action_dist_inputs``: for a ``Discrete`` action space, the logits of a categorical
    distribution, whose largest entry is the most probable action.
    """
    return callable(getattr(rl_module, "compute_q_values", None))


SCORES_Q_VALUES = "q_values"
"""What a DQN module's exported network returns (the metadata's ``scores``)."""

SCORES_ACTION_DIST_INPUTS = "action_dist_inputs"
"""What a PPO (policy) module's exported network returns: RLlib's ``Columns.ACTION_DIST_INPUTS``."""


class GreedyNetwork(nn.Module):
    """An RLlib module's action scores as a plain ``nn.Module``: dict in, one score per action.

    The scores are DQN's Q-values (``compute_q_values``) or, for a policy module such as
    PPO's, its ``action_dist_inputs`` from ``forward_inference``; the greedy action is their
    argmax either way.

    For the flattened baseline it also does what RLlib's ``FlattenObservations`` connector
    does outside the module: the keys in sorted order (at every level of a nested dict),
    ``Discrete`` and ``MultiDiscrete`` keys one-hot encoded (as RLlib's ``one_hot``, from 0),
    every other key flattened, all as float32, concatenated.
    """

    def __init__(self, rl_module: nn.Module, *, observation_space: gym.spaces.Dict) -> None:
        super().__init__()
        self.rl_module = rl_module
        self.flatten = takes_flat_observations(rl_module)
        self.scores = SCORES_Q_VALUES if has_q_values(rl_module) else SCORES_ACTION_DIST_INPUTS
        self.leaves: list[tuple[str, ...]] = []
        self.flatteners = nn.ModuleList()
        if self.flatten:
            from course_utils.models import OneHot, ToFloat

            for path, space in sorted(flatten_paths(observation_space).items()):
                if isinstance(space, gym.spaces.Discrete):
                    layer = OneHot((int(space.n),), (0,)).build()
                elif isinstance(space, gym.spaces.MultiDiscrete):
                    sizes = tuple(int(n) for n in space.nvec.ravel())
                    layer = OneHot(sizes, (0,) * len(sizes)).build()
                else:
                    layer = ToFloat(flatten=True).build()
                self.leaves.append(path)
                self.flatteners.append(layer)

    def forward(self, observations: dict[str, Any]) -> torch.Tensor:
        """Returns the action scores, shape ``(batch, num_actions)``."""
        inputs: Any = observations
        if self.flatten:
            parts = []
            for path, layer in zip(self.leaves, self.flatteners, strict=True):
                value: Any = observations
                for key in path:
                    value = value[key]
                parts.append(layer(value))
            inputs = torch.cat(parts, dim=-1)
        # RLlib's Columns.OBS, QF_PREDS and ACTION_DIST_INPUTS, spelled out: this module
        # must import without Ray.
        if self.scores == SCORES_Q_VALUES:
            return self.rl_module.compute_q_values({"obs": inputs})["qf_preds"]
        return self.rl_module.forward_inference({"obs": inputs})[SCORES_ACTION_DIST_INPUTS]


def module_inputs(
    rl_module: nn.Module,
    observations: ObservationBatch,
    *,
    observation_space: gym.spaces.Dict | None = None,
) -> dict[str, Any]:
    """A batch of dict observations as an RLlib module's input batch, converted as RLlib does.

    A dict module gets the batch through RLlib's own NumPy-to-torch conversion (what its
    ``NumpyToTensor`` connector piece calls): floats as float32, integers (a uint8 image, a
    ``Discrete`` value) unchanged. A flattened baseline gets it flattened by the function
    RLlib's ``FlattenObservations`` connector calls.

    Args:
        rl_module: An RLlib module (``algo.get_module()``), DQN's or PPO's.
        observations: A batch of dict observations.
        observation_space: The env's ``Dict`` space; needed only for a flattened module whose
            dict has ``Discrete`` or ``MultiDiscrete`` keys, which the connector one-hot
            encodes (without it they would be read as plain numbers).

    Returns:
        ``{Columns.OBS: tensors}``, the batch ``compute_q_values`` and ``forward_inference``
        take.
    """
    from ray.rllib.core.columns import Columns
    from ray.rllib.utils.numpy import flatten_inputs_to_1d_tensor
    from ray.rllib.utils.spaces.space_utils import get_base_struct_from_space
    from ray.rllib.utils.torch_utils import convert_to_torch_tensor

    if takes_flat_observations(rl_module):
        structure = (
            get_base_struct_from_space(observation_space) if observation_space is not None else None
        )
        # The same function RLlib's FlattenObservations connector calls.
        inputs = flatten_inputs_to_1d_tensor(observations, spaces_struct=structure, batch_axis=True)
    else:
        # Arrays first: RLlib's conversion would walk a list as a structure of numbers.
        arrays = {path: np.asarray(value) for path, value in flatten_paths(observations).items()}
        inputs = unflatten_paths(arrays)
    return {Columns.OBS: convert_to_torch_tensor(inputs)}


def module_q_values(
    rl_module: nn.Module,
    observations: ObservationBatch,
    *,
    observation_space: gym.spaces.Dict | None = None,
) -> np.ndarray:
    """Q-values of an RLlib DQN module for a batch, its inputs converted as RLlib converts them.

    Args:
        rl_module: An RLlib DQN module (``algo.get_module()``).
        observations: A batch of dict observations.
        observation_space: As for :func:`module_inputs`.

    Returns:
        A numpy array of shape ``(batch, num_actions)``.
    """
    from ray.rllib.algorithms.dqn.default_dqn_rl_module import QF_PREDS

    batch = module_inputs(rl_module, observations, observation_space=observation_space)
    with torch.no_grad():
        return rl_module.compute_q_values(batch)[QF_PREDS].numpy()


def module_action_scores(
    rl_module: nn.Module,
    observations: ObservationBatch,
    *,
    observation_space: gym.spaces.Dict | None = None,
) -> np.ndarray:
    """The scores an RLlib module's greedy action maximises, one row per observation.

    DQN's Q-values (:func:`module_q_values`); for a policy module such as PPO's (notebook
    08), the ``Columns.ACTION_DIST_INPUTS`` of ``forward_inference``, the logits of its
    categorical action distribution.

    Args:
        rl_module: An RLlib DQN or PPO module (``algo.get_module()``).
        observations: A batch of dict observations.
        observation_space: As for :func:`module_inputs`.

    Returns:
        A numpy array of shape ``(batch, num_actions)``.
    """
    from ray.rllib.core.columns import Columns

    if has_q_values(rl_module):
        return module_q_values(rl_module, observations, observation_space=observation_space)
    batch = module_inputs(rl_module, observations, observation_space=observation_space)
    with torch.no_grad():
        return rl_module.forward_inference(batch)[Columns.ACTION_DIST_INPUTS].numpy()


def module_policy(rl_module: nn.Module) -> GreedyPolicy:
    """The greedy policy of an RLlib module: argmax of its Q-values (DQN) or of its
    ``action_dist_inputs`` (PPO), :func:`module_action_scores`."""
    return lambda observations: module_action_scores(rl_module, observations).argmax(axis=-1)


def evaluate_module(
    rl_module: nn.Module, *, episodes: int = 20, seed: int = 0, env_id: str = ENV_ID
) -> EvaluationResult:
    """Greedy evaluation of an RLlib DQN or PPO module (``algo.get_module()``) on ``env_id``."""
    was_training = rl_module.training
    rl_module.eval()
    try:
        return run_greedy_episodes(
            module_policy(rl_module), episodes=episodes, seed=seed, env_id=env_id
        )
    finally:
        rl_module.train(was_training)


def export_policy(rl_module: nn.Module, path: str | Path, *, observation_space: gym.Space) -> Path:
    """Writes the module's greedy network as a ``torch.export`` file; needs no Ray to load.

    For a DQN module the network returns Q-values; for a PPO module (notebook 08) its
    ``action_dist_inputs`` (the metadata's ``scores`` says which); the loaded policy acts by
    their argmax either way. The program takes each key in the dtype RLlib hands the module
    (:func:`network_dtype`: a uint8 image as uint8, a ``Discrete`` value as int64, floats as
    float32), so the conversions inside the network (an image's scaling, a one-hot) run on
    the same values.

    Args:
        rl_module: The trained RLlib DQN or PPO module (``algo.get_module()``).
        path: Output file, conventionally ``policy.pt``.
        observation_space: The env's ``Dict`` observation space (keys, shapes, dtypes).

    Returns:
        The path written.

    Raises:
        ValueError: If the space is not a ``Dict`` or holds a key no policy can take.
    """
    if not isinstance(observation_space, gym.spaces.Dict):
        raise ValueError(
            f"export_policy needs the env's Dict observation space, got {observation_space}."
        )
    specs = input_specs(observation_space)
    network = GreedyNetwork(
        copy.deepcopy(rl_module).cpu().eval(), observation_space=observation_space
    )
    example = unflatten_paths(
        {spec.path: torch.zeros((2, *spec.shape), dtype=_torch_dtype(spec)) for spec in specs}
    )
    batch = torch.export.Dim("batch", min=1)
    dynamic = {"observations": unflatten_paths({spec.path: {0: batch} for spec in specs})}
    with torch.no_grad():
        program = torch.export.export(network, (example,), dynamic_shapes=dynamic)
    metadata = {
        "format": POLICY_FORMAT,
        "keys": list(observation_space.spaces),
        "shapes": unflatten_paths({spec.path: list(spec.shape) for spec in specs}),
        "flatten": network.flatten,
        "scores": network.scores,
        "inputs": [
            {
                "path": list(spec.path),
                "shape": list(spec.shape),
                "dtype": spec.dtype,
                "low": spec.low,
                "high": spec.high,
            }
            for spec in specs
        ],
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # A file object, not a path: torch.export names its archives *.pt2 and warns about any
    # other suffix, while the course's convention (and the CLI's contract) is policy.pt.
    with path.open("wb") as file:
        torch.export.save(program, file, extra_files={"metadata.json": json.dumps(metadata)})
    return path


def _torch_dtype(spec: InputSpec) -> torch.dtype:
    return torch.from_numpy(np.zeros(0, spec.dtype)).dtype


def _describe(values: np.ndarray) -> str:
    return f"an array of shape {values.shape} and dtype {values.dtype}"


def _expected(spec: InputSpec, *, batch: bool) -> str:
    """What a key takes, e.g. ``shape (batch, 2) of float32``."""
    dims = ", ".join((["batch"] if batch else []) + list(map(str, spec.shape)))
    return f"shape ({dims}{',' if len(spec.shape) + batch == 1 else ''}) of {spec.dtype}"


def _count(spec: InputSpec) -> str:
    """How many numbers one observation holds under the key, e.g. ``2 numbers``."""
    size = int(np.prod(spec.shape))
    return f"{size} number{'s' if size != 1 else ''}"


def _numbers(values: Any, spec: InputSpec, *, root: str) -> np.ndarray:
    """The value as a NumPy array of numbers, or an ObservationError that says what it is.

    ``root`` names the argument as in :func:`_gather`: ``"observations"`` for a batch (the
    value then has a batch axis), ``"observation"`` for the one observation of ``act``.
    """
    name, expected = _key_name(spec.path, root), _expected(spec, batch=root == "observations")
    try:
        array = np.asarray(values)
    except ValueError as error:  # NumPy refuses nested lists of uneven lengths.
        raise ObservationError(
            f"{name} is a nested list of uneven lengths, not one array ({error}); the policy "
            f"expects {expected}. Fix: give every observation the {_count(spec)} of "
            "this key's space."
        ) from error
    if not (np.issubdtype(array.dtype, np.number) or array.dtype == np.bool_):
        raise ObservationError(
            f"{name} is {_describe(array)}, not numbers; the policy expects {expected}. "
            "Fix: pass the environment's observation for this key."
        )
    return array


def _converted(values: Any, spec: InputSpec) -> np.ndarray:
    """One key's batch as the network takes it, or an ObservationError that says what is wrong."""
    raw = _numbers(values, spec, root="observations")
    expected = _expected(spec, batch=True)
    if raw.shape == spec.shape:
        raise ObservationError(
            f"{spec.name} is {_describe(raw)}: one observation without its batch axis. The "
            f"policy expects {expected}. Fix: call policy.act(observation) for one "
            f"observation, or add the batch axis ({spec.name}[None])."
        )
    if raw.shape[1:] != spec.shape or raw.ndim != len(spec.shape) + 1:
        transposed = len(spec.shape) == 1 and raw.ndim == 2 and raw.shape[0] == spec.shape[0]
        fix = (
            f"it looks transposed, one column per observation: pass {spec.name}.T"
            if transposed
            else f"give each row the {_count(spec)} of one observation of this key's "
            "space, from the env the policy was trained on (stack_observations stacks them)"
        )
        raise ObservationError(
            f"{spec.name} is {_describe(raw)}; the policy expects {expected}. Fix: {fix}."
        )
    if not len(raw):
        raise ObservationError(
            f"{spec.name} is {_describe(raw)}: no observation. The policy acts on batches of "
            "at least one (it was exported for those). Fix: call it only when there is an "
            "observation to act on."
        )
    target = np.dtype(spec.dtype)
    if not np.issubdtype(target, np.floating):
        if np.issubdtype(raw.dtype, np.floating):
            raise ObservationError(
                f"{spec.name} is {_describe(raw)}; the policy expects {expected}: whole "
                "numbers, as the environment gives them (pixels 0-255 for a uint8 image, "
                "category numbers). Fix: pass the observation unchanged (the policy scales "
                "images and one-hot encodes categories itself), or .astype(np."
                f"{target.name}) if the values are whole numbers."
            )
        cast = raw.astype(target)
        if not np.array_equal(cast.astype(raw.dtype), raw):
            raise ObservationError(
                f"{spec.name} is {_describe(raw)} with values from {raw.min()} to {raw.max()}, "
                f"which {target.name} cannot hold; the policy expects {expected}. Fix: pass "
                "the environment's observation unchanged."
            )
        raw = cast
    if spec.low is not None:
        rows = raw.reshape(len(raw), -1)
        low = np.broadcast_to(np.asarray(spec.low), spec.shape).reshape(1, -1)
        high = np.broadcast_to(np.asarray(spec.high), spec.shape).reshape(1, -1)
        bad = np.flatnonzero(((rows < low) | (rows > high)).any(axis=1))
        if bad.size:
            raise ObservationError(
                f"{spec.name} holds {raw[bad[0]].tolist()} in row {int(bad[0])}, outside the "
                f"values its space allows (from {spec.low} to {spec.high}), the only ones the "
                "network was trained on. Fix: pass values of the environment's space."
            )
    with np.errstate(over="ignore"):  # A float64 beyond float32's range: reported below.
        values = raw.astype(target, copy=False)
    if np.issubdtype(target, np.floating):
        bad = np.flatnonzero(~np.isfinite(values.reshape(len(values), -1)).all(axis=1))
        if bad.size:
            example = raw[bad[0]]
            what = (
                f"numbers too large for {target.name} (at most {np.finfo(target).max:.1e}), "
                "infinite once converted,"
                if np.isfinite(example).all()
                else "NaN or infinite numbers"
            )
            more = f" and {bad.size - 10} more" if bad.size > 10 else ""
            raise ObservationError(
                f"{spec.name} holds {what} in row(s) {bad[:10].tolist()}{more}, e.g. "
                f"{example.tolist()}. The policy expects finite numbers (a network turns NaN "
                "into some action without complaint). Fix: check the sensor or the code that "
                "builds the observation."
            )
    return values


def _gather(
    observations: Any,
    expected: dict[str, Any],
    path: tuple[str, ...] = (),
    *,
    root: str = "observations",
) -> dict[tuple[str, ...], Any]:
    """The value for every leaf of ``expected``, with errors for wrong keys.

    ``root`` names the argument in messages: ``"observations"`` for a batch, ``"observation"``
    for the single observation :meth:`TorchPolicy.act` takes.
    """
    name = _key_name(path, root)
    if not isinstance(observations, Mapping):
        shown = (
            _describe(observations)
            if isinstance(observations, np.ndarray)
            else type(observations).__name__
        )
        example = (
            "the env's observation"
            if root == "observation"
            else "stack_observations of the env's observations"
        )
        raise ObservationError(
            f"{name} is {shown}, not a dict; the policy expects a dict with the keys "
            f"{list(expected)}. Fix: pass {{key: value}}, e.g. {example}."
        )
    missing = [key for key in expected if key not in observations]
    if missing:
        raise ObservationError(
            f"{name} lacks the key(s) {missing}; the policy needs {list(expected)}, got "
            f"{list(observations)}. Fix: pass every key of the env the policy was trained on."
        )
    extra = [key for key in observations if key not in expected]
    if extra:
        raise ObservationError(
            f"{name} has the key(s) {extra}, which the policy was not trained on; it takes "
            f"{list(expected)}. Fix: pass only those keys, e.g. {{key: obs[key] for key in "
            f"{list(expected)}}}; a renamed key or another env's observation would be misread."
        )
    leaves: dict[tuple[str, ...], Any] = {}
    for key, node in expected.items():
        if isinstance(node, InputSpec):
            leaves[(*path, key)] = observations[key]
        else:
            leaves.update(_gather(observations[key], node, (*path, key), root=root))
    return leaves


class TorchPolicy:
    """A greedy policy loaded from :func:`export_policy`'s file, running on torch alone.

    Before the network runs, every batch is checked against what the policy was exported
    for: the keys, each key's shape and dtype (an integer key, e.g. a uint8 image, takes
    integers only, since a float there is usually an image already scaled to [0, 1]), the
    range of a categorical key, finite numbers in a float key, and one batch size for all
    keys. A mismatch raises :class:`ObservationError`, which names the key, what it got,
    what it expects and the fix, instead of acting: the network itself would turn any
    numbers into an action, a NaN included. Notebooks 04 and 05 use it.

    Example:
        >>> policy = load_policy("runs/latest/policy.pt")  # doctest: +SKIP
        >>> policy({"cart": np.zeros((1, 2)), "pole": np.zeros((1, 2))})  # doctest: +SKIP
        array([0])
    """

    def __init__(self, network: Callable, metadata: dict[str, Any]) -> None:
        self.network = network
        self.metadata = metadata
        self.keys: list[str] = metadata["keys"]
        self.inputs = _specs_from_metadata(metadata)
        self._expected = unflatten_paths({spec.path: spec for spec in self.inputs})

    def network_inputs(self, observations: ObservationBatch) -> dict[str, Any]:
        """The batch as the network's tensors, after the checks above.

        Raises:
            ObservationError: If a key the policy was trained on is missing or one it was not
                trained on is there, a key's value has the wrong shape, a dtype that cannot
                be cast without changing values, values outside a categorical key's range or
                NaN or infinite numbers, or the keys' batch sizes differ.
        """
        leaves = _gather(observations, self._expected)
        arrays = {spec.path: _converted(leaves[spec.path], spec) for spec in self.inputs}
        sizes = {_key_name(path): len(values) for path, values in arrays.items()}
        if len(set(sizes.values())) > 1:
            listed = ", ".join(f"{name}: {size}" for name, size in sizes.items())
            raise ObservationError(
                f"The keys hold different numbers of observations ({listed}); the policy "
                "expects one row per observation under every key. Fix: stack the same "
                "observations under every key (stack_observations does)."
            )
        return unflatten_paths(
            {path: torch.from_numpy(np.ascontiguousarray(a)) for path, a in arrays.items()}
        )

    @property
    def scores(self) -> str:
        """What the network returns: ``"q_values"`` (DQN) or ``"action_dist_inputs"`` (PPO).

        Files written before PPO policies (no ``scores`` in the metadata) are DQN's.
        """
        return self.metadata.get("scores", SCORES_Q_VALUES)

    def action_scores(self, observations: ObservationBatch) -> np.ndarray:
        """The network's scores, shape ``(batch, num_actions)``: Q-values or action logits.

        Raises:
            ObservationError: As :meth:`network_inputs`.
        """
        inputs = self.network_inputs(observations)
        with torch.no_grad():
            return self.network(inputs).numpy()

    def q_values(self, observations: ObservationBatch) -> np.ndarray:
        """Q-values of shape ``(batch, num_actions)`` for a batch of dict observations.

        Raises:
            ObservationError: As :meth:`network_inputs`.
            ValueError: If the policy was exported from a PPO module, which has no Q-values.
        """
        if self.scores != SCORES_Q_VALUES:
            raise ValueError(
                f"This policy returns {self.scores} (it was exported from a PPO module), not "
                "Q-values. Fix: call policy.action_scores(observations); its argmax is the "
                "greedy action, as for Q-values."
            )
        return self.action_scores(observations)

    def __call__(self, observations: ObservationBatch) -> np.ndarray:
        """Greedy actions, one per row of the batch.

        Raises:
            ObservationError: As :meth:`network_inputs`.
        """
        return self.action_scores(observations).argmax(axis=-1)

    def act(self, observation: Mapping[str, Any]) -> int:
        """The greedy action for one (unbatched) dict observation, as ``env.step`` takes it.

        Raises:
            ObservationError: If it is not a dict, lacks or adds a key, or a key's value is
                not the shape of one observation (a batch passed here included), or as
                :meth:`network_inputs` for the batch of one it makes.
        """
        leaves = _gather(observation, self._expected, root="observation")
        batch: dict[tuple[str, ...], np.ndarray] = {}
        for spec in self.inputs:
            value = _numbers(leaves[spec.path], spec, root="observation")
            if value.shape != spec.shape:
                name = _key_name(spec.path, "observation")
                fix = (
                    "this is a batch: call the policy itself, policy(observations), not act"
                    if value.shape[1:] == spec.shape
                    else f"give {name} the {_count(spec)} of one observation"
                )
                raise ObservationError(
                    f"{name} is {_describe(value)}; the policy expects "
                    f"{_expected(spec, batch=False)} for one observation. Fix: {fix}."
                )
            batch[spec.path] = value[None]
        return int(self(unflatten_paths(batch))[0])


def load_policy(path: str | Path) -> TorchPolicy:
    """Loads a policy file written by :func:`export_policy`; imports torch only.

    Raises:
        FileNotFoundError: If there is no such file.
        ValueError: If the file is not a policy exported by this course (or is corrupt).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"No policy file at {path}. Train first: python -m course_utils train --out DIR "
            "writes DIR/policy.pt."
        )
    if not zipfile.is_zipfile(path):
        raise ValueError(
            f"{path} is not a policy file (a policy is a torch.export zip archive; this file is "
            "damaged or something else). Export it again with the train command."
        )
    extra_files = {"metadata.json": ""}
    try:
        with path.open("rb") as file:
            program = torch.export.load(file, extra_files=extra_files)
        metadata = json.loads(extra_files["metadata.json"])
    except Exception as error:  # torch raises many types for a damaged archive.
        raise ValueError(
            f"{path} is not a readable policy file ({type(error).__name__}: {error}). "
            "Export it again with course_utils.evaluation.export_policy or the train command."
        ) from error
    if metadata.get("format") != POLICY_FORMAT:
        raise ValueError(
            f"{path} is a torch.export file but not a course policy (format "
            f"{metadata.get('format')!r}, expected {POLICY_FORMAT!r})."
        )
    return TorchPolicy(program.module(), metadata)
