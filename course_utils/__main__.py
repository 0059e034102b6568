"""The course's command line: ``python -m course_utils train|evaluate|doctor``.

- ``train --out DIR``: trains with the course defaults and writes ``DIR/settings.json``,
  ``DIR/checkpoint/``, ``DIR/history.csv``, ``DIR/policy.pt``, ``DIR/learning_curve.png`` and
  ``DIR/agent.gif``; every ``DQNSettings`` field is an option (``--lr 3e-4``,
  ``--no-dueling``; see ``--help``). Ctrl-C or SIGTERM ends training after the current
  iteration and still writes everything.
- ``train --resume DIR``: continues that run from its checkpoint (env-step counter and replay
  buffer included) with its settings; its ``history.csv`` goes on.
- ``evaluate --policy DIR/policy.pt``: plays greedy episodes with the exported policy, on torch
  alone (Ray is not imported).
- ``doctor``: checks this machine for the course.
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from course_utils.evaluation import EvaluationResult

FINAL_EVAL_SEED = 0
"""Seed of the first episode of the final evaluation (``evaluate``'s default too)."""

FINAL_EVAL_EPISODES = 20
"""Episodes of the final evaluation: CartPole-v1's "solved" is a mean over this many."""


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


def build_parser(*, train_settings: bool = True) -> argparse.ArgumentParser:
    """The parser of the three sub-commands.

    Args:
        train_settings: Give ``train`` its ``--fast`` and one option per ``DQNSettings`` field.
            They come from ``course_utils.training``, which imports Ray, so :func:`main` adds
            them only for the train command: ``evaluate`` must run without Ray.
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
    train.add_argument("--quiet", action="store_true", help="no progress bar")
    if train_settings:
        from course_utils.training import FAST_ENV_VAR, add_settings_arguments

        train.add_argument(
            "--fast", action="store_true", help=f"fast-mode budgets (as {FAST_ENV_VAR}=1)"
        )
        add_settings_arguments(train)

    evaluate = commands.add_parser("evaluate", help="greedy episodes of an exported policy")
    evaluate.add_argument("--policy", type=Path, required=True, help="a policy.pt from train")
    evaluate.add_argument("--episodes", type=positive_int, default=FINAL_EVAL_EPISODES)
    evaluate.add_argument("--seed", type=non_negative_int, default=FINAL_EVAL_SEED)

    commands.add_parser("doctor", help="check this machine for the course")
    return parser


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
    from course_utils.envs import ENV_ID, dict_observation_space
    from course_utils.evaluation import export_policy, load_policy, run_greedy_episodes
    from course_utils.plotting import plot_learning_curve
    from course_utils.ray_session import ray_session
    from course_utils.rendering import record_episode, save_gif

    if args.fast:
        os.environ[training.FAST_ENV_VAR] = "1"
    if args.resume is not None:
        given = sorted(training.setting_values(vars(args)))
        if given or args.fast:
            parser.error(
                f"--resume continues a run with the settings it started with "
                f"({args.resume / training.SETTINGS_FILE}); drop {given or ['--fast']}."
            )
        out: Path = args.resume
    else:
        settings = training.settings_from_args(args, parser)
        out = args.out
    with ray_session():
        if args.resume is not None:
            result = training.resume(out, progress=not args.quiet)
        else:
            result = training.train(settings, out_dir=out, progress=not args.quiet)
        settings = result.settings
        policy_path = export_policy(
            result.algo.get_module(), out / "policy.pt", observation_space=dict_observation_space()
        )
        result.algo.stop()
    plot_learning_curve(result.history, target=settings.target_return).savefig(
        out / "learning_curve.png", dpi=100
    )
    policy = load_policy(policy_path)
    env = gym.make(ENV_ID, render_mode="rgb_array")
    episode = record_episode(env, policy.act, seed=FINAL_EVAL_SEED)
    env.close()
    save_gif(episode.frames, out / "agent.gif")
    evaluation = run_greedy_episodes(policy, episodes=FINAL_EVAL_EPISODES, seed=FINAL_EVAL_SEED)
    if args.quiet:  # Otherwise train() has printed this line under its progress bar.
        print(training.summary_line(result))
    print(
        f"Wrote {out}/: settings.json, checkpoint/, history.csv, policy.pt, learning_curve.png, "
        "agent.gif"
    )
    print_evaluation(evaluation)
    return 0


def command_evaluate(args: argparse.Namespace) -> int:
    """Greedy evaluation of an exported policy file, without Ray."""
    from course_utils.evaluation import load_policy, run_greedy_episodes

    policy = load_policy(args.policy)
    print_evaluation(run_greedy_episodes(policy, episodes=args.episodes, seed=args.seed))
    return 0


def command_doctor(args: argparse.Namespace) -> int:
    """Prints the doctor's table; non-zero exit if a check failed."""
    from course_utils.doctor import format_table, run_checks

    results = run_checks()
    print(format_table(results))
    return 0 if all(result.passed for result in results) else 1


def main(argv: list[str] | None = None) -> int:
    """Runs the command line; user errors print one clear line and exit with status 2."""
    argv = sys.argv[1:] if argv is None else argv
    parser = build_parser(train_settings=argv[:1] == ["train"])
    args = parser.parse_args(argv)
    commands = {
        "train": functools.partial(command_train, parser=parser),
        "evaluate": command_evaluate,
        "doctor": command_doctor,
    }
    try:
        return commands[args.command](args)
    except (FileNotFoundError, ValueError) as error:
        parser.exit(2, f"error: {error}\n")


if __name__ == "__main__":
    sys.exit(main())
