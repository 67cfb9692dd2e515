"""Atomic file writes: every file uavplan writes appears whole or not at all.

Each writer puts the data into a temporary file in the destination's own directory (so the
final rename never crosses a file system), flushes and ``fsync``s it, then moves it over the
destination with :func:`os.replace` (atomic on POSIX and Windows) and ``fsync``s the
directory. A reader, or a campaign killed midway, therefore sees either the old file or the
complete new one, never a torn write. Temporary files are named ``.NAME.PID-XXXXXXXX.tmp.SUFFIX``
(hidden, with the writer's process id, and with the real suffix last so tools that infer a
format from it still work) and are removed if the write fails. A writer killed outright
cannot remove its temporary; :func:`remove_stale_temporaries`, which every uavplan writer
calls on the directory it writes into, deletes those whose process is gone.
"""

from __future__ import annotations

import contextlib
import os
import re
import secrets
import time
from pathlib import Path
from typing import Iterator

__all__ = [
    "TEMP_MARK",
    "check_output_directory",
    "atomic_path",
    "atomic_open",
    "atomic_write_bytes",
    "atomic_write_text",
    "remove_stale_temporaries",
    "clean_directory",
]

TEMP_MARK = ".tmp"
"""Marker in the names of temporary files (``.result.npz.4242-1a2b3c4d.tmp.npz``)."""

_TEMPORARY = re.compile(r"^\..+\.(?:(?P<pid>\d+)-)?[0-9a-f]{8}\.tmp(?:\.[^.]*)?$")
# Without a pid: the names of earlier versions (``.result.npz.1a2b3c4d.tmp.npz``, also nested).
STALE_AFTER = 24 * 3600.0
"""s: a temporary this old is stale even if a process of its writer's id runs (ids are reused)."""


def _temporary_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}{TEMP_MARK}{path.suffix}")


def _running(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OSError):
        return True  # someone else's process: alive
    return True


def _fsync_directory(directory: Path) -> None:
    # Makes the rename itself durable. Not every platform lets a directory be opened.
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """A temporary path to write ``path`` through; it replaces ``path`` when the block ends.

    For writers that insist on a file name (``Figure.savefig``, animation writers). The
    temporary name keeps ``path``'s suffix. If the block raises, the temporary file is
    removed and ``path`` is left as it was.

    >>> with atomic_path("figure.png") as tmp:   # doctest: +SKIP
    ...     fig.savefig(tmp)
    """
    path = Path(path)
    tmp = _temporary_name(path)
    try:
        yield tmp
        if not tmp.exists():
            raise FileNotFoundError(f"the writer did not create {tmp} (for {path})")
        _fsync_file(tmp)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise
    _fsync_directory(path.parent)


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike, mode: str = "wb", encoding: str | None = None, newline: str | None = None):
    """``open(path, mode)`` whose result replaces ``path`` atomically when the block ends.

    ``mode`` must be a write mode (``"w"``, ``"wb"``). Text modes default to UTF-8.
    """
    if mode not in ("w", "wb", "wt"):
        raise ValueError(f"mode must be 'w', 'wt' or 'wb', got {mode!r}")
    if "b" not in mode and encoding is None:
        encoding = "utf-8"
    with atomic_path(path) as tmp:
        with open(tmp, mode, encoding=encoding, newline=newline) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_open(path, "wb") as fh:
        fh.write(data)


def atomic_write_text(path: str | os.PathLike, text: str, encoding: str = "utf-8") -> None:
    """Write ``text`` to ``path`` atomically (UTF-8 by default, newlines as given)."""
    with atomic_open(path, "w", encoding=encoding, newline="") as fh:
        fh.write(text)


def clean_directory(directory: str | os.PathLike) -> list[Path]:
    """:func:`remove_stale_temporaries`, logging what it removed (every writer calls it first)."""
    removed = remove_stale_temporaries(directory)
    if removed:
        import logging

        logging.getLogger("planner").info(
            "removed %d temporary file(s) that killed writers left in %s: %s",
            len(removed), directory, ", ".join(p.name for p in removed),
        )
    return removed


def remove_stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Delete the temporary files killed writers left in ``directory``; return them.

    Only names this module makes are touched. A temporary is stale when the process that
    made it (the id in its name) no longer runs, when it is older than :data:`STALE_AFTER`,
    or when it carries no process id (an earlier version's name). A live writer's
    temporary, this process's own included, is left alone.
    """
    directory = Path(directory)
    removed = []
    if not directory.is_dir():
        return removed
    now = time.time()
    for entry in sorted(directory.iterdir()):
        match = _TEMPORARY.match(entry.name)
        if match is None or not entry.is_file() or entry.is_symlink():
            continue
        pid = match.group("pid")
        with contextlib.suppress(OSError):
            old = now - entry.stat().st_mtime > STALE_AFTER
            if pid is None or old or not _running(int(pid)):
                entry.unlink()
                removed.append(entry)
    return removed


def check_output_directory(directory: str | os.PathLike, files=()) -> Path:
    """Check, without creating anything, that ``directory`` can hold the given ``files``.

    The directory may exist or not: what exists of its path must be directories (or links
    to them), the deepest existing one must be writable, and none of ``files`` (names inside
    it) may be a directory. Meant to run before the work whose outputs go there.

    Returns
    -------
    Path
        ``directory``.

    Raises
    ------
    ValueError
        Naming the path and what is wrong: a file where a directory goes, a dangling
        symbolic link, a directory that cannot be written, a directory where a file goes.
    """
    directory = Path(directory)
    existing = directory
    while not existing.exists():
        if existing.is_symlink():
            target = os.readlink(existing)
            what = "is" if existing == directory else f"lies under {existing}, which is"
            raise ValueError(f"{directory} {what} a dangling symbolic link (to {target}, which does not exist)")
        if existing.parent == existing:
            break
        existing = existing.parent
    if not existing.is_dir():
        if existing == directory:
            raise ValueError(f"{directory} exists and is not a directory")
        raise ValueError(f"{directory} cannot be created: {existing} is not a directory")
    if not os.access(existing, os.W_OK | os.X_OK):
        if existing == directory:
            raise ValueError(f"{directory} is not writable (permission denied)")
        raise ValueError(f"{directory} cannot be created: {existing} is not writable (permission denied)")
    if existing == directory:
        for name in files:
            target = directory / name
            if target.is_dir():
                raise ValueError(f"{target} is a directory, where uavplan writes the file {name}")
    return directory
