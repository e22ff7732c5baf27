"""Stage 5, penetration: discard contact candidates that the motion itself contradicts.

Two tests, both against the robot's collision proxies at every replay frame:
- the contact point may not lie inside the robot (deeper than `margin`) at any frame outside its
  own contact (during it the point is the robot's surface; neighbouring proxies such as a seated
  G1's hip and thigh capsules overlap there, which says nothing about the terrain);
- the solid it implies may not be entered: probe points just beyond the contact surface (along
  the robot's outward normal, where the support's material would be) may never lie inside the
  robot. A shin that pauses mid-stride and then swings forward through the space in front of it,
  or a foot held up in a kick and then lowered, had nothing to touch there.

Culling: one KD-tree per proxy over its centres at the block's frames, searched against one over
the points with that proxy's own reach less the tolerance (a point deeper than `limit` inside a
capsule lies within half its length plus its radius less `limit` of its centre; a proxy no thicker
than the tolerance is never entered); exact capsule distances only for the pairs it returns. The
tests only set flags, so a contact found bad (by its point, a probe or an earlier block) is not
searched again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from terrainforge.links import HANDS, links_param
from terrainforge.paramspec import param
from terrainforge.stages.evidence import Contacts, Replay, RobotVolume


# points (contacts or probes) searched against the robot at once: their (point, capsule) pairs
# grow with the frames the robot spends near each point, so a long clip that passes the same
# place again and again would otherwise hold them all (1.9 GB on a 20-minute walk); results do
# not depend on it
POINT_CHUNK = 128
# frames of the robot volume searched at once: the tests reduce over (point, capsule) pairs, so a
# long clip is tested block by block with one block's volume and KD-trees in memory (about 4 KB a
# frame); results do not depend on it
VOLUME_FRAMES = 4096
# added to each proxy's search radius over the exact bound (half length + radius - tolerance), for
# the rounding of centres and distances: more pairs to test exactly, never fewer
SEARCH_SLACK = 1e-6


@dataclass(frozen=True)
class PenetrationParams:
    """When a contact candidate lies inside the robot, or implies a solid the robot enters."""

    margin: float = param(0.01, "depth inside the robot that counts as penetration (retargeting error "
                          "is cm-sized)", unit="m", ge=0)
    probe_depths: tuple = param((0.02, 0.05, 0.1, 0.15), "distances beyond the contact surface probed "
                                "for the implied solid", unit="m", gt=0)
    probe_margin: float = param(0.005, "the same tolerance for the probes", unit="m", ge=0)
    column_step: float = param(0.03, "upward-facing supports also probe their column down to the "
                               "floor every this (a raised support under a foot is solid for a "
                               "while)", unit="m", gt=0)
    column_depth: float = param(0.3, "deepest column probe below the contact", unit="m", ge=0)
    up_cos: float = param(0.7, "a support whose normal's z exceeds this cosine faces up and gets the "
                          "column probes", ge=-1, le=1)
    thin_links: tuple = links_param(HANDS, "contacts of these links (hands on a table top, a forearm on a "
                              "ledge) imply only a thin solid and get no column: the robot may stand "
                              "with its legs right under the table")
    thin_depth: float = param(0.04, "deepest probe of a thin_links contact (a table top is a few cm "
                              "thick)", unit="m", ge=0)
    span_padding: float = param(0.1, "time around a contact during which the robot is not tested "
                                "against its point", unit="s", ge=0)
    landing_window: float = param(0.5, "in this time before a contact starts, its own link may lie up "
                                  "to landing_margin beyond its point: a body that lands on a seat "
                                  "sinks into it at the impact and rebounds", unit="s", ge=0)
    landing_margin: float = param(0.03, "how far beyond its point, in landing_window", unit="m", ge=0)


class ProxySearch:
    """One block's volume (`RobotVolume.from_replay`: frame-major, G proxies a frame) searched proxy
    by proxy: a KD-tree per proxy over its centres, built when first searched."""

    def __init__(self, volume: RobotVolume):
        frames = int(volume.frame[-1]) - int(volume.frame[0]) + 1
        self.geoms = len(volume.frame) // frames
        assert self.geoms * frames == len(volume.frame)
        seg_a = volume.seg_a.reshape(frames, self.geoms, 3)
        seg_b = volume.seg_b.reshape(frames, self.geoms, 3)
        self.radius = volume.radius[:self.geoms]
        # the longest each proxy's segment gets in the block (they are rigid up to rounding)
        self.half = 0.5 * np.linalg.norm(seg_b - seg_a, axis=2).max(axis=0)
        self.centre = 0.5 * (seg_a + seg_b)
        self.trees: list[cKDTree | None] = [None] * self.geoms

    def tree(self, g: int) -> cKDTree:
        if self.trees[g] is None:
            self.trees[g] = cKDTree(self.centre[:, g])
        return self.trees[g]

    def pairs(self, points: np.ndarray, limit: float) -> tuple[np.ndarray, np.ndarray]:
        """(point index, capsule index of the volume) of every pair in which the point may lie deeper
        than `limit` inside the capsule (signed distance < -limit), in no particular order. A point
        that deep lies within half + radius - limit of the centre; a proxy whose radius is at most
        `limit` cannot be that deep into (its signed distance is never below -radius)."""
        found_p, found_c = [np.zeros(0, np.intp)], [np.zeros(0, np.intp)]
        if len(points):
            points_tree = cKDTree(points)
            for g in np.flatnonzero(self.radius > limit):
                reach = self.half[g] + self.radius[g] - limit + SEARCH_SLACK
                found = points_tree.sparse_distance_matrix(self.tree(g), reach, output_type="ndarray")
                found_p.append(found["i"].astype(np.intp))
                found_c.append(found["j"].astype(np.intp) * self.geoms + g)
        return np.concatenate(found_p), np.concatenate(found_c)


def point_inside_robot(volume: RobotVolume, contacts: Contacts, margin: float, padding: int,
                       landing: int = 0, landing_margin: float | None = None,
                       skip: np.ndarray | None = None, search: ProxySearch | None = None) -> np.ndarray:
    """Whether each contact point is inside the robot at some frame outside its own contact. In
    the `landing` frames before the contact, the contact's own link may lie up to `landing_margin`
    beyond the point: a body landing on a support sinks into it at the impact and rebounds.
    Contacts in `skip` (already found bad) are not tested and come back False."""
    search = search or ProxySearch(volume)
    bad = np.zeros(len(contacts), bool)
    todo = np.arange(len(contacts)) if skip is None else np.flatnonzero(~skip)
    for lo in range(0, len(todo), POINT_CHUNK):
        chunk = todo[lo:lo + POINT_CHUNK]
        pi, ci = search.pairs(contacts.position[chunk], margin)     # every limit is at least margin
        pi = chunk[pi]
        depth = volume.signed_distance(pi, ci, contacts.position)
        during = (volume.frame[ci] >= contacts.first_frame[pi] - padding) & \
                 (volume.frame[ci] <= contacts.last_frame[pi] + padding)
        limit = np.full(len(pi), margin)
        if landing > 0 and landing_margin is not None:
            own = volume.link[ci] == contacts.link[pi]
            before = (volume.frame[ci] >= contacts.first_frame[pi] - landing) & \
                     (volume.frame[ci] < contacts.first_frame[pi])
            limit[own & before] = max(margin, landing_margin)
        bad[pi[(depth < -limit) & ~during]] = True
    return bad


def probe_points(contacts: Contacts, floor_z: float, params: PenetrationParams):
    """Probe points (and the contact each belongs to) inside the solid each contact implies."""
    owners, probes = [], []
    names = np.array(contacts.link_names)[contacts.link] if len(contacts) else np.zeros(0, str)
    thin = np.array([n.endswith(params.thin_links) for n in names], bool)
    for depth in params.probe_depths:
        probed = ~thin | (depth <= params.thin_depth)
        probes.append(contacts.position[probed] + depth * contacts.normal[probed])
        owners.append(np.flatnonzero(probed))
    up = (-contacts.normal[:, 2] > params.up_cos) & ~thin
    for depth in np.arange(params.column_step, params.column_depth + 1e-9, params.column_step):
        z = contacts.position[:, 2] - depth
        below = up & (z > floor_z + params.column_step / 2)
        point = contacts.position[below].copy()
        point[:, 2] = z[below]
        probes.append(point)
        owners.append(np.flatnonzero(below))
    return np.concatenate(owners), np.concatenate(probes)


def probe_inside_robot(volume: RobotVolume, contacts: Contacts, floor_z: float,
                       params: PenetrationParams, skip: np.ndarray | None = None,
                       search: ProxySearch | None = None) -> np.ndarray:
    """Whether the solid beyond each contact surface is entered by the robot at some frame.
    Contacts in `skip` (already found bad) are not tested and come back False; nor are the further
    probes of a contact once one of its probes is found inside (the nearest depths come first)."""
    search = search or ProxySearch(volume)
    owner, probes = probe_points(contacts, floor_z, params)
    bad = np.zeros(len(contacts), bool)
    done = bad.copy() if skip is None else skip.copy()
    todo = np.flatnonzero(~done[owner])
    while len(todo):
        chunk, todo = todo[:POINT_CHUNK], todo[POINT_CHUNK:]
        pi, ci = search.pairs(probes[chunk], params.probe_margin)
        pi = chunk[pi]
        hit = owner[pi[volume.signed_distance(pi, ci, probes) < -params.probe_margin]]
        bad[hit] = done[hit] = True
        todo = todo[~done[owner[todo]]]
    return bad


def filter_penetrating(contacts: Contacts, replay: Replay, floor_z: float,
                       params: PenetrationParams = PenetrationParams()) -> Contacts:
    if len(contacts) == 0:
        return contacts
    padding = int(round(params.span_padding * replay.fps))
    landing = int(round(params.landing_window * replay.fps))
    bad = np.zeros(len(contacts), bool)
    T = replay.num_frames
    for first in range(0, T, max(1, VOLUME_FRAMES)):
        if bad.all():
            break
        volume = RobotVolume.from_replay(replay, contacts.link_names, slice(first, min(T, first + VOLUME_FRAMES)))
        search = ProxySearch(volume)
        bad |= point_inside_robot(volume, contacts, params.margin, padding, landing, params.landing_margin,
                                  skip=bad, search=search)
        bad |= probe_inside_robot(volume, contacts, floor_z, params, skip=bad, search=search)
    return contacts.subset(~bad)
