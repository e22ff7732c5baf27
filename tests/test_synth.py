"""Fast tests of the synthetic-motion generator (terrain format, IK, planner)."""

import numpy as np
import pytest

from terrainforge.synth.terrain import Box, Terrain

mujoco = pytest.importorskip("mujoco")


def test_terrain_json_round_trip(tmp_path):
    boxes = (Box.from_extent([1.0, -0.5, 0.0], [1.6, 0.5, 0.2], yaw=0.3, category="box"),
             Box((2.0, 0.0, 0.225), (0.3, 0.4, 0.225), (1, 0, 0, 0), "chair"))
    t = Terrain(boxes, 0.01, {"family": "x", "contacts": [{"link": "left_foot", "first_frame": 3}]})
    path = tmp_path / "clip.terrain.json"
    t.to_json(path)
    back = Terrain.from_json(path)
    assert back == t and back.meta == t.meta
    assert back.boxes[0].top_face_height() == pytest.approx(0.2)
    poly = back.boxes[1].top_face_polygon()
    assert poly.shape == (4, 2) and np.allclose(sorted(poly[:, 0]), [1.7, 1.7, 2.3, 2.3])
    assert back.support_height([[2.0, 0.0], [5.0, 0.0]]).tolist() == [0.45, 0.01]


@pytest.fixture(scope="module")
def ik():
    from terrainforge.synth.ik import G1IK
    return G1IK()


def test_ik_reaches_reachable_target(ik):
    from terrainforge.synth.ik import IKTarget, quat_from_rpy
    target = IKTarget(np.array([0.05, -0.04, 0.72]), quat_from_rpy(0.0, 0.1, 0.2),
                      np.array([[0.3, 0.15, 0.2], [0.0, -0.11, 0.0]]), np.array([0.2, 0.1]))
    q, info = ik.solve(target)
    soles = ik.sole_points(q)
    assert np.abs(soles - target.foot_pos).max() < 5e-3
    assert np.linalg.norm(q[:3] - target.pelvis_pos) < 5e-3
    lo, hi = ik.lo, ik.hi
    assert np.all(q[7:] >= lo - 1e-9) and np.all(q[7:] <= hi + 1e-9)


def test_ik_respects_joint_limits_when_out_of_reach(ik):
    from terrainforge.synth.ik import IKTarget, quat_from_rpy
    target = IKTarget(np.array([0.0, 0.0, 1.2]), quat_from_rpy(0, 0, 0),
                      np.array([[0.0, 0.11, 0.0], [0.0, -0.11, 0.0]]), np.zeros(2))
    q, _ = ik.solve(target)
    assert np.all(q[7:] >= ik.lo - 1e-9) and np.all(q[7:] <= ik.hi + 1e-9)


def test_plan_swing_lands_and_stays_still():
    from terrainforge.synth.plan import Timeline
    terrain = Terrain((Box.from_extent([0.5, -0.5, 0.0], [1.1, 0.5, 0.2]),))
    tl = Timeline(terrain, [0.0, 0.11, 0.0], [0.0, -0.11, 0.0])
    tl.hold(0.5).step("left", [0.3, 0.11, 0.0]).hold(0.5)
    plan = tl.build()
    z = plan.foot_pos[0, :, 2]
    assert z.min() >= 0.0 and z.max() > 0.05
    planted = plan.stance[0]
    assert np.ptp(plan.foot_pos[1], axis=0).max() == 0.0          # stance foot never moves
    last = np.flatnonzero(~planted)[-1]
    assert np.allclose(plan.foot_pos[0, last + 1:], [0.3, 0.11, 0.0])
    vz = np.diff(z) * plan.fps
    assert vz[last - 8:last].min() < -0.1                          # still descending just before touchdown
    assert [c["support"] for c in plan.contacts] == ["floor"] * 3
