"""The Ray session helper: a small local Ray, or a cluster's, always shut down after the block.

Each Ray start costs seconds, so the tests start as few as they can: four local sessions, one
external cluster that three tests share, and one session in a child process with a HOME of its
own. The external cluster starts where a killed ``ray start`` left its address file behind, as
on a learner's machine after a crash (``stale_ray_tmpdir`` in conftest.py).
"""

from __future__ import annotations

import contextlib
import ipaddress
import logging
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import psutil
import pytest
import ray

from course_utils.ray_session import DEFAULT_OBJECT_STORE_BYTES, ray_session

RAY_CORE_PROCESSES = {"raylet", "gcs_server"}
IDLE_WORKER = "ray::IDLE"  # a worker process's name until it runs a task or an actor
SHUTDOWN_GRACE_S = 10.0
CLUSTER_START_TIMEOUT_S = 90.0
SMALL_OBJECT_STORE_BYTES = 100 * 1024**2  # above Ray's 75 MiB minimum, below the default
EXTERNAL_OBJECT_STORE_BYTES = 96 * 1024**2


class LessonError(Exception):
    """An error raised by a learner's code inside the ``with`` block."""


@dataclass
class InitCalls:
    """What the helper passed to ``ray.init`` and what it got back, one entry per call."""

    kwargs: list[dict[str, Any]]
    contexts: list[Any]


@pytest.fixture(autouse=True)
def _clean_ray(monkeypatch: pytest.MonkeyPatch) -> Iterator[None]:
    """Runs each test with no RAY_ADDRESS and no Ray; stops a Ray that a failed test left."""
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert not ray.is_initialized(), "Ray was running before the test"
    yield
    if ray.is_initialized():
        ray.shutdown()
        pytest.fail("Ray was still running after the test")


@pytest.fixture
def init_calls(monkeypatch: pytest.MonkeyPatch) -> InitCalls:
    """Records the arguments of every real ``ray.init`` the helper makes."""
    calls = InitCalls(kwargs=[], contexts=[])
    real_init = ray.init

    def recording_init(*args: Any, **kwargs: Any) -> Any:
        assert not args, "the helper passes ray.init's arguments by keyword"
        calls.kwargs.append(kwargs)
        context = real_init(**kwargs)
        calls.contexts.append(context)
        return context

    monkeypatch.setattr(ray, "init", recording_init)
    return calls


def _descendants(pid: int | None = None) -> set[psutil.Process]:
    """Returns the processes below ``pid`` (default: this process), at any depth."""
    return set(psutil.Process(pid).children(recursive=True))


def _is_alive(process: psutil.Process) -> bool:
    """Tells whether ``process`` still runs; a zombie (dead, not yet reaped) does not."""
    try:
        return process.is_running() and process.status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _survivors(processes: set[psutil.Process], timeout: float = SHUTDOWN_GRACE_S) -> list[str]:
    """Waits up to ``timeout`` seconds for ``processes`` to end.

    Returns:
        ``"pid name"`` of each process still alive at the end, or an empty list.
    """
    deadline = time.monotonic() + timeout
    while True:
        alive = [p for p in processes if _is_alive(p)]
        if not alive or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    return [f"{p.pid} {name}" for p in alive if (name := _name(p))]


def _name(process: psutil.Process) -> str:
    """Returns the process's name, or "" if it has already ended."""
    try:
        return process.name()
    except psutil.NoSuchProcess:
        return ""


def _kill(processes: set[psutil.Process]) -> None:
    """Kills ``processes`` (all started by this test run), ignoring those already gone."""
    for process in processes:
        if _is_alive(process):
            with contextlib.suppress(psutil.NoSuchProcess):
                process.kill()


def _assert_ray_stopped(started: set[psutil.Process], names: set[str], *, after: str) -> None:
    """Ray is shut down, its core processes had started, and none of them is left running."""
    assert not ray.is_initialized()
    assert names >= RAY_CORE_PROCESSES, f"expected raylet and gcs_server among {names}"
    try:
        survivors = _survivors(started)
        assert not survivors, f"Ray processes left after {after}: {survivors}"
    finally:
        _kill(started)


def test_local_session_has_asked_size_and_stops_cleanly(init_calls: InitCalls) -> None:
    """num_cpus=1 gives a 1-CPU Ray with no dashboard, a bounded store and no worker started
    before a task needs one; all of it stops."""
    before = _descendants()
    with ray_session(num_cpus=1) as resources:
        started = _descendants() - before
        names = {_name(p) for p in started}
        assert ray.is_initialized()
        assert IDLE_WORKER not in names, f"workers started before any task: {sorted(names)}"
        assert resources["CPU"] == 1.0
        assert ray.cluster_resources()["CPU"] == 1.0
        assert resources["object_store_memory"] == DEFAULT_OBJECT_STORE_BYTES
        assert ray.get(ray.remote(lambda: 6 * 7).remote()) == 42, "the session runs tasks"
        started = _descendants() - before  # the task's worker too: it must stop with the rest
    _assert_ray_stopped(started, names, after="the block")
    [kwargs] = init_calls.kwargs
    assert kwargs["num_cpus"] == 1
    assert kwargs["include_dashboard"] is False
    assert kwargs["object_store_memory"] == DEFAULT_OBJECT_STORE_BYTES
    assert kwargs["logging_level"] == logging.WARNING
    assert kwargs["address"] == "local", "a new Ray, never one that `ray start` left running"
    assert not init_calls.contexts[0].dashboard_url, "no dashboard should be served"


def test_exception_in_block_propagates_and_ray_stops(init_calls: InitCalls) -> None:
    """An error in the block reaches the caller and Ray still stops; a nested session is refused."""
    before = _descendants()
    started: set[psutil.Process] = set()
    with (
        pytest.raises(LessonError, match="learner's bug"),
        ray_session(num_cpus=1, object_store_memory=SMALL_OBJECT_STORE_BYTES) as resources,
    ):
        started = _descendants() - before
        names = {_name(p) for p in started}
        assert resources["object_store_memory"] == SMALL_OBJECT_STORE_BYTES
        with (
            pytest.raises(RuntimeError, match=r"already running.*ray\.shutdown\(\)"),
            ray_session(num_cpus=1),
        ):
            pytest.fail("a second session opened while Ray was running")
        assert ray.is_initialized(), "the refused second session must leave the first running"
        raise LessonError("learner's bug")
    _assert_ray_stopped(started, names, after="the error")
    assert len(init_calls.kwargs) == 1, "the refused session must not call ray.init"


@pytest.mark.parametrize("num_cpus", [0, -1])
def test_num_cpus_below_one_raises_value_error(num_cpus: int, init_calls: InitCalls) -> None:
    """num_cpus below 1 raises ValueError naming the value, before Ray starts."""
    with (
        pytest.raises(ValueError, match=rf"num_cpus must be at least 1, got {num_cpus}"),
        ray_session(num_cpus=num_cpus),
    ):
        pytest.fail("the block ran")
    assert not init_calls.kwargs
    assert not ray.is_initialized()


def _is_loopback(ip: str) -> bool:
    """127.0.0.1, ::1, or 127.0.0.1 as an IPv6 socket shows it (``::ffff:127.0.0.1``)."""
    address = ipaddress.ip_address(ip)
    mapped = getattr(address, "ipv4_mapped", None)
    return address.is_loopback or (mapped is not None and mapped.is_loopback)


def _listening(processes: set[psutil.Process]) -> set[tuple[str, str, int]]:
    """``(process name, ip, port)`` of each TCP socket one of ``processes`` listens on."""
    sockets = set()
    for process in processes:
        with contextlib.suppress(psutil.NoSuchProcess, psutil.AccessDenied):
            name = process.name()
            for connection in process.net_connections(kind="inet"):
                if connection.status == psutil.CONN_LISTEN:
                    sockets.add((name, connection.laddr.ip, connection.laddr.port))
    return sockets


def test_local_session_listens_on_loopback_only() -> None:
    """Every TCP socket of a local session (GCS, raylet and object manager, the agents, the
    workers, this driver's own gRPC server) listens on 127.0.0.1: no other machine on the
    network can reach it. Ray 2.61 listens on all interfaces by default."""
    driver = psutil.Process()
    before, driver_before = _descendants(), _listening({driver})
    with ray_session(num_cpus=1):
        worker_pid = ray.get(ray.remote(lambda: os.getpid()).remote())
        assert worker_pid != driver.pid, "a worker should have run the task"
        started = _descendants() - before
        sockets = _listening(started) | (_listening({driver}) - driver_before)
        node_ip = ray.get_runtime_context().gcs_address.rsplit(":", 1)[0]
    names = {name for name, _, _ in sockets}
    assert names >= RAY_CORE_PROCESSES, f"expected raylet and gcs_server among {names}"
    assert any(name.startswith("ray::") for name in names), f"no worker listens: {names}"
    exposed = sorted(f"{name} {ip}:{port}" for name, ip, port in sockets if not _is_loopback(ip))
    assert not exposed, f"listening beyond loopback: {exposed}"
    assert _is_loopback(node_ip), f"the GCS address should be a loopback one, got {node_ip}"


def test_loopback_only_restores_rays_cluster_switch(monkeypatch: pytest.MonkeyPatch) -> None:
    """The switch that makes Ray use 127.0.0.1 is set only inside the block, then restored."""
    from ray._private import ray_constants

    from course_utils.ray_session import LOOPBACK_VARIABLE, loopback_only

    monkeypatch.setenv(LOOPBACK_VARIABLE, "1")
    before = ray_constants.ENABLE_RAY_CLUSTER
    with loopback_only():
        assert ray_constants.ENABLE_RAY_CLUSTER is False
        assert os.environ[LOOPBACK_VARIABLE] == "0"
    assert ray_constants.ENABLE_RAY_CLUSTER is before
    assert os.environ[LOOPBACK_VARIABLE] == "1"
    monkeypatch.delenv(LOOPBACK_VARIABLE)
    with loopback_only():
        pass
    assert LOOPBACK_VARIABLE not in os.environ


_BUILD_SCRIPT = textwrap.dedent(
    """
    from pathlib import Path
    from course_utils.ray_session import ray_session
    from course_utils.training import build_algo, default_settings

    with ray_session(num_cpus=1):
        algo = build_algo(default_settings())
        logdir = Path(algo.logdir)
        print(logdir, logdir.is_dir())
        algo.stop()
    print(logdir.exists())
    """
)


def test_building_an_algorithm_leaves_nothing_in_ray_results(tmp_path: Path) -> None:
    """An algorithm built and stopped in a session leaves no ``~/ray_results`` folder (Ray 2.61
    makes ``~/ray_results/<timestamp>/`` for every algorithm it builds, and leaves it)."""
    home = tmp_path / "home"
    home.mkdir()
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    built = subprocess.run(
        [sys.executable, "-c", _BUILD_SCRIPT],
        capture_output=True,
        text=True,
        env={**env, "HOME": str(home), "COURSE_FAST": "1"},
        timeout=300,
    )
    assert built.returncode == 0, built.stderr[-3000:]
    during, after = built.stdout.strip().splitlines()[-2:]
    logdir, existed = during.rsplit(" ", 1)
    assert existed == "True", f"the algorithm had no log folder: {built.stdout}"
    assert not Path(logdir).is_relative_to(home), f"{logdir} is below HOME"
    assert after == "False", f"{logdir} was left behind"
    assert not (home / "ray_results").exists(), sorted(home.rglob("*"))


@dataclass
class ExternalCluster:
    """A Ray cluster that another process started, as a learner's cluster would be."""

    address: str
    owner: subprocess.Popen[bytes]
    processes: set[psutil.Process]


_CLUSTER_SCRIPT = textwrap.dedent(
    f"""
    import logging, os, sys
    import ray

    context = ray.init(
        address="local",  # a new Ray, whatever ray_current_cluster says
        num_cpus=1,
        object_store_memory={EXTERNAL_OBJECT_STORE_BYTES},
        include_dashboard=False,
        logging_level=logging.WARNING,
    )
    with open(sys.argv[1] + ".part", "w") as file:
        file.write(context.address_info["gcs_address"])
    os.replace(sys.argv[1] + ".part", sys.argv[1])
    sys.stdin.read()  # until the test closes our stdin
    ray.shutdown()
    """
)


@pytest.fixture(scope="module")
def external_cluster(
    tmp_path_factory: pytest.TempPathFactory, stale_ray_tmpdir: Path
) -> Iterator[ExternalCluster]:
    """A 1-CPU Ray started by a child Python process; stopped by closing its stdin.

    The child's Ray temp folder holds the address file of a dead cluster, as a killed
    ``ray start`` head leaves it.
    """
    folder = tmp_path_factory.mktemp("external_ray")
    address_file, log_path = folder / "address", folder / "cluster.log"
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    env["RAY_TMPDIR"] = str(stale_ray_tmpdir)
    with log_path.open("wb") as log:
        owner = subprocess.Popen(
            [sys.executable, "-c", _CLUSTER_SCRIPT, str(address_file)],
            stdin=subprocess.PIPE,
            stdout=log,
            stderr=log,
            env=env,
        )
    processes: set[psutil.Process] = set()
    try:
        deadline = time.monotonic() + CLUSTER_START_TIMEOUT_S
        while not address_file.exists():
            if owner.poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"the external Ray did not start:\n{_read(log_path)}")
            time.sleep(0.2)
        processes = _descendants(owner.pid)
        yield ExternalCluster(address_file.read_text(), owner, processes)
    finally:
        assert owner.stdin is not None
        owner.stdin.close()
        try:
            owner.wait(timeout=30)
        except subprocess.TimeoutExpired:
            owner.kill()
            owner.wait(timeout=30)
        if _survivors(processes):
            _kill(processes)


def _read(path: Path) -> str:
    """Returns a log file's text, or a note that it is missing."""
    return path.read_text(errors="replace") if path.exists() else f"({path} missing)"


def _assert_cluster_alive(cluster: ExternalCluster) -> None:
    """Asserts that the external cluster's owner and its raylet still run."""
    assert cluster.owner.poll() is None, "leaving the session stopped the cluster's owner"
    raylets = [p for p in cluster.processes if _name(p) == "raylet"]
    assert raylets and all(map(_is_alive, raylets)), "leaving the session stopped the raylet"


def test_a_dead_clusters_address_file_breaks_a_plain_ray_init(
    monkeypatch: pytest.MonkeyPatch, stale_ray_tmpdir: Path
) -> None:
    """The planted temp folder is a machine where a ``ray start`` head was killed: a plain
    ``ray.init(num_cpus=...)`` there refuses to start, as the tests' and checkers' own Rays
    did before they passed ``address="local"``."""
    monkeypatch.setenv("RAY_TMPDIR", str(stale_ray_tmpdir))
    with pytest.raises(ValueError, match="When connecting to an existing cluster, num_cpus"):
        ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False)
    assert not ray.is_initialized()


def test_ray_address_env_joins_that_cluster(
    monkeypatch: pytest.MonkeyPatch, external_cluster: ExternalCluster, init_calls: InitCalls
) -> None:
    """With RAY_ADDRESS set, the session joins that cluster (its sizes apply) and leaves it up."""
    monkeypatch.setenv("RAY_ADDRESS", external_cluster.address)
    with ray_session(num_cpus=2) as resources:
        assert ray.get_runtime_context().gcs_address == external_cluster.address
        assert resources["CPU"] == 1.0, "the cluster's CPUs, not num_cpus=2"
        assert resources["object_store_memory"] == EXTERNAL_OBJECT_STORE_BYTES
    assert not ray.is_initialized()
    _assert_cluster_alive(external_cluster)
    [kwargs] = init_calls.kwargs
    assert kwargs["address"] == external_cluster.address
    assert "num_cpus" not in kwargs and "object_store_memory" not in kwargs


def test_address_argument_wins_over_ray_address(
    monkeypatch: pytest.MonkeyPatch, external_cluster: ExternalCluster
) -> None:
    """An explicit address argument is used even when RAY_ADDRESS names another cluster."""
    monkeypatch.setenv("RAY_ADDRESS", "127.0.0.1:1")  # nothing listens there
    with ray_session(address=external_cluster.address) as resources:
        assert ray.get_runtime_context().gcs_address == external_cluster.address
        assert resources["CPU"] == 1.0
    assert not ray.is_initialized()
    _assert_cluster_alive(external_cluster)


def test_session_starts_its_own_ray_when_ray_start_left_a_cluster(
    monkeypatch: pytest.MonkeyPatch, external_cluster: ExternalCluster
) -> None:
    """``ray start`` writes its cluster's address into ``ray_current_cluster`` in Ray's temp
    dir, where a plain ``ray.init()`` finds and joins it. With that file naming a running
    cluster, a session without an address still starts a Ray of its own, of its own size."""
    # A temp dir of this test's own (short: Ray's socket paths live below it), so no other
    # Ray on the machine sees the file.
    system_temp = Path(tempfile.mkdtemp(prefix="rs_"))
    try:
        (system_temp / "ray").mkdir()
        (system_temp / "ray" / "ray_current_cluster").write_text(external_cluster.address)
        monkeypatch.setenv("RAY_TMPDIR", str(system_temp))
        with ray_session(num_cpus=2) as resources:
            assert ray.get_runtime_context().gcs_address != external_cluster.address
            assert resources["CPU"] == 2.0, "its own 2 CPUs, not the cluster's 1"
        assert not ray.is_initialized()
        _assert_cluster_alive(external_cluster)
    finally:
        shutil.rmtree(system_temp, ignore_errors=True)


def test_rllib_notices_are_dropped_but_other_warnings_stay(caplog):
    """quiet_rllib_notices drops exactly RLlib's fixed notices; a different warning from the
    same logger still reaches the log."""
    import logging

    from course_utils.ray_session import NOTICES_RLLIB_ALWAYS_PRINTS, quiet_rllib_notices

    quiet_rllib_notices()
    quiet_rllib_notices()  # idempotent: one filter per logger
    with caplog.at_level(logging.WARNING):
        for name, text in NOTICES_RLLIB_ALWAYS_PRINTS.items():
            logger = logging.getLogger(name)
            assert len(logger.filters) == 1
            logger.warning(f"prefix {text} suffix")
            logger.warning("a real problem")
    messages = [record.getMessage() for record in caplog.records]
    assert messages == ["a real problem"] * len(NOTICES_RLLIB_ALWAYS_PRINTS)


def test_a_local_session_removes_its_session_folder():
    """The session folder of the Ray a session started is gone after the block (Ray would keep
    it for good), and Ray's session_latest link does not point at it."""
    with ray_session(num_cpus=1):
        session = Path(ray._private.worker._global_node.get_session_dir_path())
        assert session.is_dir()
    assert not session.exists()
    latest = session.parent / "session_latest"
    assert not (latest.is_symlink() and Path(os.readlink(latest)).name == session.name)
