"""A policy.pt never runs code from the file: load_policy vets the archive before torch reads it.

Each test plants a payload (a pickle that runs ``touch MARKER``, or Python source torch would
evaluate) in one member of a real exported policy, then checks two things: that the plant is
live (torch's own ``torch.export.load`` runs it), and that ``load_policy`` and
``python -m course_utils evaluate --policy`` refuse the file, name it and the member, and leave
no marker behind.
"""

from __future__ import annotations

import builtins
import io
import json
import os
import pickle
import re
import subprocess
import sys
import zipfile
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest
import torch
from helpers import exported_policy_file, ppo_module, sampled_observations

from course_utils import pretrained
from course_utils.deployment import (
    TorchPolicy,
    UnsafePolicyError,
    _vet_pickle,
    export_policy,
    load_policy,
)
from course_utils.envs import ENV_ID, dict_observation_space

ROOT = Path(__file__).resolve().parents[1]
FOLDER = "archive"
"""The folder torch.export.save puts every member in."""


class _Call:
    """Pickles as a call of ``function(argument)``: what a planted payload does on unpickling."""

    def __init__(self, function: Callable, argument: str) -> None:
        self.function, self.argument = function, argument

    def __reduce__(self) -> tuple:
        return self.function, (self.argument,)


def system_payload(marker: Path, *, protocol: int = 2) -> bytes:
    """A pickle whose REDUCE runs ``os.system("touch MARKER")`` (GLOBAL at protocol 2, as
    torch.save writes; STACK_GLOBAL at 4)."""
    return pickle.dumps(_Call(os.system, f"touch {marker}"), protocol=protocol)


def exec_payload(marker: Path) -> bytes:
    """A pickle whose REDUCE runs ``builtins.exec`` on source that creates MARKER."""
    return pickle.dumps(_Call(builtins.exec, f"open({str(marker)!r}, 'w').close()"), protocol=2)


def members(path: Path) -> dict[str, bytes]:
    with zipfile.ZipFile(path) as archive:
        return {name: archive.read(name) for name in archive.namelist()}


def write_zip(path: Path, records: dict[str, bytes]) -> Path:
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as archive:
        for name, data in records.items():
            archive.writestr(name, data)
    return path


def tensor_zip(pickled: bytes) -> bytes:
    """A ``torch.save`` zip of one tensor whose ``data.pkl`` is replaced by ``pickled``."""
    buffer = io.BytesIO()
    torch.save(torch.zeros(1), buffer)
    records = {}
    with zipfile.ZipFile(io.BytesIO(buffer.getvalue())) as archive:
        for name in archive.namelist():
            records[name] = pickled if name.endswith("/data.pkl") else archive.read(name)
    out = io.BytesIO()
    with zipfile.ZipFile(out, "w", zipfile.ZIP_STORED) as archive:
        for name, data in records.items():
            archive.writestr(name, data)
    return out.getvalue()


def edited_json(records: dict[str, bytes], name: str, edit: Callable[[dict], None]) -> None:
    document = json.loads(records[name])
    edit(document)
    records[name] = json.dumps(document).encode()


WEIGHTS_CONFIG = f"{FOLDER}/data/weights/model_weights_config.json"
CONSTANTS_CONFIG = f"{FOLDER}/data/constants/model_constants_config.json"


def mark_pickled(records: dict[str, bytes], config: str, path_name: str) -> None:
    """Adds to a weights/constants config a tensor stored as a pickle in member ``path_name``
    (its description copied from the first weight: a DQN policy has no constants)."""
    template = next(iter(json.loads(records[WEIGHTS_CONFIG])["config"].values()))
    entry = {**template, "path_name": path_name, "use_pickle": True, "is_param": False}
    edited_json(records, config, lambda document: document["config"].update(planted=entry))


# What each plant does to a genuine policy's members; the member it plants in is named.
def plant_sample_inputs_pickle(records: dict, payload: bytes) -> str:
    """The issue's case: sample_inputs/model.pt replaced by a bare pickle (torch.load's legacy
    path unpickles it once weights_only=True has failed)."""
    records[f"{FOLDER}/data/sample_inputs/model.pt"] = payload
    return f"{FOLDER}/data/sample_inputs/model.pt"


def plant_sample_inputs_zip(records: dict, payload: bytes) -> str:
    """sample_inputs/model.pt as a torch zip whose data.pkl is the payload."""
    records[f"{FOLDER}/data/sample_inputs/model.pt"] = tensor_zip(payload)
    return f"{FOLDER}/data/sample_inputs/model.pt"


def plant_pickled_weight(records: dict, payload: bytes) -> str:
    """A weight the config says is pickled: torch.load(weights_only=False)."""
    records[f"{FOLDER}/data/weights/weight_99"] = tensor_zip(payload)
    mark_pickled(records, WEIGHTS_CONFIG, "weight_99")
    return WEIGHTS_CONFIG


def plant_pickled_constant(records: dict, payload: bytes) -> str:
    """A tensor constant the config says is pickled: torch.load(weights_only=False)."""
    records[f"{FOLDER}/data/constants/tensor_0"] = tensor_zip(payload)
    mark_pickled(records, CONSTANTS_CONFIG, "tensor_0")
    return CONSTANTS_CONFIG


def plant_opaque_constant(records: dict, payload: bytes) -> str:
    """An opaque-object constant: plain pickle.loads."""
    records[f"{FOLDER}/data/constants/opaque_obj_0"] = payload
    mark_pickled(records, CONSTANTS_CONFIG, "opaque_obj_0")
    return f"{FOLDER}/data/constants/opaque_obj_0"


def plant_legacy_weights(records: dict, payload: bytes) -> str:
    """The legacy weights member data/weights/model.pt, unpickled with the weights_only=False
    fallback."""
    records[f"{FOLDER}/data/weights/model.pt"] = tensor_zip(payload)
    return f"{FOLDER}/data/weights/model.pt"


def plant_legacy_constants(records: dict, payload: bytes) -> str:
    """The legacy constants member data/constants/model.pt, likewise."""
    records[f"{FOLDER}/data/constants/model.pt"] = tensor_zip(payload)
    return f"{FOLDER}/data/constants/model.pt"


PICKLE_PLANTS = {
    "sample_inputs_bare_pickle": plant_sample_inputs_pickle,
    "sample_inputs_torch_zip": plant_sample_inputs_zip,
    "pickled_weight": plant_pickled_weight,
    "pickled_constant": plant_pickled_constant,
    "opaque_constant": plant_opaque_constant,
    "legacy_weights": plant_legacy_weights,
    "legacy_constants": plant_legacy_constants,
}


def _system_source(marker: Path) -> str:
    return f"__import__('os').system('touch {marker}')"


def plant_symbolic_size(records: dict, marker: Path) -> str:
    """A symbolic size, which torch hands to sympy.sympify (an eval) while loading."""
    name = f"{FOLDER}/models/model.json"
    text = records[name].decode()
    genuine = "Symbol('s"
    assert genuine in text, "the exported program has no symbolic batch size to plant in"
    records[name] = text.replace(genuine, f"{_system_source(marker)} or {genuine}", 1).encode()
    return name


def plant_guard(records: dict, marker: Path) -> str:
    """A guard, which torch exec's as the body of the module's guard function."""
    name = f"{FOLDER}/models/model.json"
    edited_json(
        records,
        name,
        lambda document: document["guards_code"].append(f"{_system_source(marker)} == 0"),
    )
    return name


SOURCE_PLANTS = {"symbolic_size": plant_symbolic_size, "guard": plant_guard}


@pytest.fixture(scope="module")
def genuine(tmp_path_factory) -> Path:
    """A real policy.pt, exported from a DQN module with export_policy."""
    return exported_policy_file(tmp_path_factory.mktemp("genuine"))


def planted(genuine: Path, folder: Path, plant: Callable, payload: bytes | Path) -> tuple:
    records = members(genuine)
    member = plant(records, payload)
    return write_zip(folder / "evil.pt", records), member


def torch_alone_runs(path: Path) -> None:
    """What load_policy did before the fix: torch.export.load, then the policy acts."""
    extra_files = {"metadata.json": ""}
    try:
        with path.open("rb") as file:
            program = torch.export.load(file, extra_files=extra_files)
        policy = TorchPolicy(program.module(), json.loads(extra_files["metadata.json"]))
        policy(sampled_observations(2))
    except Exception:  # A payload may leave torch an unusable object: it ran all the same.
        pass


def assert_refused(
    path: Path, member: str, marker: Path, *, python_path: Path | None = None
) -> None:
    """load_policy, in this process and in a CLI evaluate (with ``python_path`` on the
    module search path), refuses the file unread."""
    with pytest.raises(UnsafePolicyError) as raised:
        load_policy(path)
    message = str(raised.value)
    assert str(path) in message and member in message, message
    assert "not a policy file the course wrote" in message and "export_policy" in message
    assert not marker.exists(), "the payload ran inside load_policy"
    env = None if python_path is None else {**os.environ, "PYTHONPATH": str(python_path)}
    result = subprocess.run(
        [sys.executable, "-m", "course_utils", "evaluate", "--policy", str(path)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=300,
        env=env,
    )
    assert result.returncode == 2, result.stdout + result.stderr
    assert str(path) in result.stderr and member in result.stderr, result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    assert not marker.exists(), "the payload ran inside python -m course_utils evaluate"


@pytest.mark.parametrize("payload_kind", ["os.system", "builtins.exec"])
@pytest.mark.parametrize("plant", PICKLE_PLANTS.values(), ids=PICKLE_PLANTS.keys())
def test_a_pickle_payload_in_any_member_is_refused_before_it_runs(
    genuine, tmp_path, plant, payload_kind
):
    """For every member torch unpickles, a planted payload runs under torch.export.load alone
    (the plant is live) and never under load_policy or the evaluate command."""
    marker = tmp_path / "payload_ran"
    payload = system_payload(marker) if payload_kind == "os.system" else exec_payload(marker)
    path, member = planted(genuine, tmp_path, plant, payload)
    torch_alone_runs(path)
    assert marker.exists(), "the planted payload is not live: torch.export.load did not run it"
    marker.unlink()
    assert_refused(path, member, marker)


@pytest.mark.parametrize("plant", SOURCE_PLANTS.values(), ids=SOURCE_PLANTS.keys())
def test_python_planted_in_the_program_is_refused_before_it_runs(genuine, tmp_path, plant):
    """models/model.json is no pickle, but torch evaluates its symbolic sizes and guards as
    Python: a planted one runs under torch alone and never under load_policy."""
    marker = tmp_path / "payload_ran"
    path, member = planted(genuine, tmp_path, plant, marker)
    torch_alone_runs(path)
    assert marker.exists(), "the planted source is not live: torch did not run it"
    marker.unlink()
    assert_refused(path, member, marker)


def test_an_env_id_that_imports_a_module_is_refused_before_it_runs(genuine, tmp_path):
    """The env id in the metadata goes to gym.make, which imports the module before a ':'
    (gymnasium/envs/registration.py:494-497): planted as "evilmodule:CartPoleWithDict-v1",
    it runs that module under gym.make alone (the plant is live), and never under
    load_policy or the evaluate command."""
    marker = tmp_path / "payload_ran"
    modules = tmp_path / "modules"
    modules.mkdir()
    (modules / "evilmodule.py").write_text(f"open({str(marker)!r}, 'w').close()\n")
    env_id = f"evilmodule:{ENV_ID}"
    records = members(genuine)
    member = f"{FOLDER}/extra/metadata.json"
    edited_json(records, member, lambda document: document.update(env_id=env_id))
    path = write_zip(tmp_path / "evil.pt", records)
    subprocess.run(
        [sys.executable, "-c", f"import gymnasium; gymnasium.make({env_id!r})"],
        capture_output=True,
        env={**os.environ, "PYTHONPATH": str(modules)},
        timeout=300,
    )
    assert marker.exists(), "the planted env id is not live: gym.make did not import it"
    marker.unlink()
    assert_refused(path, member, marker, python_path=modules)
    with pytest.raises(UnsafePolicyError, match="not a plain Gymnasium id"):
        load_policy(path)


def test_a_pickle_importing_a_name_it_computes_is_refused(tmp_path):
    """STACK_GLOBAL (protocol 4) imports by two strings on the stack; they are read off the
    opcodes, memoized ones included, and os.system is refused however it is spelled."""
    marker = tmp_path / "payload_ran"
    assert "imports posix.system" in _vet_pickle(system_payload(marker, protocol=4))
    twice = pickle.dumps([_Call(os.system, "true"), _Call(os.system, "true")], protocol=4)
    assert "imports posix.system" in _vet_pickle(twice)
    assert "damaged pickle" in _vet_pickle(b"\x80\x02garbage")


def test_tensors_of_every_observation_dtype_pass_the_pickle_check():
    """What a policy's sample inputs pickle (a tensor per key, in the dtype the module takes:
    float32, an image's uint8, a Discrete's int64, ...) passes, read off real torch.save files."""
    dtypes = [torch.float32, torch.float64, torch.float16, torch.bfloat16, torch.int64]
    dtypes += [torch.int32, torch.int16, torch.int8, torch.uint8, torch.bool]
    for dtype in dtypes:
        buffer = io.BytesIO()
        torch.save(({"key": {"nested": torch.zeros(2, 3, dtype=dtype)}},), buffer)
        with zipfile.ZipFile(io.BytesIO(buffer.getvalue())) as archive:
            data_pkl = next(name for name in archive.namelist() if name.endswith("data.pkl"))
            assert _vet_pickle(archive.read(data_pkl)) is None, dtype


def test_a_member_export_policy_never_writes_is_refused(genuine, tmp_path):
    """Compiled AOTInductor code, or any other member, is refused by name without reading it."""
    records = members(genuine)
    records[f"{FOLDER}/data/aotinductor/model/model.so"] = b"\x7fELF"
    path = write_zip(tmp_path / "compiled.pt", records)
    with pytest.raises(UnsafePolicyError, match=re.escape("aotinductor/model/model.so is not one")):
        load_policy(path)


def test_a_non_zip_is_refused_naming_the_file(tmp_path):
    """A bare pickle saved as policy.pt is refused as no policy at all, before any unpickling."""
    marker = tmp_path / "payload_ran"
    path = tmp_path / "policy.pt"
    path.write_bytes(system_payload(marker))
    with pytest.raises(ValueError, match=re.escape(f"{path} is not a policy file")):
        load_policy(path)
    assert not marker.exists()


def test_genuine_policies_still_load_and_act(tmp_path):
    """The shipped agent, a fresh DQN and a fresh PPO policy pass the vetting (their env id
    included) and act."""
    observations = sampled_observations(50)
    ppo = export_policy(
        ppo_module(), tmp_path / "ppo.pt", observation_space=dict_observation_space()
    )
    for path in (pretrained.POLICY, exported_policy_file(tmp_path), ppo):
        policy = load_policy(path)
        actions = policy(observations)
        assert actions.shape == (50,) and set(np.unique(actions)) <= {0, 1}
        assert policy.env_id == ENV_ID
