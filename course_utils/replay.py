"""A replay buffer for dict observations: one preallocated NumPy array per observation key.

RLlib 2.61's episode replay buffers keep whole episodes and, for every transition they hand
out, build a one-step ``SingleAgentEpisode`` that the learner connector then turns back into
a batch: about 0.15-0.3 ms per replayed transition, most of a DQN iteration on CartPole.
:class:`DictReplayBuffer` stores transitions in flat arrays instead (a ring of ``capacity``
slots, one array per observation key, each key's dtype kept: a uint8 image stays uint8) and
returns a batch of arrays in the columns DQN's loss reads. Each slot holds the observation
and the next one, so a 32x32x1 uint8 camera costs 2,048 bytes per transition (as float32 it
would be 8,192). :class:`~course_utils.dqn.CourseDQN` is the algorithm that uses it;
notebook 04 compares the two paths, notebook 07 reports the camera's bytes.

What a sampled row holds, for a transition ``t`` drawn at random (proportionally to its
priority when prioritised)::

    obs       o_t
    actions   a_t
    rewards   r_t + gamma r_(t+1) + ... + gamma^(k-1) r_(t+k-1)
    new_obs   o_(t+k)
    terminateds  whether o_(t+k) is terminal (then the loss does not bootstrap)
    n_step    k, at most n: fewer where the episode ended (terminated or truncated) or
              where step t+k has not been collected yet; the loss discounts by gamma^k
    weights   importance-sampling weight (1 for uniform replay)

Only a truncation's final observation is bootstrapped from (the episode was cut by the time
limit, the state is not terminal), a termination's never is.

Example:
    >>> import numpy as np
    >>> buffer = DictReplayBuffer(capacity=100, seed=0)
    >>> obs = {"cart": np.zeros((4, 2), np.float32), "pole": np.ones((4, 2), np.float32)}
    >>> buffer.add(
    ...     obs, np.array([0, 1, 0, 1]), np.ones(4), obs, np.array([0, 0, 0, 1], bool),
    ...     np.zeros(4, bool), episode_ids=["a"] * 4,
    ... )
    >>> batch = buffer.sample(3, n_step=3, gamma=0.5)
    >>> sorted(batch)
    ['actions', 'n_step', 'new_obs', 'obs', 'rewards', 'terminateds', 'weights']
    >>> batch["obs"]["cart"].shape, batch["obs"]["cart"].dtype
    ((3, 2), dtype('float32'))
    >>> buffer.bytes_per_transition
    62
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import tree

Observation = Mapping[str, Any] | np.ndarray
"""A batch of observations: an array, or a (possibly nested) dict of arrays, batch first."""

PRIORITY_EPSILON = 1e-6
"""Added to every |TD error|, so a transition the network fits perfectly is still replayed."""

# The buffer's private attributes that its state holds, each under its name without the "_".
_SAVED_ATTRIBUTES = (
    "obs",
    "next_obs",
    "actions",
    "rewards",
    "terminated",
    "truncated",
    "write_id",
    "successor",
    "priorities",
    "max_priority",
    "num_written",
    "episode_tail",
)


def key_name(path: Sequence[Any], root: str = "obs") -> str:
    """How messages name a (nested) observation key, by its path as dm-tree gives it.

    The course's modules name keys this way in their errors (the encoder, the exported
    policy, this buffer); the path of a flat observation, ``()``, names the root itself.

    Example:
        >>> key_name(("status", "mode")), key_name((), root="observations")
        ("obs['status']['mode']", 'observations')
    """
    return root + "".join(f"[{key!r}]" for key in path)


def _key_names(observations: Observation) -> str:
    """The observation's keys as :func:`key_name` names them, for messages."""
    return ", ".join(key_name(path) for path, _ in tree.flatten_with_path(observations))


class DictReplayBuffer:
    """A ring of ``capacity`` transitions with n-step returns and optional prioritised replay.

    Storage is allocated on the first :meth:`add` from that batch's keys, shapes and dtypes,
    so the same buffer serves a dict observation and RLlib's flattened one.

    Each slot also records its successor in the same episode (the transition ``t+1``, by
    its write number), filled in when that transition arrives, possibly in a later sample.
    The ring overwrites in write order, so a live transition's successor is live too; only
    an episode's newest transition can be overwritten before its successor arrives, and the
    write number per slot tells that the link must not be made.

    Args:
        capacity: Transitions kept; the oldest is overwritten first.
        prioritized: Proportional prioritised replay (Schaul et al., 2016): transition ``i``
            is drawn with probability ``p_i^alpha / sum_j p_j^alpha``, ``p_i`` its last
            |TD error| (new transitions get the largest priority seen so far).
        alpha: Priority exponent; 0 would be uniform. 0.6, as RLlib's prioritised buffer.
        beta: Importance-sampling exponent; the weights ``(N P(i))^-beta``, divided by
            their largest possible value, correct the bias of prioritised sampling. 0.4, as
            RLlib's.

    Raises:
        ValueError: If ``capacity`` is not positive or ``alpha``/``beta`` are negative.
    """

    def __init__(
        self,
        capacity: int,
        *,
        seed: int | None = None,
        prioritized: bool = False,
        alpha: float = 0.6,
        beta: float = 0.4,
    ) -> None:
        if not isinstance(capacity, int) or capacity < 1:
            raise ValueError(f"capacity must be a positive integer, got {capacity!r}.")
        if alpha < 0 or beta < 0:
            raise ValueError(f"alpha and beta must be >= 0, got alpha={alpha}, beta={beta}.")
        self.capacity = capacity
        self.prioritized = prioritized
        self.alpha = alpha
        self.beta = beta
        self.rng = np.random.default_rng(seed)
        # The observations in their own structure (dm-tree's "nest"), one array of
        # `capacity` rows per leaf; None until the first add() shows that structure.
        self._obs: Observation | None = None
        self._next_obs: Observation | None = None
        self._actions = np.zeros(0)
        self._rewards = np.zeros(capacity, np.float32)
        self._terminated = np.zeros(capacity, bool)
        self._truncated = np.zeros(capacity, bool)
        # Global write number of each slot's transition (-1: empty), and of its successor.
        self._write_id = np.full(capacity, -1, np.int64)
        self._successor = np.full(capacity, -1, np.int64)
        self._priorities = np.zeros(capacity, np.float64)  # p_i^alpha
        self._max_priority = 1.0
        self._num_written = 0
        # Per unfinished episode: the global write number of its latest transition.
        self._episode_tail: dict[Any, int] = {}
        self._last_sampled = np.zeros(0, np.int64)

    def __len__(self) -> int:
        """Transitions stored now (at most ``capacity``)."""
        return min(self._num_written, self.capacity)

    @property
    def bytes_per_transition(self) -> int:
        """Bytes of storage per slot: observations and next observations, action, reward,
        flags, bookkeeping (0 before the first :meth:`add`)."""
        if self._obs is None:
            return 0
        arrays = [
            *tree.flatten(self._obs),
            *tree.flatten(self._next_obs),
            self._actions,
            self._rewards,
            self._terminated,
            self._truncated,
            self._write_id,
            self._successor,
        ]
        if self.prioritized:
            arrays.append(self._priorities)
        return sum(array.nbytes for array in arrays) // self.capacity

    def _allocate(self, observations: Observation, actions: np.ndarray) -> None:
        def slots_for(values: Any) -> np.ndarray:
            values = np.asarray(values)
            return np.zeros((self.capacity, *values.shape[1:]), values.dtype)

        self._obs = tree.map_structure(slots_for, observations)
        self._next_obs = tree.map_structure(slots_for, observations)
        actions = np.asarray(actions)
        self._actions = np.zeros((self.capacity, *actions.shape[1:]), actions.dtype)

    def add(
        self,
        observations: Observation,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_observations: Observation,
        terminateds: np.ndarray,
        truncateds: np.ndarray,
        *,
        episode_ids: Sequence[Any],
    ) -> None:
        """Stores a batch of transitions ``(o_t, a_t, r_t, o_(t+1))``, batch first, in time
        order within each episode.

        ``terminateds``: whether ``o_(t+1)`` is terminal; ``truncateds``: whether the time
        limit cut the episode after this transition. A transition becomes the successor of
        the previous one with the same entry of ``episode_ids``.

        Raises:
            ValueError: If the batch's parts differ in length or its keys, shapes or dtypes
                differ from what the buffer holds.
        """
        count = len(episode_ids)
        obs_leaves = tree.flatten_with_path(observations)
        next_leaves = tree.flatten_with_path(next_observations)
        parts = {
            "actions": actions,
            "rewards": rewards,
            "terminateds": terminateds,
            "truncateds": truncateds,
            **{key_name(path, "observations"): v for path, v in obs_leaves},
            **{key_name(path, "next_observations"): v for path, v in next_leaves},
        }
        lengths = {name: len(value) for name, value in parts.items()}
        if set(lengths.values()) != {count}:
            raise ValueError(
                f"Every part of a batch of {count} transitions (one per episode id) needs "
                f"{count} rows, got {lengths}."
            )
        if count == 0:
            return
        if self._obs is None:
            self._allocate(observations, actions)
        self._check_layout(observations, "observations")
        self._check_layout(next_observations, "next_observations")

        write_ids = self._num_written + np.arange(count)
        slots = write_ids % self.capacity
        # Same structure as checked, so dm-tree lists the leaves of both in the same order.
        for stored, given in ((self._obs, observations), (self._next_obs, next_observations)):
            for rows, values in zip(tree.flatten(stored), tree.flatten(given), strict=True):
                rows[slots] = values
        self._actions[slots] = actions
        self._rewards[slots] = rewards
        self._terminated[slots] = terminateds
        self._truncated[slots] = truncateds
        self._write_id[slots] = write_ids
        self._successor[slots] = -1
        self._priorities[slots] = self._max_priority**self.alpha
        self._num_written += count
        self._link_episodes(episode_ids, write_ids, np.logical_or(terminateds, truncateds))

    def _check_layout(self, observations: Observation, name: str) -> None:
        given = dict(tree.flatten_with_path(observations))
        stored = dict(tree.flatten_with_path(self._obs))
        if set(given) != set(stored):
            raise ValueError(
                f"The {name} have the keys {_key_names(observations)}, but the buffer holds "
                f"{_key_names(self._obs)}. Use one buffer per observation space."
            )
        for path, values in given.items():
            values = np.asarray(values)
            expected = stored[path]
            if values.shape[1:] != expected.shape[1:] or values.dtype != expected.dtype:
                raise ValueError(
                    f"The {name}' key {key_name(path)} has shape {values.shape[1:]} and dtype "
                    f"{values.dtype}, but the buffer holds {expected.shape[1:]} "
                    f"{expected.dtype}. Cast it in the environment, e.g. to the "
                    "observation space's dtype."
                )

    def _link_episodes(
        self, episode_ids: Sequence[Any], write_ids: np.ndarray, ended: np.ndarray
    ) -> None:
        # One dict operation per episode run in the batch, not per transition: a run of
        # equal ids is one chunk of one episode, its transitions each other's successors.
        ids = list(episode_ids)
        starts = [0] + [i for i in range(1, len(ids)) if ids[i] != ids[i - 1]]
        for start, stop in zip(starts, [*starts[1:], len(ids)], strict=True):
            run = write_ids[start:stop]
            previous = self._episode_tail.pop(ids[start], None)
            # Unless the ring has since overwritten the episode's previous transition.
            if previous is not None and self._write_id[previous % self.capacity] == previous:
                self._successor[previous % self.capacity] = run[0]
            self._successor[run[:-1] % self.capacity] = run[1:]
            if not ended[stop - 1]:
                self._episode_tail[ids[start]] = int(run[-1])

    def add_episodes(self, episodes: Sequence[Any]) -> int:
        """Stores the transitions of RLlib episode chunks (``SingleAgentEpisode``).

        A chunk holds ``len(chunk)`` actions and rewards and one observation more; chunks of
        one episode arrive in order across calls and share the episode's ``id_``. Returns the
        number of transitions added.
        """
        columns: dict[str, list] = {name: [] for name in ("obs", "next", "a", "r", "d", "c")}
        ids: list[Any] = []
        for episode in episodes:
            steps = len(episode)
            if steps == 0:
                continue
            if not episode.is_numpy:  # Env runners hand out NumPy episodes; others may not.
                episode.to_numpy()
            observations = episode.get_observations()
            columns["obs"].append(tree.map_structure(lambda v: v[:-1], observations))
            columns["next"].append(tree.map_structure(lambda v: v[1:], observations))
            columns["a"].append(np.asarray(episode.get_actions()))
            columns["r"].append(np.asarray(episode.get_rewards()))
            terminated = np.zeros(steps, bool)
            truncated = np.zeros(steps, bool)
            terminated[-1] = episode.is_terminated
            truncated[-1] = episode.is_truncated
            columns["d"].append(terminated)
            columns["c"].append(truncated)
            ids += [episode.id_] * steps
        if not ids:
            return 0

        def stacked(chunks: list[Observation]) -> Observation:
            return tree.map_structure(lambda *parts: np.concatenate(parts), *chunks)

        self.add(
            stacked(columns["obs"]),
            np.concatenate(columns["a"]),
            np.concatenate(columns["r"]),
            stacked(columns["next"]),
            np.concatenate(columns["d"]),
            np.concatenate(columns["c"]),
            episode_ids=ids,
        )
        return len(ids)

    def _draw(self, batch_size: int) -> tuple[np.ndarray, np.ndarray]:
        """Slots drawn for a batch and their importance-sampling weights."""
        size = len(self)
        if not self.prioritized:
            return self.rng.integers(0, size, batch_size), np.ones(batch_size, np.float32)
        priorities = self._priorities[:size]
        cumulative = np.cumsum(priorities)
        total = cumulative[-1]
        draws = self.rng.random(batch_size) * total
        slots = np.minimum(np.searchsorted(cumulative, draws, side="right"), size - 1)
        probabilities = priorities[slots] / total
        weights = (size * probabilities) ** -self.beta
        largest = (size * priorities.min() / total) ** -self.beta
        return slots, (weights / largest).astype(np.float32)

    def sample(
        self, batch_size: int, *, n_step: int | tuple[int, int] = 1, gamma: float = 0.99
    ) -> dict[str, Any]:
        """Draws ``batch_size`` transitions with their n-step returns (the module's table).

        ``n_step`` is the steps summed into each return; a pair ``(low, high)`` draws one per
        row from ``low`` to ``high - 1``, as RLlib 2.61's episode buffers do. The columns are
        NumPy arrays, ``obs``/``new_obs`` in the observation's own structure and dtypes.

        Raises:
            ValueError: If the buffer is empty or ``batch_size``/``n_step`` is not positive.
        """
        if len(self) == 0:
            raise ValueError("The replay buffer is empty; add transitions before sampling.")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}.")
        low, high = (n_step, n_step + 1) if isinstance(n_step, int) else n_step
        if not 1 <= low < high:
            raise ValueError(f"n_step must be >= 1 (or a pair 1 <= low < high), got {n_step}.")
        slots, weights = self._draw(batch_size)
        self._last_sampled = slots
        steps_wanted = self.rng.integers(low, high, batch_size) if high - low > 1 else low

        last = slots.copy()
        returns = self._rewards[slots].astype(np.float64)
        taken = np.ones(batch_size, np.int64)
        going = np.ones(batch_size, bool)
        for k in range(1, high - 1):
            successor = self._successor[last]
            going &= (
                (k < steps_wanted)
                & ~self._terminated[last]
                & ~self._truncated[last]
                & (successor >= 0)
            )
            if not going.any():
                break
            last = np.where(going, successor % self.capacity, last)
            returns += np.where(going, gamma**k * self._rewards[last], 0.0)
            taken += going
        return {
            "obs": tree.map_structure(lambda stored: stored[slots], self._obs),
            "new_obs": tree.map_structure(lambda stored: stored[last], self._next_obs),
            "actions": self._actions[slots],
            "rewards": returns.astype(np.float32),
            "terminateds": self._terminated[last],
            "n_step": taken,
            "weights": weights,
        }

    def update_priorities(self, td_errors: np.ndarray) -> None:
        """Sets the priorities of the last sampled batch's transitions to their |TD errors|.

        Raises:
            ValueError: If the number of errors differs from the last batch's size.
        """
        if not self.prioritized:
            return
        td_errors = np.abs(np.asarray(td_errors, np.float64)).reshape(-1)
        if len(td_errors) != len(self._last_sampled):
            raise ValueError(
                f"Got {len(td_errors)} TD errors for a sampled batch of "
                f"{len(self._last_sampled)}; pass one per sampled row, in sampling order."
            )
        priorities = td_errors + PRIORITY_EPSILON
        # A slot drawn twice keeps its last error, as with a loop over the rows.
        self._priorities[self._last_sampled] = priorities**self.alpha
        self._max_priority = max(self._max_priority, float(priorities.max()))

    def get_state(self) -> dict[str, Any]:
        """Everything needed to continue exactly where this buffer is (for checkpoints)."""
        state = {
            "capacity": self.capacity,
            "prioritized": self.prioritized,
            "alpha": self.alpha,
            "beta": self.beta,
            "rng": self.rng.bit_generator.state,
        }
        for name in _SAVED_ATTRIBUTES:
            state[name] = getattr(self, f"_{name}")
        state["episode_tail"] = dict(self._episode_tail)
        return state

    def set_state(self, state: Mapping[str, Any]) -> None:
        """Restores :meth:`get_state`'s result, as copies.

        Raises:
            ValueError: If the state was saved by a buffer of another capacity.
        """
        if state["capacity"] != self.capacity:
            raise ValueError(
                f"The saved buffer holds {state['capacity']} transitions, this one "
                f"{self.capacity}; build it with capacity={state['capacity']}."
            )
        self.prioritized = state["prioritized"]
        self.alpha = state["alpha"]
        self.beta = state["beta"]
        self.rng.bit_generator.state = state["rng"]
        for name in _SAVED_ATTRIBUTES:
            setattr(self, f"_{name}", copy.deepcopy(state[name]))
