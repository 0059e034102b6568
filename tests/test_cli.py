"""The command line: train writes its five artifacts, evaluate agrees, doctor passes, errors."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pandas as pd
import pytest
import torch
from helpers import exported_policy_file, sampled_observations
from ray.rllib.core.rl_module.rl_module import RLModule

from course_utils import camera_env
from course_utils.__main__ import build_parser, main
from course_utils.deployment import export_policy, load_policy
from course_utils.envs import ENV_ID
from course_utils.evaluation import module_q_values, run_greedy_episodes
from course_utils.settings import setting_docs, settings_from_args
from course_utils.training import FAST_DQN, DQNSettings, build_module, default_settings

REPO = Path(__file__).resolve().parents[1]

MEAN_RETURN = re.compile(r"Greedy evaluation over \d+ episodes: mean return ([0-9.]+)")
"""The final evaluation line of train and evaluate (not train's "best greedy mean return")."""


def run_cli(*args: str) -> subprocess.CompletedProcess:
    """Runs ``python -m course_utils ARGS`` in a fresh interpreter, as a learner would."""
    return subprocess.run(
        [sys.executable, "-m", "course_utils", *args], capture_output=True, text=True, timeout=600
    )


@pytest.fixture(scope="module")
def trained_run(tmp_path_factory):
    """One fast-mode ``train`` run (budgets of seconds) shared by the tests below."""
    out = tmp_path_factory.mktemp("cli") / "run"
    completed = run_cli("train", "--out", str(out), "--fast", "--quiet", "--seed", "1")
    assert completed.returncode == 0, completed.stderr[-3000:]
    return out, completed.stdout


def test_train_writes_the_five_artifacts(trained_run):
    """checkpoint/, policy.pt, history.csv, learning_curve.png and agent.gif all exist and
    are what they claim to be."""
    out, stdout = trained_run
    assert (out / "checkpoint" / "rllib_checkpoint.json").is_file()
    load_policy(out / "policy.pt")
    history = pd.read_csv(out / "history.csv")
    assert {"iteration", "env_steps", "episode_return_mean", "eval_return_mean"} <= set(history)
    assert history["env_steps"].iloc[-1] >= 1_500  # the fast-mode budget
    assert (out / "learning_curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    gif = iio.imread(out / "agent.gif", index=None)
    assert gif.ndim == 4 and gif.shape[-1] in (3, 4) and len(gif) >= 2
    assert "Greedy evaluation over 100 episodes" in stdout


def test_train_ships_the_best_network_and_keeps_the_last_state(trained_run):
    """policy.pt is the network of best_module/ (the confirmed one if this fast run solved,
    else the best greedy evaluation's), and the output says which network it is."""
    out, stdout = trained_run
    best = RLModule.from_checkpoint(str(out / "best_module"))
    observations = sampled_observations(64, seed=5)
    shipped = load_policy(out / "policy.pt").q_values(observations)
    assert np.allclose(shipped, module_q_values(best, observations), atol=1e-6)
    which = "the confirmed network" if " solved " in stdout else "the best greedy evaluation's"
    assert f"policy.pt ({which}" in stdout
    assert "checkpoint/ (the last state, for --resume)" in stdout


def test_evaluate_agrees_with_train_final_evaluation(trained_run):
    """``evaluate`` on train's policy.pt, same seed and 100 episodes, prints the same mean."""
    out, train_stdout = trained_run
    completed = run_cli("evaluate", "--policy", str(out / "policy.pt"))
    assert completed.returncode == 0, completed.stderr
    assert MEAN_RETURN.search(completed.stdout).group(1) == MEAN_RETURN.search(train_stdout).group(
        1
    )


def test_evaluate_does_not_import_ray(tmp_path):
    """The evaluate command runs on torch alone: Ray is never imported."""
    path = exported_policy_file(tmp_path)
    code = (
        "import sys; sys.modules['ray'] = None; from course_utils.__main__ import main; "
        f"sys.exit(main(['evaluate', '--policy', {str(path)!r}, '--episodes', '3']))"
    )
    completed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert completed.returncode == 0, completed.stderr
    assert 1 <= float(MEAN_RETURN.search(completed.stdout).group(1)) <= 500


@pytest.fixture(scope="module")
def camera_policy(tmp_path_factory) -> Path:
    """policy.pt of an untrained camera-env DQN module (built without Ray)."""
    module = build_module(DQNSettings(env_id=camera_env.ENV_ID))
    folder = tmp_path_factory.mktemp("camera")
    return export_policy(module, folder / "policy.pt", env_id=camera_env.ENV_ID)


def test_evaluate_plays_a_camera_policy_on_the_camera_env_without_ray(camera_policy):
    """``evaluate`` plays the env the file records (before, the dict CartPole: "observations
    lacks the key(s) ['camera', ...]"), Ray never imported; its mean is that of the same
    episodes played here on the camera env."""
    code = (
        "import sys; sys.modules['ray'] = None; from course_utils.__main__ import main; "
        f"sys.exit(main(['evaluate', '--policy', {str(camera_policy)!r}, '--episodes', '3']))"
    )
    completed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert completed.returncode == 0, completed.stderr
    assert f"Playing {camera_policy} on {camera_env.ENV_ID}" in completed.stdout
    played = run_greedy_episodes(
        load_policy(camera_policy), episodes=3, seed=0, env_id=camera_env.ENV_ID
    )
    assert float(MEAN_RETURN.search(completed.stdout).group(1)) == round(played.mean_return, 1)


def test_evaluate_on_an_env_of_other_observations_is_a_clear_error(camera_policy, capsys):
    """``--env-id`` of an env whose observations are not the policy's exits 2 before any
    episode, naming both envs."""
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "--policy", str(camera_policy), "--env-id", ENV_ID])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert f"The env {ENV_ID!r} (not {camera_env.ENV_ID!r}, the env it was exported for)" in err
    assert f"Fix: play it on {camera_env.ENV_ID!r}" in err


def test_evaluate_of_a_policy_without_its_env_says_export_it_again(tmp_path, capsys):
    """A policy.pt exported before the env id was recorded exits 2 with the fix."""
    path = exported_policy_file(tmp_path)
    with path.open("rb") as file:
        program = torch.export.load(file)
    metadata = dict(load_policy(path).metadata)
    del metadata["env_id"]
    with path.open("wb") as file:
        torch.export.save(program, file, extra_files={"metadata.json": json.dumps(metadata)})
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "--policy", str(path)])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "its metadata lacks ['env_id']" in err and "Export it again" in err


def test_missing_policy_is_a_clear_error(tmp_path, capsys):
    """A missing policy file exits with status 2 and says how to make one."""
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "--policy", str(tmp_path / "none.pt")])
    assert exit_info.value.code == 2
    assert "No policy file" in capsys.readouterr().err


def test_corrupt_policy_is_a_clear_error(tmp_path, capsys):
    """A file that is not a policy exits with status 2 and names the problem."""
    bad = tmp_path / "policy.pt"
    bad.write_text("definitely not a torch.export archive")
    with pytest.raises(SystemExit) as exit_info:
        main(["evaluate", "--policy", str(bad)])
    assert exit_info.value.code == 2
    assert "not a policy file" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["evaluate", "--policy", "p.pt", "--episodes", "-1"], "must be >= 1"),
        (["evaluate", "--policy", "p.pt", "--episodes", "0"], "must be >= 1"),
        (["train", "--out", "x", "--seed", "-3"], "must be >= 0"),
        (["train", "--out", "x", "--lr", "fast"], "argument --lr: invalid float value: 'fast'"),
        (["train", "--out", "x", "--lr", "0"], "DQNSettings.lr must be > 0, got 0.0"),
        (["train", "--out", "x", "--trunk-hiddens", "wide"], "invalid int value: 'wide'"),
        (["train", "--out", "x", "--trunk-hiddens", "0"], "trunk_hiddens must hold layer widths"),
        (["train", "--out", "x", "--grad-clip", "-1"], "DQNSettings.grad_clip must be > 0"),
        (["train", "--out", "x", "--learning-starts", "-5"], "learning_starts must be >= 0"),
        (["train", "--out", "x", "--epsilon-start", "0.01"], "epsilon_end <= epsilon_start"),
        (["train", "--out", "x", "--dueling=yes"], "ignored explicit argument 'yes'"),
        (["train", "--out", "x", "--learning-rate", "1e-3"], "unrecognized arguments"),
        (["train"], "--out"),
        (["fly"], "invalid choice"),
    ],
)
def test_bad_arguments_are_refused_by_the_parser(args, message, capsys):
    """Negative counts, values of the wrong type or against a DQNSettings rule, missing
    options and unknown commands exit 2 with a usage line."""
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.startswith("usage: python -m course_utils")


Setting = bool | int | float | str | tuple[int, ...]


def changed(value: Setting | None) -> Setting:
    """A valid value other than the default, of the same type (an env id: the camera env's;
    the target return, None by default: a number)."""
    if value is None:
        return 400.0
    if isinstance(value, str):
        return camera_env.ENV_ID
    if isinstance(value, bool):
        return not value
    if isinstance(value, tuple):
        return (*value, 7)
    return value + 1 if isinstance(value, int) else value / 2


def option(name: str, value: Setting) -> list[str]:
    """The command-line words that set the field ``name`` to ``value``."""
    flag = "--" + name.replace("_", "-")
    if isinstance(value, str):
        return [flag, value]
    if isinstance(value, bool):
        return [flag if value else "--no-" + flag[2:]]
    if isinstance(value, tuple):
        return [flag, *map(str, value)]
    return [flag, repr(value)]


def parse_train(*words: str) -> DQNSettings:
    """The settings ``python -m course_utils train --out x WORDS`` would train with."""
    parser = build_parser()
    args = parser.parse_args(["train", "--out", "x", *words])
    return settings_from_args(DQNSettings, args, parser, FAST_DQN)


def test_every_setting_is_an_option_that_round_trips():
    """Each DQNSettings field has a --field-name option; all of them set to non-default
    values on one command line give exactly those settings."""
    wanted = {field.name: changed(field.default) for field in dataclasses.fields(DQNSettings)}
    words = [word for name, value in wanted.items() for word in option(name, value)]
    assert dataclasses.asdict(parse_train(*words)) == wanted


def test_width_options_take_any_number_of_widths():
    """A tuple field takes several numbers, or none for an empty tuple."""
    settings = parse_train("--branch-hiddens", "8", "4", "--trunk-hiddens")
    assert settings.branch_hiddens == (8, 4)
    assert settings.trunk_hiddens == ()


@pytest.mark.parametrize("fast", ["0", "1"])
def test_options_not_given_keep_the_course_defaults(monkeypatch, fast):
    """Without options the command line trains with default_settings (fast budgets under
    COURSE_FAST=1); a given option wins over the fast budget."""
    monkeypatch.setenv("COURSE_FAST", fast)
    assert parse_train() == default_settings()
    assert parse_train("--max-env-steps", "7000") == default_settings(max_env_steps=7_000)


def test_train_help_lists_every_setting_with_its_docstring(capsys):
    """``train --help`` names every field's option and explains it with the field's docstring."""
    with pytest.raises(SystemExit) as exit_info:
        main(["train", "--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    unwrapped = "".join(out.split())  # argparse wraps lines, also after hyphens
    for name, doc in setting_docs(DQNSettings).items():
        assert f"--{name.replace('_', '-')} " in out, name
        assert "".join(doc.split()) in unwrapped, name


def test_doctor_passes_on_this_machine():
    """The doctor's table shows every check passing and exits 0."""
    completed = run_cli("doctor")
    assert completed.returncode == 0, completed.stdout + completed.stderr
    assert "5/5 checks passed" in completed.stdout
    for check in ("Python", "Pinned versions", "Ray start/stop", "Dict model forward", "Rendering"):
        assert re.search(rf"^{re.escape(check)}\s+PASS", completed.stdout, re.MULTILINE), check


def test_doctor_reports_a_failing_check(monkeypatch, capsys):
    """A failing check is listed as FAIL with its reason, the others still run, exit 1."""
    from course_utils import doctor

    def broken() -> str:
        raise AssertionError("pygame is missing; reinstall with make clean lab")

    monkeypatch.setitem(doctor.CHECKS, "Rendering", broken)
    monkeypatch.setitem(doctor.CHECKS, "Ray start/stop", lambda: "skipped in this test")
    assert main(["doctor"]) == 1
    output = capsys.readouterr().out
    assert re.search(r"^Rendering\s+FAIL.*pygame is missing", output, re.MULTILINE)
    assert re.search(r"^Python\s+PASS", output, re.MULTILINE)
    assert "4/5 checks passed; failed: Rendering" in output


# --- Clusters and sweeps (notebook 06) ------------------------------------------------------


class Reached(Exception):
    """Raised by the fake ray_session below: the command got as far as starting Ray."""


@pytest.mark.parametrize("command", ["train", "tune"])
def test_address_option_reaches_ray_session(command, monkeypatch, tmp_path):
    """``--address HOST:PORT`` is what the command passes to ray_session (no address: None,
    so ray_session falls back to RAY_ADDRESS or a new local Ray)."""
    from course_utils import ray_session as module

    addresses = []

    @contextlib.contextmanager
    def fake_session(*, address=None, **kwargs):
        addresses.append(address)
        raise Reached
        yield

    monkeypatch.setattr(module, "ray_session", fake_session)
    for words, expected in ((["--address", "127.0.0.1:6380"], "127.0.0.1:6380"), ([], None)):
        with pytest.raises(Reached):
            main([command, "--out", str(tmp_path / command), "--fast", *words])
        assert addresses.pop() == expected


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--setting", "trunk_hiddens", "--values", "8", "16"], "cannot be swept"),
        (["--setting", "seed", "--values", "0", "1"], "cannot be swept"),
        (["--setting", "n_step"], "--setting n_step needs --values"),
        (["--setting", "n_step", "--values", "1", "x"], "n_step takes int values"),
        (["--values", "1e-3"], "give 2-4 different values"),
        (["--values", "1e-3", "1e-3"], "give 2-4 different values"),
        (["--values", "1", "2", "3", "4", "5"], "give 2-4 different values"),
        (["--lr", "1e-3"], "--lr and --setting lr: give one of them"),
        (["--seed", "3"], "unrecognized arguments: --seed 3"),
        (["--seeds", "0", "0"], "give different seeds"),
        (["--seeds", "-1"], "must be >= 0"),
        (["--max-concurrent-trials", "0"], "must be >= 1"),
        (["--gamma", "0"], "DQNSettings.gamma must be in (0, 1]"),
        ([], "--out"),
    ],
)
def test_bad_tune_arguments_are_refused_by_the_parser(args, message, capsys, tmp_path):
    """A setting that cannot be swept, values of the wrong type or number, a setting given
    twice, repeated seeds and broken settings exit 2 with a usage line, before Ray starts."""
    out = [] if args == [] else ["--out", str(tmp_path / "sweep")]
    with pytest.raises(SystemExit) as exit_info:
        main(["tune", *out, *args])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert message in err
    assert err.startswith("usage: python -m course_utils")
    assert not (tmp_path / "sweep").exists()


def test_tune_values_take_the_fields_type(monkeypatch, tmp_path):
    """``--values`` are parsed as the swept field's type and reach the sweep's grid."""
    from course_utils import tuning

    grids = []

    def fake_grid_config(settings, *, setting, values, seeds):
        grids.append((setting, values, seeds, settings.max_env_steps))
        raise Reached

    monkeypatch.setattr(tuning, "grid_config", fake_grid_config)
    monkeypatch.setenv("COURSE_FAST", "0")
    words = ["tune", "--out", str(tmp_path), "--setting", "n_step", "--values", "1", "3"]
    with pytest.raises(Reached):
        main([*words, "--seeds", "4", "5"])
    with pytest.raises(Reached):
        main(["tune", "--out", str(tmp_path), "--max-env-steps", "2000"])
    assert grids == [
        ("n_step", [1, 3], [4, 5], tuning.SWEEP_MAX_ENV_STEPS),
        ("lr", list(tuning.DEFAULT_VALUES), [0, 1], 2_000),
    ]
    assert all(type(value) is int for value in grids[0][1])


# --- Without make (Windows): lab and test -------------------------------------------------


def makefile_recipe(target: str) -> list[str]:
    """The recipe lines of a Makefile target, as written (tabs stripped)."""
    lines = (REPO / "Makefile").read_text().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"{target}:"))
    recipe = []
    for line in lines[start + 1 :]:
        if not line.startswith("\t"):
            break
        recipe.append(line.strip())
    return recipe


@pytest.mark.parametrize(
    ("target", "command"),
    [
        ("lab", "$(BIN)/python -m course_utils lab --port $(LAB_PORT)"),
        ("test", "$(BIN)/python -m course_utils test"),
    ],
)
def test_make_lab_and_make_test_call_the_command_line(target, command):
    """The Makefile's lab and test recipes are the command line's lab and test: one source
    for what they run."""
    assert makefile_recipe(target) == [command]


def test_test_command_runs_ruff_then_pytest_in_fast_mode(monkeypatch, capsys):
    """``test`` runs ruff check, ruff format --check and pytest, in that order, with pytest
    in fast mode on ``TEST_WORKERS`` workers that take whole files; ``--dry-run`` prints
    them, one ``$`` line each."""
    from course_utils import __main__ as cli

    runs = []
    monkeypatch.setattr(cli, "run_commands", lambda commands, **kw: runs.append((commands, kw)))
    cli.main(["test"])
    ((commands, options),) = runs
    words = [command[2:] for command in commands]  # after "python -m"
    assert words == [
        ["ruff", "check", "."],
        ["ruff", "format", "--check", "."],
        ["pytest", "-n", str(cli.TEST_WORKERS), "--dist", "loadfile", "--no-loadscope-reorder"],
    ]
    assert all(command[:2] == [sys.executable, "-m"] for command in commands)
    assert options["env"]["COURSE_FAST"] == "1" and not options["dry_run"]
    monkeypatch.undo()
    assert main(["test", "--dry-run"]) == 0
    printed = capsys.readouterr().out.splitlines()
    assert [line.split(" -m ", 1)[1] for line in printed] == [" ".join(w) for w in words]


def test_lab_and_test_commands_import_neither_ray_nor_torch():
    """``lab`` and ``test`` start without Ray or torch: importing them fails here, and the
    commands still print what they run."""
    code = (
        "import sys; sys.modules['ray'] = None; sys.modules['torch'] = None; "
        "from course_utils.__main__ import main; "
        "assert main(['test', '--dry-run']) == 0; assert main(['lab', '--dry-run']) == 0"
    )
    completed = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert completed.returncode == 0, completed.stderr
    assert "-m pytest" in completed.stdout and "-m jupyterlab" in completed.stdout


def test_run_commands_stops_at_the_first_failure(capsys):
    """A failing command's status is returned and the commands after it do not run."""
    from course_utils.__main__ import run_commands

    fail = [sys.executable, "-c", "raise SystemExit(3)"]
    never = [sys.executable, "-c", "print('should not run')"]
    assert run_commands([fail, never], dry_run=False) == 3
    assert "should not run" not in capsys.readouterr().out


def test_lab_command_serves_the_current_folder_without_a_browser(monkeypatch):
    """``lab`` gives JupyterLab the current folder, the port, no browser, and --allow-root
    only as root (Jupyter refuses root unless told)."""
    from course_utils.__main__ import lab_command

    options = ["--notebook-dir=.", "--port=8888", "--ServerApp.open_browser=False"]
    monkeypatch.setattr(os, "geteuid", lambda: 1000)
    assert lab_command(8888) == [sys.executable, "-m", "jupyterlab", *options]
    monkeypatch.setattr(os, "geteuid", lambda: 0)
    assert lab_command(8888) == [sys.executable, "-m", "jupyterlab", *options, "--allow-root"]


def test_lab_serves_the_current_folder(tmp_path):
    """``lab --port N`` starts JupyterLab as make lab does, on the folder it runs in, and
    stopping it (SIGTERM) stops JupyterLab."""
    import json
    import socket
    import time
    import urllib.request

    import psutil

    (tmp_path / "hello.ipynb").write_text(
        '{"cells": [], "metadata": {}, "nbformat": 4, "nbformat_minor": 5}'
    )
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    token = "course-cli-test"
    server = subprocess.Popen(
        [sys.executable, "-m", "course_utils", "lab", "--port", str(port)],
        cwd=tmp_path,
        env={**os.environ, "JUPYTER_TOKEN": token},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        request = urllib.request.Request(
            f"http://localhost:{port}/api/contents", headers={"Authorization": f"token {token}"}
        )
        deadline = time.monotonic() + 120
        while True:
            assert server.poll() is None, "JupyterLab exited"
            try:
                with urllib.request.urlopen(request, timeout=10) as response:
                    listing = json.load(response)
                break
            except OSError:
                assert time.monotonic() < deadline, "JupyterLab did not answer in 120 s"
                time.sleep(0.5)
        assert [item["name"] for item in listing["content"]] == ["hello.ipynb"]
        jupyterlab = psutil.Process(server.pid).children(recursive=True)
    finally:
        server.terminate()
        server.wait(timeout=60)
    # Stopping the command stops the JupyterLab it started: nothing is left running.
    assert jupyterlab, "expected the JupyterLab process below the command"
    _, alive = psutil.wait_procs(jupyterlab, timeout=60)
    assert not alive, [process.cmdline() for process in alive]
