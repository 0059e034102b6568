"""A real Ray cluster on this machine (``ray start --head``), as notebook 06 starts one:
training reaches it through ``RAY_ADDRESS``, and stopping it leaves no process behind.

The cluster's ``HOME`` is a temporary folder, so its auth token is made there and this test
touches neither the real ``~/.ray`` nor any other Ray on the machine (``ray stop`` would stop
them all; the head is stopped by its process id instead).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from course_utils.cluster import (
    ADDRESS_FILE,
    CLUSTER_OBJECT_STORE_BYTES,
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
        assert "Greedy evaluation over 20 episodes" in trained.stdout
        processes = ray_processes_of(cluster.process)
        assert {"gcs_server", "raylet"} <= {p.name() for p in alive(processes)}
    assert cluster.process.returncode is not None
    assert cluster.killed == [], "SIGTERM to ray start should have stopped all of them"
    assert not alive(processes), [p.name() for p in alive(processes)]
    assert not cluster.temp_dir.exists()
    if shared_address_file.exists():
        assert f":{cluster.port}" not in shared_address_file.read_text()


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
