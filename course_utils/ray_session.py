"""A small, quiet Ray for a laptop, started and always stopped by one ``with`` statement.

Every notebook that trains (00, 04 to 08), the command line, the doctor, the benchmarks and
``scripts/make_pretrained.py`` open their Ray with :func:`ray_session`.
"""

from __future__ import annotations

import logging
import os
import shutil
import tempfile
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import ray

DEFAULT_NUM_CPUS = 2
"""Cores Ray may schedule on: the course is sized for a two-core laptop."""

DEFAULT_OBJECT_STORE_BYTES = 200 * 1024**2
"""200 MiB of shared memory: plenty for CartPole batches, small enough for any laptop."""

LOCAL_SYSTEM_CONFIG = {"prestart_worker_first_driver": False}
"""Ray's internal settings for a new local Ray (``ray.init(_system_config=...)``): no worker
process before one is needed. By default Ray starts a worker per core when the first driver
connects, and ``ray.init`` returns only once they have registered (ray-project/ray#40131). The
course's algorithms sample and learn in the driver unless they ask for remote env runners,
learners or Tune trials, which start their workers as they need them, so those workers
imported Ray for nothing (two processes of about 80 MB each on a 2-core machine). There, quiet,
``ray.init`` took 2.1-3.3 s without them and 3.5-4.2 s with them; when the machine ran at half
its speed the two were alike (``benchmarks/idle_workers_ab_2026-12-20.json``)."""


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


LOOPBACK_VARIABLE = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
"""Ray 2.61's switch for multi-node clusters (``ray._private.ray_constants``): on by default on
Linux, off on macOS and Windows. Off ("0"), Ray gives a new local node the address 127.0.0.1,
and every server of the node then listens on the loopback interface only."""


@contextmanager
def loopback_only() -> Iterator[None]:
    """Makes a local Ray started in the block listen on 127.0.0.1 only, not on every interface.

    Every process of a Ray node gets the node's IP address (``--node-ip-address``), and each
    server binds to that address's loopback interface if it is 127.0.0.1, to all interfaces
    otherwise: the GCS, the raylet and its object manager, every worker's and the driver's gRPC
    server, the dashboard agent, the runtime-env agent and the metrics exporter. On Linux Ray
    picks the address the machine reaches the network with (``services.get_node_ip_address``),
    even for ``ray.init(_node_ip_address="127.0.0.1")``, unless multi-node clusters are off
    (:data:`LOOPBACK_VARIABLE`). Ray reads that variable once, when it is imported, so the
    block sets both the variable (for the processes Ray starts) and the flag Ray read from it,
    and restores both afterwards. A Ray started this way cannot take other machines as nodes,
    which a local session never does.
    """
    from ray._private import ray_constants

    previous_flag = ray_constants.ENABLE_RAY_CLUSTER
    previous_value = os.environ.get(LOOPBACK_VARIABLE)
    ray_constants.ENABLE_RAY_CLUSTER = False
    os.environ[LOOPBACK_VARIABLE] = "0"
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = previous_flag
        if previous_value is None:
            os.environ.pop(LOOPBACK_VARIABLE, None)
        else:
            os.environ[LOOPBACK_VARIABLE] = previous_value


@contextmanager
def algorithm_logdirs_removed() -> Iterator[Path]:
    """Gives every Algorithm built in the block its log folder in a temporary folder, removed
    afterwards, instead of an empty ``~/ray_results/<timestamp>`` left behind for good.

    Ray 2.61's ``Trainable._setup_logdir`` (ray/tune/trainable/trainable.py), which every
    ``config.build_algo()`` and ``Algorithm.from_checkpoint`` outside Tune runs, creates
    ``~/ray_results`` world-writable (mode 0777) and an empty folder named by the time in it.
    RLlib's new API stack writes nothing there (Tune trials get a folder of their run
    instead). Ray takes the folder from the constant ``DEFAULT_STORAGE_PATH``, fixed when it is
    imported, with no setting to change it: the block points that constant at a temporary
    folder and restores it afterwards.

    Yields:
        The temporary folder; the log folders go into its ``ray_results``.
    """
    from ray.tune.trainable import trainable

    scratch = Path(tempfile.mkdtemp(prefix="course_algorithm_logs_"))
    previous = trainable.DEFAULT_STORAGE_PATH
    trainable.DEFAULT_STORAGE_PATH = str(scratch / "ray_results")
    try:
        yield scratch
    finally:
        trainable.DEFAULT_STORAGE_PATH = previous
        shutil.rmtree(scratch, ignore_errors=True)


@contextmanager
def ray_session(
    num_cpus: int = DEFAULT_NUM_CPUS,
    object_store_memory: int = DEFAULT_OBJECT_STORE_BYTES,
    address: str | None = None,
) -> Iterator[dict]:
    """Starts (or joins) Ray for the ``with`` block and shuts it down afterwards, even on error.

    It also silences the few notices RLlib prints on every run (:func:`quiet_rllib_notices`),
    so that notebook outputs show what matters, and yields ``ray.cluster_resources()``.

    Without an address, a new local Ray starts with ``num_cpus`` cores, no dashboard, a bounded
    object store, warnings-only logging and no idle workers (:data:`LOCAL_SYSTEM_CONFIG`); it is
    new even when a cluster started with ``ray start`` runs on the machine (a plain
    ``ray.init()`` would join that one). With ``address`` (or the ``RAY_ADDRESS`` environment
    variable), ``"host:port"`` of a head, it connects to that cluster instead, whose own sizes
    apply; leaving the block disconnects and leaves the cluster running. Notebook 06 trains on a
    cluster this way. ``"auto"`` is the cluster ``ray start`` last started on this machine,
    ``"local"`` a new local Ray; ``ray://`` addresses need the Ray Client (``ray[client]``),
    which the course does not install.

    A new local Ray listens on 127.0.0.1 only (:func:`loopback_only`), so that no other machine
    on the network can reach it. A driver that joins a cluster by address keeps Ray's default:
    its own server listens on every interface. The algorithms built in the block leave nothing in
    ``~/ray_results`` (:func:`algorithm_logdirs_removed`), and a new local Ray's session folder
    (``/tmp/ray/session_<time>``, its logs and sockets, about 200 kB) is removed after its
    shutdown (:func:`remove_session_folder`).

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
    with algorithm_logdirs_removed():
        if address:
            ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
        else:
            with loopback_only():
                ray.init(
                    # "local", not None: None would join a cluster that `ray start` left
                    # running, or fail if that cluster has died since.
                    address="local",
                    num_cpus=num_cpus,
                    object_store_memory=object_store_memory,
                    include_dashboard=False,
                    logging_level=logging.WARNING,
                    log_to_driver=False,
                    _system_config=LOCAL_SYSTEM_CONFIG,
                )
        # The session folder of the Ray started here (a cluster's is the cluster's to keep).
        session = None if address else Path(ray._private.worker._global_node.get_session_dir_path())
        try:
            yield ray.cluster_resources()
        finally:
            ray.shutdown()
            if session is not None:
                remove_session_folder(session)


def remove_session_folder(session: Path) -> None:
    """Removes a stopped local Ray's session folder, and Ray's ``session_latest`` link to it.

    Ray keeps every session's folder in its temp folder (``/tmp/ray``) for good: hundreds pile
    up over a course's runs and tests. Only this session's folder goes; Ray's
    ``ray_current_cluster`` and other sessions stay.
    """
    shutil.rmtree(session, ignore_errors=True)
    latest = session.parent / "session_latest"
    if latest.is_symlink() and Path(os.readlink(latest)).name == session.name:
        latest.unlink(missing_ok=True)
