"""Ground-truth checks of a scripted clip: penetration, soles on supports, joint limits."""

from __future__ import annotations

from functools import lru_cache

import mujoco
import numpy as np

from terrainforge.robot import g1_model_path
from terrainforge.synth.ik import FOOT_BODIES, SOLE_OFFSET
from terrainforge.synth.terrain import Terrain


def scene_model(terrain: Terrain, robot_xml: str | None = None) -> mujoco.MjModel:
    """The G1 plus a floor plane and the terrain's boxes (named `floor`, `box0`, ...)."""
    spec = mujoco.MjSpec.from_file(str(robot_xml or g1_model_path()))
    world = spec.worldbody
    floor = world.add_geom()
    floor.name = "floor"
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [0, 0, 0.05]
    floor.pos = [0, 0, terrain.floor_z]
    for i, box in enumerate(terrain.boxes):
        g = world.add_geom()
        g.name = f"box{i}"
        g.type = mujoco.mjtGeom.mjGEOM_BOX
        g.size = list(box.half_size)
        g.pos = list(box.center)
        g.quat = list(box.quat)
    return spec.compile()


def robot_collision_geoms(model: mujoco.MjModel) -> np.ndarray:
    robot_bodies = set(range(1, model.nbody))
    return np.array([g for g in range(model.ngeom)
                     if model.geom_bodyid[g] in robot_bodies and model.geom_contype[g] | model.geom_conaffinity[g]])


def clearances(qpos: np.ndarray, terrain: Terrain, distmax: float = 0.05):
    """Signed distance (T, n_robot_geoms, 1 + n_boxes) from each robot collision geom to the floor
    (column 0) and each box; negative is penetration. Values beyond `distmax` read `distmax`."""
    model = scene_model(terrain)
    data = mujoco.MjData(model)
    geoms = robot_collision_geoms(model)
    others = [model.geom("floor").id] + [model.geom(f"box{i}").id for i in range(len(terrain.boxes))]
    out = np.full((len(qpos), len(geoms), len(others)), distmax)
    fromto = np.zeros(6)
    for t, q in enumerate(np.asarray(qpos, float)):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for a, g in enumerate(geoms):
            for b, o in enumerate(others):
                out[t, a, b] = min(distmax, mujoco.mj_geomDistance(model, data, g, o, distmax, fromto))
    return out, [model.geom(g).name for g in geoms]


def max_penetration(qpos: np.ndarray, terrain: Terrain) -> float:
    """Deepest robot-terrain (floor included) penetration over all frames, metres (>= 0)."""
    dist, _ = clearances(qpos, terrain)
    return float(max(0.0, -dist.min()))


@lru_cache(maxsize=1)
def _fk_model():
    return mujoco.MjModel.from_xml_path(str(g1_model_path()))


def sole_points(qpos: np.ndarray) -> np.ndarray:
    """(2, T, 3) world sole points (left, right) per frame."""
    model = _fk_model()
    data = mujoco.MjData(model)
    ids = [model.body(n).id for n in FOOT_BODIES]
    out = np.zeros((2, len(qpos), 3))
    for t, q in enumerate(np.asarray(qpos, float)):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for k, b in enumerate(ids):
            out[k, t] = data.xpos[b] + data.xmat[b].reshape(3, 3) @ SOLE_OFFSET
    return out


def body_positions(qpos: np.ndarray, names) -> dict[str, np.ndarray]:
    model = _fk_model()
    data = mujoco.MjData(model)
    ids = {n: model.body(n).id for n in names}
    out = {n: np.zeros((len(qpos), 3)) for n in names}
    for t, q in enumerate(np.asarray(qpos, float)):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        for n, b in ids.items():
            out[n][t] = data.xpos[b]
    return out


def joint_limit_violation(qpos: np.ndarray) -> float:
    """Largest excursion beyond a joint limit (radians, >= 0)."""
    model = _fk_model()
    lo, hi = model.jnt_range[1:, 0], model.jnt_range[1:, 1]
    j = np.asarray(qpos, float)[:, 7:]
    return float(max(0.0, (lo - j).max(), (j - hi).max()))
