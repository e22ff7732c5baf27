"""Corpus runs: find motion files, annotate each clip, write the dataset and a failure manifest.

A clip that cannot be read or annotated is skipped with a one-line reason; every other clip is
still written. Clips are processed in sorted order of their relative paths and ids are derived
from path and content, so the same corpus gives the same dataset.
"""

from __future__ import annotations

import functools
import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

from terrainforge.dataset import ClipRecord, DatasetWriter, clip_id_for, dataset_metadata
from terrainforge.loaders import clip_names, load_motion
from terrainforge.motion import MotionError
from terrainforge.params import PipelineParams
from terrainforge.pipeline import annotate_motion, to_record

MOTION_SUFFIXES = (".csv", ".npz", ".pkl", ".pickle")
# Files that sit beside motions (sidecars, ground truth, previews, notes, scene and object models
# such as the OmniRetarget data set's URDF and OBJ boxes) and are not clips.
COMPANION_SUFFIXES = (".json", ".md", ".txt", ".png", ".jpg", ".xml", ".toml", ".yaml", ".yml",
                      ".obj", ".mtl", ".urdf", ".sdf", ".stl", ".ply", ".glb", ".gltf", ".dae", ".mp4", ".gif")


@dataclass(frozen=True)
class ClipInput:
    path: Path
    source: str          # relative to the corpus root; "<file>#<clip>" for a clip of a motion library
    clip: str | None = None   # the clip's name inside a motion library (None: the file is one clip)


@dataclass(frozen=True)
class Failure:
    source: str
    reason: str

    def to_json(self) -> str:
        return json.dumps({"source": self.source, "reason": self.reason})


@dataclass
class Summary:
    written: int = 0
    failed: int = 0
    motion_seconds: float = 0.0
    interaction_seconds: dict[str, float] = field(default_factory=dict)
    clips_by_category: dict[str, int] = field(default_factory=dict)
    failures: list[Failure] = field(default_factory=list)
    wall_seconds: float = 0.0
    notes: list[Failure] = field(default_factory=list)   # written clips with a caveat (joints filled)

    def add(self, record: ClipRecord) -> None:
        self.written += 1
        self.motion_seconds += record.num_frames / record.fps
        self.clips_by_category[record.category] = self.clips_by_category.get(record.category, 0) + 1
        if record.category != "none":
            self.interaction_seconds[record.category] = \
                self.interaction_seconds.get(record.category, 0.0) + record.contact_seconds

    def to_dict(self) -> dict:
        return {"written": self.written, "failed": self.failed,
                "motion_seconds": round(self.motion_seconds, 3),
                "interaction_seconds": {k: round(v, 3) for k, v in sorted(self.interaction_seconds.items())},
                "clips_by_category": dict(sorted(self.clips_by_category.items())),
                "failures": [{"source": f.source, "reason": f.reason} for f in self.failures],
                "notes": [{"source": n.source, "note": n.reason} for n in self.notes],
                "wall_seconds": round(self.wall_seconds, 2)}


def discover(paths: Iterable[str | Path], format: str | None = None) -> tuple[list[ClipInput], list[Failure]]:
    """Motion clips under the given files and folders (recursively), and the unusable ones; a motion
    library gives one input per clip."""
    paths = list(paths)
    inputs: list[ClipInput] = []
    failures: list[Failure] = []
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            for file in sorted(p for p in path.rglob("*") if p.is_file()):
                rel = file.relative_to(path)
                if any(part.startswith(".") for part in rel.parts) or \
                        file.suffix.lower() in COMPANION_SUFFIXES:
                    continue
                source = (Path(path.name) / rel).as_posix() if len(paths) > 1 else rel.as_posix()
                inputs.append(ClipInput(file, source))
        elif path.is_file():
            inputs.append(ClipInput(path, path.name))
        else:
            failures.append(Failure(str(path), f"{path}: no such file or folder"))
    inputs, failures = expand_libraries(inputs, failures, format)
    seen, unique = set(), []
    for clip in sorted(inputs, key=lambda c: c.source):
        if clip.source not in seen:
            seen.add(clip.source)
            unique.append(clip)
    return unique, failures


def expand_libraries(inputs: list[ClipInput], failures: list[Failure],
                     format: str | None = None) -> tuple[list[ClipInput], list[Failure]]:
    """Each motion library (a pickle of many clips) becomes one input per clip; one that cannot be
    read is a failure, and every other input is kept."""
    out, failures = [], list(failures)
    for clip in inputs:
        if clip.clip is not None or clip.path.suffix.lower() not in (".pkl", ".pickle"):
            out.append(clip)
            continue
        try:
            names = clip_names(clip.path, format)
        except MotionError as error:
            failures.append(Failure(clip.source, str(error).splitlines()[0]))
            continue
        if not names:
            out.append(clip)
        out.extend(ClipInput(clip.path, f"{clip.source}#{n}", n) for n in names)
    return out, failures


@functools.lru_cache(maxsize=4)
def _digest(path: str, size: int, mtime_ns: int) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def file_digest(path: Path) -> str:
    st = path.stat()  # a library's clips share one file: read it once
    return _digest(str(path.resolve()), st.st_size, st.st_mtime_ns)


def clip_id(clip: ClipInput) -> str:
    """Stable id from the relative path and the content; a library clip adds its name to both."""
    digest = file_digest(clip.path)
    if clip.clip is None:
        return clip_id_for(clip.source, digest)
    stem = clip.source.rsplit("#", 1)[0].rsplit(".", 1)[0]
    named = hashlib.sha256(f"{digest}#{clip.clip}".encode()).hexdigest()
    return clip_id_for(f"{stem}/{clip.clip.replace('.', '_')}.clip", named)


def annotate_clip(clip: ClipInput, model, params: PipelineParams, format: str | None = None,
                  fps: float | None = None, fill_missing_joints: bool = False,
                  notes: list[Failure] | None = None) -> ClipRecord:
    """One clip to one dataset row; raises MotionError (a one-line reason) when it cannot.
    A caveat about a written clip (joints filled) is appended to `notes`."""
    if clip.path.suffix.lower() not in MOTION_SUFFIXES and format is None:
        raise MotionError(f"{clip.path}: unknown motion format '{clip.path.suffix or '(no extension)'}' "
                          f"(expected one of {', '.join(MOTION_SUFFIXES)}, or pass --format)")
    motion = load_motion(clip.path, format=format, fps=fps, clip=clip.clip,
                         fill_missing_joints=fill_missing_joints)
    annotation = annotate_motion(motion, model, params)
    record = to_record(annotation, motion, clip_id(clip), clip.source)
    if motion.joints_filled and notes is not None:
        notes.append(Failure(clip.source, f"{len(motion.joints_filled)} missing joint(s) set to the default "
                                          f"pose: {', '.join(motion.joints_filled)}"))
    return record


def run_corpus(clips: list[ClipInput], out: str | Path, model, params: PipelineParams, robot_hash: str,
               format: str | None = None, fps: float | None = None,
               on_clip: Callable[[ClipInput, ClipRecord | None, Failure | None], None] | None = None,
               failures: list[Failure] | None = None, fill_missing_joints: bool = False) -> Summary:
    """Annotate every clip into `out`; failures go to the summary and `failures_path(out)`."""
    summary = Summary(failures=list(failures or []))
    summary.failed = len(summary.failures)
    start = time.perf_counter()
    with DatasetWriter(out, dataset_metadata(params.to_dict(), robot_hash)) as writer:
        for clip in clips:
            record, failure = None, None
            try:
                record = annotate_clip(clip, model, params, format, fps, fill_missing_joints, summary.notes)
            except MotionError as error:
                failure = Failure(clip.source, str(error).splitlines()[0])
            except Exception as error:  # an annotation bug must not lose the rest of the corpus
                failure = Failure(clip.source, f"{clip.path}: annotation failed: {type(error).__name__}: {error}")
            if record is not None:
                writer.append(record)
                summary.add(record)
            else:
                summary.failed += 1
                summary.failures.append(failure)
            if on_clip:
                on_clip(clip, record, failure)
    summary.wall_seconds = time.perf_counter() - start
    write_failures(failures_path(out), summary.failures)
    return summary


def failures_path(out: str | Path) -> Path:
    out = Path(out)
    return out.with_suffix(".failures.jsonl") if out.suffix == ".parquet" else out / "failures.jsonl"


def write_failures(path: Path, failures: list[Failure]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f.to_json() + "\n" for f in failures))
