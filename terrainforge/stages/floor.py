"""Stage 4, floor: the ground plane's height, estimated from contacts (never assumed to be 0).

The floor is the lowest height that holds a real share of the upward-facing support contacts;
its height is the median of the contacts within `band` of that level. It is never above the
lowest level a foot stood on: where the clip starts on a tread and never touches the ground, the
floor cannot be seen, and anything higher than a stood-on level would put the robot inside it.
That level is where the soles stood (the lowest point of the foot over each of its contacts),
not where the contacts' rest points lie: a retargeted foot stands pitched, and the sole samples
that rest within `contact.sole_band` of its lowest point spread that far upwards.
Contacts lower than `floor_z + band` are the floor, not terrain.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.kernels import span_medians
from terrainforge.links import FEET, in_group
from terrainforge.paramspec import param
from terrainforge.stages.evidence import Contacts, Replay, foot_geoms, sole_height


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
    stance_band: float = param(0.02, "whose soles stood within this height of each other (the foot's "
                               "lowest point over each contact's span)", unit="m", gt=0)


def support_normals(contacts: Contacts) -> np.ndarray:
    """The support's surface normal at each contact: opposite to the robot's outward normal."""
    return -contacts.normal


def stance_levels(contacts: Contacts, replay: Replay, params: FloorParams = FloorParams()):
    """((S,) sole level, (S,) contacts) of each span over which a foot made upward contacts: the
    median height of that foot's lowest point over the span's frames, and how many of the foot's
    upward contacts share the span (a stance gives all its sole samples one span)."""
    feet = np.array([in_group(n, FEET) for n in contacts.link_names], bool)[contacts.link]
    keep = feet & (support_normals(contacts)[:, 2] > params.up_cos)
    if not keep.any():
        return np.zeros(0), np.zeros(0, int)
    spans, counts = np.unique(np.stack([contacts.link[keep], contacts.first_frame[keep],
                                        contacts.last_frame[keep]], axis=1), axis=0, return_counts=True)
    soles = {k: sole_height(replay, foot_geoms(replay, contacts.link_names[k])) for k in np.unique(spans[:, 0])}
    levels = np.empty(len(spans))
    for k in soles:
        on = spans[:, 0] == k
        levels[on] = span_medians(soles[k], spans[on, 1], spans[on, 2])
    return levels, counts


def lowest_stance_level(contacts: Contacts, replay: Replay, params: FloorParams = FloorParams()) -> float:
    """Median sole level of the lowest stances: the lowest span level whose spans within
    `stance_band` above it hold `stance_points` upward foot contacts (a few stray points are not
    a stance); +inf when the feet stood nowhere."""
    levels, counts = stance_levels(contacts, replay, params)
    order = np.argsort(levels, kind="stable")
    levels, counts = levels[order], counts[order]
    end = np.searchsorted(levels, levels + params.stance_band, side="right")
    total = np.concatenate([[0], np.cumsum(counts)])
    held = total[end] - total[:len(levels)]          # contacts of the spans in [level, level + band]
    if not (held >= params.stance_points).any():
        return float("inf")
    first = int(np.argmax(held >= params.stance_points))
    return float(np.median(levels[first:end[first]]))


def estimate_floor(contacts: Contacts, replay: Replay, params: FloorParams = FloorParams()) -> float:
    return min(_contact_floor(contacts, replay, params), lowest_stance_level(contacts, replay, params))


def _contact_floor(contacts: Contacts, replay: Replay, params: FloorParams) -> float:
    up = support_normals(contacts)[:, 2] > params.up_cos
    z = contacts.position[up, 2]
    if len(z) == 0:
        # No support seen: the soles' lowest typical height stands in for the floor.
        feet = [i for i, g in enumerate(replay.geom_link) if in_group(g, FEET)]
        return float(np.percentile(sole_height(replay, feet), 5))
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
