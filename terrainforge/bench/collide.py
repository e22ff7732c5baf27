"""Robot-vs-terrain penetration in MuJoCo: the motion replayed kinematically against a terrain's
boxes (our primitives, the truth, or the height field as column boxes), the floor left out (the
methods share one floor estimate). Collision filtering is set so that only robot-terrain pairs
are tested: robot proxies contype 2 / conaffinity 0, terrain boxes contype 0 / conaffinity 2.
"""

from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from terrainforge.bench.raster import BoxSpec
from terrainforge.robot import resolve_robot_path


@lru_cache(maxsize=2)
def _robot_xml(robot: str | None) -> tuple[str, str]:
    path = Path(resolve_robot_path(robot))
    return str(path), str(path.resolve().parent)


def terrain_model(boxes: Sequence[BoxSpec], robot: str | None = None) -> tuple[mujoco.MjModel, np.ndarray]:
    """The G1 plus static boxes `terrain_<i>`; (model, ids of the terrain geoms)."""
    path, folder = _robot_xml(robot)
    spec = mujoco.MjSpec.from_file(path)
    spec.meshdir = str(Path(folder) / spec.meshdir)
    for i, b in enumerate(boxes):
        spec.worldbody.add_geom(name=f"terrain_{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                                size=[max(float(v), 1e-4) for v in b.half_size],
                                pos=[float(v) for v in b.center], quat=[float(v) for v in b.quat])
    model = spec.compile()
    terrain = np.array([model.geom(f"terrain_{i}").id for i in range(len(boxes))], int)
    robot_geoms = np.flatnonzero((model.geom_contype | model.geom_conaffinity) != 0)
    robot_geoms = np.setdiff1d(robot_geoms, terrain)
    model.geom_contype[:] = 0
    model.geom_conaffinity[:] = 0
    model.geom_contype[robot_geoms] = 2
    model.geom_conaffinity[terrain] = 2
    model.geom_margin[:] = 0.0
    model.geom_gap[:] = 0.0
    return model, terrain


def penetration_depths(qpos: np.ndarray, boxes: Sequence[BoxSpec], robot: str | None = None,
                       stride: int = 1) -> np.ndarray:
    """Deepest robot-terrain penetration (m, >= 0) at every `stride`-th frame."""
    frames = np.arange(0, len(qpos), max(1, stride))
    if len(boxes) == 0:
        return np.zeros(len(frames))
    model, _ = terrain_model(boxes, robot)
    data = mujoco.MjData(model)
    out = np.zeros(len(frames))
    for k, t in enumerate(frames):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        mujoco.mj_collision(model, data)
        if data.ncon:
            out[k] = max(0.0, -float(data.contact.dist[:data.ncon].min()))
    return out


def penetration_summary(depths: np.ndarray, threshold: float = 0.01) -> dict[str, float]:
    """Share of frames deeper than `threshold` and the deepest penetration (m)."""
    if len(depths) == 0:
        return {"pen_rate": 0.0, "pen_max": 0.0}
    return {"pen_rate": float(np.mean(depths > threshold)), "pen_max": float(depths.max())}
