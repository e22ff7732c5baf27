"""Stage 4, floor: the ground plane's height, estimated from contacts (never assumed to be 0).

The floor is the lowest height that holds a real share of the upward-facing support contacts;
its height is the median of the contacts within `band` of that level. Contacts lower than
`floor_z + band` are the floor, not terrain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.contact import Contacts
from terrainforge.replay import Replay


@dataclass(frozen=True)
class FloorParams:
    """band: contacts within this height (m) above the floor belong to it.
    min_share: smallest share of the upward support contacts a level needs to be the floor.
    bin_size: histogram bin (m) used to find the lowest populated level.
    up_cos: a support counts as upward-facing when its normal's z exceeds this cosine."""

    band: float = 0.07
    min_share: float = 0.1
    bin_size: float = 0.01
    up_cos: float = 0.8


def support_normals(contacts: Contacts) -> np.ndarray:
    """The support's surface normal at each contact: opposite to the robot's outward normal."""
    return -contacts.normal


def estimate_floor(contacts: Contacts, replay: Replay, params: FloorParams = FloorParams()) -> float:
    up = support_normals(contacts)[:, 2] > params.up_cos
    z = contacts.position[up, 2]
    if len(z) == 0:
        # No support seen: the soles' lowest typical height stands in for the floor.
        feet = [i for i, g in enumerate(replay.geom_link) if g.endswith("foot")]
        lowest = np.minimum(replay.seg_a[:, feet, 2], replay.seg_b[:, feet, 2]) - replay.radius[feet]
        return float(np.percentile(lowest.min(axis=1), 5))
    lo = z.min()
    bins = np.arange(lo, z.max() + 2 * params.bin_size, params.bin_size)
    counts, edges = np.histogram(z, bins=bins)
    window = max(1, int(round(params.band / params.bin_size)))
    running = np.convolve(counts, np.ones(window, int), mode="full")[:len(counts)]
    first = int(np.argmax(running >= params.min_share * len(z)))
    level_top = edges[first + 1]
    near = z[(z <= level_top) & (z >= level_top - params.band)]
    return float(np.median(near))


def split_floor(contacts: Contacts, floor_z: float, params: FloorParams = FloorParams()):
    """(floor contacts, terrain candidates)."""
    on_floor = contacts.position[:, 2] < floor_z + params.band
    return contacts.subset(on_floor), contacts.subset(~on_floor)
