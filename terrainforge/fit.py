"""Stage 7, fit: a box per cluster, split recursively where the box would hold large empty regions.

Upward-facing clusters (treads, seats, platforms) get gravity-aligned boxes whose yaw comes from
the minimum-area rectangle of the points in plan, whose top is the contact height and whose
bottom is the floor. Other clusters (backrests, walls) get slabs in the frame of their
tangent-plane PCA, `slab_thickness` deep behind the contact surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.contact import Contacts
from terrainforge.geometry import min_area_rectangle


@dataclass(frozen=True)
class FitParams:
    """up_cos: clusters whose mean support normal has z above this are horizontal supports.
    level_band: a horizontal support's top is the median of its contacts within this height (m) of
        its lowest level; parts resting on the surface touch it, parts above it only move with them
        (seated, the G1's hips rest on the seat and its pelvis sphere hangs 4 cm above). Only contacts
        whose normal is within acos(level_cos) of vertical count: on a capsule, tilted samples sit
        above the line that touches.
    padding: margin (m) added around the points in the tangent plane (a contact patch is not a point).
    A cluster is split in two where one cut along a principal axis leaves two rectangles whose area
    is at most `split_ratio` of the whole and at least `min_empty_area` (m^2) smaller (two feet side
    by side on one tread leave too little empty space to be split).
    max_depth: deepest recursion; slab_thickness: depth (m) of non-horizontal boxes;
    min_points: smallest part a split may leave.
    seat_links: links that sit; a horizontal support touched only by seat links must be touched
        by both sides' hips or thighs (else a raised leg pausing, or a post under the pelvis)."""

    up_cos: float = 0.8
    level_band: float = 0.015
    level_cos: float = 0.95
    padding: float = 0.02
    split_ratio: float = 0.7
    min_empty_area: float = 0.04
    max_depth: int = 4
    slab_thickness: float = 0.1
    seat_links: tuple = ("pelvis", "hip", "thigh")
    min_points: int = 6


@dataclass(frozen=True)
class BoxFit:
    """An oriented box: `rotation` columns are its axes in the world; axis 2 is the support normal
    (the contact face is the +z face)."""

    center: np.ndarray
    half_size: np.ndarray
    rotation: np.ndarray
    members: np.ndarray      # indices into the contacts
    horizontal: bool


def tangent_frame(points: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """Rotation whose z is `normal` and whose x is the points' main in-plane direction (PCA)."""
    normal = normal / np.linalg.norm(normal)
    centred = points - points.mean(axis=0)
    planar = centred - np.outer(centred @ normal, normal)
    if len(points) >= 2 and np.linalg.norm(planar) > 1e-9:
        _, _, vt = np.linalg.svd(planar, full_matrices=False)
        x = vt[0] - (vt[0] @ normal) * normal
    else:
        x = np.cross(normal, [0.0, 0.0, 1.0]) if abs(normal[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
        x -= (x @ normal) * normal
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(normal, x), normal], axis=1)


def lowest_level(z: np.ndarray, band: float) -> float:
    """Median height of the lowest populated level: the contacts within `band` above the 10th
    percentile (robust to a few stray low points)."""
    floor = float(np.percentile(z, 10))
    return float(np.median(z[z <= floor + band]))


def best_cut(uv: np.ndarray, min_points: int) -> tuple[int, float, float]:
    """(axis, cut value, summed area of the two parts' rectangles) of the best axis-aligned cut."""
    best = (0, 0.0, np.inf)
    for axis in (0, 1):
        order = np.argsort(uv[:, axis], kind="stable")
        ordered = uv[order]
        for k in range(min_points, len(uv) - min_points + 1):
            if ordered[k - 1, axis] == ordered[k, axis]:
                continue
            a, b = ordered[:k], ordered[k:]
            area = np.prod(np.ptp(a, axis=0)) + np.prod(np.ptp(b, axis=0))
            if area < best[2]:
                best = (axis, float((ordered[k - 1, axis] + ordered[k, axis]) / 2), float(area))
    return best


def fit_cluster(contacts: Contacts, members: np.ndarray, floor_z: float,
                params: FitParams = FitParams(), depth: int = 0) -> list[BoxFit]:
    points = contacts.position[members]
    support = -contacts.normal[members].mean(axis=0)
    support /= np.linalg.norm(support)
    horizontal = support[2] > params.up_cos
    if horizontal:
        flat = -contacts.normal[members, 2] > params.level_cos
        top = lowest_level(points[flat, 2] if flat.sum() >= 3 else points[:, 2], params.level_band)
        _, _, angle = min_area_rectangle(points[:, :2])
        angle = (angle + np.pi / 2) % np.pi - np.pi / 2   # a box's yaw is defined modulo pi
        c, s = np.cos(angle), np.sin(angle)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    else:
        rotation = tangent_frame(points, support)
    origin = points.mean(axis=0)
    local = (points - origin) @ rotation
    lo, hi = local[:, :2].min(axis=0), local[:, :2].max(axis=0)
    if depth < params.max_depth and len(members) >= 2 * params.min_points:
        whole = float(np.prod(hi - lo))
        axis, cut, parts = best_cut(local[:, :2], params.min_points)
        if parts <= params.split_ratio * whole and whole - parts >= params.min_empty_area:
            side = local[:, axis] <= cut
            return (fit_cluster(contacts, members[side], floor_z, params, depth + 1) +
                    fit_cluster(contacts, members[~side], floor_z, params, depth + 1))
    lo, hi = lo - params.padding, hi + params.padding
    if horizontal:
        bottom = min(floor_z, top - 0.01)
        centre_local = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.0])
        center = origin + rotation @ centre_local
        center[2] = (top + bottom) / 2
        half = np.array([(hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, (top - bottom) / 2])
    else:
        thickness = params.slab_thickness
        face = float(np.median(local[:, 2]))
        centre_local = np.array([(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, face - thickness / 2])
        center = origin + rotation @ centre_local
        half = np.array([(hi[0] - lo[0]) / 2, (hi[1] - lo[1]) / 2, thickness / 2])
    return [BoxFit(center=center, half_size=half, rotation=rotation, members=members, horizontal=bool(horizontal))]


def one_sided_seat(fit: BoxFit, contacts: Contacts, params: FitParams) -> bool:
    """A horizontal support touched only by the pelvis or by one hip or thigh: a raised leg that
    paused, or a post under the crotch of a kneeling or landing body, not a seat (sitting puts
    both hips down: on the G1's proxies they hang below the pelvis sphere once the hips flex)."""
    names = {contacts.link_names[k] for k in contacts.link[fit.members]}
    if not fit.horizontal or not all(n.endswith(params.seat_links) for n in names):
        return False
    sides = {n.split("_")[0] for n in names if n.startswith(("left_", "right_"))}
    return len(sides) < 2


def fit_boxes(contacts: Contacts, labels: np.ndarray, floor_z: float,
              params: FitParams = FitParams()) -> list[BoxFit]:
    boxes: list[BoxFit] = []
    for label in range(labels.max() + 1 if len(labels) else 0):
        members = np.flatnonzero(labels == label)
        boxes.extend(fit_cluster(contacts, members, floor_z, params))
    return [b for b in boxes if not one_sided_seat(b, contacts, params)]


def footprints_overlap(a: BoxFit, b: BoxFit, height_tolerance: float) -> bool:
    """Two horizontal boxes at one height whose plan footprints overlap (shapely polygons)."""
    from shapely.geometry import Polygon
    if not (a.horizontal and b.horizontal):
        return False
    if abs((a.center[2] + a.half_size[2]) - (b.center[2] + b.half_size[2])) > height_tolerance:
        return False
    def footprint(f):
        signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
        return Polygon(f.center[:2] + (signs * f.half_size[:2]) @ f.rotation[:2, :2].T)
    return footprint(a).intersection(footprint(b)).area > 0.0


def merge_overlapping(fits: list[BoxFit], contacts: Contacts, floor_z: float,
                      params: FitParams = FitParams(), height_tolerance: float = 0.02):
    """Refit as one box every group of horizontal boxes at one height whose grown footprints
    overlap (two feet's patches on one platform); returns (boxes, which of them are new)."""
    fits = list(fits)
    merged = [False] * len(fits)
    changed = True
    while changed:
        changed = False
        for i in range(len(fits)):
            for j in range(i + 1, len(fits)):
                if footprints_overlap(fits[i], fits[j], height_tolerance):
                    members = np.concatenate([fits[i].members, fits[j].members])
                    union = fit_cluster(contacts, members, floor_z, params, depth=params.max_depth)[0]
                    fits = [f for k, f in enumerate(fits) if k not in (i, j)] + [union]
                    merged = [m for k, m in enumerate(merged) if k not in (i, j)] + [True]
                    changed = True
                    break
            if changed:
                break
    return fits, merged
