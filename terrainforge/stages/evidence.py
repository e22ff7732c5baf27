"""The evidence the pipeline stages pass to each other: the replay, the contact cloud, fitted boxes
and the robot's swept volume, with the few functions of them that more than one stage reads.

Stages import these types from here and never from another stage, so each stage can be read,
tested and changed alone.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable

import numpy as np

from terrainforge.geometry import capsule_signed_distance, lowest_point


class FramePoses:
    """The collision geoms' world positions (T, G, 3) or rotations (T, G, 3, 3) over a clip's frames,
    computed when read instead of held (96 bytes a geom a frame, most of a long clip's replay).

    Reads as the array would with a frame index first (a slice, an int or an int array) and
    optionally a geom index (int, list or int array) and component indices after it:
    `poses[:, g]`, `poses[frames, g]`, `poses[:, geoms, 2, 2]`, `poses[frame, sample_geom]`,
    `poses[frames]`. `compute(frames, geoms)` gives (pos, rot) for an int frame array (F,) and
    distinct geoms (k,): ((F, k, 3), (F, k, 3, 3)), the values a held array would hold bit for
    bit. `held` maps some geoms to their poses at all frames, computed once (`Replay.with_poses`)."""

    def __init__(self, compute: Callable, shape: tuple, part: int, held: dict | None = None):
        self.compute, self.shape, self.part, self.held = compute, tuple(shape), part, held or {}
        self.ndim = len(self.shape)

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, key):
        key = key if isinstance(key, tuple) else (key,)
        frames, geoms, tail = key[0], key[1] if len(key) > 1 else slice(None), key[2:]
        T, G = self.shape[:2]
        one_geom = isinstance(geoms, (int, np.integer))
        wanted = np.arange(G)[geoms] if isinstance(geoms, slice) else np.atleast_1d(np.asarray(geoms, int))
        if wanted.ndim != 1:
            raise IndexError("FramePoses: a geom index must be an int, a slice or a 1-D index")
        one_frame = isinstance(frames, (int, np.integer))
        frames = np.flatnonzero(frames) if getattr(frames, "dtype", None) == bool else frames
        frame_index = np.arange(T)[frames] if isinstance(frames, slice) else np.atleast_1d(np.asarray(frames, int))
        if frame_index.ndim != 1 or not (one_frame or one_geom or isinstance(frames, slice)
                                         or isinstance(geoms, slice)):
            raise IndexError("FramePoses: frames and geoms cannot both be index arrays")
        distinct, inverse = np.unique(wanted, return_inverse=True)
        inverse = inverse.reshape(-1)
        if all(int(g) in self.held for g in distinct):
            # held poses: a frame slice reads them as views, a single geom needs no stacking;
            # `fresh` says whether `values` is already a copy (never hand out the held arrays)
            rows = frames if isinstance(frames, slice) else frame_index
            parts = [self.held[int(g)][self.part][rows] for g in distinct]
            fresh = not isinstance(rows, slice)
            values = parts[0][:, None] if len(parts) == 1 else np.stack(parts, axis=1)
            fresh |= len(parts) > 1
        else:
            values, fresh = self.compute(frame_index, distinct)[self.part], True
        if len(inverse) != len(distinct) or (inverse != np.arange(len(distinct))).any():
            values, fresh = values[:, inverse], True                   # (F, k, ...)
        if one_geom:
            values = values[:, 0]
        if one_frame:
            values = values[0]
        values = values[(slice(None),) * (2 - one_geom - one_frame) + tail] if tail else values
        # as numpy's advanced indexing gives it: a C-contiguous array of its own
        return np.ascontiguousarray(values) if fresh else np.array(values, order="C")


@dataclass(frozen=True)
class Replay:
    fps: float
    geom_names: tuple[str, ...]         # the V robot volumes: collision geoms, then EXTRA_VOLUMES
    geom_link: tuple[str, ...]          # link group of each volume ("" if none)
    seg_a: np.ndarray                   # (T, V, 3) capsule segment ends in the world (equal for spheres)
    seg_b: np.ndarray                   # (T, V, 3)
    radius: np.ndarray                  # (V,)
    link_names: tuple[str, ...]         # sample link groups
    sample_geom: np.ndarray             # (S,) index into the collision geoms (geom_pos/geom_rot)
    sample_link: np.ndarray             # (S,) index into link_names
    sample_local: np.ndarray            # (S, 3) position in the geom frame
    normal_local: np.ndarray            # (S, 3) outward normal in the geom frame
    root_pos: np.ndarray                # (T, 3) the floating base's position
    geom_pos: np.ndarray                # (T, G, 3) collision geoms only (or FramePoses: computed when read)
    geom_rot: np.ndarray                # (T, G, 3, 3)

    @property
    def num_frames(self) -> int:
        return int(self.seg_a.shape[0])

    def segments_only(self) -> "Replay":
        """This replay without the collision geoms' poses (geom_pos and geom_rot: 3.2 KB a frame,
        most of a long clip's replay), for stages that read only the capsule segments."""
        return replace(self, geom_pos=None, geom_rot=None)

    def with_poses(self, geoms) -> "Replay":
        """This replay with the poses of the given geoms at all frames held (computed in one pass),
        for a stage that reads them over and over; the others are still computed when read. A
        replay whose poses are arrays is returned as it is."""
        if not isinstance(self.geom_pos, FramePoses):
            return self
        geoms = np.unique(np.asarray(list(geoms), int))
        if len(geoms) == 0:
            return self
        pos, rot = self.geom_pos.compute(np.arange(self.num_frames), geoms)
        # (contiguous per geom where compute lays its arrays out geom-major, as GeomKinematics does)
        held = {int(g): (np.ascontiguousarray(pos[:, i]), np.ascontiguousarray(rot[:, i]))
                for i, g in enumerate(geoms)}
        return replace(self, geom_pos=FramePoses(self.geom_pos.compute, self.geom_pos.shape, 0, held),
                       geom_rot=FramePoses(self.geom_rot.compute, self.geom_rot.shape, 1, held))

    @property
    def num_samples(self) -> int:
        return int(self.sample_geom.shape[0])

    def samples_at(self, frame: int) -> np.ndarray:
        """World positions (S, 3) of every sample at one frame."""
        rot = self.geom_rot[frame, self.sample_geom]
        return self.geom_pos[frame, self.sample_geom] + np.einsum("kij,kj->ki", rot, self.sample_local)

    def samples(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World positions and normals (T, len(index), 3) of the given samples."""
        g = self.sample_geom[index]
        rot = self.geom_rot[:, g]                       # (T, K, 3, 3)
        pos = self.geom_pos[:, g] + np.einsum("tkij,kj->tki", rot, self.sample_local[index])
        nrm = np.einsum("tkij,kj->tki", rot, self.normal_local[index])
        return pos, nrm


def foot_geoms(replay: Replay, link: str) -> list[int]:
    """Collision geoms (indices into geom_pos) of one link."""
    return [g for g in range(replay.geom_pos.shape[1]) if replay.geom_link[g] == link]


def sole_height(replay: Replay, geoms: list[int]) -> np.ndarray:
    """(T,) height of the lowest point of the given capsule proxies at each frame (for a foot's
    proxies, its sole: where it stands, however pitched). Contact, floor and the bench read it."""
    return lowest_point(replay.seg_a[:, geoms], replay.seg_b[:, geoms], replay.radius[geoms])


@dataclass(frozen=True)
class Contacts:
    """The contact point cloud: one row per contact."""

    position: np.ndarray     # (P, 3) mean world position over the span
    normal: np.ndarray       # (P, 3) mean outward normal of the robot surface (support normal is -normal)
    link: np.ndarray         # (P,) index into link_names
    sample: np.ndarray       # (P,) surface sample index
    first_frame: np.ndarray  # (P,)
    last_frame: np.ndarray   # (P,) inclusive
    link_names: tuple[str, ...]
    # (P, 3) mean over the span of the point where the sample's proxy would rest on a horizontal
    # support: the proxy's lower surface under the sample's cross-section (None: the positions)
    rest_position: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.position.shape[0])

    @property
    def rest(self) -> np.ndarray:
        """Where each contact's proxy rests on a horizontal support (the positions when unknown)."""
        return self.position if self.rest_position is None else self.rest_position

    def subset(self, mask: np.ndarray) -> "Contacts":
        rest = None if self.rest_position is None else self.rest_position[mask]
        return Contacts(self.position[mask], self.normal[mask], self.link[mask], self.sample[mask],
                        self.first_frame[mask], self.last_frame[mask], self.link_names, rest)


def empty_contacts(link_names: tuple[str, ...]) -> Contacts:
    z3, z = np.zeros((0, 3)), np.zeros(0, dtype=int)
    return Contacts(z3, z3, z, z, z, z, link_names, z3)


@dataclass(frozen=True)
class BoxFit:
    """An oriented box: `rotation` columns are its axes in the world; axis 2 is the support normal
    (the contact face is the +z face)."""

    center: np.ndarray
    half_size: np.ndarray
    rotation: np.ndarray
    members: np.ndarray      # indices into the contacts
    horizontal: bool
    crossed: bool = False    # stood on by the feet alone and aligned with the travel (axis 0)
    seat: bool = False       # horizontal, sat on by the pelvis and not lain on (fit.is_seat)
    lowered: float = 0.0     # how far (m) expansion brought the top down below its contacts


# capsules moved into a box's frame at once (`RobotVolume.near_box`): about 100 bytes of temporaries
# each; results do not depend on it
NEAR_BLOCK = 65536


@dataclass(frozen=True)
class RobotVolume:
    """The robot's proxies at all frames (or a block of them), flattened to (T*G) capsules."""

    seg_a: np.ndarray
    seg_b: np.ndarray
    radius: np.ndarray
    frame: np.ndarray          # int32 (as `link`): two (T*G) index arrays of a long clip are large
    link: np.ndarray           # link group name index per flattened capsule (-1: none)

    @classmethod
    def from_replay(cls, replay: Replay, link_names: tuple[str, ...], frames: slice = slice(None)) -> "RobotVolume":
        """The volume of the replay's frames `frames` (a slice; `frame` holds the clip's frame
        numbers)."""
        first, stop, _ = frames.indices(replay.num_frames)
        seg_a, seg_b = replay.seg_a[first:stop], replay.seg_b[first:stop]
        T, G = seg_a.shape[:2]
        link_of_geom = np.array([link_names.index(l) if l in link_names else -1 for l in replay.geom_link])
        return cls(seg_a=seg_a.reshape(-1, 3), seg_b=seg_b.reshape(-1, 3), radius=np.tile(replay.radius, T),
                   frame=np.repeat(np.arange(first, first + T, dtype=np.int32), G),
                   link=np.tile(link_of_geom.astype(np.int32), T))

    def near_box(self, center: np.ndarray, rotation: np.ndarray, bound) -> tuple:
        """(index, a, b): the capsules whose segment's bounding box in the box frame (ends
        `(seg - center) @ rotation`) lies within `bound(radius)` ((n, 3) from the capsules' radii
        (n,)) of the box's centre on every axis, with those ends; in blocks of NEAR_BLOCK capsules,
        so that a long clip never holds its whole volume in the box frame."""
        index, out_a, out_b = [], [], []
        for lo in range(0, len(self.radius), NEAR_BLOCK):
            rows = slice(lo, lo + NEAR_BLOCK)
            a = (self.seg_a[rows] - center) @ rotation
            b = (self.seg_b[rows] - center) @ rotation
            limit = bound(self.radius[rows])
            near = np.flatnonzero(~((np.minimum(a, b) > limit) | (np.maximum(a, b) < -limit)).any(axis=1))
            index.append(near + lo)
            out_a.append(a[near])
            out_b.append(b[near])
        if not index:
            return np.zeros(0, np.intp), np.zeros((0, 3)), np.zeros((0, 3))
        return np.concatenate(index), np.concatenate(out_a), np.concatenate(out_b)

    def signed_distance(self, point_index, capsule_index, points) -> np.ndarray:
        return capsule_signed_distance(points[point_index], self.seg_a[capsule_index],
                                       self.seg_b[capsule_index], self.radius[capsule_index])


def supported_share(fit: BoxFit, contacts: Contacts, lo: np.ndarray, hi: np.ndarray,
                    face_band: float) -> float:
    """Share of the contacts touching the box's face (within `face_band` of it) whose plan position
    lies on the (possibly shrunk) face; a horizontal box reads the contacts' rest points. A top
    that expansion lowered (`BoxFit.lowered`) keeps the contacts that made it: they rest that much
    higher, on the sunken surface's level."""
    points = contacts.rest if fit.horizontal else contacts.position
    local = (points[fit.members] - fit.center) @ fit.rotation
    offset = local[:, 2] - fit.half_size[2]
    local = local[(offset >= -face_band) & (offset <= face_band + fit.lowered)]
    inside = np.all((local[:, :2] >= lo[:2] - 1e-9) & (local[:, :2] <= hi[:2] + 1e-9), axis=1)
    return float(inside.mean()) if len(inside) else 0.0


def close_gaps(mask: np.ndarray, width: int) -> np.ndarray:
    """(T,) bool: runs of False of at most `width` frames between two True frames set True."""
    out = mask.copy()
    on = np.flatnonzero(mask)
    if width <= 0 or len(on) < 2:
        return out
    gaps = np.flatnonzero((np.diff(on) > 1) & (np.diff(on) - 1 <= width))
    for i in gaps:
        out[on[i] + 1:on[i + 1]] = True
    return out
