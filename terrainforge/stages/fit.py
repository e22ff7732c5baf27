"""Stage 7, fit: a box per cluster, split recursively where the box would hold large empty regions.

Upward-facing clusters (treads, seats, platforms) get gravity-aligned boxes whose yaw comes from
the minimum-area rectangle in plan of the contacts that touch the top, whose top is the contact
height and whose bottom is the floor. The top and which contacts touch it are read from the
contacts' rest points (where each contact's proxy rests on a horizontal support), not from the
samples themselves: a seated hip capsule's side samples stop as well as its lowest ones. Other clusters (backrests, walls) get slabs in the frame of their
tangent-plane PCA, `slab_thickness` deep behind the contact surface.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.geometry import min_area_rectangle
from terrainforge.links import FEET, PELVIS, SEAT_LINKS, THIGHS, TORSO, in_group, links_param
from terrainforge.paramspec import param
from terrainforge.stages.evidence import BoxFit, Contacts


@dataclass(frozen=True)
class FitParams:
    """How each cluster becomes a box, and when a box is split or merged.

    A cluster is split in two where one cut along a principal axis leaves two rectangles whose area
    is at most `split_ratio` of the whole and at least `min_empty_area` smaller; grown horizontal
    boxes at one height (2 cm) whose footprints come within `merge_gap` and together fill at least
    `merge_fill` of their union's minimum-area rectangle are merged (a split that growth has filled
    back in); boxes whose footprints overlap always are."""

    up_cos: float = param(0.8, "clusters whose mean support normal has z above this are horizontal "
                          "supports", ge=-1, le=1)
    level_band: float = param(0.006, "a horizontal support's top is the median rest height of its "
                              "contacts within this of their lowest level (parts resting on the "
                              "surface touch it, parts above it only move with them)", unit="m", ge=0)
    level_percentile: float = param(5.0, "the lowest level starts at this percentile of the rest "
                                    "heights (a few stray low points do not lower it)", unit="%",
                                    ge=0, le=100)
    touch_band: float = param(0.01, "contacts resting at most this below the top delimit the box in "
                              "plan (a swing shin below a tread's nose says nothing about its edge)",
                              unit="m", ge=0)
    hover_band: float = param(0.05, "and those at most this above it (a seated pelvis over the back of "
                              "a seat)", unit="m", ge=0)
    padding: float = param(0.02, "margin added around the points in the tangent plane (a contact patch "
                           "is not a point)", unit="m", ge=0)
    split_ratio: float = param(0.7, "a split's two rectangles together cover at most this share of "
                               "the whole", gt=0, le=1)
    min_empty_area: float = param(0.04, "and leave at least this much empty (two feet side by side on "
                                  "one tread leave too little to be split)", unit="m^2", ge=0)
    max_depth: int = param(4, "deepest split recursion", ge=0, le=16)
    slab_thickness: float = param(0.1, "depth of non-horizontal boxes (backrests, walls) behind the "
                                  "contact surface", unit="m", gt=0)
    seat_links: tuple = links_param(SEAT_LINKS, "links that sit; a horizontal support touched only by them "
                              "must be touched by both sides' hips or thighs (else a raised leg "
                              "pausing, or a post under the pelvis)")
    pelvis_links: tuple = links_param(PELVIS, "links that sit on a seat's top: where at least pelvis_min "
                                      "of their contacts are in a support, its top is set without "
                                      "the thigh_links")
    thigh_links: tuple = links_param(THIGHS, "links left out of the top of a support the pelvis sat on (a "
                                     "seated thigh slopes down past the seat's front edge towards a "
                                     "knee lower than the hip)")
    pelvis_min: int = param(3, "least contacts of the pelvis_links in a support for its top to be set "
                            "without the thigh_links (a few stray hip contacts do not make a seat)", ge=1)
    lying_links: tuple = links_param(TORSO, "links that lie on a support: one they touched is a bench or a "
                                     "bed the body lay on, not a seat (BoxFit.seat)")
    min_points: int = param(6, "smallest part a split may leave", ge=1)
    merge_gap: float = param(0.02, "grown boxes at one height whose footprints come this close may "
                             "merge", unit="m", ge=0)
    merge_fill: float = param(0.85, "when together they fill at least this share of their union's "
                              "minimum-area rectangle", ge=0, le=1)
    travel_min: float = param(0.1, "a support stood on by one foot alone is aligned with the root's "
                              "plan travel when the root moved at least this far over its contacts' "
                              "frames, widened to travel_smoothing (one climbs a tread facing its "
                              "riser; a sole patch has the foot's splayed yaw; a fast climb's stance "
                              "lasts 0.2-0.3 s)", unit="m",
                              ge=0)
    travel_smoothing: float = param(1.0, "the root's path is first averaged over this long, a gait "
                                    "cycle, which cancels the sideways sway of each step", unit="s",
                                    gt=0)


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


def plan_angle(xy: np.ndarray) -> float:
    """Yaw of the minimum-area rectangle around plan points; for (nearly) collinear points, where
    the convex hull is degenerate, the direction of their line."""
    centred = xy - xy.mean(axis=0)
    if len(xy) >= 3:
        sv = np.linalg.svd(centred, compute_uv=False)
        if sv[1] > 1e-6 * max(sv[0], 1e-12):
            try:
                return float(min_area_rectangle(xy)[2])
            except Exception:     # qhull: a hull too thin to build
                pass
    if len(xy) < 2 or np.linalg.norm(centred) < 1e-12:
        return 0.0
    direction = np.linalg.svd(centred, full_matrices=False)[2][0]
    return float(np.arctan2(direction[1], direction[0]))


def lowest_level(z: np.ndarray, band: float, percentile: float = 10.0) -> float:
    """Median height of the lowest populated level: the contacts within `band` above the
    `percentile`-th percentile (robust to a few stray low points)."""
    floor = float(np.percentile(z, percentile))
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


@dataclass(frozen=True)
class Travel:
    """The root's plan path averaged over a gait cycle (`travel_path`), and its frame rate."""

    path: np.ndarray     # (T, 2)
    fps: float


def travel_path(root_xy: np.ndarray, fps: float, params: FitParams = FitParams()) -> Travel:
    """The root's plan path (T, 2) averaged over `travel_smoothing` seconds: the root sways sideways
    with every step, and over a gait cycle the sway cancels, leaving the direction of travel."""
    from scipy.ndimage import uniform_filter1d
    size = max(1, int(round(params.travel_smoothing * fps)))
    return Travel(uniform_filter1d(np.asarray(root_xy, float), size=size, axis=0, mode="nearest"), fps)


def travel_angle(contacts: Contacts, members: np.ndarray, travel: Travel | None,
                 params: FitParams) -> float | None:
    """Yaw of the root's plan travel over the members' frames, widened to a gait cycle
    (`travel_smoothing`) around them, for supports stood on by the feet alone; None when the root
    moved less than `travel_min` or other links touched. A stance in a fast climb lasts 0.2-0.3 s,
    and the direction a tread is climbed in is the travel over the step cycle around it."""
    if travel is None or not all(in_group(contacts.link_names[k], FEET) for k in np.unique(contacts.link[members])):
        return None
    first, last = int(contacts.first_frame[members].min()), int(contacts.last_frame[members].max())
    pad = max(0, int(round(params.travel_smoothing * travel.fps)) - (last - first)) // 2
    first, last = max(0, first - pad), min(last + pad, len(travel.path) - 1)
    step = travel.path[last] - travel.path[first]
    if np.linalg.norm(step) < params.travel_min:
        return None
    return float(np.arctan2(step[1], step[0]))


def sat_on(contacts: Contacts, members: np.ndarray, params: FitParams) -> bool:
    """Whether a seated pelvis made the contacts `members`: at least `pelvis_min` of the pelvis's."""
    return sum(in_group(contacts.link_names[k], params.pelvis_links)
               for k in contacts.link[members]) >= params.pelvis_min


def is_seat(contacts: Contacts, members: np.ndarray, params: FitParams) -> bool:
    """A seat: sat on (`sat_on`) and not lain on (no contact of the `lying_links`)."""
    names = {contacts.link_names[k] for k in np.unique(contacts.link[members])}
    return sat_on(contacts, members, params) and not any(in_group(n, params.lying_links) for n in names)


def support_level(contacts: Contacts, members: np.ndarray, z: np.ndarray, params: FitParams) -> float:
    """The top of a horizontal cluster from its contacts' rest heights `z` (M,): their lowest level,
    leaving out the thighs where a seated pelvis touched it."""
    if sat_on(contacts, members, params):
        names = [contacts.link_names[k] for k in contacts.link[members]]
        keep = ~np.array([in_group(n, params.thigh_links) for n in names], bool)
        return lowest_level(z[keep], params.level_band, params.level_percentile)
    return lowest_level(z, params.level_band, params.level_percentile)


def fit_cluster(contacts: Contacts, members: np.ndarray, floor_z: float,
                params: FitParams = FitParams(), depth: int = 0,
                travel: Travel | None = None) -> list[BoxFit]:
    support = -contacts.normal[members].mean(axis=0)
    support /= np.linalg.norm(support)
    horizontal = support[2] > params.up_cos
    if horizontal:
        points = contacts.rest[members]
        top = support_level(contacts, members, points[:, 2], params)
        touching = (points[:, 2] >= top - params.touch_band) & (points[:, 2] <= top + params.hover_band)
        if touching.sum() < 3:
            touching = np.ones(len(members), bool)
        heading = travel_angle(contacts, members, travel, params)
        # two feet side by side on a support give a patch square to the travel already; one foot's
        # patch has that foot's yaw
        one_foot = len(np.unique(contacts.link[members])) == 1
        angle = heading if heading is not None and one_foot else plan_angle(points[touching, :2])
        if heading is not None and abs(np.cos(angle - heading)) < abs(np.sin(angle - heading)):
            angle += np.pi / 2     # a tread's axis 0 runs along the travel (expand's step edges)
        angle = (angle + np.pi / 2) % np.pi - np.pi / 2   # a box's yaw is defined modulo pi
        c, s = np.cos(angle), np.sin(angle)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    else:
        heading = None
        points = contacts.position[members]
        touching = np.ones(len(members), bool)
        rotation = tangent_frame(points, support)
    origin = points[touching].mean(axis=0)
    local = (points - origin) @ rotation
    lo, hi = local[touching, :2].min(axis=0), local[touching, :2].max(axis=0)
    if depth < params.max_depth and len(members) >= 2 * params.min_points:
        span_lo, span_hi = local[:, :2].min(axis=0), local[:, :2].max(axis=0)
        whole = float(np.prod(span_hi - span_lo))
        axis, cut, parts = best_cut(local[:, :2], params.min_points)
        if parts <= params.split_ratio * whole and whole - parts >= params.min_empty_area:
            side = local[:, axis] <= cut
            return (fit_cluster(contacts, members[side], floor_z, params, depth + 1, travel) +
                    fit_cluster(contacts, members[~side], floor_z, params, depth + 1, travel))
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
    return [BoxFit(center=center, half_size=half, rotation=rotation, members=members, horizontal=bool(horizontal),
                   crossed=bool(horizontal and heading is not None),
                   seat=bool(horizontal and is_seat(contacts, members, params)))]


def one_sided_seat(fit: BoxFit, contacts: Contacts, params: FitParams) -> bool:
    """A horizontal support touched only by the pelvis or by one hip or thigh: a raised leg that
    paused, or a post under the crotch of a kneeling or landing body, not a seat (sitting puts
    both hips down: on the G1's proxies they hang below the pelvis sphere once the hips flex)."""
    return fit.horizontal and one_sided(contacts, fit.members, params)


def one_sided(contacts: Contacts, members: np.ndarray, params: FitParams) -> bool:
    """Whether the contacts are all made by seat links of at most one side."""
    names = {contacts.link_names[k] for k in contacts.link[members]}
    if not all(n.endswith(params.seat_links) for n in names):
        return False
    sides = {n.split("_")[0] for n in names if n.startswith(("left_", "right_"))}
    return len(sides) < 2


def fit_boxes(contacts: Contacts, labels: np.ndarray, floor_z: float,
              params: FitParams = FitParams(), travel: Travel | None = None) -> list[BoxFit]:
    """Boxes of every cluster. The one-sided test reads the whole cluster: a seat under both hips
    may be split between them, and each part is then touched by one side only."""
    boxes: list[BoxFit] = []
    for label in range(labels.max() + 1 if len(labels) else 0):
        members = np.flatnonzero(labels == label)
        horizontal = -contacts.normal[members, 2].mean() > params.up_cos * np.linalg.norm(
            contacts.normal[members].mean(axis=0))
        if horizontal and one_sided(contacts, members, params):
            continue
        boxes.extend(fit_cluster(contacts, members, floor_z, params, travel=travel))
    return boxes


def footprints_overlap(a: BoxFit, b: BoxFit, height_tolerance: float, gap: float = 0.0,
                       fill: float = 1.0) -> bool:
    """Two horizontal boxes at one height whose plan footprints overlap (shapely polygons), or lie
    within `gap` of each other and together fill at least `fill` of their union's minimum-area
    rectangle (the two halves of a seat split between the hips, grown until they met)."""
    from shapely.geometry import Polygon
    if not (a.horizontal and b.horizontal):
        return False
    if abs((a.center[2] + a.half_size[2]) - (b.center[2] + b.half_size[2])) > height_tolerance:
        return False
    def footprint(f):
        signs = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]], float)
        return Polygon(f.center[:2] + (signs * f.half_size[:2]) @ f.rotation[:2, :2].T)
    fa, fb = footprint(a), footprint(b)
    if fa.intersection(fb).area > 0.0:
        return True
    if gap <= 0.0 or fa.distance(fb) > gap:
        return False
    union = fa.union(fb)
    return union.area >= fill * union.minimum_rotated_rectangle.area


def merge_overlapping(fits: list[BoxFit], contacts: Contacts, floor_z: float,
                      params: FitParams = FitParams(), height_tolerance: float = 0.02,
                      travel: Travel | None = None):
    """Refit as one box every group of horizontal boxes at one height whose grown footprints
    overlap (two feet's patches on one platform), or meet and together nearly fill one rectangle
    (`merge_gap`, `merge_fill`); returns (boxes, which of them are new)."""
    fits = list(fits)
    merged = [False] * len(fits)
    changed = True
    while changed:
        changed = False
        for i in range(len(fits)):
            for j in range(i + 1, len(fits)):
                if footprints_overlap(fits[i], fits[j], height_tolerance, params.merge_gap,
                                      params.merge_fill):
                    members = np.concatenate([fits[i].members, fits[j].members])
                    union = fit_cluster(contacts, members, floor_z, params, depth=params.max_depth,
                                        travel=travel)[0]
                    fits = [f for k, f in enumerate(fits) if k not in (i, j)] + [union]
                    merged = [m for k, m in enumerate(merged) if k not in (i, j)] + [True]
                    changed = True
                    break
            if changed:
                break
    return fits, merged
