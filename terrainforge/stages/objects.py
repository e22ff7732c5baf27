"""Contacts on a moving object the clip brings along are not terrain.

Some clips carry the trajectory of the object the person handles (OmniRetarget's robot-object
clips: a box carried or pushed). Terrain does not move; an object that moves is no support of the
scene, even while it rests. That trajectory is the strongest evidence there is, so it is used
directly, in two tests:

1. *Moved with the object.* A hand contact whose sample, expressed in the object's frame, stays
   put (within `attach_tol`) over `attach_window` seconds while the object travels at least
   `min_travel` was on the object: the hand held or pushed it. The window is searched from the
   contact's start back and from its end forward by `attach_window`, because a hand rests on a box
   before lifting it and after setting it down. Only hands (`hand_links`): a pelvis or a thigh
   also keeps its place relative to a box the robot walks along with, without touching it.
2. *Within the object's reach.* The object's size is not in the file, but the hands that moved it
   touched its surface: where the hands held it, the held sample nearest the object's origin marks
   that surface, and the farthest such mark over the clip (plus `reach_margin` for retargeting error)
   bounds the part of the object the robot was seen touching. A contact closer than that to the
   object's origin at any frame of its span lies on the object. Only hand samples define the
   reach: a torso or a leg moving in step with a carried box is the body carrying the hands, not
   a contact with the box. A box's far corners can lie beyond this reach (it is a sphere through
   the held faces): contacts there are caught by test 1 only.

An object that never moves (less than `min_travel` over the clip) is left alone: it behaves as
terrain. See docs/formats.md ("Objects", and the `(T, 43)` OmniRetarget layout).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from terrainforge import paramspec
from terrainforge.geometry import quat_to_matrix
from terrainforge.links import links_param
from terrainforge.paramspec import param
from terrainforge.stages.evidence import Contacts, Replay


@dataclass(frozen=True)
class ObjectParams:
    """When contacts lie on a moving object (a carried box) rather than on terrain."""

    attach_tol: float = param(0.03, "largest drift of a sample in the object's frame that still counts "
                              "as held (retargeted hands slip on the object by a centimetre or two)",
                              unit="m", gt=0, le=0.2)
    attach_window: float = param(0.3, "time over which the object must travel while the sample holds "
                                 "still in its frame", unit="s", gt=0, le=5)
    min_travel: float = param(0.05, "object travel within a window that counts as moving (well above "
                              "the few millimetres of mocap jitter of a resting object)", unit="m",
                              gt=0, le=1)
    reach_margin: float = param(0.05, "added to the distance at which the hands touched the object: "
                                "retargeted hands float or sink 1-5 cm relative to the true surface",
                                unit="m", ge=0, le=0.2)
    hand_links: tuple = links_param(("left_hand", "right_hand"), "link groups whose samples define the "
                              "object's reach (they manipulate objects)")
    chunk: int = param(256, "samples processed at once (memory bound: T x chunk x 3 floats a few "
                       "times)", ge=1)

    def __post_init__(self) -> None:
        paramspec.check("objects", self)


def to_object_frame(points: np.ndarray, object_pose: np.ndarray) -> np.ndarray:
    """World points (T, K, 3) -> the object's frame at each frame, given its pose (T, 7) x y z, w x y z."""
    rot = quat_to_matrix(object_pose[:, 3:7])
    return np.einsum("tji,tkj->tki", rot, points - object_pose[:, None, :3])


def _window(params: ObjectParams, fps: float) -> int:
    return max(2, int(round(params.attach_window * fps)) + 1)


def moving_windows(object_pose: np.ndarray, fps: float, params: ObjectParams) -> np.ndarray:
    """(T - w + 1,) whether the object travels at least `min_travel` within the window starting at
    each frame (w = attach_window frames); any point of the object counts, so rotation does too."""
    w = _window(params, fps)
    pos = object_pose[:, :3]
    if pos.shape[0] < w:
        return np.zeros(0, dtype=bool)
    travel = np.linalg.norm(pos[w - 1:] - pos[: pos.shape[0] - w + 1], axis=1)
    return travel >= params.min_travel


def held_windows(replay: Replay, index: np.ndarray, object_pose: np.ndarray, moving: np.ndarray,
                 params: ObjectParams) -> tuple[np.ndarray, np.ndarray]:
    """For samples `index`: (held (T - w + 1, K) the sample holds still in the object's frame in a
    window where the object moves; their object-frame positions (T, K, 3))."""
    w = _window(params, replay.fps)
    pos, _ = replay.samples(index)
    local = to_object_frame(pos, object_pose)
    if moving.size == 0:
        return np.zeros((0, len(index)), dtype=bool), local
    view = np.lib.stride_tricks.sliding_window_view(local, w, axis=0)     # (T-w+1, K, 3, w)
    spread = np.linalg.norm(view.max(axis=-1) - view.min(axis=-1), axis=-1)  # (T-w+1, K)
    return (spread <= params.attach_tol) & moving[:, None], local


def object_reach(replay: Replay, object_pose: np.ndarray, params: ObjectParams = ObjectParams()) -> float:
    """How far (m) from the object's origin the hands touched it while they moved it, plus
    `reach_margin`; 0 when no hand ever moved with it.

    At each held window's first frame, the held hand sample nearest the origin marks the object's
    surface there (the rest of the hand reaches beyond it; of two holding hands the nearer one
    counts, so that a free hand that merely moves in step with the object cannot inflate the
    reach); the farthest such mark over the clip bounds the part of the object the robot was seen
    touching."""
    moving = moving_windows(object_pose, replay.fps, params)
    if not moving.any():
        return 0.0
    names = np.array(replay.link_names)
    hands = np.flatnonzero(np.isin(names[replay.sample_link], params.hand_links))
    nearest = np.full(moving.size, np.inf)      # per window start
    for start in range(0, len(hands), params.chunk):
        held, local = held_windows(replay, hands[start:start + params.chunk], object_pose, moving, params)
        dist = np.where(held, np.linalg.norm(local[: moving.size], axis=2), np.inf)   # (T-w+1, K)
        nearest = np.minimum(nearest, dist.min(axis=1, initial=np.inf))
    seen = np.isfinite(nearest)
    return float(nearest[seen].max()) + params.reach_margin if seen.any() else 0.0


def on_object(contacts: Contacts, replay: Replay, object_pose: np.ndarray | None,
              params: ObjectParams = ObjectParams()) -> np.ndarray:
    """(P,) which contacts lie on the moving object (all False without an object or when it never moves)."""
    out = np.zeros(len(contacts), dtype=bool)
    if object_pose is None or len(contacts) == 0:
        return out
    pose = np.asarray(object_pose, dtype=np.float64)
    if pose.shape != (replay.num_frames, 7):
        raise ValueError(f"object_pose must be ({replay.num_frames}, 7), got {pose.shape}")
    moving = moving_windows(pose, replay.fps, params)
    if not moving.any():
        return out
    w = _window(params, replay.fps)
    starts = moving.size
    # 1. moved with the object: a hand contact with a held window overlapping [first - w, last + w]
    hand = np.flatnonzero(np.isin(np.array(contacts.link_names)[contacts.link], params.hand_links))
    for begin in range(0, len(hand), params.chunk):
        rows = hand[begin:begin + params.chunk]
        held, _ = held_windows(replay, contacts.sample[rows], pose, moving, params)
        first = np.clip(contacts.first_frame[rows] - w, 0, starts - 1)
        last = np.clip(contacts.last_frame[rows], 0, starts - 1)
        csum = np.vstack([np.zeros((1, len(rows)), int), np.cumsum(held, axis=0)])
        cols = np.arange(len(rows))
        out[rows] = (csum[last + 1, cols] - csum[first, cols]) > 0
    # 2. within the reach of the object's origin during the contact
    reach = object_reach(replay, pose, params)
    if reach > 0.0:
        frames = np.arange(replay.num_frames)[:, None]
        for begin in range(0, len(contacts), params.chunk):
            rows = slice(begin, begin + params.chunk)
            dist = np.linalg.norm(contacts.position[None, rows] - pose[:, None, :3], axis=2)   # (T, K)
            during = (frames >= contacts.first_frame[None, rows]) & (frames <= contacts.last_frame[None, rows])
            out[rows] |= np.any(during & (dist <= reach), axis=0)
    return out


def drop_object_contacts(contacts: Contacts, replay: Replay, object_pose: np.ndarray | None,
                         params: ObjectParams = ObjectParams()) -> tuple[Contacts, Contacts]:
    """(terrain contacts, contacts on the moving object)."""
    mask = on_object(contacts, replay, object_pose, params)
    return contacts.subset(~mask), contacts.subset(mask)
