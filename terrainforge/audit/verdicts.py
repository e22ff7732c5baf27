"""Verdicts: checked on entry, each saved to its own file by an atomic rename the moment it is given.

One file per sampled clip (`verdicts/0007.json`), so that concurrent verdicts on different clips
never touch the same file, and a later verdict on the same clip (after `back`) replaces the
earlier one whole. A crash of the server or the browser loses nothing that was acknowledged.
"""

from __future__ import annotations

import json
import os
import tempfile
import threading
import time
from pathlib import Path

VERDICT_DIR = "verdicts"
FAILURE_MODES = {
    "missing_support": "Missing support",
    "misplaced_support": "Misplaced support",
    "spurious_support": "Spurious support",
    "wrong_category": "Wrong category",
    "penetration": "Penetration",
    "implausible_pairing": "Implausible pairing",
    "other": "Other",
}
MAX_NOTE_CHARS = 2000
VERDICT_KEYS = {"clip_id", "correct", "failure_mode", "note"}


class VerdictError(ValueError):
    """A verdict that is not valid: the server answers 400 and stores nothing."""


def write_json_atomic(path: Path, payload) -> None:
    """Write to a fresh temporary file beside `path`, flush it to disk, then rename over `path`:
    a reader (or a crash) sees the old file or the new one, never half of one."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as handle:
            json.dump(payload, handle, indent=1)
            handle.flush()
            os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def validate_verdict(payload, clip_id: str) -> dict:
    """The stored form of `payload` for the clip `clip_id`, or VerdictError saying what is wrong.

    payload: {"clip_id": str (must be the clip's), "correct": bool, "failure_mode": one of
    FAILURE_MODES (required when incorrect, null when correct), "note": str (optional, at most
    MAX_NOTE_CHARS)}; no other keys."""
    if not isinstance(payload, dict):
        raise VerdictError("the verdict must be a JSON object")
    unknown = set(payload) - VERDICT_KEYS
    if unknown:
        raise VerdictError(f"unknown fields {sorted(unknown)} (allowed: {sorted(VERDICT_KEYS)})")
    if payload.get("clip_id") != clip_id:
        raise VerdictError(f"clip_id {payload.get('clip_id')!r} is not the clip at this index ({clip_id})")
    correct = payload.get("correct")
    if not isinstance(correct, bool):
        raise VerdictError("correct must be true or false")
    mode = payload.get("failure_mode")
    if correct and mode is not None:
        raise VerdictError("a correct annotation has no failure mode")
    if not correct and mode not in FAILURE_MODES:
        raise VerdictError(f"an incorrect annotation needs a failure_mode, one of {', '.join(FAILURE_MODES)}")
    note = payload.get("note", "")
    if note is None:
        note = ""
    if not isinstance(note, str) or len(note) > MAX_NOTE_CHARS:
        raise VerdictError(f"note must be text of at most {MAX_NOTE_CHARS} characters")
    return {"clip_id": clip_id, "correct": correct, "failure_mode": mode, "note": note.strip()}


class VerdictStore:
    """The verdicts of one audit folder, keyed by sample index."""

    def __init__(self, folder: str | Path, clip_ids: list[str]):
        self.dir = Path(folder) / VERDICT_DIR
        self.clip_ids = list(clip_ids)
        self._lock = threading.Lock()  # orders writers on one clip; different clips never collide

    def path(self, index: int) -> Path:
        return self.dir / f"{index:04d}.json"

    def save(self, index: int, payload) -> dict:
        """Validate and store the verdict on sample clip `index`; returns what was stored."""
        if not 0 <= index < len(self.clip_ids):
            raise IndexError(index)
        verdict = validate_verdict(payload, self.clip_ids[index])
        verdict["index"] = index
        verdict["judged_at"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        with self._lock:
            write_json_atomic(self.path(index), verdict)
        return verdict

    def load(self) -> dict[int, dict]:
        """Every stored verdict whose file matches its clip (others are ignored, never trusted)."""
        verdicts = {}
        for index, clip_id in enumerate(self.clip_ids):
            try:
                stored = json.loads(self.path(index).read_text())
            except (FileNotFoundError, ValueError):
                continue
            if isinstance(stored, dict) and stored.get("clip_id") == clip_id:
                verdicts[index] = stored
        return verdicts
