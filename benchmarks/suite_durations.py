"""How long ``make test`` takes, and where: every test file and notebook, and the slowest items.

This benchmark runs ``make test``'s pytest command (fast mode, ``COURSE_FAST=1``, with the
workers and file order ``make test`` uses: ``course_utils.__main__.PYTEST_WORKER_OPTIONS``),
adding only ``--durations=0``, and writes ``benchmarks/make_test_durations.json``:

- ``wall_s``: the wall time of the pytest run (ruff's two checks, a few seconds, are not in it);
  ``cores_busy``: the CPU time it used over the time all cores had (1.0: all busy throughout);
- ``seconds_per_file``: each test file's and notebook's seconds, pytest's setup + call +
  teardown of its items summed (a notebook's kernel start is in its first cell's setup).
  Their sum is the work the workers shared: the time one worker alone would take on a machine
  as busy as the run made it;
- ``notebooks_s``: the 18 notebooks' share of it, and ``slowest``: the slowest items, by
  pytest's node id (a notebook's ``Cell N`` counts its code cells from 0);
- ``probe_s``: the seconds of :func:`speed_probe`, a fixed piece of one-core work, just before
  and just after the run. This machine's speed drifts within the hour (on 2026-12-20 the
  probe went from 0.91 s to 1.78 s within one run): two records compare only as far as their
  probes agree.

``--only PATH ...`` runs those paths instead of the whole suite (``--only notebooks
solutions``: the notebooks alone), and writes the record to ``--out``. With ``--breakdown``,
each solution notebook's code cells also run one after another in a fresh Python of their
own (not a kernel: no nbval, no IPython display hooks), timing inside each cell what costs
most in fast mode: starting and stopping Ray (``ray.init``, ``ray.shutdown``), building
algorithms (``build_algo``, which starts the env runner and learner actors an algorithm asks
for), ``Algorithm.train`` and ``Algorithm.stop``. The record's ``breakdown`` keeps those
seconds for every cell of a second or more.

Usage:
    python benchmarks/suite_durations.py [--workers N] [--only PATH ...] [--out FILE]
        [--breakdown] [--note TEXT]

Measure on a quiet machine, from a clean checkout: every figure is wall time.
"""

from __future__ import annotations

import argparse
import collections
import functools
import json
import os
import re
import resource
import shlex
import subprocess
import sys
import time
from pathlib import Path

from time_to_solve import session_info

from course_utils.__main__ import PYTEST_WORKER_OPTIONS, TEST_WORKERS
from course_utils.files import written_whole
from course_utils.settings import FAST_ENV_VAR

ROOT = Path(__file__).resolve().parents[1]
RECORD = ROOT / "benchmarks" / "make_test_durations.json"
SLOWEST = 40
"""How many of the slowest items the record keeps."""
DURATION = re.compile(r"^\s*([\d.]+)s (setup|call|teardown)\s+([^:\s]+)::(.+?)\s*$")
"""A line of pytest's ``--durations=0`` report: seconds, phase, file, the rest of the id."""
RESULT = re.compile(r"^=*\s*(\d+ passed.*?) in [\d.]+s")
"""pytest's last line after a run with no failure, as ``-q`` writes it: what passed and was
skipped."""


def parse_durations(report: str) -> tuple[dict[str, float], dict[str, float]]:
    """Each file's seconds and each item's, from pytest's ``--durations=0`` report
    (setup + call + teardown summed); other lines are skipped."""
    files: dict[str, float] = collections.defaultdict(float)
    items: dict[str, float] = collections.defaultdict(float)
    for line in report.splitlines():
        if match := DURATION.match(line):
            seconds, _, path, name = match.groups()
            files[path] += float(seconds)
            items[f"{path}::{name}"] += float(seconds)
    return dict(files), dict(items)


def result_line(report: str) -> str | None:
    """What pytest's last line says passed and was skipped, or None if no line says so (a
    run that failed)."""
    found = [match.group(1) for line in report.splitlines() if (match := RESULT.match(line))]
    return found[-1] if found else None


def children_cpu_seconds() -> float:
    """User + system CPU seconds of this process's ended children and the descendants they
    waited for (pytest, its workers, their kernels and Rays)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def speed_probe(updates: int = 2_000) -> float:
    """Seconds one core takes for ``updates`` Adam steps of a small MLP on a 64-row batch, the
    kind of work the suite's training does, with nothing else of the benchmark running: the
    best of three."""
    import torch

    torch.set_num_threads(1)
    torch.manual_seed(0)
    network = torch.nn.Sequential(
        torch.nn.Linear(4, 64), torch.nn.ReLU(), torch.nn.Linear(64, 64), torch.nn.ReLU(),
        torch.nn.Linear(64, 2),
    )  # fmt: skip
    optimizer = torch.optim.Adam(network.parameters())
    batch = torch.randn(64, 4)
    times = []
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(updates):
            optimizer.zero_grad()
            network(batch).square().mean().backward()
            optimizer.step()
        times.append(time.perf_counter() - start)
    return round(min(times), 2)


def run_suite(workers: int, paths: list[str]) -> dict:
    """Runs pytest as ``make test`` does, on ``workers`` workers (and only ``paths`` if
    given), and returns its wall time, result line, every file's seconds and the slowest
    items."""
    options = list(PYTEST_WORKER_OPTIONS)
    options[options.index("-n") + 1] = str(workers)
    command = [
        sys.executable, "-m", "pytest", *paths, *options, "-p", "no:cacheprovider", "-q",
        "--durations=0",
    ]  # fmt: skip
    cpu_before, start = children_cpu_seconds(), time.perf_counter()
    finished = subprocess.run(
        command, cwd=ROOT, env={**os.environ, FAST_ENV_VAR: "1"}, capture_output=True, text=True
    )
    wall, cpu = time.perf_counter() - start, children_cpu_seconds() - cpu_before
    result = result_line(finished.stdout)
    if finished.returncode != 0 or result is None:
        failures = finished.stdout.partition("= FAILURES =")[2].partition("slowest durations")[0]
        raise SystemExit(
            f"the suite failed, nothing recorded:\n{failures[:20_000]}\n"
            + "\n".join(finished.stdout.splitlines()[-12:])
        )
    files, items = parse_durations(finished.stdout)
    slowest = sorted(items.items(), key=lambda item: -item[1])[:SLOWEST]
    return {
        "command": shlex.join(["python", "-m", "pytest", *command[3:]]),
        "workers": workers,
        "wall_s": round(wall, 1),
        "cores_busy": round(cpu / (wall * os.cpu_count()), 2),
        "result": result,
        "files_sum_s": round(sum(files.values()), 1),
        "notebooks_s": round(sum(s for f, s in files.items() if f.endswith(".ipynb")), 1),
        "seconds_per_file": {f: round(s, 1) for f, s in sorted(files.items(), key=lambda x: -x[1])},
        "slowest": {name: round(s, 1) for name, s in slowest},
    }


def timed_cells(notebook: Path) -> list[dict]:
    """Runs ``notebook``'s code cells in this process, in its folder, in fast mode, and
    returns each cell's seconds with the share of them spent in Ray's start and shutdown,
    ``build_algo``, ``train`` and ``stop`` (the ``--breakdown`` child's work: one notebook per
    fresh Python)."""
    import matplotlib
    import nbformat

    matplotlib.use("Agg")
    import ray
    from ray.rllib.algorithms.algorithm import Algorithm
    from ray.rllib.algorithms.algorithm_config import AlgorithmConfig

    spent: dict[str, float] = collections.defaultdict(float)

    def timing(owner: object, attribute: str, name: str) -> None:
        original = getattr(owner, attribute)

        @functools.wraps(original)
        def timed(*args, **kwargs):
            start = time.perf_counter()
            try:
                return original(*args, **kwargs)
            finally:
                spent[name] += time.perf_counter() - start

        setattr(owner, attribute, timed)

    timed_calls = [  # (owner, attribute, the record's name), in the record's order
        (ray, "init", "ray.init"),
        (ray, "shutdown", "ray.shutdown"),
        (AlgorithmConfig, "build_algo", "build_algo"),
        (Algorithm, "train", "train"),
        (Algorithm, "stop", "stop"),
    ]
    for owner, attribute, name in timed_calls:  # in this child process only
        timing(owner, attribute, name)
    os.chdir(notebook.parent)
    namespace = {"__name__": "__main__"}
    rows = []
    code = [
        cell for cell in nbformat.read(notebook, as_version=4).cells if cell.cell_type == "code"
    ]
    for index, cell in enumerate(code):
        spent.clear()
        start = time.perf_counter()
        exec(compile(cell.source, f"{notebook.name}, Cell {index}", "exec"), namespace)
        seconds = time.perf_counter() - start
        if seconds >= 1:
            rows.append({"cell": index, "s": round(seconds, 1)})
            rows[-1].update(
                {name: round(spent[name], 1) for *_, name in timed_calls if spent[name]}
            )
    return rows


def breakdown() -> dict[str, list[dict]]:
    """Each solution notebook's :func:`timed_cells`, each in a fresh Python."""
    result = {}
    for notebook in sorted((ROOT / "solutions").glob("*.ipynb")):
        child = subprocess.run(
            [sys.executable, __file__, "--cells-of", str(notebook)],
            env={**os.environ, FAST_ENV_VAR: "1"},
            capture_output=True,
            text=True,
        )
        if child.returncode != 0:
            raise SystemExit(f"{notebook.name} failed outside nbval:\n{child.stderr[-3000:]}")
        result[notebook.name] = json.loads(child.stdout.splitlines()[-1])
        total = sum(row["s"] for row in result[notebook.name])
        print(f"{notebook.name}: {total:.0f} s in cells of a second or more", file=sys.stderr)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--workers", type=int, default=TEST_WORKERS, help="pytest-xdist workers")
    parser.add_argument("--only", nargs="+", default=[], metavar="PATH", help="these paths only")
    parser.add_argument("--out", type=Path, default=RECORD, help=f"default: {RECORD.name}")
    parser.add_argument("--breakdown", action="store_true", help="time inside cells too")
    parser.add_argument("--note", help="kept with the numbers, e.g. 'other jobs were running'")
    parser.add_argument("--cells-of", type=Path, help=argparse.SUPPRESS)  # --breakdown's child
    args = parser.parse_args()
    if args.cells_of:
        print(json.dumps(timed_cells(args.cells_of.resolve())))
        return 0
    if args.only and args.out == RECORD:
        parser.error(f"--only runs part of the suite: give --out, {RECORD.name} is the whole's")
    session = session_info(sys.argv[1:], note=args.note)
    session["command"] = shlex.join(["python", "benchmarks/suite_durations.py", *sys.argv[1:]])
    probe_before = speed_probe()
    record = {"session": session, **run_suite(args.workers, args.only)}
    record["probe_s"] = {"before": probe_before, "after": speed_probe()}
    print(
        f"{record['result']}: {record['wall_s']:.0f} s wall, {record['files_sum_s']:.0f} s summed"
    )
    if args.breakdown:
        record["breakdown"] = breakdown()
    with written_whole(args.out) as temporary:  # a crash mid-write keeps the last record
        temporary.write_text(json.dumps(record, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
