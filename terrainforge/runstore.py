"""Crash-safe, resumable output of a corpus run (layout and guarantees in docs/corpus.md).

While a run is going, everything it writes lives in a staging folder beside the dataset,
`<out>.partial/`:

    run.json        what the run is: stage parameters, robot hash, input options, and their hash
    manifest.jsonl  one line per finished batch: its part file, its clip ids, its failures
    parts/          part-<hash of its clip ids>.parquet, one per finished batch

A batch is recorded in the manifest only after its part file is complete and renamed into place,
so after a kill at any moment the manifest lists exactly the clips whose rows are safe, and
`--resume` redoes the rest. The dataset at `<out>` is replaced only when every clip is done: a
single file by one atomic rename of the merged parts, a folder by moving the old folder into the
staging folder, the parts folder into place, and deleting the old one (a kill between those two
renames is undone by the next run). Failures go to `<out>.failures.jsonl` beside the dataset.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import pyarrow.parquet as pq

from terrainforge.atomic import atomic_file, fsync_dir, restore_aside, swap_folder, write_text_atomic
from terrainforge.dataset import (ClipRecord, DatasetError, dataset_files, merge_parts, part_name,
                                  read_metadata, write_records)

STAGING_SUFFIX = ".partial"


class OutputError(Exception):
    """A problem with --out, reported in one line before any clip is annotated (exit 2)."""


@dataclass(frozen=True)
class Output:
    """Where a run writes: `out` (a .parquet file, or a folder of part files) and its neighbours."""

    out: Path

    @property
    def single(self) -> bool:
        return self.out.suffix == ".parquet"

    @property
    def staging(self) -> Path:
        return self.out.with_name(self.out.name + STAGING_SUFFIX)

    @property
    def failures(self) -> Path:
        return self.out.with_name((self.out.stem if self.single else self.out.name) + ".failures.jsonl")

    @property
    def parts(self) -> Path:
        return self.staging / "parts"

    @property
    def manifest(self) -> Path:
        return self.staging / "manifest.jsonl"

    @property
    def aside(self) -> Path:
        return self.staging / "previous"

    @classmethod
    def parse(cls, out: str) -> "Output":
        path = Path(os.path.abspath(os.path.expanduser(out)))
        if not path.name or path.name in (".", ".."):
            raise OutputError(f"--out {out}: give a .parquet file or a named folder for part files")
        if path.suffix and path.suffix != ".parquet":
            raise OutputError(f"--out {out}: give a .parquet file or a folder (a name without suffix) "
                              "for part files")
        return cls(path)


def check_output(output: Output, inputs: Sequence[Path]) -> None:
    """Refuse, in one line, an output that cannot be written or would overwrite an input."""
    out = output.out
    if output.single and out.is_dir():
        raise OutputError(f"--out {out}: is a directory (give a new .parquet path, or the folder "
                          "without the .parquet suffix)")
    if not output.single and out.exists() and not out.is_dir():
        raise OutputError(f"--out {out}: exists and is not a folder")
    mine = [p.resolve() for p in (out, output.staging, output.failures)]
    for raw in inputs:
        src = Path(raw).resolve()
        for target in mine:
            if src == target or target in src.parents:
                raise OutputError(f"--out {out}: would overwrite the input {raw}")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        probe = out.parent / f".{out.name}.probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise OutputError(f"--out {out}: cannot write to {out.parent} ({error.strerror or error})") from None


def run_hash(run_info: dict) -> str:
    return hashlib.sha256(json.dumps(run_info, sort_keys=True).encode()).hexdigest()


def _leaves(d: dict, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for key, value in d.items():
        if isinstance(value, dict):
            out.update(_leaves(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def first_difference(old: dict, new: dict) -> str:
    """The first parameter (dotted name) whose value differs, compared where `old` has a value."""
    a, b = _leaves(old), _leaves(new)
    for key in sorted(a):
        if a[key] != b.get(key):
            return f"{key} {json.dumps(a[key])} before, {json.dumps(b.get(key))} now"
    return "input options or terrainforge version"


@dataclass
class Batch:
    part: str | None            # file name in parts/, None when every clip of the batch failed
    clips: list[str]            # ids of the clips with a row in the part
    failures: list[dict]        # {"clip_id", "source", "reason"} of the batch's failed clips

    @property
    def ids(self) -> list[str]:
        return self.clips + [f["clip_id"] for f in self.failures]

    def to_json(self) -> str:
        return json.dumps({"part": self.part, "clips": self.clips, "failures": self.failures})


class RunStore:
    """The staging folder of one run: finished batches, and the final swap into place."""

    def __init__(self, output: Output, run_info: dict, metadata: dict[bytes, bytes]):
        self.output = output
        self.run_info = run_info
        self.hash = run_hash(run_info)
        self.metadata = metadata
        self.batches: list[Batch] = []
        self.notes: list[str] = []      # things the user should hear about (a restored dataset...)
        self.complete = False           # `out` already holds this run's finished dataset

    # --- opening --------------------------------------------------------------------------------

    @classmethod
    def open(cls, output: Output, run_info: dict, metadata: dict[bytes, bytes], mode: str) -> "RunStore":
        """mode: "new" (refuse anything already there), "resume" or "overwrite"."""
        store = cls(output, run_info, metadata)
        try:
            store._open(mode)
        except OSError as error:
            raise OutputError(f"--out {output.out}: cannot prepare {output.staging} "
                              f"({error.strerror or error})") from None
        return store

    def _open(self, mode: str) -> None:
        o = self.output
        if restore_aside(o.out, o.aside):
            self.notes.append(f"restored the previous dataset {o.out} (a run was killed while replacing it)")
        staged = (o.staging / "run.json").is_file()
        if o.staging.exists() and not staged:
            shutil.rmtree(o.staging)    # killed while creating it: nothing in it yet
        if staged and not o.single and not o.parts.exists() and o.manifest.exists():
            self._load(check=False)     # killed after the swap, before the clean-up: finish that
            self._write_failures()
            shutil.rmtree(o.staging)
            staged = False
        if mode == "overwrite":
            if staged:
                shutil.rmtree(o.staging)
            return self._create()
        if staged:
            if mode != "resume":
                self._load(check=False)
                raise OutputError(f"--out {o.out}: {o.staging} holds an unfinished run "
                                  f"({sum(len(b.ids) for b in self.batches)} clips done); pass --resume "
                                  "to continue it or --overwrite to start over")
            return self._load(check=True)
        if o.out.exists():
            if mode != "resume":
                raise OutputError(f"--out {o.out}: already exists; pass --overwrite to replace it (kept "
                                  "until the new dataset is complete) or --resume to add only new clips")
            return self._adopt_finished()
        return self._create()

    def _create(self) -> None:
        o = self.output
        o.parts.mkdir(parents=True, exist_ok=True)
        o.manifest.write_text("")
        write_text_atomic(o.staging / "run.json",
                          json.dumps({"run_sha256": self.hash, **self.run_info}, indent=1, sort_keys=True))

    def _check_same_run(self, old_hash: str, old_info: dict, where: Path) -> None:
        if old_hash != self.hash:
            raise OutputError(f"--out {self.output.out}: {where} was made with other parameters "
                              f"({first_difference(old_info, self.run_info)}); pass --overwrite to start "
                              "over with these")

    def _load(self, check: bool) -> None:
        o = self.output
        try:
            info = json.loads((o.staging / "run.json").read_text())
        except (OSError, ValueError):
            info = {}
        if check:
            self._check_same_run(info.pop("run_sha256", ""), info, o.staging)
        text = o.manifest.read_text() if o.manifest.exists() else ""
        lines = text.split("\n")[:-1]      # a torn last line (no newline) is a batch never finished
        for line in lines:
            try:
                d = json.loads(line)
                batch = Batch(d["part"], list(d["clips"]), list(d["failures"]))
            except (ValueError, KeyError, TypeError):
                continue
            if batch.part is None or (o.parts / batch.part).is_file():
                self.batches.append(batch)
        if check:
            self._rewrite_manifest()

    def _rewrite_manifest(self) -> None:
        """The manifest of the kept batches only, and no file in parts/ that it does not name."""
        o = self.output
        write_text_atomic(o.manifest, "".join(b.to_json() + "\n" for b in self.batches))
        keep = {b.part for b in self.batches}
        for file in o.parts.iterdir() if o.parts.exists() else ():
            if file.name not in keep:
                file.unlink()
        o.parts.mkdir(parents=True, exist_ok=True)

    def _adopt_finished(self) -> None:
        """Resume onto a finished dataset: its clips and failures count as done; if new clips come,
        its files are linked into a new staging folder so that the result holds old and new."""
        o = self.output
        try:
            meta = read_metadata(o.out)
        except DatasetError as error:
            raise OutputError(f"--out {o.out}: cannot resume onto it ({error}); pass --overwrite") from None
        self._check_same_run(meta.get("run_sha256", ""), {"parameters": meta["parameters"],
                             "robot_model_sha256": meta["robot_model_sha256"]}, o.out)
        self._create()
        for file in dataset_files(o.out):
            ids = pq.read_table(file, columns=["clip_id"]).column("clip_id").to_pylist()
            name = part_name(ids)
            try:
                os.link(file, o.parts / name)
            except OSError:
                shutil.copyfile(file, o.parts / name)
            self.batches.append(Batch(name if ids else None, ids, []))
        failures = []
        if o.failures.is_file():
            for line in o.failures.read_text(errors="replace").splitlines():
                try:
                    f = json.loads(line)
                except ValueError:
                    continue
                if isinstance(f, dict) and f.get("clip_id"):
                    failures.append({k: f.get(k) for k in ("clip_id", "source", "reason")})
        if failures:
            self.batches.append(Batch(None, [], failures))
        self._rewrite_manifest()
        self.complete = True

    # --- during the run -----------------------------------------------------------------------------

    def done_ids(self) -> set[str]:
        return {i for b in self.batches for i in b.ids}

    def forget_missing(self, current_ids: set[str]) -> int:
        """Drop batches holding a clip that is no longer in the corpus (changed or removed files);
        their other clips are annotated again. Returns how many batches were dropped."""
        stale = [b for b in self.batches if not set(b.ids) <= current_ids]
        if stale:
            self.batches = [b for b in self.batches if b not in stale]
            self._rewrite_manifest()
            self.complete = False
        return len(stale)

    def write_batch(self, records: list[ClipRecord], failures: list[dict]) -> None:
        """Write one finished batch: its part file first, then its manifest line."""
        o = self.output
        part = part_name([r.clip_id for r in records]) if records else None
        if part:
            write_records(records, o.parts / part, self.metadata)
        batch = Batch(part, [r.clip_id for r in records], failures)
        with open(o.manifest, "a", encoding="utf-8") as fh:
            fh.write(batch.to_json() + "\n")
            fh.flush()
            os.fsync(fh.fileno())
        self.batches.append(batch)
        self.complete = False

    def failures(self) -> list[dict]:
        return sorted((f for b in self.batches for f in b.failures), key=lambda f: (f["source"], f["clip_id"]))

    # --- the end ------------------------------------------------------------------------------------

    def finish(self, extra_failures: Sequence[dict] = ()) -> bool:
        """Put the finished dataset in place, and the failures (with `extra_failures`: inputs that
        were no clip) beside it. Returns False (and leaves an existing dataset alone) when the run
        produced no rows and there is already a dataset at `out`."""
        o = self.output
        batches = sorted((b for b in self.batches if b.part), key=lambda b: b.clips[0])
        if not batches and o.out.exists():
            self.discard()          # its failures are in the summary; the old dataset's stay beside it
            return False
        files = [o.parts / b.part for b in batches]
        if o.single:
            merge_parts(files, o.out, self.metadata)
        else:
            if not files:
                write_records([], o.parts / part_name([]), self.metadata)
            swap_folder(o.parts, o.out, o.aside)
        self._write_failures(extra_failures)
        shutil.rmtree(o.staging)
        fsync_dir(o.out.parent)
        return True

    def _write_failures(self, extra: Sequence[dict] = ()) -> None:
        with atomic_file(self.output.failures) as tmp:
            tmp.write_text("".join(json.dumps(f, sort_keys=True) + "\n" for f in [*extra, *self.failures()]))

    def discard(self) -> None:
        """Remove the staging folder of a run that had nothing to do."""
        if self.output.staging.exists():
            shutil.rmtree(self.output.staging)
