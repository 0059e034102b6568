"""The course's command line: ``python -m course_utils COMMAND``, the commands below.

- ``train --out DIR``: trains with the course defaults and writes ``DIR/settings.json``,
  ``DIR/checkpoint/`` (the last state), ``DIR/history.csv``, ``DIR/best_module/`` and
  ``DIR/policy.pt`` (the best network: the confirmed one of a solved run, else the best
  greedy evaluation's), ``DIR/learning_curve.png`` and ``DIR/agent.gif``, each written
  whole; every ``DQNSettings`` field is an option (``--lr 3e-4``, ``--no-dueling``; see
  ``--help``). Ctrl-C or SIGTERM ends training after the current iteration and still writes
  everything. ``--address HOST:PORT`` (or ``RAY_ADDRESS``) trains on that Ray cluster
  instead of a new local Ray. A folder that already holds a run is refused unless
  ``--overwrite`` (which removes that run's files first).
- ``train --resume DIR``: continues that run from its checkpoint (env-step counter and replay
  buffer included) with its settings; its ``history.csv`` goes on.

- ``tune --out DIR``: notebook 06's Ray Tune sweep, a grid over one setting (``--setting lr
  --values 5e-4 2.3e-3``) and seeds (``--seeds 0 1``) with the other settings as for
  ``train``; writes Tune's experiment to ``DIR/sweep/`` and the table to
  ``DIR/results.csv``, and evaluates the best trial's checkpoint.
- ``evaluate --policy DIR/policy.pt``: plays greedy episodes with the exported policy on the
  env it was trained on (recorded in the file; ``--env-id`` plays another env with the same
  observations), on torch alone (Ray is not imported).
- ``doctor``: checks this machine for the course.
- ``inspect-env ID_OR_MODULE:CLASS``: will my env work? Per observation key, the branch the
  course's dict encoder builds or why it refuses and the way out; bytes per transition in
  replay; RLlib's default; ``check_env``; the action space for DQN and PPO. ``--train
  STEPS`` then trains, exports ``--out``'s ``policy.pt`` and acts with it in a new process
  without Ray (:mod:`course_utils.inspect_env`).
- ``progress``: which exercises this learner's checkers passed, per notebook (from
  ``notebooks/course_progress.json``, or ``--file``); ``--collect DIR...`` counts a room's
  copied progress files per exercise: passed, wrong, not done, not reached.
- ``lab`` and ``test``: what ``make lab`` and ``make test`` run, for a machine without
  ``make`` (Windows): JupyterLab on the current folder, and ruff plus pytest in fast mode.
  ``--dry-run`` prints the commands instead.

Input that cannot work (bad settings, a folder that cannot be written, a damaged run folder or
one of another course version) is refused with one line, before Ray starts.
"""

from __future__ import annotations

import argparse
import functools
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from course_utils.evaluation import EvaluationResult

FINAL_EVAL_SEED = 0
"""Seed of the first episode of the final evaluation (``evaluate``'s default too)."""

FINAL_EVAL_EPISODES = 100
"""Episodes of the final evaluation: Gymnasium's CartPole-v1 is solved by a mean of at least
475 over 100 consecutive episodes."""

RUN_MARKERS = ("settings.json", "checkpoint")
"""What makes a folder hold a run (``run.SETTINGS_FILE``, ``training.CHECKPOINT_DIR``):
``train --out`` refuses such a folder without ``--overwrite``."""

RUN_FILES = (
    *RUN_MARKERS,
    "history.csv",
    "best_module",
    "policy.pt",
    "learning_curve.png",
    "agent.gif",
)
"""The files ``train --out`` writes, which ``--overwrite`` removes first."""

LAB_PORT = 8888
"""JupyterLab's port, as the Makefile's ``LAB_PORT``."""


def non_negative_int(text: str) -> int:
    """argparse type: an integer >= 0."""
    value = int(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def add_address_argument(parser: argparse.ArgumentParser) -> None:
    """``--address HOST:PORT``: the Ray cluster to run on (default: ``RAY_ADDRESS``, else a
    new local Ray)."""
    parser.add_argument(
        "--address",
        metavar="HOST:PORT",
        help="a running Ray cluster's head, e.g. 127.0.0.1:6379 (default: $RAY_ADDRESS if set, "
        "else a new local Ray with 2 CPUs)",
    )


def build_parser(*, train_settings: bool = True) -> argparse.ArgumentParser:
    """The parser of the sub-commands.

    ``train_settings`` gives ``train`` and ``tune`` their ``--fast`` and one option per
    ``DQNSettings`` field (``tune`` all but ``seed``, which its ``--seeds`` sweeps).
    ``DQNSettings`` is in ``course_utils.training``, which imports Ray, so :func:`main` adds
    them only for those commands: ``evaluate`` must run without Ray.
    """
    parser = argparse.ArgumentParser(
        prog="python -m course_utils", description=__doc__.split("\n")[0]
    )
    commands = parser.add_subparsers(dest="command", required=True)

    train = commands.add_parser("train", help="train DQN and write the run's artifacts")
    where = train.add_mutually_exclusive_group(required=True)
    where.add_argument("--out", type=Path, help="output folder of a new run")
    where.add_argument(
        "--resume", type=Path, metavar="DIR", help="continue the run in DIR (an earlier --out)"
    )
    train.add_argument(
        "--overwrite",
        action="store_true",
        help="with --out: replace the run already in that folder (its "
        + ", ".join(RUN_FILES)
        + " are removed first)",
    )
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    add_address_argument(train)

    tune = commands.add_parser(
        "tune",
        help="a Ray Tune sweep: a grid over one setting and seeds",
        # No abbreviations: --seed (a setting, not offered here) must not mean --seeds.
        allow_abbrev=False,
    )
    tune.add_argument("--out", type=Path, required=True, help="output folder of the sweep")
    tune.add_argument(
        "--setting", default="lr", help="the DQNSettings field to sweep (default: lr)"
    )
    tune.add_argument(
        "--values",
        nargs="+",
        metavar="V",
        help="its values, 2-4 of them (default for lr: 5e-4 2.3e-3)",
    )
    tune.add_argument(
        "--seeds",
        nargs="+",
        type=non_negative_int,
        default=[0, 1],
        metavar="SEED",
        help="seeds to run every value with (default: 0 1)",
    )
    tune.add_argument(
        "--max-concurrent-trials",
        type=positive_int,
        default=2,
        metavar="N",
        help="trials at a time, one CPU each (default: 2)",
    )
    tune.add_argument("--quiet", action="store_true", help="no Tune progress tables")
    add_address_argument(tune)
    if train_settings:
        from course_utils.settings import FAST_ENV_VAR, add_settings_arguments
        from course_utils.training import FAST_DQN, DQNSettings

        for command, exclude in ((train, ()), (tune, ("seed",))):
            command.add_argument(
                "--fast", action="store_true", help=f"fast-mode budgets (as {FAST_ENV_VAR}=1)"
            )
            add_settings_arguments(command, DQNSettings, exclude=exclude, fast_overrides=FAST_DQN)

    evaluate = commands.add_parser("evaluate", help="greedy episodes of an exported policy")
    evaluate.add_argument("--policy", type=Path, required=True, help="a policy.pt from train")
    evaluate.add_argument("--episodes", type=positive_int, default=FINAL_EVAL_EPISODES)
    evaluate.add_argument("--seed", type=non_negative_int, default=FINAL_EVAL_SEED)
    evaluate.add_argument(
        "--env-id",
        metavar="ID",
        help="the Gymnasium env to play (default: the one the policy was trained on, recorded "
        "in policy.pt)",
    )

    commands.add_parser("doctor", help="check this machine for the course")

    inspect = commands.add_parser(
        "inspect-env",
        help="will my env work? what the course's encoder and RLlib make of it, key by key",
    )
    inspect.add_argument(
        "env",
        metavar="ID_OR_MODULE:CLASS",
        help="a Gymnasium id (CartPoleWithCamera-v1), MODULE:ID (an id that importing MODULE "
        "registers, e.g. minigrid:MiniGrid-Empty-5x5-v0) or MODULE:CLASS (a gymnasium.Env "
        "subclass, made with no arguments). MODULE is imported, so its code runs: you name it "
        "here on purpose. A policy.pt never makes its reader import a module (its env id may "
        "not have a 'module:' prefix), since anyone may hand one on",
    )
    inspect.add_argument(
        "--algo",
        choices=("dqn", "ppo"),
        default="dqn",
        help="whose default widths size the encoder, and what --train trains (default: dqn)",
    )
    inspect.add_argument(
        "--train",
        type=positive_int,
        metavar="STEPS",
        help="then train this many env steps with the course's loop, export policy.pt and act "
        "with it in a new process without Ray",
    )
    inspect.add_argument(
        "--target-return",
        type=float,
        metavar="R",
        help="with --train: the greedy mean return that ends the run early (default: the "
        "env's reward_threshold)",
    )
    inspect.add_argument(
        "--out",
        type=Path,
        default=Path("runs/inspect-env"),
        help="with --train: the folder of policy.pt (default: runs/inspect-env)",
    )
    inspect.add_argument(
        "--overwrite", action="store_true", help="with --train: replace --out's policy.pt"
    )

    progress = commands.add_parser(
        "progress", help="exercises passed: this learner's, or a room's collected files"
    )
    source = progress.add_mutually_exclusive_group()
    source.add_argument(
        "--file",
        type=Path,
        metavar="PATH",
        help="the progress file to show (default: $COURSE_PROGRESS_FILE if set, else "
        "notebooks/course_progress.json)",
    )
    source.add_argument(
        "--collect",
        type=Path,
        nargs="+",
        metavar="DIR",
        help="folders (or files) of learners' copied progress files, one file per learner, "
        "any names",
    )

    lab = commands.add_parser("lab", help="open the course in JupyterLab (as `make lab`)")
    lab.add_argument("--port", type=positive_int, default=LAB_PORT, help="default: 8888")
    test = commands.add_parser(
        "test", help="ruff, then pytest in fast mode (as `make test`; run it in the course folder)"
    )
    for command in (lab, test):
        command.add_argument("--dry-run", action="store_true", help="print the commands only")
    return parser


def check_writable(folder: Path, option: str) -> None:
    """Creates ``folder`` if needed and writes a file into it, before Ray starts; ValueError
    naming the option and the reason if that fails (a read-only disk, ``/proc``, a file's
    name)."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".course-write-test-"):
            pass
    except OSError as error:
        raise ValueError(
            f"{option} {folder}: cannot write there ({error.strerror}: {error.filename}). "
            "Fix: give a folder you can write to, e.g. --out runs/first."
        ) from None


def check_new_run_folder(out: Path, *, overwrite: bool) -> None:
    """Refuses an ``--out`` folder that holds a run unless ``overwrite``; with it, removes that
    run's files (:data:`RUN_FILES`, nothing else), so the new run's files are never mixed
    with the old one's."""
    found = [name for name in RUN_MARKERS if (out / name).exists()]
    if not found:
        return
    if not overwrite:
        raise ValueError(
            f"--out {out} already holds a run ({', '.join(found)}): training would replace it. "
            f"Fix: --resume {out} continues it, --overwrite replaces it, or give another --out "
            "folder."
        )
    for name in RUN_FILES:
        path = out / name
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


def print_evaluation(evaluation: EvaluationResult) -> None:
    """Prints the one line both commands end with (tests compare train's and evaluate's)."""
    print(
        f"Greedy evaluation over {len(evaluation.returns)} episodes: mean return "
        f"{evaluation.mean_return:.1f} (std {evaluation.std_return:.1f})"
    )


def command_train(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """Trains (or resumes), exports and evaluates; writes the run's files into its folder.

    ``parser`` reports settings that break a ``DQNSettings`` rule, or settings given with
    ``--resume``, as a usage error.
    """
    import gymnasium as gym

    from course_utils import training
    from course_utils.deployment import export_policy, load_policy
    from course_utils.evaluation import run_greedy_episodes
    from course_utils.files import written_whole
    from course_utils.plotting import plot_learning_curve
    from course_utils.ray_session import ray_session
    from course_utils.rendering import record_episode, save_gif
    from course_utils.run import SETTINGS_FILE, hold_signals, summary_line
    from course_utils.settings import FAST_ENV_VAR, setting_values, settings_from_args

    if args.fast:
        os.environ[FAST_ENV_VAR] = "1"
    # Every check that needs no Ray comes first: starting Ray takes seconds.
    if args.resume is not None:
        given = sorted(setting_values(training.DQNSettings, vars(args)))
        if given or args.fast or args.overwrite:
            parser.error(
                f"--resume continues a run with the settings it started with "
                f"({args.resume / SETTINGS_FILE}); drop "
                f"{given or ['--overwrite' if args.overwrite else '--fast']}."
            )
        out: Path = args.resume
        training.read_run(out)
        check_writable(out, "--resume")
    else:
        settings = settings_from_args(training.DQNSettings, args, parser, training.FAST_DQN)
        out = args.out
        check_new_run_folder(out, overwrite=args.overwrite)
        check_writable(out, "--out")
    with ray_session(address=args.address):
        if args.resume is not None:
            result = training.resume(out, progress=not args.quiet)
        else:
            result = training.train(settings, out_dir=out, progress=not args.quiet)
        settings = result.settings
        with hold_signals():  # A Ctrl-C now waits until policy.pt is whole.
            # policy.pt is the best network: its weights (best_module/, which this run
            # wrote) loaded into the module, which is the last network otherwise.
            module = result.algo.get_module()
            if result.best_module is not None:
                module.restore_from_path(result.best_module)
            policy_path = export_policy(module, out / "policy.pt", env_id=settings.env_id)
        result.algo.stop()
    figure = plot_learning_curve(result.history, target=settings.target())
    with written_whole(out / "learning_curve.png") as temporary:
        figure.savefig(temporary, dpi=100)
    policy = load_policy(policy_path)
    env = gym.make(settings.env_id, render_mode="rgb_array")
    episode = record_episode(env, policy.act, seed=FINAL_EVAL_SEED)
    env.close()
    save_gif(episode.frames, out / "agent.gif")
    evaluation = run_greedy_episodes(
        policy, episodes=FINAL_EVAL_EPISODES, seed=FINAL_EVAL_SEED, env_id=settings.env_id
    )
    if args.quiet:  # Otherwise train() has printed this line under its progress bar.
        print(summary_line(result))
    which = "the confirmed network" if result.solved else "the best greedy evaluation's network"
    print(
        f"Wrote {out}/: settings.json, checkpoint/ (the last state, for --resume), history.csv, "
        f"best_module/ and policy.pt ({which}), learning_curve.png, agent.gif"
    )
    print_evaluation(evaluation)
    return 0


def sweep_values(
    args: argparse.Namespace, parser: argparse.ArgumentParser
) -> tuple[str, list[float | int]]:
    """The swept setting and its values from ``tune``'s options, each of the field's type.

    ``parser`` reports a setting that cannot be swept, values of the wrong type or number,
    and a setting given both as an option and as ``--setting``, as usage errors.
    """
    from typing import get_type_hints

    from course_utils.settings import setting_values
    from course_utils.training import DQNSettings
    from course_utils.tuning import DEFAULT_SETTING, DEFAULT_VALUES, SWEEPABLE

    setting = args.setting
    if setting not in SWEEPABLE:
        parser.error(f"--setting {setting}: cannot be swept; choose one of {sorted(SWEEPABLE)}")
    if setting in setting_values(DQNSettings, vars(args)):
        parser.error(f"--{setting.replace('_', '-')} and --setting {setting}: give one of them")
    if args.values is None:
        if setting != DEFAULT_SETTING:
            parser.error(f"--setting {setting} needs --values")
        return setting, list(DEFAULT_VALUES)
    convert = get_type_hints(DQNSettings)[setting]
    try:
        values = [convert(text) for text in args.values]
    except ValueError:
        parser.error(f"--values: {setting} takes {convert.__name__} values, got {args.values}")
    if not 2 <= len(set(values)) == len(values) <= 4:
        parser.error(f"--values: give 2-4 different values, got {args.values}")
    return setting, values


def command_tune(args: argparse.Namespace, parser: argparse.ArgumentParser) -> int:
    """Runs the sweep, writes its table, evaluates the best trial's checkpoint."""
    from course_utils import tuning
    from course_utils.evaluation import evaluate_module
    from course_utils.ray_session import ray_session
    from course_utils.settings import FAST_ENV_VAR, setting_values
    from course_utils.training import DQNSettings

    if args.fast:
        os.environ[FAST_ENV_VAR] = "1"
    setting, values = sweep_values(args, parser)
    try:
        settings = tuning.sweep_settings(**setting_values(DQNSettings, vars(args)))
    except ValueError as error:
        parser.error(str(error))
    if len(set(args.seeds)) != len(args.seeds):
        parser.error(f"--seeds: give different seeds, got {args.seeds}")
    config = tuning.grid_config(settings, setting=setting, values=values, seeds=args.seeds)
    out: Path = args.out
    check_writable(out, "--out")
    with ray_session(address=args.address):
        grid = tuning.run_sweep(
            config,
            settings=settings,
            storage_path=out,
            max_concurrent_trials=args.max_concurrent_trials,
            quiet=args.quiet,
        )
    table = tuning.results_table(grid, setting, settings)
    table.to_csv(out / "results.csv", index=False)
    print(table.to_string(index=False))
    best = grid.get_best_result()
    key = tuning.SWEEPABLE[setting]
    print(
        f"Best trial: {setting}={best.config[key]:g}, seed {best.config['seed']}, last greedy "
        f"evaluation {best.metrics_dataframe[tuning.EVAL_RETURN].iloc[-1]:.1f}; "
        f"checkpoint {Path(best.checkpoint.path).relative_to(out.resolve())}"
    )
    print(f"Wrote {out}/: {tuning.SWEEP_NAME}/ (Tune's experiment), results.csv")
    module = tuning.load_trial_module(best)
    print_evaluation(evaluate_module(module, episodes=FINAL_EVAL_EPISODES, seed=FINAL_EVAL_SEED))
    return 0


def command_evaluate(args: argparse.Namespace) -> int:
    """Greedy evaluation of an exported policy file on its env (or ``--env-id``), without Ray.

    The env is checked to give the policy's observations before any episode starts.
    """
    from course_utils.deployment import checked_env_id, load_policy
    from course_utils.evaluation import run_greedy_episodes

    policy = load_policy(args.policy)
    env_id = checked_env_id(policy, args.env_id)
    print(f"Playing {args.policy} on {env_id}")
    evaluation = run_greedy_episodes(policy, episodes=args.episodes, seed=args.seed, env_id=env_id)
    print_evaluation(evaluation)
    return 0


def command_doctor(args: argparse.Namespace) -> int:
    """Prints the doctor's table; non-zero exit if a check failed."""
    from course_utils.doctor import format_table, run_checks

    results = run_checks()
    print(format_table(results))
    return 0 if all(result.passed for result in results) else 1


def command_inspect_env(args: argparse.Namespace) -> int:
    """Prints what the course and RLlib make of the env; with ``--train``, trains, exports
    and acts with ``policy.pt`` without Ray. Every check that needs no Ray comes first."""
    from course_utils import inspect_env

    if args.train is None and (args.target_return is not None or args.overwrite):
        raise ValueError("--target-return and --overwrite go with --train STEPS. Fix: add it.")
    target = inspect_env.resolve_target(args.env)
    report = inspect_env.inspect_env(target, algorithm=args.algo)
    print(inspect_env.format_report(report), flush=True)
    if args.train is None:
        return 0
    settings = inspect_env.train_settings(
        report, steps=args.train, target_return=args.target_return
    )
    out: Path = args.out
    if (out / "policy.pt").exists() and not args.overwrite:
        raise ValueError(
            f"--out {out} already holds a policy.pt. Fix: --overwrite replaces it, or give "
            "another --out folder."
        )
    check_writable(out, "--out")
    from course_utils.ray_session import ray_session

    print(f"\nTraining {args.algo.upper()} for {args.train:,} env steps", flush=True)
    with ray_session():
        _, policy_path = inspect_env.train_and_export(settings, out)
    print(f"Wrote {policy_path} (the last network)")
    print(inspect_env.act_without_ray(target, policy_path))
    return 0


def command_progress(args: argparse.Namespace) -> int:
    """Prints one learner's progress, or a room's collected from copied files."""
    from course_utils import progress

    exercises = progress.course_exercises()
    if args.collect:
        files = progress.progress_files(args.collect)
        print(progress.room_report(files, exercises))
    else:
        print(progress.learner_report(args.file or progress.default_learner_file(), exercises))
    return 0


def lab_command(port: int) -> list[str]:
    """JupyterLab on the current folder with this Python (``make lab`` runs ``lab``)."""
    command = [sys.executable, "-m", "jupyterlab", "--notebook-dir=.", f"--port={port}"]
    command.append("--ServerApp.open_browser=False")
    # Jupyter refuses to run as root (containers, CI) unless told.
    if getattr(os, "geteuid", lambda: None)() == 0:
        command.append("--allow-root")
    return command


TEST_WORKERS = 3
"""pytest processes ``test`` runs the suite in (pytest-xdist's ``-n``), each given whole files
(``--dist loadfile``: a notebook's cells share one kernel, a module's fixtures one Ray) in the
order tests/conftest.py puts them, the learning tests' files first (``--no-loadscope-reorder``:
pytest-xdist would order the files by their number of tests). Three on the course's 2-core
machine, not one per core: much of the suite waits rather than computes (Ray's start and
shutdown wait for its processes; new actors and interpreters import Ray, RLlib and torch),
and a third worker fills those waits (``benchmarks/make_test_durations.json`` records how
busy the cores were)."""


PYTEST_WORKER_OPTIONS = ("-n", str(TEST_WORKERS), "--dist", "loadfile", "--no-loadscope-reorder")
"""pytest-xdist's options for :data:`TEST_WORKERS`, as ``test`` gives them to pytest."""


def suite_commands() -> list[list[str]]:
    """The suite's commands with this Python (``make test`` runs ``test``, which gives
    pytest ``COURSE_FAST=1`` and :data:`TEST_WORKERS` worker processes)."""
    return [
        [sys.executable, "-m", "ruff", "check", "."],
        [sys.executable, "-m", "ruff", "format", "--check", "."],
        [sys.executable, "-m", "pytest", *PYTEST_WORKER_OPTIONS],
    ]


def run_commands(commands: list[list[str]], *, dry_run: bool, env: dict | None = None) -> int:
    """Runs the commands one after another; returns the first failing one's exit status, or 0.

    While one runs, SIGTERM to this process becomes an exit, and leaving stops the command
    (also on Ctrl-C), so that no JupyterLab is left behind.
    """
    import shlex
    import signal
    import subprocess

    for command in commands:
        print("$", shlex.join(command), flush=True)
        if dry_run:
            continue
        previous = signal.signal(signal.SIGTERM, lambda signum, _: sys.exit(128 + signum))
        process = subprocess.Popen(command, env=env)
        try:
            status = process.wait()
        finally:
            if process.poll() is None:
                process.terminate()
                process.wait()
            signal.signal(signal.SIGTERM, previous)
        if status != 0:
            return status
    return 0


def command_lab(args: argparse.Namespace) -> int:
    """Starts JupyterLab (``make lab`` calls this); returns when it stops (Ctrl-C)."""
    try:
        return run_commands([lab_command(args.port)], dry_run=args.dry_run)
    except KeyboardInterrupt:  # Ctrl-C stops JupyterLab; no traceback for it.
        return 0


def command_test(args: argparse.Namespace) -> int:
    """Runs ruff and pytest in fast mode (``make test`` calls this); non-zero if one fails."""
    from course_utils.settings import FAST_ENV_VAR

    env = {**os.environ, FAST_ENV_VAR: "1"}
    return run_commands(suite_commands(), dry_run=args.dry_run, env=env)


def main(argv: list[str] | None = None) -> int:
    """Runs the command line; user errors print one clear line and exit with status 2."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(train_settings=argv[:1] in (["train"], ["tune"]))
    args = parser.parse_args(argv)
    commands = {
        "train": functools.partial(command_train, parser=parser),
        "tune": functools.partial(command_tune, parser=parser),
        "evaluate": command_evaluate,
        "doctor": command_doctor,
        "inspect-env": command_inspect_env,
        "progress": command_progress,
        "lab": command_lab,
        "test": command_test,
    }
    from course_utils.files import DiskFullError

    try:
        return commands[args.command](args)
    except DiskFullError as error:  # What is intact and what to do: the message says it.
        parser.exit(1, f"error: {error.strerror}\n")
    except (FileNotFoundError, ValueError) as error:
        parser.exit(2, f"error: {error}\n")


if __name__ == "__main__":
    sys.exit(main())
