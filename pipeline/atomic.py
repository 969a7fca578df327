"""Atomic file writes: a crash never leaves a complete-looking file.

Every file the pipeline writes (run logs, cell.json) goes through :func:`atomic_write`:
the data goes to ``<name>.part``, is flushed and fsynced, renamed over ``<name>``, and
the directory is fsynced so the rename survives a power loss. On any error the ``.part``
file is removed and the previous file, if any, is left untouched.
"""
from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path


def part_path(path: Path) -> Path:
    """Where :func:`atomic_write` stages ``path``: ``<name>.part`` beside it."""
    path = Path(path)
    return path.with_name(path.name + ".part")


@contextmanager
def atomic_write(path, mode: str = "wb", encoding: str | None = None):
    """Context manager yielding a file object whose content replaces ``path`` on success."""
    path = Path(path)
    part = part_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with open(part, mode, encoding=encoding) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(part, path)
    except BaseException:
        try:
            part.unlink()
        except OSError:
            pass
        raise
    fsync_dir(path.parent)


def fsync_dir(directory) -> None:
    """Make a rename in ``directory`` durable (POSIX); a no-op where it cannot be opened."""
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # e.g. Windows cannot open a directory
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)
