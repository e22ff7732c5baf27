"""Stage 9, settle: pull box faces in until no robot proxy enters a box deeper than `max_depth`.

Expansion lets the links that made a box's contacts sink into it by `expand.contact_tolerance`
(retargeted soles and backs rest centimetres inside the support they imply) and lets grown volume
graze the robot by `expand.tolerance`. A box the robot enters is a box a simulator pushes the robot
out of, so the last stage moves faces inwards: for each proxy sample that is too deep, the face that
clears it with the smallest move relative to that face's limit (`max_lower` for the contact face,
i.e. the top of a horizontal support, which is then at the sunken link's surface; `max_pull` for
the others). The moves are then tightened so that each face moves only as far as the samples no
other face clears require. Faces only move inwards, so no new penetration can appear.

A sample counts as cleared by a face when its distance to the box with that face moved is its
radius less `max_depth`: beyond the face's plane by that much over the face, by less near an edge
or a corner, where the distance is to the edge or the corner (a thigh grazing a box's corner lowers
no top).

A link landing on a top overshoots it just before its contact starts (retargeted and resampled
feet dip 1-4 cm below the tread for a frame or two, then stand on it): within `landing_window`
before a contact of the box's own link starts, that link's samples at most `landing_depth` below
the top do not lower it. The top is where the link stood, not where it overshot.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from terrainforge.geometry import box_signed_distance
from terrainforge.paramspec import param
from terrainforge.stages.evidence import BoxFit, Contacts, RobotVolume, supported_share

# (axis, side) of each face in the box frame; the first is the contact face (+z).
FACES = ((2, 1), (0, 1), (0, -1), (1, 1), (1, -1), (2, -1))


@dataclass(frozen=True)
class SettleParams:
    """How each box's faces move in until no robot proxy enters it."""

    max_depth: float = param(0.005, "deepest entry of any robot proxy into a box that is left alone",
                             unit="m", ge=0)
    max_lower: float = param(0.03, "furthest the contact face (a support's top) may come down (to a "
                             "sunken back or sole)", unit="m", ge=0)
    max_pull: float = param(0.06, "furthest any other face may come in", unit="m", ge=0)
    segment_step: float = param(0.01, "spacing of the samples along each proxy's segment", unit="m",
                                gt=0)
    min_half_size: float = param(0.01, "a box thinner than twice this along any axis after settling is "
                                 "dropped", unit="m", ge=0)
    min_supported: float = param(0.6, "least share of the box's face contacts that must stay over its "
                                 "settled face (`evidence.supported_share`)", ge=0, le=1)
    face_band: float = param(0.015, "contacts within this of the face count", unit="m", ge=0)
    landing_window: float = param(
        0.15, "a box's own link landing on its top may enter it this long before its contact "
        "starts without lowering the top: a landing foot overshoots the tread for a frame or two "
        "(smoothing and resampling of the source), a stance lasts 0.3 s or more", unit="s", ge=0, le=1)
    landing_depth: float = param(
        0.05, "deepest overshoot below the top (m) that the landing window forgives: retargeted "
        "soles land 1-5 cm off the true surface; a link deeper than that passes through the box",
        unit="m", ge=0, le=0.2)


def proxy_samples(volume: RobotVolume, fit: BoxFit, reach: float, step: float):
    """Points along every proxy segment that comes within `reach` of the box, in the box frame,
    with their proxy's radius and the proxy's index in `volume`: ((P, 3), (P,), (P,))."""
    near, a, b = volume.near_box(fit.center, fit.rotation, lambda r: fit.half_size + (r + reach)[:, None])
    radius = volume.radius[near]
    if len(a) == 0:
        return np.zeros((0, 3)), np.zeros(0), np.zeros(0, int)
    length = np.linalg.norm(b - a, axis=1).max()
    t = np.linspace(0.0, 1.0, max(2, int(np.ceil(length / step)) + 1))
    points = a[:, None] + t[None, :, None] * (b - a)[:, None]
    return points.reshape(-1, 3), np.repeat(radius, len(t)), np.repeat(near, len(t))


def landing_proxies(volume: RobotVolume, contacts: Contacts, members: np.ndarray, frames: int) -> np.ndarray:
    """(N,) bool over the volume's proxies: those of a link in the `frames` frames before one of
    its contacts among `members` starts."""
    out = np.zeros(len(volume.frame), bool)
    if frames <= 0 or len(members) == 0:
        return out
    last = int(volume.frame.max()) + 1
    for link in np.unique(contacts.link[members]):
        before = np.zeros(last + 1, int)
        starts = np.unique(contacts.first_frame[members][contacts.link[members] == link])
        np.add.at(before, np.maximum(starts - frames, 0), 1)
        np.add.at(before, np.minimum(starts, last), -1)
        window = np.cumsum(before)[:last] > 0
        out |= (volume.link == link) & window[volume.frame]
    return out


def face_moves(points: np.ndarray, clearance: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(P, 6) inward move of each face (FACES order) that alone puts each point (P, 3) `clearance`
    (P,) away from the box [lo, hi]: beyond the face's plane by as much as the point's offsets
    outside the other faces leave to make up (the whole clearance over the face, less near an edge
    or a corner, where the distance to the box is to that edge or corner)."""
    outside = np.maximum(np.maximum(lo - points, points - hi), 0.0) ** 2     # (P, 3) squared
    total = outside.sum(axis=1)
    moves = np.empty((len(points), len(FACES)))
    for j, (axis, side) in enumerate(FACES):
        lateral = total - outside[:, axis]
        beyond = np.sqrt(np.maximum(clearance ** 2 - lateral, 0.0))
        moves[:, j] = (hi[axis] - points[:, axis] + beyond) if side > 0 else \
                      (points[:, axis] + beyond - lo[axis])
    return moves


def cheapest_moves(moves: np.ndarray, limits: np.ndarray, sweeps: int = 3) -> np.ndarray:
    """(6,) face moves, each within its limit, that clear every point some face can clear: each
    point first goes to the face cheapest for it relative to the limits, then each face is brought
    back to what the points that no other face clears still need."""
    feasible = moves <= limits
    movable = feasible.any(axis=1)
    moves, feasible = moves[movable], feasible[movable]
    out = np.zeros(len(limits))
    if len(moves) == 0:
        return out
    cost = np.where(feasible, moves / limits, np.inf)
    choice = cost.argmin(axis=1)
    for j in range(len(limits)):
        mine = choice == j
        out[j] = moves[mine, j].max() if mine.any() else 0.0
    for _ in range(sweeps):
        for j in range(len(limits)):
            others = np.delete(np.arange(len(limits)), j)
            cleared = (moves[:, others] <= out[others]).any(axis=1)
            out[j] = moves[~cleared, j].max() if (~cleared).any() else 0.0
    return out


def settle_box(fit: BoxFit, volume: RobotVolume, contacts: Contacts,
               params: SettleParams = SettleParams(), fps: float = 50.0) -> BoxFit | None:
    """The box with faces pulled in so that the robot enters it by at most `max_depth` (as far as
    the limits allow), or None when too little of it is left. `fps`: the replay's frame rate."""
    lo, hi = -fit.half_size.copy(), fit.half_size.copy()
    points, radius, proxy = proxy_samples(volume, fit, params.max_depth, params.segment_step)
    if len(points) == 0:
        return fit
    clearance = radius - params.max_depth
    inside = box_signed_distance(points, np.zeros(3), fit.half_size, np.eye(3)) < clearance
    if fit.horizontal:
        landing = landing_proxies(volume, contacts, fit.members, int(round(params.landing_window * fps)))
        inside &= ~(landing[proxy] & (points[:, 2] - radius >= hi[2] - params.landing_depth))
    if not inside.any():
        return fit
    limits = np.array([params.max_lower] + [params.max_pull] * (len(FACES) - 1))
    moves = cheapest_moves(face_moves(points[inside], clearance[inside], lo, hi), limits)
    for (axis, side), move in zip(FACES, moves):
        (hi if side > 0 else lo)[axis] -= side * move
    if np.any(hi - lo < 2 * params.min_half_size):
        return None
    if moves[1:5].any() and supported_share(fit, contacts, lo, hi, params.face_band) < params.min_supported:
        return None
    return replace(fit, center=fit.center + fit.rotation @ ((lo + hi) / 2), half_size=(hi - lo) / 2)


def settle_boxes(fits: list[BoxFit], volume: RobotVolume, contacts: Contacts,
                 params: SettleParams = SettleParams(), fps: float = 50.0) -> list[BoxFit]:
    settled = (settle_box(f, volume, contacts, params, fps) for f in fits)
    return [f for f in settled if f is not None]
