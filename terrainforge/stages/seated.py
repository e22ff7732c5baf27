"""Stage, seated: seats from the body's posture, and the contacts a seated body does not bear weight on.

A body lowers itself onto a seat gently, often in the last second of a clip, so the impact rule of
the contact stage may see no seat at all. Posture says it instead: a body is **seated** while

- its pelvis holds its height (vertical speed under `pelvis_speed`; it may slide across the seat
  at up to `slide_speed`, shifting its weight),
- a thigh lies level (within asin(`thigh_level`) of the horizontal: sitting puts the thigh along
  the seat; the other leg may be drawn up),
- the trunk is up (torso axis within acos(`trunk_cos`) of vertical: a lying body rests along its
  back, and the contact stage finds that by its impacts), and
- the body's centre (the proxies' volume centroid, a uniform-density stand-in for the centre of
  mass) lies more than `hull_margin` outside the support hull of the feet in plan: a still body
  whose centre is not over its feet is held up by something else (a deep squat, lifting a box
  from the floor, keeps the centre over the feet and is no seat).

A seated run lasts `min_duration`, or `edge_min_duration` when it is open at the clip's first or
last frame (its true length is unknown there: a seat reached in the clip's last second). While
seated, the seat-link samples facing down under the pelvis (within `seat_reach` in plan of the
root) and within `seat_band` of the lowest of them rest on the seat: they become contacts with an
upward support, one per sample and per piece of the run over which the pelvis drifts at most
`piece_drift`, each spanning the whole run (a pelvis sliding across its seat lies, during the run,
where other pieces' points are; outside the run those points must be free).

Two kinds of contact carry no weight and are dropped from the candidates:
- feet held still while the body is seated (`seated_share` of their span): the weight is on the
  seat; the feet hang or rest lightly (they would otherwise give boxes under dangling feet);
- the torso while the body's centre lies over the feet's hull, whatever the torso's tilt: a body
  balanced on its feet carries its torso, upright or bent over to press on a low box or to grasp
  something on the floor (its torso then pauses over nothing).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

from terrainforge.links import FEET, SEAT_LINKS, TORSO, in_group, links_param
from terrainforge.paramspec import param
from terrainforge.stages.evidence import Contacts, Replay, close_gaps

DIRECTIONS = 32     # plan directions of the support-function test of the feet's hull (error < 0.5 %)
HULL_BLOCK = 2048   # frames per block of that test (memory only: the result does not depend on it)


@dataclass(frozen=True)
class SeatedParams:
    pelvis_speed: float = param(0.1, "largest vertical speed of a seated pelvis (a body sinking onto "
                                "a seat or rising from it moves at 0.2-0.5 m/s)", unit="m/s", gt=0, le=1)
    slide_speed: float = param(0.3, "largest plan speed of a seated pelvis: it may slide across its "
                               "seat, but walking moves it at 1 m/s", unit="m/s", gt=0, le=2)
    thigh_level: float = param(0.64, "sine of the largest tilt of the most level thigh from the "
                               "horizontal (40 degrees: a body perched on a seat's front edge or "
                               "a high stool slopes its thighs down that far; a walking thigh "
                               "stays 55 degrees or more from the horizontal)", gt=0, le=1)
    hull_margin: float = param(0.03, "least plan distance of the body's centre outside the feet's "
                               "support hull (a sole's retargeting error)", unit="m", ge=0, le=0.5)
    foot_speed: float = param(0.2, "foot proxies slower than this make the support hull (a foot "
                              "that bears weight stands; a swing foot moves at 1-4 m/s)",
                              unit="m/s", gt=0, le=2)
    min_duration: float = param(0.5, "shortest seated run (a pause at the bottom of a squat is "
                                "shorter)", unit="s", gt=0, le=10)
    edge_min_duration: float = param(0.2, "shortest seated run open at the clip's first or last "
                                     "frame (its length is unknown)", unit="s", gt=0, le=10)
    gap: float = param(0.15, "gaps of at most this in a seated run are closed (tracking jitter "
                       "breaks a posture for a frame or two)", unit="s", ge=0, le=2)
    smoothing_window: float = param(0.3, "Savitzky-Golay window of the pelvis speed (several "
                                    "frames: retargeted roots jitter)", unit="s", gt=0, le=2)
    seat_reach: float = param(0.12, "seat-link samples within this plan distance of the root rest "
                              "on the seat: the pelvis and the hips (the G1's hip capsules' axes lie "
                              "0.12 m beside the pelvis centre); the thighs farther out reach past a "
                              "seat's front edge", unit="m", gt=0, le=1)
    seat_band: float = param(0.02, "seat-link samples within this height of the lowest one rest "
                             "on the seat", unit="m", gt=0, le=0.2)
    down_cos: float = param(0.5, "least downward z of a sample's outward normal for it to rest on "
                            "a seat (the underside of the pelvis and hips)", gt=0, le=1)
    piece_drift: float = param(0.03, "plan drift of the pelvis that starts a new piece of seat "
                               "contacts (a sliding pelvis leaves a trail)", unit="m", gt=0, le=1)
    pose_step: float = param(0.1, "seconds between the poses averaged into a seat contact (a seated "
                             "pelvis moves slowly)", unit="s", gt=0, le=1)
    seated_share: float = param(0.5, "least share of a foot contact's span spent seated for it to "
                                "carry no weight", gt=0, le=1)
    trunk_cos: float = param(0.5, "least z of the torso's axis of a seated body (60 degrees from "
                             "vertical: a reclined seat back tilts the trunk 30-45 degrees; a lying "
                             "body rests along its back, whose own contacts the contact stage makes)",
                             gt=0, le=1)
    feet: tuple = links_param(FEET, "links whose proxies make the support hull and whose contacts a "
                        "seated body does not load")
    seat_links: tuple = links_param(SEAT_LINKS, "links a body sits on")
    torso: tuple = links_param(TORSO, "links of the trunk")


# ------------------------------------------------------------------------------------ posture
def volume_centroid(replay: Replay) -> np.ndarray:
    """(T, 3) volume-weighted centroid of all robot proxies (capsules and spheres)."""
    length = np.linalg.norm(replay.seg_b[0] - replay.seg_a[0], axis=1)              # (V,)
    r = replay.radius
    weight = np.pi * r ** 2 * length + 4.0 / 3.0 * np.pi * r ** 3                      # (V,)
    out = np.empty((replay.num_frames, 3))
    # in blocks of HULL_BLOCK frames: (T, V, 3) centres of a long clip are large (memory only)
    for a in range(0, replay.num_frames, HULL_BLOCK):
        rows = slice(a, a + HULL_BLOCK)
        centre = 0.5 * (replay.seg_a[rows] + replay.seg_b[rows])                       # (B, V, 3)
        out[rows] = np.einsum("tvi,v->ti", centre, weight) / weight.sum()
    return out


def hull_excess(points: np.ndarray, valid: np.ndarray, query: np.ndarray) -> np.ndarray:
    """(T,) how far (m) each query point (T, 2) lies outside the convex hull of the valid points
    (T, N, 2) ((T, N) bool) in plan, by the support function over DIRECTIONS directions (a lower
    bound of the true distance; 0 inside; +inf with no valid point)."""
    angle = np.linspace(0.0, 2 * np.pi, DIRECTIONS, endpoint=False)
    u = np.stack([np.cos(angle), np.sin(angle)])                                       # (2, D)
    out = np.empty(len(query))
    # frames are independent: blocks of them keep the (frames, N, D) projections small (a whole
    # 20-minute clip's would take a gigabyte); near-equal blocks, none of a single frame, whose
    # (1, 2) @ (2, D) product BLAS computes another way (last bit)
    for block in np.array_split(np.arange(len(query)), max(1, -(-len(query) // HULL_BLOCK))):
        if len(block):
            a, b = block[0], block[-1] + 1
            support = np.where(valid[a:b, :, None], points[a:b] @ u, -np.inf).max(axis=1)  # (B, D)
            out[a:b] = np.maximum((query[a:b] @ u - support).max(axis=1), 0.0)
    return out


def feet_hull_excess(replay: Replay, params: SeatedParams = SeatedParams()) -> np.ndarray:
    """(T,) plan distance of the body's centre outside the hull of the low foot proxies' ends."""
    feet = [g for g, link in enumerate(replay.geom_link) if in_group(link, params.feet)]
    if not feet or replay.num_frames < 3:
        return np.full(replay.num_frames, np.inf)
    ends = np.concatenate([replay.seg_a[:, feet], replay.seg_b[:, feet]], axis=1)      # (T, 2F, 3)
    speed = np.linalg.norm(savgol_filter(ends, smoothing(replay, params), 2, deriv=1,
                                         delta=1.0 / replay.fps, axis=0), axis=-1)
    return hull_excess(ends[..., :2], speed < params.foot_speed, volume_centroid(replay)[:, :2])


def smoothing(replay: Replay, params: SeatedParams) -> int:
    """Odd Savitzky-Golay window (frames) of `smoothing_window`, at least 3, at most the clip."""
    T = replay.num_frames
    return min(max(3, int(round(params.smoothing_window * replay.fps)) | 1), T if T % 2 else T - 1)


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """(first, last) frames of each run of True in a (T,) mask."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1))


def seated_runs(replay: Replay, params: SeatedParams = SeatedParams()) -> list[tuple[int, int]]:
    """(first, last) frames of each seated run (see the module doc)."""
    T, fps = replay.num_frames, replay.fps
    window = smoothing(replay, params)
    if window < 3:
        return []
    vel = savgol_filter(replay.root_pos, window, 2, deriv=1, delta=1.0 / fps, axis=0)
    still = (np.abs(vel[:, 2]) < params.pelvis_speed) & (np.linalg.norm(vel[:, :2], axis=1) < params.slide_speed)
    thighs = [g for g, link in enumerate(replay.geom_link) if in_group(link, ("thigh",))]
    level = np.abs(replay.geom_rot[:, thighs, 2, 2]).min(axis=1) < params.thigh_level if thighs \
        else np.zeros(T, bool)
    off_feet = feet_hull_excess(replay, params) > params.hull_margin
    seated = close_gaps(still & level & off_feet & trunk_up(replay, params.trunk_cos, params),
                              int(round(params.gap * fps)))
    out = []
    for a, b in runs(seated):
        edge = a == 0 or b == T - 1
        if b - a + 1 >= int(np.ceil((params.edge_min_duration if edge else params.min_duration) * fps)):
            out.append((int(a), int(b)))
    return out


def trunk_up(replay: Replay, cos: float, params: SeatedParams) -> np.ndarray:
    """(T,) bool: the torso's axis is within acos(cos) of vertical (either end up)."""
    axes = [g for g, link in enumerate(replay.geom_link) if in_group(link, params.torso)]
    if not axes:
        return np.ones(replay.num_frames, bool)
    return np.abs(replay.geom_rot[:, axes[0], 2, 2]) >= cos


def in_runs(spans: list[tuple[int, int]], num_frames: int) -> np.ndarray:
    mask = np.zeros(num_frames, bool)
    for a, b in spans:
        mask[a:b + 1] = True
    return mask


# ------------------------------------------------------------------------------ seat contacts
def pieces(root_xy: np.ndarray, first: int, last: int, drift: float) -> list[tuple[int, int]]:
    """Consecutive frame ranges of [first, last] over each of which the root (T, 2) stays within
    `drift` of where the range began."""
    out, start = [], first
    for t in range(first + 1, last + 1):
        if np.linalg.norm(root_xy[t] - root_xy[start]) > drift:
            out.append((start, t - 1))
            start = t
    out.append((start, last))
    return out


def samples_at(replay: Replay, index: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World positions and normals (F, K, 3) of the samples `index` (K,) at the frames (F,)."""
    g = replay.sample_geom[index]
    rot = replay.geom_rot[frames][:, g]                                                # (F, K, 3, 3)
    pos = replay.geom_pos[frames][:, g] + np.einsum("fkij,kj->fki", rot, replay.sample_local[index])
    return pos, np.einsum("fkij,kj->fki", rot, replay.normal_local[index])


def seat_contacts(replay: Replay, spans: list[tuple[int, int]],
                  params: SeatedParams = SeatedParams()) -> Contacts:
    """Contacts of the seat-link samples resting on the seat during each seated run."""
    seat = np.flatnonzero([in_group(replay.link_names[l], params.seat_links) for l in replay.sample_link])
    step = max(1, int(round(params.pose_step * replay.fps)))
    rows = []
    for first, last in spans:
        for a, b in pieces(replay.root_pos[:, :2], first, last, params.piece_drift):
            frames = np.arange(a, b + 1, step)
            pos, nrm = samples_at(replay, seat, frames)                                # (F, K, 3)
            near = np.linalg.norm(pos[..., :2] - replay.root_pos[frames, None, :2], axis=-1) <= params.seat_reach
            under = near & (nrm[..., 2] < -params.down_cos)
            lowest = np.where(under, pos[..., 2], np.inf).min(axis=1, keepdims=True)    # (F, 1)
            resting = under & (pos[..., 2] <= lowest + params.seat_band)
            keep = resting.mean(axis=0) >= 0.5
            for k in np.flatnonzero(keep):
                rows.append((pos[resting[:, k], k].mean(axis=0), seat[k], first, last))
    link_names = replay.link_names
    if not rows:
        z3, z = np.zeros((0, 3)), np.zeros(0, int)
        return Contacts(z3, z3, z, z, z, z, link_names, z3)
    position = np.array([r[0] for r in rows])
    sample = np.array([r[1] for r in rows], int)
    return Contacts(position=position, normal=np.tile([0.0, 0.0, -1.0], (len(rows), 1)),
                    link=replay.sample_link[sample].astype(int), sample=sample,
                    first_frame=np.array([r[2] for r in rows], int),
                    last_frame=np.array([r[3] for r in rows], int),
                    link_names=link_names, rest_position=position.copy())


def concat(a: Contacts, b: Contacts) -> Contacts:
    """Both clouds in one (same link names)."""
    if len(b) == 0:
        return a
    return Contacts(np.concatenate([a.position, b.position]), np.concatenate([a.normal, b.normal]),
                    np.concatenate([a.link, b.link]), np.concatenate([a.sample, b.sample]),
                    np.concatenate([a.first_frame, b.first_frame]),
                    np.concatenate([a.last_frame, b.last_frame]), a.link_names,
                    np.concatenate([a.rest, b.rest]))


# ------------------------------------------------------------------------------ weightless contacts
def span_share(contacts: Contacts, mask: np.ndarray) -> np.ndarray:
    """(P,) share of each contact's frames at which the (T,) mask holds."""
    csum = np.concatenate([[0], np.cumsum(mask)])
    return (csum[contacts.last_frame + 1] - csum[contacts.first_frame]) / (contacts.last_frame - contacts.first_frame + 1)


def weightless(contacts: Contacts, replay: Replay, spans: list[tuple[int, int]],
               params: SeatedParams = SeatedParams()) -> np.ndarray:
    """(P,) contacts that bear no weight: feet held still while seated, a torso over balanced feet."""
    if len(contacts) == 0:
        return np.zeros(0, bool)
    T = replay.num_frames
    names = np.array(contacts.link_names)[contacts.link]
    feet = np.array([in_group(n, params.feet) for n in names], bool)
    torso = np.array([in_group(n, params.torso) for n in names], bool)
    out = feet & (span_share(contacts, in_runs(spans, T)) >= params.seated_share)
    if torso.any():
        balanced = feet_hull_excess(replay, params) <= params.hull_margin
        out |= torso & (span_share(contacts, balanced) > 0.5)
    return out


def seated_supports(candidates: Contacts, replay: Replay, floor_z: float, band: float,
                    params: SeatedParams = SeatedParams()) -> tuple[Contacts, list[tuple[int, int]]]:
    """(candidates less the weightless contacts plus the seat contacts above the floor band, the
    seated runs)."""
    spans = seated_runs(replay, params)
    kept = candidates.subset(~weightless(candidates, replay, spans, params))
    seats = seat_contacts(replay, spans, params)
    seats = seats.subset(seats.position[:, 2] >= floor_z + band)
    return concat(kept, seats), spans
