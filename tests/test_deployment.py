"""Tests of course_utils.deployment and scripts/act_without_ray.py: the pure-PyTorch policy file
(export, load, the env it records, a write that fails halfway, the checks of every
observation), latency, and the deploy script that never imports Ray, on the shipped agent."""

from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import (
    dqn_module,
    exported_policy_file,
    run_without_ray,
    sampled_observations,
    writes_that_fail_halfway,
)
from multimodal import CAMERA_SHAPE, multimodal_batch, multimodal_module, multimodal_space
from ray.rllib.core.columns import Columns
from ray.rllib.utils.torch_utils import convert_to_torch_tensor

from course_utils import camera_env, pretrained
from course_utils.deployment import (
    ObservationError,
    checked_env_id,
    example_batch,
    export_policy,
    load_policy,
    measure_latency,
)
from course_utils.envs import ENV_ID, REWARD_THRESHOLD, dict_observation_space
from course_utils.evaluation import module_q_values, run_greedy_episodes, takes_flat_observations
from course_utils.files import DiskFullError
from course_utils.training import DQNSettings, build_module

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "act_without_ray.py"
SHAPES = {"cart": [2], "pole": [2]}
MULTIMODAL_ENV_ID = "MultiModalTest-v0"
"""The id the multi-modal policies record: tests/multimodal.py's env, not registered."""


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


# --- the policy file ----------------------------------------------------------------------


@pytest.mark.parametrize("flatten", [False, True], ids=["dict", "flattened"])
def test_exported_policy_acts_like_the_rllib_module(tmp_path, flatten):
    """On 2000 sampled observations the exported file's Q-values and greedy actions equal
    the RLlib module's (for the flattened baseline, RLlib's own flattening); whether to
    flatten comes from the module itself."""
    module = dqn_module(flatten=flatten)
    assert takes_flat_observations(module) is flatten
    path = export_policy(module, tmp_path / "policy.pt", observation_space=dict_observation_space())
    policy = load_policy(path)
    assert policy.metadata["flatten"] is flatten
    observations = sampled_observations(2000)
    expected = module_q_values(module, observations)
    np.testing.assert_allclose(policy.q_values(observations), expected, rtol=1e-5, atol=1e-6)
    assert np.array_equal(policy(observations), expected.argmax(axis=-1))
    # The random weights must not make the comparison trivial: both actions occur.
    assert 0 < policy(observations).mean() < 1


def test_the_shipped_policy_loads_and_acts_without_ray():
    """A fresh interpreter in which importing Ray fails loads the shipped policy.pt and plays
    agent.json's greedy episodes: the mean return agent.json records, at least 475."""
    info = pretrained.info()
    output = run_without_ray(
        f"""
        from course_utils.deployment import load_policy
        from course_utils.evaluation import run_greedy_episodes
        policy = load_policy({str(pretrained.POLICY)!r})
        print(policy.env_id)
        greedy = run_greedy_episodes(
            policy, episodes={info["greedy_episodes"]}, seed={info["greedy_seed"]}
        )
        print(greedy.mean_return)
        print(policy.act({{"cart": [0.0, 0.0], "pole": [0.01, 0.0]}}))
        """
    )
    assert output[0] == info["settings"]["env_id"] == ENV_ID
    assert float(output[1]) == info["greedy_mean_return"] >= REWARD_THRESHOLD
    assert output[2] in {"0", "1"}


def test_missing_policy_file_says_how_to_make_one(tmp_path):
    """A path without a file names the train command."""
    with pytest.raises(FileNotFoundError, match="course_utils train"):
        load_policy(tmp_path / "nope.pt")


def test_corrupt_policy_file_is_a_clear_value_error(tmp_path):
    """Garbage bytes, or a zip that is not a policy, are refused with the reason."""
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"not a policy at all")
    with pytest.raises(ValueError, match="not a policy file"):
        load_policy(garbage)
    other_zip = tmp_path / "other.pt"
    with zipfile.ZipFile(other_zip, "w") as archive:
        archive.writestr("hello.txt", "hi")
    with pytest.raises(ValueError, match="not a readable policy file"):
        load_policy(other_zip)


def test_truncated_policy_file_is_refused(tmp_path):
    """A policy file cut short (an interrupted copy) gives a ValueError, not a torch crash."""
    path = exported_policy_file(tmp_path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError):
        load_policy(path)


def test_a_policy_file_of_an_older_format_is_refused_with_the_fix(tmp_path):
    """Files exported before per-key dtypes (no "inputs"), before PPO policies (no "scores")
    or before the env id was recorded (no "env_id") carry the same format tag; they are
    refused by name, with how to write a current one."""
    path = exported_policy_file(tmp_path)
    with path.open("rb") as file:
        program = torch.export.load(file)
    metadata = load_policy(path).metadata
    for entry in ("inputs", "scores", "env_id"):
        old = tmp_path / f"without_{entry}.pt"
        old_metadata = {key: value for key, value in metadata.items() if key != entry}
        with old.open("wb") as file:
            torch.export.save(
                program, file, extra_files={"metadata.json": json.dumps(old_metadata)}
            )
        with pytest.raises(
            ValueError, match=rf"older format: its metadata lacks \['{entry}'\]"
        ) as e:
            load_policy(old)
        assert "Export it again" in str(e.value)


# --- the env the policy records -----------------------------------------------------------


@pytest.fixture(scope="module")
def camera_policy_file(tmp_path_factory) -> Path:
    """policy.pt of an untrained camera-env DQN module (built without Ray), exported with
    its env id."""
    module = build_module(DQNSettings(env_id=camera_env.ENV_ID))
    folder = tmp_path_factory.mktemp("camera")
    return export_policy(module, folder / "policy.pt", env_id=camera_env.ENV_ID)


def test_the_policy_records_its_env(camera_policy_file):
    """The env id is in the file's metadata and on the loaded policy; that env gives the
    policy's observations, and another env is refused naming both."""
    policy = load_policy(camera_policy_file)
    assert policy.env_id == policy.metadata["env_id"] == camera_env.ENV_ID
    assert checked_env_id(policy) == camera_env.ENV_ID
    with pytest.raises(ValueError) as raised:
        checked_env_id(policy, ENV_ID)
    message = str(raised.value)
    for part in (f"The env {ENV_ID!r}", f"not {camera_env.ENV_ID!r}, the env it was exported"):
        assert part in message, message
    assert "observations['camera']: shape (32, 32, 1) of uint8" in message


def test_the_env_is_found_from_the_space_of_a_course_env(tmp_path):
    """Without env_id, the course env whose observation space was given is recorded."""
    module = build_module(DQNSettings(env_id=camera_env.ENV_ID))
    path = export_policy(
        module, tmp_path / "policy.pt", observation_space=camera_env.camera_observation_space()
    )
    assert load_policy(path).env_id == camera_env.ENV_ID
    assert load_policy(exported_policy_file(tmp_path)).env_id == ENV_ID


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        ({}, "needs the env the module was trained on"),
        ({"observation_space": multimodal_space()}, "cannot tell which env"),
        ({"env_id": "os:Anything-v0"}, "makes gym.make import that module"),
        ({"env_id": "NoSuchEnv-v3"}, "is not a Gymnasium env registered in this process"),
        (
            {"env_id": camera_env.ENV_ID, "observation_space": dict_observation_space()},
            "is not the observation space of 'CartPoleWithCamera-v1'",
        ),
    ],
    ids=["none", "unknown-space", "module-prefix", "unregistered", "space-of-another-env"],
)
def test_an_env_that_cannot_be_recorded_is_refused(tmp_path, arguments, message):
    """Nothing is written when the env is missing, unknown, would import a module, or
    disagrees with the space."""
    with pytest.raises(ValueError, match=message):
        export_policy(dqn_module(flatten=False), tmp_path / "policy.pt", **arguments)
    assert not list(tmp_path.iterdir())


# --- a write that fails halfway -----------------------------------------------------------


@writes_that_fail_halfway
def test_an_export_that_fails_halfway_leaves_the_previous_policy(
    tmp_path, monkeypatch, error, raised
):
    """torch writes part of the archive, then fails: the previous policy.pt is still there,
    byte for byte, and loads; no temporary file is left beside it."""
    path = exported_policy_file(tmp_path)
    previous = path.read_bytes()
    real_save = torch.export.save

    def save_then_fail(program, file, **kwargs):
        real_save(program, file, **kwargs)
        file.seek(0)
        file.truncate(1000)  # Some of the bytes are on disk.
        raise error

    monkeypatch.setattr(torch.export, "save", save_then_fail)
    with pytest.raises(raised) as caught:
        exported_policy_file(tmp_path)
    assert path.read_bytes() == previous
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.pt"]
    assert load_policy(path).env_id == ENV_ID
    if raised is DiskFullError:
        assert "The previous policy.pt is intact" in str(caught.value)


def test_policy_names_missing_observation_keys(tmp_path):
    """Calling the policy without a key it was trained on names that key, with the one error
    type of every wrong observation: a ValueError, not a KeyError."""
    path = exported_policy_file(tmp_path)
    with pytest.raises(ObservationError, match=r"lacks the key.*'pole'") as raised:
        load_policy(path)({"cart": np.zeros((1, 2))})
    assert isinstance(raised.value, ValueError) and not isinstance(raised.value, KeyError)


def test_the_network_acts_on_a_nan_the_policy_refuses(tmp_path):
    """The exported program alone turns a NaN into an action; TorchPolicy stops before it."""
    policy = load_policy(exported_policy_file(tmp_path))
    nan = {"cart": np.array([[np.nan, 0.0]]), "pole": np.zeros((1, 2))}
    with torch.no_grad():
        q_values = policy.network(
            {key: torch.as_tensor(v, dtype=torch.float32) for key, v in nan.items()}
        )
    assert q_values.shape == (1, 2) and torch.isnan(q_values).all()  # no error, an action
    with pytest.raises(ObservationError, match="NaN"):
        policy(nan)


@pytest.mark.parametrize(
    ("observations", "parts"),
    [
        (
            {"cart": np.zeros((3, 2)), "pole": np.array([[0, 0], [np.inf, 0], [0, np.nan]])},
            [
                "observations['pole'] holds NaN or infinite numbers in row(s) [1, 2]",
                "e.g. [inf, 0.0]",
                "a network turns NaN into some action without complaint",
                "Fix: check the sensor",
            ],
        ),
        (
            {"cart": np.full((12, 2), np.nan), "pole": np.zeros((12, 2))},
            ["row(s) [0, 1, 2, 3, 4, 5, 6, 7, 8, 9] and 2 more"],
        ),
        (
            {"cart": np.array([[1e300, 0.0]]), "pole": np.zeros((1, 2))},
            ["numbers too large for float32 (at most 3.4e+38)", "e.g. [1e+300, 0.0]"],
        ),
        (
            {"cart": np.zeros((2, 5)), "pole": np.zeros((5, 2))},
            ["shape (2, 5)", "it looks transposed", "observations['cart'].T"],
        ),
        (
            {"cart": [[0.0, 0.0], [0.0]], "pole": np.zeros((2, 2))},
            ["observations['cart'] is a nested list of uneven lengths", "the 2 numbers"],
        ),
        (np.zeros((3, 4)), ["observations is an array of shape (3, 4)", "not a dict"]),
        ([1, 2], ["observations is list, not a dict", "['cart', 'pole']"]),
    ],
    ids=["nan-and-inf", "many-rows", "beyond-float32", "transposed", "ragged", "array", "list"],
)
def test_a_wrong_flat_batch_is_refused(tmp_path, observations, parts):
    policy = load_policy(exported_policy_file(tmp_path))
    with pytest.raises(ObservationError) as raised:
        policy(observations)
    for part in parts:
        assert part in str(raised.value), (part, str(raised.value))


@pytest.mark.parametrize(
    ("observation", "parts"),
    [
        (
            {"cart": np.zeros(3), "pole": np.zeros(2)},
            [
                "observation['cart'] is an array of shape (3,)",
                "expects shape (2,) of float32 for one observation",
                "Fix: give observation['cart'] the 2 numbers of one observation",
            ],
        ),
        (
            {"cart": np.zeros((5, 2)), "pole": np.zeros((5, 2))},
            ["this is a batch: call the policy itself, policy(observations), not act"],
        ),
        ({"cart": np.zeros(2)}, ["observation lacks the key(s) ['pole']"]),
        (np.zeros(4), ["observation is an array of shape (4,)", "not a dict", "the env's"]),
        ({"cart": [0.0, np.nan], "pole": [0.0, 0.0]}, ["NaN or infinite numbers in row(s) [0]"]),
    ],
    ids=["wrong-shape", "a-batch", "missing-key", "not-a-dict", "nan"],
)
def test_act_says_what_one_observation_should_be(tmp_path, observation, parts):
    policy = load_policy(exported_policy_file(tmp_path))
    with pytest.raises(ObservationError) as raised:
        policy.act(observation)
    for part in parts:
        assert part in str(raised.value), (part, str(raised.value))


# --- Per-key dtypes: a multi-modal policy --------------------------------------------------


@pytest.fixture(scope="module")
def multimodal_policy(tmp_path_factory):
    """An exported multi-modal module and the module itself."""
    module = multimodal_module()
    folder = tmp_path_factory.mktemp("multimodal")
    path = export_policy(
        module, folder / "policy.pt", env_id=MULTIMODAL_ENV_ID, observation_space=multimodal_space()
    )
    return module, load_policy(path)


def test_a_multimodal_policy_acts_exactly_as_the_rllib_module(multimodal_policy):
    """policy.pt's actions equal the RLModule's forward_inference on the batch RLlib would
    hand it (a uint8 camera, int64 categories, int8 bits, a nested dict), Q-values too."""
    module, policy = multimodal_policy
    observations = multimodal_batch(500)
    with torch.no_grad():
        rllib_actions = module.forward_inference(
            {Columns.OBS: convert_to_torch_tensor(observations)}
        )[Columns.ACTIONS].numpy()
    actions = policy(observations)
    assert np.array_equal(actions, rllib_actions)
    assert 0 < actions.mean() < 1  # both actions occur: not a trivial match
    np.testing.assert_array_equal(
        policy.q_values(observations), module_q_values(module, observations)
    )


def test_the_policy_file_records_each_keys_shape_dtype_and_range(multimodal_policy):
    _, policy = multimodal_policy
    inputs = {spec.path: (spec.shape, spec.dtype, spec.low, spec.high) for spec in policy.inputs}
    assert inputs == {
        ("camera",): (CAMERA_SHAPE, "uint8", None, None),
        ("cell",): ((2,), "int64", [1, 0], [3, 3]),
        ("lights",): ((3,), "int8", 0, 1),
        ("motion",): ((2,), "float32", None, None),
        ("previous_action",): ((), "int64", 0, 1),
        ("status", "mode"): ((), "int64", -1, 1),
        ("status", "speed"): ((), "float32", None, None),
    }
    assert policy.metadata["shapes"]["status"] == {"mode": [], "speed": []}


def test_values_that_cast_without_change_are_accepted(multimodal_policy):
    """An int64 image in 0..255, float64 vectors, Python ints and floats for one observation."""
    _, policy = multimodal_policy
    observations = multimodal_batch(50)
    widened = {**observations, "camera": observations["camera"].astype(np.int64)}
    widened["motion"] = observations["motion"].astype(np.float64)
    assert np.array_equal(policy(widened), policy(observations))
    one = {
        key: (value[3] if not isinstance(value, dict) else {k: v[3] for k, v in value.items()})
        for key, value in observations.items()
    }
    one["previous_action"] = int(one["previous_action"])
    one["status"] = {"mode": int(one["status"]["mode"]), "speed": float(one["status"]["speed"])}
    assert policy.act(one) == policy(observations)[3]


def _changed(observations: dict, key: str, value) -> dict:
    return {**observations, key: value}


@pytest.mark.parametrize(
    ("change", "parts"),
    [
        (
            lambda obs: {k: v for k, v in obs.items() if k != "camera"},
            ["lacks the key(s) ['camera']", "Fix:"],
        ),
        (
            lambda obs: _changed(obs, "status", {"speed": obs["status"]["speed"]}),
            ["observations['status'] lacks the key(s) ['mode']"],
        ),
        (
            lambda obs: _changed(obs, "extra", np.zeros((4, 1))),
            ["has the key(s) ['extra']", "not trained on", "Fix: pass only those keys"],
        ),
        (
            lambda obs: _changed(obs, "camera", obs["camera"][:, :8]),
            [
                "observations['camera'] is an array of shape (4, 8, 16, 1) and dtype uint8",
                "expects shape (batch, 16, 16, 1) of uint8",
                "Fix:",
            ],
        ),
        (
            lambda obs: _changed(obs, "motion", obs["motion"][0]),
            ["observations['motion']", "without its batch axis", "policy.act"],
        ),
        (
            lambda obs: _changed(obs, "camera", obs["camera"] / 255.0),
            [
                "observations['camera'] is an array of shape (4, 16, 16, 1) and dtype float64",
                "whole numbers",
                "the policy scales images",
            ],
        ),
        (
            lambda obs: _changed(obs, "camera", obs["camera"].astype(np.int64) + 300),
            ["which uint8 cannot hold"],
        ),
        (
            lambda obs: _changed(obs, "previous_action", np.array([0, 1, 2, 0])),
            ["observations['previous_action'] holds 2 in row 2", "from 0 to 1"],
        ),
        (
            lambda obs: _changed(obs, "cell", np.array([[1, 0], [0, 0], [1, 1], [3, 3]])),
            ["observations['cell'] holds [0, 0] in row 1", "from [1, 0] to [3, 3]"],
        ),
        (
            lambda obs: _changed(
                obs, "status", {**obs["status"], "speed": np.array([0.5, np.nan, 0.1, 0.2])}
            ),
            ["observations['status']['speed'] holds NaN or infinite numbers in row(s) [1]"],
        ),
        (
            lambda obs: _changed(obs, "lights", obs["lights"][:3]),
            ["different numbers of observations", "observations['lights']: 3"],
        ),
        (
            lambda obs: _changed(obs, "status", np.zeros((4, 2))),
            ["observations['status'] is an array of shape (4, 2)", "not a dict", "'mode'"],
        ),
        (
            lambda obs: _changed(obs, "motion", np.array([["a", "b"]] * 4)),
            ["observations['motion']", "not numbers"],
        ),
    ],
    ids=[
        "missing-key",
        "missing-nested-key",
        "extra-key",
        "wrong-shape",
        "no-batch-axis",
        "scaled-image",
        "out-of-uint8",
        "discrete-range",
        "multi-discrete-range",
        "nested-nan",
        "batch-sizes",
        "nested-not-a-dict",
        "strings",
    ],
)
def test_a_wrong_batch_is_refused_with_the_key_what_it_got_expected_and_the_fix(
    multimodal_policy, change, parts
):
    """Each mistake an application can make raises before the network acts."""
    _, policy = multimodal_policy
    with pytest.raises(ObservationError) as raised:
        policy(change(multimodal_batch(4)))
    message = str(raised.value)
    for part in parts:
        assert part in message, (part, message)


def test_every_wrong_observation_is_one_catchable_type(multimodal_policy):
    """An application catches them all with except ObservationError (a ValueError)."""
    assert issubclass(ObservationError, ValueError) and not issubclass(ObservationError, KeyError)


def test_a_batch_without_observations_is_refused(multimodal_policy):
    """The policy was exported for batches of at least one; zero rows get a clear error."""
    _, policy = multimodal_policy
    empty = multimodal_batch(4)
    empty = {
        key: {k: v[:0] for k, v in value.items()} if isinstance(value, dict) else value[:0]
        for key, value in empty.items()
    }
    with pytest.raises(ObservationError, match=r"observations\['camera'\].*: no observation"):
        policy(empty)


def test_act_checks_one_nested_observation(multimodal_policy):
    """act names a nested key by its path and takes a nested batch for what it is."""
    _, policy = multimodal_policy
    observation = {
        "camera": np.zeros((16, 16, 1), np.uint8),
        "motion": [0.5, -0.5],
        "previous_action": 1,
        "lights": [1, 0, 1],
        "cell": [2, 3],
        "status": {"speed": 0.25, "mode": -1},
    }
    assert policy.act(observation) in {0, 1}
    # A gymnasium Dict sorts its keys, so 'mode' is checked before 'speed'.
    with pytest.raises(
        ObservationError, match=r"observation\['status'\]\['mode'\].*this is a batch"
    ):
        policy.act({**observation, "status": {"speed": [0.1, 0.2], "mode": [0, 1]}})
    with pytest.raises(
        ObservationError, match=r"observation\['status'\] lacks the key\(s\) \['mode'\]"
    ):
        policy.act({**observation, "status": {"speed": 0.25}})


def test_a_flattened_multimodal_baseline_exports_with_rllibs_flattening(tmp_path):
    """The exported flat policy one-hot encodes categories as RLlib's FlattenObservations
    does (keys sorted, nested ones too), so it acts as the flat module on those inputs."""
    space = multimodal_space(shifted=False)
    module = multimodal_module(flatten=True, shifted=False)
    assert takes_flat_observations(module)
    path = export_policy(
        module, tmp_path / "policy.pt", env_id=MULTIMODAL_ENV_ID, observation_space=space
    )
    policy = load_policy(path)
    observations = multimodal_batch(500, shifted=False)
    expected = module_q_values(module, observations, observation_space=space)
    np.testing.assert_allclose(policy.q_values(observations), expected, rtol=1e-5, atol=1e-6)
    assert np.array_equal(policy(observations), expected.argmax(axis=-1))
    assert 0 < policy(observations).mean() < 1


def test_a_multimodal_policy_file_loads_and_acts_without_ray(multimodal_policy, tmp_path):
    """uint8, int and nested keys need no Ray either."""
    module, _ = multimodal_policy
    path = export_policy(
        module,
        tmp_path / "policy.pt",
        env_id=MULTIMODAL_ENV_ID,
        observation_space=multimodal_space(),
    )
    output = run_without_ray(
        f"""
        import numpy as np
        from course_utils.deployment import load_policy
        policy = load_policy({str(path)!r})
        observation = {{
            "camera": np.zeros((16, 16, 1), np.uint8), "motion": [0.5, -0.5],
            "previous_action": 1, "lights": [1, 0, 1], "cell": [2, 3],
            "status": {{"speed": 0.25, "mode": -1}},
        }}
        print(policy.act(observation))
        """
    )
    assert output[-1] in {"0", "1"}


# --- the deploy script ------------------------------------------------------------------------


def test_the_deploy_script_never_imports_ray_and_reproduces_the_confirmation(tmp_path):
    """Run as a program on the shipped policy.pt, in a fresh interpreter: it plays the
    confirmation's episodes (agent.json's seeds) to agent.json's confirmed mean return, at
    least 475, times, refuses a wrong observation, writes its JSON and exits 0; afterwards Ray
    is not in that process's sys.modules."""
    confirmed = pretrained.info()["confirmation"]
    assert confirmed["last_seed"] - confirmed["first_seed"] + 1 == confirmed["episodes"] == 100
    report = tmp_path / "report.json"
    argv = [str(SCRIPT), "--policy", str(pretrained.POLICY), "--calls", "10"]
    argv += ["--episodes", str(confirmed["episodes"]), "--seed", str(confirmed["first_seed"])]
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
    assert results["ray_imported"] is False and results["env_id"] == ENV_ID
    assert results["mean_return"] == confirmed["mean_return"] >= REWARD_THRESHOLD
    assert confirmed["target"] == REWARD_THRESHOLD


def test_the_deploy_script_plays_a_camera_policy_on_the_camera_env(
    camera_policy_file, tmp_path, capsys
):
    """A policy of another env is played there (the mean return of the same episodes played
    here on the camera env), timed with that env's dtypes (a uint8 image, which a float batch
    would not pass) and shown a wrong observation of its own first key."""
    report = tmp_path / "report.json"
    argv = ["--policy", str(camera_policy_file), "--episodes", "2", "--calls", "2"]
    status = load_script().main([*argv, "--batch-sizes", "1", "--json", str(report)])
    assert status in (0, 1)  # 1: this test process may have imported Ray.
    results = json.loads(report.read_text())
    played = run_greedy_episodes(
        load_policy(camera_policy_file), episodes=2, seed=0, env_id=camera_env.ENV_ID
    )
    assert results["env_id"] == camera_env.ENV_ID
    assert results["mean_return"] == played.mean_return
    assert "a wrong observation is refused: observation['camera'] is an array of shape " in (
        capsys.readouterr().out
    )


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
