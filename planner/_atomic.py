"""Atomic file writes: every file uavplan writes appears whole or not at all.

Each writer puts the data into a temporary file in the destination's own directory (so the
final rename never crosses a file system), flushes and ``fsync``s it, then moves it over the
destination with :func:`os.replace` (atomic on POSIX and Windows) and ``fsync``s the
directory. A reader, or a campaign killed midway, therefore sees either the old file or the
complete new one, never a torn write. Temporary files are named ``.NAME.XXXX.tmp.SUFFIX``
(hidden, with the real suffix last so tools that infer a format from it still work) and are
removed if the write fails.
"""

from __future__ import annotations

import contextlib
import os
import secrets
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
]

TEMP_MARK = ".tmp"
"""Marker in the names of temporary files (``.result.npz.1a2b3c4d.tmp.npz``)."""


def _temporary_name(path: Path) -> Path:
    return path.with_name(f".{path.name}.{secrets.token_hex(4)}{TEMP_MARK}{path.suffix}")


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


def remove_stale_temporaries(directory: str | os.PathLike) -> list[Path]:
    """Delete temporary files an interrupted writer left in ``directory``; return them.

    Only names made by this module (hidden, with :data:`TEMP_MARK`) are touched.
    """
    directory = Path(directory)
    removed = []
    if not directory.is_dir():
        return removed
    for entry in directory.iterdir():
        name = entry.name
        if name.startswith(".") and TEMP_MARK in name and entry.is_file():
            with contextlib.suppress(OSError):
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
