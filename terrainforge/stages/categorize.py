"""Stage 10, categorize: a category for each primitive and for the clip, from geometry and links.

- chair: a horizontal support at seat height mostly touched by the pelvis, hips or thighs; a
  non-horizontal support touched by the torso next to such a seat is its backrest.
- stairs: two or more horizontal foot supports at distinct heights, each next to another.
- box: any other horizontal support touched by feet, knees or the body (platforms, boxes).
- other: the rest (hand-only contacts, walls).
The clip takes the first of stairs, chair, box, other that any of its primitives has, or `none`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.links import FEET, SEAT_LINKS, SUPPORT_LINKS, TORSO, in_group
from terrainforge.paramspec import param
from terrainforge.stages.evidence import BoxFit, Contacts

CLIP_PRIORITY = ("stairs", "chair", "box", "other")


@dataclass(frozen=True)
class CategorizeParams:
    """What makes a support a seat, a tread or a box."""

    seat_height: tuple = param((0.25, 0.8), "range of a seat's top above the floor (stools to bar "
                               "stools for a 1.3 m robot)", unit="m", ge=0, le=3)
    seat_share: float = param(0.3, "least share of a support's contacts made by pelvis, hips or thighs "
                              "for it to be a seat", ge=0, le=1)
    step_gap: float = param(0.05, "least height difference between neighbouring treads", unit="m", gt=0)
    step_reach: float = param(0.35, "largest plan distance between neighbouring treads' edges",
                              unit="m", gt=0)
    backrest_reach: float = param(0.5, "largest distance from a backrest to its seat", unit="m", gt=0)




def link_share(contacts: Contacts, members: np.ndarray, kinds: tuple[str, ...]) -> float:
    names = np.array(contacts.link_names)[contacts.link[members]]
    return float(np.mean([in_group(n, kinds) for n in names])) if len(names) else 0.0


def plan_gap(a: BoxFit, b: BoxFit) -> float:
    """Distance in plan between two boxes' footprints, by their axis-aligned bounds (0 if overlapping)."""
    def bounds(f):
        corners = np.abs(f.rotation[:2, :2]) @ f.half_size[:2]
        return f.center[:2] - corners, f.center[:2] + corners
    (alo, ahi), (blo, bhi) = bounds(a), bounds(b)
    gap = np.maximum(0.0, np.maximum(alo - bhi, blo - ahi))
    return float(np.linalg.norm(gap))


def top_height(fit: BoxFit) -> float:
    return float(fit.center[2] + fit.half_size[2])


def categorize(fits: list[BoxFit], contacts: Contacts, floor_z: float,
               params: CategorizeParams = CategorizeParams()) -> tuple[list[str], str]:
    """(category per primitive, clip category)."""
    cats = ["other"] * len(fits)
    for i, f in enumerate(fits):
        if not f.horizontal:
            continue
        height = top_height(f) - floor_z
        if link_share(contacts, f.members, SEAT_LINKS) >= params.seat_share and \
                params.seat_height[0] <= height <= params.seat_height[1]:
            cats[i] = "chair"
        elif link_share(contacts, f.members, SUPPORT_LINKS) > 0:
            cats[i] = "box"
    treads = [i for i, f in enumerate(fits)
              if cats[i] == "box" and link_share(contacts, f.members, FEET) >= 0.5]
    for i in treads:
        for j in treads:
            if i != j and abs(top_height(fits[i]) - top_height(fits[j])) >= params.step_gap and \
                    plan_gap(fits[i], fits[j]) <= params.step_reach:
                cats[i] = cats[j] = "stairs"
    seats = [f for f, c in zip(fits, cats) if c == "chair"]
    for i, f in enumerate(fits):
        if not f.horizontal and link_share(contacts, f.members, TORSO) >= 0.5 and \
                any(plan_gap(f, s) <= params.backrest_reach for s in seats):
            cats[i] = "chair"
    clip = next((c for c in CLIP_PRIORITY if c in cats), "none")
    return cats, clip
