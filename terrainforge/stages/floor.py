"""Stage 4, floor: the ground plane's height, estimated from contacts (never assumed to be 0).

The floor is the lowest height that holds a real share of the upward-facing support contacts;
its height is the median of the contacts within `band` of that level. It is never above the
lowest level a foot stood on: where the clip starts on a tread and never touches the ground, the
floor cannot be seen, and anything higher than a stood-on level would put the robot inside it.
Contacts lower than `floor_z + band` are the floor, not terrain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.links import FEET, in_group
from terrainforge.paramspec import param
from terrainforge.stages.evidence import Contacts, Replay


@dataclass(frozen=True)
class FloorParams:
    """How the floor height is found among the upward support contacts."""

    band: float = param(0.07, "contacts within this height above the floor belong to it", unit="m",
                        gt=0, le=1)
    min_share: float = param(0.1, "smallest share of the upward support contacts a level needs to be "
                             "the floor", gt=0, le=1)
    bin_size: float = param(0.01, "histogram bin used to find the lowest populated level", unit="m",
                            gt=0, le=0.5)
    up_cos: float = param(0.8, "a support counts as upward-facing when its normal's z exceeds this "
                          "cosine", ge=-1, le=1)
    stance_points: int = param(8, "a level a foot stood on holds at least this many upward foot "
                               "contacts (one planted sole gives some tens of samples; a few stray "
                               "points are not a stance)", ge=1)
    stance_band: float = param(0.02, "within this height of each other", unit="m", gt=0)


def support_normals(contacts: Contacts) -> np.ndarray:
    """The support's surface normal at each contact: opposite to the robot's outward normal."""
    return -contacts.normal


def lowest_stance_level(contacts: Contacts, params: FloorParams = FloorParams()) -> float:
    """Median rest height of the lowest level holding `stance_points` upward foot contacts within
    `stance_band`; +inf when the feet stood nowhere."""
    names = np.array(contacts.link_names)[contacts.link] if len(contacts) else np.zeros(0, str)
    feet = np.array([in_group(n, FEET) for n in names], bool)
    z = np.sort(contacts.rest[feet & (support_normals(contacts)[:, 2] > params.up_cos), 2])
    n = params.stance_points
    if len(z) < n:
        return float("inf")
    spread = z[n - 1:] - z[:len(z) - n + 1]          # span of each run of n consecutive heights
    first = int(np.argmax(spread <= params.stance_band)) if (spread <= params.stance_band).any() else None
    if first is None:
        return float("inf")
    return float(np.median(z[(z >= z[first]) & (z <= z[first] + params.stance_band)]))


def estimate_floor(contacts: Contacts, replay: Replay, params: FloorParams = FloorParams()) -> float:
    return min(_contact_floor(contacts, replay, params), lowest_stance_level(contacts, params))


def _contact_floor(contacts: Contacts, replay: Replay, params: FloorParams) -> float:
    up = support_normals(contacts)[:, 2] > params.up_cos
    z = contacts.position[up, 2]
    if len(z) == 0:
        # No support seen: the soles' lowest typical height stands in for the floor.
        feet = [i for i, g in enumerate(replay.geom_link) if in_group(g, FEET)]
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
