"""The audit sample: stratified by clip category, seeded, tied to the dataset's content hash.

The audit folder holds `sample.json` (the dataset's SHA-256, the draw's parameters and the sampled
clips in presentation order), `previews/` and `verdicts/`. Opening an audit whose dataset has
changed since the draw is refused: verdicts must stay tied to what was judged.
"""

from __future__ import annotations

import hashlib
import json
import math
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from terrainforge.audit.verdicts import write_json_atomic
from terrainforge.dataset import ClipRecord, DatasetError

SAMPLE_FILE = "sample.json"
AUDIT_FORMAT = 1
# The report's audit strata (its table 'Audit of terrain annotations'); `none` clips have no
# raised support to judge, so they join only on request.
DEFAULT_CATEGORIES = ("stairs", "chair", "box", "other")
CATEGORY_LABELS = {"stairs": "Stairs / steps", "chair": "Chair / seat", "box": "Box / platform",
                   "other": "Other", "none": "None (no raised support)"}


class AuditError(ValueError):
    """An audit that cannot be opened or drawn: reported in one line."""


def dataset_files(path: str | Path) -> list[Path]:
    """The Parquet file, or the part files of a dataset folder, in a fixed order."""
    path = Path(path)
    files = sorted(path.glob("part-*.parquet")) if path.is_dir() else [path]
    if not files or not files[0].is_file():
        raise DatasetError(f"{path}: no dataset here (expected a .parquet file or a folder of part files)")
    return files


def dataset_hash(path: str | Path) -> str:
    """SHA-256 over the dataset's bytes (part files in name order, each name included)."""
    digest = hashlib.sha256()
    for file in dataset_files(path):
        if Path(path).is_dir():
            digest.update(file.name.encode() + b"\0")
        with open(file, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
    return digest.hexdigest()


@dataclass(frozen=True)
class SampleParams:
    """size: clips to draw in all (>= 1), split evenly across `categories`; seed: draw seed (>= 0);
    categories: the strata, in report order (clips of other categories are not drawn)."""

    size: int = 200
    seed: int = 0
    categories: tuple[str, ...] = DEFAULT_CATEGORIES

    def __post_init__(self):
        if not isinstance(self.size, int) or self.size < 1:
            raise AuditError(f"--sample {self.size}: must be a positive whole number")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise AuditError(f"--seed {self.seed}: must be a whole number >= 0")
        unknown = [c for c in self.categories if c not in CATEGORY_LABELS]
        if unknown or not self.categories:
            raise AuditError(f"--category {','.join(unknown) or '(none)'}: unknown "
                             f"(one or more of {', '.join(CATEGORY_LABELS)})")


@dataclass(frozen=True)
class SampledClip:
    """One clip of the sample, with what the page shows about it (quality figures from the dataset)."""

    index: int
    clip_id: str
    source: str
    category: str
    num_frames: int
    fps: float
    num_primitives: int
    quality: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        return {"index": self.index, "clip_id": self.clip_id, "source": self.source,
                "category": self.category, "num_frames": self.num_frames, "fps": self.fps,
                "num_primitives": self.num_primitives, "quality": self.quality}


@dataclass(frozen=True)
class Sample:
    """The drawn sample: its dataset (path and hash), parameters, per-category counts and clips."""

    dataset: str
    dataset_sha256: str
    params: SampleParams
    available: dict          # category -> clips of that category in the dataset
    clips: tuple[SampledClip, ...]

    @property
    def drawn(self) -> dict:
        counts = {c: 0 for c in self.params.categories}
        for clip in self.clips:
            counts[clip.category] += 1
        return counts

    def shortfalls(self) -> list[str]:
        """One line per category that had fewer clips than its share of the sample."""
        shares = category_shares(self.params.size, self.params.categories)
        return [f"{c}: {self.available.get(c, 0)} clips in the dataset, fewer than its share of {shares[c]}; "
                f"all {self.available.get(c, 0)} drawn" for c in self.params.categories
                if self.available.get(c, 0) < shares[c]]

    def to_dict(self) -> dict:
        return {"format": AUDIT_FORMAT, "dataset": self.dataset, "dataset_sha256": self.dataset_sha256,
                "size": self.params.size, "seed": self.params.seed,
                "categories": list(self.params.categories), "available": self.available,
                "clips": [c.to_dict() for c in self.clips]}

    @classmethod
    def from_dict(cls, d: dict) -> "Sample":
        params = SampleParams(size=d["size"], seed=d["seed"], categories=tuple(d["categories"]))
        clips = tuple(SampledClip(**c) for c in d["clips"])
        return cls(dataset=d["dataset"], dataset_sha256=d["dataset_sha256"], params=params,
                   available=dict(d["available"]), clips=clips)


def category_shares(size: int, categories: tuple[str, ...]) -> dict[str, int]:
    """`size` split evenly; the remainder goes one each to the first categories in report order."""
    base, extra = divmod(size, len(categories))
    return {c: base + (1 if i < extra else 0) for i, c in enumerate(categories)}


def _quality(record: ClipRecord) -> dict:
    def finite(value):
        value = float(value)
        return None if math.isnan(value) or math.isinf(value) else round(value, 4)
    return {"penetration_max_m": finite(record.penetration_max),
            "penetration_rate": finite(record.penetration_rate),
            "contacts_on_support": finite(record.contacts_on_support),
            "contact_seconds": finite(record.contact_seconds),
            "num_contact_points": int(record.num_contact_points),
            "floor_z_m": finite(record.floor_z)}


def draw_sample(records: list[ClipRecord], params: SampleParams, dataset: str, sha256: str) -> Sample:
    """Stratified draw without replacement: each category gets its share (all its clips when it has
    fewer), chosen by a generator seeded from (seed, category) so that one category's draw does not
    depend on which other categories exist; clips are sorted by id first so row order is irrelevant.
    The drawn clips are then shuffled (same seed) into one presentation order, so that the judge
    does not see a whole category in a row."""
    shares = category_shares(params.size, params.categories)
    by_category = {c: sorted((r for r in records if r.category == c), key=lambda r: r.clip_id)
                   for c in params.categories}
    chosen: list[ClipRecord] = []
    for category in params.categories:
        pool = by_category[category]
        rng = np.random.default_rng([params.seed, zlib.crc32(category.encode())])
        take = min(shares[category], len(pool))
        picks = np.sort(rng.choice(len(pool), size=take, replace=False)) if take else []
        chosen.extend(pool[i] for i in picks)
    order = np.random.default_rng([params.seed, len(chosen)]).permutation(len(chosen))
    clips = tuple(SampledClip(index=i, clip_id=r.clip_id, source=r.source, category=r.category,
                              num_frames=r.num_frames, fps=float(r.fps), num_primitives=len(r.primitives),
                              quality=_quality(r))
                  for i, r in enumerate(chosen[j] for j in order))
    available = {c: len(by_category[c]) for c in params.categories}
    return Sample(dataset=dataset, dataset_sha256=sha256, params=params, available=available, clips=clips)


def save_sample(folder: Path, sample: Sample) -> None:
    write_json_atomic(folder / SAMPLE_FILE, sample.to_dict())


def load_sample(folder: str | Path) -> Sample:
    path = Path(folder) / SAMPLE_FILE
    try:
        payload = json.loads(path.read_text())
        if payload.get("format") != AUDIT_FORMAT:
            raise AuditError(f"{path}: audit format {payload.get('format')}, this terrainforge reads {AUDIT_FORMAT}")
        return Sample.from_dict(payload)
    except FileNotFoundError:
        raise AuditError(f"{folder}: no audit here (no {SAMPLE_FILE}); start one with "
                         "`terrainforge audit --sample 200`") from None
    except (ValueError, KeyError, TypeError) as error:
        if isinstance(error, AuditError):
            raise
        raise AuditError(f"{path}: not a readable audit sample ({error})") from None


def check_dataset(sample: Sample, folder: Path, dataset: str | Path) -> None:
    """Refuse, in one line, to continue an audit whose dataset's bytes changed since the draw."""
    current = dataset_hash(dataset)
    if current != sample.dataset_sha256:
        raise AuditError(f"{dataset}: changed since {folder} was drawn from it (SHA-256 "
                         f"{sample.dataset_sha256[:12]}..., now {current[:12]}...); its verdicts judge the old "
                         "annotations: restore that dataset or start a new audit with --dir")
