"""Stage, hands: which hand contacts are support, and where hands rest on a top the body is on.

Hands pause in mid-air all the time (a held pose, a clip's end, arms at the sides of a body that
stands still), and the contact stage cannot tell such a pause from a touch. Two rules:

1. *A hanging arm touches nothing.* A hand or forearm contact during which the arm hangs from its
   shoulder (the shoulder-to-hand direction within acos(`hang_cos`) of straight down, for
   `hang_share` of the span) is dropped: an arm that hangs under gravity is held by its shoulder,
   and a hand that reaches out to a table, a wall or a box top the body leans on points away
   from the vertical under the shoulder.
2. *Hands rest on a top while the body is on it.* Retargeted hands reach 2-5 cm into the boxes a
   body climbs onto or sits on (data sets retarget with sphere hands, and a hand pushing on a top
   presses into it). Their proxies are no obstacle to a box the body's weight-bearing links touched
   while the hand lies at that box's height (the proxy reaches from at most `top_rise` above its
   contacts' level to at least `top_depth` below it: pressed into the top, or gripping its edge)
   within `top_reach` in plan of them, and while (or within `top_window` of
   when) the body is on it. A box no weight-bearing link touched (a table only the hands touched)
   is grown and settled against the whole robot: nothing else says where its top lies.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.links import HANDS, SUPPORT_LINKS, in_group, links_param
from terrainforge.paramspec import param
from terrainforge.stages.evidence import Contacts, Replay, RobotVolume


@dataclass(frozen=True)
class HandsParams:
    hang_cos: float = param(0.866, "least cosine between a hanging arm's shoulder-to-hand direction "
                            "and straight down (30 degrees: arms held loosely at the sides)", gt=0, le=1)
    hang_share: float = param(0.5, "least share of a hand contact's span with the arm hanging for "
                              "the contact to be dropped", gt=0, le=1)
    top_window: float = param(1.0, "a hand rests on a top this long before and after the body is "
                              "on it (hands are placed first when climbing, and leave last)",
                              unit="s", ge=0, le=5)
    top_depth: float = param(0.05, "a hand at a top reaches at least this close below the top's "
                             "contacts (retargeted sphere hands sink 2-5 cm)", unit="m", gt=0, le=0.2)
    top_rise: float = param(0.03, "a hand at a top has its lowest point at most this above the "
                            "top's contacts",
                            unit="m", gt=0, le=0.2)
    top_reach: float = param(1.0, "largest plan distance of a hand at a top from the body's "
                             "contacts on it (an arm's reach from the hips)", unit="m", gt=0, le=3)
    hand_links: tuple = links_param(HANDS, "links of the arms whose contacts and proxies these rules read")
    body_links: tuple = links_param(SUPPORT_LINKS, "weight-bearing links: a body on a top rests on these")
    sides: tuple = param(("left", "right"), "prefixes of each arm's geoms and links")
    shoulder_geom: str = param("_shoulder_yaw_collision", "suffix of the upper-arm proxy after the "
                               "side prefix (its end away from the elbow is the shoulder)")
    elbow_geom: str = param("_elbow_yaw_collision", "suffix of the elbow proxy after the side prefix")
    hand_geom: str = param("_hand_collision", "suffix of the hand proxy after the side prefix")
    chunk: int = param(256, "frames tested at once (memory: chunk x arm proxies x contacts of a span)",
                       gt=0, le=100000)


def _centre(replay: Replay, g: int) -> np.ndarray:
    return 0.5 * (replay.seg_a[:, g] + replay.seg_b[:, g])


def arm_hangs(replay: Replay, params: HandsParams = HandsParams()) -> dict[str, np.ndarray]:
    """(T,) bool per side prefix: the arm hangs from its shoulder."""
    names = list(replay.geom_names)
    out = {}
    for side in params.sides:
        try:
            upper, elbow, hand = (names.index(side + s) for s in
                                  (params.shoulder_geom, params.elbow_geom, params.hand_geom))
        except ValueError:
            continue
        elbow_at = _centre(replay, elbow)
        away_a = np.linalg.norm(replay.seg_a[:, upper] - elbow_at, axis=1) > \
            np.linalg.norm(replay.seg_b[:, upper] - elbow_at, axis=1)
        shoulder = np.where(away_a[:, None], replay.seg_a[:, upper], replay.seg_b[:, upper])
        arm = _centre(replay, hand) - shoulder
        out[side] = -arm[:, 2] >= params.hang_cos * np.linalg.norm(arm, axis=1)
    return out


def hanging_contacts(contacts: Contacts, replay: Replay, params: HandsParams = HandsParams()) -> np.ndarray:
    """(P,) hand and forearm contacts made while their arm hangs (rule 1)."""
    out = np.zeros(len(contacts), bool)
    if len(contacts) == 0:
        return out
    names = np.array(contacts.link_names)[contacts.link]
    for side, hangs in arm_hangs(replay, params).items():
        rows = np.flatnonzero([n.startswith(side) and in_group(n, params.hand_links) for n in names])
        if len(rows) == 0:
            continue
        csum = np.concatenate([[0], np.cumsum(hangs)])
        first, last = contacts.first_frame[rows], contacts.last_frame[rows]
        out[rows] = (csum[last + 1] - csum[first]) / (last - first + 1) >= params.hang_share
    return out


def drop_hanging(contacts: Contacts, replay: Replay, params: HandsParams = HandsParams()) -> Contacts:
    return contacts.subset(~hanging_contacts(contacts, replay, params))


def hands_at_tops(replay: Replay, supports: Contacts, params: HandsParams = HandsParams()) -> np.ndarray:
    """(T, V) bool: arm proxies resting at a top the body is on (rule 2)."""
    T, V = replay.seg_a.shape[:2]
    out = np.zeros((T, V), bool)
    arms = [g for g, link in enumerate(replay.geom_link) if in_group(link, params.hand_links)]
    if not arms or len(supports) == 0:
        return out
    names = np.array(supports.link_names)[supports.link]
    body = np.flatnonzero([in_group(n, params.body_links) and not in_group(n, params.hand_links) for n in names])
    if len(body) == 0:
        return out
    pad = int(round(params.top_window * replay.fps))
    rest = supports.rest[body]
    first = np.maximum(supports.first_frame[body] - pad, 0)
    last = np.minimum(supports.last_frame[body] + pad, T - 1)
    low = np.minimum(replay.seg_a[:, arms, 2], replay.seg_b[:, arms, 2]) - replay.radius[arms]    # (T, A)
    high = np.maximum(replay.seg_a[:, arms, 2], replay.seg_b[:, arms, 2]) + replay.radius[arms]
    plan = 0.5 * (replay.seg_a[:, arms, :2] + replay.seg_b[:, arms, :2])                          # (T, A, 2)
    hit = np.zeros((T, len(arms)), bool)
    # contacts of one span (a stance's sole, a seated run's seat) are tested together over its frames
    spans, group = np.unique(np.column_stack([first, last]), axis=0, return_inverse=True)
    for i, (a, b) in enumerate(spans):
        rows = np.flatnonzero(group.reshape(-1) == i)
        xy, level = rest[rows, :2], rest[rows, 2]                                                # (R, 2), (R,)
        for start in range(a, b + 1, params.chunk):
            t = slice(start, min(b + 1, start + params.chunk))
            d2 = ((plan[t, :, None, :] - xy[None, None]) ** 2).sum(axis=-1)                         # (F, A, R)
            at = (d2 <= params.top_reach ** 2) & (high[t, :, None] >= level - params.top_depth) \
                & (low[t, :, None] <= level + params.top_rise)
            hit[t] |= at.any(axis=-1)
    out[:, arms] = hit
    return out


def volume_without(volume: RobotVolume, exempt: np.ndarray) -> RobotVolume:
    """The robot volume less the proxies exempt (T, V) at their frames (flattened as the volume)."""
    keep = ~exempt.reshape(-1)
    if keep.all():
        return volume
    a, b = volume.seg_a[keep], volume.seg_b[keep]
    return RobotVolume(seg_a=a, seg_b=b, radius=volume.radius[keep], frame=volume.frame[keep],
                       link=volume.link[keep])


def bears_weight(members: np.ndarray, supports: Contacts, params: HandsParams = HandsParams()) -> bool:
    """Whether a weight-bearing link (not an arm) made any of a box's contacts."""
    return any(in_group(supports.link_names[k], params.body_links)
               and not in_group(supports.link_names[k], params.hand_links)
               for k in np.unique(supports.link[members]))
