"""The held-out evaluation split and the constructed benchmark clips (docs/wbc-eval.md).

Held-out clips are chosen per clip id by a seeded hash, not by position in the dataset: a clip
is held out iff ``blake2b(f"{seed}:{clip_id}")`` mapped to [0, 1) is below ``fraction``. The
choice is reproducible, independent of the dataset's row order, and adding clips never moves an
existing clip between the training and the evaluation side. `wbc train --holdout` trains on the
complement with the same defaults (`HOLDOUT_FRACTION`, `HOLDOUT_SEED`).

Benchmarks (all on held-out clips unless `--clips all`):

* ``standard``: clips without primitives (flat ground);
* ``terrain``: clips with primitives, their boxes in the scene;
* ``implausible``: references that cannot be executed, built from the held-out clips by
  `implausible_records` (supports removed, self-penetrating legs, joints past the G1's range);
* ``fall``: the standard references with the robot initialised in a fallen pose.
"""

from __future__ import annotations

import hashlib
from dataclasses import replace
from pathlib import Path
from typing import Sequence

import numpy as np

from terrainforge.dataset import ClipRecord, DatasetError, read_dataset, records_from_table
from terrainforge.motion import G1_JOINT_NAMES

HOLDOUT_FRACTION = 0.2
HOLDOUT_SEED = 0
BENCHMARKS = ("standard", "terrain", "implausible", "fall")

#: implausible variants: name -> what was done to the reference
IMPLAUSIBLE_KINDS = {
    "nosupport": "a terrain clip with its supports removed (stepping and sitting on air)",
    "selfpen": "legs driven through each other (hip roll crossing the midline) for the second half",
    "morph": "knees, elbows and hip pitch driven 0.6 rad past the G1's joint range for the second half",
}


def holdout_score(clip_id: str, seed: int = HOLDOUT_SEED) -> float:
    """Deterministic uniform [0, 1) score of a clip id (blake2b of ``seed:clip_id``)."""
    digest = hashlib.blake2b(f"{int(seed)}:{clip_id}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "big") / 2.0 ** 64


def is_held_out(clip_id: str, fraction: float = HOLDOUT_FRACTION, seed: int = HOLDOUT_SEED) -> bool:
    if not 0.0 <= fraction <= 1.0:
        raise ValueError(f"holdout fraction must be in [0, 1], not {fraction}")
    return holdout_score(clip_id, seed) < fraction


def split_records(records: Sequence[ClipRecord], fraction: float = HOLDOUT_FRACTION,
                  seed: int = HOLDOUT_SEED) -> tuple[list[ClipRecord], list[ClipRecord]]:
    """(training records, held-out records)."""
    train, held = [], []
    for rec in records:
        (held if is_held_out(rec.clip_id, fraction, seed) else train).append(rec)
    return train, held


def read_records(path: str | Path) -> list[ClipRecord]:
    """Records of a terrainforge dataset; errors are `ValueError`s naming the file."""
    path = Path(path)
    if not path.exists():
        raise ValueError(f"dataset not found: {path}")
    try:
        return records_from_table(read_dataset(path))
    except DatasetError as error:
        message = str(error)
        raise ValueError(message if str(path) in message else f"{path}: {message}") from error
    except OSError as error:
        raise ValueError(f"{path}: cannot read the dataset ({error})") from error


# --------------------------------------------------------------------- implausible clips --

def _joint(name: str) -> int:
    return 7 + G1_JOINT_NAMES.index(name)


def _ramp(num_frames: int, ramp_frames: int = 25) -> np.ndarray:
    """(T,) 0 in the first half, rising linearly to 1 over `ramp_frames` (0.5 s), then 1."""
    t = np.arange(num_frames)
    start = num_frames // 2
    return np.clip((t - start + 1) / ramp_frames, 0.0, 1.0)


def self_penetrating(qpos: np.ndarray) -> np.ndarray:
    """Legs crossed through each other: hip rolls driven 0.6 rad past the midline (left negative,
    right positive: each thigh swings into the other) over the second half of the clip."""
    out = np.array(qpos, np.float64, copy=True)
    w = _ramp(len(out))
    for name, sign in (("left_hip_roll_joint", -1.0), ("right_hip_roll_joint", 1.0)):
        j = _joint(name)
        out[:, j] = (1 - w) * out[:, j] + w * sign * 0.6
    return out


def morphology_incompatible(qpos: np.ndarray, joint_lower: np.ndarray, joint_upper: np.ndarray) -> np.ndarray:
    """Knees and elbows hyperextended and hip pitch past its range: each driven to 0.6 rad beyond
    the joint's lower limit over the second half (no G1 can take that pose)."""
    out = np.array(qpos, np.float64, copy=True)
    w = _ramp(len(out))
    for side in ("left", "right"):
        for part in ("knee", "elbow", "hip_pitch"):
            i = G1_JOINT_NAMES.index(f"{side}_{part}_joint")
            out[:, 7 + i] = (1 - w) * out[:, 7 + i] + w * (joint_lower[i] - 0.6)
    return out


def implausible_records(records: Sequence[ClipRecord], joint_lower: np.ndarray,
                        joint_upper: np.ndarray) -> list[ClipRecord]:
    """The Implausible benchmark built from `records`: every terrain clip without its primitives
    (``<id>#nosupport``), and every clip with self-penetrating (``#selfpen``) and
    morphology-incompatible (``#morph``) legs, keeping its scene. Deterministic."""
    out = []
    for rec in records:
        if rec.primitives:
            out.append(replace(rec, clip_id=f"{rec.clip_id}#nosupport", primitives=()))
        out.append(replace(rec, clip_id=f"{rec.clip_id}#selfpen", qpos=self_penetrating(rec.qpos)))
        out.append(replace(rec, clip_id=f"{rec.clip_id}#morph",
                           qpos=morphology_incompatible(rec.qpos, joint_lower, joint_upper)))
    return out


def benchmark_records(records: Sequence[ClipRecord], benchmark: str, joint_lower: np.ndarray,
                      joint_upper: np.ndarray) -> list[ClipRecord]:
    """The clips of one benchmark from the (held-out) records."""
    if benchmark in ("standard", "fall"):
        return [r for r in records if not r.primitives]
    if benchmark == "terrain":
        return [r for r in records if r.primitives]
    if benchmark == "implausible":
        return implausible_records(records, joint_lower, joint_upper)
    raise ValueError(f"unknown benchmark {benchmark!r}; choose from {', '.join(BENCHMARKS)} or all")
