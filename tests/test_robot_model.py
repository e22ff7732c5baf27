"""The collision-only G1 that annotation loads: the same kinematics and proxies as the full model."""

import dataclasses

import numpy as np

from constructed import hop_onto
from terrainforge.robot import load_robot
from terrainforge.stages.evidence import FramePoses
from terrainforge.stages.replay import replay


def test_collision_only_model_replays_pose_for_pose_like_the_full_model(g1_model):
    light = load_robot(collision_only=True)
    assert light.nbody == g1_model.nbody and light.nq == g1_model.nq
    assert light.ngeom < g1_model.ngeom and light.nmesh < g1_model.nmesh
    motion = hop_onto(0.3)
    full, lean = replay(motion, g1_model), replay(motion, light)
    for field in dataclasses.fields(full):
        a, b = getattr(full, field.name), getattr(lean, field.name)
        if isinstance(a, FramePoses):           # the geoms' poses, replayed when read
            a, b = a[:], b[:]
        if isinstance(a, np.ndarray):
            assert a.dtype == b.dtype and np.array_equal(a, b), field.name
        else:
            assert a == b, field.name
