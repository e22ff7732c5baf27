"""Physical validation of one annotated clip, stored per clip in the dataset (the audit ranks
doubtful clips by these):

- `penetration_max` (m) and `penetration_rate` (share of frames deeper than `PENETRATION_DEPTH`,
  1 cm): how far the robot's collision proxies enter the clip's own primitives when the motion is
  replayed against them (the floor is not included: it is estimated from the same contacts);
- `contacts_on_support`: the share of all detected contacts lying within `ON_SUPPORT` (2 cm) of a
  primitive's surface or of the floor plane (NaN when there are no contacts).

Capsules are tested against boxes by their segment sampled every `SEGMENT_STEP` (>= 3 points), in
each box's frame: depth = radius - signed distance of the nearest sample to the box.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from terrainforge.geometry import box_signed_distance, quat_to_matrix

PENETRATION_DEPTH = 0.01
ON_SUPPORT = 0.02
SEGMENT_STEP = 0.02


@dataclass(frozen=True)
class Validation:
    penetration_max: float = 0.0
    penetration_rate: float = 0.0
    contacts_on_support: float = float("nan")


def penetration_per_frame(seg_a: np.ndarray, seg_b: np.ndarray, radius: np.ndarray,
                          primitives: Sequence) -> np.ndarray:
    """(T,) deepest penetration (m, >= 0) of any capsule (T, V) into any primitive."""
    T = seg_a.shape[0]
    depth = np.zeros(T)
    if not primitives or T == 0:
        return depth
    length = np.linalg.norm(seg_b[0] - seg_a[0], axis=-1).max()
    k = max(3, int(np.ceil(length / SEGMENT_STEP)) + 1)
    t = np.linspace(0.0, 1.0, k)
    for p in primitives:
        rot = quat_to_matrix(np.asarray(p.quat, float))
        half = np.asarray(p.half_size, float)
        reach = np.linalg.norm(half) + radius.max() + length
        near = np.linalg.norm(0.5 * (seg_a + seg_b) - np.asarray(p.center), axis=-1) < reach   # (T, V)
        if not near.any():
            continue
        ti, vi = np.nonzero(near)
        a, b = seg_a[ti, vi], seg_b[ti, vi]
        pts = a[:, None] + t[None, :, None] * (b - a)[:, None]
        d = radius[vi] - box_signed_distance(pts, p.center, half, rot).min(axis=1)
        np.maximum.at(depth, ti, np.maximum(d, 0.0))
    return depth


def contacts_on_support(positions: np.ndarray, primitives: Sequence, floor_z: float,
                        tolerance: float = ON_SUPPORT) -> float:
    if len(positions) == 0:
        return float("nan")
    dist = np.abs(positions[:, 2] - floor_z)
    for p in primitives:
        d = np.abs(box_signed_distance(positions, p.center, p.half_size, quat_to_matrix(np.asarray(p.quat, float))))
        dist = np.minimum(dist, d)
    return float(np.mean(dist <= tolerance))


def validate_clip(replay, primitives: Sequence, floor_z: float, contacts) -> Validation:
    """The validation figures of one clip: its replay, its primitives, floor and detected contacts."""
    depth = penetration_per_frame(replay.seg_a, replay.seg_b, replay.radius, primitives)
    return Validation(penetration_max=float(depth.max()) if len(depth) else 0.0,
                      penetration_rate=float(np.mean(depth > PENETRATION_DEPTH)) if len(depth) else 0.0,
                      contacts_on_support=contacts_on_support(contacts.position, primitives, floor_z))
