"""Stage 8, expand: grow each box laterally by binary search, never intersecting the robot.

Contact boxes are as small as the contact patches; real supports are larger and retargeting
error shifts contacts by centimetres, so each side face is pushed outwards as far as it goes
(up to `max_growth`) without the box meeting the robot at any frame. Horizontal boxes first find
their bottom: down to the floor unless the robot passes beneath (a table), in which case the
lowest clear bottom is kept. The robot's proxies from all frames are moved into the box's frame
once, so that each step of the search is one vectorized slab test.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from terrainforge.geometry import boxes_overlap, segment_intersects_box
from terrainforge.links import FEET, HANDS, in_group, links_param
from terrainforge.paramspec import param
from terrainforge.stages.evidence import BoxFit, Contacts, RobotVolume, supported_share


@dataclass(frozen=True)
class ExpandParams:
    """How far each box grows, and by how much the robot may touch it while it does."""

    max_growth: float = param(0.2, "furthest a side face moves out", unit="m", ge=0)
    crossed_growth: float = param(0.2, "furthest the faces across the travel move out on a tread the "
                                  "feet alone stood on: where its soles stop is the best evidence of "
                                  "its depth, and beyond lie the neighbouring treads' nose and riser",
                                  unit="m", ge=0)
    side_growth: float = param(0.1, "furthest the faces of a seat (BoxFit.seat) and the sides of a tread "
                               "(BoxFit.crossed, its faces along the travel) move out: nothing but the "
                               "tracker's error (the report's 93 mm Terrain MPKPE) asks for more there; a "
                               "sitter's hips and a stance's two feet cover most of a chair seat or a "
                               "stool (0.3-0.5 m), which max_growth made 0.7 m wide", unit="m", ge=0)
    iterations: int = param(10, "binary-search steps of each face's growth", ge=1, le=64)
    tolerance: float = param(0.01, "depth by which the robot may touch the box its contacts imply",
                             unit="m", ge=0)
    tolerance_share: float = param(0.5, "and at most this share of a proxy's radius (a 1 cm sole "
                                   "capsule may not lie wholly inside a box)", ge=0, le=1)
    growth_tolerance: float = param(0.005, "the same for volume added by growth, for every link (no "
                                    "deeper than settle's limit, so growth never overshoots what "
                                    "settle would take back)", unit="m", ge=0)
    contact_tolerance: float = param(0.03, "the same for the links that made the box's contacts, "
                                     "during them (soles sink into real supports by centimetres)",
                                     unit="m", ge=0)
    contact_padding: int = param(10, "frames around those contacts where contact_tolerance applies (a "
                                 "link is on the support just before it comes to rest)", unit="frames",
                                 ge=0)
    top_sink: float = param(0.03, "depth by which the links that made a horizontal box's contacts may "
                            "enter it through its top at any frame (a seated hip keeps resting after "
                            "it rolled back and its contact span ended)", unit="m", ge=0)
    growth_sink: float = param(0.005, "the same over grown volume, at least growth_tolerance (thighs "
                               "resting level with a seat reach past its front edge)", unit="m", ge=0)
    min_thickness: float = param(0.04, "thinnest horizontal box kept when the robot passes beneath it",
                                 unit="m", gt=0)
    max_shrink: float = param(0.06, "furthest a side face is pulled in when the initial box meets the "
                              "robot (a seat's front edge under the thighs hanging over it)", unit="m",
                              ge=0)
    thin_links: tuple = links_param(HANDS, "horizontal supports touched only by these (a table under the "
                              "hands) grow as a slab first and then reach down")
    thin_max_depth: float = param(0.1, "by at most this below their top: what lies under a surface only "
                                  "hands touched is not observable", unit="m", gt=0)
    min_supported: float = param(0.6, "least share of the box's contacts that must stay on a shrunk "
                                 "contact face (a patch the robot keeps moving through is no "
                                 "support)", ge=0, le=1)
    face_band: float = param(0.015, "contacts within this of the face count as touching it", unit="m",
                             ge=0)
    patch_half: float = param(0.02, "half size of the patch a contact implies by itself (the fit's "
                              "padding)", unit="m", ge=0)
    top_drop: float = param(0.02, "before growth a horizontal top comes down by up to this to the "
                            "lowest proxy resting level on its footprint", unit="m", ge=0)
    drop_step: float = param(0.01, "spacing of the samples along the proxies' segments for that",
                             unit="m", gt=0)
    level_span: float = param(0.01, "largest variation of the proxies' lower surface over a resting "
                              "level", unit="m", ge=0)
    obstacle_margin: float = param(0.01, "a grown slab meets another primitive only this far inside "
                                   "its extent across the growth (neighbouring treads' rectangles lie "
                                   "a fraction of a degree apart)", unit="m", ge=0)
    level_step: float = param(
        0.04, "treads whose tops differ by more than this are different levels of a flight: more "
        "than the 1-3 cm by which stances on one tread differ (sole drift, pitched feet), less than "
        "the lowest riser (6 cm)", unit="m", gt=0, le=0.5)
    standing_links: tuple = links_param(
        FEET, "links whose contacts keep contact_tolerance over their own patch while they last when "
        "the patch is tested (a retargeted sole's height drifts 1-3 cm over a stance as the human's "
        "foot rolls heel to toe); any other link sinking into its patch was not resting on the "
        "support (a thigh past a seat's front edge)")
    riser_clearance: float = param(
        0.06, "furthest a foot on the lower of two treads stands from the riser between them: "
        "climbing, the toe is placed 2-6 cm short of the riser ahead; descending, the heel 2-6 cm "
        "past the riser behind (stair-gait studies)", unit="m", ge=0, le=0.5)


def segment_box_distance(a: np.ndarray, b: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                         iterations: int = 40) -> np.ndarray:
    """(M,) distance from each segment a-b (M, 3) to the axis-aligned box [lo, hi] ((3,) or (M, 3);
    0 where they meet). The distance to a convex set along a segment is convex in the segment
    parameter, so a golden-section search finds its minimum."""
    centre, half = (lo + hi) / 2, (hi - lo) / 2

    def dist(t):
        p = a + t[:, None] * (b - a)
        return np.linalg.norm(np.maximum(np.abs(p - centre) - half, 0.0), axis=1)

    ratio = (np.sqrt(5.0) - 1) / 2
    t0, t1 = np.zeros(len(a)), np.ones(len(a))
    u, v = t1 - ratio * (t1 - t0), t0 + ratio * (t1 - t0)
    fu, fv = dist(u), dist(v)
    for _ in range(iterations):
        left = fu <= fv
        t1 = np.where(left, v, t1)
        t0 = np.where(left, t0, u)
        u_new = np.where(left, t1 - ratio * (t1 - t0), v)
        v_new = np.where(left, u, t0 + ratio * (t1 - t0))
        u, v = u_new, v_new
        fu_new = np.where(left, dist(u), fv)
        fv_new = np.where(left, fu, dist(v))
        fu, fv = fu_new, fv_new
    return np.minimum.reduce([fu, fv, dist(np.zeros(len(a))), dist(np.ones(len(a)))])


@dataclass(frozen=True)
class LocalCapsules:
    """The robot's proxies near one box, in the box's frame, with per-capsule tolerances.

    A proxy clears a box when its segment stays `radius - tolerance` away from it (exact
    segment-box distance; a square-edged slab test first discards the proxies that are far)."""

    a: np.ndarray
    b: np.ndarray
    clearance: np.ndarray    # (M,) radius - tolerance: the contact links sink in a little
    sink: np.ndarray         # (M,) further depth by which a proxy may rest sunk in the box's top
    strict: np.ndarray       # (M,) radius - `growth_tolerance` for every proxy: what new volume must clear
    strict_sink: np.ndarray  # (M,) the same as `sink` for new volume
    obstacles: tuple = ()    # other primitives as (centre, rotation, half size) in the box frame
    approach: np.ndarray | None = None  # (M,) the box's own links just before a contact starts
    own: np.ndarray | None = None       # (M,) the box's own links during their contacts on it

    def clear(self, lo: np.ndarray, hi: np.ndarray, strict: bool = False, margin=None,
              resting: bool = False) -> bool:
        """Whether the box [lo, hi] meets neither another primitive nor the robot. `margin` (3,):
        the box is first shrunk by this much on each axis for the primitives only. `resting`: with
        `strict`, the box's own links during their contacts (`own`) keep their contact tolerance."""
        m = np.zeros(3) if margin is None else np.asarray(margin)
        centre, half = (lo + hi) / 2, np.maximum((hi - lo) / 2 - m, 1e-6)
        if any(boxes_overlap(centre, np.eye(3), half, c, r, h) for c, r, h in self.obstacles):
            return False
        if len(self.a) == 0:
            return True
        clearance = self.strict if strict else self.clearance
        sink = self.strict_sink if strict else self.sink
        if strict and resting and self.own is not None:
            clearance = np.where(self.own, self.clearance, clearance)
            sink = np.where(self.own, self.sink, sink)
        top = np.broadcast_to(hi, self.a.shape).copy()
        top[:, 2] = np.maximum(hi[2] - sink, lo[2])
        near = segment_intersects_box(self.a, self.b, lo - clearance[:, None], top + clearance[:, None])
        if not near.any():
            return True
        k = np.flatnonzero(near)
        return not (segment_box_distance(self.a[k], self.b[k], lo, top[k]) < clearance[k]).any()


def local_capsules(fit: BoxFit, volume: RobotVolume, contacts: Contacts, params: ExpandParams,
                   reach: np.ndarray) -> LocalCapsules:
    # the proxies near the box first (`near_box`, in blocks), then their tolerances: the whole
    # volume is never held in the box frame
    near, a, b = volume.near_box(fit.center, fit.rotation, lambda r: reach + r[:, None])
    radius, link, frame = volume.radius[near], volume.link[near], volume.frame[near]
    last = volume.frame.max() + 1
    tol = np.minimum(params.tolerance, params.tolerance_share * radius)
    m = fit.members
    own = np.zeros(len(a), bool)
    for k in np.unique(contacts.link[m]):
        spans = [(f, l) for f, l, j in zip(contacts.first_frame[m], contacts.last_frame[m], contacts.link[m])
                 if j == k]
        frames = np.zeros(last, bool)
        during = np.zeros(last, bool)
        for f, l in spans:
            frames[max(0, f - params.contact_padding):l + 1 + params.contact_padding] = True
            during[f:l + 1] = True
        tol[(link == k) & frames[frame]] = params.contact_tolerance
        if in_group(contacts.link_names[k], params.standing_links):
            own |= (link == k) & during[frame]
    sink, strict_sink = np.zeros(len(a)), np.zeros(len(a))
    approach = np.zeros(len(a), bool)
    if fit.horizontal:
        resting = np.isin(link, np.unique(contacts.link[m]))
        sink[resting] = np.maximum(params.top_sink - tol[resting], 0.0)
        strict_sink[resting] = max(params.growth_sink - params.growth_tolerance, 0.0)
        for k in np.unique(contacts.link[m]):
            impact = np.zeros(last, bool)
            before = np.zeros(last, bool)
            for f in contacts.first_frame[m][contacts.link[m] == k]:
                impact[max(0, f - params.contact_padding):f + 1 + params.contact_padding] = True
                before[max(0, f - params.contact_padding):f] = True
            landing = (link == k) & impact[frame]
            strict_sink[landing] = max(params.top_sink - params.growth_tolerance, 0.0)
            approach |= (link == k) & before[frame]
    return LocalCapsules(a, b, radius - tol, sink, radius - params.growth_tolerance, strict_sink,
                         approach=approach, own=own)


def _search(test, lo_value: float, hi_value: float, iterations: int) -> float:
    """Largest value in [lo_value, hi_value] with test(value) true, given test(lo_value) is true."""
    if test(hi_value):
        return hi_value
    for _ in range(iterations):
        mid = (lo_value + hi_value) / 2
        lo_value, hi_value = (mid, hi_value) if test(mid) else (lo_value, mid)
    return lo_value


def shrink_to_clear(caps: LocalCapsules, lo: np.ndarray, hi: np.ndarray, params: ExpandParams):
    """Pull the side faces in (each by at most `max_shrink`) where the contact patch's padding
    reaches into the robot, e.g. a seat's front edge under the thighs hanging over it. When no face
    alone clears it, the two faces of one corner are pulled in together (a foot stepping down past
    a box's corner, a thigh brushing it, cut both faces there), the corner that needs least."""
    lo, hi = lo.copy(), hi.copy()

    def pulled(faces, g):
        l, h = lo.copy(), hi.copy()
        for axis, side in faces:
            (h if side > 0 else l)[axis] -= side * (params.max_shrink - g)
        return l, h

    def spare(faces):
        """How much of max_shrink pulling these faces in together leaves unused once it clears
        the robot, or None when even the whole of it does not."""
        if not caps.clear(*pulled(faces, 0.0)):
            return None
        return _search(lambda g: caps.clear(*pulled(faces, g)), 0.0, params.max_shrink, params.iterations)

    for face in (((axis, side),) for axis in (0, 1) for side in (-1, 1)):
        g = spare(face)
        if g is not None:       # else this face alone does not clear it; leave it
            lo, hi = pulled(face, g)
    if caps.clear(lo, hi):
        return lo, hi
    corners = [((0, sx), (1, sy)) for sx in (-1, 1) for sy in (-1, 1)]
    spares = [(g, corner) for corner in corners if (g := spare(corner)) is not None]
    if not spares:
        return lo, hi
    g, corner = max(spares, key=lambda item: item[0])
    return pulled(corner, g)


def prune_to_clear(fit: BoxFit, caps: LocalCapsules, contacts: Contacts, lo: np.ndarray,
                   hi: np.ndarray, params: ExpandParams):
    """The box's plan extent reduced to the contacts whose own patch (`patch_half` around the
    contact, `min_thickness` deep below the contact face) the robot leaves clear by
    `growth_tolerance` (as new volume must) at every frame: a contact on a spot the robot passes
    through at another time (a swing shin pausing over a tread's nose, a thigh that rests level
    with a seat past its front edge and sinks there as the body lands) was not on this support and
    must not stretch it there. A foot (`standing_links`), while its contacts on the box last, is
    standing there, not passing through: a retargeted sole's height drifts by 1-3 cm over a
    stance (the human's foot rolls heel to toe), so it keeps its `contact_tolerance`. Every
    contact over the box counts, at any height (the fit lets parts carried just above the top
    delimit it too). Unchanged when fewer than `min_supported` of
    them are clear: then the contacts all sink in (retargeting error) and the contact tolerances
    decide."""
    points = contacts.rest if fit.horizontal else contacts.position
    local = (points[fit.members] - fit.center) @ fit.rotation
    inside = np.all((local[:, :2] >= lo[:2] - 1e-9) & (local[:, :2] <= hi[:2] + 1e-9), axis=1)
    local = local[inside]
    if len(local) == 0:
        return lo, hi
    depth = min(params.min_thickness, hi[2] - lo[2])
    half = params.patch_half
    ok = np.array([caps.clear(np.array([p[0] - half, p[1] - half, hi[2] - depth]),
                              np.array([p[0] + half, p[1] + half, hi[2]]), strict=True, resting=True)
                   for p in local])
    if ok.all() or ok.mean() < params.min_supported:
        return lo, hi
    lo, hi = lo.copy(), hi.copy()
    lo[:2] = np.maximum(lo[:2], local[ok, :2].min(axis=0) - half)
    hi[:2] = np.minimum(hi[:2], local[ok, :2].max(axis=0) + half)
    return lo, hi


def resting_drop(caps: LocalCapsules, lo: np.ndarray, hi: np.ndarray, params: ExpandParams) -> float:
    """How far (m, at most `top_drop`) a horizontal box's top comes down so that no proxy resting
    level on its footprint lies deeper than `growth_tolerance` in it: the settle stage would lower
    it anyway, and only a top at the resting surface lets the box grow under the parts resting on
    it (a seated thigh touches the seat while the hip capsules, which made the contacts, hover
    7 mm above it). A proxy rests level when its lowest surface over the footprint varies by at
    most `level_span` (m): one that slopes down across the footprint (a thigh past a seat's front
    edge) or passes deeper is left to the clearance tests. The box's own links in the
    `contact_padding` frames before one of their contacts starts are landing, not resting (a
    retargeted foot glides onto a tread 1-3 cm below its top, then stands on it): the settle stage
    does not lower a top for them either (`settle.landing_window`)."""
    if len(caps.a) == 0:
        return 0.0
    length = float(np.linalg.norm(caps.b - caps.a, axis=1).max())
    t = np.linspace(0.0, 1.0, max(2, int(np.ceil(length / params.drop_step)) + 1))
    points = caps.a[:, None] + t[None, :, None] * (caps.b - caps.a)[:, None]      # (M, n, 3)
    bottom = points[..., 2] - (caps.strict + params.growth_tolerance)[:, None]     # radius
    over = np.all((points[..., :2] >= lo[:2]) & (points[..., :2] <= hi[:2]), axis=-1)
    rows = over.any(axis=1) & (True if caps.approach is None else ~caps.approach)
    if not rows.any():
        return 0.0
    low = np.where(over, bottom, np.inf)[rows].min(axis=1)
    high = np.where(over, bottom, -np.inf)[rows].max(axis=1)
    need = hi[2] - low - params.growth_tolerance
    level = (high - low <= params.level_span) & (need > 0.0) & (need <= params.top_drop)
    return float(need[level].max()) if level.any() else 0.0


def local_obstacles(fit: BoxFit, others: list[BoxFit]) -> tuple:
    """The other primitives that do not already overlap this one, in its frame: growth stops at
    them (a tread does not grow under the next one)."""
    out = []
    for o in others:
        if boxes_overlap(fit.center, fit.rotation, fit.half_size, o.center, o.rotation, o.half_size):
            continue
        out.append(((o.center - fit.center) @ fit.rotation, fit.rotation.T @ o.rotation, o.half_size))
    return tuple(out)


def _lower_bottom_clear(caps: LocalCapsules, lo: np.ndarray, hi: np.ndarray, depth: float) -> bool:
    """Whether the box stays clear with its bottom `depth` below its top."""
    return caps.clear(np.array([lo[0], lo[1], hi[2] - depth]), hi)


def expand_box(fit: BoxFit, volume: RobotVolume, contacts: Contacts, floor_z: float,
               params: ExpandParams = ExpandParams(), others: list[BoxFit] = (),
               edges: tuple[float, float] = (-np.inf, np.inf)) -> BoxFit | None:
    """The grown box, or None when even its thinnest form intersects the robot. `others` are the
    primitives it may touch but not grow into; `edges`: the furthest its faces along axis 0 grow
    (box frame; `step_edges`)."""
    half = fit.half_size.copy()
    reach = half + np.array([params.max_growth, params.max_growth, 0.0])
    caps = replace(local_capsules(fit, volume, contacts, params, reach),
                   obstacles=local_obstacles(fit, list(others)))
    lo, hi = -half.copy(), half.copy()
    thin = fit.horizontal and all(contacts.link_names[k].endswith(params.thin_links)
                                  for k in np.unique(contacts.link[fit.members]))
    if thin:
        lo[2] = hi[2] - min(params.min_thickness, 2 * half[2])
    lo, hi = prune_to_clear(fit, caps, contacts, lo, hi, params)
    drop = resting_drop(caps, lo, hi, params) if fit.horizontal else 0.0
    hi[2] -= drop
    if not caps.clear(lo, hi):
        lo, hi = shrink_to_clear(caps, lo, hi, params)
        if supported_share(fit, contacts, lo, hi, params.face_band) < params.min_supported:
            return None
    if not caps.clear(lo, hi):
        if not fit.horizontal or thin:
            return None
        if not _lower_bottom_clear(caps, lo, hi, params.min_thickness):
            return None
        lo[2] = hi[2] - _search(lambda d: _lower_bottom_clear(caps, lo, hi, d),
                                params.min_thickness, 2 * half[2], params.iterations)
    for axis in (0, 1):
        for side in (-1, 1):
            def grown_clear(g, axis=axis, side=side):
                # only the added slab is new: it must clear every link, the contact links included
                l, h = lo.copy(), hi.copy()
                if side > 0:
                    l[axis], h[axis] = hi[axis], hi[axis] + g
                else:
                    l[axis], h[axis] = lo[axis] - g, lo[axis]
                margin = np.full(3, params.obstacle_margin)
                margin[axis] = 0.0
                return g <= 0 or caps.clear(l, h, strict=True, margin=margin)
            reach = (params.crossed_growth if fit.crossed and axis == 0 else
                     params.side_growth if fit.seat or fit.crossed else params.max_growth)
            if axis == 0:
                reach = min(reach, max(0.0, edges[1] - hi[0] if side > 0 else lo[0] - edges[0]))
            g = _search(grown_clear, 0.0, reach, params.iterations)
            (hi if side > 0 else lo)[axis] += side * g
    if thin:
        # a table top first spreads as a slab, then reaches down as far as nothing passes beneath
        deepest = max(hi[2] - lo[2], min(2 * half[2], params.thin_max_depth))
        lo[2] = hi[2] - _search(lambda d: _lower_bottom_clear(caps, lo, hi, d),
                                hi[2] - lo[2], deepest, params.iterations)
    centre_local = (lo + hi) / 2
    return replace(fit, center=fit.center + fit.rotation @ centre_local, half_size=(hi - lo) / 2,
                   lowered=fit.lowered + drop)


def step_edges(fits: list[BoxFit], contacts: Contacts, params: ExpandParams = ExpandParams()):
    """Per box, the (low, high) positions along its axis 0 (box frame) that its faces may reach.

    A tread the feet alone stood on while travelling (`BoxFit.crossed`) ends at the step edge
    between it and the next level of the flight on either side along the travel, the nearest one
    (tops more than `level_step` apart, contacts within `max_growth` of its width). The riser
    lies in the gap between the two stances, next to the stance on the lower tread: climbers
    place the toe just short of the riser ahead, descenders the heel just past the riser behind;
    so the edge lies `riser_clearance` beyond the lower stance, and never past the gap's middle.
    The last tread of a flight ends half the gap behind it past its stance: beyond, nothing was
    stood on, and the treads of one flight are about equally deep. Other boxes: unbounded."""
    out = [(-np.inf, np.inf)] * len(fits)
    tops = np.array([f.center[2] + f.half_size[2] for f in fits])
    for i, fit in enumerate(fits):
        if not fit.crossed:
            continue
        own = (contacts.rest[fit.members] - fit.center) @ fit.rotation
        x0, x1 = own[:, 0].min(), own[:, 0].max()
        y0, y1 = own[:, 1].min() - params.max_growth, own[:, 1].max() + params.max_growth
        reach = {1: (np.inf, np.inf), -1: (np.inf, np.inf)}     # side: (gap, reach past the stance)
        for j, other in enumerate(fits):
            if j == i or not other.crossed or abs(tops[j] - tops[i]) <= params.level_step:
                continue
            local = (contacts.rest[other.members] - fit.center) @ fit.rotation
            if local[:, 1].max() < y0 or local[:, 1].min() > y1:
                continue
            if local[:, 0].min() >= x1:
                side, gap = 1, local[:, 0].min() - x1
            elif local[:, 0].max() <= x0:
                side, gap = -1, x0 - local[:, 0].max()
            else:
                continue
            near = min(gap / 2, params.riser_clearance)          # from the lower stance
            past = near if tops[j] > tops[i] else gap - near
            if gap < reach[side][0]:
                reach[side] = (gap, past)
        if np.isinf(reach[1][0]) and np.isinf(reach[-1][0]):
            continue
        for side in (1, -1):
            if np.isinf(reach[side][0]):
                reach[side] = (np.inf, reach[-side][0] / 2)       # the last tread of the flight
        out[i] = (x0 - reach[-1][1], x1 + reach[1][1])
    return out


def growth_order(fits: list[BoxFit]) -> list[int]:
    """Treads first, higher levels first: a higher tread growing back over a lower one stops at the
    foot standing on the lower one, just short of its riser, while a lower tread growing forward
    passes under the higher top unhindered (the feet there stand above it). Then the other boxes,
    largest contact set first."""
    def key(i):
        f = fits[i]
        return (0, -(f.center[2] + f.half_size[2]), i) if f.crossed else (1, -len(f.members), i)
    return sorted(range(len(fits)), key=key)


def expand_boxes(fits: list[BoxFit], volume: RobotVolume, contacts: Contacts, floor_z: float,
                 params: ExpandParams = ExpandParams()) -> list[BoxFit]:
    """Grow the boxes one after another (`growth_order`); each stops at the robot, at the others
    (grown or not yet) and at its step edges (`step_edges`)."""
    edges = step_edges(fits, contacts, params)
    current: list[BoxFit | None] = list(fits)
    for i in growth_order(fits):
        others = [b for j, b in enumerate(current) if j != i and b is not None]
        current[i] = expand_box(fits[i], volume, contacts, floor_z, params, others, edges[i])
    return [b for b in current if b is not None]
