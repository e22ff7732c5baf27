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
from terrainforge.geometry import segment_intersects_box
from terrainforge.penetration import RobotVolume


@dataclass(frozen=True)
class ExpandParams:
    """max_growth: furthest (m) a side face moves out; iterations: binary-search steps.
    tolerance: depth (m) by which the robot may touch a box (its own contact surface included).
    contact_tolerance: the same for the links that made the box's contacts, during those contacts
        (soles sink into real supports by centimetres).
    min_thickness: thinnest (m) horizontal box kept when the robot passes beneath it."""

    max_growth: float = 0.15
    iterations: int = 10
    tolerance: float = 0.01
    contact_tolerance: float = 0.03
    min_thickness: float = 0.04


@dataclass(frozen=True)
class LocalCapsules:
    """The robot's proxies near one box, in the box's frame, with per-capsule tolerances."""

    a: np.ndarray
    b: np.ndarray
    inflate: np.ndarray      # radius - tolerance, (M, 1)

    def clear(self, lo: np.ndarray, hi: np.ndarray) -> bool:
        if len(self.a) == 0:
            return True
        return not segment_intersects_box(self.a, self.b, lo - self.inflate, hi + self.inflate).any()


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
            frames[f:l + 1] = True
        tol[(volume.link == link) & frames[volume.frame]] = params.contact_tolerance
    inflate = (volume.radius - tol)[near, None]
    return LocalCapsules(a[near], b[near], inflate)


def _search(test, lo_value: float, hi_value: float, iterations: int) -> float:
    """Largest value in [lo_value, hi_value] with test(value) true, given test(lo_value) is true."""
    if test(hi_value):
        return hi_value
    for _ in range(iterations):
        mid = (lo_value + hi_value) / 2
        lo_value, hi_value = (mid, hi_value) if test(mid) else (lo_value, mid)
    return lo_value


def expand_box(fit: BoxFit, volume: RobotVolume, contacts: Contacts, floor_z: float,
               params: ExpandParams = ExpandParams()) -> BoxFit | None:
    """The grown box, or None when even its thinnest form intersects the robot."""
    half = fit.half_size.copy()
    reach = half + np.array([params.max_growth, params.max_growth, 0.0])
    caps = local_capsules(fit, volume, contacts, params, reach)
    lo, hi = -half.copy(), half.copy()
    if not caps.clear(lo, hi):
        if not fit.horizontal:
            return None
        thickness = 2 * half[2]
        def bottom_clear(depth):
            return caps.clear(np.array([lo[0], lo[1], hi[2] - depth]), hi)
        if not bottom_clear(params.min_thickness):
            return None
        depth = _search(bottom_clear, params.min_thickness, thickness, params.iterations)
        lo[2] = hi[2] - depth
    for axis in (0, 1):
        for side in (-1, 1):
            def grown_clear(g, axis=axis, side=side):
                l, h = lo.copy(), hi.copy()
                (h if side > 0 else l)[axis] += side * g
                return caps.clear(l, h)
            g = _search(grown_clear, 0.0, params.max_growth, params.iterations)
            (hi if side > 0 else lo)[axis] += side * g
    centre_local = (lo + hi) / 2
    return replace(fit, center=fit.center + fit.rotation @ centre_local, half_size=(hi - lo) / 2)


def expand_boxes(fits: list[BoxFit], volume: RobotVolume, contacts: Contacts, floor_z: float,
                 params: ExpandParams = ExpandParams()) -> list[BoxFit]:
    grown = [expand_box(f, volume, contacts, floor_z, params) for f in fits]
    return [g for g in grown if g is not None]
