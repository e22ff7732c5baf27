"""The example clips (made by our IK generator on known terrain): the pipeline recovers the truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from shapely.geometry import MultiPoint, Polygon

from terrainforge.bench.real import FOOTPRINT_SHARE
from terrainforge.dataset import ClipRecord
from terrainforge.export import export_scene
from terrainforge.geometry import box_corners, polygon_iou, quat_to_matrix
from terrainforge.loaders import load_motion
from terrainforge.pipeline import annotate_motion
from terrainforge.robot import resolve_robot_path
from terrainforge.synth.terrain import Terrain
from test_annotate import max_penetration

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "motions"
CASES = [("step_up_box", "box"), ("climb_stairs", "stairs"), ("sit_on_seat", "chair")]


def top_face(center, half, quat) -> np.ndarray:
    corners = box_corners(np.asarray(center), np.asarray(half), quat_to_matrix(np.asarray(quat)))
    return np.array(MultiPoint([tuple(p) for p in corners[:, :2]]).convex_hull.exterior.coords)


@pytest.fixture(scope="module", params=CASES, ids=[c[0] for c in CASES])
def example(request, g1_model):
    name, category = request.param
    motion = load_motion(EXAMPLES / f"{name}.npz")
    truth = Terrain.from_json(EXAMPLES / f"{name}.terrain.json")
    return name, category, motion, truth, annotate_motion(motion, g1_model)


def test_every_true_support_is_found(example):
    name, category, motion, truth, annotation = example
    raised = [p for p in annotation.primitives if p.center[2] + p.half_size[2] > annotation.floor_z + 0.05]
    assert len(raised) == len(truth.boxes), "no extra raised primitive, none missing"
    for box in truth.boxes:
        face = top_face(box.center, box.half_size, box.quat)
        best = max(raised, key=lambda p: polygon_iou(face, top_face(p.center, p.half_size, p.quat)))
        assert best.center[2] + best.half_size[2] == pytest.approx(box.top_face_height(), abs=0.02)
        # found as the real-data suite counts it: most of our box lies on the true top (an IoU
        # would ask for growth over parts of a wide tread that nothing touched)
        ours = Polygon(top_face(best.center, best.half_size, best.quat))
        assert ours.intersection(Polygon(face)).area / ours.area >= FOOTPRINT_SHARE
        assert polygon_iou(face, top_face(best.center, best.half_size, best.quat)) >= 0.3
    assert annotation.category == category
    assert annotation.floor_z == pytest.approx(truth.floor_z, abs=0.02)


def test_no_primitive_intersects_the_robot(example, tmp_path):
    name, _, motion, _, annotation = example
    record = ClipRecord(clip_id=name, source=name, qpos=motion.qpos, floor_z=annotation.floor_z,
                        category=annotation.category, primitives=annotation.primitives)
    scene = export_scene(record, resolve_robot_path(), tmp_path / "scene.xml")
    assert max_penetration(scene, motion.qpos, stride=2) < 0.01
