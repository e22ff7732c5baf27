"""Stage, posture: torso contacts on a top that the torso's posture says it is not lying on.

A torso pauses over nothing whenever the body bends and holds still (hands pressing on a low box,
a grasp before a lift): the contact stage cannot tell such a pause from a touch. A torso rests on
an upward-facing top along its back or its front, and those lie level only when the torso does: a
torso contact on a support facing up (within acos(`up_cos`) of +z) during which the torso's axis,
pelvis to head, rises more than asin(`lie_sin`) above the horizontal for `upright_share` of the span
is dropped. Contacts on supports that face sideways (a backrest the torso leans on) are kept.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge.links import TORSO, in_group
from terrainforge.paramspec import param
from terrainforge.stages.evidence import Contacts, Replay


@dataclass(frozen=True)
class PostureParams:
    lie_sin: float = param(0.5, "largest sine of the torso axis' elevation (pelvis to head) for the "
                           "torso to lie on a top (30 degrees: its back or front lies level only "
                           "when it does)", ge=0, le=1)
    upright_share: float = param(0.5, "least share of a torso contact's span with the torso more "
                                 "upright than that for the contact to be dropped", gt=0, le=1)
    up_cos: float = param(0.8, "supports whose normal has z above this face up (a top, not a "
                          "backrest)", ge=-1, le=1)
    torso_links: tuple = param(TORSO, "links whose contacts the rule reads")
    pelvis_geom: str = param("pelvis_collision", "proxy at the axis' lower end")
    head_geom: str = param("head_collision", "proxy at the axis' upper end")


def torso_upright(replay: Replay, params: PostureParams = PostureParams()) -> np.ndarray | None:
    """(T,) bool: the torso axis rises more than asin(lie_sin) above the horizontal (None when the
    model lacks the proxies)."""
    names = list(replay.geom_names)
    if params.pelvis_geom not in names or params.head_geom not in names:
        return None
    p, h = names.index(params.pelvis_geom), names.index(params.head_geom)
    axis = 0.5 * (replay.seg_a[:, h] + replay.seg_b[:, h] - replay.seg_a[:, p] - replay.seg_b[:, p])
    return np.abs(axis[:, 2]) > params.lie_sin * np.linalg.norm(axis, axis=1)


def upright_torso_contacts(contacts: Contacts, replay: Replay,
                           params: PostureParams = PostureParams()) -> np.ndarray:
    """(P,) torso contacts on an upward-facing support while the torso stands upright."""
    out = np.zeros(len(contacts), bool)
    upright = torso_upright(replay, params) if len(contacts) else None
    if upright is None:
        return out
    torso = np.array([in_group(n, params.torso_links) for n in contacts.link_names], bool)[contacts.link]
    rows = np.flatnonzero(torso & (-contacts.normal[:, 2] > params.up_cos))
    if len(rows) == 0:
        return out
    csum = np.concatenate([[0], np.cumsum(upright)])
    first, last = contacts.first_frame[rows], contacts.last_frame[rows]
    out[rows] = (csum[last + 1] - csum[first]) / (last - first + 1) >= params.upright_share
    return out


def drop_upright_torso(contacts: Contacts, replay: Replay, params: PostureParams = PostureParams()) -> Contacts:
    return contacts.subset(~upright_torso_contacts(contacts, replay, params))
