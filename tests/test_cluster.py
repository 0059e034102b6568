"""A real Ray cluster on this machine (``ray start --head``), as notebook 06 starts one:
training reaches it through ``RAY_ADDRESS``, and stopping it leaves no process behind.

The cluster's ``HOME`` is a temporary folder, so its auth token is made there and this test
touches neither the real ``~/.ray`` nor any other Ray on the machine (``ray stop`` would stop
them all; the head is stopped by its process id instead). A driver killed while its cluster
runs leaves nothing of the cluster behind: its head's watchdog stops it.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import psutil
import pytest

from course_utils.cluster import (
    ADDRESS_FILE,
    CLUSTER_OBJECT_STORE_BYTES,
    STOP_TIMEOUT_S,
    alive,
    free_port,
    head_command,
    local_cluster,
    ray_processes_of,
    stop_head,
    wait_for_head,
)

SESSION_SCRIPT = """
from course_utils.ray_session import ray_session
with ray_session(num_cpus=1) as resources:
    print(int(resources["CPU"]), int(resources["object_store_memory"]))
"""
"""A driver that reports the resources of the Ray that ray_session joins or starts."""

IDLE_DRIVER_SCRIPT = """
import sys, time
from course_utils.cluster import local_cluster
with local_cluster(env={"HOME": sys.argv[1]}, log_path=sys.argv[2]) as cluster:
    print(cluster.process.pid, cluster.port, cluster.temp_dir, flush=True)
    time.sleep(600)
"""
"""A driver that starts a local cluster, prints its head's pid, port and temp dir, and waits
inside the block to be killed."""

KILLED_DRIVER_TIMEOUT_S = STOP_TIMEOUT_S + 30
"""Seconds after a driver's death within which its head must be gone: the watchdog's
SIGTERM and wait (``STOP_TIMEOUT_S``), plus time for the kills of what is left."""


def read_if_exists(path: Path) -> str:
    """The text of ``path``, or "" if there is no such file."""
    return path.read_text() if path.is_file() else ""


def listening_addresses(port: int) -> set[str]:
    """The local addresses on which a TCP socket listens on ``port``; empty if none does."""
    return {
        connection.laddr.ip
        for connection in psutil.net_connections(kind="tcp")
        if connection.status == psutil.CONN_LISTEN and connection.laddr.port == port
    }


def command_line(process: psutil.Process) -> str:
    """The command line of ``process``; "" once it has ended (a zombie has none)."""
    try:
        return " ".join(process.cmdline())
    except psutil.NoSuchProcess:  # ZombieProcess included
        return ""


def driver_env(home: Path, address: str) -> dict[str, str]:
    """This process's environment for a driver of the cluster at ``address``, in fast mode."""
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    return {**env, "HOME": str(home), "RAY_ADDRESS": address, "COURSE_FAST": "1"}


def test_training_on_a_local_cluster_by_address_leaves_no_process(tmp_path):
    """The head comes up with a token made in its HOME; a driver with RAY_ADDRESS joins it
    (the cluster's sizes, not ray_session's); ``train`` trains on it with a remote env
    runner; after the block every process of the cluster has ended and its temp dir is
    gone; Ray's machine-wide address file names no cluster of this test."""
    home = tmp_path / "home"
    home.mkdir()
    shared_address_file = Path("/tmp/ray") / ADDRESS_FILE
    with local_cluster(env={"HOME": str(home)}, log_path=tmp_path / "ray_start.log") as cluster:
        assert (home / ".ray" / "auth_token").is_file()
        own_address = (cluster.temp_dir / ADDRESS_FILE).read_text()
        assert own_address.strip().endswith(f":{cluster.port}"), own_address
        assert listening_addresses(cluster.port), f"nothing listens on {cluster.port}"
        env = driver_env(home, cluster.address)
        joined = subprocess.run(
            [sys.executable, "-c", SESSION_SCRIPT], capture_output=True, text=True, env=env
        )
        assert joined.returncode == 0, joined.stderr[-3000:]
        assert joined.stdout.split() == ["2", str(CLUSTER_OBJECT_STORE_BYTES)]

        run = tmp_path / "run"
        train = ["train", "--out", str(run), "--quiet", "--num-env-runners", "1"]
        trained = subprocess.run(
            [sys.executable, "-m", "course_utils", *train],
            capture_output=True,
            text=True,
            env=env,
            timeout=600,
        )
        assert trained.returncode == 0, trained.stderr[-3000:]
        assert pd.read_csv(run / "history.csv")["env_steps"].iloc[-1] > 0
        evaluated = re.search(r"Greedy evaluation over \d+ episodes: mean return", trained.stdout)
        assert evaluated, trained.stdout[-2000:]
        processes = ray_processes_of(cluster.process)
        assert {"gcs_server", "raylet"} <= {p.name() for p in alive(processes)}
    assert cluster.process.returncode is not None
    assert cluster.killed == [], "SIGTERM to ray start should have stopped all (and the watchdog)"
    assert not alive(processes), [p.name() for p in alive(processes)]
    assert not cluster.temp_dir.exists()
    shared_after = read_if_exists(shared_address_file)
    assert f":{cluster.port}" not in shared_after, f"{shared_address_file}: {shared_after}"


def test_ray_start_without_a_token_fails_with_rays_message(tmp_path):
    """In a HOME without ~/.ray/auth_token, ``ray start --head`` ends at once; the error
    quotes Ray's advice (ray get-auth-token --generate)."""
    home, temp_dir, log_path = tmp_path / "home", tmp_path / "ray", tmp_path / "ray_start.log"
    home.mkdir()
    env = {
        k: v for k, v in os.environ.items() if k not in ("RAY_AUTH_TOKEN", "RAY_AUTH_TOKEN_PATH")
    }
    with log_path.open("wb") as log:
        process = subprocess.Popen(
            head_command(port=free_port(), temp_dir=temp_dir),
            stdout=log,
            stderr=subprocess.STDOUT,
            env={**env, "HOME": str(home)},
        )
    try:
        with pytest.raises(RuntimeError, match="ended with status") as error:
            wait_for_head(process, temp_dir, timeout_s=120, log_path=log_path)
        assert "ray get-auth-token --generate" in str(error.value)
    finally:
        stop_head(process)


@pytest.mark.parametrize(
    "kill",
    [
        pytest.param(lambda pid: os.kill(pid, signal.SIGTERM), id="SIGTERM"),
        pytest.param(lambda pid: os.kill(pid, signal.SIGKILL), id="SIGKILL"),
        # As Jupyter ends a kernel it restarts: ray start, in the driver's group, dies too.
        pytest.param(lambda pid: os.killpg(pid, signal.SIGKILL), id="SIGKILL-to-its-group"),
    ],
)
def test_a_killed_driver_leaves_no_head_running(tmp_path, kill):
    """A driver process inside ``local_cluster()`` is killed (none of its ``finally`` runs):
    within a bounded time no process it started is left (the head, the processes below it,
    the watchdog), nothing listens on the head's port and its temp dir is gone."""
    home = tmp_path / "home"
    home.mkdir()
    log_path = tmp_path / "ray_start.log"
    driver = subprocess.Popen(
        [sys.executable, "-c", IDLE_DRIVER_SCRIPT, str(home), str(log_path)],
        stdout=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, for the group's kill
    )
    started: list[psutil.Process] = []
    temp_dir = None
    try:
        line = driver.stdout.readline()  # the head is up (or the driver ended: "")
        assert line, f"the driver ended with {driver.wait()}: {read_if_exists(log_path)[-2000:]}"
        head_pid, port, temp_dir = int(line.split()[0]), int(line.split()[1]), line.split()[2]
        started = psutil.Process(driver.pid).children(recursive=True)
        assert {"gcs_server", "raylet"} <= {p.name() for p in alive(started)}
        assert head_pid in {p.pid for p in started}
        watchdogs = [p for p in started if "_watchdog(" in command_line(p)]
        assert len(watchdogs) == 1, [command_line(p)[:80] for p in started]
        assert listening_addresses(port), f"nothing listens on {port}"

        kill(driver.pid)
        assert driver.wait(timeout=30) < 0, "the driver was to die of the signal"
        deadline = time.monotonic() + KILLED_DRIVER_TIMEOUT_S
        while alive(started) or listening_addresses(port) or Path(temp_dir).exists():
            if time.monotonic() > deadline:
                break
            time.sleep(0.5)
        left = [f"{p.pid} {p.name()}" for p in alive(started)]
        assert not left, f"{KILLED_DRIVER_TIMEOUT_S:.0f} s after the driver's death: {left}"
        assert not listening_addresses(port), f"port {port} still listens"
        assert not Path(temp_dir).exists(), f"{temp_dir} is left"
    finally:  # whatever failed, nothing of this test keeps running
        if driver.poll() is None:
            driver.kill()
        for process in started:
            with contextlib.suppress(psutil.NoSuchProcess):
                process.kill()
        driver.wait(timeout=30)
        if temp_dir is not None:
            shutil.rmtree(temp_dir, ignore_errors=True)
