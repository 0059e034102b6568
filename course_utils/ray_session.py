"""A small, quiet Ray for a laptop, started and always stopped by one ``with`` statement.

Every notebook that trains (00, 04 to 08), the command line, the doctor, the benchmarks and
``scripts/make_pretrained.py`` open their Ray with :func:`ray_session`.
"""

from __future__ import annotations

import logging
import os
import warnings
from collections.abc import Iterator
from contextlib import contextmanager

import ray

DEFAULT_NUM_CPUS = 2
"""Cores Ray may schedule on: the course is sized for a two-core laptop."""

DEFAULT_OBJECT_STORE_BYTES = 200 * 1024**2
"""200 MiB of shared memory: plenty for CartPole batches, small enough for any laptop."""


NOTICES_RLLIB_ALWAYS_PRINTS = {
    "ray.rllib.algorithms.algorithm_config": "on the new API stack!",
    "ray._common.deprecation": "RLModule(config=[RLModuleConfig object])",
    "ray.tune.utils.util": "Install gputil",
}
"""Logger name -> a message RLlib 2.61 prints on every run whatever the user's code does
(the first is a welcome note, the second comes from RLlib's own ``RLModule.__init__``, the
third is about GPU monitoring on CPU-only machines). :func:`quiet_rllib_notices` drops exactly
these; every other warning still shows."""


class _DropMessage(logging.Filter):
    """Drops log records whose message contains one fixed text."""

    def __init__(self, text: str) -> None:
        super().__init__()
        self.text = text

    def filter(self, record: logging.LogRecord) -> bool:
        return self.text not in record.getMessage()


def quiet_rllib_notices() -> None:
    """Silences the notices in :data:`NOTICES_RLLIB_ALWAYS_PRINTS`; safe to call repeatedly.

    Also drops Gymnasium's warning that RLlib re-registers its internal env id when an
    algorithm is restored in a process that built one before.
    """
    for name, text in NOTICES_RLLIB_ALWAYS_PRINTS.items():
        logger = logging.getLogger(name)
        if not any(isinstance(f, _DropMessage) and f.text == text for f in logger.filters):
            logger.addFilter(_DropMessage(text))
    warnings.filterwarnings(
        "ignore",
        message=r".*Overriding environment rllib-single-agent-env-v0",
        category=UserWarning,
    )


@contextmanager
def ray_session(
    num_cpus: int = DEFAULT_NUM_CPUS,
    object_store_memory: int = DEFAULT_OBJECT_STORE_BYTES,
    address: str | None = None,
) -> Iterator[dict]:
    """Starts (or joins) Ray for the ``with`` block and shuts it down afterwards, even on error.

    It also silences the few notices RLlib prints on every run (:func:`quiet_rllib_notices`),
    so that notebook outputs show what matters, and yields ``ray.cluster_resources()``.

    Without an address, a new local Ray starts with ``num_cpus`` cores, no dashboard, a
    bounded object store and warnings-only logging; it is new even when a cluster started
    with ``ray start`` runs on the machine (a plain ``ray.init()`` would join that one). With
    ``address`` (or the ``RAY_ADDRESS`` environment variable), ``"host:port"`` of a head, it
    connects to that cluster instead, whose own sizes apply; leaving the block disconnects
    and leaves the cluster running. Notebook 06 trains on a cluster this way. ``"auto"`` is
    the cluster ``ray start`` last started on this machine, ``"local"`` a new local Ray;
    ``ray://`` addresses need the Ray Client (``ray[client]``), which the course does not
    install.

    Raises:
        ValueError: If ``num_cpus`` is below 1.
        RuntimeError: If Ray is already running in this process.

    Example:
        >>> with ray_session(num_cpus=1) as resources:  # doctest: +SKIP
        ...     print(resources["CPU"])
        1.0
    """
    if num_cpus < 1:
        raise ValueError(f"num_cpus must be at least 1, got {num_cpus}.")
    if ray.is_initialized():
        raise RuntimeError(
            "Ray is already running in this process. Call ray.shutdown() first, or run your "
            "code inside the session that is already open."
        )
    quiet_rllib_notices()
    address = address or os.environ.get("RAY_ADDRESS") or None
    if address == "local":  # Ray's own word for "start a new local instance".
        address = None
    if address:
        ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
    else:
        ray.init(
            # "local", not None: None would join a cluster that `ray start` left running.
            address="local",
            num_cpus=num_cpus,
            object_store_memory=object_store_memory,
            include_dashboard=False,
            logging_level=logging.WARNING,
            log_to_driver=False,
        )
    try:
        yield ray.cluster_resources()
    finally:
        ray.shutdown()
