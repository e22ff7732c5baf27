"""Corpus runs: find motion files, give each a stable id, annotate them in batches, keep the results.

A clip that cannot be read or annotated is skipped with a one-line reason; every other clip is
still written. Clips are ordered by id and cut into batches of `part_clips`; each finished batch
becomes one part file in the run's staging folder (terrainforge.runstore), whatever the order in
which workers finish its clips, so the dataset depends neither on the worker count nor on where
a run was interrupted and resumed.
"""

from __future__ import annotations

import hashlib
import json
import unicodedata
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator, Sequence

from terrainforge import loaders
from terrainforge.dataset import ROW_GROUP_CLIPS, ClipRecord, clip_id_for
from terrainforge.motion import MotionError
from terrainforge.params import PipelineParams
from terrainforge.robot import sha256_of

MOTION_SUFFIXES: tuple[str, ...] = tuple(getattr(loaders, "MOTION_SUFFIXES", (".csv", ".npz", ".pkl", ".pickle")))
# Motion formats we cannot read: inside a folder they are failures (the user learns they were not
# used), unlike documents, meshes and other files, which are skipped and counted.
UNSUPPORTED_MOTION_SUFFIXES = tuple(s for s in (".bvh", ".fbx", ".c3d", ".amc", ".trc")
                                    if s not in MOTION_SUFFIXES)
MAX_REASON_CHARS = 400


def one_line(text: str, limit: int = MAX_REASON_CHARS) -> str:
    """First line of a message, with unprintable characters (bytes of a binary or UTF-16 file)
    written as escapes, cut to `limit` characters."""
    line = (str(text).strip().splitlines() or [""])[0]
    out = "".join(c if c == " " or unicodedata.category(c)[0] not in "CZ" else c.encode("unicode_escape").decode()
                  for c in line)
    return out if len(out) <= limit else out[: limit - 3] + "..."


@dataclass(frozen=True)
class ClipInput:
    path: Path
    source: str          # relative to the corpus root; "<file>#<clip>" for a clip of a motion library
    clip_id: str = ""
    clip: str | None = None   # the clip's name inside a motion library (None: the file is one clip)


@dataclass(frozen=True)
class Failure:
    source: str
    reason: str
    clip_id: str = ""

    def to_dict(self) -> dict:
        return {"clip_id": self.clip_id, "source": self.source, "reason": self.reason}

    def to_json(self) -> str:
        return json.dumps(self.to_dict())


@dataclass
class Discovery:
    clips: list[ClipInput]                       # sorted by clip id, ids unique
    failures: list[Failure]                      # missing paths, unsupported motion formats, unreadable
    skipped: int = 0                             # non-motion files inside the folders
    duplicates: list[tuple[str, str]] = field(default_factory=list)   # (source, same content as)


def _is_sidecar(file: Path) -> bool:
    if file.suffix.lower() != ".json":
        return False
    inner = Path(file.stem)
    if inner.suffix.lower() in MOTION_SUFFIXES and (file.parent / file.stem).is_file():
        return True
    return any((file.parent / (file.stem + s)).is_file() for s in MOTION_SUFFIXES)


def library_clip_id(source: str, clip: str, digest: str) -> str:
    """Stable id of one clip of a motion library: the file's relative path and the clip's name,
    and a digest of the file's content with the name (two clips of one file differ)."""
    stem = source.rsplit("#", 1)[0].rsplit(".", 1)[0]
    named = hashlib.sha256(f"{digest}#{clip}".encode()).hexdigest()
    return clip_id_for(f"{stem}/{clip.replace('.', '_')}.clip", named)


def _expand(clip: ClipInput, digest: str, format: str | None) -> tuple[list[ClipInput], Failure | None]:
    """The inputs one file gives: each clip of a motion library (a pickle of many clips), else the
    file itself. A library that cannot be listed is a failure."""
    if clip.path.suffix.lower() not in (".pkl", ".pickle"):
        return [ClipInput(clip.path, clip.source, clip_id_for(clip.source, digest))], None
    try:
        names = loaders.clip_names(clip.path, format)
    except MotionError as error:
        return [], Failure(clip.source, one_line(str(error)))
    if not names:
        return [ClipInput(clip.path, clip.source, clip_id_for(clip.source, digest))], None
    return [ClipInput(clip.path, f"{clip.source}#{n}", library_clip_id(clip.source, n, digest), n)
            for n in names], None


def discover(paths: Iterable[str | Path], format: str | None = None) -> Discovery:
    """Motion files under the given files and folders (recursively), each with a unique stable id.

    A source is the path relative to its folder argument (prefixed by the folder's name when
    several arguments are given); a file argument's source is its name. A file reached twice
    (a folder and a file in it) is one clip, with its source from the outermost folder. Two files
    with the same source and the same content are one clip; the second is reported as a duplicate.
    A motion library gives one input per clip, with source `<file>#<clip>`.
    """
    paths = [Path(p) for p in paths]
    found: dict[Path, tuple[tuple[bool, int], ClipInput]] = {}
    failures: list[Failure] = []
    skipped = 0

    def offer(file: Path, source: str, rank: tuple[bool, int]) -> None:
        key = file.resolve()
        if key not in found or rank > found[key][0]:
            found[key] = (rank, ClipInput(file, source))

    for path in paths:
        if path.is_dir():
            for file in sorted(p for p in path.rglob("*") if p.is_file()):
                rel = file.relative_to(path)
                if any(part.startswith(".") for part in rel.parts):
                    continue
                suffix = file.suffix.lower()
                source = (Path(path.name) / rel).as_posix() if len(paths) > 1 else rel.as_posix()
                if suffix in MOTION_SUFFIXES or suffix in UNSUPPORTED_MOTION_SUFFIXES:
                    offer(file, source, (True, len(rel.parts)))
                elif not _is_sidecar(file):
                    skipped += 1
        elif path.is_file():
            offer(path, path.name, (False, 0))
        else:
            failures.append(Failure(str(path), one_line(f"{path}: no such file or folder")))
    clips: dict[str, ClipInput] = {}
    duplicates = []
    for _, clip in sorted(found.values(), key=lambda item: item[1].source):
        try:
            digest = sha256_of(clip.path)
        except OSError as error:
            failures.append(Failure(clip.source, one_line(f"{clip.path}: cannot read ({error.strerror})")))
            continue
        inputs, failure = _expand(clip, digest, format)
        if failure is not None:
            failures.append(failure)
        for item in inputs:
            if item.clip_id in clips:
                duplicates.append((item.source, clips[item.clip_id].source))
                continue
            clips[item.clip_id] = item
    return Discovery(sorted(clips.values(), key=lambda c: c.clip_id), failures, skipped, duplicates)


def annotate_clip(clip: ClipInput, model, params: PipelineParams, format: str | None = None,
                  fps: float | None = None, fill_missing_joints: bool = False) -> ClipRecord:
    """One clip to one dataset row; raises MotionError (a one-line reason) when it cannot. A caveat
    about a written clip (joints filled) travels with the row in `record.extra["notes"]`."""
    from terrainforge.pipeline import annotate_motion, to_record
    if clip.path.suffix.lower() not in MOTION_SUFFIXES and format is None:
        raise MotionError(f"{clip.path}: unknown motion format '{clip.path.suffix or '(no extension)'}' "
                          f"(expected one of {', '.join(MOTION_SUFFIXES)}, or pass --format)")
    motion = loaders.load_motion(clip.path, format=format, fps=fps, clip=clip.clip,
                                 fill_missing_joints=fill_missing_joints)
    annotation = annotate_motion(motion, model, params)
    record = to_record(annotation, motion, clip.clip_id, clip.source)
    notes = []
    if motion.joints_filled:
        notes.append(f"{len(motion.joints_filled)} missing joint(s) set to the default pose: "
                     f"{', '.join(motion.joints_filled)}")
    if motion.fps_assumed:
        # the same clip read at another rate gives other supports: say so, and store it
        notes.append(f"frame rate assumed {motion.source_fps:g} fps (the file carries none; "
                     f"give --fps or a <file>.json sidecar)")
    if notes:
        record.extra["notes"] = notes
    return record


def attempt(clip: ClipInput, model, params: PipelineParams, format: str | None = None,
            fps: float | None = None, fill_missing_joints: bool = False) -> tuple[ClipRecord | None, Failure | None]:
    """`annotate_clip`, with every error turned into a Failure (a bug must not lose the corpus)."""
    try:
        return annotate_clip(clip, model, params, format, fps, fill_missing_joints), None
    except MotionError as error:
        return None, Failure(clip.source, one_line(str(error)), clip.clip_id)
    except MemoryError:
        return None, Failure(clip.source, f"{clip.path}: out of memory while annotating", clip.clip_id)
    except Exception as error:  # noqa: BLE001 - recorded per clip, the corpus goes on
        return None, Failure(clip.source, one_line(f"{clip.path}: annotation failed: "
                                                   f"{type(error).__name__}: {error}"), clip.clip_id)


@dataclass
class Summary:
    written: int = 0
    failed: int = 0
    skipped: int = 0          # non-motion files in the folders
    duplicates: int = 0
    resumed: int = 0          # clips done by an earlier run of the same output
    motion_seconds: float = 0.0
    interaction_seconds: dict[str, float] = field(default_factory=dict)
    clips_by_category: dict[str, int] = field(default_factory=dict)
    failures: list[Failure] = field(default_factory=list)
    wall_seconds: float = 0.0
    kept_previous: bool = False   # nothing annotated, so the dataset already there was left alone
    notes: list[Failure] = field(default_factory=list)   # written clips with a caveat (joints filled)

    def add(self, record: ClipRecord) -> None:
        self.written += 1
        self.notes.extend(Failure(record.source, note, record.clip_id) for note in record.extra.get("notes", ()))
        self.motion_seconds += record.num_frames / record.fps
        self.clips_by_category[record.category] = self.clips_by_category.get(record.category, 0) + 1
        if record.category != "none":
            self.interaction_seconds[record.category] = \
                self.interaction_seconds.get(record.category, 0.0) + record.contact_seconds

    def fail(self, failure: Failure) -> None:
        self.failed += 1
        self.failures.append(failure)

    def to_dict(self) -> dict:
        return {"written": self.written, "failed": self.failed, "skipped": self.skipped,
                "duplicates": self.duplicates, "resumed": self.resumed,
                "motion_seconds": round(self.motion_seconds, 3),
                "interaction_seconds": {k: round(v, 3) for k, v in sorted(self.interaction_seconds.items())},
                "clips_by_category": dict(sorted(self.clips_by_category.items())),
                "failures": [{"source": f.source, "reason": f.reason} for f in self.failures],
                "notes": [{"source": n.source, "note": n.reason} for n in self.notes],
                "wall_seconds": round(self.wall_seconds, 2), "kept_previous": self.kept_previous}


Outcome = tuple[int, ClipRecord | None, Failure | None]


def run_batches(clips: Sequence[ClipInput], results: Callable[[Sequence[ClipInput]], Iterator[Outcome]],
                write_batch: Callable[[list[ClipRecord], list[dict]], None], summary: Summary,
                part_clips: int = ROW_GROUP_CLIPS,
                on_clip: Callable[[ClipInput, ClipRecord | None, Failure | None], None] | None = None) -> None:
    """Annotate `clips` (via `results`, in any order) and hand each finished batch of `part_clips`
    consecutive clips, in clip order, to `write_batch`. A batch unfinished when this stops
    (Ctrl-C, a kill) is not written; a resumed run does it again."""
    if part_clips < 1:
        raise ValueError(f"part_clips must be at least 1, got {part_clips}")
    got: dict[int, tuple[ClipRecord | None, Failure | None]] = {}
    for index, record, failure in results(clips):
        got[index] = (record, failure)
        if record is not None:
            summary.add(record)
        else:
            summary.fail(failure)
        if on_clip:
            on_clip(clips[index], record, failure)
        first = index - index % part_clips
        members = range(first, min(first + part_clips, len(clips)))
        if all(i in got for i in members):
            done = [got.pop(i) for i in members]
            write_batch([r for r, _ in done if r is not None], [f.to_dict() for _, f in done if f is not None])
