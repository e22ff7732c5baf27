"""Motion library for training: clips (50 fps), their terrain boxes, precomputed reference body
poses and velocities, and the failure-weighted adaptive start sampler.

Every clip is shifted so that its floor is at z = 0 (its primitives with it). Frames of all
clips are concatenated into flat arrays indexed by ``clip_start[c] + t``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from terrainforge.dataset import ClipRecord, DatasetError, read_dataset, records_from_table
from terrainforge.robot import load_robot
from wbc.observations import quat_conj, quat_log, quat_mul, quat_rotate_inv
from wbc.robot_sim import TRACKED_BODIES

FPS = 50.0
DT = 1.0 / FPS


class MotionLibraryError(ValueError):
    """A dataset or clip that the motion library cannot use; the message names file/clip and problem."""


@dataclass(frozen=True)
class ClipInfo:
    clip_id: str
    num_frames: int
    is_terrain: bool
    box_center: np.ndarray     # (K, 3) floor-shifted
    box_half_size: np.ndarray  # (K, 3)
    box_quat: np.ndarray       # (K, 4) w x y z
    box_links: tuple = ()      # (K,) the contact-link groups that made each primitive (``Primitive.links``)


class MotionLibrary:
    """Reference motions in flat arrays (F = all frames of all clips, B = 14 tracked bodies):
    ``qpos (F, 36)``, ``qvel (F, 35)`` (MuJoCo convention: root linear velocity in the world,
    angular in the root frame), ``body_pos/quat/lin_vel/ang_vel (F, B, ·)`` in the world frame.
    """

    def __init__(self, records: Sequence[ClipRecord], robot: str | Path | None = None, source: str = "records"):
        if not records:
            raise MotionLibraryError(f"{source}: no clips")
        model = load_robot(robot)
        data = mujoco.MjData(model)
        body_ids = [model.body(n).id for n in TRACKED_BODIES]
        self.clips: list[ClipInfo] = []
        qpos_all, qvel_all, pos_all, quat_all, lin_all, ang_all, starts = [], [], [], [], [], [], []
        offset = 0
        for rec in records:
            qpos = np.asarray(rec.qpos, np.float64)
            if qpos.ndim != 2 or qpos.shape[1] != 36:
                raise MotionLibraryError(f"{source}: clip {rec.clip_id}: qpos shape {qpos.shape}, expected (T, 36)")
            if qpos.shape[0] < 2:
                raise MotionLibraryError(f"{source}: clip {rec.clip_id}: {qpos.shape[0]} frames, need at least 2")
            if not np.isfinite(qpos).all():
                raise MotionLibraryError(f"{source}: clip {rec.clip_id}: non-finite qpos")
            if abs(float(rec.fps) - FPS) > 1e-3:
                raise MotionLibraryError(f"{source}: clip {rec.clip_id}: fps {rec.fps}, expected {FPS}")
            floor = float(rec.floor_z) if rec.floor_z is not None and np.isfinite(rec.floor_z) else 0.0
            qpos = qpos.copy()
            qpos[:, 2] -= floor
            qpos[:, 3:7] /= np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
            t = qpos.shape[0]
            pos = np.empty((t, len(body_ids), 3))
            quat = np.empty((t, len(body_ids), 4))
            for i in range(t):
                data.qpos[:] = qpos[i]
                mujoco.mj_kinematics(model, data)
                pos[i] = data.xpos[body_ids]
                quat[i] = data.xquat[body_ids]
            lin = np.gradient(pos, DT, axis=0)
            ang = _angular_velocity(quat)
            qvel = np.empty((t, 35))
            qvel[:, :3] = np.gradient(qpos[:, :3], DT, axis=0)
            qvel[:, 3:6] = quat_rotate_inv(qpos[:, 3:7], _angular_velocity(qpos[:, None, 3:7])[:, 0])
            qvel[:, 6:] = np.gradient(qpos[:, 7:], DT, axis=0)
            prims = [p for p in rec.primitives if p.kind == "box"]
            center = np.array([p.center for p in prims], np.float64).reshape(-1, 3)
            center[:, 2] -= floor
            self.clips.append(ClipInfo(
                clip_id=rec.clip_id, num_frames=t, is_terrain=len(prims) > 0, box_center=center,
                box_half_size=np.array([p.half_size for p in prims], np.float64).reshape(-1, 3),
                box_quat=np.array([p.quat for p in prims], np.float64).reshape(-1, 4),
                box_links=tuple(tuple(p.links) for p in prims)))
            qpos_all.append(qpos); qvel_all.append(qvel); pos_all.append(pos); quat_all.append(quat)
            lin_all.append(lin); ang_all.append(ang); starts.append(offset)
            offset += t
        self.qpos = np.concatenate(qpos_all)
        self.qvel = np.concatenate(qvel_all)
        self.body_pos = np.concatenate(pos_all)
        self.body_quat = np.concatenate(quat_all)
        self.body_lin_vel = np.concatenate(lin_all)
        self.body_ang_vel = np.concatenate(ang_all)
        self.clip_start = np.array(starts, np.int64)
        self.clip_length = np.array([c.num_frames for c in self.clips], np.int64)
        self.is_terrain = np.array([c.is_terrain for c in self.clips], bool)
        self.max_boxes = max((len(c.box_center) for c in self.clips), default=0)
        self.source = source

    # --- construction -------------------------------------------------------------------------

    @classmethod
    def from_records(cls, records: Sequence[ClipRecord], robot: str | Path | None = None) -> "MotionLibrary":
        return cls(list(records), robot=robot, source="records")

    @classmethod
    def from_dataset(cls, path: str | Path, robot: str | Path | None = None) -> "MotionLibrary":
        path = Path(path)
        try:
            table = read_dataset(path)
        except DatasetError as error:
            message = str(error)
            raise MotionLibraryError(message if str(path) in message else f"{path}: {message}") from error
        except OSError as error:
            raise MotionLibraryError(f"{path}: cannot read the dataset ({error})") from error
        return cls(records_from_table(table), robot=robot, source=str(path))

    # --- access -------------------------------------------------------------------------------

    @property
    def num_clips(self) -> int:
        return len(self.clips)

    def frame_index(self, clip: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """Flat index of `frame` of `clip`, clamped to the clip's last frame (never wraps)."""
        frame = np.clip(frame, 0, self.clip_length[clip] - 1)
        return self.clip_start[clip] + frame


def _angular_velocity(quat: np.ndarray) -> np.ndarray:
    """(T, B, 4) world quaternions -> (T, B, 3) world angular velocity by central differences."""
    t = quat.shape[0]
    nxt = quat[np.minimum(np.arange(t) + 1, t - 1)]
    prv = quat[np.maximum(np.arange(t) - 1, 0)]
    span = (np.minimum(np.arange(t) + 1, t - 1) - np.maximum(np.arange(t) - 1, 0)) * DT
    return quat_log(quat_mul(nxt, quat_conj(prv))) / span[:, None, None]


class AdaptiveSampler:
    """Start-frame sampler over 1 s bins of every clip.

    A group is drawn first: terrain clips (those with primitives) with probability
    ``terrain_prob``, flat clips otherwise (if one group is empty, always the other). Within the
    group a bin is drawn with probability ``(1 - uniform) * f_b / sum f + uniform / n_bins``, where
    ``f_b`` is an exponential moving average (``alpha``) of failures that happened in that bin
    (uniform while no failure was seen); the start frame is uniform inside the bin.
    """

    def __init__(self, library: MotionLibrary, terrain_prob: float = 0.2, alpha: float = 0.001,
                 uniform: float = 0.1, bin_seconds: float = 1.0):
        self.lib = library
        self.terrain_prob = terrain_prob
        self.alpha = alpha
        self.uniform = uniform
        self.bin_frames = int(round(bin_seconds * FPS))
        nb = np.ceil(library.clip_length / self.bin_frames).astype(np.int64)
        self.bin_offset = np.concatenate([[0], np.cumsum(nb)[:-1]])
        self.bin_clip = np.repeat(np.arange(library.num_clips), nb)
        self.bin_index = np.arange(nb.sum()) - self.bin_offset[self.bin_clip]
        self.bin_terrain = library.is_terrain[self.bin_clip]
        self.failure_ema = np.zeros(nb.sum())
        self.groups = [np.where(~self.bin_terrain)[0], np.where(self.bin_terrain)[0]]  # flat, terrain

    def bin_of(self, clip: np.ndarray, frame: np.ndarray) -> np.ndarray:
        return self.bin_offset[clip] + np.minimum(frame // self.bin_frames,
                                                   np.ceil(self.lib.clip_length[clip] / self.bin_frames) - 1).astype(np.int64)

    def probabilities(self, group: int) -> np.ndarray:
        bins = self.groups[group]
        f = self.failure_ema[bins]
        u = np.full(len(bins), 1.0 / len(bins))
        total = f.sum()
        return u if total <= 0 else (1.0 - self.uniform) * f / total + self.uniform * u

    def sample(self, rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
        """(clip indices (n,), start frames (n,))."""
        has_flat, has_terrain = len(self.groups[0]) > 0, len(self.groups[1]) > 0
        if has_flat and has_terrain:
            terrain = rng.random(n) < self.terrain_prob
        else:
            terrain = np.full(n, has_terrain)
        bins = np.empty(n, np.int64)
        for g in (0, 1):
            sel = np.where(terrain == bool(g))[0]
            if len(sel):
                bins[sel] = rng.choice(self.groups[g], size=len(sel), p=self.probabilities(g))
        clip = self.bin_clip[bins]
        first = self.bin_index[bins] * self.bin_frames
        last = np.minimum(first + self.bin_frames, self.lib.clip_length[clip] - 1)  # exclusive; keeps >= 1 step
        span = np.maximum(last - first, 1)
        start = np.minimum(first + (rng.random(n) * span).astype(np.int64), self.lib.clip_length[clip] - 2)
        return clip, np.maximum(start, 0)

    def update(self, failed_clip: np.ndarray, failed_frame: np.ndarray, decay: bool = True) -> None:
        """One control step: decay every bin and add the failures of this step at their bins.

        `decay=False` only adds (the later env groups of a control step stepped group by group)."""
        counts = np.zeros_like(self.failure_ema)
        if len(failed_clip):
            np.add.at(counts, self.bin_of(np.asarray(failed_clip), np.asarray(failed_frame)), 1.0)
        if decay:
            self.failure_ema = (1.0 - self.alpha) * self.failure_ema + self.alpha * counts
        else:
            self.failure_ema = self.failure_ema + self.alpha * counts

    def state_dict(self) -> dict:
        return {"failure_ema": self.failure_ema.tolist()}  # plain floats: safe for torch.load(weights_only=True)

    def load_state_dict(self, d: dict) -> None:
        ema = np.asarray(d["failure_ema"], np.float64)
        if ema.shape != self.failure_ema.shape:
            raise ValueError(f"sampler state has {ema.shape[0]} bins, this library {self.failure_ema.shape[0]}")
        self.failure_ema = ema.copy()
