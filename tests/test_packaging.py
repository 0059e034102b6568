"""The course's promises about its installation: exact pins, one set of them, and a working lab.

pyproject.toml and environment.yml must pin the same packages at the same versions, the venv
must hold exactly those versions, and ``make lab``'s command must serve the course's folders.
"""

from __future__ import annotations

import importlib.metadata
import json
import os
import re
import secrets
import shlex
import subprocess
import sys
import time
import tomllib
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import pytest
import yaml
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from course_utils.cluster import free_port

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = ROOT / "pyproject.toml"
ENVIRONMENT_YML = ROOT / "environment.yml"
CONDA_ENV_NAME = "rllib-dict-obs-course"
LAB_START_TIMEOUT_S = 60.0
LAB_STOP_TIMEOUT_S = 30.0


def _pyproject() -> dict[str, Any]:
    """Returns pyproject.toml parsed."""
    with PYPROJECT.open("rb") as file:
        return tomllib.load(file)


def _pyproject_pins() -> list[str]:
    """Returns pyproject's dependencies followed by its ``dev`` extra, as written."""
    project = _pyproject()["project"]
    return [*project["dependencies"], *project["optional-dependencies"]["dev"]]


def _environment() -> dict[str, Any]:
    """Returns environment.yml parsed."""
    with ENVIRONMENT_YML.open(encoding="utf-8") as file:
        return yaml.safe_load(file)


def _environment_parts() -> tuple[list[str], list[str]]:
    """Splits environment.yml's dependencies into conda packages and the ``pip:`` list.

    Returns:
        ``(conda_packages, pip_requirements)``, each as written in the file.
    """
    conda: list[str] = []
    pip: list[str] = []
    for entry in _environment()["dependencies"]:
        if isinstance(entry, dict):
            assert set(entry) == {"pip"}, f"unexpected mapping in dependencies: {entry}"
            pip.extend(entry["pip"])
        else:
            conda.append(str(entry))
    return conda, pip


def _pin_key(requirement: str) -> tuple[str, tuple[str, ...], str]:
    """Normalises a requirement so that spelling differences do not count as drift.

    Args:
        requirement: A PEP 508 string such as ``"ray[rllib]==2.61.0"``.

    Returns:
        ``(canonical name, sorted extras, specifier)``.
    """
    parsed = Requirement(requirement)
    return canonicalize_name(parsed.name), tuple(sorted(parsed.extras)), str(parsed.specifier)


def _describe_drift(pyproject: list[str], environment: list[str]) -> str:
    """Returns a readable list of the pins that differ between the two files."""
    left = {_pin_key(r)[0]: r for r in pyproject}
    right = {_pin_key(r)[0]: r for r in environment}
    lines = [f"only in pyproject.toml: {left[name]}" for name in sorted(left.keys() - right)]
    lines += [f"only in environment.yml: {right[name]}" for name in sorted(right.keys() - left)]
    lines += [
        f"differs: pyproject.toml has {left[name]!r}, environment.yml has {right[name]!r}"
        for name in sorted(left.keys() & right)
        if _pin_key(left[name]) != _pin_key(right[name])
    ]
    names = [_pin_key(r)[0] for r in environment]
    lines += [
        f"listed twice in environment.yml: {n}" for n in sorted(set(names)) if names.count(n) > 1
    ]
    return "\n".join(lines)


def test_environment_yml_pins_the_same_set_as_pyproject() -> None:
    """environment.yml's pip section is exactly pyproject's dependencies plus the dev extra."""
    conda, pip = _environment_parts()
    drift = _describe_drift(_pyproject_pins(), pip)
    assert not drift, f"environment.yml and pyproject.toml pin different packages:\n{drift}"
    assert not [r for r in pip if r.startswith("-")], "the pip section holds pins only (no -e .)"
    assert _environment()["name"] == CONDA_ENV_NAME
    assert "pip" in conda, "conda must install pip for the pip section"


def test_conda_python_matches_requires_python() -> None:
    """environment.yml's conda packages are pip and the Python that requires-python names."""
    requires_python = _pyproject()["project"]["requires-python"]
    match = re.fullmatch(r"==(\d+\.\d+)\.\*", requires_python)
    assert match, f"requires-python should name one minor version, got {requires_python!r}"
    assert sorted(_environment_parts()[0]) == ["pip", f"python={match.group(1)}"]


def test_every_dependency_is_pinned_exactly() -> None:
    """Each dependency and dev tool is pinned with == to one version; torch to 2.13.0."""
    loose = []
    for requirement in _pyproject_pins():
        specifiers = list(Requirement(requirement).specifier)
        if len(specifiers) != 1 or specifiers[0].operator != "==" or "*" in specifiers[0].version:
            loose.append(requirement)
    assert not loose, f"not pinned exactly with ==: {loose}"
    assert "torch==2.13.0" in _pyproject_pins()


def _requirements_of(requirement: Requirement) -> list[Requirement]:
    """Returns what an installed distribution requires for the extras ``requirement`` asks for."""
    extras = sorted(requirement.extras) or [""]
    needed = []
    for line in importlib.metadata.requires(requirement.name) or []:
        dependency = Requirement(line)
        marker = dependency.marker
        if marker is None or any(marker.evaluate({"extra": extra}) for extra in extras):
            needed.append(dependency)
    return needed


def _installed_problem(requirement: Requirement) -> str | None:
    """Returns why ``requirement`` is not satisfied by this interpreter, or None if it is."""
    try:
        version = importlib.metadata.version(requirement.name)
    except importlib.metadata.PackageNotFoundError:
        return f"{requirement}: not installed"
    # contains() ignores local labels, so the CPU wheel's "2.13.0+cpu" satisfies "torch==2.13.0".
    if not requirement.specifier.contains(version, prereleases=True):
        return f"{requirement}: installed {version}"
    return None


def test_installed_versions_equal_the_pins() -> None:
    """The running venv holds exactly the pinned versions (a stale venv fails here)."""
    assert sys.version_info[:2] == (3, 11), f"the course pins Python 3.11, got {sys.version}"
    pins = [Requirement(r) for r in _pyproject_pins()]
    problems = [p for p in map(_installed_problem, pins) if p]
    assert not problems, "the venv does not match the pins (run `make` again):\n" + "\n".join(
        problems
    )


def test_pinned_extras_are_installed() -> None:
    """The packages that an extra such as ray[rllib] pulls in are installed too."""
    with_extras = [Requirement(r) for r in _pyproject_pins() if Requirement(r).extras]
    assert with_extras, "expected ray[rllib] among the pins"
    problems = [
        f"{pin} needs {problem}"
        for pin in with_extras
        for dependency in _requirements_of(pin)
        if (problem := _installed_problem(dependency))
    ]
    assert not problems, "\n".join(problems)


def _make_lab_command(port: int) -> list[str]:
    """Returns the JupyterLab command ``make lab`` ends up running, for ``port``.

    ``make lab`` runs ``python -m course_utils lab --port PORT``, as make itself expands it
    (``$(BIN)`` pointing at this interpreter's scripts folder); that command's ``--dry-run``
    prints the JupyterLab command it starts.

    Args:
        port: The value given to the Makefile's ``LAB_PORT``.

    Returns:
        The argument list of that JupyterLab command.
    """
    env = {k: v for k, v in os.environ.items() if k not in {"MAKEFLAGS", "MFLAGS", "MAKELEVEL"}}
    dry_run = subprocess.run(
        [
            "make",
            "--no-print-directory",
            "--dry-run",
            "--silent",
            "--old-file=.venv/.installed",  # print the lab recipe only, never the install steps
            "lab",
            f"LAB_PORT={port}",
            f"BIN={Path(sys.executable).parent}",
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=30,
    )
    lines = [line for line in dry_run.stdout.splitlines() if "-m course_utils lab" in line]
    assert len(lines) == 1, (
        f"expected one `course_utils lab` line in `make -n lab`:\n{dry_run.stdout}"
    )
    cli = subprocess.run(
        [*shlex.split(lines[0]), "--dry-run"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    )
    commands = [
        line.removeprefix("$ ") for line in cli.stdout.splitlines() if line.startswith("$ ")
    ]
    assert len(commands) == 1, f"expected one command from `lab --dry-run`:\n{cli.stdout}"
    return shlex.split(commands[0])


def _get_json(url: str) -> Any:
    """Returns the JSON that ``url`` answers with (urllib errors propagate)."""
    with urllib.request.urlopen(url, timeout=5) as response:
        return json.load(response)


def _wait_for_contents(url: str, server: subprocess.Popen[bytes], timeout: float) -> Any:
    """Polls the contents API until it answers.

    Args:
        url: The ``/api/contents`` address, token included.
        server: The server process; the wait stops early if it exits.
        timeout: Seconds to wait at most.

    Returns:
        The answer's JSON.
    """
    deadline = time.monotonic() + timeout
    while True:
        assert server.poll() is None, f"jupyter lab exited early with code {server.returncode}"
        try:
            return _get_json(url)
        except (urllib.error.URLError, ConnectionError, TimeoutError):
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def test_make_lab_serves_the_course_folders(tmp_path: Path) -> None:
    """`make lab`'s jupyter serves notebooks/, solutions/ and course_utils/, then stops.

    As root (containers, CI) this passes only if the command line adds ``--allow-root``."""
    for folder in ("notebooks", "solutions", "course_utils"):
        assert (ROOT / folder).is_dir(), f"{folder}/ is missing from the repository"
    port = free_port()
    token = secrets.token_hex(16)
    command = [
        *_make_lab_command(port),
        "--ServerApp.ip=127.0.0.1",  # loopback only
        f"--IdentityProvider.token={token}",
        "--ServerApp.port_retries=0",  # fail rather than answer on another port
    ]
    log_path = tmp_path / "jupyter.log"
    env = {**os.environ, "JUPYTER_RUNTIME_DIR": str(tmp_path / "runtime")}
    with log_path.open("wb") as log:
        server = subprocess.Popen(
            command, cwd=ROOT, env=env, stdin=subprocess.DEVNULL, stdout=log, stderr=log
        )
        try:
            base = f"http://127.0.0.1:{port}/api/contents"
            try:
                listing = _wait_for_contents(f"{base}?token={token}", server, LAB_START_TIMEOUT_S)
            except (AssertionError, OSError) as error:
                pytest.fail(f"{error}\njupyter's log:\n{log_path.read_text(errors='replace')}")
            with pytest.raises(urllib.error.HTTPError) as refused:
                _get_json(f"{base}?token=wrong-{token}")
            refused.value.close()  # its response's socket, else unclosed until collected
            assert refused.value.code == 403, "the server must refuse a wrong token"
        finally:
            server.terminate()
            try:
                server.wait(timeout=LAB_STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                server.kill()
                server.wait(timeout=LAB_STOP_TIMEOUT_S)
                pytest.fail("jupyter lab did not stop within 30 s of SIGTERM")
    assert listing["type"] == "directory"
    entries = {entry["name"]: entry["type"] for entry in listing["content"]}
    for folder in ("notebooks", "solutions", "course_utils"):
        assert entries.get(folder) == "directory", f"{folder}/ not listed: {sorted(entries)}"
    assert server.returncode == 0, f"jupyter lab exited with {server.returncode} on SIGTERM"
