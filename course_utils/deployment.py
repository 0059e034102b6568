"""The exported policy inside an application: its latency per call.

:func:`course_utils.evaluation.load_policy` gives a :class:`~course_utils.evaluation.TorchPolicy`
that runs on PyTorch alone and checks every observation before acting (a wrong one raises
:class:`~course_utils.evaluation.ObservationError`). What an application still wants to know
is what a call costs: :func:`measure_latency` times a policy per call, on a batch from
:func:`example_batch`.

Notebook 05 and ``scripts/act_without_ray.py`` use this module, for policies of flat ``Dict``
spaces (one array per key). It never imports Ray.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from course_utils.evaluation import ObservationBatch


@dataclasses.dataclass(frozen=True)
class Latency:
    """Time per call of a policy on batches of one size.

    Attributes:
        batch_size: Observations per call.
        median_us: Median microseconds per call.
        p90_us: 90th percentile of microseconds per call.
        calls: Timed calls.
    """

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
    """Times ``policy(observations)`` call by call (after ``warmup`` untimed calls).

    The median is reported, not the mean: on a shared machine a few calls are slowed by
    other work, and the median is what a typical call costs.

    Raises:
        ValueError: If ``calls`` is not positive or ``warmup`` is negative.
    """
    if calls < 1 or warmup < 0:
        raise ValueError(f"calls must be >= 1 and warmup >= 0, got {calls} and {warmup}.")
    for _ in range(warmup):
        policy(observations)
    times = np.empty(calls)
    for index in range(calls):
        start = time.perf_counter()
        policy(observations)
        times[index] = time.perf_counter() - start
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
