"""The machinery every exercise checker shares: verdicts, hints, and the reference fallback."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar

T = TypeVar("T")


class ExerciseError(AssertionError):
    """A wrong answer: the message says what is wrong and how to fix it."""


def checked(
    exercise: str,
    answer: T | None,
    check: Callable[[T], str],
    reference: Callable[[], T],
) -> T:
    """Checks ``answer`` and returns it if right, else prints why and returns the reference.

    Args:
        exercise: The exercise's name as the notebook shows it, e.g. ``"Exercise 2.1"``.
        answer: The learner's answer; ``None`` means "not done yet".
        check: Raises :class:`ExerciseError` with a targeted message and hint if ``answer``
            is wrong; returns a one-line confirmation if it is right.
        reference: Builds the reference solution (called only when falling back).

    Returns:
        ``answer`` if it passed ``check``, otherwise ``reference()``.

    Example:
        >>> def positive(x):
        ...     if x <= 0:
        ...         raise ExerciseError(f"{x} is not positive. Hint: try 1.")
        ...     return f"{x} is positive"
        >>> checked("Exercise 0", 3, positive, lambda: 1)
        Exercise 0: correct. 3 is positive
        3
        >>> checked("Exercise 0", None, positive, lambda: 1)
        Exercise 0: not done yet, so the notebook goes on with the reference solution.
        1
        >>> checked("Exercise 0", -2, positive, lambda: 1)
        Exercise 0: not quite. -2 is not positive. Hint: try 1.
        (The notebook goes on with the reference solution; fix your answer and rerun.)
        1
    """
    if answer is None:
        print(f"{exercise}: not done yet, so the notebook goes on with the reference solution.")
        return reference()
    try:
        confirmation = check(answer)
    except ExerciseError as error:
        print(f"{exercise}: not quite. {error}")
        print("(The notebook goes on with the reference solution; fix your answer and rerun.)")
        return reference()
    print(f"{exercise}: correct. {confirmation}")
    return answer


def require(condition: bool, message: str) -> None:
    """Raises :class:`ExerciseError` with ``message`` unless ``condition`` holds."""
    if not condition:
        raise ExerciseError(message)


def describe(value: Any) -> str:
    """A short description of a value for error messages (type and, if small, the value)."""
    text = repr(value)
    return f"{type(value).__name__} {text if len(text) <= 80 else text[:77] + '...'}"
