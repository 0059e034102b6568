"""A real Ray cluster on this machine, started with ``ray start --head`` and stopped by its id.

Notebook 06 starts a head node cell by cell; :func:`local_cluster` is the same, finished and
tested (``tests/test_cluster.py`` trains through it on the command line)::

    with local_cluster() as cluster:
        subprocess.run([sys.executable, "-m", "course_utils", "train", "--out", "runs/c",
                        "--address", cluster.address])

Three things of Ray 2.61 shape it:

- **Token authentication is on by default.** ``ray start`` refuses to start without a token
  and points to ``ray get-auth-token --generate``, which writes ``~/.ray/auth_token`` if none
  exists. A driver finds the token the same way (the ``RAY_AUTH_TOKEN`` variable, else the
  file ``RAY_AUTH_TOKEN_PATH`` names, else ``~/.ray/auth_token``), so on this machine it
  connects without further ado.
- **``ray start`` remembers the address** in ``ray_current_cluster`` in its temp dir
  (``/tmp/ray`` by default), and a later plain ``ray.init()`` on the machine joins that
  cluster instead of starting its own. The head here gets a temp dir of its own, so no other
  Ray on the machine is redirected to it, and that file tells when the head is up.
- **``ray stop`` stops every Ray on the machine**: it finds the processes by name, the other
  notebooks' local Rays included. Here the head runs in the foreground (``--block``) as a
  child process; SIGTERM to that one process makes Ray stop exactly the processes it started.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from pathlib import Path

import psutil

from course_utils.ray_session import DEFAULT_NUM_CPUS, DEFAULT_OBJECT_STORE_BYTES

CLUSTER_NUM_CPUS = DEFAULT_NUM_CPUS
"""CPUs the head node offers: the course's 2-core laptop, as a local ``ray_session``."""

CLUSTER_OBJECT_STORE_BYTES = DEFAULT_OBJECT_STORE_BYTES // 2
"""100 MiB of object store, above Ray's 75 MiB minimum and half of ``ray_session``'s local
default, so a session on the cluster shows the cluster's size, not its own."""

ADDRESS_FILE = "ray_current_cluster"
"""The file in the head's temp dir where ``ray start`` writes the address of the cluster it
started (``ray._private.utils.write_ray_address``)."""

START_TIMEOUT_S = 180.0
"""Seconds to wait for the head to come up: a few on a quiet laptop, many more when the
machine is busy."""

SHORT_TEMP_ROOT = "/tmp"
"""Where head temp dirs are made: Ray's own default root on Linux and macOS. Ray's Unix
sockets live a few folders below a temp dir, a socket path may hold only about 100
characters, and macOS's per-user temp folder (``$TMPDIR``) is too long for that."""

STOP_TIMEOUT_S = 60.0
"""Seconds to wait for the head to stop after SIGTERM (it drains the node for up to 30 s
while work is still running on it) before its processes are killed."""


def ray_executable() -> Path:
    """The ``ray`` command of the running Python's environment (``.venv/bin/ray``).

    The bare name ``ray`` runs whichever Ray comes first on ``PATH``, which may be another
    installation (another version) than the one this Python imports.
    """
    return Path(sys.executable).parent / "ray"


def free_port() -> int:
    """A TCP port that nothing listens on right now, for the head's ``--port``."""
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def _environment(env: Mapping[str, str] | None) -> dict[str, str] | None:
    """This process's environment with ``env`` on top; None (inherit) if there is nothing."""
    return None if env is None else {**os.environ, **env}


def ensure_auth_token(env: Mapping[str, str] | None = None) -> None:
    """Runs ``ray get-auth-token --generate``: creates ``~/.ray/auth_token`` if none exists.

    The token the command prints is captured and never shown. ``env`` (e.g. another
    ``HOME``) goes on top of this process's environment. Raises RuntimeError, with the
    command's error output, if it fails.
    """
    completed = subprocess.run(
        [str(ray_executable()), "get-auth-token", "--generate"],
        capture_output=True,
        text=True,
        env=_environment(env),
        check=False,
    )
    if completed.returncode != 0:
        raise RuntimeError(f"ray get-auth-token --generate failed:\n{completed.stderr[-2000:]}")


def head_command(
    *,
    port: int,
    temp_dir: str | Path,
    num_cpus: int = CLUSTER_NUM_CPUS,
    object_store_memory: int = CLUSTER_OBJECT_STORE_BYTES,
) -> list[str]:
    """The ``ray start --head`` command line of a small head node in the foreground.

    Example:
        >>> head_command(port=6380, temp_dir="/tmp/ray_head")[1:]  # doctest: +NORMALIZE_WHITESPACE
        ['start', '--head', '--port=6380', '--num-cpus=2', '--object-store-memory=104857600',
         '--include-dashboard=false', '--disable-usage-stats', '--temp-dir=/tmp/ray_head',
         '--block']
    """
    return [
        str(ray_executable()),
        "start",
        "--head",
        f"--port={port}",
        f"--num-cpus={num_cpus}",
        f"--object-store-memory={object_store_memory}",
        "--include-dashboard=false",
        "--disable-usage-stats",
        f"--temp-dir={temp_dir}",
        "--block",
    ]


def wait_for_head(
    process: subprocess.Popen,
    temp_dir: str | Path,
    *,
    timeout_s: float = START_TIMEOUT_S,
    log_path: str | Path | None = None,
) -> str:
    """Waits until the head that ``process`` runs is up; returns the address Ray wrote.

    Ray writes :data:`ADDRESS_FILE` into the head's ``temp_dir`` once it is up. Raises
    RuntimeError if the process ends first (e.g. no auth token) or the head is not up within
    ``timeout_s``; the message says which, with the end of the log at ``log_path``.
    """
    address_file = Path(temp_dir) / ADDRESS_FILE
    deadline = time.monotonic() + timeout_s
    while not address_file.is_file() or not address_file.read_text().strip():
        problem = None
        if process.poll() is not None:
            problem = f"ray start ended with status {process.returncode} before the head was up"
        elif time.monotonic() > deadline:
            problem = f"the head was not up after {timeout_s:.0f} s"
        if problem is not None:
            log = Path(log_path).read_text(errors="replace")[-2000:] if log_path else ""
            raise RuntimeError(f"{problem}. Output of ray start:\n{log or '(not kept)'}")
        time.sleep(0.2)
    return address_file.read_text().strip()


def ray_processes_of(process: subprocess.Popen) -> list[psutil.Process]:
    """``process`` and every process below it (the head's GCS, raylet, workers, ...)."""
    try:
        parent = psutil.Process(process.pid)
        return [parent, *parent.children(recursive=True)]
    except psutil.NoSuchProcess:
        return []


def alive(processes: list[psutil.Process]) -> list[psutil.Process]:
    """The processes that still run (a zombie, dead but not yet reaped, does not)."""
    running = []
    for candidate in processes:
        with contextlib.suppress(psutil.NoSuchProcess):
            if candidate.is_running() and candidate.status() != psutil.STATUS_ZOMBIE:
                running.append(candidate)
    return running


def stop_head(process: subprocess.Popen, *, timeout_s: float = STOP_TIMEOUT_S) -> list[str]:
    """Stops the head ``process`` runs, and only it: SIGTERM, then a kill of what is left.

    A ``ray start --block`` process answers SIGTERM by stopping every process it started
    (Ray's ``Node`` SIGTERM handler) and exiting. Whatever still runs after ``timeout_s``
    (or 10 s after that process is gone) is killed by its process id. Returns ``"pid name"``
    of each process that had to be killed; empty when SIGTERM was enough.
    """
    processes = ray_processes_of(process)
    if process.poll() is None:
        process.send_signal(signal.SIGTERM)
        with contextlib.suppress(subprocess.TimeoutExpired):
            process.wait(timeout=timeout_s)
    _, left = psutil.wait_procs(alive(processes), timeout=10)
    killed = []
    for survivor in left:
        with contextlib.suppress(psutil.NoSuchProcess):
            killed.append(f"{survivor.pid} {survivor.name()}")
            survivor.kill()
    psutil.wait_procs(left, timeout=10)
    if process.poll() is None:
        process.wait(timeout=10)
    return killed


@dataclasses.dataclass(frozen=True)
class LocalCluster:
    """A running head node started by :func:`local_cluster`."""

    address: str
    """What a driver passes to connect, e.g. ``"127.0.0.1:6380"`` (``ray_session(address=)``,
    ``RAY_ADDRESS``, ``train --address``)."""
    port: int
    """The head's port (Ray's GCS)."""
    process: subprocess.Popen
    """The ``ray start --block`` process; its id is how the cluster is stopped."""
    temp_dir: Path
    """The head's temp dir: session folders and logs, and :data:`ADDRESS_FILE`."""
    killed: list[str] = dataclasses.field(default_factory=list)
    """After the block: the processes that outlived SIGTERM and were killed (``stop_head``);
    empty when Ray stopped all of them itself."""


@contextlib.contextmanager
def local_cluster(
    *,
    num_cpus: int = CLUSTER_NUM_CPUS,
    object_store_memory: int = CLUSTER_OBJECT_STORE_BYTES,
    env: Mapping[str, str] | None = None,
    log_path: str | Path | None = None,
    start_timeout_s: float = START_TIMEOUT_S,
) -> Iterator[LocalCluster]:
    """Starts a one-node Ray cluster with ``ray start --head`` and stops it after the block.

    The auth token is created first if there is none; the head gets a free port and its own
    temp dir (removed afterwards); it is stopped even if the block raises, and every process
    it started is gone when the block exits (those that outlive SIGTERM are killed and listed
    in :attr:`LocalCluster.killed`). ``env`` goes on top of this process's environment for
    ``ray start`` and the token command (e.g. another ``HOME``, whose ``.ray/auth_token`` is
    then created and used); ``log_path`` keeps the output of ``ray start`` (None: discarded).
    Raises RuntimeError if the head does not come up (see :func:`wait_for_head`).
    """
    ensure_auth_token(env)
    port = free_port()
    temp_dir = Path(tempfile.mkdtemp(prefix="ray_head_", dir=SHORT_TEMP_ROOT))
    command = head_command(
        port=port, temp_dir=temp_dir, num_cpus=num_cpus, object_store_memory=object_store_memory
    )
    with contextlib.ExitStack() as stack:
        stack.callback(shutil.rmtree, temp_dir, ignore_errors=True)
        output = (
            stack.enter_context(Path(log_path).open("ab"))
            if log_path is not None
            else subprocess.DEVNULL
        )
        process = subprocess.Popen(
            command,
            stdout=output,
            stderr=subprocess.STDOUT,
            env=_environment(env),
        )
        cluster = LocalCluster(
            address=f"127.0.0.1:{port}", port=port, process=process, temp_dir=temp_dir
        )
        stack.callback(lambda: cluster.killed.extend(stop_head(process)))
        wait_for_head(process, temp_dir, timeout_s=start_timeout_s, log_path=log_path)
        yield cluster
