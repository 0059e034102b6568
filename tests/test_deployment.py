"""Tests of course_utils.deployment and scripts/act_without_ray.py: latency, and the deploy
script that never imports Ray. The policy's checks of observations are tested in
test_evaluation.py."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from helpers import exported_policy_file

from course_utils.deployment import example_batch, measure_latency

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "act_without_ray.py"
SHAPES = {"cart": [2], "pole": [2]}


def test_latency_is_timed_per_call_with_its_batch_size():
    calls = []
    latency = measure_latency(lambda obs: calls.append(obs), example_batch(SHAPES, 8), calls=5)
    assert len(calls) == 5 + 20 and latency.calls == 5 and latency.batch_size == 8
    assert 0 < latency.median_us <= latency.p90_us
    assert latency.per_observation_us == pytest.approx(latency.median_us / 8)
    with pytest.raises(ValueError, match="calls must be"):
        measure_latency(print, example_batch(SHAPES, 1), calls=0)


def test_example_batch_has_the_shapes_and_float32():
    batch = example_batch({"cart": [2], "image": [4, 4, 3]}, 5, seed=1)
    assert batch["cart"].shape == (5, 2) and batch["image"].shape == (5, 4, 4, 3)
    assert all(value.dtype == np.float32 for value in batch.values())
    assert np.array_equal(example_batch(SHAPES, 5, seed=1)["cart"], batch["cart"])


# --- the deploy script ------------------------------------------------------------------------


def test_the_deploy_script_never_imports_ray(tmp_path):
    """Run as a program, in a fresh interpreter: it plays, times, refuses a wrong observation,
    writes its JSON and exits 0; afterwards Ray is not in that process's sys.modules."""
    policy = exported_policy_file(tmp_path)
    report = tmp_path / "report.json"
    argv = [str(SCRIPT), "--policy", str(policy), "--episodes", "2", "--calls", "10"]
    argv += ["--batch-sizes", "1", "16", "--json", str(report)]
    code = textwrap.dedent(
        f"""
        import runpy, sys
        sys.argv = {argv!r}
        try:
            runpy.run_path({str(SCRIPT)!r}, run_name="__main__")
        except SystemExit as exit:
            status = exit.code
        print("ray in sys.modules:", "ray" in sys.modules)
        sys.exit(status)
        """
    )
    completed = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False
    )
    assert completed.returncode == 0, completed.stderr
    out = completed.stdout
    assert "ray in sys.modules: False" in out and "Ray imported: no" in out
    assert "a wrong observation is refused: observation['cart'] is an array of shape (3,)" in out
    assert "batch   16:" in out
    results = json.loads(report.read_text())
    assert [latency["batch_size"] for latency in results["latencies"]] == [1, 16]
    assert results["ray_imported"] is False and 1 <= results["mean_return"] <= 500


def load_script():
    spec = importlib.util.spec_from_file_location("act_without_ray", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_deploy_script_fails_when_ray_was_imported(tmp_path, monkeypatch, capsys):
    """In a process that has imported Ray (as this test process may have), it says so and
    returns 1: the check is real."""
    monkeypatch.setitem(sys.modules, "ray", sys.modules.get("ray", object()))
    policy = exported_policy_file(tmp_path)
    status = load_script().main(["--policy", str(policy), "--episodes", "1", "--calls", "2"])
    assert status == 1 and "Ray imported: yes" in capsys.readouterr().out
