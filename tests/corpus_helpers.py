"""Small corpora and ways to run (and kill) `terrainforge annotate` for the corpus tests."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pyarrow.dataset as pads
from typer.testing import CliRunner

from cli import terrainforge_app
from constructed import STAND_HEIGHT, rigid_motion
from terrainforge.loaders import write_qpos_npz

REPO = Path(__file__).resolve().parent.parent
runner = CliRunner()


def make_corpus(folder: Path, count: int, frames: int = 60, start: int = 0) -> Path:
    """`count` short standing clips with distinct content (fast to annotate: ~0.1 s each)."""
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(start, start + count):
        xyz = np.zeros((frames, 3))
        xyz[:, 0] = np.linspace(0.0, 0.01 * (i + 1), frames)
        xyz[:, 2] = STAND_HEIGHT + 0.001 * i
        write_qpos_npz(folder / f"clip{i:03d}.npz", rigid_motion(xyz).qpos, 50.0)
    return folder


def annotate(*args: str):
    return runner.invoke(terrainforge_app, ["annotate", *map(str, args)], catch_exceptions=False)


def fork_annotate(paths: list, out, **options) -> int:
    """`commands.annotate` in a forked copy of this process (no interpreter start-up): the pid.
    Options as keyword arguments of `commands.annotate` (workers defaults to 1)."""
    from terrainforge import commands
    pid = os.fork()
    if pid == 0:   # pragma: no cover - the child
        code = 99
        try:
            null = os.open(os.devnull, os.O_WRONLY)
            os.dup2(null, 1)
            os.dup2(null, 2)
            options.setdefault("workers", 1)
            code = commands.annotate([str(p) for p in paths], str(out), quiet=True, **options)
        finally:
            os._exit(code)
    return pid


def spawn_annotate(*args: str) -> subprocess.Popen:
    """`terrainforge annotate` in a fresh interpreter (for real signal handling and messages)."""
    code = "import sys; from cli import terrainforge_app; sys.argv[0] = 'terrainforge'; terrainforge_app()"
    return subprocess.Popen([sys.executable, "-c", code, "annotate", *map(str, args)], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def manifest_lines(staging: Path) -> int:
    try:
        return (staging / "manifest.jsonl").read_text().count("\n")
    except OSError:
        return 0


def wait_for(condition, timeout: float = 90.0, what: str = "condition") -> None:
    end = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.01)


def kill(pid: int, sig=signal.SIGKILL) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass
    os.waitpid(pid, 0)


def read_rows(path: Path):
    """The dataset as one table, sorted by clip id (the order a folder's part names give is not)."""
    table = pads.dataset(str(path), format="parquet").to_table()
    return table.sort_by("clip_id")
