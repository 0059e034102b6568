"""Acts with an exported ``policy.pt`` in a process that never imports Ray: the deploy path.

It loads the file with ``load_policy`` (PyTorch only), plays a few greedy episodes of the env
the policy was trained on (recorded in the file), times the policy per call for a batch of one
observation and a batch of 256, shows the ``ObservationError`` a wrong observation gets, and
confirms that Ray was never imported (exit status 1 if it was). Notebook 05 runs it in a
subprocess.

Usage:
    python scripts/act_without_ray.py --policy runs/latest/policy.pt
    python scripts/act_without_ray.py --policy runs/latest/policy.pt --episodes 20 --json out.json
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import torch
import tree

from course_utils.deployment import (
    ObservationError,
    TorchPolicy,
    checked_env_id,
    load_policy,
    measure_latency,
)
from course_utils.evaluation import run_greedy_episodes


def wrong_observation(policy: TorchPolicy) -> dict:
    """One observation the policy takes, but with one number too many under its first key."""
    observation = tree.map_structure(lambda values: values[0], policy.example_batch(1))
    spec = policy.inputs[0]
    node = observation
    for key in spec.path[:-1]:
        node = node[key]
    shape = (*spec.shape[:-1], spec.shape[-1] + 1) if spec.shape else (2,)
    node[spec.path[-1]] = np.zeros(shape)
    return observation


def main(argv: Sequence[str] | None = None) -> int:
    """Runs the script; returns the exit status (1 if Ray got imported; 2, with one line, for a
    file that is not a policy or an env that is not the policy's)."""
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--policy", type=Path, required=True, help="a policy.pt from train")
    parser.add_argument("--episodes", type=int, default=5, help="greedy episodes to play")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 256])
    parser.add_argument("--calls", type=int, default=300, help="timed calls per batch size")
    parser.add_argument("--json", type=Path, help="also write the results to this file")
    args = parser.parse_args(argv)

    # One thread: for a network this small, PyTorch's thread pool costs more than it saves.
    torch.set_num_threads(1)
    try:
        policy = load_policy(args.policy)
        env_id = checked_env_id(policy)
    except (FileNotFoundError, ValueError) as error:  # One line, as the course's CLI prints.
        parser.exit(2, f"error: {error}\n")
    evaluation = run_greedy_episodes(policy, episodes=args.episodes, seed=args.seed, env_id=env_id)
    print(
        f"{args.policy.name}: keys {policy.keys}; greedy return over {args.episodes} episodes "
        f"of {env_id}: mean {evaluation.mean_return:.1f}"
    )
    latencies = [
        measure_latency(policy, policy.example_batch(size), calls=args.calls)
        for size in args.batch_sizes
    ]
    for latency in latencies:
        print(
            f"batch {latency.batch_size:>4}: {latency.median_us:8.1f} µs per call (median of "
            f"{latency.calls}), {latency.per_observation_us:7.2f} µs per observation"
        )
    try:
        policy.act(wrong_observation(policy))
    except ObservationError as error:
        print(f"a wrong observation is refused: {error}")
    ray_imported = "ray" in sys.modules
    print(f"Ray imported: {'yes' if ray_imported else 'no'}")
    if args.json:
        results = {
            "env_id": env_id,
            "mean_return": evaluation.mean_return,
            "latencies": [dataclasses.asdict(latency) for latency in latencies],
            "ray_imported": ray_imported,
        }
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 1 if ray_imported else 0


if __name__ == "__main__":
    sys.exit(main())
