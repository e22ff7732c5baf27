"""Reward terms on crafted states: exact maxima, known offsets, penalties at rest, the gate."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from terrainforge.dataset import ClipRecord
from wbc import rewards as R
from wbc.config import REWARDS, EnvConfig
from wbc.data import MotionLibrary
from wbc.observations import axis_angle_quat, quat_mul
from wbc.robot_sim import default_joint_pose

TRACKING = {row.func: row.sigma for row in REWARDS if row.sigma is not None}
PENALTIES = [row.func for row in REWARDS if row.sigma is None]


@pytest.fixture(scope="module")
def pose():
    q = np.zeros((2, 36), np.float32)
    q[:, 2], q[:, 3], q[:, 7:] = 0.76, 1.0, default_joint_pose()
    lib = MotionLibrary.from_records([ClipRecord("s", "s", q, 0.0, "none")])
    return lib.body_pos[0], lib.body_quat[0]


def state(pose, n=3, **over) -> R.TrackState:
    pos, quat = pose
    b = pos.shape[0]
    tile = lambda a: np.repeat(a[None], n, 0).copy()  # noqa: E731
    zeros3 = np.zeros((n, b, 3))
    s = dict(body_pos=tile(pos), body_quat=tile(quat), body_lin_vel=zeros3.copy(), body_ang_vel=zeros3.copy(),
             ref_body_pos=tile(pos), ref_body_quat=tile(quat), ref_body_pos_rel=tile(pos),
             ref_body_quat_rel=tile(quat), ref_body_lin_vel=zeros3.copy(), ref_body_ang_vel=zeros3.copy(),
             joint_pos=np.repeat(default_joint_pose()[None], n, 0), joint_vel=np.zeros((n, 29)),
             joint_acc=np.zeros((n, 29)), soft_lower=np.full(29, -1.0), soft_upper=np.full(29, 1.0),
             action=np.zeros((n, 29)), prev_action=np.zeros((n, 29)), undesired_contacts=np.zeros(n, int),
             root_ang_vel=np.zeros((n, 3)))
    s.update(over)
    return R.TrackState(**s)


def term(name, s):
    fn = R.REGISTRY[name]
    return fn(s, TRACKING[name]) if name in TRACKING else fn(s)


def test_robot_equal_to_reference_gives_exactly_one(pose):
    s = state(pose)
    for name in TRACKING:
        np.testing.assert_array_equal(term(name, s), 1.0, err_msg=name)


def test_translation_offset(pose):
    pos, _ = pose
    d = np.array([0.1, -0.05, 0.02])
    s = state(pose, body_pos=np.repeat((pos + d)[None], 3, 0))
    expect = lambda sigma: np.exp(-np.sum(d ** 2) / sigma ** 2)  # noqa: E731
    np.testing.assert_allclose(term("anchor_pos", s), expect(0.30), rtol=1e-12)
    np.testing.assert_allclose(term("body_pos", s), expect(0.30), rtol=1e-12)
    for name in ("local_head_wrist_pos", "local_feet_pos", "local_wrist_ori", "body_ori", "anchor_ori"):
        np.testing.assert_allclose(term(name, s), 1.0, atol=1e-12, err_msg=name)  # frame-invariant


def test_rotation_offset(pose):
    pos, quat = pose
    angle = 0.2
    rot = axis_angle_quat(np.array([0.0, 0.0, 1.0]), angle)
    s = state(pose, body_quat=np.repeat(quat_mul(np.broadcast_to(rot, quat.shape), quat)[None], 3, 0))
    for name in ("anchor_ori", "body_ori"):
        np.testing.assert_allclose(term(name, s), np.exp(-angle ** 2 / TRACKING[name] ** 2), rtol=1e-9)
    np.testing.assert_allclose(term("local_wrist_ori", s), 1.0, atol=1e-12)  # same rotation on root


def test_one_body_offset_is_averaged(pose):
    pos, _ = pose
    moved = pos.copy()
    moved[R.FEET[0], 2] += 0.1
    s = state(pose, body_pos=np.repeat(moved[None], 3, 0))
    b = pos.shape[0]
    np.testing.assert_allclose(term("body_pos", s), np.exp(-(0.01 / b) / 0.30 ** 2), rtol=1e-9)
    np.testing.assert_allclose(term("local_feet_pos", s), np.exp(-(0.01 / 2) / 0.15 ** 2), rtol=1e-9)


def test_velocity_offsets(pose):
    b = pose[0].shape[0]
    v = np.zeros((3, b, 3)); v[..., 0] = 0.5
    w = np.zeros((3, b, 3)); w[..., 2] = 1.0
    s = state(pose, body_lin_vel=v, body_ang_vel=w)
    np.testing.assert_allclose(term("body_lin_vel", s), np.exp(-0.25 / 1.0), rtol=1e-12)
    np.testing.assert_allclose(term("body_ang_vel", s), np.exp(-1.0 / 3.14 ** 2), rtol=1e-12)


def test_penalties_zero_at_rest(pose):
    s = state(pose)
    for name in PENALTIES:
        np.testing.assert_array_equal(term(name, s), 0.0, err_msg=name)


def test_penalties_known_values(pose):
    jp = np.repeat(default_joint_pose()[None], 3, 0)
    jp[:, 0] = 1.1  # 0.1 beyond the soft upper limit
    acc = np.zeros((3, 29)); acc[:, R.ANKLE_JOINTS[0]] = 10.0
    s = state(pose, joint_pos=jp, joint_acc=acc, action=np.full((3, 29), 0.1),
              undesired_contacts=np.array([0, 2, 1]), root_ang_vel=np.tile([0.0, 0.0, 2.0], (3, 1)))
    np.testing.assert_allclose(term("joint_limit", s), 0.1, rtol=1e-9)
    np.testing.assert_allclose(term("action_rate", s), 29 * 0.01, rtol=1e-9)
    np.testing.assert_allclose(term("ankle_joint_acc", s), 100.0)
    np.testing.assert_array_equal(term("undesired_contacts", s), [0, 2, 1])
    np.testing.assert_allclose(term("anti_shake_ang_vel", s), 4.0)


def test_total_reward_is_weighted_sum_times_dt(pose):
    s = state(pose)
    total, terms = R.compute_rewards(s, REWARDS, np.ones(3), 0.02)
    expect = 0.02 * sum(row.weight for row in REWARDS if row.sigma is not None)
    np.testing.assert_allclose(total, expect, rtol=1e-6)
    assert set(terms) == {row.func for row in REWARDS}
    gated, _ = R.compute_rewards(s, REWARDS, np.zeros(3), 0.02)
    ungated = 0.02 * sum(row.weight for row in REWARDS if row.sigma is not None and not row.gated)
    np.testing.assert_allclose(gated, ungated, rtol=1e-6)


def test_recovery_gate_smooth_and_exact_at_zero():
    cfg = EnvConfig()
    h_thr, g_thr = cfg.threshold("anchor_height"), cfg.threshold("orientation")

    def gate(h, g):
        return R.recovery_gate(h, g, h_thr, g_thr, cfg.gate_height_width, cfg.gate_gravity_width)
    assert gate(np.array(0.0), np.array(0.0)) == 1.0
    h = np.linspace(0.0, 0.8, 50)
    g = gate(h, np.zeros_like(h))
    assert np.all(np.diff(g) <= 1e-12) and g[-1] < 1e-3
    assert gate(np.array(h_thr), np.array(0.0)) == pytest.approx(0.5, abs=0.01)   # at the termination
    assert gate(np.array(0.0), np.array(1.5)) < 1e-2  # lying down: gravity z off by ~1


def test_gate_follows_the_termination_rows():
    """The recovery gate is 0.5 at whatever threshold the termination table holds (one source)."""
    from dataclasses import replace

    from wbc.config import TerminationTerm
    from wbc.data import MotionLibrary
    from wbc.env import TrackingEnv
    q = np.zeros((100, 36), np.float32)
    q[:, 2], q[:, 3], q[:, 7:] = 0.76, 1.0, default_joint_pose()
    lib = MotionLibrary.from_records([ClipRecord("s", "s", q, 0.0, "none")])
    cfg = replace(EnvConfig(randomize=False, fall_prob=0.0, reset_pos_noise=0.0, reset_yaw_noise=0.0,
                            reset_joint_noise=0.0),
                  terminations=(TerminationTerm("anchor_height", 0.4), TerminationTerm("orientation", 0.8)))
    env = TrackingEnv(lib, 1, cfg, seed=0, num_threads=1)
    env.reset()
    env.datas[0].qpos[2] -= 0.4                           # anchor 0.4 m below the reference
    mujoco.mj_forward(env.models[0], env.datas[0])
    env._gather_one(0)
    env.frame[:] -= 1                                     # _finish_range advances the frame
    env.episode_step[:] -= 1
    r = env._finish_range(0, 1)
    assert r.info["gate"][0] == pytest.approx(0.5, abs=0.02)
