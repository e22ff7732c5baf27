"""Crash-safe file replacement: write beside the target under a temporary name, then rename.

A rename within one folder is atomic on POSIX, so a reader (or the next run after a kill) sees
either the old file or the complete new one, never a half-written one. Folders cannot be swapped
atomically; `swap_folder` moves the old one aside first, and `restore_aside` undoes a swap that
was interrupted between its two renames.
"""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


def temp_name(path: Path) -> Path:
    """A hidden sibling of `path` unique to this process (readers of a folder skip dot files)."""
    return path.with_name(f".{path.name}.tmp-{os.getpid()}")


def fsync_dir(folder: Path) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_file(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success it replaces `path`, on error it is removed."""
    path = Path(path)
    tmp = temp_name(path)
    try:
        yield tmp
        with open(tmp, "rb+") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, path)
        fsync_dir(path.parent)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_text_atomic(path: str | Path, text: str) -> None:
    with atomic_file(path) as tmp:
        tmp.write_text(text, encoding="utf-8")


def swap_folder(new: Path, out: Path, aside: Path) -> None:
    """Put folder `new` at `out`; an existing `out` is moved to `aside` first and deleted last."""
    if aside.exists():
        shutil.rmtree(aside)
    if out.exists():
        os.rename(out, aside)
    os.rename(new, out)
    fsync_dir(out.parent)
    if aside.exists():
        shutil.rmtree(aside)


def restore_aside(out: Path, aside: Path) -> bool:
    """Undo a `swap_folder` killed between its renames (old folder aside, nothing at `out`)."""
    if aside.exists() and not out.exists():
        os.rename(aside, out)
        return True
    return False
