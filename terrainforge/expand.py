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

from terrainforge.contact import Contacts
from terrainforge.fit import BoxFit
from terrainforge.geometry import boxes_overlap, segment_intersects_box
from terrainforge.penetration import RobotVolume


@dataclass(frozen=True)
class ExpandParams:
    """max_growth: furthest (m) a side face moves out; iterations: binary-search steps.
    tolerance: depth (m) by which the robot may touch a box (its own contact surface included).
    contact_tolerance: the same for the links that made the box's contacts, during those contacts
        and `contact_padding` frames around them (soles sink into real supports by centimetres,
        and a link is already on the support just before it comes to rest); it applies to the box
        the contacts imply, while volume added by growth must clear every link by `tolerance`.
    min_thickness: thinnest (m) horizontal box kept when the robot passes beneath it.
    max_shrink: furthest (m) a side face is pulled in when the initial box meets the robot (a seat's
        front edge under the thighs hanging over it; parts carried past the edge leave contacts too).
    thin_links: horizontal supports touched only by these (a table under the hands) grow as a slab
        first and then reach down as far as the robot allows, instead of standing on the floor first.
    min_supported: least share of the box's contacts that must stay on a shrunk contact face;
        a patch the robot keeps moving through is no support. face_band: contacts within this (m)
        of the face count as touching it."""

    max_growth: float = 0.2
    iterations: int = 10
    tolerance: float = 0.01
    contact_tolerance: float = 0.03
    contact_padding: int = 10
    min_thickness: float = 0.04
    max_shrink: float = 0.06
    thin_links: tuple = ("hand", "forearm")
    min_supported: float = 0.6
    face_band: float = 0.015


@dataclass(frozen=True)
class LocalCapsules:
    """The robot's proxies near one box, in the box's frame, with per-capsule tolerances."""

    a: np.ndarray
    b: np.ndarray
    inflate: np.ndarray      # radius - tolerance, (M, 1): the contact links sink in a little
    strict: np.ndarray       # radius - `tolerance` for every proxy: what new volume must clear
    obstacles: tuple = ()    # other primitives as (centre, rotation, half size) in the box frame

    def clear(self, lo: np.ndarray, hi: np.ndarray, strict: bool = False) -> bool:
        centre, half = (lo + hi) / 2, (hi - lo) / 2
        if any(boxes_overlap(centre, np.eye(3), half, c, r, h) for c, r, h in self.obstacles):
            return False
        if len(self.a) == 0:
            return True
        inflate = self.strict if strict else self.inflate
        return not segment_intersects_box(self.a, self.b, lo - inflate, hi + inflate).any()


def local_capsules(fit: BoxFit, volume: RobotVolume, contacts: Contacts, params: ExpandParams,
                   reach: np.ndarray) -> LocalCapsules:
    a = (volume.seg_a - fit.center) @ fit.rotation
    b = (volume.seg_b - fit.center) @ fit.rotation
    bound = reach + volume.radius[:, None]
    near = ~((np.minimum(a, b) > bound) | (np.maximum(a, b) < -bound)).any(axis=1)
    tol = np.full(len(a), params.tolerance)
    m = fit.members
    for link in np.unique(contacts.link[m]):
        spans = [(f, l) for f, l, k in zip(contacts.first_frame[m], contacts.last_frame[m], contacts.link[m])
                 if k == link]
        frames = np.zeros(volume.frame.max() + 1, bool)
        for f, l in spans:
            frames[max(0, f - params.contact_padding):l + 1 + params.contact_padding] = True
        tol[(volume.link == link) & frames[volume.frame]] = params.contact_tolerance
    inflate = (volume.radius - tol)[near, None]
    return LocalCapsules(a[near], b[near], inflate, (volume.radius[near] - params.tolerance)[:, None])


def _search(test, lo_value: float, hi_value: float, iterations: int) -> float:
    """Largest value in [lo_value, hi_value] with test(value) true, given test(lo_value) is true."""
    if test(hi_value):
        return hi_value
    for _ in range(iterations):
        mid = (lo_value + hi_value) / 2
        lo_value, hi_value = (mid, hi_value) if test(mid) else (lo_value, mid)
    return lo_value


def supported_share(fit: BoxFit, contacts: Contacts, lo: np.ndarray, hi: np.ndarray,
                    face_band: float) -> float:
    """Share of the contacts touching the box's face (within `face_band` of it) whose plan position
    lies on the (possibly shrunk) face."""
    local = (contacts.position[fit.members] - fit.center) @ fit.rotation
    local = local[np.abs(local[:, 2] - fit.half_size[2]) <= face_band]
    inside = np.all((local[:, :2] >= lo[:2] - 1e-9) & (local[:, :2] <= hi[:2] + 1e-9), axis=1)
    return float(inside.mean()) if len(inside) else 0.0


def shrink_to_clear(caps: LocalCapsules, lo: np.ndarray, hi: np.ndarray, params: ExpandParams):
    """Pull the side faces in (each by at most `max_shrink`) where the contact patch's padding
    reaches into the robot, e.g. a seat's front edge under the thighs hanging over it."""
    lo, hi = lo.copy(), hi.copy()
    for axis in (0, 1):
        for side in (-1, 1):
            def shrunk_clear(g, axis=axis, side=side):
                l, h = lo.copy(), hi.copy()
                (h if side > 0 else l)[axis] -= side * (params.max_shrink - g)
                return caps.clear(l, h)
            if not shrunk_clear(0.0):
                continue   # this face alone does not clear it; leave it
            g = _search(shrunk_clear, 0.0, params.max_shrink, params.iterations)
            (hi if side > 0 else lo)[axis] -= side * (params.max_shrink - g)
    return lo, hi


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
               params: ExpandParams = ExpandParams(), others: list[BoxFit] = ()) -> BoxFit | None:
    """The grown box, or None when even its thinnest form intersects the robot. `others` are the
    primitives it may touch but not grow into."""
    half = fit.half_size.copy()
    reach = half + np.array([params.max_growth, params.max_growth, 0.0])
    caps = replace(local_capsules(fit, volume, contacts, params, reach),
                   obstacles=local_obstacles(fit, list(others)))
    lo, hi = -half.copy(), half.copy()
    thin = fit.horizontal and all(contacts.link_names[k].endswith(params.thin_links)
                                  for k in np.unique(contacts.link[fit.members]))
    if thin:
        lo[2] = hi[2] - min(params.min_thickness, 2 * half[2])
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
                return g <= 0 or caps.clear(l, h, strict=True)
            g = _search(grown_clear, 0.0, params.max_growth, params.iterations)
            (hi if side > 0 else lo)[axis] += side * g
    if thin:
        # a table top first spreads as a slab, then reaches down as far as nothing passes beneath
        lo[2] = hi[2] - _search(lambda d: _lower_bottom_clear(caps, lo, hi, d),
                                hi[2] - lo[2], 2 * half[2], params.iterations)
    centre_local = (lo + hi) / 2
    return replace(fit, center=fit.center + fit.rotation @ centre_local, half_size=(hi - lo) / 2)


def expand_boxes(fits: list[BoxFit], volume: RobotVolume, contacts: Contacts, floor_z: float,
                 params: ExpandParams = ExpandParams()) -> list[BoxFit]:
    """Grow the boxes one after another, largest contact set first; each stops at the robot and at
    the others (grown or not yet)."""
    order = sorted(range(len(fits)), key=lambda i: (-len(fits[i].members), i))
    current: list[BoxFit | None] = list(fits)
    for i in order:
        others = [b for j, b in enumerate(current) if j != i and b is not None]
        current[i] = expand_box(fits[i], volume, contacts, floor_z, params, others)
    return [b for b in current if b is not None]
