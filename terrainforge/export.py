"""Export a clip's terrain: a MuJoCo scene (robot + floor + static boxes) and a mesh file."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np

from terrainforge.dataset import ClipRecord, Primitive
from terrainforge.geometry import quat_to_matrix

CATEGORY_RGBA = {
    "stairs": (0.85, 0.45, 0.2, 1.0), "chair": (0.3, 0.55, 0.85, 1.0),
    "box": (0.45, 0.7, 0.35, 1.0), "other": (0.7, 0.7, 0.7, 1.0),
}


def add_terrain(spec: mujoco.MjSpec, primitives: tuple[Primitive, ...], floor_z: float,
                floor_size: float = 10.0) -> None:
    """Add a floor plane at `floor_z` and one static box geom per primitive to the world body."""
    world = spec.worldbody
    world.add_geom(name="floor", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[floor_size, floor_size, 0.05],
                   pos=[0.0, 0.0, floor_z], rgba=[0.9, 0.9, 0.88, 1.0])
    for i, p in enumerate(primitives):
        world.add_geom(name=f"terrain_{i}", type=mujoco.mjtGeom.mjGEOM_BOX,
                       size=[float(v) for v in p.half_size], pos=[float(v) for v in p.center],
                       quat=[float(v) for v in p.quat], rgba=list(CATEGORY_RGBA.get(p.category, (0.6,) * 3 + (1,))))


def scene_spec(record: ClipRecord, robot_path: str | Path) -> mujoco.MjSpec:
    spec = mujoco.MjSpec.from_file(str(robot_path))
    spec.meshdir = str(Path(robot_path).resolve().parent / spec.meshdir)
    spec.modelname = f"terrainforge_{record.clip_id}"
    add_terrain(spec, record.primitives, record.floor_z)
    spec.add_key(name="first_frame", qpos=[float(v) for v in record.qpos[0]])
    return spec


def export_scene(record: ClipRecord, robot_path: str | Path, out: str | Path) -> Path:
    """Write a standalone MJCF of the clip's scene, with its first frame as keyframe `first_frame`."""
    spec = scene_spec(record, robot_path)
    spec.compile()  # fail here, not in the user's viewer
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(spec.to_xml())
    return out


def terrain_mesh(primitives: tuple[Primitive, ...], floor_z: float | None = None, floor_extent: float = 0.0):
    """One trimesh of all boxes (and a thin floor slab when `floor_extent` > 0)."""
    import trimesh
    meshes = []
    for p in primitives:
        transform = np.eye(4)
        transform[:3, :3] = quat_to_matrix(np.asarray(p.quat))
        transform[:3, 3] = p.center
        box = trimesh.creation.box(extents=2 * np.asarray(p.half_size), transform=transform)
        box.visual.face_colors = (np.array(CATEGORY_RGBA.get(p.category, (0.6,) * 3 + (1,))) * 255).astype(np.uint8)
        meshes.append(box)
    if floor_extent > 0 and floor_z is not None:
        slab = trimesh.creation.box(extents=[2 * floor_extent, 2 * floor_extent, 0.01])
        slab.apply_translation([0, 0, floor_z - 0.005])
        meshes.append(slab)
    return trimesh.util.concatenate(meshes) if meshes else trimesh.Trimesh()


def export_mesh(record: ClipRecord, out: str | Path) -> Path:
    """Write the clip's boxes as a mesh; the format follows the suffix (.obj, .stl, .ply, .glb)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    mesh = terrain_mesh(record.primitives, record.floor_z, floor_extent=0.0)
    mesh.export(out)
    return out
