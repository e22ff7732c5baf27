"""Ground-truth checks of a scripted clip: penetration, soles on supports, joint limits."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from terrainforge.robot import g1_model_path, load_robot
from terrainforge.synth.ik import FOOT_BODIES, SOLE_OFFSET
from terrainforge.synth.terrain import Terrain


def _visual_only(geom, body) -> bool:
    """A mesh geom that neither collides nor weighs (contype = conaffinity = 0; zero density or an
    explicit body inertial): kinematics and collision queries never read it."""
    return (geom.type == mujoco.mjtGeom.mjGEOM_MESH and geom.contype == 0 and geom.conaffinity == 0
            and (geom.density == 0 or body.explicitinertial))


def collision_spec(robot_xml: str | None = None) -> mujoco.MjSpec:
    """The robot's MjSpec without its visual-only mesh geoms and the meshes nothing else uses.
    Compiling the G1's visual meshes costs ~20x the rest of the model (~0.1-0.4 s against 20 ms)
    and every benchmark instance compiles a dozen scene models; the collision geoms, bodies and
    joints, hence every pose and distance, are unchanged."""
    path = Path(robot_xml or g1_model_path())
    spec = mujoco.MjSpec.from_file(str(path))
    spec.meshdir = str(path.resolve().parent / spec.meshdir)   # collision meshes, if any, still load
    for body in spec.bodies:
        for geom in [g for g in body.geoms if _visual_only(g, body)]:
            spec.delete(geom)
    used = {g.meshname for g in spec.geoms if g.type == mujoco.mjtGeom.mjGEOM_MESH}
    for mesh in [m for m in spec.meshes if m.name not in used]:
        spec.delete(mesh)
    return spec


def scene_model(terrain: Terrain, robot_xml: str | None = None) -> mujoco.MjModel:
    """The G1 plus a floor plane and the terrain's boxes (named `floor`, `box0`, ...)."""
    spec = collision_spec(robot_xml)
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


_SCENES: dict = {}


def cached_scene_model(terrain: Terrain) -> mujoco.MjModel:
    """`scene_model` of the G1, shared by every caller with the same boxes and floor (the scripts
    probe one terrain with many poses); read-only: make your own MjData."""
    key = (float(terrain.floor_z), tuple((tuple(b.center), tuple(b.half_size), tuple(b.quat)) for b in terrain.boxes))
    if key not in _SCENES:
        if len(_SCENES) > 8:
            _SCENES.clear()
        _SCENES[key] = scene_model(terrain)
    return _SCENES[key]


def robot_collision_geoms(model: mujoco.MjModel) -> np.ndarray:
    robot_bodies = set(range(1, model.nbody))
    return np.array([g for g in range(model.ngeom)
                     if model.geom_bodyid[g] in robot_bodies and model.geom_contype[g] | model.geom_conaffinity[g]])


def _pairs_within(model: mujoco.MjModel, data: mujoco.MjData, qpos: np.ndarray, geoms, others,
                  reach: float) -> np.ndarray:
    """(T, len(geoms), len(others)) mask of the pairs whose bounding spheres (for a plane: its
    half-space) come within `reach` at each frame; every other pair is farther apart than that.
    The terrain geoms are static (world body), so one pass of kinematics gives every frame."""
    pos = np.empty((len(qpos), len(geoms), 3))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pos[t] = data.geom_xpos[geoms]
    radius = model.geom_rbound[geoms]
    gap = np.empty(pos.shape[:2] + (len(others),))
    for b, o in enumerate(others):
        centre = data.geom_xpos[o]
        if model.geom_type[o] == mujoco.mjtGeom.mjGEOM_PLANE:
            gap[..., b] = (pos - centre) @ data.geom_xmat[o].reshape(3, 3)[:, 2] - radius
        else:
            gap[..., b] = np.linalg.norm(pos - centre, axis=-1) - radius - model.geom_rbound[o]
    return gap <= reach


def clearances(qpos: np.ndarray, terrain: Terrain, distmax: float = 0.05):
    """Signed distance (T, n_robot_geoms, 1 + n_boxes) from each robot collision geom to the floor
    (column 0) and each box; negative is penetration. Values beyond `distmax` read `distmax`.

    Only the pairs whose bounding spheres come within `distmax` (plus 1 mm of slack) are asked of
    MuJoCo: the others read `distmax` anyway, and they are most of the clip's pairs."""
    qpos = np.asarray(qpos, float)
    model = cached_scene_model(terrain)
    data = mujoco.MjData(model)
    geoms = robot_collision_geoms(model)
    others = [model.geom("floor").id] + [model.geom(f"box{i}").id for i in range(len(terrain.boxes))]
    out = np.full((len(qpos), len(geoms), len(others)), distmax)
    near = _pairs_within(model, data, qpos, geoms, others, distmax + 1e-3)
    fromto = np.zeros(6)
    for t in np.flatnonzero(near.any(axis=(1, 2))):
        data.qpos[:] = qpos[t]
        mujoco.mj_kinematics(model, data)
        for a, b in zip(*np.nonzero(near[t])):
            out[t, a, b] = min(distmax, mujoco.mj_geomDistance(model, data, geoms[a], others[b], distmax, fromto))
    return out, [model.geom(g).name for g in geoms]


def max_penetration(qpos: np.ndarray, terrain: Terrain) -> float:
    """Deepest robot-terrain (floor included) penetration over all frames, metres (>= 0)."""
    dist, _ = clearances(qpos, terrain)
    return float(max(0.0, -dist.min()))


def _fk_model():
    """The robot model for kinematics: the one `load_robot` already compiled (the same file)."""
    return load_robot()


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
