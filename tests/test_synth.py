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


# ---------------------------------------------------------------- committed example clips
from pathlib import Path  # noqa: E402

EXAMPLES = Path(__file__).resolve().parent.parent / "examples" / "motions"
CLIPS = ("step_up_box", "climb_stairs", "sit_on_seat")


def _example(name):
    from terrainforge.loaders import load_motion
    path = EXAMPLES / f"{name}.npz"
    if not path.exists():
        pytest.skip(f"{path} missing (run examples/make_examples.py)")
    return load_motion(path).qpos, Terrain.from_json(EXAMPLES / f"{name}.terrain.json")


@pytest.mark.parametrize("name", CLIPS)
def test_example_stance_soles_on_true_supports(name):
    from terrainforge.synth.check import sole_points
    qpos, terrain = _example(name)
    assert qpos.shape[1] == 36 and terrain.meta["num_frames"] == len(qpos)
    soles = sole_points(qpos)
    feet = [c for c in terrain.meta["contacts"] if c["link"].endswith("_foot")]
    assert feet
    for c in feet:
        k = 0 if c["link"].startswith("left") else 1
        s = soles[k, c["first_frame"]:c["last_frame"] + 1]
        top = terrain.floor_z if c["support"] == "floor" else terrain.boxes[c["support"]].top_face_height()
        assert np.abs(s[:, 2] - top).max() < 5e-3, c
        assert np.ptp(s, axis=0).max() < 2e-3, c                       # planted foot is still
        if c["support"] != "floor":
            assert terrain.boxes[c["support"]].contains_xy(s[:1, :2], margin=0.05)[0], c
    assert soles[..., 2].min() > terrain.floor_z - 2e-3
    # every raised support carries a foot (or the seat the hips), and the clip ends standing still
    last = [c for c in feet if c["last_frame"] == len(qpos) - 1]
    assert len(last) == 2 and min(c["last_frame"] - c["first_frame"] for c in last) >= 50


def test_example_clips_end_on_raised_support():
    for name, height in (("step_up_box", 0.2), ("climb_stairs", 0.6)):
        qpos, terrain = _example(name)
        ends = [c for c in terrain.meta["contacts"] if c["last_frame"] == len(qpos) - 1]
        assert all(c["support"] != "floor" for c in ends)
        assert min(terrain.boxes[c["support"]].top_face_height() for c in ends) >= height - 1e-6
    _, stairs = _example("climb_stairs")
    assert len(stairs.boxes) == 4 and {b.category for b in stairs.boxes} == {"stairs"}
    assert all(b.corners()[:, 2].min() == pytest.approx(0.0) for b in stairs.boxes)


def test_example_sit_rests_on_seat():
    from terrainforge.synth.motions import seat_distances
    qpos, terrain = _example("sit_on_seat")
    assert terrain.boxes[0].category == "chair"
    a, b = terrain.meta["seated_frames"]
    assert b - a >= 75                                                 # seated >= 1.5 s
    d = seat_distances(qpos[a:b + 1], terrain)                        # pelvis, hips, thighs
    assert d.min() > -5e-3 and np.abs(d.min(axis=1)).max() < 3e-3     # resting on the seat top
    assert d[:, 3:].min(axis=1).max() < 5e-3                          # thighs' backs on it too
    assert np.ptp(qpos[a:b + 1, :3], axis=0).max() < 1e-3             # still while seated
    assert d[0, 0] < 0.06                                             # pelvis sphere just above
    assert seat_distances(qpos[-50:], terrain).min() > 0.05           # stood up again


@pytest.mark.parametrize("name", CLIPS)
def test_example_no_penetration_and_limits(name):
    from terrainforge.synth.check import joint_limit_violation, max_penetration
    qpos, terrain = _example(name)
    assert max_penetration(qpos[::2], terrain) < 5e-3
    assert joint_limit_violation(qpos) < 1e-5                          # float32 rounding


def test_example_regeneration_is_deterministic():
    import sys
    sys.path.insert(0, str(EXAMPLES.parent))
    try:
        import make_examples
    finally:
        sys.path.pop(0)
    qpos, terrain = make_examples.make_clip("sit_on_seat")
    stored, stored_terrain = _example("sit_on_seat")
    assert np.abs(qpos.astype(np.float32) - stored).max() < 1e-6
    assert terrain == stored_terrain and terrain.meta["contacts"] == stored_terrain.meta["contacts"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ("step_up_box", "climb_stairs"))
def test_example_regeneration_full(name):
    import sys
    sys.path.insert(0, str(EXAMPLES.parent))
    try:
        import make_examples
    finally:
        sys.path.pop(0)
    qpos, _ = make_examples.make_clip(name)
    stored, _ = _example(name)
    assert np.abs(qpos.astype(np.float32) - stored).max() < 1e-6


def test_sampled_climb_stairs_steps_faster_than_the_example():
    """The bench's climb_stairs instances step at 0.55-0.75 of the example's timing (real step-to
    climbers take 0.6-0.9 s a step); the example keeps tempo 1, and its plan is the longer one."""
    from terrainforge.synth.motions import ClimbStairsParams, climb_stairs
    tempos = [ClimbStairsParams.sample(np.random.default_rng(s)).tempo for s in range(20)]
    assert ClimbStairsParams().tempo == 1.0 and all(0.55 <= t <= 0.75 for t in tempos)
    slow, _ = climb_stairs(ClimbStairsParams(steps=2), np.random.default_rng(0))
    fast, _ = climb_stairs(ClimbStairsParams(steps=2, tempo=0.6), np.random.default_rng(0))
    moving = (len(slow) - 0.8 * 50 - 1.3 * 50) * 0.6 + 0.8 * 50 + 1.3 * 50    # holds are not scaled
    assert abs(len(fast) - moving) < 0.1 * len(slow)
