"""Saves that are whole: every file or folder the course writes goes to a temporary name first.

A save that a crash, a kill or a full disk stops halfway would otherwise leave a file cut
short where the last good one was (a truncated ``algorithm_state.pkl`` restores as
"pickle data was truncated"). :func:`written_whole` hands out a temporary name beside the
target and moves the finished result into place; until then the previous version is
untouched. The run folder's checkpoint, history and settings (:mod:`course_utils.run`), the
policy (:mod:`course_utils.deployment`), the curve and the GIF are written through it.

Example:
    >>> import tempfile
    >>> folder = Path(tempfile.mkdtemp())
    >>> with written_whole(folder / "notes.txt") as temporary:
    ...     _ = temporary.write_text("all or nothing")
    >>> (folder / "notes.txt").read_text()
    'all or nothing'
"""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
from collections.abc import Iterator
from pathlib import Path

PREVIOUS_SUFFIX = ".previous"
"""A folder being replaced is first renamed ``<name>.previous``: if the process dies between
that rename and the next, :func:`recover_previous` puts it back."""


class DiskFullError(OSError):
    """A save ran out of disk space; the previous version of the file or folder is intact."""


def _size(path: Path) -> int:
    """Bytes in a file, or in every file of a folder (0 if it does not exist)."""
    if path.is_file():
        return path.stat().st_size
    if path.is_dir():
        return sum(file.stat().st_size for file in path.rglob("*") if file.is_file())
    return 0


def _remove(path: Path) -> None:
    """Removes a file or a folder if it is there."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        path.unlink(missing_ok=True)


def _is_disk_full(error: BaseException) -> bool:
    """Whether ``error`` is "no space left on device" (pyarrow's says so only in its text)."""
    return isinstance(error, OSError) and (
        error.errno in (errno.ENOSPC, errno.EDQUOT) or "No space left on device" in str(error)
    )


def disk_full_message(target: Path, written: int) -> str:
    """What a full disk cost and how to go on: the folder, the space needed, what is intact."""
    needed = max(_size(target), written)
    free = shutil.disk_usage(target.parent).free
    kept = (
        f"The previous {target.name} is intact."
        if target.exists()
        else f"No {target.name} was written."
    )
    return (
        f"No space left on the disk of {target.parent} while writing {target.name}: it needs "
        f"about {needed / 2**20:.1f} MiB and {free / 2**20:.1f} MiB are free. {kept} Fix: free "
        "some space there (or pass another folder), then run the same command again; a "
        "training run continues with train --resume."
    )


def recover_previous(target: Path) -> None:
    """Puts back ``<target>.previous`` if a replacement of the folder ``target`` died halfway."""
    previous = target.with_name(target.name + PREVIOUS_SUFFIX)
    if previous.is_dir() and not target.exists():
        previous.rename(target)
    elif previous.exists():
        _remove(previous)


@contextlib.contextmanager
def written_whole(target: str | Path) -> Iterator[Path]:
    """Yields a temporary path beside ``target`` to write a file or a folder to; moves it onto
    ``target`` when the block ends, or removes it if the block raises.

    The temporary name keeps ``target``'s suffix (``.png``), since writers such as
    matplotlib's ``savefig`` choose the format from it. A file replaces the old one in one
    ``os.replace``; a folder (a checkpoint) is swapped with two renames, the old one kept as
    ``<name>.previous`` until the new one is in place.

    Raises:
        DiskFullError: If the disk filled up while writing (naming the folder, the space
            needed and the fix); nothing of the attempt is left behind.
    """
    target = Path(target)
    recover_previous(target)
    temporary = target.with_name(f".{target.stem}.tmp-{os.getpid()}{target.suffix}")
    _remove(temporary)
    try:
        yield temporary
        if temporary.is_dir():
            previous = target.with_name(target.name + PREVIOUS_SUFFIX)
            if target.exists():
                target.rename(previous)
            temporary.rename(target)
            _remove(previous)
        else:
            os.replace(temporary, target)
    except BaseException as error:
        written = _size(temporary)
        _remove(temporary)
        if _is_disk_full(error):
            raise DiskFullError(errno.ENOSPC, disk_full_message(target, written)) from error
        raise
