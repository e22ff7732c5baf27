"""The evidence the pipeline stages pass to each other: the replay, the contact cloud, fitted boxes
and the robot's swept volume, with the few functions of them that more than one stage reads.

Stages import these types from here and never from another stage, so each stage can be read,
tested and changed alone.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.spatial import cKDTree

from terrainforge.geometry import capsule_signed_distance, lowest_point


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
    geom_pos: np.ndarray                # (T, G, 3) collision geoms only
    geom_rot: np.ndarray                # (T, G, 3, 3)

    @property
    def num_frames(self) -> int:
        return int(self.seg_a.shape[0])

    def segments_only(self) -> "Replay":
        """This replay without the collision geoms' poses (geom_pos and geom_rot: 3.2 KB a frame,
        most of a long clip's replay), for stages that read only the capsule segments."""
        return replace(self, geom_pos=None, geom_rot=None)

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
    lowered: float = 0.0     # how far (m) expansion brought the top down below its contacts


@dataclass(frozen=True)
class RobotVolume:
    """The robot's proxies at all frames, flattened to (T*G) capsules, with a KD-tree on centres."""

    seg_a: np.ndarray
    seg_b: np.ndarray
    radius: np.ndarray
    frame: np.ndarray          # int32 (as `link`): two (T*G) index arrays of a long clip are large
    link: np.ndarray           # link group name index per flattened capsule (-1: none)
    tree: cKDTree
    reach: float               # largest centre-to-surface distance of any proxy

    @classmethod
    def from_replay(cls, replay: Replay, link_names: tuple[str, ...]) -> "RobotVolume":
        T, G = replay.seg_a.shape[:2]
        link_of_geom = np.array([link_names.index(l) if l in link_names else -1 for l in replay.geom_link])
        centres = 0.5 * (replay.seg_a + replay.seg_b)
        half = 0.5 * np.linalg.norm(replay.seg_b[0] - replay.seg_a[0], axis=1)
        return cls(seg_a=replay.seg_a.reshape(-1, 3), seg_b=replay.seg_b.reshape(-1, 3),
                   radius=np.tile(replay.radius, T), frame=np.repeat(np.arange(T, dtype=np.int32), G),
                   link=np.tile(link_of_geom.astype(np.int32), T), tree=cKDTree(centres.reshape(-1, 3)),
                   reach=float((half + replay.radius).max()))

    def pairs(self, points: np.ndarray, extra: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """(point index, capsule index) of every capsule whose bounding sphere holds the point, in
        no particular order (its users reduce over pairs). A dual-tree search, one array out: no
        Python list per point."""
        if len(points) == 0:
            return np.zeros(0, int), np.zeros(0, int)
        found = cKDTree(points).sparse_distance_matrix(self.tree, self.reach + extra, output_type="ndarray")
        return found["i"].astype(int), found["j"].astype(int)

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
