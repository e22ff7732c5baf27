"""The motion-terrain dataset: one Parquet row per clip (the contract between terrainforge, wbc and users).

`write_dataset(rows, out)` writes one file when `out` ends in `.parquet`, else part files in a
directory that `pyarrow.dataset` reads as one; every file is written under a temporary name and
renamed into place when complete, and a folder holds nothing but `part-<hash>.parquet` files. `read_dataset(path)` checks the schema version and
returns the table; `rows_from_table` turns it back into `ClipRecord`s.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq

from terrainforge.atomic import atomic_file, swap_folder, temp_name

SCHEMA_VERSION = "1"
ROW_GROUP_CLIPS = 32  # nested columns over ~2 GB in one row group break pyarrow's scanner
MAX_ROW_GROUP_FRAMES = 4_000_000   # 576 MB of float32 qpos: long clips stay far below that limit

META_SCHEMA_VERSION = b"terrainforge.schema_version"
META_PACKAGE_VERSION = b"terrainforge.package_version"
META_PARAMETERS = b"terrainforge.parameters"
META_ROBOT_HASH = b"terrainforge.robot_model_sha256"
META_RUN_HASH = b"terrainforge.run_sha256"   # parameters + robot + input options (resume checks it)


class DatasetError(ValueError):
    """A dataset file that is missing, unreadable or of another schema version."""


PRIMITIVE_TYPE = pa.struct([
    ("kind", pa.string()),
    ("center", pa.list_(pa.float32(), 3)),
    ("half_size", pa.list_(pa.float32(), 3)),
    ("quat", pa.list_(pa.float32(), 4)),
    ("category", pa.string()),
    ("first_frame", pa.int32()),
    ("last_frame", pa.int32()),
    ("num_points", pa.int32()),
    ("links", pa.list_(pa.string())),
])

SCHEMA = pa.schema([
    ("clip_id", pa.string()),
    ("source", pa.string()),
    ("fps", pa.float32()),
    ("num_frames", pa.int32()),
    ("qpos", pa.list_(pa.list_(pa.float32(), 36))),
    ("floor_z", pa.float32()),
    ("category", pa.string()),
    ("primitives", pa.list_(PRIMITIVE_TYPE)),
    # Extra columns (allowed by the contract: more may be added, none renamed).
    ("contact_seconds", pa.float32()),        # seconds with at least one contact on a raised primitive
    ("num_contact_points", pa.int32()),       # contact points kept after the penetration filter
    ("penetration_max", pa.float32()),        # deepest robot entry into the clip's own primitives (m)
    ("penetration_rate", pa.float32()),       # share of frames entering them deeper than 1 cm
    ("contacts_on_support", pa.float32()),    # share of detected contacts within 2 cm of a primitive or the floor
    ("source_fps", pa.float32()),             # the input's frame rate (before resampling to fps)
    ("source_fps_assumed", pa.bool_()),       # true when that rate was a default, not read (headerless CSV)
])
VALIDATION_COLUMNS = ("penetration_max", "penetration_rate", "contacts_on_support")


@dataclass(frozen=True)
class Primitive:
    """A static box: `center`, `half_size` (metres), `quat` w x y z, its contact span and links."""

    center: np.ndarray
    half_size: np.ndarray
    quat: np.ndarray
    category: str = "other"
    first_frame: int = 0
    last_frame: int = 0
    num_points: int = 0
    links: tuple[str, ...] = ()
    kind: str = "box"

    def to_dict(self) -> dict:
        return {
            "kind": self.kind,
            "center": [float(v) for v in self.center],
            "half_size": [float(v) for v in self.half_size],
            "quat": [float(v) for v in self.quat],
            "category": self.category,
            "first_frame": int(self.first_frame),
            "last_frame": int(self.last_frame),
            "num_points": int(self.num_points),
            "links": list(self.links),
        }

    @classmethod
    def from_dict(cls, d: dict) -> "Primitive":
        return cls(center=np.asarray(d["center"], np.float64),
                   half_size=np.asarray(d["half_size"], np.float64),
                   quat=np.asarray(d["quat"], np.float64),
                   category=d["category"], first_frame=int(d["first_frame"]),
                   last_frame=int(d["last_frame"]), num_points=int(d["num_points"]),
                   links=tuple(d["links"]), kind=d.get("kind", "box"))


@dataclass(frozen=True)
class ClipRecord:
    """One dataset row."""

    clip_id: str
    source: str
    qpos: np.ndarray
    floor_z: float
    category: str
    primitives: tuple[Primitive, ...] = ()
    fps: float = 50.0
    contact_seconds: float = 0.0
    num_contact_points: int = 0
    penetration_max: float = 0.0
    penetration_rate: float = 0.0
    contacts_on_support: float = float("nan")
    source_fps: float = float("nan")
    source_fps_assumed: bool = False
    extra: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.qpos.shape[0])


def clip_id_for(relative_source: str, content_digest: str) -> str:
    """Stable id: the relative path (readable) plus a short content digest (unique across copies)."""
    stem = relative_source.replace("\\", "/").rsplit(".", 1)[0].replace("/", "__")
    return f"{stem}-{content_digest[:10]}"


def records_to_table(records: Sequence[ClipRecord]) -> pa.Table:
    columns = {
        "clip_id": [r.clip_id for r in records],
        "source": [r.source for r in records],
        "fps": [float(r.fps) for r in records],
        "num_frames": [r.num_frames for r in records],
        "qpos": [np.asarray(r.qpos, np.float32) for r in records],
        "floor_z": [float(r.floor_z) for r in records],
        "category": [r.category for r in records],
        "primitives": [[p.to_dict() for p in r.primitives] for r in records],
        "contact_seconds": [float(r.contact_seconds) for r in records],
        "num_contact_points": [int(r.num_contact_points) for r in records],
        "penetration_max": [float(r.penetration_max) for r in records],
        "penetration_rate": [float(r.penetration_rate) for r in records],
        "contacts_on_support": [float(r.contacts_on_support) for r in records],
        "source_fps": [float(r.source_fps) for r in records],
        "source_fps_assumed": [bool(r.source_fps_assumed) for r in records],
    }
    arrays = []
    for name in SCHEMA.names:
        if name == "qpos":
            arrays.append(_qpos_array(columns["qpos"]))
        else:
            arrays.append(pa.array(columns[name], type=SCHEMA.field(name).type))
    return pa.Table.from_arrays(arrays, schema=SCHEMA)


def _qpos_array(clips: list[np.ndarray]) -> pa.Array:
    flat = np.concatenate([c.reshape(-1) for c in clips]) if clips else np.zeros(0, np.float32)
    frames = pa.FixedSizeListArray.from_arrays(pa.array(flat, pa.float32()), 36)
    offsets = np.concatenate([[0], np.cumsum([c.shape[0] for c in clips])]).astype(np.int32)
    return pa.ListArray.from_arrays(pa.array(offsets), frames)


def dataset_metadata(parameters: dict, robot_hash: str, run_hash: str = "") -> dict[bytes, bytes]:
    from terrainforge import __version__
    return {
        META_SCHEMA_VERSION: SCHEMA_VERSION.encode(),
        META_PACKAGE_VERSION: __version__.encode(),
        META_PARAMETERS: json.dumps(parameters, sort_keys=True).encode(),
        META_ROBOT_HASH: robot_hash.encode(),
        META_RUN_HASH: run_hash.encode(),
    }


def row_groups(records: Sequence[ClipRecord]) -> list[list[ClipRecord]]:
    """Consecutive groups of at most ROW_GROUP_CLIPS clips and MAX_ROW_GROUP_FRAMES frames."""
    groups: list[list[ClipRecord]] = []
    frames = 0
    for record in records:
        if not groups or len(groups[-1]) >= ROW_GROUP_CLIPS or \
                (frames + record.num_frames > MAX_ROW_GROUP_FRAMES and groups[-1]):
            groups.append([])
            frames = 0
        groups[-1].append(record)
        frames += record.num_frames
    return groups


def part_name(clip_ids: Sequence[str]) -> str:
    """A part file's name from its content (the ids of its clips), never from a count."""
    digest = hashlib.sha256("\n".join(clip_ids).encode()).hexdigest()[:16]
    return f"part-{digest}.parquet"


def write_records(records: Iterable[ClipRecord], path: str | Path, metadata: dict[bytes, bytes]) -> int:
    """One Parquet file of `records` (streamed by row group), written under a temporary name and
    renamed into place when complete."""
    schema = SCHEMA.with_metadata(metadata)
    written = 0
    with atomic_file(path) as tmp:
        with pq.ParquetWriter(tmp, schema) as writer:
            pending: list[ClipRecord] = []
            for record in records:
                pending.append(record)
                if len(pending) >= ROW_GROUP_CLIPS:
                    written += _write_groups(writer, pending, schema)
                    pending = []
            written += _write_groups(writer, pending, schema)
            if written == 0:
                writer.write_table(records_to_table([]).replace_schema_metadata(schema.metadata))
    return written


def _write_groups(writer: pq.ParquetWriter, records: list[ClipRecord], schema: pa.Schema) -> int:
    for group in row_groups(records):
        writer.write_table(records_to_table(group).replace_schema_metadata(schema.metadata),
                           row_group_size=len(group))
    return len(records)


def write_dataset(records: Iterable[ClipRecord], out: str | Path, parameters: dict,
                  robot_hash: str) -> int:
    """`out.parquet`: one file; otherwise a folder of part files of ROW_GROUP_CLIPS clips each.
    Either replaces an existing dataset only once the new one is complete."""
    out = Path(out)
    meta = dataset_metadata(parameters, robot_hash)
    if out.suffix == ".parquet":
        out.parent.mkdir(parents=True, exist_ok=True)
        return write_records(records, out, meta)
    staging = temp_name(out)
    if staging.exists():
        shutil.rmtree(staging)
    staging.mkdir(parents=True)
    written, chunk = 0, []
    for record in [*records, None]:
        if record is not None:
            chunk.append(record)
        if chunk and (record is None or len(chunk) >= ROW_GROUP_CLIPS):
            written += write_records(chunk, staging / part_name([r.clip_id for r in chunk]), meta)
            chunk = []
    if written == 0:
        write_records([], staging / part_name([]), meta)
    swap_folder(staging, out, out.with_name(f".{out.name}.old-{os.getpid()}"))
    return written


def merge_parts(files: Sequence[Path], out: str | Path, metadata: dict[bytes, bytes]) -> int:
    """Concatenate part files into one file, a row group at a time (memory: one row group), under
    a temporary name renamed into place when complete."""
    schema = SCHEMA.with_metadata(metadata)
    rows = 0
    with atomic_file(out) as tmp:
        with pq.ParquetWriter(tmp, schema) as writer:
            for file in files:
                part = pq.ParquetFile(file)
                for i in range(part.num_row_groups):
                    group = part.read_row_group(i).cast(SCHEMA).replace_schema_metadata(schema.metadata)
                    writer.write_table(group, row_group_size=max(1, group.num_rows))
                    rows += group.num_rows
            if rows == 0:
                writer.write_table(records_to_table([]).replace_schema_metadata(schema.metadata))
    return rows


def dataset_files(path: str | Path) -> list[Path]:
    """The Parquet files of a dataset: the file itself, or a folder's part files in name order."""
    path = Path(path)
    return sorted(path.glob("part-*.parquet")) if path.is_dir() else [path]


def read_metadata(path: str | Path) -> dict[str, object]:
    path = Path(path)
    files = dataset_files(path)
    if not files or not files[0].exists():
        raise DatasetError(f"{path}: no dataset here (expected a .parquet file or a folder of part files)")
    meta = _schema(files[0]).metadata or {}
    if META_SCHEMA_VERSION not in meta:
        raise DatasetError(f"{files[0]}: not a terrainforge dataset (no schema version in its metadata)")
    try:
        parameters = json.loads(meta.get(META_PARAMETERS, b"{}"))
    except ValueError:
        raise DatasetError(f"{files[0]}: its parameter metadata is not JSON") from None
    return {
        "schema_version": meta[META_SCHEMA_VERSION].decode(errors="replace"),
        "package_version": meta.get(META_PACKAGE_VERSION, b"").decode(errors="replace"),
        "parameters": parameters,
        "robot_model_sha256": meta.get(META_ROBOT_HASH, b"").decode(errors="replace"),
        "run_sha256": meta.get(META_RUN_HASH, b"").decode(errors="replace"),
    }


def _schema(file: Path) -> pa.Schema:
    try:
        return pq.read_schema(file)
    except (pa.ArrowException, OSError) as error:
        raise DatasetError(f"{file}: not a readable Parquet file ({_first_line(error)})") from None


def _first_line(error: BaseException) -> str:
    lines = str(error).strip().splitlines()
    return lines[0] if lines else type(error).__name__


def read_dataset(path: str | Path, columns: list[str] | None = None) -> pa.Table:
    """The whole dataset as one table, after checking it is ours and of this schema version."""
    meta = read_metadata(path)
    if meta["schema_version"] != SCHEMA_VERSION:
        raise DatasetError(f"{path}: schema version {meta['schema_version']}, this terrainforge reads "
                           f"version {SCHEMA_VERSION}; re-run `terrainforge annotate`")
    missing = [c for c in (columns or SCHEMA.names) if c not in SCHEMA.names]
    if missing:
        raise DatasetError(f"unknown columns {missing}")
    files = dataset_files(path)
    for file in files[1:]:
        _schema(file)   # a part without a footer is named, not reported as a scanner error
    try:
        table = pads.dataset([str(f) for f in files], format="parquet").to_table(columns=columns)
    except (pa.ArrowException, OSError) as error:
        raise DatasetError(f"{path}: corrupt Parquet data ({_first_line(error)})") from None
    absent = [n for n in (columns or SCHEMA.names[:8]) if n not in table.column_names]
    if absent:
        raise DatasetError(f"{path}: missing required columns {absent}")
    return table


def records_from_table(table: pa.Table) -> list[ClipRecord]:
    qpos_col = table.column("qpos").combine_chunks()
    rows = table.drop_columns(["qpos"]).to_pylist()
    records = []
    for i, row in enumerate(rows):
        qpos = qpos_col[i].values.flatten().to_numpy(zero_copy_only=False).reshape(-1, 36)
        records.append(ClipRecord(
            clip_id=row["clip_id"], source=row["source"], qpos=qpos, floor_z=row["floor_z"],
            category=row["category"], fps=row["fps"],
            primitives=tuple(Primitive.from_dict(p) for p in row["primitives"]),
            contact_seconds=row.get("contact_seconds") or 0.0,
            num_contact_points=row.get("num_contact_points") or 0,
            penetration_max=_or(row.get("penetration_max"), 0.0),
            penetration_rate=_or(row.get("penetration_rate"), 0.0),
            contacts_on_support=_or(row.get("contacts_on_support"), float("nan")),
            source_fps=_or(row.get("source_fps"), float("nan")),
            source_fps_assumed=bool(row.get("source_fps_assumed") or False)))
    return records


def _or(value, default: float) -> float:
    return default if value is None else float(value)
