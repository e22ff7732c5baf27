"""Reward terms on crafted states: exact maxima, known offsets, penalties at rest, the gate."""

from __future__ import annotations

import numpy as np
import pytest

from terrainforge.dataset import ClipRecord
from wbc import rewards as R
from wbc.data import MotionLibrary
from wbc.observations import axis_angle_quat, quat_mul
from wbc.robot_sim import default_joint_pose

TRACKING = {name: sigma for name, _, sigma in R.DEFAULT_REWARDS if sigma is not None}
PENALTIES = [name for name, _, sigma in R.DEFAULT_REWARDS if sigma is None]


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
    total, terms = R.compute_rewards(s, R.DEFAULT_REWARDS, R.DEFAULT_GATED, np.ones(3), 0.02)
    expect = 0.02 * sum(w for _, w, sigma in R.DEFAULT_REWARDS if sigma is not None)
    np.testing.assert_allclose(total, expect, rtol=1e-6)
    assert set(terms) == {n for n, _, _ in R.DEFAULT_REWARDS}
    gated, _ = R.compute_rewards(s, R.DEFAULT_REWARDS, R.DEFAULT_GATED, np.zeros(3), 0.02)
    ungated = 0.02 * sum(w for n, w, sigma in R.DEFAULT_REWARDS if sigma is not None and n not in R.DEFAULT_GATED)
    np.testing.assert_allclose(gated, ungated, rtol=1e-6)


def test_recovery_gate_smooth_and_exact_at_zero():
    assert R.recovery_gate(np.array(0.0), np.array(0.0)) == 1.0
    h = np.linspace(0.0, 0.8, 50)
    g = R.recovery_gate(h, np.zeros_like(h))
    assert np.all(np.diff(g) <= 1e-12) and g[-1] < 1e-3
    assert R.recovery_gate(np.array(0.25), np.array(0.0)) == pytest.approx(0.5, abs=0.01)
    assert R.recovery_gate(np.array(0.0), np.array(1.5)) < 1e-2  # lying down: gravity z off by ~1
