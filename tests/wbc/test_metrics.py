"""Evaluation metrics on hand-made trajectories with known answers."""

import numpy as np
import pytest

from wbc.metrics import (
    Rollout, SuccessCriterion, joint_jerk, mpkpe_mm, recovered, root_vel_mm_s, rollout_metrics)

T, B = 100, 14
UP = np.array([1.0, 0.0, 0.0, 0.0])


def _reference():
    rng = np.random.default_rng(0)
    pos = rng.normal(size=(T, B, 3)) + np.array([0.0, 0.0, 0.8])
    pos[:, 0] = [0.0, 0.0, 0.78]           # base
    pos[:, 7] = [0.0, 0.0, 1.0]            # torso
    quat = np.broadcast_to(UP, (T, B, 4)).copy()
    return pos, quat


def _rollout(pos, quat, ref_pos, ref_quat):
    return Rollout(body_pos=pos, ref_body_pos=ref_pos, body_quat=quat, ref_body_quat=ref_quat,
                   root_vel=np.zeros((T, 3)), ref_root_vel=np.zeros((T, 3)), joint_pos=np.zeros((T, 29)))


def _tilt(angle):
    return np.array([np.cos(angle / 2), np.sin(angle / 2), 0.0, 0.0])


def test_constant_5cm_offset_gives_mpkpe_50mm_and_succeeds():
    ref_pos, quat = _reference()
    direction = np.array([3.0, 4.0, 0.0]) / 5.0
    m = rollout_metrics(_rollout(ref_pos + 0.05 * direction, quat, ref_pos, quat), SuccessCriterion(), 0, 7)
    assert m["mpkpe_mm"] == pytest.approx(50.0, abs=1e-9)
    assert m["root_pos_mm"] == pytest.approx(50.0, abs=1e-9)
    assert m["success"] and m["deviating_steps"] == 0


def test_root_velocity_error_and_jerk_known_answers():
    v = np.zeros((T, 3))
    assert root_vel_mm_s(v + [0.0, 0.2, 0.0], v) == pytest.approx(200.0)
    t = np.arange(T) * 0.02
    q = np.stack([t ** 3] * 29, axis=1)              # d3q/dt3 = 6 everywhere
    assert joint_jerk(q) == pytest.approx(6.0, rel=1e-6)
    assert joint_jerk(np.stack([2.0 * t] * 29, axis=1)) == pytest.approx(0.0, abs=1e-6)


def _fall(pos, quat, start, end):
    """Robot lying on the floor (base 0.1 m high, tilted 90 deg) during steps [start, end)."""
    pos, quat = pos.copy(), quat.copy()
    pos[start:end, :, 2] = 0.1
    quat[start:end] = _tilt(np.pi / 2)
    return pos, quat


def test_a_fall_trips_success():
    ref_pos, ref_quat = _reference()
    pos, quat = _fall(ref_pos, ref_quat, 60, T)
    m = rollout_metrics(_rollout(pos, quat, ref_pos, ref_quat), SuccessCriterion(), 0, 7)
    assert not m["success"] and m["deviating_steps"] == 40
    # the errors cover the whole clip, failed part included (no survivorship bias)
    assert m["steps"] == T and m["mpkpe_mm"] > 0


@pytest.mark.parametrize("what, amount", [("translation", 0.6), ("orientation", 1.2)])
def test_base_or_torso_deviation_trips_success_only_past_the_threshold(what, amount):
    ref_pos, ref_quat = _reference()
    for body in (0, 7):
        for scale, ok in ((0.9, True), (1.0, False)):
            limit = getattr(SuccessCriterion(), what)
            pos, quat = ref_pos.copy(), ref_quat.copy()
            if what == "translation":
                pos[50, body, 0] += scale * amount * (limit / amount if ok else 1.0)
            else:
                # a yaw turn only (no tilt): must be caught by the orientation test itself
                a = scale * (limit if ok else amount)
                quat[50, body] = [np.cos(a / 2), 0.0, 0.0, np.sin(a / 2)]
            m = rollout_metrics(_rollout(pos, quat, ref_pos, ref_quat), SuccessCriterion(), 0, 7)
            assert m["success"] == ok, (what, body, scale)


def test_a_recovered_fall_counts_as_recovered_and_a_failed_one_does_not():
    ref_pos, ref_quat = _reference()
    up_at_40 = _fall(ref_pos, ref_quat, 0, 40)
    m = rollout_metrics(_rollout(*up_at_40, ref_pos, ref_quat), SuccessCriterion(), 0, 7, fallen_start=True)
    assert m["success"]                          # up after 0.8 s, then tracks for > 1 s
    never = _fall(ref_pos, ref_quat, 0, T)
    m = rollout_metrics(_rollout(*never, ref_pos, ref_quat), SuccessCriterion(), 0, 7, fallen_start=True)
    assert not m["success"]
    late = _fall(ref_pos, ref_quat, 0, T - 20)   # up only 0.4 s before the end: not resumed
    m = rollout_metrics(_rollout(*late, ref_pos, ref_quat), SuccessCriterion(), 0, 7, fallen_start=True)
    assert not m["success"]


def test_recovery_needs_consecutive_tracking_steps():
    dev = np.ones(200, bool)
    dev[10:40] = False                          # passes through the tolerance while tumbling
    assert not recovered(dev, hold_steps=50)
    dev[100:150] = False
    assert recovered(dev, hold_steps=50)


def test_criterion_parameters_are_checked():
    with pytest.raises(ValueError, match="translation"):
        SuccessCriterion(translation=0.0)
    with pytest.raises(ValueError, match="orientation"):
        SuccessCriterion(orientation=4.0)


def test_mpkpe_is_mean_over_links_and_steps():
    ref = np.zeros((2, 2, 3))
    pos = ref.copy()
    pos[0, 0, 2] = 0.1                            # one link, one step: 100 mm of 4 samples
    assert mpkpe_mm(pos, ref) == pytest.approx(25.0)
