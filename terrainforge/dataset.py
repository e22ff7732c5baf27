"""The motion-terrain dataset: one Parquet row per clip (the contract between terrainforge, wbc and users).

`write_dataset(rows, out)` writes one file when `out` ends in `.parquet`, else part files in a
directory that `pyarrow.dataset` reads as one. `read_dataset(path)` checks the schema version and
returns the table; `rows_from_table` turns it back into `ClipRecord`s.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import pyarrow as pa
import pyarrow.dataset as pads
import pyarrow.parquet as pq

SCHEMA_VERSION = "1"
ROW_GROUP_CLIPS = 32  # nested columns over ~2 GB in one row group break pyarrow's scanner

META_SCHEMA_VERSION = b"terrainforge.schema_version"
META_PACKAGE_VERSION = b"terrainforge.package_version"
META_PARAMETERS = b"terrainforge.parameters"
META_ROBOT_HASH = b"terrainforge.robot_model_sha256"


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


def dataset_metadata(parameters: dict, robot_hash: str) -> dict[bytes, bytes]:
    from terrainforge import __version__
    return {
        META_SCHEMA_VERSION: SCHEMA_VERSION.encode(),
        META_PACKAGE_VERSION: __version__.encode(),
        META_PARAMETERS: json.dumps(parameters, sort_keys=True).encode(),
        META_ROBOT_HASH: robot_hash.encode(),
    }


class DatasetWriter:
    """Appends clips in sorted batches: one `.parquet` file, or numbered part files in a directory.

    Rows are buffered and flushed every `row_group_clips`; `close()` writes what is left. A clip is
    written whole or not at all, so an interrupted run never leaves a partial row.
    """

    def __init__(self, out: str | Path, metadata: dict[bytes, bytes],
                 row_group_clips: int = ROW_GROUP_CLIPS):
        self.out = Path(out)
        self.schema = SCHEMA.with_metadata(metadata)
        self.row_group_clips = row_group_clips
        self._pending: list[ClipRecord] = []
        self._writer: pq.ParquetWriter | None = None
        self._part = 0
        self.num_written = 0
        self.single_file = self.out.suffix == ".parquet"
        if not self.single_file:
            self.out.mkdir(parents=True, exist_ok=True)
            self._part = len(list(self.out.glob("part-*.parquet")))

    def append(self, record: ClipRecord) -> None:
        self._pending.append(record)
        if len(self._pending) >= self.row_group_clips:
            self._flush()

    def _flush(self) -> None:
        if not self._pending:
            return
        table = records_to_table(self._pending).replace_schema_metadata(self.schema.metadata)
        if self.single_file:
            if self._writer is None:
                self.out.parent.mkdir(parents=True, exist_ok=True)
                self._writer = pq.ParquetWriter(self.out, self.schema)
            self._writer.write_table(table, row_group_size=self.row_group_clips)
        else:
            path = self.out / f"part-{self._part:05d}.parquet"
            pq.write_table(table, path, row_group_size=self.row_group_clips)
            self._part += 1
        self.num_written += len(self._pending)
        self._pending = []

    def close(self) -> None:
        self._flush()
        if self.single_file and self._writer is None:
            pq.write_table(records_to_table([]).replace_schema_metadata(self.schema.metadata), self.out)
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def write_dataset(records: Iterable[ClipRecord], out: str | Path, parameters: dict,
                  robot_hash: str) -> int:
    with DatasetWriter(out, dataset_metadata(parameters, robot_hash)) as writer:
        for record in records:
            writer.append(record)
    return writer.num_written


def read_metadata(path: str | Path) -> dict[str, object]:
    path = Path(path)
    files = sorted(path.glob("part-*.parquet")) if path.is_dir() else [path]
    if not files or not files[0].exists():
        raise DatasetError(f"{path}: no dataset here (expected a .parquet file or a folder of part files)")
    try:
        meta = pq.read_schema(files[0]).metadata or {}
    except Exception as error:
        raise DatasetError(f"{files[0]}: not a readable Parquet file ({error})") from error
    if META_SCHEMA_VERSION not in meta:
        raise DatasetError(f"{files[0]}: not a terrainforge dataset (no schema version in its metadata)")
    return {
        "schema_version": meta[META_SCHEMA_VERSION].decode(),
        "package_version": meta.get(META_PACKAGE_VERSION, b"").decode(),
        "parameters": json.loads(meta.get(META_PARAMETERS, b"{}")),
        "robot_model_sha256": meta.get(META_ROBOT_HASH, b"").decode(),
    }


def read_dataset(path: str | Path, columns: list[str] | None = None) -> pa.Table:
    """The whole dataset as one table, after checking it is ours and of this schema version."""
    meta = read_metadata(path)
    if meta["schema_version"] != SCHEMA_VERSION:
        raise DatasetError(f"{path}: schema version {meta['schema_version']}, this terrainforge reads "
                           f"version {SCHEMA_VERSION}; re-run `terrainforge annotate`")
    missing = [c for c in (columns or SCHEMA.names) if c not in SCHEMA.names]
    if missing:
        raise DatasetError(f"unknown columns {missing}")
    table = pads.dataset(str(path), format="parquet").to_table(columns=columns)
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
            contacts_on_support=_or(row.get("contacts_on_support"), float("nan"))))
    return records


def _or(value, default: float) -> float:
    return default if value is None else float(value)
