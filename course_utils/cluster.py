"""A real Ray cluster on this machine, started with ``ray start --head`` and stopped by its id.

Notebook 06 starts a head node cell by cell; :func:`local_cluster` is the same, finished and
tested (``tests/test_cluster.py`` trains through it on the command line)::

    with local_cluster() as cluster:
        subprocess.run([sys.executable, "-m", "course_utils", "train", "--out", "runs/c",
                        "--address", cluster.address])

Four things of Ray 2.61 shape it:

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
- **A head listens on every network interface.** With multi-node clusters on (Ray's default
  on Linux), the head's GCS and raylet bind to ``::`` (all interfaces, IPv4 too) even when
  ``--node-ip-address`` names one address; the token is what keeps other machines out. With
  them off (:data:`~course_utils.ray_session.LOOPBACK_VARIABLE` ``=0``) the head binds to
  127.0.0.1 only, but then a driver can connect only if it runs with them off too: Ray
  rewrites a loopback address such as ``127.0.0.1:6380`` to the machine's own address
  before it connects (``canonicalize_bootstrap_address`` in ``ray/_private/services.py``),
  where such a head does not listen. So the head here keeps Ray's default, for any driver;
  notebook 06 turns them off for its head and connects inside
  :func:`~course_utils.ray_session.loopback_only`.

A head must not outlive the program that started it: a driver ended by a signal (SIGTERM,
SIGKILL, a killed Jupyter kernel) runs no ``finally`` and no ``with`` exit. So next to the
head runs a small watchdog (:func:`watch_head`) that stops the head once its driver is gone.
"""

from __future__ import annotations

import contextlib
import dataclasses
import inspect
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
from typing import IO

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

WATCH_INTERVAL_S = 1.0
"""How often the watchdog looks whether the driver and the head still run: a dead driver is
noticed within about this long. Each look reads the process table, 2-3 ms of CPU on a
machine with about 100 processes (0.4 s of CPU in a minute at 0.5 s, startup included)."""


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


def _watchdog(
    driver_pid: int, head_pid: int, temp_dir: str, stop_timeout_s: float, interval_s: float
) -> None:
    """The watchdog's program (:func:`watch_head` runs its source with ``python -c``).

    Runs while the driver ``driver_pid`` is this process's parent and the head ``head_pid``
    or a process below it still runs; each look (every ``interval_s``) notes the processes
    below the head. Once the parent is another process (the driver ended, and the kernel
    gave this process to init or a subreaper), it stops the head as :func:`stop_head` does:
    SIGTERM, up to ``stop_timeout_s`` for Ray to stop what it started, then a kill of every
    noted process still running; then it removes the head's ``temp_dir``. It uses only the
    standard library and psutil, imported here: the source runs without this module.
    """
    import contextlib
    import os
    import shutil
    import signal
    import time

    import psutil

    def running(processes: set[psutil.Process]) -> set[psutil.Process]:
        left = set()
        for process in processes:
            with contextlib.suppress(psutil.NoSuchProcess):
                if process.is_running() and process.status() != psutil.STATUS_ZOMBIE:
                    left.add(process)
        return left

    try:
        head = psutil.Process(head_pid)
    except psutil.NoSuchProcess:
        return
    guarded = {head}
    while os.getppid() == driver_pid:
        with contextlib.suppress(psutil.NoSuchProcess):
            guarded |= set(head.children(recursive=True))
        guarded = running(guarded)
        if not guarded:  # stopped by the driver (stop_head), or ended by itself
            return
        time.sleep(interval_s)
    with contextlib.suppress(psutil.NoSuchProcess):
        head.send_signal(signal.SIGTERM)  # ray start --block: Ray stops what it started
    deadline = time.monotonic() + stop_timeout_s
    while running({head}) and time.monotonic() < deadline:
        time.sleep(interval_s)
    # A polling loop, not psutil.wait_procs: that waits until a pid is gone, and a zombie that
    # init has not reaped yet keeps its pid (running() counts it as ended).
    deadline = time.monotonic() + 10
    while running(guarded) and time.monotonic() < deadline:
        time.sleep(interval_s)
    for survivor in running(guarded):
        with contextlib.suppress(psutil.NoSuchProcess):
            survivor.kill()
    shutil.rmtree(temp_dir, ignore_errors=True)


_WATCHDOG_SOURCE = inspect.getsource(_watchdog)
"""Read when this module is imported: ``inspect.getsource`` reads the file anew, and a file
edited since (a ``git pull`` while a kernel runs) would give lines that no longer match."""


def watch_head(
    process: subprocess.Popen,
    temp_dir: str | Path,
    *,
    stop_timeout_s: float = STOP_TIMEOUT_S,
    output: int | IO | None = subprocess.DEVNULL,
) -> subprocess.Popen:
    """Starts a watchdog that stops the head ``process`` runs if this process ends first.

    This process (the driver) must have started ``process`` (``ray start --head --block``).
    The watchdog ends by itself once every process of the head has ended (e.g. after
    :func:`stop_head`); wait for it then. If instead the driver ends while the head runs,
    by an error, a signal or a kill, the watchdog stops the head (SIGTERM, then a kill of
    what is left after ``stop_timeout_s``) and removes ``temp_dir``. ``output`` takes the
    watchdog's own output (Python's errors, if any).

    Why a watchdog: Linux's parent-death signal (``prctl(PR_SET_PDEATHSIG)``, which Ray uses
    for the head's own processes) exists on Linux only, fires when the *thread* that started
    the child ends (not the process), needs a ``preexec_fn`` that Python calls unsafe with
    threads (a Jupyter kernel has several), and leaves the temp dir behind. A watchdog works
    on Linux and macOS alike: a child learns that its parent ended when ``os.getppid()``
    changes, whatever ended it. It runs in a session of its own (``start_new_session``), so
    that a Ctrl-C in the terminal, or the SIGKILL to the process group with which Jupyter
    ends a kernel it restarts, does not end it with the driver. It runs the source of
    :func:`_watchdog` with ``python -c``, not by importing this module, which would import
    Ray (about 13 MB of memory instead of 70).
    """
    call = "_watchdog(int(sys.argv[1]), int(sys.argv[2]), sys.argv[3], *map(float, sys.argv[4:]))"
    source = f"{_WATCHDOG_SOURCE}\nimport sys\n{call}\n"
    arguments = (os.getpid(), process.pid, temp_dir, stop_timeout_s, WATCH_INTERVAL_S)
    return subprocess.Popen(
        [sys.executable, "-c", source, *map(str, arguments)],
        stdin=subprocess.DEVNULL,
        stdout=output,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )


def end_watchdog(watchdog: subprocess.Popen, *, timeout_s: float = 10.0) -> list[str]:
    """Waits for a watchdog whose head has ended (it notices within
    :data:`WATCH_INTERVAL_S`) and kills it if it is still there after ``timeout_s``.

    Returns ``["<pid> watchdog"]`` if it had to be killed, ``["<pid> watchdog (exit status
    N)"]`` if it had failed (its errors are in its ``output``), else an empty list.
    """
    try:
        status = watchdog.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        watchdog.kill()
        watchdog.wait(timeout=timeout_s)
        return [f"{watchdog.pid} watchdog"]
    return [] if status == 0 else [f"{watchdog.pid} watchdog (exit status {status})"]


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
    """After the block: the processes that outlived SIGTERM and were killed (``stop_head``),
    and the watchdog if it failed or did not end by itself (``end_watchdog``); empty when Ray
    stopped all of them itself."""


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
    temp dir (removed afterwards). It is stopped even if the block raises, and
    every process it started is gone when the block exits (those that outlive SIGTERM are
    killed and listed in :attr:`LocalCluster.killed`). If this process is ended by a signal
    instead, the head's watchdog (:func:`watch_head`) stops it and removes its temp dir.
    ``env`` goes on top of this process's environment for ``ray start`` and the token
    command (e.g. another ``HOME``, whose ``.ray/auth_token`` is then created and used);
    ``log_path`` keeps the output of ``ray start`` and the watchdog (None: discarded).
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
        watchdogs: list[subprocess.Popen] = []

        def stop() -> None:
            cluster.killed.extend(stop_head(process))
            for watchdog in watchdogs:  # after the head: it ends once the head has ended
                cluster.killed.extend(end_watchdog(watchdog))

        stack.callback(stop)  # first, so that nothing that fails below leaves the head running
        watchdogs.append(watch_head(process, temp_dir, output=output))
        wait_for_head(process, temp_dir, timeout_s=start_timeout_s, log_path=log_path)
        yield cluster
