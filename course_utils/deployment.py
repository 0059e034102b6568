"""The deployment runtime: a trained module as a plain PyTorch file, loaded and run without Ray.

:func:`export_policy` writes a module's greedy network (:class:`~course_utils.evaluation.
GreedyNetwork`) as a ``torch.export`` program with metadata; :func:`load_policy` reads it with
torch alone as a :class:`TorchPolicy`, which refuses a wrong observation (keys, shapes, dtypes,
categorical ranges, NaN) with :class:`ObservationError` before it acts; :func:`measure_latency`
times it. The file records the Gymnasium id of the env the module was trained on
(:attr:`TorchPolicy.env_id`); :func:`checked_env_id` makes sure an env gives the observations
a policy takes before it plays there.

Notebooks 04, 05, 07 and 08, ``python -m course_utils train|evaluate``,
``scripts/make_pretrained.py`` and ``scripts/act_without_ray.py`` use it. It imports no Ray
(only :func:`export_policy`, given an RLlib module, runs RLlib code), so a deployed application
that loads and runs a policy never imports Ray.
"""

from __future__ import annotations

import ast
import contextlib
import copy
import dataclasses
import io
import json
import os
import pickletools
import re
import timeit
import zipfile
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
import tree
from torch import nn

from course_utils import envs
from course_utils.evaluation import SCORES_Q_VALUES, GreedyNetwork, ObservationBatch
from course_utils.files import written_whole
from course_utils.replay import key_name

POLICY_FORMAT = "rllib-dict-obs-course/policy-v1"
"""Tag written into every exported policy; :func:`load_policy` checks it."""

_ENV_ID = re.compile(r"(?:[A-Za-z0-9_\-]+/)?[A-Za-z0-9_.\-]+")
"""A Gymnasium env id as the registry names it (``CartPoleWithCamera-v1``, ``ns/Name-v0``),
without the ``module:`` prefix with which ``gym.make`` imports a module first
(gymnasium/envs/registration.py:494-497): an id read from a file must not run code."""


class ObservationError(ValueError):
    """A wrong observation handed to a :class:`TorchPolicy`, refused before the network runs.

    Every check raises this one type, a missing key included, so an application catches every
    wrong observation in one ``except``. It is not a ``KeyError``: the caller passed a wrong
    argument and looked nothing up (and a ``KeyError`` prints its message in quotes). The
    message names the key, what it got, what the policy expects, and the fix.

    Example:
        >>> cart = {"path": ["cart"], "shape": [2], "dtype": "float32", "low": None, "high": None}
        >>> metadata = {"keys": ["cart"], "shapes": {"cart": [2]}, "scores": "q_values"}
        >>> metadata["inputs"] = [cart]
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
        shape: The shape of one observation (without the batch axis).
        dtype: The NumPy dtype the network receives: the one RLlib hands the module.
        low: For a categorical key (``Discrete``, ``MultiDiscrete``, ``MultiBinary``), the
            smallest value allowed (a number, or a list per component); else None.
        high: The largest value allowed, like ``low``.
    """

    path: tuple[str, ...]
    shape: tuple[int, ...]
    dtype: str
    low: Any
    high: Any

    @property
    def name(self) -> str:
        """How messages name the key, e.g. ``observations['camera']``."""
        return key_name(self.path, "observations")

    @classmethod
    def from_metadata(cls, entry: Mapping[str, Any]) -> InputSpec:
        return cls(
            tuple(entry["path"]), tuple(entry["shape"]), entry["dtype"], entry["low"], entry["high"]
        )


def _input_specs(observation_space: gym.spaces.Dict, path: tuple[str, ...] = ()) -> dict[str, Any]:
    """One :class:`InputSpec` per (possibly nested) key of a ``Dict`` space, nested as it is."""
    specs: dict[str, Any] = {}
    for key, space in observation_space.spaces.items():
        key_path = (*path, key)
        if isinstance(space, gym.spaces.Dict):
            specs[key] = _input_specs(space, key_path)
            continue
        # The dtype the module receives: RLlib's convert_to_torch_tensor
        # (ray/rllib/utils/torch_utils.py) turns float arrays into float32 (float16 too, here:
        # the same values) and leaves integers and booleans as they are.
        dtype = np.dtype(space.dtype)
        if np.issubdtype(dtype, np.floating):
            dtype = np.dtype(np.float32)
        low = high = None
        if isinstance(space, gym.spaces.Discrete):
            low, high = int(space.start), int(space.start + space.n - 1)
        elif isinstance(space, gym.spaces.MultiDiscrete):
            low, high = space.start.tolist(), (space.start + space.nvec - 1).tolist()
        elif isinstance(space, gym.spaces.MultiBinary):
            low, high = 0, 1
        elif not isinstance(space, gym.spaces.Box):
            raise ValueError(
                f"{key_name(key_path, 'observations')} has the space {space}; an exported "
                "policy takes Box, Discrete, MultiDiscrete, MultiBinary and nested Dict keys."
            )
        specs[key] = InputSpec(key_path, tuple(space.shape), dtype.name, low, high)
    return specs


def _plain_env_id(env_id: Any) -> bool:
    return isinstance(env_id, str) and bool(_ENV_ID.fullmatch(env_id))


def _space_of(env_id: str) -> gym.Space:
    """The observation space of the Gymnasium env ``env_id`` (a course env's module imported
    first, which registers it).

    Raises:
        ValueError: If no env of that id is registered in this process.
    """
    try:
        return envs.observation_space(env_id)
    except gym.error.Error as error:  # NameNotFound, VersionNotFound, DeprecatedEnv, ...
        raise ValueError(
            f"{env_id!r} is not a Gymnasium env registered in this process ({error}). Fix: "
            "register it (gym.register) first, or give the id of a course env: "
            f"{sorted(envs.COURSE_ENVS)}."
        ) from None


def _env_of(env_id: str | None, observation_space: gym.Space | None) -> tuple[str, gym.Space]:
    """The env id and observation space :func:`export_policy` records, each from the other
    when one is not given, checked to agree for a course env."""
    if env_id is None:
        if observation_space is None:
            raise ValueError(
                "export_policy needs the env the module was trained on. Fix: pass "
                "env_id=settings.env_id (the Gymnasium id)."
            )
        matches = [i for i in envs.COURSE_ENVS if envs.observation_space(i) == observation_space]
        if len(matches) != 1:
            raise ValueError(
                f"export_policy cannot tell which env the module was trained on: the space "
                f"{observation_space} is the observation space of {len(matches)} course envs "
                f"{matches or ''} (of {sorted(envs.COURSE_ENVS)}). Fix: pass env_id=..., the "
                "Gymnasium id of the env it was trained on (settings.env_id)."
            )
        return matches[0], observation_space
    if not _plain_env_id(env_id):
        raise ValueError(
            f"env_id must be a Gymnasium id such as {envs.ENV_ID!r}, got {env_id!r}: an id "
            "with a 'module:' prefix makes gym.make import that module, and a policy file "
            "must not ask its reader to. Fix: import the module yourself and give the id alone."
        )
    if observation_space is None:
        return env_id, _space_of(env_id)
    if env_id in envs.COURSE_ENVS and _space_of(env_id) != observation_space:
        raise ValueError(
            f"observation_space {observation_space} is not the observation space of "
            f"{env_id!r}, {_space_of(env_id)}. Fix: pass the space of the env the module was "
            "trained on, or leave observation_space out (env_id's is then used)."
        )
    return env_id, observation_space


def export_policy(
    rl_module: nn.Module,
    path: str | Path,
    *,
    env_id: str | None = None,
    observation_space: gym.Space | None = None,
) -> Path:
    """Writes the module's greedy network to ``path`` (``policy.pt``) as a ``torch.export`` file.

    The network returns a DQN module's Q-values or a PPO module's ``action_dist_inputs`` (the
    metadata's ``scores`` says which). It takes each key in the dtype RLlib hands the module
    (a uint8 image as uint8, a ``Discrete`` as int64, floats as float32), so the conversions
    inside it (an image's scaling, a one-hot) run on the same values as in training.

    The file is written under a temporary name beside ``path`` and moved into place when it
    is complete, so a failure halfway (a full disk, Ctrl-C) leaves the previous ``path`` as
    it was.

    Args:
        rl_module: The trained RLlib module (DQN or PPO).
        path: Where to write the file; its folder is created.
        env_id: The Gymnasium id of the env the module was trained on (``settings.env_id``),
            recorded in the file: ``python -m course_utils evaluate`` and
            ``scripts/act_without_ray.py`` play the policy there. None: the course env
            (:data:`course_utils.envs.COURSE_ENVS`) whose observation space is
            ``observation_space``.
        observation_space: The env's ``Dict`` observation space. None: ``env_id``'s. Given
            with a course env's id, it must be that env's.

    Raises:
        ValueError: If the env is not known or not a plain Gymnasium id, the space is not
            the env's or not a ``Dict``, or the space holds a key no policy can take.
        course_utils.files.DiskFullError: If the disk filled up (the previous file is intact).
    """
    env_id, observation_space = _env_of(env_id, observation_space)
    if not isinstance(observation_space, gym.spaces.Dict):
        raise ValueError(
            f"export_policy needs the env's Dict observation space, got {observation_space}."
        )
    specs = _input_specs(observation_space)
    network = GreedyNetwork(
        copy.deepcopy(rl_module).cpu().eval(), observation_space=observation_space
    )
    example = tree.map_structure(
        lambda spec: torch.from_numpy(np.zeros((2, *spec.shape), spec.dtype)), specs
    )
    batch = torch.export.Dim("batch", min=1)
    dynamic = {"observations": tree.map_structure(lambda spec: {0: batch}, specs)}
    with torch.no_grad():
        program = torch.export.export(network, (example,), dynamic_shapes=dynamic)
    metadata = {
        "format": POLICY_FORMAT,
        "env_id": env_id,
        "keys": list(observation_space.spaces),
        "shapes": tree.map_structure(lambda spec: list(spec.shape), specs),
        "flatten": network.flatten,
        "scores": network.scores,
        "inputs": [dataclasses.asdict(spec) for spec in tree.flatten(specs)],
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # A file object, not a path: torch.export names its archives *.pt2 and warns about any
    # other suffix, while the course's convention (and the CLI's contract) is policy.pt.
    with written_whole(path) as temporary, temporary.open("wb") as file:
        torch.export.save(program, file, extra_files={"metadata.json": json.dumps(metadata)})
    return path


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
    """The value as a NumPy array of numbers; ``root`` names the argument, as in :func:`_gather`."""
    name, expected = key_name(spec.path, root), _expected(spec, batch=root == "observations")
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
    """One key's batch as the network takes it, after every check of that key."""
    raw = _numbers(values, spec, root="observations")
    expected = _expected(spec, batch=True)
    if raw.shape == spec.shape:
        raise ObservationError(
            f"{spec.name} is {_describe(raw)}: one observation without its batch axis. The "
            f"policy expects {expected}. Fix: call policy.act(observation) for one "
            f"observation, or add the batch axis ({spec.name}[None])."
        )
    if raw.shape[1:] != spec.shape:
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
    """The value for every leaf of ``expected``, refusing missing and extra keys.

    ``root`` names the argument in messages: ``"observations"`` for a batch, ``"observation"``
    for the single observation :meth:`TorchPolicy.act` takes.
    """
    name = key_name(path, root)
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
    keys. A mismatch raises :class:`ObservationError` instead of acting: the network itself
    would turn any numbers into an action, a NaN included. :attr:`env_id` is the Gymnasium id
    of the env it was trained on.
    """

    def __init__(self, network: Callable, metadata: dict[str, Any]) -> None:
        self.network = network
        self.metadata = metadata
        self.keys: list[str] = metadata["keys"]
        # The Gymnasium id of the env the policy was trained on. Every file load_policy
        # accepts records it; None only for a policy built by hand.
        self.env_id: str | None = metadata.get("env_id")
        self.inputs = [InputSpec.from_metadata(entry) for entry in metadata["inputs"]]
        by_path = {spec.path: spec for spec in self.inputs}
        # The specs nested as the observations are: the metadata's shapes, each key's shape
        # replaced by its spec (dm-tree goes down the dicts until a path names a key).
        self._expected = tree.traverse_with_path(
            lambda path, _: by_path.get(path), metadata["shapes"]
        )

    @property
    def scores(self) -> str:
        """What the network returns: ``"q_values"`` (DQN) or ``"action_dist_inputs"`` (PPO)."""
        return self.metadata["scores"]

    def action_scores(self, observations: ObservationBatch) -> np.ndarray:
        """The network's scores, shape ``(batch, num_actions)``: Q-values or action logits.

        Raises:
            ObservationError: If the batch is not what the policy was exported for.
        """
        leaves = _gather(observations, self._expected)
        arrays = {spec.path: _converted(leaves[spec.path], spec) for spec in self.inputs}
        sizes = {key_name(path, "observations"): len(values) for path, values in arrays.items()}
        if len(set(sizes.values())) > 1:
            listed = ", ".join(f"{name}: {size}" for name, size in sizes.items())
            raise ObservationError(
                f"The keys hold different numbers of observations ({listed}); the policy "
                "expects one row per observation under every key. Fix: stack the same "
                "observations under every key (stack_observations does)."
            )
        inputs = tree.map_structure(
            lambda spec: torch.from_numpy(np.ascontiguousarray(arrays[spec.path])), self._expected
        )
        with torch.no_grad():
            return self.network(inputs).numpy()

    def q_values(self, observations: ObservationBatch) -> np.ndarray:
        """Q-values of shape ``(batch, num_actions)``; a PPO policy has none (ValueError)."""
        if self.scores != SCORES_Q_VALUES:
            raise ValueError(
                f"This policy returns {self.scores} (it was exported from a PPO module), not "
                "Q-values. Fix: call policy.action_scores(observations); its argmax is the "
                "greedy action, as for Q-values."
            )
        return self.action_scores(observations)

    def example_batch(self, batch_size: int, *, seed: int = 0) -> dict[str, Any]:
        """A batch of ``batch_size`` random observations the policy accepts, e.g. to time it.

        Floats are small (uniform in [-0.05, 0.05], like CartPole's start states), categories
        are drawn from their range, other integer keys (an image) from 0-255, in each key's
        dtype and nested as the observations are. They are not observations of the env.
        """
        rng = np.random.default_rng(seed)

        def values(spec: InputSpec) -> np.ndarray:
            size, dtype = (batch_size, *spec.shape), np.dtype(spec.dtype)
            if np.issubdtype(dtype, np.floating):
                return rng.uniform(-0.05, 0.05, size=size).astype(dtype)
            if dtype == np.bool_:
                return rng.integers(0, 2, size=size).astype(dtype)
            low = 0 if spec.low is None else np.asarray(spec.low)
            high = min(255, np.iinfo(dtype).max) if spec.high is None else np.asarray(spec.high)
            return rng.integers(low, high, size=size, endpoint=True).astype(dtype)

        return tree.map_structure(values, self._expected)

    def __call__(self, observations: ObservationBatch) -> np.ndarray:
        """Greedy actions, one per row of the batch."""
        return self.action_scores(observations).argmax(axis=-1)

    def act(self, observation: Mapping[str, Any]) -> int:
        """The greedy action for one (unbatched) dict observation, as ``env.step`` takes it."""
        leaves = _gather(observation, self._expected, root="observation")
        batch: dict[tuple[str, ...], np.ndarray] = {}
        for spec in self.inputs:
            value = _numbers(leaves[spec.path], spec, root="observation")
            if value.shape != spec.shape:
                name = key_name(spec.path, "observation")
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
        return int(self(tree.map_structure(lambda spec: batch[spec.path], self._expected))[0])


def checked_env_id(policy: TorchPolicy, env_id: str | None = None) -> str:
    """The env to play ``policy`` on: ``env_id``, or the env the policy was exported for;
    registered in this process (a course env's module imported) and checked to give the
    observations the policy takes, so that a wrong env is named before any episode starts.

    Raises:
        ValueError: If the policy records no env and none is given, the env is not
            registered, or its observations are not the policy's (other keys, shapes, dtypes
            or ranges).
    """
    chosen = env_id if env_id is not None else policy.env_id
    if chosen is None:
        raise ValueError(
            "The policy records no env id (it was built by hand, not loaded with "
            "load_policy). Fix: give the env to play it on."
        )
    space = _space_of(chosen)
    if chosen == policy.env_id:
        origin = "the env it was exported for"
        fix = (
            "the env changed since the policy was exported: export it again from a module "
            "trained on the env as it is now"
        )
    else:
        origin = f"not {policy.env_id!r}, the env it was exported for"
        fix = f"play it on {policy.env_id!r}, the env it was trained on"
    specs = _input_specs_or_none(space) if isinstance(space, gym.spaces.Dict) else None
    if not isinstance(specs, dict) or tree.flatten(specs) != policy.inputs:
        takes = [f"{spec.name}: {_expected(spec, batch=False)}" for spec in policy.inputs]
        raise ValueError(
            f"The env {chosen!r} ({origin}) does not give the observations the policy takes: "
            f"its observation space is {space}; the policy takes {', '.join(takes)}. Fix: "
            f"{fix}."
        )
    return chosen


def _input_specs_or_none(space: gym.spaces.Dict) -> dict[str, Any] | str:
    """:func:`_input_specs` of the space, or the reason it has none (a key no policy takes)."""
    try:
        return _input_specs(space)
    except ValueError as error:
        return str(error)


# --- vetting a policy file before torch reads it ------------------------------------------
#
# torch.export.load (torch 2.13) runs code from the file in several places, and has no safe
# mode of its own (its signature, torch/export/__init__.py:283-288, takes no weights_only):
# - data/sample_inputs/model.pt is read by torch.load(weights_only=True) and, if that fails,
#   again with weights_only=False (torch/_export/serde/serialize.py:437-441): a pickle of
#   os.system fails the first and runs in the second;
# - weights and constants whose config says use_pickle go through torch.load(weights_only=
#   False) (torch/export/pt2_archive/_package.py:891-892, 949-950), opaque constants through
#   pickle.loads (:978), custom objects through torch._C._pickle_load_obj (:972), and
#   data/aotinductor/ holds compiled code that is loaded and run (:1146-1160, _load_aoti);
# - models/model.json is not a pickle, but its symbolic shapes go to sympy.sympify, which
#   evaluates them as Python (serialize.py:2412), its guards_code is exec'd as the body of a
#   function when the program's module is made (torch/export/_unlift.py:198-212), its forward
#   argument names and attribute paths become Python source (torch/fx/graph.py:254-262), and a
#   node's target is looked up by getattr from ``torch`` (serialize.py:2344-2367), which
#   reaches os.system through torch.serialization.os.
# So every member is vetted against what export_policy writes before torch sees the file,
# torch then reads exactly the bytes that were vetted, and TORCH_FORCE_WEIGHTS_ONLY_LOAD
# (torch/serialization.py:1481-1494) makes every torch.load inside weights_only as well.

_POLICY_MEMBERS = re.compile(
    r"archive_format|archive_version|byteorder|version|\.data/version|\.data/serialization_id"
    r"|extra/metadata\.json|models/model\.json|data/sample_inputs/model\.pt"
    r"|data/weights/model_weights_config\.json|data/weights/weight_\d+"
    r"|data/constants/model_constants_config\.json|data/constants/tensor_\d+"
)
"""The members ``torch.export.save`` writes for one program with plain tensors (no AOTInductor
code, no pickled tensor subclasses, no custom objects), relative to the archive's folder."""

_REQUIRED_MEMBERS = (
    "archive_format",
    "archive_version",
    "models/model.json",
    "data/sample_inputs/model.pt",
    "data/weights/model_weights_config.json",
    "data/constants/model_constants_config.json",
    "extra/metadata.json",
)

_TENSOR_PICKLE_MEMBERS = re.compile(
    r"data\.pkl|\.format_version|\.storage_alignment|byteorder|version|\.data/version"
    r"|\.data/serialization_id|data/\d+"
)
"""The members of a ``torch.save`` zip of plain tensors. A TorchScript zip (``constants.pkl``,
``code/``), which ``torch.load`` hands to ``torch.jit.load``, is not among them."""

_PICKLE_GLOBALS = frozenset(
    {
        "collections OrderedDict",
        "torch._utils _rebuild_tensor_v2",
        *(
            f"torch {kind}Storage"
            for kind in ("Float", "Double", "Half", "BFloat16", "Long", "Int", "Short")
        ),
        *(f"torch {kind}Storage" for kind in ("Char", "Byte", "Bool")),
    }
)
"""What the pickle of a course policy's sample inputs imports (read off exported files): the
rebuild of a tensor, its storage type (one per dtype an observation key can have), and the
dict of backward hooks a tensor is pickled with."""

_PICKLE_OPCODES = frozenset(
    {
        "PROTO", "FRAME", "STOP", "MARK", "GLOBAL", "STACK_GLOBAL", "REDUCE", "BINPERSID",
        "EMPTY_TUPLE", "TUPLE", "TUPLE1", "TUPLE2", "TUPLE3", "EMPTY_DICT", "SETITEM",
        "SETITEMS", "EMPTY_LIST", "APPEND", "APPENDS", "BINPUT", "LONG_BINPUT", "MEMOIZE",
        "BINGET", "LONG_BINGET", "BININT", "BININT1", "BININT2", "LONG1", "BINFLOAT",
        "BINUNICODE", "SHORT_BINUNICODE", "BINUNICODE8", "NEWTRUE", "NEWFALSE", "NONE",
    }
)  # fmt: skip
"""The opcodes such a pickle needs: no BUILD, INST, OBJ or NEWOBJ (which build or call
objects by other paths than a vetted import), no extension registry, no out-of-band buffers."""

_MEMO_OPCODES = frozenset({"BINPUT", "LONG_BINPUT", "MEMOIZE"})
_STRING_OPCODES = frozenset({"BINUNICODE", "SHORT_BINUNICODE", "BINUNICODE8", "UNICODE"})

_NAME = re.compile(r"[A-Za-z0-9_.+\-]*")
"""A plain string of the program's JSON: a name, a dotted path, a number, a version."""

_ATEN_TARGET = re.compile(r"torch\.ops\.aten\.[A-Za-z_][A-Za-z0-9_]*\.[A-Za-z_][A-Za-z0-9_]*")
_OTHER_TARGET = re.compile(
    r"_operator\.(getitem|add|sub|mul|floordiv|truediv|mod|neg|eq|ne|lt|le|gt|ge|and_|or_)"
    r"|torch\.sym_(int|float|max|min|not|sqrt)"
)
"""Element access and the arithmetic of sizes, which a graph calls besides aten operators."""

_SYMPY_NAMES = frozenset({"Symbol", "Integer", "Add", "Mul", "Max", "Min", "Mod", "FloorDiv"})
_SYMBOL = re.compile(r"[a-z]+[0-9]+")
_WORD = re.compile(r"[A-Za-z0-9_]+")
_SYMPY_FLAGS = frozenset({"positive", "integer", "real", "nonnegative", "finite"})

_NODE_METADATA = frozenset({"stack_trace", "nn_module_stack", "torch_fn", "source_fn_stack"})
"""The metadata keys a node of an exported course network has; ``custom`` (JSON turned into
code comments) and the rest are refused."""

_FREE_TEXT = frozenset({"stack_trace", "nn_module_stack", "torch_fn", "source_fn_stack"})
_SHAPE_METHODS = frozenset({"size", "stride", "storage_offset", "dim"})


class UnsafePolicyError(ValueError):
    """A policy file that holds something :func:`export_policy` never writes, refused unread.

    Such a member could run code when torch loads it (a pickle, compiled code, Python source
    in the program), so :func:`load_policy` refuses the whole file before torch reads any of
    it. The message names the file and the member.
    """


def _refuse(path: Path, member: str, reason: str) -> UnsafePolicyError:
    return UnsafePolicyError(
        f"{path} is not a policy file the course wrote: its member {member} {reason}. It was "
        "not loaded, since loading it could run code from the file. Fix: load only policy "
        "files you made or trust; re-export a module you trained with "
        "course_utils.deployment.export_policy (python -m course_utils train writes "
        "DIR/policy.pt)."
    )


def _unreadable(path: Path, reason: str) -> ValueError:
    return ValueError(
        f"{path} is not a readable policy file ({reason}). Export it again with "
        "course_utils.deployment.export_policy or the train command."
    )


def _zip_records(data: bytes) -> tuple[str, dict[str, bytes]]:
    """The folder of a torch zip and its records as torch's own reader reads them.

    Raises:
        ValueError: If Python's and torch's zip readers disagree, a name is repeated, or the
            records are not all in one folder (what torch writes).
    """
    if data[:4] != b"PK\x03\x04":  # What torch.load looks at to choose zip over pickle.
        raise ValueError("it does not start as a zip archive")
    with zipfile.ZipFile(io.BytesIO(data)) as archive:
        names = archive.namelist()
    folders = {name.split("/", 1)[0] for name in names}
    if len(names) != len(set(names)) or len(folders) != 1 or any("/" not in n for n in names):
        raise ValueError(f"its members {names[:8]} are not one folder of distinct names")
    folder = folders.pop()
    reader = torch._C.PyTorchFileReader(io.BytesIO(data))
    records = sorted(reader.get_all_records())
    if records != sorted(name[len(folder) + 1 :] for name in names):
        raise ValueError("torch's zip reader sees other members than Python's")
    return folder, {record: reader.get_record(record) for record in records}


def _vet_pickle(data: bytes) -> str | None:
    """Why a pickle could run code (an import or opcode outside the allow-lists), or None.

    It walks the opcodes with ``pickletools.genops`` and unpickles nothing.
    """
    memo: dict[int, str | None] = {}
    pushed: list[str | None] = []  # What the last opcodes pushed (None: not a string).
    try:
        for opcode, argument, _ in pickletools.genops(data):
            name = opcode.name
            if name not in _PICKLE_OPCODES:
                return f"holds a pickle with the opcode {name}, which a policy never uses"
            if name in _MEMO_OPCODES:
                memo[len(memo) if name == "MEMOIZE" else argument] = pushed[-1] if pushed else None
                continue
            if name == "GLOBAL":
                imported = argument
            elif name == "STACK_GLOBAL":
                if len(pushed) < 2 or None in pushed[-2:]:
                    return "holds a pickle that imports a name it computes"
                imported = f"{pushed[-2]} {pushed[-1]}"
            else:
                imported = None
            if imported is not None and imported not in _PICKLE_GLOBALS:
                return f"holds a pickle that imports {imported.replace(' ', '.')}"
            if name in _STRING_OPCODES:
                pushed.append(argument)
            elif name in {"BINGET", "LONG_BINGET"}:
                pushed.append(memo.get(argument))
            else:
                pushed.append(None)
            del pushed[:-2]
    except Exception as error:  # genops raises ValueError and others on a damaged pickle.
        return f"holds a damaged pickle ({type(error).__name__}: {error})"
    return None


def _vet_tensor_pickle(data: bytes) -> str | None:
    """Why a ``torch.save`` zip of tensors could run code, or None."""
    try:
        folder, records = _zip_records(data)
    except Exception as error:
        return f"is not a torch zip of tensors ({error})"
    for record in records:
        if not _TENSOR_PICKLE_MEMBERS.fullmatch(record):
            return f"holds {folder}/{record}, which a zip of tensors never has"
    if "data.pkl" not in records:
        return "lacks data.pkl, the pickle of its tensors"
    reason = _vet_pickle(records["data.pkl"])
    return None if reason is None else f"(its {folder}/data.pkl) {reason}"


def _strings(value: Any, key: str = "") -> Any:
    """Every (key, string) in a parsed JSON document: dict keys and string values."""
    if isinstance(value, dict):
        for inner_key, inner in value.items():
            yield key, inner_key
            yield from _strings(inner, inner_key)
    elif isinstance(value, list):
        for inner in value:
            yield from _strings(inner, key)
    elif isinstance(value, str):
        yield key, value


_SYMPY_NODES = (ast.Expression, ast.Load, ast.keyword, ast.BinOp, ast.UnaryOp)
_SYMPY_NODES += (ast.Add, ast.Sub, ast.Mult, ast.USub, ast.Call, ast.Name, ast.Constant)
_GUARD_NODES = (ast.Expression, ast.Load, ast.Compare, ast.BoolOp, ast.BinOp, ast.UnaryOp)
_GUARD_NODES += (ast.Eq, ast.NotEq, ast.Lt, ast.LtE, ast.Gt, ast.GtE, ast.And, ast.Or)
_GUARD_NODES += (ast.Add, ast.Sub, ast.Mult, ast.USub, ast.Not, ast.Subscript)
_GUARD_NODES += (ast.Call, ast.Attribute, ast.Name, ast.Constant)


def _plain_constant(value: Any, strings: re.Pattern[str]) -> bool:
    """A number, a truth value, or a string of the given pattern."""
    if isinstance(value, str):
        return bool(strings.fullmatch(value))
    return isinstance(value, bool | int)


def _sympy_node_is_safe(node: ast.AST) -> bool:
    """One node of a symbolic size: sums and products of symbols, numbers, named functions."""
    if isinstance(node, ast.Call):
        return (
            isinstance(node.func, ast.Name)
            and node.func.id in _SYMPY_NAMES
            and all(keyword.arg in _SYMPY_FLAGS for keyword in node.keywords)
        )
    if isinstance(node, ast.Name):
        return node.id in _SYMPY_NAMES or bool(_SYMBOL.fullmatch(node.id))
    if isinstance(node, ast.Constant):
        return _plain_constant(node.value, _SYMBOL)
    return isinstance(node, _SYMPY_NODES)


def _guard_node_is_safe(node: ast.AST) -> bool:
    """One node of a guard: comparisons of the inputs' sizes (``L[...].size()[0]``), numbers."""
    if isinstance(node, ast.Call):
        return isinstance(node.func, ast.Attribute) and not node.args and not node.keywords
    if isinstance(node, ast.Attribute):
        return node.attr in _SHAPE_METHODS
    if isinstance(node, ast.Name):
        return node.id == "L"
    if isinstance(node, ast.Constant):
        return _plain_constant(node.value, _WORD)
    return isinstance(node, _GUARD_NODES)


def _parses_to_safe_nodes(text: str, node_is_safe: Callable[[ast.AST], bool]) -> bool:
    """Whether ``text`` parses as one Python expression made only of nodes ``node_is_safe``
    accepts (parsed with ``ast``, never run)."""
    try:
        parsed = ast.parse(text, mode="eval")
    except SyntaxError:
        return False
    return all(map(node_is_safe, ast.walk(parsed)))


def _vet_sympy(text: str) -> str | None:
    """Why a symbolic size (given to ``sympy.sympify``, which evaluates it) is unsafe, or None.

    A genuine one reads ``Symbol('s22', positive=True, integer=True)``.
    """
    unsafe = f"has the symbolic size {text[:80]!r}, which sympy would run as Python"
    return None if _parses_to_safe_nodes(text, _sympy_node_is_safe) else unsafe


def _vet_guard(text: str) -> str | None:
    """Why a guard (``exec``'d when the module is made) is unsafe, or None.

    A genuine one reads ``L['observations']['pole'].size()[0] == L['observations']['cart']
    .size()[0]``: comparisons of sizes of the inputs.
    """
    unsafe = f"has the guard {text[:80]!r}, which is Python torch would run"
    if any(char in text for char in '#\\"') or not text.isprintable():
        return unsafe
    return None if _parses_to_safe_nodes(text, _guard_node_is_safe) else unsafe


def _vet_treespec(text: str) -> str | None:
    """Why a pytree spec (its keys become names in Python source) is unsafe, or None."""
    try:
        spec = json.loads(text)
    except ValueError:
        return "has an input or output spec that is not JSON"
    for key, value in _strings(spec):
        if key == "context" and value != "null":
            try:
                keys = json.loads(value)
            except ValueError:
                return "has an input or output spec whose keys are not JSON"
            if not all(_NAME.fullmatch(str(inner)) for _, inner in _strings(keys)):
                return f"has input or output keys {value[:80]!r} that are not plain names"
        elif not _NAME.fullmatch(value):
            return f"has the input or output spec entry {value[:80]!r}"
    return None


def _vet_program(program: Any) -> str | None:
    """Why the program's JSON (``models/model.json``) could run code, or None.

    Every string of it is a plain name (what becomes Python source or a ``getattr`` path),
    except the fields that hold other text, each checked for what it is: node targets (aten
    operators only), symbolic sizes, guards, pytree specs, and the free text of a node's
    metadata (comments, without line breaks but the stack trace's).
    """
    for key, value in _strings(program):
        if key in {"target", "as_operator"}:
            if not (_ATEN_TARGET.fullmatch(value) or _OTHER_TARGET.fullmatch(value)):
                return f"calls {value[:80]!r}, which is not a PyTorch tensor operator"
        elif key == "metadata" and value not in _NODE_METADATA:
            return f"has node metadata {value[:80]!r}, which a course network never has"
        elif key == "expr_str":
            if reason := _vet_sympy(value):
                return reason
        elif key == "guards_code":
            if reason := _vet_guard(value):
                return reason
        elif key in {"in_spec", "out_spec"}:
            if reason := _vet_treespec(value):
                return reason
        elif key in _FREE_TEXT:
            lines = value.split("\n") if key == "stack_trace" else [value]
            if not all(line.isprintable() for line in lines):
                return f"has {key} text with control characters, {value[:80]!r}"
        elif not _NAME.fullmatch(value):
            return f"has the string {value[:80]!r} under {key!r}, where a name belongs"
    return None


def _vet_payload_config(config: Any, prefix: str) -> str | None:
    """Why a weights or constants config could make torch unpickle a member, or None."""
    if not isinstance(config, dict) or not isinstance(config.get("config"), dict):
        return "is not a config of tensors"
    for fqn, entry in config["config"].items():
        if not isinstance(entry, dict) or entry.get("use_pickle") is not False:
            return f"has {str(fqn)[:80]!r} stored as a pickle (use_pickle), not as raw tensor bytes"
        if not re.fullmatch(rf"{prefix}\d+", str(entry.get("path_name"))):
            return f"has {str(fqn)[:80]!r} in the member {str(entry.get('path_name'))[:80]!r}"
    for _, value in _strings(config):
        if not _NAME.fullmatch(value):
            return f"has the string {value[:80]!r}, where a name belongs"
    return None


def _vetted_archive(path: Path, data: bytes) -> None:
    """Refuses a policy file holding anything that could run code when torch loads it.

    Raises:
        ValueError: If the file is not a torch.export archive.
        UnsafePolicyError: If a member is not what :func:`export_policy` writes.
    """
    try:
        folder, records = _zip_records(data)
    except Exception as error:
        raise _unreadable(path, f"{type(error).__name__}: {error}") from error
    missing = [name for name in _REQUIRED_MEMBERS if name not in records]
    if missing:
        raise _unreadable(path, f"it lacks {missing}, which every torch.export file has")
    for record in records:
        if not _POLICY_MEMBERS.fullmatch(record):
            raise _refuse(path, f"{folder}/{record}", "is not one export_policy writes")

    def member_json(record: str) -> Any:
        try:
            return json.loads(records[record])
        except ValueError as error:
            raise _refuse(path, f"{folder}/{record}", f"is not JSON ({error})") from error

    checks = {
        "data/sample_inputs/model.pt": _vet_tensor_pickle(records["data/sample_inputs/model.pt"]),
        "models/model.json": _vet_program(member_json("models/model.json")),
        "data/weights/model_weights_config.json": _vet_payload_config(
            member_json("data/weights/model_weights_config.json"), "weight_"
        ),
        "data/constants/model_constants_config.json": _vet_payload_config(
            member_json("data/constants/model_constants_config.json"), "tensor_"
        ),
    }
    for record, reason in checks.items():
        if reason is not None:
            raise _refuse(path, f"{folder}/{record}", reason)
    # evaluate hands the env id to gym.make, which imports the module of a "module:" prefix.
    metadata = member_json("extra/metadata.json")
    # A file without it is of an older format, which load_policy reports as such.
    recorded = isinstance(metadata, dict) and "env_id" in metadata
    if recorded and not _plain_env_id(env_id := metadata["env_id"]):
        reason = (
            f"names the env {str(env_id)[:80]!r}, not a plain Gymnasium id (gym.make would "
            "import the module before its ':')"
        )
        raise _refuse(path, f"{folder}/extra/metadata.json", reason)


_FORCE_WEIGHTS_ONLY = "TORCH_FORCE_WEIGHTS_ONLY_LOAD"


@contextlib.contextmanager
def _weights_only_loads() -> Any:
    """Makes every ``torch.load`` weights-only meanwhile, whatever its caller passes."""
    previous = os.environ.get(_FORCE_WEIGHTS_ONLY)
    os.environ[_FORCE_WEIGHTS_ONLY] = "1"
    try:
        yield
    finally:
        if previous is None:
            del os.environ[_FORCE_WEIGHTS_ONLY]
        else:
            os.environ[_FORCE_WEIGHTS_ONLY] = previous


def load_policy(path: str | Path) -> TorchPolicy:
    """Loads a policy file written by :func:`export_policy`; imports torch only.

    The file is vetted before torch reads any of it: a ``torch.export`` archive holds pickles
    and Python source that ``torch.export.load`` runs, so a shared ``policy.pt`` could run any
    code. Only the members :func:`export_policy` writes are accepted, each checked for what it
    is (the pickle's opcodes walked without unpickling it, the program's strings read as
    names, operators, sizes and guards, the env id a plain Gymnasium id, since ``gym.make``
    imports the module of an id ``module:Name-v0``); anything else is refused unread.

    Raises:
        FileNotFoundError: If there is no such file.
        UnsafePolicyError: (a ValueError) If the file holds a member export_policy never
            writes, which could run code when loaded.
        ValueError: If the file is not a course policy, is corrupt, or is of an older format
            (one without the env id included: export it again).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"No policy file at {path}. Train first: python -m course_utils train --out DIR "
            "writes DIR/policy.pt."
        )
    data = path.read_bytes()
    if not zipfile.is_zipfile(io.BytesIO(data)):
        raise ValueError(
            f"{path} is not a policy file (a policy is a torch.export zip archive; this file is "
            "damaged or something else). Export it again with the train command."
        )
    _vetted_archive(path, data)
    extra_files = {"metadata.json": ""}
    try:
        # torch reads the bytes just vetted (not the file again, which could have changed).
        with _weights_only_loads():
            program = torch.export.load(io.BytesIO(data), extra_files=extra_files)
        metadata = json.loads(extra_files["metadata.json"])
    except Exception as error:  # torch raises many types for a damaged archive.
        raise _unreadable(path, f"{type(error).__name__}: {error}") from error
    if metadata.get("format") != POLICY_FORMAT:
        raise ValueError(
            f"{path} is a torch.export file but not a course policy (format "
            f"{metadata.get('format')!r}, expected {POLICY_FORMAT!r})."
        )
    # What TorchPolicy reads; files of older course versions lack some of it.
    missing = [
        key for key in ("env_id", "keys", "shapes", "scores", "inputs") if key not in metadata
    ]
    if missing:
        raise ValueError(
            f"{path} is a course policy of an older format: its metadata lacks {missing}. "
            "Export it again with course_utils.deployment.export_policy or the train command."
        )
    return TorchPolicy(program.module(), metadata)


@dataclasses.dataclass(frozen=True)
class Latency:
    """Microseconds per call of a policy on batches of ``batch_size`` observations."""

    batch_size: int
    median_us: float
    p90_us: float
    calls: int

    @property
    def per_observation_us(self) -> float:
        """Median microseconds per observation: ``median_us / batch_size``."""
        return self.median_us / self.batch_size


def measure_latency(
    policy: Callable[[Any], Any],
    observations: ObservationBatch,
    *,
    calls: int = 200,
    warmup: int = 20,
) -> Latency:
    """Times ``policy(observations)`` call by call, after ``warmup`` untimed calls.

    ``timeit.repeat`` turns the garbage collector off while it times. The median is reported,
    not the mean: on a shared machine a few calls are slowed by other work.
    """
    if calls < 1 or warmup < 0:
        raise ValueError(f"calls must be >= 1 and warmup >= 0, got {calls} and {warmup}.")
    for _ in range(warmup):
        policy(observations)
    # One call per timing (number=1), so the percentiles are of single calls.
    times = np.array(timeit.repeat(lambda: policy(observations), repeat=calls, number=1))
    batch_size = len(next(iter(observations.values())))
    median, p90 = np.percentile(times * 1e6, [50, 90])
    return Latency(batch_size, float(median), float(p90), calls)


def example_batch(
    shapes: Mapping[str, Sequence[int]], batch_size: int, *, seed: int = 0
) -> dict[str, np.ndarray]:
    """A batch of small random observations of the given shapes, e.g. to time a policy."""
    rng = np.random.default_rng(seed)
    return {
        key: rng.uniform(-0.05, 0.05, size=(batch_size, *shape)).astype(np.float32)
        for key, shape in shapes.items()
    }
