"""The compiled forward kinematics (`terrainforge.kinematics`) against MuJoCo's `mj_kinematics`:
bit for bit on the G1 (random poses and real clips) and on a model with every feature the kernel
covers; models it does not cover fall back to the `mj_kinematics` loop."""

from __future__ import annotations

from dataclasses import replace

import mujoco
import numpy as np
import pytest

from terrainforge import kinematics as kinematics_module
from terrainforge.kinematics import BodyTree, body_tree, kinematics
from terrainforge.loaders import load_motion
from terrainforge.robot import load_robot
from terrainforge.motion import Motion
from terrainforge.stages.replay import EXTRA_VOLUMES, GeomKinematics, collision_geoms, replay

# every feature the kernel covers: a free root away from the origin, two hinges in one body with
# anchors off the body origin and a reference angle (qpos0), a body without joints, a hinged body
# on the world, geoms in the body frame, offset from it, and rotated against it
COVERED = """
<mujoco>
  <worldbody>
    <geom type="plane" size="1 1 .1" pos="0 0 -1"/>
    <body name="base" pos=".1 .2 .3" quat=".9 .1 .2 .3">
      <freejoint/>
      <inertial pos=".01 .01 .01" mass="1" diaginertia=".1 .1 .1"/>
      <geom type="capsule" size=".05 .1" pos=".01 .02 .03" quat=".7 .1 .7 .1"/>
      <geom type="sphere" size=".05"/>
      <geom type="sphere" size=".05" pos=".1 .1 0"/>
      <body name="a" pos="0 0 -.2" euler="10 20 30">
        <inertial pos=".01 .02 .01" mass="1" diaginertia=".1 .1 .1"/>
        <joint axis="1 1 0" pos=".02 -.01 .03" ref="17"/>
        <joint axis="0 0 1" pos="0 .05 0"/>
        <geom type="capsule" size=".03" fromto="0 0 0 0 .1 -.2"/>
        <body name="b" pos="0 0 -.2" quat="0 1 0 0">
          <inertial pos=".01 .02 .01" mass="1" diaginertia=".1 .1 .1"/>
          <geom type="box" size=".1 .05 .02" pos=".05 0 0" euler="0 0 30"/>
          <body name="c" pos=".1 0 0">
            <inertial pos=".01 .02 .01" mass="1" diaginertia=".1 .1 .1"/>
            <joint axis="0 1 0" pos=".03 0 .01"/>
            <geom size=".02"/>
          </body>
        </body>
      </body>
    </body>
    <body name="hinged" pos="1 0 0" euler="0 0 45">
      <inertial pos=".01 .02 .01" mass="1" diaginertia=".1 .1 .1"/>
      <joint axis="1 0 0"/>
      <geom size=".1" pos="0 .1 0"/>
    </body>
  </worldbody>
</mujoco>"""

# joints the kernel does not cover: a slide and a ball joint
UNCOVERED = """
<mujoco>
  <worldbody>
    <body name="cart" pos="0 0 .5">
      <joint type="slide" axis="1 0 0"/>
      <geom type="box" size=".2 .1 .05" pos=".1 0 0"/>
      <body name="arm" pos=".1 0 0">
        <joint type="ball"/>
        <geom type="capsule" size=".02" fromto="0 0 0 0 0 -.3"/>
      </body>
    </body>
  </worldbody>
</mujoco>"""


def mj_poses(model, qpos, geoms, bodies):
    """What one mj_kinematics call per frame writes into MjData (the reference)."""
    data = mujoco.MjData(model)
    T = len(qpos)
    out = (np.empty((T, len(geoms), 3)), np.empty((T, len(geoms), 9)),
           np.empty((T, len(bodies), 3)), np.empty((T, len(bodies), 9)))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        out[0][t], out[1][t] = data.geom_xpos[geoms], data.geom_xmat[geoms]
        out[2][t], out[3][t] = data.xpos[bodies], data.xmat[bodies]
    return out


def assert_bitwise(got, want):
    for g, w in zip(got, want):
        assert g.shape == w.shape
        # the same bits, signed zeros included (max abs difference 0 is weaker)
        assert np.array_equal(g.view(np.int64), np.ascontiguousarray(w).view(np.int64))


def random_qpos(model, n, seed=0):
    """Poses a clip never has, to reach every branch: any root, unnormalised, unit and near-null
    quaternions, joint angles far outside their limits, and exact zeros (the null rotation)."""
    rng = np.random.default_rng(seed)
    q = np.tile(model.qpos0, (n, 1))
    of_type = lambda t: [model.jnt_qposadr[j] for j in range(model.njnt) if model.jnt_type[j] == t]  # noqa: E731
    free, hinges = of_type(mujoco.mjtJoint.mjJNT_FREE), of_type(mujoco.mjtJoint.mjJNT_HINGE)
    for a in free:
        q[:, a:a + 3] = rng.normal(scale=2.0, size=(n, 3))
        q[:, a + 3:a + 7] = rng.normal(size=(n, 4)) * rng.choice([1e-3, 1.0, 30.0], size=(n, 1))
        q[::5, a + 3:a + 7] = [1.0, 0.0, 0.0, 0.0]
        q[1::9, a + 3:a + 7] = 0.0
    q[:, hinges] = rng.uniform(-6.0, 6.0, size=(n, len(hinges)))
    q[::4, hinges] = model.qpos0[hinges]          # zero angle: the null quaternion, no sin/cos
    return q


@pytest.fixture(scope="module")
def g1_collision():
    return load_robot(collision_only=True)


def test_the_g1_is_replayed_by_the_kernel(g1_model, g1_collision):
    for model in (g1_model, g1_collision):
        tree = body_tree(model)
        assert tree.supported and tree.why == ""
        assert body_tree(model) is tree                          # read once per model


def test_the_kernel_is_bit_identical_to_mj_kinematics_on_random_g1_poses(g1_model, g1_collision):
    for model in (g1_collision, g1_model):
        qpos = random_qpos(model, 400)
        geoms, bodies = np.arange(model.ngeom), np.arange(model.nbody)
        assert_bitwise(kinematics(model, qpos, None, geoms, bodies), mj_poses(model, qpos, geoms, bodies))


@pytest.mark.parametrize("clip", ["lafan1_g1/walk1_subject1.csv", "lafan1_g1/dance1_subject1.csv",
                                  "g1_moves/B_HandsUp.csv"])
def test_the_kernel_is_bit_identical_to_mj_kinematics_on_real_clips(real_motions_dir, g1_collision, clip):
    qpos = load_motion(real_motions_dir / clip).qpos
    geoms, bodies = np.arange(g1_collision.ngeom), np.arange(g1_collision.nbody)
    assert_bitwise(kinematics(g1_collision, qpos, None, geoms, bodies),
                   mj_poses(g1_collision, qpos, geoms, bodies))


def test_some_geoms_at_some_frames_are_those_of_the_whole_replay(g1_collision):
    qpos = random_qpos(g1_collision, 60, seed=1)
    frames = np.array([59, 3, 3, 0, 17, -1])                    # any order, repeats, from the end
    foot = mujoco.mj_name2id(g1_collision, mujoco.mjtObj.mjOBJ_BODY, "left_ankle_roll_link")
    geoms = np.array([g for g in range(g1_collision.ngeom) if g1_collision.geom_bodyid[g] == foot])
    got = kinematics(g1_collision, qpos, frames, geoms, np.array([foot]))
    want = mj_poses(g1_collision, qpos[frames], geoms, np.array([foot]))
    assert_bitwise(got, want)
    # only the foot's chain of bodies is walked (pelvis, hip, knee, ankle: 7 bodies, not 30)
    assert len(body_tree(g1_collision).needed(geoms, np.array([foot]))) == 7
    none = kinematics(g1_collision, qpos, np.zeros(0, int), geoms)
    assert none[0].shape == (0, len(geoms), 3) and none[3].shape == (0, 0, 9)


def test_frames_outside_the_clip_and_a_wrong_qpos_are_refused(g1_collision):
    qpos = random_qpos(g1_collision, 10)
    with pytest.raises(IndexError):
        kinematics(g1_collision, qpos, np.array([10]), np.arange(3))
    with pytest.raises(IndexError):
        kinematics(g1_collision, qpos, None, np.array([g1_collision.ngeom]))
    with pytest.raises(IndexError):
        kinematics(g1_collision, qpos, None, np.arange(3), np.array([-1]))
    with pytest.raises(ValueError):
        kinematics(g1_collision, qpos[:, :30], None, np.arange(3))


def test_every_covered_feature_is_bit_identical():
    model = mujoco.MjModel.from_xml_string(COVERED)
    tree = body_tree(model)
    assert tree.supported
    assert {0, 1, 3} <= set(model.geom_sameframe.tolist())      # rotated, body frame, offset
    assert np.any(model.jnt_pos != 0) and np.any(model.qpos0[7:] != 0) and 2 in model.body_jntnum
    qpos = random_qpos(model, 300, seed=2)
    geoms, bodies = np.arange(model.ngeom), np.arange(model.nbody)
    assert_bitwise(kinematics(model, qpos, None, geoms, bodies), mj_poses(model, qpos, geoms, bodies))


def test_a_kernel_that_differs_from_mujoco_by_one_bit_is_not_used(g1_collision, monkeypatch):
    tree = BodyTree.of(g1_collision)
    assert kinematics_module._agrees(g1_collision, tree)
    nudged = tree.body_pos.copy()
    nudged[5, 0] = np.nextafter(nudged[5, 0], 1.0)               # one ulp on one body's offset
    assert not kinematics_module._agrees(g1_collision, replace(tree, body_pos=nudged))
    # a MuJoCo that computes another way: the model is replayed by the mj_kinematics loop
    monkeypatch.setattr(kinematics_module, "_agrees", lambda model, tree: False)
    monkeypatch.setattr(kinematics_module, "_TREES", {})
    fallback = body_tree(g1_collision)
    assert not fallback.supported and "differ" in fallback.why
    qpos = random_qpos(g1_collision, 20, seed=5)
    geoms = np.arange(g1_collision.ngeom)
    assert_bitwise(kinematics(g1_collision, qpos, None, geoms),
                   mj_poses(g1_collision, qpos, geoms, np.zeros(0, int)))


def test_uncovered_joints_fall_back_to_the_mj_kinematics_loop():
    model = mujoco.MjModel.from_xml_string(UNCOVERED)
    tree = body_tree(model)
    assert not tree.supported and "SLIDE" in tree.why
    rng = np.random.default_rng(3)
    qpos = np.zeros((50, model.nq))
    qpos[:, 0] = rng.normal(size=50)
    qpos[:, 1:5] = rng.normal(size=(50, 4))
    geoms, bodies = np.arange(model.ngeom), np.arange(model.nbody)
    got = kinematics(model, qpos, None, geoms, bodies)
    assert_bitwise(got, mj_poses(model, qpos, geoms, bodies))
    assert not np.allclose(got[0][:, 1], got[0][0, 1])           # the ball joint moved the arm
    ball = mujoco.MjModel.from_xml_string(UNCOVERED.replace('type="slide" axis="1 0 0"', 'axis="0 0 1"'))
    assert "BALL" in body_tree(ball).why


def test_the_replay_of_an_uncovered_model_is_that_of_mj_kinematics():
    model = mujoco.MjModel.from_xml_string(UNCOVERED)
    geoms = collision_geoms(model)
    angle = np.linspace(0, 1, 20)
    qpos = np.zeros((20, model.nq))
    qpos[:, 0] = angle
    qpos[:, 1], qpos[:, 2] = np.cos(angle / 2), np.sin(angle / 2)
    pos, rot = GeomKinematics(model, qpos, geoms)(np.arange(20), np.arange(len(geoms)))
    want = mj_poses(model, qpos, geoms, np.zeros(0, int))
    assert np.array_equal(pos, want[0]) and np.array_equal(rot, want[1].reshape(20, -1, 3, 3))


def test_the_replay_segments_are_those_of_mj_kinematics(real_motions_dir, g1_collision):
    motion = load_motion(real_motions_dir / "g1_moves" / "B_HandsUp.csv")
    rep = replay(motion, g1_collision)
    geoms = collision_geoms(g1_collision)
    bodies = np.array([mujoco.mj_name2id(g1_collision, mujoco.mjtObj.mjOBJ_BODY, b)
                       for b in EXTRA_VOLUMES for _ in EXTRA_VOLUMES[b]])
    pos, rot, body_pos, body_rot = mj_poses(g1_collision, motion.qpos, geoms, bodies)
    T, G = len(pos), len(geoms)
    half = np.where(g1_collision.geom_type[geoms] == mujoco.mjtGeom.mjGEOM_CAPSULE,
                    g1_collision.geom_size[geoms, 1], 0.0)
    axis = rot.reshape(T, G, 3, 3)[:, :, :, 2] * half[None, :, None]
    assert np.array_equal(rep.seg_a[:, :G], pos - axis) and np.array_equal(rep.seg_b[:, :G], pos + axis)
    ends = np.array([spec[0] for specs in EXTRA_VOLUMES.values() for spec in specs])
    volume = body_pos + np.einsum("tkij,kj->tki", body_rot.reshape(T, -1, 3, 3), ends)
    assert np.array_equal(rep.seg_a[:, G:], volume)
    assert np.array_equal(rep.geom_pos[:, 5], pos[:, 5])
    assert np.array_equal(rep.geom_rot[7], rot[7].reshape(G, 3, 3))


def test_a_read_of_held_poses_is_a_copy(g1_collision):
    qpos = random_qpos(g1_collision, 30, seed=4)
    rep = replay(Motion(qpos=qpos, fps=50.0), g1_collision).with_poses([3, 4])
    first = rep.geom_pos[:, 3]
    assert first.flags.c_contiguous and first.flags.writeable
    first[:] = 0.0
    assert np.array_equal(rep.geom_pos[:, 3], mj_poses(g1_collision, qpos, collision_geoms(g1_collision)[[3]],
                                                       np.zeros(0, int))[0][:, 0])
    both = rep.geom_rot[:, [4, 3]]
    both[:] = 0.0
    assert np.any(rep.geom_rot[:, [4, 3]] != 0.0)
