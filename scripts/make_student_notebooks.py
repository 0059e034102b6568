"""Generates the student notebooks ``notebooks/NN_x.ipynb`` from ``solutions/NN_x.ipynb``.

Only the solutions are authored; ``make notebooks`` runs this script after refreshing their
stored outputs. For every solution notebook the student twin is the same notebook with:

1. every exercise answer removed: in any cell, the lines from one whose text (stripped) is
   ``### BEGIN SOLUTION`` to the next ``### END SOLUTION``, both markers included, are
   deleted, then blank lines left at the end of the cell are dropped;
2. the ``# NBVAL_CHECK_OUTPUT`` marker lines removed (see "nbval" below);
3. all outputs and execution counts cleared, cell-level ``execution`` metadata (the timings
   JupyterLab and nbclient record) dropped, and the notebook-level widget state
   (``metadata.widgets``, the stored state of progress-bar widgets) dropped.

Everything else (cell ids, cell order, markdown, other metadata, the kernelspec) is kept
identical. The output is deterministic: nbformat writes sorted keys with one-space indents,
so the same solution always gives the same bytes and regeneration shows no spurious diffs.

nbval and the student notebooks:
    Under ``--nbval-lax``, nbval compares the outputs of a cell marked ``# NBVAL_CHECK_OUTPUT``
    with the outputs stored in the notebook. A student notebook stores none, so such a cell
    would always fail ("Unexpected output fields from running code: {'text'}"): nbval 0.11
    treats a missing stored output as an expected *empty* output, not as "nothing to compare".
    Student notebooks have no reference outputs by design, so the marker is removed from
    them; they are still run top to bottom by nbval, and their ``assert`` statements and the
    exercise checkers (which fall back to the reference) check them. The comparison of the
    deterministic outputs happens on the solution notebooks, which keep the marker and their
    stored full-mode outputs.

Usage::

    python scripts/make_student_notebooks.py           # (re)write notebooks/ from solutions/
    python scripts/make_student_notebooks.py --check   # exit 1 if any student notebook is
                                                        # stale, missing, or has no solution
"""

from __future__ import annotations

import argparse
import copy
import sys
from pathlib import Path

import nbformat

ROOT = Path(__file__).resolve().parent.parent
SOLUTIONS_DIR = ROOT / "solutions"
NOTEBOOKS_DIR = ROOT / "notebooks"

BEGIN_MARKER = "### BEGIN SOLUTION"
END_MARKER = "### END SOLUTION"
CHECK_OUTPUT_MARKER = "# NBVAL_CHECK_OUTPUT"


class MarkerError(ValueError):
    """A solution notebook's BEGIN/END SOLUTION markers do not pair up."""


def strip_solutions(source: str, where: str = "cell") -> str:
    """Returns ``source`` without its solution blocks and NBVAL_CHECK_OUTPUT marker lines.

    Raises:
        MarkerError: If a block is not closed, an END has no BEGIN, or blocks are nested.

    Example:
        >>> strip_solutions("x = None\\n### BEGIN SOLUTION\\nx = 1\\n### END SOLUTION\\nf(x)")
        'x = None\\nf(x)'
    """
    kept: list[str] = []
    inside = False
    for number, line in enumerate(source.split("\n"), start=1):
        text = line.strip()
        if text == BEGIN_MARKER:
            if inside:
                raise MarkerError(f"{where}, line {number}: nested {BEGIN_MARKER!r}.")
            inside = True
        elif text == END_MARKER:
            if not inside:
                raise MarkerError(f"{where}, line {number}: {END_MARKER!r} without a BEGIN.")
            inside = False
        elif not inside and text != CHECK_OUTPUT_MARKER:
            kept.append(line)
    if inside:
        raise MarkerError(f"{where}: {BEGIN_MARKER!r} is never closed by {END_MARKER!r}.")
    while kept and not kept[-1].strip():
        kept.pop()
    return "\n".join(kept)


def student_notebook(solution: nbformat.NotebookNode, name: str = "notebook") -> str:
    """Returns the student version of a solution notebook, as the text of an .ipynb file."""
    notebook = copy.deepcopy(solution)
    notebook.metadata.pop("widgets", None)
    for index, cell in enumerate(notebook.cells):
        cell.source = strip_solutions(cell.source, where=f"{name}, cell {index}")
        cell.metadata.pop("execution", None)
        if cell.cell_type == "code":
            cell.outputs = []
            cell.execution_count = None
    nbformat.validate(notebook)
    text = nbformat.writes(notebook)
    return text if text.endswith("\n") else text + "\n"


def student_path(solution_path: Path, notebooks_dir: Path = NOTEBOOKS_DIR) -> Path:
    """The student twin of a solution notebook: same file name, in ``notebooks_dir``."""
    return notebooks_dir / solution_path.name


def generate(solutions_dir: Path = SOLUTIONS_DIR, notebooks_dir: Path = NOTEBOOKS_DIR) -> dict:
    """Returns ``{student path: expected text}`` for every notebook in ``solutions_dir``."""
    expected = {}
    for path in sorted(solutions_dir.glob("*.ipynb")):
        solution = nbformat.read(path, as_version=nbformat.NO_CONVERT)
        expected[student_path(path, notebooks_dir)] = student_notebook(solution, path.name)
    return expected


def stale_notebooks(
    solutions_dir: Path = SOLUTIONS_DIR, notebooks_dir: Path = NOTEBOOKS_DIR
) -> list[str]:
    """Problems that ``--check`` reports, one line each; empty when all is up to date."""
    problems = []
    expected = generate(solutions_dir, notebooks_dir)
    for path, text in expected.items():
        if not path.exists():
            problems.append(f"{path.name}: missing in {notebooks_dir.name}/")
        elif path.read_bytes() != text.encode("utf-8"):
            problems.append(f"{path.name}: stale (differs from what its solution generates)")
    for path in sorted(notebooks_dir.glob("*.ipynb")):
        if path not in expected:
            problems.append(f"{path.name}: has no solution in {solutions_dir.name}/")
    return problems


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--check",
        action="store_true",
        help="write nothing; exit 1 listing student notebooks that are stale or missing",
    )
    parser.add_argument("--solutions", type=Path, default=SOLUTIONS_DIR)
    parser.add_argument("--notebooks", type=Path, default=NOTEBOOKS_DIR)
    args = parser.parse_args(argv)

    if args.check:
        problems = stale_notebooks(args.solutions, args.notebooks)
        for problem in problems:
            print(problem)
        if problems:
            print("Run `make notebooks` or `python scripts/make_student_notebooks.py`.")
            return 1
        print(f"All student notebooks in {args.notebooks.name}/ are up to date.")
        return 0

    args.notebooks.mkdir(parents=True, exist_ok=True)
    for path, text in generate(args.solutions, args.notebooks).items():
        if not path.exists() or path.read_bytes() != text.encode("utf-8"):
            path.write_bytes(text.encode("utf-8"))
            print(f"wrote {path.relative_to(path.parent.parent)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
